# MIT mini-cheetah protocol ranges per actuator model (T-Motor AK / CubeMars).
#
# The MIT protocol scales every quantity linearly into an unsigned integer over [min, max]
# (16 bits position, 12 bits velocity, kp, kd, torque; fivebar_ros/can/mit.py), so host and
# firmware must use the SAME ranges or every value is silently wrong. The ranges are set in the
# actuator firmware and have changed between firmware versions: check yours (the CubeMars/T-Motor
# manual of your firmware, or R-Link / the upper-computer tool) before using a model here.
#
# Units: p rad, v rad/s, t N.m (at the actuator output shaft, after its internal gearbox),
#        kp N.m/rad, kd N.m.s/rad.
#
# Sources (third-party code read through the search tool; not copied):
#   [A] neurobionics/TMotorCANControl, src/TMotorCANControl/mit_can.py, MIT_Params
#       ("Thresholds are in the datasheet for the motor on cubemars.com").
#   [B] dfki-ric-underactuated-lab/mini-cheetah-tmotor-python-can, src/motor_driver/canmotorlib.py,
#       per-firmware-version parameter dicts (AK80_6_V1, AK80_6_V1p1, AK80_9_V2, AK70_10_V1p1, ...).
#   [C] bgkatz/motorcontrol (the mini-cheetah firmware), Core/Src/can.c: reply torque is scaled
#       over [-I_MAX*KT*GR, I_MAX*KT*GR], i.e. [t_min, t_max] below; kp 0..500 and kd 0..5 are the
#       common KP_MIN/KP_MAX/KD_MIN/KD_MAX of [A] and [B].
models:
  # Current CubeMars ranges [A].
  AK80-6:  {p_min: -12.5, p_max: 12.5, v_min: -76.0, v_max: 76.0, t_min: -12.0, t_max: 12.0,
            kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
  AK80-9:  {p_min: -12.5, p_max: 12.5, v_min: -50.0, v_max: 50.0, t_min: -18.0, t_max: 18.0,
            kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
  AK70-10: {p_min: -12.5, p_max: 12.5, v_min: -50.0, v_max: 50.0, t_min: -25.0, t_max: 25.0,
            kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
  # Older firmware versions [B]: the same hardware with other ranges.
  AK80-6_fw1.0:  {p_min: -95.5, p_max: 95.5, v_min: -45.0, v_max: 45.0, t_min: -18.0, t_max: 18.0,
                  kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
  AK80-6_fw1.1:  {p_min: -12.5, p_max: 12.5, v_min: -22.5, v_max: 22.5, t_min: -12.0, t_max: 12.0,
                  kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
  AK80-9_fw1.1:  {p_min: -12.5, p_max: 12.5, v_min: -22.5, v_max: 22.5, t_min: -18.0, t_max: 18.0,
                  kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
  AK80-9_fw2.0:  {p_min: -12.5, p_max: 12.5, v_min: -25.64, v_max: 25.64, t_min: -18.0, t_max: 18.0,
                  kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
  AK70-10_fw1.1: {p_min: -12.5, p_max: 12.5, v_min: -50.0, v_max: 50.0, t_min: -24.0, t_max: 24.0,
                  kp_min: 0.0, kp_max: 500.0, kd_min: 0.0, kd_max: 5.0}
