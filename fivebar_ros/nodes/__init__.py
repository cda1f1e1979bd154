"""ROS 2 nodes (the only part of fivebar_ros that imports rclpy or fivebar_ros.msg)."""
