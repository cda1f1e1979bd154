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
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState

from fivebar_ros.can.driver_core import GyroSample, JointSample

NS_PER_S = 1_000_000_000

#: joint_states, imu/data_raw: reliable keep-last 10 (matches reliable and best-effort readers)
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: effort_command (subscribed): best-effort keep-last 1: only the newest command matters
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: effort_command in lockstep (simulated time): reliable keep-last 10, every command counts
LOCKSTEP_COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: /diagnostics
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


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
