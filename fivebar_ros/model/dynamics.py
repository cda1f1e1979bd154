"""Closed-loop dynamics of the rolling robot with Pinocchio (Eqs. 8, 12-14 and 18).

For a contact case the robot is an open tree re-rooted at the pivot: a revolute joint ``phi``
between the floor and link 3, then theta2 (link 2) and theta1 (link 1) on chain A, theta3 (link 4)
and theta4 (link 5) on chain B; the coupling joint theta5 is cut and becomes the loop-closure
constraint ``Psi q_dot = 0``. Link inertias and lengths are read from the URDF (config/fivebar.urdf),
oriented for the case by :mod:`fivebar_ros.model.cases`, and the Pinocchio model is built from them, so the
same code path serves all ten cases.

Coordinates are the paper's ``q = (theta1, theta2, theta3, theta4, phi)`` (rad); the floor frame has
its origin at the pivot, x along the floor (the robot tips towards -x) and y up the floor normal.
Gravity on a slope of ``slope`` rad (positive: the floor rises in the rolling direction) is
``(g sin(slope), -g cos(slope))`` in the floor frame.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.cases import ContactCase, load_cases
from fivebar_ros.errors import ConfigError, InputError, ModelError
from fivebar_ros.resources import config_dir
from fivebar_ros.model.robot import RobotParams

# Pinocchio's joint order is (phi, theta2, theta1, theta3, theta4); PIN_FROM_PAPER[i] is the paper
# index of Pinocchio coordinate i, PAPER_FROM_PIN[a] the Pinocchio index of paper coordinate a.
PIN_FROM_PAPER = np.array([4, 1, 0, 2, 3])
PAPER_FROM_PIN = np.argsort(PIN_FROM_PAPER)
# flat indices that read the paper-ordered, symmetric M out of Pinocchio's upper-triangular one
_M_TAKE = np.array([[min(i, j) * 5 + max(i, j) for j in PAPER_FROM_PIN] for i in PAPER_FROM_PIN])
# flat indices that read the paper-ordered 2x5 x-y rows out of Pinocchio's 3x5 centre-of-mass Jacobian
_JCOM_TAKE = np.array([[r * 5 + j for j in PAPER_FROM_PIN] for r in range(2)])

#: doubles written straight into an array's buffer (struct, 2x cheaper than numpy's sequence
#: conversion in np.array(tuple) or a slice assignment from one); the same bits
_PACK10: Callable[..., None] = struct.Struct("10d").pack_into  # (numpy arrays are buffers; typed loosely)
_PACK25: Callable[..., None] = struct.Struct("25d").pack_into  # (numpy arrays are buffers; typed loosely)

#: names of the loop vertices in the world-position output of :meth:`CaseModel.vertices`
VERTEX_NAMES = ("pivot", "theta1", "coupling", "theta4", "theta3")


def read_urdf_geometry(urdf_path: str | Path, robot: RobotParams) -> dict[str, tuple[float, float, float, float, float]]:
    """Per physical link ``(length, com_x, com_y, mass, inertia_zz)`` in its URDF frame, via Pinocchio."""
    try:
        model = pin.buildModelFromUrdf(str(urdf_path))
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(f"cannot build a Pinocchio model from {urdf_path}: {exc}") from exc
    names = list(model.names)
    frames = {f.name: f for f in model.frames}
    out = {}
    for link in robot.loop_links:
        if link not in frames:
            raise ConfigError(f"{urdf_path}: link {link!r} of robot.yaml is missing")
        body_joint = frames[link].parentJoint
        inertia = model.inertias[body_joint]
        a, b = robot.link_ends(link)
        origin = "left_base_joint" if link == robot.gyro_link else names[body_joint]
        far = b if a == origin else a
        if far in names and model.parents[names.index(far)] == body_joint:
            length = float(np.linalg.norm(model.jointPlacements[names.index(far)].translation))
        else:
            tip = link.replace("_link", "_tip")
            if tip not in frames:
                raise ConfigError(f"{urdf_path}: cannot find the far end {far!r} of {link} (no frame {tip!r})")
            length = float(np.linalg.norm(frames[tip].placement.translation))
        out[link] = (length, float(inertia.lever[0]), float(inertia.lever[1]), float(inertia.mass),
                     float(inertia.inertia[2, 2]))
    return out


@dataclass(slots=True)
class Terms:
    """Every model term of one state, in the paper's coordinates and SI units.

    ``M`` (5x5, kg m^2), ``C`` and ``G`` (5,, N m) of Eq. (8); ``psi`` (2x5, m) and
    ``psi_dot_qdot`` (2,, m/s^2) of Eqs. (7), (13); ``closure`` the loop-closure residual (2,, m,
    Eqs. 4-5); ``L`` (5,, 1/rad... dimensionless) and ``K``
    (rad/s^2) of Eq. (12) with ``phi_g_ddot = L q_ddot + K``; ``com``/``com_dot`` (floor frame, m,
    m/s), ``jcom`` (2x5); ``phi_g``/``phi_g_dot`` (Eq. 11); ``phi_grav`` (Eq. 18, rad/s^2);
    ``inertia_g`` (I_G, kg m^2, about the robot's own centre of mass); ``mass`` (kg).
    """

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray
    psi: np.ndarray
    psi_dot_qdot: np.ndarray
    closure: np.ndarray
    L: np.ndarray
    K: float
    com: np.ndarray
    com_dot: np.ndarray
    jcom: np.ndarray
    com_drift: np.ndarray
    phi_g: float
    phi_g_dot: float
    phi_grav: float
    inertia_g: float
    mass: float


class CaseModel:
    """The Pinocchio model of the robot rolling in one contact case.

    Build through :class:`RobotModel` (which reads the config files) rather than directly.
    """

    def __init__(self, case: ContactCase, gravity: float = 9.81, slope: float = 0.0) -> None:
        if not (math.isfinite(gravity) and gravity > 0):
            raise ModelError(f"gravity={gravity!r} must be a finite positive number")
        if not (math.isfinite(slope) and abs(slope) < math.pi / 2):
            raise ModelError(f"slope={slope!r} rad must be finite and within (-pi/2, pi/2)")
        self.case = case
        self.g = float(gravity)
        self.slope = float(slope)
        self.gravity_vector = np.array([self.g * math.sin(slope), -self.g * math.cos(slope)])
        self._g_xy = (float(self.gravity_vector[0]), float(self.gravity_vector[1]))
        self.lengths = case.lengths
        self.model = self._build()
        self.data = self.model.createData()
        self.mass = float(sum(link.mass for link in case.links))
        self._zero = np.zeros(5)
        self._lengths_f = tuple(float(v) for v in self.lengths)  # plain floats for the hot paths
        # numpy views of Pinocchio's Data members (eigenpy maps them without a copy; Data never
        # reallocates them): terms() reads them without a Python attribute lookup per call
        d = self.data
        self._v_M, self._v_g, self._v_nle, self._v_jcom = d.M, d.g, d.nle, d.Jcom
        self._v_com, self._v_vcom, self._v_acom = d.com[0], d.vcom[0], d.acom[0]
        # data.Ig is returned by reference (it follows every computeAllTerms): held once, it spares
        # building a Python Inertia object per call (its .inertia is still a copy, read per call)
        self._ig = d.Ig
        # terms()' Pinocchio inputs (q, q_dot in Pinocchio's order) as two views of one array, filled
        # in place (Pinocchio copies what it reads); with the views and the model in one tuple
        x = np.zeros(10)
        self._terms_in = (self.model, d, x, x[:5], x[5:])

    def _build(self) -> pin.Model:
        model = pin.Model()
        model.name = f"fivebar_case_{self.case.name}"
        lk = {link.label: link for link in self.case.links}

        def add(parent: int, name: str, x: float, label: int) -> int:
            placement = pin.SE3(np.eye(3), np.array([x, 0.0, 0.0]))
            jid = model.addJoint(parent, pin.JointModelRZ(), placement, name)
            link = lk[label]
            inertia = np.diag([link.inertia, link.inertia, link.inertia])
            model.appendBodyToJoint(jid, pin.Inertia(link.mass, np.array([link.com[0], link.com[1], 0.0]), inertia),
                                    pin.SE3.Identity())
            model.addFrame(pin.Frame(link.name, jid, pin.SE3.Identity(), pin.FrameType.BODY))
            return jid

        j_phi = add(0, "phi", 0.0, 3)
        j_t2 = add(j_phi, "theta2", 0.0, 2)
        j_t1 = add(j_t2, "theta1", lk[2].length, 1)
        j_t3 = add(j_phi, "theta3", lk[3].length, 4)
        j_t4 = add(j_t3, "theta4", lk[4].length, 5)
        for name, jid, x in (("tip_a", j_t1, lk[1].length), ("tip_b", j_t4, lk[5].length)):
            model.addFrame(pin.Frame(name, jid, pin.SE3(np.eye(3), np.array([x, 0.0, 0.0])), pin.FrameType.OP_FRAME))
        model.gravity = pin.Motion(np.array([*self.gravity_vector, 0.0, 0.0, 0.0, 0.0]))
        return model

    # -- conversions -------------------------------------------------------------------------
    @staticmethod
    def to_pin(vec: np.ndarray) -> np.ndarray:
        """Paper-ordered 5-vector -> Pinocchio order."""
        return np.asarray(vec, dtype=float)[PIN_FROM_PAPER]

    @staticmethod
    def check_state(q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Raise :class:`InputError` unless q (and qd) are finite 5-vectors."""
        for name, v in (("q", q), ("q_dot", qd)):
            if v is None:
                continue
            arr = np.asarray(v, dtype=float)
            if arr.shape != (5,) or not np.all(np.isfinite(arr)):
                raise InputError(f"{name} must be 5 finite numbers (theta1..4, phi), got {np.asarray(v).tolist()}")

    # -- terms -------------------------------------------------------------------------------
    def terms(self, q: np.ndarray, qd: np.ndarray) -> Terms:
        """All terms of Eqs. (8), (12)-(14) and (18) at (q, q_dot)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        if q.shape != (5,) or qd.shape != (5,):
            self.check_state(q, qd)
        ql, qdl = q.tolist(), qd.tolist()
        if not math.isfinite(sum(ql) + sum(qdl)):  # a NaN or inf anywhere (one check, then the detail)
            self.check_state(q, qd)
        # Pinocchio's order (PIN_FROM_PAPER = 4, 1, 0, 2, 3) from the floats
        model, data, x_in, qp, vp = self._terms_in
        _PACK10(x_in, 0, ql[4], ql[1], ql[0], ql[2], ql[3], qdl[4], qdl[1], qdl[0], qdl[2], qdl[3])
        # computeAllTerms: M (upper triangle), nle, g, Jcom and the centroidal inertia in one pass;
        # centerOfMass with zero acceleration then gives COG, its rate and its drift acceleration
        pin.computeAllTerms(model, data, qp, vp)
        M = self._v_M.take(_M_TAKE)
        G = self._v_g.take(PAPER_FROM_PIN)
        C = self._v_nle.take(PAPER_FROM_PIN) - G
        jcom = self._v_jcom.take(_JCOM_TAKE)
        inertia_g = float(self._ig.inertia[2, 2])
        pin.centerOfMass(model, data, qp, vp, self._zero)
        x, y, _ = self._v_com.tolist()
        xd, yd, _ = self._v_vcom.tolist()
        ax, ay, _ = self._v_acom.tolist()
        r2 = x * x + y * y
        if r2 < 1e-12:
            raise ModelError(f"centre of gravity on the pivot (q={q.tolist()}): phi_G undefined")
        cross = x * yd - y * xd
        # Eq. (12): d2/dt2 atan2(y, x) = (x yddot - y xddot)/r^2 - 2 (r . rdot)(r x rdot)/r^4
        (a0, a1, a2, a3, a4), (b0, b1, b2, b3, b4) = jcom.tolist()
        L = ((x * b0 - y * a0) / r2, (x * b1 - y * a1) / r2, (x * b2 - y * a2) / r2, (x * b3 - y * a3) / r2,
             (x * b4 - y * a4) / r2)
        K = (x * ay - y * ax) / r2 - 2.0 * (x * xd + y * yd) * cross / (r2 * r2)
        gx, gy = self._g_xy
        phi_grav = self.mass * (x * gy - y * gx) / (inertia_g + self.mass * r2)  # Eq. (18)
        # the closure terms, L and the COG vectors in one array (views of it), built from floats
        flat = np.empty(25)
        _PACK25(flat, 0, *kin.closure_floats(ql, qdl, self._lengths_f), x, y, xd, yd, ax, ay, *L)
        return Terms(M=M, C=C, G=G, psi=flat[2:12].reshape(2, 5), psi_dot_qdot=flat[12:14], closure=flat[0:2],
                     L=flat[20:25], K=K, com=flat[14:16], com_dot=flat[16:18], jcom=jcom, com_drift=flat[18:20],
                     phi_g=math.atan2(y, x), phi_g_dot=cross / r2, phi_grav=phi_grav, inertia_g=inertia_g,
                     mass=self.mass)

    def mass_and_bias(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Only M and C + G (paper order): the cheaper call the simulator's integrator needs."""
        qp, vp = q[PIN_FROM_PAPER], qd[PIN_FROM_PAPER]
        M = pin.crba(self.model, self.data, qp)
        nle = pin.nonLinearEffects(self.model, self.data, qp, vp)
        return M.take(_M_TAKE), nle[PAPER_FROM_PIN]

    def com(self, q: np.ndarray) -> np.ndarray:
        """Centre of gravity in the floor frame (m)."""
        return np.array(pin.centerOfMass(self.model, self.data, self.to_pin(q))[:2])

    def com_jacobian(self, q: np.ndarray) -> np.ndarray:
        """2x5 Jacobian of the centre of gravity (m/rad), paper order."""
        J = pin.jacobianCenterOfMass(self.model, self.data, self.to_pin(q))
        return np.array(J[:2, PAPER_FROM_PIN])

    def phi_g(self, q: np.ndarray, qd: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        """Eq. (11) and its rate: (phi_G rad, phi_G_dot rad/s, COG m, COG rate m/s)."""
        com = self.com(q)
        com_dot = self.com_jacobian(q) @ np.asarray(qd, dtype=float)
        r2 = float(com @ com)
        return (math.atan2(com[1], com[0]), float((com[0] * com_dot[1] - com[1] * com_dot[0]) / r2),
                com, com_dot)

    def inertia_about_com(self, q: np.ndarray) -> float:
        """I_G of Eq. (18): the robot's moment of inertia about its own centre of gravity (kg m^2)."""
        pin.ccrba(self.model, self.data, self.to_pin(q), self._zero)
        return float(self.data.Ig.inertia[2, 2])

    def energy(self, q: np.ndarray, qd: np.ndarray) -> tuple[float, float]:
        """(kinetic, potential) energy in J; potential is zero with the COG at the pivot's height."""
        M, _ = self.mass_and_bias(q, qd)
        qd = np.asarray(qd, dtype=float)
        com = self.com(q)
        return 0.5 * float(qd @ M @ qd), -self.mass * float(self.gravity_vector @ com)

    def vertices(self, q: np.ndarray) -> np.ndarray:
        """World (floor-frame) positions of the loop vertices, rows in :data:`VERTEX_NAMES` order (m)."""
        # kinematics.chain_points' arithmetic on plain floats (the simulator asks every control tick)
        t1, t2, t3, _t4, phi = np.asarray(q, dtype=float).tolist()
        l1, l2, l3, l4, _l5 = self._lengths_f
        v1x, v1y = l2 * math.cos(t2), l2 * math.sin(t2)
        local = np.array(((0.0, 0.0), (v1x, v1y), (v1x + l1 * math.cos(t1 + t2), v1y + l1 * math.sin(t1 + t2)),
                          (l3 + l4 * math.cos(t3), 0.0 + l4 * math.sin(t3)), (l3, 0.0)))
        c, s = math.cos(phi), math.sin(phi)
        R = np.array([[c, -s], [s, c]])
        return local @ R.T

    def vertex_heights(self, q: np.ndarray) -> tuple[float, float, float, float, float]:
        """Heights above the floor (floor-frame y, m) of the loop vertices in :data:`VERTEX_NAMES` order.

        Plain-float arithmetic: equal to ``vertices(q)[:, 1]`` to round-off (the matrix product there
        may fuse multiply-adds), for a cheap test of how far each vertex is from the floor.
        """
        t1, t2, t3, _t4, phi = np.asarray(q, dtype=float).tolist()
        l1, l2, l3, l4, _l5 = self._lengths_f
        c, s = math.cos(phi), math.sin(phi)
        v1x, v1y = l2 * math.cos(t2), l2 * math.sin(t2)
        tx, ty = v1x + l1 * math.cos(t1 + t2), v1y + l1 * math.sin(t1 + t2)
        v4x, v4y = l3 + l4 * math.cos(t3), l4 * math.sin(t3)
        return (0.0, s * v1x + c * v1y, s * tx + c * ty, s * v4x + c * v4y, s * l3)

    @cached_property
    def torque_columns(self) -> np.ndarray:
        """5 x 2: generalised forces of unit torque on each actuator (``RobotParams.actuated_joints``)."""
        return self.case.torque_map


class RobotModel:
    """The robot as configured: parameters, cases and a cache of per-case Pinocchio models."""

    def __init__(self, robot: RobotParams, cases: dict[str, ContactCase]) -> None:
        self.robot = robot
        self.cases = cases
        self._models: dict[tuple[str, float], CaseModel] = {}

    @classmethod
    def load(cls, config: str | Path | None = None) -> RobotModel:
        """Read robot.yaml, fivebar.urdf and cases.yaml from ``config`` (default: the package's)."""
        cdir = Path(config) if config is not None else config_dir()
        robot = RobotParams.from_yaml(cdir / "robot.yaml")
        geometry = read_urdf_geometry(cdir / "fivebar.urdf", robot)
        return cls(robot, load_cases(robot, cdir / "cases.yaml", geometry))

    def case(self, name: str) -> ContactCase:
        """The contact case called ``name``; :class:`ModelError` lists the known ones otherwise."""
        try:
            return self.cases[name]
        except KeyError:
            raise ModelError(f"unknown contact case {name!r}; known: {sorted(self.cases)}") from None

    def case_model(self, name: str, slope: float = 0.0) -> CaseModel:
        """The (cached) Pinocchio model of case ``name`` on a floor of ``slope`` rad."""
        key = (name, float(slope))
        if key not in self._models:
            self._models[key] = CaseModel(self.case(name), self.robot.gravity, slope)
        return self._models[key]
