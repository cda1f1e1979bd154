"""The one-thread control loop: read the robot, estimate, control, write, each period (ROS-free)."""
