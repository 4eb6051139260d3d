"""formup coordinator: the formation law, MAVLink links, the Zenoh bus and the agents' runtime."""
