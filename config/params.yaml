# Parameters of the fivebar_ros node suite, loaded with `--ros-args --params-file config/params.yaml`
# (fivebar-trial, launch/bringup.launch.py, the integration tests). One section per node name.
# Units: SI, angles in rad. Each node's parameters are described (descriptors) and validated on set.

mock_driver:
  ros__parameters:
    # Sec. 4.1 initial state, case A model labels: theta (288, 108, 72, 72) deg, phi 20 deg,
    # phi_dot 68 deg/s (applied at release, after the start freeze; see fivebar_ros/nodes/mock_driver.py)
    initial_theta: [5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172]
    initial_theta_dot: [0.0, 0.0, 0.0, 0.0]
    initial_phi: 0.3490658503988659
    initial_phi_dot: 1.1868238913561442
    contact_case: "A"
    slope: 0.0
    encoder_counts: 4096                # counts/rev (0: no quantisation)
    gyro_noise_density: 2.4e-4          # rad/s/sqrt(Hz) (BMI088-class MEMS gyro, 0.014 deg/s/sqrt(Hz))
    gyro_bias: 0.005                    # rad/s (0.29 deg/s), for the estimator to estimate at rest
    gyro_range: 34.9                    # rad/s (2000 deg/s), as config/devices.yaml
    sensor_latency: 0.0                 # s
    dropout_probability: 0.0
    physics_rate_hz: 1000.0
    publish_rate_hz: 500.0
    command_timeout: 0.020              # s, as the real driver (config/devices.yaml)
    torque_limit: [6.0, 6.0]            # N m, as the actuators' limits in config/devices.yaml
    seed: 0
    autostart: false                    # fivebar-trial and the tests pass autostart:=true
    start_delay: 1.5                    # s frozen after activation (the estimator needs 1 s at rest)
    wait_for_release: false             # fivebar-trial: true, and it calls ~/release when all is ready
    diagnostics_period: 1.0             # s
    clock: "thread"                     # thread (dedicated loop, default) | timers (rclpy timers)
    realtime_priority: 0                # SCHED_FIFO of the clock thread (0: off); fivebar-trial uses chrt -f
    lockstep: false                     # simulated time: publish /clock, advance a tick only when its command
                                        # has arrived (fivebar-trial --clock sim sets true; docs/architecture.md)
    lockstep_timeout: 0.5               # s of wall time a lockstep tick waits for its command, then advances
    allow_unstamped_commands: false     # accept effort_command with a zero stamp (as the driver)
    plant: "pinocchio"                  # pinocchio: the pinned-pivot model | mujoco: floor contact (slip, impacts)

controller:
  ros__parameters:
    # fivebar_ros/nodes/controller.py; live sets take effect at the next cycle boundary.
    strategy: "switching"               # switching | cog | shape | idle | passive (idle, passive: zero torque)
    kappa: 0.8                          # COG mode: desired phi_G_ddot = kappa * phi_grav (Eq. 17); Sec. 5 uses 0.8
    kp: 100.0                           # 1/s^2, shape-mode PD of Eq. (21) (critically damped at 10 rad/s)
    kd: 20.0                            # 1/s
    theta_ref: [5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172]  # rad, (288, 108, 72, 72) deg
    switch_phi_g: 1.5707963267948966    # rad (pi/2): COG mode while phi_G - slope <= this (Sec. 3.4; from the horizontal)
    switch_delay: 0.0                   # s
    cog_joint: 2                        # theta index whose acceleration COG mode fixes (theta2, the paper)
    cog_kp: 0.0                         # 1/s^2 (0, 0: desired acceleration 0, the paper's simulation)
    cog_kd: 0.0                         # 1/s
    cog_ref: 1.8849555921538759         # rad (108 deg)
    torque_limit: [6.0, 6.0]            # N m per actuator (left_motor_joint, right_motor_joint), = devices.yaml
    cond_limit: 200.0                   # Sec. 4.3: above this M_G / M_S is singular (damped fallback)
    input_timeout: 0.05                 # s, rolling_state older than this: zero torque, FAULT
    contact_case: ""                    # "": from the estimator; otherwise a fixed case of cases.yaml
    slope: 0.0                          # rad, floor slope of the model
    rate_hz: 500.0                      # Hz (holds 1000)
    steps: 1                            # rolling steps: 1 = HOLD after the first landing; N = carry on, N steps
    plan_file: ""                       # "" or fivebar-plan's plans file: each planned case runs its plan
    plan_mu: 0.6                        # the floor friction the plans must have been made for
    trigger: "timer"                    # timer: a cycle per rate_hz period (the robot); input: a cycle per
                                        # rolling_state (fivebar-trial --clock sim, lockstep)
    autostart: false                    # configure + activate at start; the tests and trials pass autostart:=true

