"""A robot that differs from Table 1, and the offline excitation run on it.

:class:`PlantTruth` is a complete description of one physical robot: its links (mass, centre of
mass, inertia), every loop joint's Coulomb and viscous friction, the motors' torque gains (applied
joint torque per reported effort), the encoders' zero errors and the gyro's bias and scale. The
tools under test never see it; they see the :class:`~fivebar_ros.identification.recording.Recording`
that :func:`run_excitation` produces: the loop lying on the floor link of a contact case, driven
along an excitation by a computed-torque tracking controller built on the Table 1 model, sensed as
the driver reports it (quantised encoders, noisy rates, the reported efforts).

The excitation dynamics are the fixed-base constrained forward dynamics of the case's Pinocchio
model with phi held (``[M Psi'; Psi 0]`` on theta1..theta4, Baumgarte-stabilised, RK4, then the
shape projected back onto the loop), friction and torque gains included: the shared resting dynamics
(:func:`fivebar_ros.sim.multistep.rest_accelerations`) has neither, and the tests compare the two
without them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from fivebar_ros.errors import InputError
from fivebar_ros.identification.excitation import Fourier, closure_shape, motion, start_shape
from fivebar_ros.identification.loop import FixedLoop, inertial_vector, param_names
from fivebar_ros.identification.recording import Payload, Recording
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.cases import load_cases
from fivebar_ros.model.dynamics import PIN_FROM_PAPER, RobotModel
from fivebar_ros.model.plant_description import COULOMB_SMOOTHING, PlantDescription, UncertaintySet
from fivebar_ros.model.robot import RobotParams


@dataclass
class PlantTruth:
    """One physical robot (hidden from the tools). ``friction`` is 5 x 2 (Coulomb N m, viscous N m s/rad)
    in ``RobotParams.loop_joints`` order; ``gains`` (2,) per actuated joint; ``encoder_error`` (4,) rad
    is what the current device table's offsets lack (true angle = reading + error), encoder order."""

    robot: RobotParams
    friction: np.ndarray
    gains: np.ndarray
    encoder_error: np.ndarray = field(default_factory=lambda: np.zeros(4))
    gyro_bias: float = 0.0
    gyro_scale: float = 1.0

    def params(self) -> np.ndarray:
        """The full parameter vector in :func:`~fivebar_ros.identification.loop.param_names` order."""
        return np.concatenate([inertial_vector(self.robot), self.friction.ravel(), self.gains])

    def with_payload(self, payload: Payload | None) -> RobotParams:
        """The robot with ``payload`` clamped on its link (masses and inertias combined)."""
        if payload is None:
            return self.robot
        pi = inertial_vector(self.robot)
        i = list(self.robot.loop_links).index(payload.link)
        pi[4 * i:4 * i + 4] += payload.inertial()
        from fivebar_ros.identification.loop import robot_from_inertial

        return robot_from_inertial(self.robot, pi)


def truth_from_description(desc: PlantDescription) -> PlantTruth:
    """A :class:`PlantTruth` from a plant of the uncertainty set (:mod:`fivebar_ros.model.plant_description`:
    its reading = true angle + offset, so the table's missing correction is minus its offset)."""
    robot = desc.robot
    friction = np.array([[desc.joint_friction(j).coulomb, desc.joint_friction(j).viscous] for j in robot.loop_joints])
    return PlantTruth(robot, friction, desc.gains(), -desc.offsets(), float(desc.gyro_bias), float(desc.gyro_scale))


def sample_realistic(k: int, seed: int = 0, name: str = "realistic") -> PlantTruth:
    """Plant ``k`` of ``seed`` from config/uncertainty.yaml's set ``name``."""
    return truth_from_description(UncertaintySet.from_yaml(name=name).sample(k, seed))


