"""fivebar_ros/nodes/cdr.py against rclpy's own serialization: every reader and template, with
strings of every length mod 8 (the alignment cases) and empty sequences."""

from __future__ import annotations

import math

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu, JointState

from fivebar_ros.errors import ConfigError
from fivebar_ros.msg import ControllerStatus, RollingState
from fivebar_ros.nodes import cdr

FRAMES = ["", "a", "ab", "abc", "abcd", "abcde", "base_link", "floor_frame_x"]


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("accel", [None, (0.25, -9.75)])
def test_read_imu(frame: str, accel: tuple[float, float] | None) -> None:
    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 1_700_000_123, 987_654_321, frame
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = 9.0, 8.0, -0.123456789
    msg.orientation.w = 7.0
    msg.angular_velocity_covariance = [float(k) for k in range(9)]
    if accel is None:
        msg.linear_acceleration_covariance[0] = -1.0
    else:
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (*accel, 3.0)
    assert cdr.read_imu(serialize_message(msg)) == (1_700_000_123, 987_654_321, -0.123456789, accel)


@pytest.mark.parametrize("frame", FRAMES[:6])
@pytest.mark.parametrize("names", [[], ["j"], ["left_base_joint", "left_motor_joint", "right_base_joint", "ab"]])
@pytest.mark.parametrize("lengths", [(4, 4, 4), (0, 0, 2), (2, 0, 0), (3, 1, 0), (0, 0, 0)])
def test_read_joint_state(frame: str, names: list[str], lengths: tuple[int, int, int]) -> None:
    pos, vel, eff = ([0.5 + k + 10 * i for k in range(n)] for i, n in enumerate(lengths))
    msg = JointState(name=names, position=pos, velocity=vel, effort=eff)
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = -3, 5, frame
    sec, nsec, got_names, p, v, e = cdr.read_joint_state(serialize_message(msg))  # type: ignore[misc]
    assert (sec, nsec, got_names) == (-3, 5, names)
    assert (list(p), list(v), list(e)) == (pos, vel, eff)


@pytest.mark.parametrize("frame", FRAMES[:6])
@pytest.mark.parametrize("reason", ["", "x", "non-finite position", "abcdefg"])
def test_read_rolling_state(frame: str, reason: str) -> None:
    msg = RollingState(valid=not reason, reason=reason, contact_case="AB"[: len(reason) % 3], floor_link="link1",
                       pivot_joint="left_base_joint"[: len(frame) + 1])
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 34
    values = [0.1 * (k + 1) for k in range(17)]
    (msg.phi, msg.phi_dot, msg.phi_g, msg.phi_g_dot, msg.cog_x, msg.cog_y, msg.cog_x_dot, msg.cog_y_dot) = values[:8]
    msg.theta, msg.theta_dot, msg.closure_residual = values[8:12], values[12:16], values[16]
    sec, nsec, valid, got_reason, case, doubles = cdr.read_rolling_state(serialize_message(msg))  # type: ignore[misc]
    assert (sec, nsec, valid, got_reason, case) == (12, 34, not reason, reason, msg.contact_case)
    assert list(doubles) == values


def test_readers_refuse_other_encapsulations_and_truncation() -> None:
    data = serialize_message(JointState(name=["a"], position=[1.0]))
    assert cdr.read_joint_state(b"\x00\x00\x00\x00" + data[4:]) is None  # big-endian: the caller falls back
    assert cdr.read_imu(b"\x00\x00\x00\x00" + bytes(400)) is None
    assert cdr.stamp_of(b"\x00\x00\x00\x00" + data[4:]) is None
    with pytest.raises((ValueError, Exception)):
        cdr.read_joint_state(data[:20])


def test_template_joint_state_and_imu_equal_rclpy() -> None:
    names = ["left_motor_joint", "right_motor_joint"]
    tpl = cdr.Template(JointState, lambda m: setattr(m, "name", names) or setattr(m, "effort", [0.0, 0.0]),
                       ["effort"])
    data = tpl.pack(17, 123, [1.5, -math.pi])
    msg = deserialize_message(data, JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, list(msg.name)) == (17, 123, names)
    assert list(msg.effort) == [1.5, -math.pi] and len(msg.position) == 0 and len(msg.velocity) == 0
    with pytest.raises(ValueError):
        tpl.pack(1, 2, [1.0])

    def fill(m: Imu) -> None:
        m.header.frame_id = "base_link"
        m.orientation_covariance[0] = m.linear_acceleration_covariance[0] = -1.0
        m.angular_velocity_covariance = [1e3, 0.0, 0.0, 0.0, 1e3, 0.0, 0.0, 0.0, 1.0]

    imu_tpl = cdr.Template(Imu, fill, ["angular_velocity.z", "angular_velocity_covariance[8]"])
    imu = deserialize_message(imu_tpl.pack(5, 6, [0.75, 2.5e-5]), Imu)
    assert imu.angular_velocity.z == 0.75 and imu.angular_velocity_covariance[8] == 2.5e-5
    assert imu.angular_velocity_covariance[0] == 1e3 and imu.linear_acceleration_covariance[0] == -1.0
    assert imu.header.frame_id == "base_link" and cdr.read_imu(imu_tpl.pack(5, 6, [0.75, 1.0]))[:3] == (5, 6, 0.75)


