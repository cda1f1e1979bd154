"""The five-bar lying on one of its links: a fixed-base closed chain with two motors.

With the floor link held by the floor (phi = 0, phi_dot = 0), a contact case's Pinocchio model
(:class:`fivebar_ros.model.dynamics.CaseModel`, coordinates q = (theta1..theta4, phi)) is a
fixed-base tree cut at the model coupling theta5; the loop closes through ``Psi q_dot = 0``.
This module gives, for that system:

- the physical parameter vector (:data:`PARAM_NAMES`): per physical link its mass, first moments
  and z inertia about the origin of its URDF frame, ``(m, m c_x, m c_y, I_zz,O)`` (kg, kg m, kg m,
  kg m^2; config/fivebar.urdf frames, front view), then per physical loop joint its Coulomb and
  viscous friction (N m, N m s/rad), then each motor's torque gain (applied joint torque divided by
  the reported effort, dimensionless);
- the inverse-dynamics regressor on theta1..theta4 from Pinocchio's
  ``computeJointTorqueRegressor`` (parameters ``Inertia.toDynamicParameters()``), mapped to the
  physical parameters, and its projection onto the loop's null space: the two motor torques
  ``N' (Y pi + F f) = k * u`` with ``N`` the admissible motions per unit motor rate;
- the floor's reactions at the two ends of the floor link (normal and tangential, N), to keep the
  floor link on the floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from fivebar_ros.errors import InputError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.cases import ContactCase, load_cases
from fivebar_ros.model.dynamics import PAPER_FROM_PIN, PIN_FROM_PAPER, CaseModel, RobotModel
from fivebar_ros.model.plant_description import COULOMB_SMOOTHING
from fivebar_ros.model.robot import RobotParams
from fivebar_ros.model.urdf import com_in_link_frame

#: per link: mass, first moments along x and y of the URDF link frame, z inertia about its origin
LINK_FIELDS = ("m", "mcx", "mcy", "izz")
#: per joint: Coulomb (N m) and viscous (N m s/rad) friction
JOINT_FIELDS = ("fc", "fv")
#: Pinocchio's dynamic parameters of one body that planar motion about z excites (m, mc_x, mc_y, I_zz)
_PIN_PLANAR = (0, 1, 2, 9)


def param_names(robot: RobotParams) -> tuple[str, ...]:
    """Names of the parameter vector: ``<link>.<field>``, ``<joint>.<fc|fv>``, ``<motor joint>.gain``."""
    names = [f"{link}.{f}" for link in robot.loop_links for f in LINK_FIELDS]
    names += [f"{joint}.{f}" for joint in robot.loop_joints for f in JOINT_FIELDS]
    names += [f"{joint}.gain" for joint in robot.actuated_joints]
    return tuple(names)


def n_inertial(robot: RobotParams) -> int:
    """Number of inertial parameters (4 per link)."""
    return 4 * len(robot.loop_links)


def inertial_vector(robot: RobotParams) -> np.ndarray:
    """The inertial parameters of ``robot`` (Table 1 or a plant) in :func:`param_names` order."""
    out = []
    for name in robot.loop_links:
        link = robot.links[name]
        cx, cy = com_in_link_frame(robot, link)
        m = link.mass
        out += [m, m * cx, m * cy, link.inertia + m * (cx * cx + cy * cy)]
    return np.array(out)


def robot_from_inertial(robot: RobotParams, pi: np.ndarray) -> RobotParams:
    """``robot`` with its link masses, centres of mass and inertias replaced by ``pi`` (inverse of
    :func:`inertial_vector`; the COM is written along the link from ``com_from`` with its offset)."""
    links = dict(robot.links)
    for i, name in enumerate(robot.loop_links):
        m, mcx, mcy, izz = (float(v) for v in pi[4 * i:4 * i + 4])
        if not (m > 0.0 and math.isfinite(m)):
            raise InputError(f"{name}: mass {m!r} kg must be positive")
        cx, cy = mcx / m, mcy / m
        ic = izz - m * (cx * cx + cy * cy)
        if not ic > 0.0:
            raise InputError(f"{name}: inertia about the centre of mass {ic!r} kg m^2 must be positive")
        link = links[name]
        probe = com_in_link_frame(robot, replace(link, com_distance=0.0, com_offset=0.0))
        if probe[0] == 0.0:  # the frame's origin is com_from: the COM is (distance, offset)
            dist, off = cx, cy
        else:  # measured from the far end: x = length - distance, y = -offset
            dist, off = link.length - cx, -cy
        links[name] = replace(link, mass=m, com_distance=dist, com_offset=off, inertia=ic)
    return replace(robot, links=links)


def _frame_maps(robot: RobotParams, case_name: str) -> dict[int, tuple[str, float, float, float]]:
    """Per model label: (physical link, alpha, beta, gamma) with the model-frame COM
    ``(alpha + beta c_x, gamma c_y)`` of the URDF-frame COM (c_x, c_y), found by building the case with
    two probe geometries (the case labelling's own code decides each link's direction and view)."""
    probes = []
    for k in (1, 2):
        geom = {name: (lp.length, 0.1 * k * lp.length, 0.01 * k, lp.mass, lp.inertia) for name, lp in robot.links.items()}
        probes.append(load_cases(robot, None, geom)[case_name])
    out: dict[int, tuple[str, float, float, float]] = {}
    for l1, l2 in zip(probes[0].links, probes[1].links, strict=True):
        length = robot.links[l1.name].length
        beta = (l2.com[0] - l1.com[0]) / (0.1 * length)
        alpha = l1.com[0] - beta * 0.1 * length
        gamma = (l2.com[1] - l1.com[1]) / 0.01
        out[l1.label] = (l1.name, round(alpha / length) * length, float(round(beta)), float(round(gamma)))
    return out


@dataclass(frozen=True)
class Reactions:
    """The floor's reaction on the floor link (N): normal at its pivot end and far end, total tangential."""

    normal_pivot: float
    normal_far: float
    tangential: float