def sample_plant(nominal: RobotParams, seed: int, mass_rel: float = 0.06, com_abs: float = 0.006,
                 inertia_rel: float = 0.15, coulomb: tuple[float, float] = (0.01, 0.08),
                 viscous: tuple[float, float] = (0.002, 0.02), gain_rel: float = 0.08,
                 encoder_abs: float = 0.03, gyro_bias_abs: float = 0.02, gyro_scale_rel: float = 0.03) -> PlantTruth:
    """A seeded robot around ``nominal``: masses x (1 +- mass_rel), COM +- com_abs m along and across
    each link, inertias x (1 +- inertia_rel), friction uniform in the ranges, gains x (1 +- gain_rel),
    encoder errors +- encoder_abs rad, gyro bias +- gyro_bias_abs rad/s and scale 1 +- gyro_scale_rel
    (uniform draws)."""
    rng = np.random.default_rng(seed)
    links = {}
    for name, link in nominal.links.items():
        links[name] = replace(link, mass=link.mass * (1 + rng.uniform(-mass_rel, mass_rel)),
                              com_distance=link.com_distance + rng.uniform(-com_abs, com_abs),
                              com_offset=link.com_offset + rng.uniform(-com_abs, com_abs),
                              inertia=link.inertia * (1 + rng.uniform(-inertia_rel, inertia_rel)))
    robot = replace(nominal, links=links)
    n = len(nominal.loop_joints)
    friction = np.column_stack([rng.uniform(*coulomb, n), rng.uniform(*viscous, n)])
    gains = 1.0 + rng.uniform(-gain_rel, gain_rel, 2)
    return PlantTruth(robot, friction, gains, rng.uniform(-encoder_abs, encoder_abs, 4),
                      float(rng.uniform(-gyro_bias_abs, gyro_bias_abs)), float(1 + rng.uniform(-gyro_scale_rel, gyro_scale_rel)))


def plant_model(robot: RobotParams) -> RobotModel:
    """A :class:`RobotModel` of ``robot`` (its geometry and inertias; the package's cases)."""
    return RobotModel(robot, load_cases(robot))


@dataclass(frozen=True)
class SensorNoise:
    """The driver's view: encoder counts per turn, rate noise (rad/s), effort noise (N m), gyro noise."""

    encoder_counts: int = 16384
    velocity_sigma: float = 0.01
    effort_sigma: float = 0.005
    gyro_sigma: float = 0.002


