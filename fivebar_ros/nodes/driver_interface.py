"""The ROS interface both drivers share: the CAN ``driver`` and the simulated robot ``mock_driver``.

The same QoS profiles, the same sensor_msgs/JointState and sensor_msgs/Imu building from the core's
samples (:class:`fivebar_ros.can.driver_core.JointSample`, :class:`~fivebar_ros.can.driver_core.GyroSample`),
and the same DiagnosticArray building from plain-dict statuses; the command gate and watchdog behind
``effort_command`` are :class:`fivebar_ros.command_gate.CommandGate` in both.
"""

from __future__ import annotations

from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import Imu, JointState

from fivebar_ros.can.driver_core import GyroSample, JointSample
from fivebar_ros.nodes import qos as roles

NS_PER_S = 1_000_000_000

# QoS by role: fivebar_ros/nodes/qos.py (these names are the drivers' aliases of its profiles)
#: joint_states, imu/data_raw: reliable keep-last 10 (matches reliable and best-effort readers)
SENSOR_QOS = roles.SENSOR_PUBLISHER
#: effort_command (subscribed): best-effort keep-last 1: only the newest command matters
COMMAND_QOS = roles.COMMAND_SUBSCRIBER
#: effort_command in lockstep (simulated time): reliable keep-last 10, every command counts
LOCKSTEP_COMMAND_QOS = roles.LOCKSTEP_SUBSCRIBER
#: /diagnostics
DIAGNOSTICS_QOS = roles.DIAGNOSTICS


def stamp_msg(ns: int) -> Time:
    """builtin_interfaces/Time of an integer ns time."""
    return Time(sec=int(ns // NS_PER_S), nanosec=int(ns % NS_PER_S))


def joint_state_msg(sample: JointSample) -> JointState:
    """sensor_msgs/JointState of a complete joint sample."""
    msg = JointState()
    msg.header.stamp = stamp_msg(sample.stamp_ns)
    msg.name = list(sample.names)
    msg.position = list(sample.position)
    msg.velocity = list(sample.velocity)
    msg.effort = list(sample.effort)
    return msg


def imu_msg(sample: GyroSample) -> Imu:
    """sensor_msgs/Imu of a gyro sample: angular velocity z only (orientation and acceleration absent)."""
    msg = Imu()
    msg.header.stamp = stamp_msg(sample.stamp_ns)
    msg.header.frame_id = sample.link
    msg.angular_velocity.z = float(sample.rate)
    msg.angular_velocity_covariance = [float(v) for v in sample.covariance]
    msg.orientation_covariance = [-1.0] + [0.0] * 8
    msg.linear_acceleration_covariance = [-1.0] + [0.0] * 8
    return msg


class SensorMessages:
    """One preallocated sensor_msgs/JointState and one sensor_msgs/Imu, refilled per sample.

    ``publish`` serialises at once, so one message object per topic serves every publication of one
    publishing thread (the driver's reader thread, the mock's clock thread): no new message, header
    and covariance arrays per sample (what :func:`joint_state_msg` and :func:`imu_msg` build; about
    10 us of Python per joint + gyro pair here, fivebar_ros/bench/driver_bench.py). The returned
    message is overwritten by the next call: keep it only until then (the mock's lockstep re-sends
    a tick's messages before the next tick refills them).
    """

    def __init__(self) -> None:
        self.joint_state_msg = JointState()
        self.imu_msg = Imu()
        self.imu_msg.orientation_covariance[0] = -1.0  # REP 145: not measured
        self.imu_msg.linear_acceleration_covariance[0] = -1.0
        self._names: tuple[str, ...] | None = None
        self._covariance: tuple[float, ...] | None = None

    def joint_state(self, sample: JointSample) -> JointState:
        """The JointState of a complete joint sample (the preallocated message, refilled)."""
        msg = self.joint_state_msg
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(int(sample.stamp_ns), NS_PER_S)
        if sample.names != self._names:  # names change once (or never): assign them only then
            msg.name = list(sample.names)
            self._names = tuple(sample.names)
        msg.position = sample.position
        msg.velocity = sample.velocity
        msg.effort = sample.effort
        return msg

    def imu(self, sample: GyroSample) -> Imu:
        """The Imu of a gyro sample (angular velocity z only; the preallocated message, refilled)."""
        msg = self.imu_msg
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(int(sample.stamp_ns), NS_PER_S)
        if msg.header.frame_id != sample.link:
            msg.header.frame_id = sample.link
        msg.angular_velocity.z = float(sample.rate)
        if sample.covariance != self._covariance:
            msg.angular_velocity_covariance = [float(v) for v in sample.covariance]
            self._covariance = tuple(sample.covariance)
        return msg


def diagnostic_status(d: dict[str, Any]) -> DiagnosticStatus:
    """diagnostic_msgs/DiagnosticStatus of a plain-dict status (name, hardware_id, level, message, values)."""
    st = DiagnosticStatus()
    st.level = bytes([int(d["level"])])
    st.name = str(d["name"])
    st.message = str(d["message"])
    st.hardware_id = str(d["hardware_id"])
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in d["values"].items()]
    return st


def diagnostic_array(statuses: list[dict[str, Any]], stamp_ns: int) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray of plain-dict statuses."""
    arr = DiagnosticArray()
    arr.header.stamp = stamp_msg(stamp_ns)
    arr.status = [diagnostic_status(d) for d in statuses]
    return arr
