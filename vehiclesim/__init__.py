"""vehiclesim: simulated quadrotors (the paper's 6-DOF model), MAVLink 2 vehicles over UDP."""
