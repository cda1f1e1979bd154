"""Conversions between ROS messages and the core's numpy values (SI units, rad).

Kept small and free of node state so that every node (and its tests) can use them. Stamps become
float seconds relative to an integer ``epoch_sec`` (a node picks one at start) so that differences of
1 ms keep sub-microsecond resolution; the original stamp message is what goes back into headers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Imu, JointState

from fivebar_ros.estimation.estimator import Estimate
from fivebar_ros.msg import RollingState
from fivebar_ros.control.supervisor import ControllerInput

NANO = 1_000_000_000


# -- stamps ----------------------------------------------------------------------------------------

def stamp_to_sec(stamp: Time, epoch_sec: int = 0) -> float:
    """``builtin_interfaces/Time`` -> seconds since ``epoch_sec`` (float, s)."""
    return float(stamp.sec - epoch_sec) + stamp.nanosec * 1e-9


def ns_to_sec(nanoseconds: int, epoch_sec: int = 0) -> float:
    """Integer nanoseconds (e.g. ``Clock.now().nanoseconds``) -> seconds since ``epoch_sec``."""
    sec, nsec = divmod(int(nanoseconds), NANO)
    return float(sec - epoch_sec) + nsec * 1e-9


def sec_to_stamp(t: float, epoch_sec: int = 0) -> Time:
    """Seconds since ``epoch_sec`` -> ``builtin_interfaces/Time`` (rounded to the nanosecond)."""
    if not math.isfinite(t):
        raise ValueError(f"cannot make a stamp of t={t!r} s")
    total = int(round(t * NANO)) + int(epoch_sec) * NANO
    sec, nsec = divmod(total, NANO)
    return Time(sec=int(sec), nanosec=int(nsec))


def stamp_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds (exact, for comparing stamps)."""
    return int(stamp.sec) * NANO + int(stamp.nanosec)


# -- sensor inputs ---------------------------------------------------------------------------------