class FixedBaseSim:
    """The loop lying on the floor link of ``case``: constrained forward dynamics with friction and gains."""

    #: rad/s: the Coulomb friction's smoothing (tanh) rate, the plant descriptions' and the rolling
    #: simulator's (so that this plant and the mock driver's have one friction law)
    SMOOTH = COULOMB_SMOOTHING

    def __init__(self, robot: RobotParams, friction: np.ndarray, gains: np.ndarray, case: str = "A",
                 baumgarte: float = 20.0) -> None:
        self.robot_model = plant_model(robot)
        self.loop = FixedLoop(self.robot_model, case)
        self.friction = np.asarray(friction, dtype=float)
        self.gains = np.asarray(gains, dtype=float)
        self.w = float(baumgarte)
        self._model = self.loop.case_model.model
        self._data = self._model.createData()

    def accelerations(self, th: np.ndarray, thd: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """theta_ddot (4,) under the reported motor efforts ``effort`` (2,, N m)."""
        q = np.append(th, 0.0)[PIN_FROM_PAPER]
        v = np.append(thd, 0.0)[PIN_FROM_PAPER]
        M = pin.crba(self._model, self._data, q)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.nonLinearEffects(self._model, self._data, q, v)
        order = [2, 1, 3, 4]  # Pinocchio coordinates of theta1..theta4
        Mt = M[np.ix_(order, order)]
        ht = h[order]
        tau = self.loop.torque_map[:4] @ (self.gains * effort) - self.friction_torque(thd)
        c, P, pdq = kin.closure_terms(th, thd, self.loop.lengths)
        P = P[:, :4]
        kkt = np.zeros((6, 6))
        kkt[:4, :4], kkt[:4, 4:], kkt[4:, :4] = Mt, P.T, P
        rhs = np.concatenate([tau - ht, -pdq - 2.0 * self.w * (P @ thd) - self.w ** 2 * c])
        return np.linalg.solve(kkt, rhs)[:4]

    def friction_torque(self, thd: np.ndarray) -> np.ndarray:
        """Generalised friction forces opposing the motion on theta1..theta4 (N m)."""
        w = self.loop.joint_rates(thd)
        tj = self.friction[:, 0] * np.tanh(w / self.SMOOTH) + self.friction[:, 1] * w
        return self.loop._joint_rates.T @ tj

    def step(self, th: np.ndarray, thd: np.ndarray, effort: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step with the efforts held, then back onto the loop (shape by least squares, rates
        onto the tangent space)."""
        acc = self.accelerations
        k1v, k1a = thd, acc(th, thd, effort)
        k2v = thd + 0.5 * dt * k1a
        k2a = acc(th + 0.5 * dt * k1v, k2v, effort)
        k3v = thd + 0.5 * dt * k2a
        k3a = acc(th + 0.5 * dt * k2v, k3v, effort)
        k4v = thd + dt * k3a
        k4a = acc(th + dt * k3v, k4v, effort)
        th_n = th + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        thd_n = thd + dt / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
        th_n = kin.project_to_closure(th_n, self.loop.lengths, tol=1e-11)
        return th_n, kin.project_velocity(th_n, thd_n, self.loop.lengths)


class TrackingController:
    """Computed torque on a model (default Table 1, no friction) plus PD on the motor angles, for
    running an excitation on the robot lying on its floor link (the same law runs the real robot)."""

    def __init__(self, loop: FixedLoop, traj: Fourier, theta0: np.ndarray, params: np.ndarray | None = None,
                 kp: float = 40.0, kd: float = 3.0, ramp: float = 1.0, torque_limit: float = 5.0) -> None:
        self.loop, self.traj, self.kp, self.kd, self.ramp, self.limit = loop, traj, kp, kd, ramp, torque_limit
        self.params = params if params is not None else np.concatenate(
            [inertial_vector(loop.robot), np.zeros(loop.n_params - loop.n_pi - 2), np.ones(2)])
        self._theta = np.asarray(theta0, dtype=float)
        self._mu_start = traj.motor(0.0)[0][0]

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Motor angle, rate, acceleration references (2,): the excitation blended in over ``ramp`` s."""
        mu, mud, mudd = (v[0] for v in self.traj.motor(t))
        if t >= self.ramp:
            return mu, mud, mudd
        s = t / self.ramp
        b, bd, bdd = 10 * s**3 - 15 * s**4 + 6 * s**5, (30 * s**2 - 60 * s**3 + 30 * s**4) / self.ramp, \
            (60 * s - 180 * s**2 + 120 * s**3) / self.ramp**2
        d = mu - self._mu_start
        return self._mu_start + b * d, bd * d + b * mud, bdd * d + 2 * bd * mud + b * mudd

    def __call__(self, t: float, th: np.ndarray, thd: np.ndarray) -> np.ndarray:
        mu, mud, mudd = self.reference(t)
        S = self.loop._S
        self._theta = closure_shape(self.loop, mu, self._theta)
        J = np.vstack([kin.psi(self._theta, self.loop.lengths)[:, :4], S])
        thd_r = np.linalg.solve(J, np.concatenate([np.zeros(2), mud]))
        thdd_r = np.linalg.solve(J, np.concatenate([-kin.psi_dot_qdot(self._theta, thd_r, self.loop.lengths), mudd]))
        ff = self.loop.motor_torques(self.params, self._theta, thd_r, thdd_r)
        u = ff + self.kp * (mu - S @ th) + self.kd * (mud - S @ thd)
        if not np.all(np.isfinite(u)):
            raise InputError(f"tracking controller: non-finite torque {u.tolist()} at t={t:.3f} s")
        return np.clip(u, -self.limit, self.limit)  # saturation: its own step, the robot's effort limit


def run_excitation(truth: PlantTruth, traj: Fourier, theta0: np.ndarray, case: str = "A", duration: float = 30.0,
                   rate_hz: float = 500.0, payload: Payload | None = None, noise: SensorNoise | None = None,
                   seed: int = 0) -> Recording:
    """Run ``traj`` on ``truth`` lying on the floor link of ``case`` (from rest at the shape closing
    the loop near ``theta0`` at the trajectory's start) and record it as the driver would."""
    noise = noise or SensorNoise()
    rng = np.random.default_rng(seed)
    sim = FixedBaseSim(truth.with_payload(payload), truth.friction, truth.gains, case)
    nominal = FixedLoop(RobotModel.load(), case)
    th = start_shape(sim.loop, traj.motor(0.0)[0][0], np.asarray(theta0, dtype=float))
    thd = np.zeros(4)
    # the controller's model: Table 1 with the known payload on its link (no friction, unit gains)
    ff = np.concatenate([inertial_vector(RobotModel.load().robot), np.zeros(nominal.n_params - nominal.n_pi - 2),
                         np.ones(2)])
    if payload is not None:
        i = list(truth.robot.loop_links).index(payload.link)
        ff[4 * i:4 * i + 4] += payload.inertial()
    ctrl = TrackingController(nominal, traj, th, ff)
    dt = 1.0 / rate_hz
    n = int(round(duration * rate_hz))
    names = truth.robot.encoder_joints
    res = 2.0 * math.pi / noise.encoder_counts
    pos, vel, eff, gyr = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros(n)
    act = [list(names).index(j) for j in truth.robot.actuated_joints]
    A = sim.loop.case.A
    for k in range(n):
        x_enc = sim.loop.encoder_angles(th[None])[0]
        x_rate = sim.loop.encoder_rates(thd[None])[0]
        pos[k] = kin.wrap_angle(np.round(x_enc / res) * res)  # a calibrated device table
        vel[k] = x_rate + noise.velocity_sigma * rng.standard_normal(4)
        # the base_link's absolute rate with phi held: phi_dot = 0 = A[4] (x_dot, base rate)
        base_rate = -float(A[4, :4] @ x_rate) / float(A[4, 4])
        gyr[k] = truth.gyro_scale * base_rate + truth.gyro_bias + noise.gyro_sigma * rng.standard_normal()
        meas_th = sim.loop.model_angles(pos[k][None])[0]  # the controller's view
        u = ctrl(k * dt, _unwrap_like(meas_th, th), sim.loop.model_rates(vel[k][None])[0])
        eff[k, act] = u + noise.effort_sigma * rng.standard_normal(2)
        th, thd = sim.step(th, thd, u, dt)
        _check_floor(sim, th, thd, u, k * dt, k % 10 == 0)
    t = np.arange(n) * dt
    return Recording(tuple(names), t, pos, vel, eff, t.copy(), gyr, case, payload, f"simulated excitation (case {case})")


def run_jog(truth: PlantTruth, theta0: np.ndarray, case: str = "A", amplitude: float = 0.5, duration: float = 8.0,
            rate_hz: float = 500.0, flat: bool = True, noise: SensorNoise | None = None, seed: int = 0) -> Recording:
    """A small-torque jog, open loop: a sine of ``amplitude`` N m (1 Hz) on the first motor for the
    first half of ``duration``, then on the second; the robot flat on a table (no gravity in its
    plane) unless ``flat`` is false. A reversed motor is a negative gain in ``truth``."""
    noise = noise or SensorNoise()
    rng = np.random.default_rng(seed)
    robot = replace(truth.robot, gravity=1e-9) if flat else truth.robot
    sim = FixedBaseSim(robot, truth.friction, truth.gains, case)
    th, thd = np.asarray(theta0, dtype=float), np.zeros(4)
    dt, n = 1.0 / rate_hz, int(round(duration * rate_hz))
    names = truth.robot.encoder_joints
    act = [list(names).index(j) for j in truth.robot.actuated_joints]
    res = 2.0 * math.pi / noise.encoder_counts
    pos, vel, eff = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4))
    for k in range(n):
        t = k * dt
        pos[k] = kin.wrap_angle(np.round(sim.loop.encoder_angles(th[None])[0] / res) * res)
        vel[k] = sim.loop.encoder_rates(thd[None])[0] + noise.velocity_sigma * rng.standard_normal(4)
        u = np.zeros(2)
        u[0 if t < duration / 2 else 1] = amplitude * math.sin(2.0 * math.pi * t)
        eff[k, act] = u
        th, thd = sim.step(th, thd, u, dt)
    stamps = np.arange(n) * dt
    return Recording(tuple(names), stamps, pos, vel, eff, case=case, source=f"simulated jog (case {case})")


