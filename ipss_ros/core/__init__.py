"""Numpy-only core: no rclpy and no ROS message imports are allowed here (a test enforces it)."""
