"""REP 103 frames of the rolling robot: ``floor`` (z up) and the ``floor -> base_link`` transform.

The model (:mod:`fivebar_ros.model.kinematics`, :mod:`fivebar_ros.model.dynamics`) works in the
rolling plane x-y: for each contact case a floor frame with its origin at the pivot, x along the
floor (the robot tipping towards -x), y up, seen from the front (``case.view`` +1) or from the back
(-1, x mirrored). At the ROS boundary:

- ``floor`` (:data:`FLOOR_FRAME`) is fixed to the ground, z up (REP 103); the rolling plane is its
  x-z plane and the robot is seen from the front looking along +y (x to the right, z up). Its
  origin is the first pivot; each time the robot lands on a new link the pivot moves along x
  (pure rolling: :class:`PivotTracker` carries it over, m).
- ``base_link`` (the URDF root, config/fivebar.urdf: origin at ``left_base_joint``, x towards
  ``right_base_joint``, every joint about its z) has its z axis along the floor's -y: the URDF's
  plane x-y maps onto the floor's x-z by the fixed rotation :data:`R_PLANE_TO_FLOOR` (+90 deg
  about x: x -> x, y -> z, z -> -y), then turns about that axis by the link's angle in the front
  view. So the URDF, the joints' axes and everything Pinocchio computes stay as they are, and
  robot_state_publisher with /joint_states draws the chain upright on the floor in RViz.

:func:`base_link_transform` gives the transform from a contact case, the model's
``q = (theta1..theta4, phi)`` and the pivot's position; :func:`urdf_forward_kinematics` is a small
URDF tree evaluator (what robot_state_publisher computes) used to check it against the model's
vertices. Quaternions are ROS-ordered ``(x, y, z, w)``. ROS-free.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.cases import ContactCase
from fivebar_ros.model.robot import RobotParams
from fivebar_ros.model.urdf import frame_origin_joint

#: a vector argument: a sequence of floats or a numpy array
Vector = Sequence[float] | np.ndarray

#: the ground frame, z up (REP 103)
FLOOR_FRAME = "floor"
#: the URDF root
BASE_FRAME = "base_link"
#: the model's plane frame (x along the floor, y up, z towards the front-view viewer) -> floor
R_PLANE_TO_FLOOR = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def rot_z(angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` rad about z."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quaternion_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a 3x3 rotation matrix, ``w >= 0`` (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise InputError(f"rotation must be a finite 3x3 matrix, got {m.tolist()}")
    if not (np.allclose(m @ m.T, np.eye(3), atol=1e-9) and np.linalg.det(m) > 0):
        raise InputError(f"not a rotation matrix (orthonormal, det +1): {m.tolist()}")
    tr = float(np.trace(m))
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sign = -1.0 if w < 0 else 1.0
    return (sign * x / n, sign * y / n, sign * z / n, sign * w / n)


def matrix_from_quaternion(q: Sequence[float]) -> np.ndarray:
    """3x3 rotation matrix of a quaternion ``(x, y, z, w)`` (normalised first; non-zero)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(n) and n > 1e-12):
        raise InputError(f"quaternion {tuple(q)!r} must be finite and non-zero")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product ``a b`` of quaternions ``(x, y, z, w)`` (the rotation ``b`` then ``a``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def plane_to_floor(xy: Vector) -> np.ndarray:
    """A front-view plane point (x along the floor, y up; m) in ``floor`` (x, 0, z)."""
    return R_PLANE_TO_FLOOR @ np.array([float(xy[0]), float(xy[1]), 0.0])


@dataclass(frozen=True)
class Transform:
    """A rigid transform parent -> child: the child's origin in the parent (m) and its orientation
    as a quaternion ``(x, y, z, w)`` (geometry_msgs/TransformStamped's fields)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous matrix: child coordinates -> parent coordinates."""
        T = np.eye(4)
        T[:3, :3] = matrix_from_quaternion(self.rotation)
        T[:3, 3] = self.translation
        return T


def model_vertices(case: ContactCase, q: Vector) -> dict[str, np.ndarray]:
    """The five loop joints (physical names) in the case's model floor frame (pivot at the origin,
    x along the floor, y up, the case's view), m: :func:`kinematics.chain_points` turned by phi."""
    qa = np.asarray(q, dtype=float)
    if qa.shape != (5,) or not np.all(np.isfinite(qa)):
        raise InputError(f"q must be 5 finite values (theta1..theta4, phi), got {qa.tolist()}")
    pts = kin.chain_points(qa[:4], case.lengths)
    c, s = math.cos(qa[4]), math.sin(qa[4])
    R = np.array([[c, -s], [s, c]])
    # case.joints: theta1, theta2 (pivot), theta3, theta4, theta5 (coupling) joints
    names = {"theta1": case.joints[0], "pivot": case.joints[1], "theta3": case.joints[2],
             "theta4": case.joints[3], "tip_a": case.joints[4]}
    return {joint: R @ pts[key] for key, joint in names.items()}


def front_view_vertices(case: ContactCase, q: Vector, pivot_x: float = 0.0) -> dict[str, np.ndarray]:
    """The loop joints in the front-view plane of ``floor`` (x along the floor from its origin, y up),
    m: the model's vertices, x mirrored for a back-view case, shifted by the pivot's ``pivot_x``."""
    return {j: np.array([pivot_x + case.view * p[0], p[1]]) for j, p in model_vertices(case, q).items()}


def _finite5(q: Vector) -> tuple[float, ...] | None:
    """``q`` as 5 floats, or None unless it is 5 finite numbers (scalar: the per-sample path)."""
    try:
        vals = tuple(float(v) for v in q)
    except (TypeError, ValueError):
        return None
    return vals if len(vals) == 5 and all(math.isfinite(v) for v in vals) else None


def _model_point(case: ContactCase, q: Vector, joint: str) -> tuple[float, float]:
    """One loop joint in the case's model floor frame (m): :func:`model_vertices` for one joint, in
    scalar arithmetic (the estimator's per-sample path)."""
    t1, t2, t3, t4, phi = (float(v) for v in q)
    l1, l2, l3, l4, l5 = (link.length for link in case.links)
    k = case.joints.index(joint)  # theta1, theta2 (pivot), theta3, theta4, theta5 (coupling) joints
    if k == 1:
        x, y = 0.0, 0.0
    elif k == 0:
        x, y = l2 * math.cos(t2), l2 * math.sin(t2)
    elif k == 4:
        x, y = l2 * math.cos(t2) + l1 * math.cos(t1 + t2), l2 * math.sin(t2) + l1 * math.sin(t1 + t2)
    elif k == 2:
        x, y = l3, 0.0
    else:
        x, y = l3 + l4 * math.cos(t3), l4 * math.sin(t3)
    c, s = math.cos(phi), math.sin(phi)
    return c * x - s * y, s * x + c * y


def base_link_transform(robot: RobotParams, case: ContactCase, q: Vector,
                        pivot_x: float = 0.0) -> Transform:
    """``floor -> base_link`` for the model state ``q`` of ``case`` with the pivot at ``pivot_x`` m.

    base_link's origin is its frame-origin joint (left_base_joint) and its x axis points at the
    link's other end, both loop vertices (front view: x mirrored for a back-view case); the
    rotation is :data:`R_PLANE_TO_FLOOR` then the link's front-view angle ``alpha`` about the plane
    normal, i.e. the quaternion ``q_x(90 deg) q_z(alpha)``.
    """
    qa = _finite5(q)
    if qa is None:
        raise InputError(f"q must be 5 finite values (theta1..theta4, phi), got {list(q)}")
    if not math.isfinite(pivot_x):
        raise InputError(f"pivot_x={pivot_x!r} m must be finite")
    origin_joint = frame_origin_joint(robot, BASE_FRAME)
    a, b = robot.link_ends(BASE_FRAME)
    far = b if a == origin_joint else a
    ox, oy = _model_point(case, qa, origin_joint)
    fx, fy = _model_point(case, qa, far)
    alpha = math.atan2(fy - oy, case.view * (fx - ox))
    h = math.sqrt(0.5)
    c, s = h * math.cos(alpha / 2), h * math.sin(alpha / 2)
    return Transform(FLOOR_FRAME, BASE_FRAME, (pivot_x + case.view * ox, 0.0, oy), (c, -s, s, c))


class PivotTracker:
    """The pivot's position along the floor's x as the robot rolls from case to case (m).

    Pure rolling: the pivot does not slide while the robot rolls about it; when the contact case
    changes, the new pivot is where the new case's pivot joint was in the last state of the old
    case (at a landing: the model theta1 joint, on the floor). Starts at ``x0`` (the floor's origin
    at the first pivot); :meth:`reset` when the estimator re-initialises (the robot may have been
    moved). States with a non-finite value are ignored.
    """

    def __init__(self, robot: RobotParams, cases: Mapping[str, ContactCase], x0: float = 0.0) -> None:
        self.robot = robot
        self.cases = cases
        self.x0 = float(x0)
        self.pivot_x = self.x0
        self.case_changes = 0
        self._last: tuple[ContactCase, tuple[float, ...]] | None = None

    def reset(self, x0: float | None = None) -> None:
        """Forget the history: the pivot at ``x0`` (default: the constructor's)."""
        self.x0 = self.x0 if x0 is None else float(x0)
        self.pivot_x = self.x0
        self._last = None

    def update(self, case_name: str, q: Vector) -> Transform | None:
        """One state: the ``floor -> base_link`` transform, or None when ``q`` is not finite."""
        try:
            case = self.cases[case_name]
        except KeyError:
            raise InputError(f"unknown contact case {case_name!r}; known: {sorted(self.cases)}") from None
        qa = _finite5(q)
        if qa is None:
            return None
        if self._last is not None and self._last[0].name != case.name:
            old_case, old_q = self._last
            if case.pivot_joint != old_case.pivot_joint:
                self.pivot_x = float(front_view_vertices(old_case, old_q, self.pivot_x)[case.pivot_joint][0])
            self.case_changes += 1
        self._last = (case, qa)
        return base_link_transform(self.robot, case, qa, self.pivot_x)


# --- a URDF tree evaluator (what robot_state_publisher computes) ----------------------------------

@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: type, parent and child links, origin (xyz m, rpy rad) and axis."""

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]


def _floats(text: str | None, default: str, where: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in (text or default).split())
    except ValueError:
        raise ConfigError(f"{where}: expected three numbers, got {text!r}") from None
    if len(vals) != 3:
        raise ConfigError(f"{where}: expected three numbers, got {text!r}")
    return vals  # type: ignore[return-value]


def parse_urdf_joints(urdf: str | Path) -> list[UrdfJoint]:
    """The joints of a URDF (file path or XML text)."""
    text = Path(urdf).read_text() if isinstance(urdf, Path) or not str(urdf).lstrip().startswith("<") else str(urdf)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ConfigError(f"URDF is not XML: {exc}") from exc
    out = []
    for j in root.iter("joint"):
        name = j.get("name", "")
        origin, axis = j.find("origin"), j.find("axis")
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise ConfigError(f"URDF joint {name!r} lacks a parent or a child")
        out.append(UrdfJoint(
            name, j.get("type", ""), parent.get("link", ""), child.get("link", ""),
            _floats(None if origin is None else origin.get("xyz"), "0 0 0", f"joint {name} origin xyz"),
            _floats(None if origin is None else origin.get("rpy"), "0 0 0", f"joint {name} origin rpy"),
            _floats(None if axis is None else axis.get("xyz"), "1 0 0", f"joint {name} axis")))
    return out


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _axis_angle(axis: Sequence[float], angle: float) -> np.ndarray:
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


def urdf_forward_kinematics(joints: Sequence[UrdfJoint], positions: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Every link's 4x4 pose in the root link's frame for the joint ``positions`` (rad, m).

    fixed, revolute, continuous and prismatic joints; a movable joint missing from ``positions``
    raises :class:`InputError` (robot_state_publisher would not publish that link either).
    """
    children = {j.child for j in joints}
    roots = {j.parent for j in joints} - children
    if len(roots) != 1:
        raise ConfigError(f"URDF tree must have one root link, has {sorted(roots)}")
    poses = {roots.pop(): np.eye(4)}
    pending = list(joints)
    while pending:
        progressed = False
        for j in list(pending):
            if j.parent not in poses:
                continue
            T = np.eye(4)
            T[:3, :3] = _rpy(*j.rpy)
            T[:3, 3] = j.xyz
            if j.type in ("revolute", "continuous", "prismatic"):
                if j.name not in positions:
                    raise InputError(f"joint {j.name!r} has no position in {sorted(positions)}")
                M = np.eye(4)
                if j.type == "prismatic":
                    M[:3, 3] = np.asarray(j.axis) / np.linalg.norm(j.axis) * float(positions[j.name])
                else:
                    M[:3, :3] = _axis_angle(j.axis, float(positions[j.name]))
                T = T @ M
            elif j.type != "fixed":
                raise ConfigError(f"URDF joint {j.name!r}: type {j.type!r} is not supported here")
            poses[j.child] = poses[j.parent] @ T
            pending.remove(j)
            progressed = True
        if not progressed:
            raise ConfigError(f"URDF joints {[j.name for j in pending]} do not hang from the root")
    return poses


__all__ = ["BASE_FRAME", "FLOOR_FRAME", "PivotTracker", "R_PLANE_TO_FLOOR", "Transform", "UrdfJoint",
           "base_link_transform", "front_view_vertices", "matrix_from_quaternion", "model_vertices",
           "parse_urdf_joints", "plane_to_floor", "quaternion_from_matrix", "quaternion_multiply", "rot_z",
           "urdf_forward_kinematics"]