def joint_state_to_arrays(msg: JointState) -> tuple[list[str], np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(names, positions rad, velocities rad/s or None, efforts N m or None); empty arrays -> None."""
    pos = np.asarray(msg.position, dtype=float)
    vel = np.asarray(msg.velocity, dtype=float) if len(msg.velocity) else None
    eff = np.asarray(msg.effort, dtype=float) if len(msg.effort) else None
    return list(msg.name), pos, vel, eff


def imu_to_sample(msg: Imu) -> tuple[float, np.ndarray | None]:
    """(angular_velocity.z rad/s, (linear_acceleration.x, .y) m/s^2 or None).

    The acceleration is None when ``linear_acceleration_covariance[0] == -1`` (REP 145: absent).
    """
    acc = None
    if msg.linear_acceleration_covariance[0] != -1.0:
        acc = np.array([msg.linear_acceleration.x, msg.linear_acceleration.y], dtype=float)
    return float(msg.angular_velocity.z), acc


# -- rolling state ---------------------------------------------------------------------------------

def estimate_to_rolling_state(est: Estimate, stamp: Time, frame_id: str = "floor",
                              into: RollingState | None = None) -> RollingState:
    """Core :class:`~fivebar_ros.estimation.estimator.Estimate` -> ``fivebar_ros/RollingState`` stamped ``stamp``.

    ``into``: a message to refill instead of a new one (a node's one preallocated message: publish
    serialises at once; about 4 us less per estimate here)."""
    msg = RollingState() if into is None else into
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.valid = bool(est.valid)
    msg.reason = est.reason
    msg.contact_case = est.contact_case
    msg.floor_link = est.floor_link
    msg.pivot_joint = est.pivot_joint
    msg.phi = float(est.phi)
    msg.phi_dot = float(est.phi_dot)
    msg.phi_g = float(est.phi_g)
    msg.phi_g_dot = float(est.phi_g_dot)
    msg.cog_x, msg.cog_y = float(est.cog[0]), float(est.cog[1])
    msg.cog_x_dot, msg.cog_y_dot = float(est.cog_dot[0]), float(est.cog_dot[1])
    msg.theta = [float(v) for v in est.theta]
    msg.theta_dot = [float(v) for v in est.theta_dot]
    msg.closure_residual = float(est.closure_residual)
    return msg


@dataclass
class StateArrays:
    """A ``RollingState`` as numpy: ``q = (theta1..theta4, phi)`` rad and ``qd`` rad/s (paper order)."""

    stamp: float
    valid: bool
    reason: str
    contact_case: str
    floor_link: str
    pivot_joint: str
    q: np.ndarray
    qd: np.ndarray
    phi_g: float
    phi_g_dot: float
    cog: np.ndarray
    cog_dot: np.ndarray
    closure_residual: float

    @property
    def theta(self) -> np.ndarray:
        """Model joint angles theta1..theta4 (rad)."""
        return self.q[:4]

    @property
    def theta_dot(self) -> np.ndarray:
        """Their rates (rad/s)."""
        return self.qd[:4]

    @property
    def phi(self) -> float:
        """Floor-link angle (rad)."""
        return float(self.q[4])

    @property
    def phi_dot(self) -> float:
        """Its rate (rad/s)."""
        return float(self.qd[4])

    @property
    def finite(self) -> bool:
        """True when q, qd, phi_G and its rate are all finite."""
        return bool(np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.qd))
                    and math.isfinite(self.phi_g) and math.isfinite(self.phi_g_dot))


def rolling_state_to_arrays(msg: RollingState, epoch_sec: int = 0) -> StateArrays:
    """``fivebar_ros/RollingState`` -> :class:`StateArrays` (stamp in s since ``epoch_sec``)."""
    return StateArrays(
        stamp=stamp_to_sec(msg.header.stamp, epoch_sec),
        valid=bool(msg.valid), reason=msg.reason, contact_case=msg.contact_case,
        floor_link=msg.floor_link, pivot_joint=msg.pivot_joint,
        q=np.array([*msg.theta, msg.phi], dtype=float),
        qd=np.array([*msg.theta_dot, msg.phi_dot], dtype=float),
        phi_g=float(msg.phi_g), phi_g_dot=float(msg.phi_g_dot),
        cog=np.array([msg.cog_x, msg.cog_y], dtype=float),
        cog_dot=np.array([msg.cog_x_dot, msg.cog_y_dot], dtype=float),
        closure_residual=float(msg.closure_residual),
    )


def rolling_state_to_input(msg: RollingState) -> ControllerInput:
    """``fivebar_ros/RollingState`` -> the controller supervisor's :class:`ControllerInput` (stamp in
    integer ns, q = (theta1..theta4, phi) rad, qd rad/s)."""
    return ControllerInput(
        stamp_ns=stamp_ns(msg.header.stamp), valid=bool(msg.valid), reason=msg.reason,
        contact_case=msg.contact_case,
        q=np.array([*msg.theta, msg.phi], dtype=float),
        qd=np.array([*msg.theta_dot, msg.phi_dot], dtype=float),
        phi_g=float(msg.phi_g),
    )


def rolling_state_bytes_to_input(data: bytes) -> ControllerInput | None:
    """A serialized ``fivebar_ros/RollingState`` (a raw subscription's bytes) -> :class:`ControllerInput`,
    what :func:`rolling_state_to_input` gives for the message; None if the bytes are not CDR
    little-endian (then deserialize and use that). Raises ValueError/struct.error on truncated bytes."""
    from fivebar_ros.nodes.cdr import read_rolling_state

    r = read_rolling_state(data)
    if r is None:
        return None
    sec, nsec, valid, reason, case, d = r
    # d: phi, phi_dot, phi_g, phi_g_dot, cog (4), theta[4], theta_dot[4], closure_residual
    return ControllerInput(stamp_ns=sec * NANO + nsec, valid=valid, reason=reason, contact_case=case,
                           q=np.array((d[8], d[9], d[10], d[11], d[0])), qd=np.array((d[12], d[13], d[14], d[15], d[1])),
                           phi_g=d[2])