def _check_floor(sim: FixedBaseSim, th: np.ndarray, thd: np.ndarray, u: np.ndarray, t: float, forces: bool) -> None:
    """:class:`InputError` if a vertex went through the floor or (every call with ``forces``) the floor
    would have to pull the floor link down: the run would not be what a robot does."""
    h = sim.loop.case_model.vertex_heights(np.append(th, 0.0))
    if min(h[1], h[2], h[3]) <= 0.0:
        raise InputError(f"excitation: a vertex reached the floor at t={t:.3f} s (theta={np.round(th, 4).tolist()} rad)")
    if forces:
        thdd = sim.accelerations(th, thd, u)
        rc = sim.loop.reactions(inertial_vector(sim.loop.robot), th, thd, thdd, sim.gains * u)
        if min(rc.normal_pivot, rc.normal_far) <= 0.0:
            raise InputError(f"excitation: the floor link lifts at t={t:.3f} s (normal forces "
                             f"{rc.normal_pivot:.2f} N, {rc.normal_far:.2f} N)")


def _unwrap_like(theta: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``theta`` shifted by whole turns to be within pi of ``ref`` (rad)."""
    return ref + np.asarray(kin.wrap_angle(theta - ref))


__all__ = ["FixedBaseSim", "PlantTruth", "SensorNoise", "TrackingController", "motion", "param_names", "run_jog",
           "plant_model", "run_excitation", "sample_plant", "sample_realistic", "truth_from_description"]
