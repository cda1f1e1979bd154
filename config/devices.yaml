# Device table of the fivebar CAN bus. Loaded and validated by
# fivebar_ros/can/devices.py; every error names the key and the bad value.
#
# Conventions (device = what goes over the bus, joint = the physical joint of docs/architecture.md):
#   joint position = direction * device position / gear_ratio + offset        [rad]
#   joint velocity = direction * device velocity / gear_ratio                 [rad/s]
#   joint effort   = direction * device torque * gear_ratio * torque_gain     [N.m]
#   device torque  = direction * joint effort / (gear_ratio * torque_gain)    [N.m]
#   gyro rate      = (direction * device rate - bias) / scale                 [rad/s]
# gear_ratio is an EXTERNAL reduction between the device shaft and the joint (1.0 for actuators
# whose protocol already reports the output shaft, e.g. T-Motor AK in MIT mode).
# direction and offset are per-robot calibration: check each joint's sign and zero on the robot
# before the first enable (the defaults below are +1 and 0). An actuator's torque_gain (default 1.0)
# is the joint torque it applies per N.m its own torque reading says: its torque constant against the
# data sheet's, measured by fivebar-identify --devices-out (a motor's spread is several percent).
# limits are joint-side and enforced by the driver on every command, whatever the controller sends:
#   effort: |effort| <= effort [N.m]; position: [min, max] rad and velocity: |v| <= velocity rad/s
#   only remove torque that would push further out of the range (restoring torque passes).
# CAN ids are 11-bit; for protocol fivebar_dbc they must be frames of config/fivebar.dbc of the
# matching kind (<Device>_<Kind>).

bus:
  interface: socketcan
  channel: can0
  bitrate: 1000000          # bit/s, classic CAN

driver:
  control_rate: 500.0       # Hz, one TorqueCommand per actuator per period (bus budget basis)
  command_timeout: 0.020    # s, host watchdog: no fresh effort_command -> zero torque
  device_timeout: 0.100     # s, a device silent this long is a fault that zeroes every actuator
  device_command_timeout: 0.050  # s, device-side watchdog written by TimeoutConfig (0 disables)
  auto_recover: false       # bus-off recovery without ~/recover
  recover_backoff_initial: 0.1   # s, first auto-recover delay, doubled per failed attempt
  recover_backoff_max: 5.0       # s
  # The receive check (docs/can_protocol.md): is a well-formed frame on a receive id the device's own?
  integrity:
    max_lost_frames: 3        # a DBC counter may skip this many values (lost frames); more: sequence error
    position_margin: 0.1      # rad, added to plausible.velocity * dt: receive times bunch after a stall of the
                              # reader (and the emulator catches up with 5 periods at once): 10 rad/s over 10 ms
    velocity_margin: 0.5      # rad/s, added to the velocity bounds
    effort_margin: 0.5        # N.m, added to the effort bound
    fault_frames: 4           # rejected frames of one device within fault_window latch a fault
    fault_window: 0.02        # s
    confirm_frames: 2         # frames in a row that must pass after a rejection before values are used

devices:
  left_motor:
    kind: actuator
    protocol: fivebar_dbc
    joint: left_motor_joint
    can_ids: {control: 0x011, command: 0x021, timeout_config: 0x031, feedback: 0x101, heartbeat: 0x701}
    direction: 1
    offset: 0.0             # rad
    gear_ratio: 1.0
    torque_gain: 1.0        # joint N.m per N.m of the motor's reading (fivebar-identify --devices-out)
    limits: {effort: 6.0, position: [-6.3, 6.3], velocity: 30.0}
    plausible: {velocity: 60.0, effort: 6.0}   # joint side: the physics a reading must respect
  right_motor:
    kind: actuator
    protocol: fivebar_dbc
    joint: right_motor_joint
    can_ids: {control: 0x012, command: 0x022, timeout_config: 0x032, feedback: 0x102, heartbeat: 0x702}
    direction: 1
    offset: 0.0
    gear_ratio: 1.0
    torque_gain: 1.0        # joint N.m per N.m of the motor's reading (fivebar-identify --devices-out)
    limits: {effort: 6.0, position: [-6.3, 6.3], velocity: 30.0}
    plausible: {velocity: 60.0, effort: 6.0}
  left_base_encoder:
    kind: encoder
    protocol: fivebar_dbc
    joint: left_base_joint
    can_ids: {control: 0x013, feedback: 0x103, heartbeat: 0x703}
    direction: 1
    offset: 0.0
    gear_ratio: 1.0
    plausible: {velocity: 60.0}  # rad/s: |velocity| and the position step per second
  right_base_encoder:
    kind: encoder
    protocol: fivebar_dbc
    joint: right_base_joint
    can_ids: {control: 0x014, feedback: 0x104, heartbeat: 0x704}
    direction: 1
    offset: 0.0
    gear_ratio: 1.0
    plausible: {velocity: 60.0}
  gyro:
    kind: gyro
    protocol: fivebar_dbc
    link: base_link
    can_ids: {control: 0x015, rate: 0x125, heartbeat: 0x705}
    direction: 1            # +1: device z = base_link z (counter-clockwise positive, front view)
    bias: 0.0               # the reading at rest (device units, after the direction sign), subtracted
    scale: 1.0              # > 0, device units per rad/s (fivebar-calibrate --gyro --roll-cases finds it)
    rate_range: 34.9        # device units (rad/s at scale 1; 2000 deg/s); |device rate| >= rate_range: saturated
    plausible: {velocity: 34.9, acceleration: 2000.0}  # |rate| rad/s; |rate| grows <= 2000 rad/s^2 (falls: any)
    # sensor_msgs/Imu angular_velocity_covariance, row-major 3x3 (or 3 diagonal values), (rad/s)^2.
    # Only z is measured: x and y are published as 0 with a large variance. orientation_covariance[0]
    # is -1 (no orientation) and linear acceleration is not measured.
    angular_velocity_covariance: [1.0e+3, 1.0e+3, 4.0e-6]

# The same two actuators on the MIT mini-cheetah protocol (T-Motor AK in MIT mode), for reference:
# replace the two actuator entries above with
#   left_motor:
#     kind: actuator
#     protocol: mit
#     mit_model: AK80-9       # a key of config/mit_models.yaml, matching the motor's firmware
#     joint: left_motor_joint
#     can_ids: {command: 0x001, reply: 0x000}   # reply: the firmware's CAN_MASTER id; data[0] = command id
#     direction: 1
#     offset: 0.0
#     gear_ratio: 1.0
#     limits: {effort: 6.0, position: [-6.3, 6.3], velocity: 30.0}
#   right_motor: the same with joint right_motor_joint and can_ids {command: 0x002, reply: 0x000}.
# MIT devices have no heartbeat and no CAN-settable device-side timeout; they reply to each command.
