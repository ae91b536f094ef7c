"""The simulated plant and camera as a ROS node."""
