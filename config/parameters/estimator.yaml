# Parameters of the estimator node (fivebar_ros/nodes/estimator.py): the one source of their types,
# defaults, descriptions, ranges and checks. generate_parameter_library's YAML format (one node per
# file; validators `name<>: [args]`, fivebar_ros:: ones are the package's own, see
# fivebar_ros/parameters/rules.py). config/params.yaml and docs/parameters.md are generated from it:
#   python -m fivebar_ros.parameters.docgen
# contact_case, phi0, bias_samples and gyro_bias re-initialise the estimator when set (the robot must
# then rest at phi0 for bias_samples gyro samples); the others apply from the next sample.
estimator:
  contact_case:
    type: string
    default_value: A
    description: "contact case at start (config/cases.yaml). Setting it re-initialises."
    validation:
      fivebar_ros::contact_case: []
  phi0:
    type: double
    default_value: 0.0
    description: "rad, phi of the resting robot at start (0: flat on its floor link); fivebar-trial and the launch file set it to the mock's initial_phi. Setting it re-initialises."
    validation:
      gt<>: [-3.141592653589793]
      lt_eq<>: [3.141592653589793]
  closure_tolerance:
    type: double
    default_value: 0.003
    description: "m, largest measured loop-closure residual of the encoder angles still valid (above: invalid, e.g. a slipped encoder)."
    validation:
      bounds<>: [1.0e-06, 0.1]
  max_sample_gap:
    type: double
    default_value: 0.1
    description: "s, largest gap between samples of one input, and the largest gyro extrapolation; a larger gyro gap loses phi until re-initialised. 0.1 rides out the scheduling stalls of a loaded non-real-time 2-core machine running the whole suite (gaps of 21-62 ms seen); the gyro is integrated across a gap by the trapezoid rule, error <= gap^3 |d3 phi/dt3|max / 12 (0.2 deg at 50 rad/s^3 over 0.1 s). With the robot's driver 0.01-0.02 is tighter (0.01 is the ROS-free Estimator's own default, for exact offline stamps)."
    validation:
      bounds<>: [0.0001, 1.0]
  gyro_saturation:
    type: double
    default_value: 34.90658503988659
    description: "rad/s, gyro full scale (2000 deg/s, config/devices.yaml); |rate| at or above it loses phi until re-initialised."
    validation:
      bounds<>: [0.01, 200.0]
  bias_samples:
    type: int
    default_value: 500
    description: "gyro samples averaged at rest for the bias (0: use gyro_bias). Setting it re-initialises."
    validation:
      bounds<>: [0, 1000000]
  gyro_bias:
    type: double
    default_value: 0.0
    description: "rad/s, gyro bias used when bias_samples is 0. Setting it re-initialises."
    validation:
      bounds<>: [-1.0, 1.0]
  accel_gain:
    type: double
    default_value: 0.2
    description: "1/s, complementary-filter crossover of the accelerometer tilt (0: gyro only)."
    validation:
      bounds<>: [0.0, 100.0]
  accel_gate:
    type: double
    default_value: 0.5
    description: "m/s^2, fuse the accelerometer only when | |f| - g | is at most this."
    validation:
      bounds<>: [0.001, 10.0]
  encoder_weights:
    type: double_array
    default_value: [1.0, 1.0, 1.0, 1.0]
    description: "inverse variances (left_base, left_motor, right_base, right_motor) of the closure projection."
    validation:
      fixed_size<>: [4]
      fivebar_ros::gt_elements: [0.0]
  future_tolerance:
    type: double
    default_value: 0.02
    description: "s, a stamp later than the node's clock plus this is rejected."
    validation:
      bounds<>: [0.0, 10.0]
  landing_tolerance:
    type: double
    default_value: 0.001
    description: "m, height of the far end of model link 2 at which the landing is declared."
    validation:
      bounds<>: [0.0, 0.05]
  velocity_window:
    type: int
    default_value: 25
    description: "samples of the position differentiator used when joint_states has no velocities."
    validation:
      bounds<>: [3, 1000]
  pair_by_stamp:
    type: bool
    default_value: false
    read_only: true
    description: "process joint_states and imu samples of equal stamp together (sim-time lockstep: deterministic; a repeated stamp re-publishes its estimate). Read at start."
  executor:
    type: string
    default_value: events
    read_only: true
    description: "rclpy executor of the process, read at start (fivebar_ros/nodes/run.py): events (rclpy's experimental EventsExecutor, the default: about half the CPU per message; safe on a signal's shutdown since the nodes handle SIGINT/SIGTERM themselves) or single (SingleThreadedExecutor); docs/realtime.md."
    validation:
      one_of<>: [[single, events]]
