"""The ROS 2 bridge (rmw_zenoh wire format) and the ros2 log profile. Imports rosbags: load
only when ``[ros2] enabled`` or ``[log] profile = "ros2"``."""
