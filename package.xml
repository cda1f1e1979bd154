<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fivebar_ros</name>
  <version>0.1.0</version>
  <description>
    ROS 2 nodes (driver, estimator, controller, mock driver) and a ROS-free core (closed-chain
    model, Pinocchio dynamics, control law, rolling simulator) for a rolling 5R closed-chain robot.
  </description>
  <maintainer email="fivebar@example.com">fivebar_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>ament_cmake_python</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <!-- rclpy also provides rclpy.lifecycle -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <!-- /tf (floor -> base_link) from the estimator; optional at import (not on the PyPI wheels) -->
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- /clock of the simulated robot in lockstep (simulated time) -->
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- launch/bringup.launch.py, and its record:=true (ros2 bag record, MCAP storage) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2bag</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz2</exec_depend>
  <exec_depend>rosbag2_storage_mcap</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <!-- pip-only on Ubuntu 24.04: rosdep resolves this key with pip -->
  <exec_depend>python3-cantools-pip</exec_depend>
  <!-- rosbags (bag reading and writing in fivebar-trial, fivebar-plot and the tests): a pip key -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mujoco (the plant: mujoco option only) has no rosdep key here: pip install mujoco (README) -->

  <test_depend>ament_cmake_pytest</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
