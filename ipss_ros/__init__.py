"""
ipss_ros: the Q-SAT Integrated Panoramic Sun Sensor (IPSS) stack for ROS 2 Jazzy.

``ipss_ros.core`` holds the numpy-only models and estimators shared by the
simulator and the flight-side nodes; ``ipss_ros.nodes`` holds one thin rclpy
node per file; ``ipss_ros.tools`` holds command-line programs.
"""
