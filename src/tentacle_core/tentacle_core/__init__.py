"""The ROS-free core of the tentacle lab (no rclpy, no message types): everything that computes."""
