# Parameters of the mock driver node (fivebar_ros/nodes/mock_driver.py): the one source of their types,
# defaults, descriptions, ranges and checks. generate_parameter_library's YAML format (one node per
# file; validators `name<>: [args]`, fivebar_ros:: ones are the package's own, see
# fivebar_ros/parameters/rules.py). config/params.yaml and docs/parameters.md are generated from it:
#   python -m fivebar_ros.parameters.docgen
# "At configure" / "At activate": read at the next such transition; the others apply at the next tick.
# initial_theta must also close the loop of contact_case (checked by MockConfig.validate).
mock_driver:
  initial_theta:
    type: double_array
    default_value: [5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172]
    description: "rad, initial model joint angles theta1..theta4 of contact_case (default Sec. 4.1: 288, 108, 72, 72 deg); must close the loop. At configure."
    validation:
      fixed_size<>: [4]
  initial_theta_dot:
    type: double_array
    default_value: [0.0, 0.0, 0.0, 0.0]
    description: "rad/s, initial theta1..theta4 rates, applied at release. At configure."
    validation:
      fixed_size<>: [4]
      element_bounds<>: [-50.0, 50.0]
  initial_phi:
    type: double
    default_value: 0.3490658503988659
    description: "rad, initial angle of the floor link (default Sec. 4.1: 20 deg). At configure."
    validation:
      bounds<>: [-3.141592653589793, 3.141592653589793]
  initial_phi_dot:
    type: double
    default_value: 1.1868238913561442
    description: "rad/s, initial phi rate applied at release, after the start freeze (default Sec. 4.1: 68 deg/s). At configure."
    validation:
      bounds<>: [-20.0, 20.0]
  contact_case:
    type: string
    default_value: A
    description: "initial contact case (config/cases.yaml). At configure."
    validation:
      fivebar_ros::contact_case: []
  slope:
    type: double
    default_value: 0.0
    description: "rad, floor slope (positive: gravity pulls along +x of the floor frame). At configure."
    validation:
      bounds<>: [-0.5, 0.5]
  encoder_counts:
    type: int
    default_value: 4096
    description: "encoder counts per revolution for position quantisation (0: off)."
    validation:
      bounds<>: [0, 16777216]
  encoder_offsets:
    type: double_array
    default_value: [0.0, 0.0, 0.0, 0.0]
    description: "rad, per encoder (config/robot.yaml's encoder_joints order: left_base_joint, left_motor_joint, right_base_joint, right_motor_joint), added to each reading as the CAN driver's device table adds its offset: the calibration's result (fivebar-calibrate) for a plant whose encoder zeros are off (plant_config). Applies at the next reading."
    validation:
      fixed_size<>: [4]
      element_bounds<>: [-0.5, 0.5]
  gyro_scale:
    type: double
    default_value: 1.0
    description: "readings per rad/s, each gyro reading is divided by it as the CAN driver's device table divides by its scale: the calibration's result (fivebar-calibrate --gyro --roll-cases) for a plant whose gyro scale is off (plant_config). Applies at the next reading."
    validation:
      bounds<>: [0.5, 2.0]
  torque_gains:
    type: double_array
    default_value: [1.0, 1.0]
    description: "joint N m per N m of each motor's reading (config/robot.yaml's actuated_joints order): each command is divided by it and each motor's own torque reading multiplied by it, as the CAN driver's device table does with its torque_gain: the identification's result (fivebar-identify --devices-out) for a plant whose motors' torque gains are off (plant_config). Applies at the next command."
    validation:
      fixed_size<>: [2]
      element_bounds<>: [0.5, 2.0]
  gyro_noise_density:
    type: double
    default_value: 0.00024
    description: "rad/s/sqrt(Hz), gyro white-noise density (BMI088-class MEMS gyro: 0.014 deg/s/sqrt(Hz)); per-sample standard deviation: fivebar_ros.model.sensors.white_noise_sigma at publish_rate_hz."
    validation:
      bounds<>: [0.0, 0.1]
  gyro_bias:
    type: double
    default_value: 0.005
    description: "rad/s (0.29 deg/s), constant gyro bias added to the true rate, for the estimator to estimate at rest."
    validation:
      bounds<>: [-1.0, 1.0]
  gyro_range:
    type: double
    default_value: 34.9
    description: "rad/s (2000 deg/s, as config/devices.yaml), gyro full scale: readings are clipped to +-gyro_range."
    validation:
      bounds<>: [0.1, 200.0]
  sensor_latency:
    type: double
    default_value: 0.0
    description: "s, age of the published sample relative to its stamp (resolution: one publish period)."
    validation:
      bounds<>: [0.0, 0.1]
  dropout_probability:
    type: double
    default_value: 0.0
    description: "probability that a joint_states or imu message is dropped (each independently)."
    validation:
      bounds<>: [0.0, 0.5]
  physics_rate_hz:
    type: double
    default_value: 1000.0
    description: "Hz, plant integration rate. At configure."
    validation:
      bounds<>: [100.0, 10000.0]
  publish_rate_hz:
    type: double
    default_value: 500.0
    description: "Hz, joint_states / imu / ground_truth rate, at most physics_rate_hz. At configure."
    validation:
      bounds<>: [1.0, 2000.0]
  command_timeout:
    type: double
    default_value: 0.02
    description: "s, watchdog: an actuator without a fresh command this long gets zero torque (as the real driver, config/devices.yaml)."
    validation:
      bounds<>: [0.001, 1.0]
  torque_limit:
    type: double_array
    default_value: [6.0, 6.0]
    description: "N m, per actuator (left_motor_joint, right_motor_joint): applied torques are clamped; the default is the actuators' effort limit in config/devices.yaml."
    validation:
      fixed_size<>: [2]
      fivebar_ros::gt_elements: [0.0]
      upper_element_bounds<>: [100.0]
  seed:
    type: int
    default_value: 0
    description: "seed of the noise and dropout generator. At configure."
    validation:
      bounds<>: [0, 2147483647]
  autostart:
    type: bool
    default_value: false
    read_only: true
    description: "configure and activate at start; the tests and fivebar-trial pass autostart:=true. Read once, at start."
  start_delay:
    type: double
    default_value: 1.5
    description: "s the plant stays frozen at its initial pose (zero rates) after activation: the estimator needs bias_samples gyro samples at rest (1 s at 500 Hz). At activate."
    validation:
      bounds<>: [0.0, 600.0]
  wait_for_release:
    type: bool
    default_value: false
    description: "stay frozen until ~/release is called (and start_delay has passed); fivebar-trial sets it true and calls ~/release when all is ready. At activate."
  diagnostics_period:
    type: double
    default_value: 1.0
    description: "s between /diagnostics messages. At configure."
    validation:
      bounds<>: [0.05, 60.0]
  clock:
    type: string
    default_value: thread
    description: "what runs the physics and publish ticks: thread (a dedicated loop on absolute deadlines) or timers (two rclpy timers on the node's executor). At configure."
    validation:
      one_of<>: [[thread, timers]]
  realtime_priority:
    type: int
    default_value: 0
    description: "SCHED_FIFO priority of the clock thread (clock thread; 0: normal scheduling; needs CAP_SYS_NICE, else a warning and normal scheduling; fivebar-trial uses chrt -f instead). At configure."
    validation:
      bounds<>: [0, 99]
  lockstep:
    type: bool
    default_value: false
    description: "simulated time in lockstep: publish /clock, and advance one publish period only when the effort_command stamped with the newest sensor sample's stamp has arrived (or after lockstep_timeout); fivebar-trial --clock sim sets it (docs/architecture.md). Needs clock thread. At configure."
  lockstep_timeout:
    type: double
    default_value: 0.5
    description: "s of wall time a lockstep tick waits for its command before it advances with what the watchdog allows (counted, WARN on /diagnostics); before the first command the tick's sample is re-sent at this interval instead."
    validation:
      bounds<>: [0.001, 60.0]
  allow_unstamped_commands:
    type: bool
    default_value: false
    description: "accept effort_command with a zero stamp (as the driver's parameter)."
  plant:
    type: string
    default_value: pinocchio
    description: "the simulated robot: pinocchio (the pinned-pivot model of the offline simulator) or mujoco (floor contact with friction: slip, lift-off and landing impacts; fivebar_ros.sim.mujoco_plant). At configure."
    validation:
      one_of<>: [[pinocchio, mujoco]]
  plant_config:
    type: string
    default_value: ""
    description: "a plant directory (fivebar_ros.model.plant_description: robot.yaml for the plant's rigid-body parameters, plant.yaml for its actuator, joint, sensor, floor and latency errors; entries left out are nominal) for a simulated robot that differs from the controller's model; empty: the nominal robot of config/robot.yaml. The sensors add the encoder offsets and the gyro scale and bias (on top of gyro_bias) and the latency (on top of sensor_latency), the motors apply the torque gains and the command latency, the plant's joints have its friction, the MuJoCo floor takes mu. A path relative to the node's working directory, or absolute. At configure."
  effort_feedback:
    type: string
    default_value: joint
    description: "what joint_states' effort of a motor reports: joint (the torque on the joint, the plant_config's torque gain applied) or motor (the motor's own torque estimate, its current times the nominal torque constant: the commanded torque after the command latency, before the gain; a torque gain then stays hidden from the readings, as on the robot, and identification can find it). At configure."
    validation:
      one_of<>: [[joint, motor]]
  executor:
    type: string
    default_value: events
    read_only: true
    description: "rclpy executor of the process, read at start (fivebar_ros/nodes/run.py): events (rclpy's experimental EventsExecutor, the default: about half the CPU per message; safe on a signal's shutdown since the nodes handle SIGINT/SIGTERM themselves) or single (SingleThreadedExecutor); docs/realtime.md."
    validation:
      one_of<>: [[single, events]]
