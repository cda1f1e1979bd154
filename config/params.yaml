# Parameters of the fivebar_ros node suite, loaded with `--ros-args --params-file config/params.yaml`
# (fivebar-trial, launch/bringup.launch.py, the integration tests). One section per node name.
# GENERATED from config/parameters/<node>.yaml by `python -m fivebar_ros.parameters.docgen`: edit the schema
# and regenerate (test/test_parameters.py fails when this file is stale). Every value is the node's
# default; docs/parameters.md has the ranges and rules. Units: SI, angles in rad.

mock_driver:
  ros__parameters:
    # rad, initial model joint angles theta1..theta4 of contact_case (default Sec. 4.1: 288, 108,
    # 72, 72 deg); must close the loop. At configure.
    initial_theta: [5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172]
    # rad/s, initial theta1..theta4 rates, applied at release. At configure.
    initial_theta_dot: [0.0, 0.0, 0.0, 0.0]
    # rad, initial angle of the floor link (default Sec. 4.1: 20 deg). At configure.
    initial_phi: 0.3490658503988659
    # rad/s, initial phi rate applied at release, after the start freeze (default Sec. 4.1: 68
    # deg/s). At configure.
    initial_phi_dot: 1.1868238913561442
    # initial contact case (config/cases.yaml). At configure.
    contact_case: "A"
    # rad, floor slope (positive: gravity pulls along +x of the floor frame). At configure.
    slope: 0.0
    # encoder counts per revolution for position quantisation (0: off).
    encoder_counts: 4096
    # rad, per encoder (config/robot.yaml's encoder_joints order: left_base_joint, left_motor_joint,
    # right_base_joint, right_motor_joint), added to each reading as the CAN driver's device table
    # adds its offset: the calibration's result (fivebar-calibrate) for a plant whose encoder zeros
    # are off (plant_config). Applies at the next reading.
    encoder_offsets: [0.0, 0.0, 0.0, 0.0]
    # readings per rad/s, each gyro reading is divided by it as the CAN driver's device table
    # divides by its scale: the calibration's result (fivebar-calibrate --gyro --roll-cases) for a
    # plant whose gyro scale is off (plant_config). Applies at the next reading.
    gyro_scale: 1.0
    # joint N m per N m of each motor's reading (config/robot.yaml's actuated_joints order): each
    # command is divided by it and each motor's own torque reading multiplied by it, as the CAN
    # driver's device table does with its torque_gain: the identification's result (fivebar-identify
    # --devices-out) for a plant whose motors' torque gains are off (plant_config). Applies at the
    # next command.
    torque_gains: [1.0, 1.0]
    # rad/s/sqrt(Hz), gyro white-noise density (BMI088-class MEMS gyro: 0.014 deg/s/sqrt(Hz));
    # per-sample standard deviation: fivebar_ros.model.sensors.white_noise_sigma at publish_rate_hz.
    gyro_noise_density: 0.00024
    # rad/s (0.29 deg/s), constant gyro bias added to the true rate, for the estimator to estimate
    # at rest.
    gyro_bias: 0.005
    # rad/s (2000 deg/s, as config/devices.yaml), gyro full scale: readings are clipped to
    # +-gyro_range.
    gyro_range: 34.9
    # s, age of the published sample relative to its stamp (resolution: one publish period).
    sensor_latency: 0.0
    # probability that a joint_states or imu message is dropped (each independently).
    dropout_probability: 0.0
    # Hz, plant integration rate. At configure.
    physics_rate_hz: 1000.0
    # Hz, joint_states / imu / ground_truth rate, at most physics_rate_hz. At configure.
    publish_rate_hz: 500.0
    # s, watchdog: an actuator without a fresh command this long gets zero torque (as the real
    # driver, config/devices.yaml).
    command_timeout: 0.02
    # N m, per actuator (left_motor_joint, right_motor_joint): applied torques are clamped; the
    # default is the actuators' effort limit in config/devices.yaml.
    torque_limit: [6.0, 6.0]
    # seed of the noise and dropout generator. At configure.
    seed: 0
    # configure and activate at start; the tests and fivebar-trial pass autostart:=true. Read once,
    # at start.
    autostart: false
    # s the plant stays frozen at its initial pose (zero rates) after activation: the estimator
    # needs bias_samples gyro samples at rest (1 s at 500 Hz). At activate.
    start_delay: 1.5
    # stay frozen until ~/release is called (and start_delay has passed); fivebar-trial sets it true
    # and calls ~/release when all is ready. At activate.
    wait_for_release: false
    # s between /diagnostics messages. At configure.
    diagnostics_period: 1.0
    # what runs the physics and publish ticks: thread (a dedicated loop on absolute deadlines) or
    # timers (two rclpy timers on the node's executor). At configure.
    clock: "thread"
    # SCHED_FIFO priority of the clock thread (clock thread; 0: normal scheduling; needs
    # CAP_SYS_NICE, else a warning and normal scheduling; fivebar-trial uses chrt -f instead). At
    # configure.
    realtime_priority: 0
    # simulated time in lockstep: publish /clock, and advance one publish period only when the
    # effort_command stamped with the newest sensor sample's stamp has arrived (or after
    # lockstep_timeout); fivebar-trial --clock sim sets it (docs/architecture.md). Needs clock
    # thread. At configure.
    lockstep: false
    # s of wall time a lockstep tick waits for its command before it advances with what the watchdog
    # allows (counted, WARN on /diagnostics); before the first command the tick's sample is re-sent
    # at this interval instead.
    lockstep_timeout: 0.5
    # accept effort_command with a zero stamp (as the driver's parameter).
    allow_unstamped_commands: false
    # the simulated robot: pinocchio (the pinned-pivot model of the offline simulator) or mujoco
    # (floor contact with friction: slip, lift-off and landing impacts;
    # fivebar_ros.sim.mujoco_plant). At configure.
    plant: "pinocchio"
    # a plant directory (fivebar_ros.model.plant_description: robot.yaml for the plant's rigid-body
    # parameters, plant.yaml for its actuator, joint, sensor, floor and latency errors; entries left
    # out are nominal) for a simulated robot that differs from the controller's model; empty: the
    # nominal robot of config/robot.yaml. The sensors add the encoder offsets and the gyro scale and
    # bias (on top of gyro_bias) and the latency (on top of sensor_latency), the motors apply the
    # torque gains and the command latency, the plant's joints have its friction, the MuJoCo floor
    # takes mu. A path relative to the node's working directory, or absolute. At configure.
    plant_config: ""
    # what joint_states' effort of a motor reports: joint (the torque on the joint, the
    # plant_config's torque gain applied) or motor (the motor's own torque estimate, its current
    # times the nominal torque constant: the commanded torque after the command latency, before the
    # gain; a torque gain then stays hidden from the readings, as on the robot, and identification
    # can find it). At configure.
    effort_feedback: "joint"
    # rclpy executor of the process, read at start (fivebar_ros/nodes/run.py): events (rclpy's
    # experimental EventsExecutor, the default: about half the CPU per message; safe on a signal's
    # shutdown since the nodes handle SIGINT/SIGTERM themselves) or single (SingleThreadedExecutor);
    # docs/realtime.md.
    executor: "events"

