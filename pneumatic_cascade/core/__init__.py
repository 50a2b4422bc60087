"""The ROS-free core: config schema, topic contract, plant, valve, friction, controller,
trajectories, the two sides of the loop, offline simulation, metrics."""