class FixedLoop:
    """The loop lying on the floor link of contact case ``case`` (phi held at 0 by the floor).

    Built from a :class:`RobotModel` (its geometry; the inertial values are only the reference for the
    regressor's frames and are not used by :meth:`regressor`).
    """

    def __init__(self, robot_model: RobotModel, case: str = "A") -> None:
        self.robot_model = robot_model
        self.robot = robot_model.robot
        self.case: ContactCase = robot_model.case(case)
        self.case_model: CaseModel = robot_model.case_model(case)
        self.lengths = self.case.lengths
        self.model = self.case_model.model
        self.data = self.model.createData()
        self.names = param_names(self.robot)
        self.n_pi = n_inertial(self.robot)
        self.n_params = len(self.names)
        self._T = self._inertial_map(case)
        # friction: per physical loop joint, its model joint's relative rate over theta1..theta4
        sel = {1: (1, 0, 0, 0), 2: (0, 1, 0, 0), 3: (0, 0, 1, 0), 4: (0, 0, 0, 1), 5: (-1, -1, 1, 1)}
        self._joint_rates = np.array([sel[self.case.joints.index(j) + 1] for j in self.robot.loop_joints], dtype=float)
        self.torque_map = self.case.torque_map  # 5 x 2
        self._S = self.torque_map[:4].T  # motor rates = S theta_dot
        self._A4 = self.case.A[:4, :4]
        self._b4 = self.case.b[:4]

    def _inertial_map(self, case: str) -> np.ndarray:
        """50 x n_pi: Pinocchio's body parameters (joint order) from the physical inertial parameters."""
        maps = _frame_maps(self.robot, case)
        links = list(self.robot.loop_links)
        T = np.zeros((50, self.n_pi))
        label_of_pin = [3, 2, 1, 4, 5]  # Pinocchio joints phi, theta2, theta1, theta3, theta4 carry these links
        for jp, label in enumerate(label_of_pin):
            name, a, b, g = maps[label]
            c = 4 * links.index(name)
            r = 10 * jp
            T[r + 0, c + 0] = 1.0                                    # m
            T[r + 1, c + 0], T[r + 1, c + 1] = a, b                  # m c_x = a m + b (m c_x,urdf)
            T[r + 2, c + 2] = g                                      # m c_y = g (m c_y,urdf)
            T[r + 9, c + 0], T[r + 9, c + 1], T[r + 9, c + 3] = a * a, 2 * a * b, 1.0  # parallel axis
        return T

    # -- coordinates -------------------------------------------------------------------------
    def model_angles(self, encoders: np.ndarray) -> np.ndarray:
        """Model theta1..theta4 (rad, N x 4, unwrapped) from the encoder angles (N x 4, encoder order)."""
        return np.asarray(encoders, dtype=float) @ self._A4.T + self._b4

    def model_rates(self, encoder_rates: np.ndarray) -> np.ndarray:
        """Model rates (N x 4) from encoder rates (N x 4): the theta rows of A are relative angles."""
        return np.asarray(encoder_rates, dtype=float) @ self._A4.T

    def encoder_angles(self, theta: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`model_angles` (N x 4, rad)."""
        return np.linalg.solve(self._A4, (np.asarray(theta, dtype=float) - self._b4).T).T

    def encoder_rates(self, theta_dot: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`model_rates`."""
        return np.linalg.solve(self._A4, np.asarray(theta_dot, dtype=float).T).T

    def joint_rates(self, theta_dot: np.ndarray) -> np.ndarray:
        """Relative rates (rad/s) of the five physical loop joints (``RobotParams.loop_joints``)."""
        return np.asarray(theta_dot, dtype=float) @ self._joint_rates.T

    def null_space(self, theta: np.ndarray) -> np.ndarray:
        """4 x 2 ``N``: theta_dot per unit motor rate (``Psi N = 0``, ``S N = I``); raises
        :class:`InputError` at a singular shape (the motors do not determine the motion)."""
        P = kin.psi(theta, self.lengths)[:, :4]
        _, s, vt = np.linalg.svd(P)
        Q = vt[2:].T
        SQ = self._S @ Q
        if s[-1] < 1e-9 or abs(np.linalg.det(SQ)) < 1e-9:
            raise InputError(f"theta={np.asarray(theta).tolist()} rad: singular shape for the two motors")
        return Q @ np.linalg.inv(SQ)

    # -- regressor ---------------------------------------------------------------------------
    def _pin_state(self, theta: np.ndarray, theta_dot: np.ndarray, theta_ddot: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = np.append(theta, 0.0)[PIN_FROM_PAPER]
        v = np.append(theta_dot, 0.0)[PIN_FROM_PAPER]
        a = np.append(theta_ddot, 0.0)[PIN_FROM_PAPER]
        return q, v, a

    def inertial_regressor(self, theta: np.ndarray, theta_dot: np.ndarray, theta_ddot: np.ndarray) -> np.ndarray:
        """5 x n_pi: generalised forces (paper order theta1..4, phi) per inertial parameter."""
        q, v, a = self._pin_state(theta, theta_dot, theta_ddot)
        Y = pin.computeJointTorqueRegressor(self.model, self.data, q, v, a)
        return Y[PAPER_FROM_PIN] @ self._T

    def friction_regressor(self, theta_dot: np.ndarray, deadband: float = 0.0) -> np.ndarray:
        """4 x 10: generalised friction-opposing forces on theta1..4 per (fc, fv) of each loop joint
        (the torque the motors must add to overcome it). The Coulomb column is the plants' smoothed sign,
        ``tanh(rate / COULOMB_SMOOTHING)`` (:data:`fivebar_ros.model.plant_description.COULOMB_SMOOTHING`,
        the friction law of every plant description and of the rolling simulator), so that a fit near
        a reversal is not biased by a sharper law than the plant's; it is 0 inside ``deadband`` rad/s."""
        w = self._joint_rates @ np.asarray(theta_dot, dtype=float)
        s = np.where(np.abs(w) > deadband, np.tanh(w / COULOMB_SMOOTHING), 0.0)
        F = np.zeros((4, 2 * len(w)))
        F[:, 0::2] = self._joint_rates.T * s
        F[:, 1::2] = self._joint_rates.T * w
        return F

    def motor_rows(self, theta: np.ndarray, theta_dot: np.ndarray, theta_ddot: np.ndarray,
                   effort: np.ndarray | None = None, deadband: float = 0.0) -> np.ndarray:
        """2 x n_params: the two motor-torque equations ``N' (Y pi + F f) - u * k = 0`` at one sample.

        ``effort`` (2,, N m) is the motors' reported torque u; None leaves the gain columns zero
        (then the rows are the torques the motors must apply, ``N' (Y pi + F f)``)."""
        N = self.null_space(theta)
        Y = self.inertial_regressor(theta, theta_dot, theta_ddot)[:4]
        F = self.friction_regressor(theta_dot, deadband)
        rows = np.zeros((2, self.n_params))
        rows[:, :self.n_pi] = N.T @ Y
        rows[:, self.n_pi:self.n_pi + F.shape[1]] = N.T @ F
        if effort is not None:
            rows[:, -2:] = -np.diag(np.asarray(effort, dtype=float))
        return rows

    def motor_torques(self, params: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray,
                      theta_ddot: np.ndarray) -> np.ndarray:
        """The efforts u (2,, N m) the motors must report for this motion with ``params``: (N'(Y pi + F f)) / k."""
        rows = self.motor_rows(theta, theta_dot, theta_ddot)
        return (rows @ params) / params[-2:]

    # -- the floor ---------------------------------------------------------------------------
    def reactions(self, pi: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray, theta_ddot: np.ndarray,
                  motor_torque: np.ndarray) -> Reactions:
        """The floor's forces on the floor link (N, floor frame): the phi row of the inverse dynamics is
        its moment about the pivot (the far end's normal force times l3); Newton for the whole robot
        ``F = m (a_G - g)`` gives the total. ``motor_torque`` (2,) are the applied joint torques."""
        Y = self.inertial_regressor(theta, theta_dot, theta_ddot)
        tau_floor = float(Y[4] @ pi - self.torque_map[4] @ motor_torque)
        l3 = float(self.lengths[2])
        # the whole robot's momentum rate from the regressor of the COM: the sum of m_i a_i
        total = self._linear_momentum_rate(pi, theta, theta_dot, theta_ddot)
        g = self.case_model.gravity_vector
        mass = float(sum(pi[4 * i] for i in range(len(self.robot.loop_links))))
        force = total - mass * g
        normal_far = tau_floor / l3
        return Reactions(float(force[1] - normal_far), normal_far, float(force[0]))

    def _linear_momentum_rate(self, pi: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray,
                              theta_ddot: np.ndarray) -> np.ndarray:
        """d/dt of the total linear momentum (N, floor frame): sum over bodies of m a_c, linear in pi."""
        q, v, a = self._pin_state(theta, theta_dot, theta_ddot)
        pin.forwardKinematics(self.model, self.data, q, v, a)
        body = self._T @ pi
        out = np.zeros(2)
        for jp in range(5):
            m, mcx, mcy = body[10 * jp:10 * jp + 3]
            oMi = self.data.oMi[jp + 1]
            # acceleration of the COM: a_O + alpha x r + w x (w x r), r = R (c); linear in (m, m c)
            acc = pin.getClassicalAcceleration(self.model, self.data, jp + 1, pin.ReferenceFrame.LOCAL)
            vel = self.data.v[jp + 1]
            w = float(vel.angular[2])
            alpha = float(acc.angular[2])
            a0 = oMi.rotation[:2, :2] @ acc.linear[:2]
            R = oMi.rotation[:2, :2]
            mr = R @ np.array([mcx, mcy])
            out += m * a0 + alpha * np.array([-mr[1], mr[0]]) - w * w * mr
        return out

    def com(self, pi: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """The loop's centre of mass (m, floor frame) at shape ``theta`` with inertial parameters ``pi``."""
        q = np.append(theta, 0.0)[PIN_FROM_PAPER]
        pin.forwardKinematics(self.model, self.data, q)
        body = self._T @ pi
        first = np.zeros(2)
        mass = 0.0
        for jp in range(5):
            m, mcx, mcy = body[10 * jp:10 * jp + 3]
            oMi = self.data.oMi[jp + 1]
            first += m * oMi.translation[:2] + oMi.rotation[:2, :2] @ np.array([mcx, mcy])
            mass += m
        return first / mass