controller:
  ros__parameters:
    # switching: COG mode then shape mode (Sec. 3.4); cog / shape: one mode alone; auto: kappa from
    # the energy margin; idle / passive: zero torque.
    strategy: "switching"
    # dimensionless, COG mode: desired phi_G_ddot = kappa * phi_grav (Eq. 17); Sec. 5 uses 0.8.
    kappa: 0.8
    # 1/s^2, shape-mode PD stiffness of Eq. (21) (critically damped at 10 rad/s with kd 20).
    kp: 100.0
    # 1/s, shape-mode PD damping of Eq. (21).
    kd: 20.0
    # rad, shape reference theta1..theta4 (model labels of the case), default Sec. 4.1's (288, 108,
    # 72, 72) deg.
    theta_ref: [5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172]
    # rad (default pi/2), COG mode while phi_G - slope <= this (the COG angle from the horizontal,
    # Sec. 3.4), shape mode after.
    switch_phi_g: 1.5707963267948966
    # s, COG mode kept this long after phi_G first exceeds switch_phi_g.
    switch_delay: 0.0
    # theta index (1..4) whose acceleration COG mode fixes (2, theta2, in the paper).
    cog_joint: 2
    # 1/s^2, PD stiffness of the COG-mode joint toward cog_ref (0 with cog_kd 0: desired
    # acceleration 0, the paper's simulation).
    cog_kp: 0.0
    # 1/s, PD damping of the COG-mode joint.
    cog_kd: 0.0
    # rad, reference of the COG-mode joint (default 108 deg).
    cog_ref: 1.8849555921538759
    # N m, per-actuator saturation (left_motor_joint, right_motor_joint, effort_command order); the
    # default is the actuators' effort limit in config/devices.yaml, so that the saturation the
    # status reports is the one the driver would otherwise apply silently.
    torque_limit: [6.0, 6.0]
    # above this condition number of M_G / M_S a step is singular (Sec. 4.3: damped fallback,
    # FAULT_SINGULAR).
    cond_limit: 200.0
    # s, a rolling_state older than this (header stamp), or stamped further than this in the future,
    # is a fault: zero torque.
    input_timeout: 0.05
    # '': the contact case from the estimator; otherwise a fixed case of config/cases.yaml.
    contact_case: ""
    # rad, floor slope of the model (positive: rises in the rolling direction).
    slope: 0.0
    # Hz, control rate (one step per timer period; holds 1000).
    rate_hz: 500.0
    # rolling steps to roll: 1 holds (zero torque) after the first landing until ~/reset; N carries
    # on in each new case's law after a landing, up to N steps.
    steps: 1
    # '' or a plans file of fivebar-plan (config/plans.yaml): each case with a feasible plan runs
    # the plan's law settings instead of these parameters' (validated on set: made for torque_limit,
    # cond_limit, rate_hz, plan_mu).
    plan_file: ""
    # dimensionless, the floor friction coefficient the plans must have been made for.
    plan_mu: 0.6
    # true: the feedback along the plans (time-varying LQR scheduled by phi_G, gains stored with
    # plan_file's plans; docs/planner.md, Feedback along the plans): each planned step sends its
    # reference torque plus the gains times the deviation from the planned state, then saturation;
    # plans without stored gains run their law alone. false: the plans' laws alone. Needs plan_file.
    tracking: false
    # s, after the landing that ends the rolling sequence the law's last torque is held this long,
    # then zero torque (HOLD). The estimator declares a landing with the vertex within its
    # landing_tolerance of the floor, 1-2 ms before the touchdown at rolling speeds: zero torque
    # reaching the joints in that last millisecond (a command path faster than 1-2 ms) asks the old
    # pivot for more friction than the law's torque. 0: zero at once.
    landing_hold: 0.004
    # dimensionless, the floor guard: the largest |F_t|/F_n the law may ask of the floor, predicted
    # in the controller's model from the state and the torque; after saturation the torque sent is
    # the one closest to the law's that keeps it (and normal_force_min), within torque_limit
    # (docs/nodes.md, The floor guard). Set it below the floor's measured friction coefficient, by
    # the model's error: 0.4 on the uncertainty set's floors of 0.45-0.8. 0: no guard (the law's
    # torque as it is).
    friction_limit: 0.0
    # N, with friction_limit: the least normal force the law may leave on the pivot (the floor
    # guard). 0: only that the floor pushes.
    normal_force_min: 0.0
    # rad, the floor guard: with phi within this of 0 and its rate within lying_rate_tolerance the
    # floor link may be lying, and each torque is judged in the contact it makes (on the pivot if it
    # would lift the floor link, else lying). It must cover the error of the estimator's phi while
    # the robot lies: in the suite on a sampled robot an offset of 3.5-8 mrad (the nominal lengths
    # against the robot's) and a tick-to-tick jitter of about 5 mrad (the encoders' counts), so 0.02
    # there; exact offline. Too narrow, the judgment flips between lying and pivot from tick to tick
    # and the command chatters; wider than needed, a released pivot coming back down is taken for
    # lying.
    lying_phi_tolerance: 0.0001
    # rad/s, the floor guard: see lying_phi_tolerance (a lying robot's phi rate is the gyro's noise,
    # about 0.004 rad/s rms; a released pivot rises at 0.05-0.2 rad/s).
    lying_rate_tolerance: 0.01
    # s, with friction_limit, for a rolling sequence: within this of the predicted landing (the
    # landing vertex's height over its descent rate) the torque sent also keeps the floor guard's
    # limits on the next pivot after the impact, as the impact map predicts it from the state
    # (docs/nodes.md, The landing guard). A command reaches the joints a loop latency after its
    # sample, so the last commands of a step arrive on the new pivot; the horizon must cover that
    # latency with its jitter (0.03 on the uncertainty set's robots). Where no torque keeps both,
    # the floor guard's for the current pivot is sent. 0: off.
    landing_horizon: 0.0
    # rad/s, the law of a rolling sequence starts at the first rolling_state with |phi_dot| >= this
    # (the robot pushed or let go rolling); before it the controller sends zero torque (IDLE), so
    # that a robot held still is not driven against the hand and the commands in flight when it is
    # let go are not ones made on a standstill. Once started the sequence runs on through its
    # landings; ~/reset waits again. At rest phi_dot is the gyro's noise (about 0.004 rad/s rms at
    # 500 Hz); the Sec. 4.1 push is 1.19 rad/s. 0: the law from the first cycle.
    start_rate: 0.2
    # timer: a cycle per rate_hz period (the robot); input: a cycle per new rolling_state, stamped
    # with its stamp (sim-time lockstep, fivebar-trial --clock sim). Read at start.
    trigger: "timer"
    # configure and activate at start (main); false on the robot, the tests and trials pass
    # autostart:=true. Read once, at start.
    autostart: false
    # rclpy executor of the process, read at start (fivebar_ros/nodes/run.py): events (rclpy's
    # experimental EventsExecutor, the default: about half the CPU per message; safe on a signal's
    # shutdown since the nodes handle SIGINT/SIGTERM themselves) or single (SingleThreadedExecutor);
    # docs/realtime.md.
    executor: "events"

