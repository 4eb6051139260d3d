"""vehiclesim: simulated quadrotors (the paper's 6-DOF model) that are MAVLink 2 vehicles over UDP."""
