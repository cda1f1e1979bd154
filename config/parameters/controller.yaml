# Parameters of the controller node (fivebar_ros/nodes/controller.py): the one source of their types,
# defaults, descriptions, ranges and checks. generate_parameter_library's YAML format (one node per
# file; validators `name<>: [args]`, fivebar_ros:: ones are the package's own, see
# fivebar_ros/parameters/rules.py). config/params.yaml and docs/parameters.md are generated from it:
#   python -m fivebar_ros.parameters.docgen
# Accepted sets are staged and swapped in at the start of the next control cycle, never half-way
# through a step; a set is also validated by ControlParams.validate and the supervisor (plan_file).
controller:
  strategy:
    type: string
    default_value: switching
    description: "switching: COG mode then shape mode (Sec. 3.4); cog / shape: one mode alone; auto: kappa from the energy margin; idle / passive: zero torque."
    validation:
      one_of<>: [[switching, cog, shape, passive, idle, auto]]
  kappa:
    type: double
    default_value: 0.8
    description: "dimensionless, COG mode: desired phi_G_ddot = kappa * phi_grav (Eq. 17); Sec. 5 uses 0.8."
    validation:
      bounds<>: [-5.0, 5.0]
  kp:
    type: double
    default_value: 100.0
    description: "1/s^2, shape-mode PD stiffness of Eq. (21) (critically damped at 10 rad/s with kd 20)."
    validation:
      bounds<>: [0.0, 10000.0]
  kd:
    type: double
    default_value: 20.0
    description: "1/s, shape-mode PD damping of Eq. (21)."
    validation:
      bounds<>: [0.0, 1000.0]
  theta_ref:
    type: double_array
    default_value: [5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172]
    description: "rad, shape reference theta1..theta4 (model labels of the case), default Sec. 4.1's (288, 108, 72, 72) deg."
    validation:
      fixed_size<>: [4]
  switch_phi_g:
    type: double
    default_value: 1.5707963267948966
    description: "rad (default pi/2), COG mode while phi_G - slope <= this (the COG angle from the horizontal, Sec. 3.4), shape mode after."
    validation:
      gt<>: [0.0]
      lt<>: [3.141592653589793]
  switch_delay:
    type: double
    default_value: 0.0
    description: "s, COG mode kept this long after phi_G first exceeds switch_phi_g."
    validation:
      bounds<>: [0.0, 10.0]
  cog_joint:
    type: int
    default_value: 2
    description: "theta index (1..4) whose acceleration COG mode fixes (2, theta2, in the paper)."
    validation:
      bounds<>: [1, 4]
  cog_kp:
    type: double
    default_value: 0.0
    description: "1/s^2, PD stiffness of the COG-mode joint toward cog_ref (0 with cog_kd 0: desired acceleration 0, the paper's simulation)."
    validation:
      bounds<>: [0.0, 10000.0]
  cog_kd:
    type: double
    default_value: 0.0
    description: "1/s, PD damping of the COG-mode joint."
    validation:
      bounds<>: [0.0, 1000.0]
  cog_ref:
    type: double
    default_value: 1.8849555921538759
    description: "rad, reference of the COG-mode joint (default 108 deg)."
    validation:
      bounds<>: [-6.283185307179586, 6.283185307179586]
  torque_limit:
    type: double_array
    default_value: [6.0, 6.0]
    description: "N m, per-actuator saturation (left_motor_joint, right_motor_joint, effort_command order); the default is the actuators' effort limit in config/devices.yaml, so that the saturation the status reports is the one the driver would otherwise apply silently."
    validation:
      fixed_size<>: [2]
      fivebar_ros::gt_elements: [0.0]
  cond_limit:
    type: double
    default_value: 200.0
    description: "above this condition number of M_G / M_S a step is singular (Sec. 4.3: damped fallback, FAULT_SINGULAR)."
    validation:
      gt<>: [1.0]
      lt_eq<>: [1.0e+09]
  input_timeout:
    type: double
    default_value: 0.05
    description: "s, a rolling_state older than this (header stamp), or stamped further than this in the future, is a fault: zero torque."
    validation:
      bounds<>: [0.001, 10.0]
  contact_case:
    type: string
    default_value: ""
    description: "'': the contact case from the estimator; otherwise a fixed case of config/cases.yaml."
    validation:
      fivebar_ros::contact_case_or_empty: []
  slope:
    type: double
    default_value: 0.0
    description: "rad, floor slope of the model (positive: rises in the rolling direction)."
    validation:
      bounds<>: [-1.5, 1.5]
  rate_hz:
    type: double
    default_value: 500.0
    description: "Hz, control rate (one step per timer period; holds 1000)."
    validation:
      bounds<>: [1.0, 2000.0]
  steps:
    type: int
    default_value: 1
    description: "rolling steps to roll: 1 holds (zero torque) after the first landing until ~/reset; N carries on in each new case's law after a landing, up to N steps."
    validation:
      bounds<>: [1, 1000]
  plan_file:
    type: string
    default_value: ""
    description: "'' or a plans file of fivebar-plan (config/plans.yaml): each case with a feasible plan runs the plan's law settings instead of these parameters' (validated on set: made for torque_limit, cond_limit, rate_hz, plan_mu)."
  plan_mu:
    type: double
    default_value: 0.6
    description: "dimensionless, the floor friction coefficient the plans must have been made for."
    validation:
      bounds<>: [0.001, 10.0]
  tracking:
    type: bool
    default_value: false
    description: "true: the feedback along the plans (time-varying LQR scheduled by phi_G, gains stored with plan_file's plans; docs/planner.md, Feedback along the plans): each planned step sends its reference torque plus the gains times the deviation from the planned state, then saturation; plans without stored gains run their law alone. false: the plans' laws alone. Needs plan_file."
  landing_hold:
    type: double
    default_value: 0.004
    description: "s, after the landing that ends the rolling sequence the law's last torque is held this long, then zero torque (HOLD). The estimator declares a landing with the vertex within its landing_tolerance of the floor, 1-2 ms before the touchdown at rolling speeds: zero torque reaching the joints in that last millisecond (a command path faster than 1-2 ms) asks the old pivot for more friction than the law's torque. 0: zero at once."
    validation:
      bounds<>: [0.0, 0.1]
  friction_limit:
    type: double
    default_value: 0.0
    description: "dimensionless, the floor guard: the largest |F_t|/F_n the law may ask of the floor, predicted in the controller's model from the state and the torque; after saturation the torque sent is the one closest to the law's that keeps it (and normal_force_min), within torque_limit (docs/nodes.md, The floor guard). Set it below the floor's measured friction coefficient, by the model's error: 0.4 on the uncertainty set's floors of 0.45-0.8. 0: no guard (the law's torque as it is)."
    validation:
      bounds<>: [0.0, 2.0]
  normal_force_min:
    type: double
    default_value: 0.0
    description: "N, with friction_limit: the least normal force the law may leave on the pivot (the floor guard). 0: only that the floor pushes."
    validation:
      bounds<>: [0.0, 100.0]
  lying_phi_tolerance:
    type: double
    default_value: 0.0001
    description: "rad, the floor guard: with phi within this of 0 and its rate within lying_rate_tolerance the floor link may be lying, and each torque is judged in the contact it makes (on the pivot if it would lift the floor link, else lying). It must cover the error of the estimator's phi while the robot lies: in the suite on a sampled robot an offset of 3.5-8 mrad (the nominal lengths against the robot's) and a tick-to-tick jitter of about 5 mrad (the encoders' counts), so 0.02 there; exact offline. Too narrow, the judgment flips between lying and pivot from tick to tick and the command chatters; wider than needed, a released pivot coming back down is taken for lying."
    validation:
      bounds<>: [0.0, 0.1]
  lying_rate_tolerance:
    type: double
    default_value: 0.01
    description: "rad/s, the floor guard: see lying_phi_tolerance (a lying robot's phi rate is the gyro's noise, about 0.004 rad/s rms; a released pivot rises at 0.05-0.2 rad/s)."
    validation:
      bounds<>: [0.0, 1.0]
  landing_horizon:
    type: double
    default_value: 0.0
    description: "s, with friction_limit, for a rolling sequence: within this of the predicted landing (the landing vertex's height over its descent rate) the torque sent also keeps the floor guard's limits on the next pivot after the impact, as the impact map predicts it from the state (docs/nodes.md, The landing guard). A command reaches the joints a loop latency after its sample, so the last commands of a step arrive on the new pivot; the horizon must cover that latency with its jitter (0.03 on the uncertainty set's robots). Where no torque keeps both, the floor guard's for the current pivot is sent. 0: off."
    validation:
      bounds<>: [0.0, 0.05]
  start_rate:
    type: double
    default_value: 0.2
    description: "rad/s, the law of a rolling sequence starts at the first rolling_state with |phi_dot| >= this (the robot pushed or let go rolling); before it the controller sends zero torque (IDLE), so that a robot held still is not driven against the hand and the commands in flight when it is let go are not ones made on a standstill. Once started the sequence runs on through its landings; ~/reset waits again. At rest phi_dot is the gyro's noise (about 0.004 rad/s rms at 500 Hz); the Sec. 4.1 push is 1.19 rad/s. 0: the law from the first cycle."
    validation:
      bounds<>: [0.0, 10.0]
  trigger:
    type: string
    default_value: timer
    read_only: true
    description: "timer: a cycle per rate_hz period (the robot); input: a cycle per new rolling_state, stamped with its stamp (sim-time lockstep, fivebar-trial --clock sim). Read at start."
    validation:
      one_of<>: [[timer, input]]
  autostart:
    type: bool
    default_value: false
    read_only: true
    description: "configure and activate at start (main); false on the robot, the tests and trials pass autostart:=true. Read once, at start."
  executor:
    type: string
    default_value: events
    read_only: true
    description: "rclpy executor of the process, read at start (fivebar_ros/nodes/run.py): events (rclpy's experimental EventsExecutor, the default: about half the CPU per message; safe on a signal's shutdown since the nodes handle SIGINT/SIGTERM themselves) or single (SingleThreadedExecutor); docs/realtime.md."
    validation:
      one_of<>: [[single, events]]