driver:
  ros__parameters:
    # python-can interface (socketcan on the robot; virtual in tests and demos; never
    # udp_multicast). At configure.
    can_interface: "socketcan"
    # python-can channel, e.g. can0. At configure.
    can_channel: "can0"
    # bit/s, the bus budget's basis (socketcan: the interface's bitrate is set with ip link ...
    # bitrate; this only feeds the budget). At configure.
    bitrate: 1000000
    # path of the device table YAML; empty: the installed config/devices.yaml. At configure.
    device_table: ""
    # s, watchdog: an actuator without a fresh effort_command this long gets zero torque (at least
    # one control period; config/devices.yaml's driver section). At configure.
    command_timeout: 0.02
    # s, a device silent this long while enabled is a latched fault (at least two control periods).
    # At configure.
    device_timeout: 0.1
    # recover from bus-off with exponential backoff, without a ~/recover call. At configure.
    auto_recover: false
    # Hz, watchdog tick rate and bus-budget basis. At configure.
    control_rate_hz: 500.0
    # s between periodic /diagnostics messages (also on change, at most every 50 ms). At configure.
    diagnostics_period: 1.0
    # accept effort_command messages with a zero stamp. At configure.
    allow_unstamped_commands: false
    # SCHED_FIFO priority of the tick and reader threads (0: normal scheduling; needs CAP_SYS_NICE
    # or an rtprio limit). At configure.
    realtime_priority: 0
    # no reader or tick thread: the owner calls DriverNode.step() once per control period (received
    # frames, then the tick, at the node clock's time), for lockstep with a stepped CAN emulator on
    # simulated time (use_sim_time) or a log fed through a virtual bus. At configure.
    stepped: false
    # path of a raw CAN log (python-can can.Logger: .blf, .asc or candump .log) of every frame the
    # driver sends and receives, stamped with the driver's clock; empty: none. At configure.
    can_log: ""
    # path of a raw CAN log (can_log) whose received frames the driver replays through its virtual
    # bus in stepped mode, each at its recorded receive time (needs stepped:=true, can_interface
    # virtual, use_sim_time); empty: none. At configure.
    replay_log: ""
    # configure and activate at start (main); false on the robot, the tests and trials pass
    # autostart:=true. Read once, at start.
    autostart: false
    # rclpy executor of the process, read at start (fivebar_ros/nodes/run.py): events (rclpy's
    # experimental EventsExecutor, the default: about half the CPU per message; safe on a signal's
    # shutdown since the nodes handle SIGINT/SIGTERM themselves) or single (SingleThreadedExecutor);
    # docs/realtime.md.
    executor: "events"

