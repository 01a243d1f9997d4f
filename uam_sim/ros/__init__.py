"""ROS 2 node of the simulated world: plant_node (the plant, and the clock of a run)."""