def test_template_rolling_state_and_controller_status() -> None:
    def fill(m: RollingState) -> None:
        m.header.frame_id, m.valid, m.contact_case, m.floor_link, m.pivot_joint = "floor", True, "A", "link1", "lb"

    slots = ["phi", "phi_dot", "phi_g", "phi_g_dot", "cog_x", "cog_y", "cog_x_dot", "cog_y_dot", "theta",
             "theta_dot", "closure_residual"]
    tpl = cdr.Template(RollingState, fill, slots)
    values = [float(k) - 3.25 for k in range(17)]
    msg = deserialize_message(tpl.pack(1, 2, values), RollingState)
    assert msg.valid and msg.contact_case == "A" and msg.pivot_joint == "lb" and msg.header.frame_id == "floor"
    assert [msg.phi, msg.phi_dot, msg.phi_g, msg.phi_g_dot, msg.cog_x, msg.cog_y, msg.cog_x_dot, msg.cog_y_dot,
            *msg.theta, *msg.theta_dot, msg.closure_residual] == values
    assert len(tpl._runs) == 1  # the 17 doubles are contiguous: one pack_into

    def fill_status(m: ControllerStatus) -> None:
        m.mode, m.mode_name, m.strategy, m.contact_case, m.fault_code, m.fault_text = 2, "cog", "s", "A", 0, "t"
        m.joint_names = ["l", "r"]
        m.torque_commanded = m.torque_saturated = [0.0, 0.0]
        m.saturated = True

    st_slots = ["kappa", "phi_g", "phi_g_ddot_desired", "phi_g_ddot_achieved", "phi_grav", "condition_number",
                "cond_limit", "torque_commanded", "torque_saturated", "compute_time", "input_age"]
    st_tpl = cdr.Template(ControllerStatus, fill_status, st_slots)
    vals = [0.5 * k + 0.125 for k in range(st_tpl.count)]
    st = deserialize_message(st_tpl.pack(3, 4, vals), ControllerStatus)
    assert (st.mode, st.mode_name, st.fault_text, st.saturated, list(st.joint_names)) == (2, "cog", "t", True, ["l", "r"])
    assert [st.kappa, st.phi_g, st.phi_g_ddot_desired, st.phi_g_ddot_achieved, st.phi_grav, st.condition_number,
            st.cond_limit, *st.torque_commanded, *st.torque_saturated, st.compute_time, st.input_age] == vals
    assert st_tpl.pack(3, 4, [math.nan] * st_tpl.count)  # NaN status scalars are allowed (not the torques)
    with pytest.raises(ConfigError):
        cdr.Template(JointState, lambda m: None, ["effort"])  # an empty sequence has no slot to patch


def test_template_has_the_exact_cdr_length() -> None:
    """What rclpy's serialize_message returns can be longer than the message (rmw_fastrtps gives its
    size estimate); a template is cut at the exact length, which a strict reader (the bag's) checks."""
    names = ["left_motor_joint", "right_motor_joint"]

    def fill(m: JointState) -> None:
        m.name, m.effort = names, [0.0, 0.0]

    # 4 header + 8 stamp + 5 frame_id (+3) + 4 count + 21 (+3) + 22 + 4 + 4 + 4 (+0) + 16 = 100 bytes
    assert len(cdr.Template(JointState, fill, ["effort"]).pack(1, 2, (0.5, -0.5))) == 100
    for frame in FRAMES:
        msg = RollingState(reason=frame, contact_case="A", floor_link=frame, pivot_joint="x")
        msg.header.frame_id = frame
        full = serialize_message(msg)
        length = 4 + cdr._cdr_length(msg, 0)
        assert length <= len(full) and deserialize_message(full[:length], RollingState) == msg
        # the 17 doubles end the message: its length is where the reader finds them plus 136 bytes
        assert length % 8 == 4
