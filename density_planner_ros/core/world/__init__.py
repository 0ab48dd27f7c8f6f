"""What the robot must avoid and what is checked: obstacles, occupancy grids, risk
scenarios (the YAML contract), demo worlds."""