driver:
  ros__parameters:
    # fivebar_ros/nodes/driver.py; every value is read at the next configure (a set while configured
    # is validated and stored). Timing defaults as config/devices.yaml's driver section.
    can_interface: "socketcan"          # python-can interface (tests and demos: virtual; never udp_multicast)
    can_channel: "can0"
    bitrate: 1000000                    # bit/s, bus-budget basis (socketcan: set with ip link ... bitrate)
    device_table: ""                    # "": the installed config/devices.yaml
    command_timeout: 0.020              # s, watchdog: no fresh effort_command -> zero torque (>= 1 period)
    device_timeout: 0.100               # s, a device silent this long while enabled: latched fault (>= 2 periods)
    auto_recover: false                 # bus-off recovery with backoff without ~/recover
    control_rate_hz: 500.0              # Hz, watchdog tick and bus budget
    diagnostics_period: 1.0             # s (/diagnostics also on change, at most every 50 ms)
    allow_unstamped_commands: false     # accept effort_command with a zero stamp
    realtime_priority: 0                # SCHED_FIFO of the tick and reader threads (0: off)
    autostart: false                    # configure + activate at start; the tests and trials pass autostart:=true

estimator:
  ros__parameters:
    # fivebar_ros/nodes/estimator.py; contact_case, phi0, bias_samples and gyro_bias re-initialise it.
    contact_case: "A"                   # contact case at start (config/cases.yaml)
    phi0: 0.0                           # rad, phi of the resting robot at start (flat on its floor link);
                                        # fivebar-trial and the launch file set it to the mock's initial_phi
    closure_tolerance: 0.003            # m, measured loop-closure residual above this: invalid (slipped encoder)
    max_sample_gap: 0.1                 # s, a larger gap between samples of one input is invalid, and a gyro
                                        # gap loses phi until re-initialised. 0.1 rides out the scheduling
                                        # stalls of a loaded non-real-time 2-core machine running the whole
                                        # suite (gaps of 21-62 ms seen); the gyro is integrated across a gap
                                        # by the trapezoid rule, error <= gap^3 |d3 phi/dt3|max / 12 (0.2 deg
                                        # at 50 rad/s^3 over 0.1 s). With the robot's driver 0.01-0.02 is tighter.
    gyro_saturation: 34.90658503988659  # rad/s (2000 deg/s), the gyro's full scale (config/devices.yaml)
    bias_samples: 500                   # gyro samples averaged at rest for the bias (0: use gyro_bias)
    gyro_bias: 0.0                      # rad/s, used when bias_samples is 0
    accel_gain: 0.2                     # 1/s, complementary-filter crossover of the accelerometer tilt (0: gyro only)
    accel_gate: 0.5                     # m/s^2, fuse the accelerometer only when | |f| - g | <= this
    encoder_weights: [1.0, 1.0, 1.0, 1.0]  # inverse variances (left_base, left_motor, right_base, right_motor)
    future_tolerance: 0.02              # s, stamps later than now + this are rejected
    landing_tolerance: 0.001            # m, height of link 2's far end at which the landing is declared
    velocity_window: 25                 # samples of the differentiator when joint_states has no velocities
    pair_by_stamp: false                # process joint_states and imu of equal stamp together (sim-time lockstep)
