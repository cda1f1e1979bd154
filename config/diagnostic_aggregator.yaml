# diagnostic_aggregator analyzers for the fivebar robot (docs/visualisation.md):
#   ros2 run diagnostic_aggregator aggregator_node --ros-args \
#     --params-file $(ros2 pkg prefix --share fivebar_ros)/config/diagnostic_aggregator.yaml
#   ros2 run rqt_robot_monitor rqt_robot_monitor        # /diagnostics_agg as a tree
#
# Every status of the suite is named "<node>: <component>" (fivebar_ros/diagnostics.py), the node's
# own name without namespace, as diagnostic_updater does, so each node's statuses are matched here by
# that prefix and shown without it (remove_prefix). The driver's are listed by name ("expected"):
# on the robot a device that never reports is an error, not a silent gap. With the simulated robot
# (use_mock:=true) the Hardware group therefore reports its expected items missing: the Simulation
# group is the mock driver's. The device names are those of config/devices.yaml; rename them here
# too when the device table changes (test/test_diagnostics.py checks that every status the nodes
# publish is matched by exactly one analyzer).
analyzers:
  ros__parameters:
    path: Fivebar
    hardware:
      type: diagnostic_aggregator/AnalyzerGroup
      path: Hardware
      analyzers:
        actuators:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Actuators
          expected: ['driver: left_motor', 'driver: right_motor']
          remove_prefix: ['driver']
        encoders:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Encoders
          expected: ['driver: left_base_encoder', 'driver: right_base_encoder']
          remove_prefix: ['driver']
        imu:
          type: diagnostic_aggregator/GenericAnalyzer
          path: IMU
          expected: ['driver: gyro']
          remove_prefix: ['driver']
        can_bus:
          type: diagnostic_aggregator/GenericAnalyzer
          path: CAN bus
          expected: ['driver: CAN bus']
          remove_prefix: ['driver']
        driver:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Driver
          expected: ['driver: commands', 'driver: node']
          remove_prefix: ['driver']
    simulation:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Simulation
      startswith: ['mock_driver: ']
      remove_prefix: ['mock_driver']
    estimation:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Estimation
      startswith: ['estimator: ']
      remove_prefix: ['estimator']
    control:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Control
      startswith: ['controller: ']
      remove_prefix: ['controller']