estimator:
  ros__parameters:
    # contact case at start (config/cases.yaml). Setting it re-initialises.
    contact_case: "A"
    # rad, phi of the resting robot at start (0: flat on its floor link); fivebar-trial and the
    # launch file set it to the mock's initial_phi. Setting it re-initialises.
    phi0: 0.0
    # m, largest measured loop-closure residual of the encoder angles still valid (above: invalid,
    # e.g. a slipped encoder).
    closure_tolerance: 0.003
    # s, largest gap between samples of one input, and the largest gyro extrapolation; a larger gyro
    # gap loses phi until re-initialised. 0.1 rides out the scheduling stalls of a loaded
    # non-real-time 2-core machine running the whole suite (gaps of 21-62 ms seen); the gyro is
    # integrated across a gap by the trapezoid rule, error <= gap^3 |d3 phi/dt3|max / 12 (0.2 deg at
    # 50 rad/s^3 over 0.1 s). With the robot's driver 0.01-0.02 is tighter (0.01 is the ROS-free
    # Estimator's own default, for exact offline stamps).
    max_sample_gap: 0.1
    # rad/s, gyro full scale (2000 deg/s, config/devices.yaml); |rate| at or above it loses phi
    # until re-initialised.
    gyro_saturation: 34.90658503988659
    # gyro samples averaged at rest for the bias (0: use gyro_bias). Setting it re-initialises.
    bias_samples: 500
    # rad/s, gyro bias used when bias_samples is 0. Setting it re-initialises.
    gyro_bias: 0.0
    # 1/s, complementary-filter crossover of the accelerometer tilt (0: gyro only).
    accel_gain: 0.2
    # m/s^2, fuse the accelerometer only when | |f| - g | is at most this.
    accel_gate: 0.5
    # inverse variances (left_base, left_motor, right_base, right_motor) of the closure projection.
    encoder_weights: [1.0, 1.0, 1.0, 1.0]
    # s, a stamp later than the node's clock plus this is rejected.
    future_tolerance: 0.02
    # m, height of the far end of model link 2 at which the landing is declared.
    landing_tolerance: 0.001
    # samples of the position differentiator used when joint_states has no velocities.
    velocity_window: 25
    # process joint_states and imu samples of equal stamp together (sim-time lockstep:
    # deterministic; a repeated stamp re-publishes its estimate). Read at start.
    pair_by_stamp: false
    # rclpy executor of the process, read at start (fivebar_ros/nodes/run.py): events (rclpy's
    # experimental EventsExecutor, the default: about half the CPU per message; safe on a signal's
    # shutdown since the nodes handle SIGINT/SIGTERM themselves) or single (SingleThreadedExecutor);
    # docs/realtime.md.
    executor: "events"
