"""Rolling simulator: the closed chain rolling about the pivot under a fixed-rate controller.

The plant is Eq. (8) with the loop-closure constraint (7), integrated in the paper's coordinates
``q = (theta1..theta4, phi)`` with classical RK4 at ``physics_dt``. Each derivative solves the
constrained forward dynamics ``[M Psi'; Psi 0] (q_ddot, -f) = (tau - C - G, -Psi_dot q_dot - b)``
with Baumgarte stabilisation ``b = 2 zeta w Psi q_dot + w^2 c(q)``; after every step the state is
projected back onto the constraint manifold (positions by least squares, velocities by the
mass-weighted projection, which leaves the kinetic energy of the admissible motion untouched).
Both run in Pinocchio's C++ (``forwardDynamics`` and ``impulseDynamics`` with the loop's Jacobian,
the fast path); :meth:`RollingSimulator.accelerations_kkt` keeps the dense KKT solve as the reference.

Plant and model. The simulated plant is ``model`` (its links) with ``config``'s actuator torque gains
and joint friction (:func:`plant_config` from a
:class:`~fivebar_ros.model.plant_description.PlantDescription`); the controller runs on its own
model (``controller.model``), which may differ: it is then given the plant's true state and computes
its own terms (no sensor model here: encoder offsets, gyro errors and latencies are the mock driver's).

The controller runs at ``rate_hz`` with a zero-order hold on its torques. Events checked every
control period: ``landed`` (a vertex other than link 3's reaches the floor), ``fell_back`` (phi <= 0:
link 3 back on the floor), ``lift_off`` (normal force at the pivot <= 0), ``slip`` (|tangential| >
mu * normal) and ``singular`` (the active mode matrix above cond_limit; it flags, it does not stop).
The ground reaction at the pivot is ``F = m (a_G - g)`` (Newton for the whole robot).
"""

from __future__ import annotations

import math
import operator
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.contact import LANDING_CANDIDATES, landing_vertex
from fivebar_ros.control.law import PAPER_SHAPE, StepResult, SwitchingController, solve
from fivebar_ros.model.dynamics import PAPER_FROM_PIN, PIN_FROM_PAPER, CaseModel
from fivebar_ros.errors import ClosureError, ConfigError, InputError
from fivebar_ros.model import plant_description as pd

#: Sec. 4.1 initial state: shape (288, 108, 72, 72) deg, phi 20 deg, phi_dot = phi_G_dot = 68 deg/s
PAPER_Q0 = np.array([*PAPER_SHAPE, math.radians(20.0)])
PAPER_QD0 = np.array([0.0, 0.0, 0.0, 0.0, math.radians(68.0)])

#: m: a landing candidate vertex closer to the floor than this (by the float heights) is tested with
#: the shared criterion on the exact vertices (far above round-off, far below a physics step's travel)
NEAR_FLOOR = 1e-9

#: doubles written straight into a preallocated array's buffer (``_PACK10(array, 0, *ten_floats)``)
_PACK10: Callable[..., None] = struct.Struct("10d").pack_into  # (numpy arrays are buffers; typed loosely)
_PACK12: Callable[..., None] = struct.Struct("12d").pack_into  # (numpy arrays are buffers; typed loosely)

#: the heights of the landing candidates out of CaseModel.vertex_heights (one C call, not a generator)
_candidate_heights = operator.itemgetter(*LANDING_CANDIDATES)

#: events that end a run (``singular`` only flags)
TERMINAL_EVENTS = ("landed", "fell_back", "lift_off", "slip")

#: the motors' torque columns, by physical joint (config/robot.yaml's actuated_joints, in that order)
MOTOR_TORQUE_COLUMNS = ("tau_left_motor", "tau_right_motor")

#: the CSV's columns (SI, rad): time, mode, phi and phi_G with rates, theta1..theta4 and rates in the
#: case's model labels; ``tau1..tau4`` the generalised forces on theta1..theta4 (N m) in the case's
#: model coordinates, NOT the motors' torques: in cases B and E the coupling joint is a motor, and
#: its torque enters every model coordinate's force (the torque map of fivebar_ros.model.cases); the
#: motors' own torques are ``tau_left_motor``/``tau_right_motor`` (N m, what each joint gets)
CSV_COLUMNS = ("t", "mode", "phi", "phi_dot", "phi_g", "phi_g_dot", "theta1", "theta2", "theta3", "theta4",
               "theta1_dot", "theta2_dot", "theta3_dot", "theta4_dot", "tau1", "tau2", "tau3", "tau4",
               *MOTOR_TORQUE_COLUMNS, "cond", "event")



def _project_closure(theta: list[float], lengths: tuple[float, ...], tol: float = 1e-11, max_iter: int = 20
                     ) -> tuple[list[float], tuple[float, ...]]:
    """:func:`fivebar_ros.model.kinematics.project_to_closure` with unit weights on plain floats.

    The same Gauss-Newton iteration and stopping rules, the 2x2 normal equations solved in closed
    form (the simulator projects after every physics step; numpy's per-call costs dominated).
    Returns (theta, :func:`~fivebar_ros.model.kinematics.closure_floats` at theta with zero rates),
    so that the caller has Psi at the projected shape without computing it again.
    """
    zero = (0.0, 0.0, 0.0, 0.0)
    f = kin.closure_floats(theta, zero, lengths)
    if math.hypot(f[0], f[1]) < tol:
        return theta, f  # already closed: it is its own projection
    g0, g1, g2, g3 = theta
    t = list(theta)
    for _ in range(max_iter):
        c0, c1 = f[0], f[1]
        a0, a1, a2, a3 = f[2:6]
        b0, b1, b2, b3 = f[7:11]
        e0, e1, e2, e3 = g0 - t[0], g1 - t[1], g2 - t[2], g3 - t[3]
        r0 = c0 + (a0 * e0 + a1 * e1 + a2 * e2 + a3 * e3)
        r1 = c1 + (b0 * e0 + b1 * e1 + b2 * e2 + b3 * e3)
        s00 = a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3
        s01 = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
        s11 = b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3
        det = s00 * s11 - s01 * s01
        if not det > 0.0:
            raise ClosureError(f"theta={list(theta)} reaches a singular loop (Psi Psi' determinant {det:.3g})")
        l0 = (s11 * r0 - s01 * r1) / det
        l1 = (s00 * r1 - s01 * r0) / det
        t_new = [g0 - (a0 * l0 + b0 * l1), g1 - (a1 * l0 + b1 * l1), g2 - (a2 * l0 + b2 * l1),
                 g3 - (a3 * l0 + b3 * l1)]
        step = max(abs(t_new[0] - t[0]), abs(t_new[1] - t[1]), abs(t_new[2] - t[2]), abs(t_new[3] - t[3]))
        t = t_new
        f = kin.closure_floats(t, zero, lengths)
        # stop when the loop closes and the iterate has settled (as project_to_closure does)
        if step < 1e-12 and math.hypot(f[0], f[1]) < tol:
            return t, f
    if math.hypot(f[0], f[1]) < max(tol, 1e-9):
        return t, f
    raise ClosureError(f"theta={list(theta)} does not project onto the closed loop "
                       f"(residual {math.hypot(f[0], f[1]):.3g} m after {max_iter} iterations)")


def _to_pin(q: np.ndarray, qd: np.ndarray) -> list[float]:
    """(q, q_dot) in the paper's order -> the stacked state in Pinocchio's order, as 10 floats."""
    ql, vl = np.asarray(q, dtype=float).tolist(), np.asarray(qd, dtype=float).tolist()
    return [ql[4], ql[1], ql[0], ql[2], ql[3], vl[4], vl[1], vl[0], vl[2], vl[3]]


#: rad/s, the Coulomb friction of a joint is smoothed as ``coulomb * tanh(w / COULOMB_SMOOTHING)``
#: (fivebar_ros.model.plant_description.COULOMB_SMOOTHING, one value for every plant)
COULOMB_SMOOTHING = pd.COULOMB_SMOOTHING
#: s, the largest sensor or command latency (and jitter) a run takes: a tenth of a second is already
#: far past what the law can ride out at any rate, so a larger value is a unit mistake (ms for s)
MAX_LATENCY = 0.1
#: s, the tolerance of the delays' comparisons of tick and physics-step times (sums of floats)
LATENCY_EPS = 1e-9


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings (SI, rad). ``mu`` is the pivot's friction coefficient.

    The plant's actuator and joint errors (nominal by default; :func:`plant_config` fills them from
    a :class:`~fivebar_ros.model.plant_description.PlantDescription`): ``torque_gain`` per actuator
    (``RobotParams.actuated_joints`` order), the torque the joint gets per unit the law sends;
    ``joint_friction`` ``((joint, coulomb N m, viscous N m s/rad), ...)`` per physical loop joint,
    passive ones included, each opposing its joint's relative rate.

    The loop's delays (:class:`Delays`, as the mock driver applies them): ``sensor_latency`` (s), the
    age of the state the law reads (the newest control tick's state at least that old);
    ``command_latency`` (s), the delay from a command to the joint (on the physics steps); each delay
    lengthened by a uniform draw in [0, ``latency_jitter``] s per tick from ``latency_seed``'s generator.
    Before the first state or command old enough, the first one stands (the robot held still at its
    start, as the mock's frozen robot is before its release). ``start_idle`` (s): the joints get zero
    torque before this time, a controller that waits for the roll (its ``start_rate``) and whose first
    command on a rolling sample reaches the joints then (the mock's release: half a tick after the
    held robot's last sample, plus the command latency).
    """

    rate_hz: float = 500.0
    physics_dt: float = 1e-3
    duration: float = 1.5
    mu: float = 1.0
    baumgarte_omega: float = 20.0
    stop_on_event: bool = True
    torque_gain: tuple[float, float] = (1.0, 1.0)
    joint_friction: tuple[tuple[str, float, float], ...] = ()
    sensor_latency: float = 0.0
    command_latency: float = 0.0
    latency_jitter: float = 0.0
    latency_seed: int = 0
    start_idle: float = 0.0

    def validate(self) -> SimConfig:
        """Return self or raise :class:`ConfigError` naming the bad value."""
        for name in ("rate_hz", "physics_dt", "duration", "mu", "baumgarte_omega"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name}={v!r} must be a finite number > 0")
        if len(self.torque_gain) != 2 or not all(math.isfinite(g) and g > 0 for g in self.torque_gain):
            raise ConfigError(f"torque_gain={self.torque_gain!r} must be two finite numbers > 0")
        for entry in self.joint_friction:
            if len(entry) != 3 or not all(math.isfinite(v) and v >= 0 for v in entry[1:]):
                raise ConfigError(f"joint_friction entry {entry!r} must be (joint, coulomb >= 0, viscous >= 0)")
        for name in ("sensor_latency", "command_latency", "latency_jitter"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= MAX_LATENCY):
                raise ConfigError(f"{name}={v!r} s must be a finite number in [0, {MAX_LATENCY}]")
        if not (isinstance(self.start_idle, (int, float)) and math.isfinite(self.start_idle) and self.start_idle >= 0.0):
            raise ConfigError(f"start_idle={self.start_idle!r} s must be a finite number >= 0")
        if self.physics_dt > 1.0 / self.rate_hz + 1e-15:
            raise ConfigError(f"physics_dt={self.physics_dt!r} s must not exceed the control period "
                              f"{1.0 / self.rate_hz!r} s")
        return self


def plant_config(config: SimConfig, plant: pd.PlantDescription, latency: bool = False) -> SimConfig:
    """``config`` with ``plant``'s torque gains, joint friction and floor mu (when it gives one), and
    with ``latency`` its sensor and command latencies and their jitter: the plant errors the offline
    runners model. The rigid-body errors are the plant's own
    :class:`~fivebar_ros.model.dynamics.RobotModel` (:meth:`PlantDescription.robot_model`); its other
    sensor errors (encoder offsets, gyro bias and scale, noise) need the estimator, which the offline
    runners do not run (the law reads the plant's true state, delayed), so they are not applied here."""
    robot = plant.robot
    friction = tuple((j, float(plant.joint_friction(j).coulomb), float(plant.joint_friction(j).viscous))
                     for j in robot.loop_joints if not plant.joint_friction(j).is_zero)
    gains = plant.gains()
    out = replace(config, torque_gain=(float(gains[0]), float(gains[1])), joint_friction=friction,
                  mu=float(plant.mu) if plant.mu is not None else config.mu)
    if latency:
        out = replace(out, sensor_latency=float(plant.sensor_latency), command_latency=float(plant.command_latency),
                      latency_jitter=float(plant.latency_jitter))
    return out.validate()


@dataclass(frozen=True)
class Carry:
    """The commands in flight across a landing (:meth:`Delays.carry_over`): the one on the joints at the
    contact (N m), the pending ones as (due s after the contact, N m), and until when (s after the
    contact) the old step's law still commands."""

    on_joints: np.ndarray
    pending: tuple[tuple[float, np.ndarray], ...]
    mute_until: float


class Delays:
    """The loop's sensor and command delays of a run (:class:`SimConfig`'s latencies): what state the
    law reads at a tick, and what command the joints get at a physics step. Times in s from the run's
    start; one jitter draw per tick for each delay, from the config's own seeded generator."""

    def __init__(self, config: SimConfig) -> None:
        self.sensor, self.command, self.jitter = config.sensor_latency, config.command_latency, config.latency_jitter
        self._rng = np.random.default_rng([int(config.latency_seed), 7])
        self._states: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        #: (due s, N m, the tick it was sent at s)
        self._commands: deque[tuple[float, np.ndarray, float]] = deque()
        self._command_delay = self.command
        self.start_idle = config.start_idle
        self._mute_until = -math.inf

    @classmethod
    def of(cls, config: SimConfig) -> Delays | None:
        """The delays of a run, or None when it has none (the law reads the state and the joints get
        the command at once, from the start)."""
        if (config.sensor_latency > 0.0 or config.command_latency > 0.0 or config.latency_jitter > 0.0
                or config.start_idle > 0.0):
            return cls(config)
        return None

    def _draw(self, base: float) -> float:
        return base + float(self._rng.uniform(0.0, self.jitter)) if self.jitter > 0.0 else base

    def carry_over(self, t_c: float, period: float, law: Callable[[float, np.ndarray, np.ndarray], np.ndarray]
                   ) -> Carry:
        """What crosses a landing at ``t_c`` (s, this run's time) into the next run: the command on the
        joints then, the commands sent before it and due after it, and the commands ``law`` (the old
        step's, ``law(t, q, qd)`` -> N m) makes at the next run's ticks (``period`` s apart from the
        contact) whose delayed state is still from before the contact (the controller learns of the
        landing one sensor latency late). Times in the next run's (0 at the contact)."""
        cmds = self._commands
        on = self.applied(t_c)
        # sent at the ticks up to the contact (the next run's grid starts at it), due after it
        pending = [(due - t_c, tau) for due, tau, sent in cmds if due > t_c + LATENCY_EPS and sent <= t_c + LATENCY_EPS]
        states = list(self._states)
        j = 0
        while True:
            t_old = t_c + j * period
            delay = self._draw(self.sensor)
            command_delay = self._draw(self.command)
            if t_old - delay >= t_c - LATENCY_EPS or not states:
                break
            seen = [s for s in states if s[0] <= t_old - delay + LATENCY_EPS]
            _t, q, qd = seen[-1] if seen else states[0]
            pending.append((j * period + command_delay, law(t_old, q, qd)))
            j += 1
        return Carry(on, tuple(sorted(pending, key=lambda c: c[0])), j * period)

    def take(self, carry: Carry) -> None:
        """Start from ``carry`` (:meth:`carry_over` of the step before): its commands queued, and the
        law's own commands of the ticks before ``carry.mute_until`` not sent (the old law's stand)."""
        self._commands = deque([(-math.inf, carry.on_joints, -math.inf),
                                *((due, tau, -math.inf) for due, tau in carry.pending)])
        self._mute_until = carry.mute_until

    def observe(self, t: float, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The state the law reads at tick ``t``: the newest tick's at least the sensor delay old.
        Also draws this tick's command delay (so both draws happen once per tick, in one order)."""
        delay = self._draw(self.sensor)
        self._command_delay = self._draw(self.command)
        states = self._states
        states.append((t, q, qd))
        while len(states) > 1 and t - states[1][0] >= delay - LATENCY_EPS:
            states.popleft()
        return states[0][1], states[0][2]

    def send(self, t: float, torque: np.ndarray) -> None:
        """The law's command of tick ``t`` (N m, the actuators'), due at the joints one command delay
        later; not sent before a carried landing's ``mute_until`` (:meth:`take`)."""
        if t < self._mute_until - LATENCY_EPS:
            return
        self._commands.append((t + self._command_delay, torque, t))

    def applied(self, t: float) -> np.ndarray:
        """The command on the joints at ``t``: the newest one due by then (before any: the first);
        zero before ``start_idle``."""
        cmds = self._commands
        while len(cmds) > 1 and cmds[1][0] <= t + LATENCY_EPS:
            cmds.popleft()
        if t < self.start_idle - LATENCY_EPS:
            return np.zeros_like(cmds[0][1])
        return cmds[0][1]


@dataclass
class SimLog:
    """Per control step records (arrays of equal length) and the events of the run."""

    t: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    qd: list[np.ndarray] = field(default_factory=list)
    phi_g: list[float] = field(default_factory=list)
    phi_g_dot: list[float] = field(default_factory=list)
    tau_model: list[np.ndarray] = field(default_factory=list)
    torque: list[np.ndarray] = field(default_factory=list)
    torque_commanded: list[np.ndarray] = field(default_factory=list)
    cond: list[float] = field(default_factory=list)
    cond_g: list[float] = field(default_factory=list)
    cond_s: list[float] = field(default_factory=list)
    reaction: list[np.ndarray] = field(default_factory=list)
    residual: list[float] = field(default_factory=list)
    energy: list[float] = field(default_factory=list)
    event: list[str] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every column as a numpy array."""
        return {k: np.asarray(v) for k, v in self.__dict__.items()}

    @property
    def events(self) -> list[tuple[float, str]]:
        """(time, event) pairs, in order."""
        return [(t, e) for t, e in zip(self.t, self.event, strict=True) if e]

    def first(self, name: str) -> float | None:
        """Time of the first ``name`` event, or None."""
        return next((t for t, e in self.events if e == name), None)

    @property
    def switch_time(self) -> float | None:
        """Time of the first shape-mode step, or None."""
        return next((t for t, m in zip(self.t, self.mode, strict=True) if m == "shape"), None)

    def summary(self) -> str:
        """One line: did phi_G pass 90 deg, when it switched and how the run ended, peak torque."""
        phi_g = np.degrees(np.asarray(self.phi_g))
        ends = [e for _, e in self.events if e != "singular"]
        ts = self.switch_time
        cond = np.asarray(self.cond, dtype=float)
        max_cond = f"{np.nanmax(cond):.1f}" if np.any(np.isfinite(cond)) else "-"
        return (f"max phi_G {phi_g.max():7.2f} deg, passed 90 deg: {'yes' if phi_g.max() > 90 else 'no '}, "
                f"switch {'-' if ts is None else f'{ts:.3f} s'}, end: {ends[0] if ends else 'duration'} at "
                f"{self.t[-1]:.3f} s, peak |tau| {np.abs(np.asarray(self.torque)).max():.2f} N m, max cond {max_cond}, "
                f"singular steps {sum(e == 'singular' for e in self.event)}")


#: per model joint (theta1..theta4, then the loop's fifth joint, which is no coordinate) its
#: (coulomb N m, viscous N m s/rad), or None for a plant without joint friction
_ModelFriction = tuple[tuple[float, float], ...] | None


def _model_friction(model: CaseModel, joint_friction: tuple[tuple[str, float, float], ...]) -> _ModelFriction:
    """The physical joints' friction in ``model``'s joint order (see :data:`_ModelFriction`)."""
    if not joint_friction:
        return None
    by_name = {j: (float(c), float(v)) for j, c, v in joint_friction}
    joints = tuple(model.case.joints)  # theta1..theta4's joints, then the fifth
    unknown = sorted(set(by_name) - set(joints))
    if unknown:
        raise ConfigError(f"joint_friction names {unknown}, not joints of the loop {joints}")
    return tuple(by_name.get(j, (0.0, 0.0)) for j in joints)


def _friction_terms(fr: tuple[tuple[float, float], ...], d1: float, d2: float, d3: float, d4: float
                    ) -> tuple[float, float, float, float]:
    """Generalised forces on theta1..theta4 (N m) of the five joints' friction at the model rates.

    theta1..theta4 are the relative angles of their joints, so each joint's friction acts on its own
    coordinate; the fifth joint joins model links 1 and 5, whose absolute angles are phi + theta2 +
    theta1 and phi + theta3 + theta4: its relative rate is ``d3 + d4 - d1 - d2`` and its torque acts
    on the four coordinates with those signs (the power ``f w`` is the same in both descriptions).
    The Coulomb part is smoothed (:data:`COULOMB_SMOOTHING`)."""
    e = COULOMB_SMOOTHING
    (c1, v1), (c2, v2), (c3, v3), (c4, v4), (c5, v5) = fr
    w5 = d3 + d4 - d1 - d2
    f5 = -(c5 * math.tanh(w5 / e) + v5 * w5)
    return (-(c1 * math.tanh(d1 / e) + v1 * d1) - f5, -(c2 * math.tanh(d2 / e) + v2 * d2) - f5,
            -(c3 * math.tanh(d3 / e) + v3 * d3) + f5, -(c4 * math.tanh(d4 / e) + v4 * d4) + f5)


class RollingSimulator:
    """Integrates one contact case under a controller (or none: ``controller=None`` is passive)."""

    def __init__(self, model: CaseModel, controller: SwitchingController | None,
                 config: SimConfig | None = None) -> None:
        self.model = model
        self.controller = controller
        self.config = (config or SimConfig()).validate()
        self.lengths = model.lengths
        self.torque_columns = model.torque_columns
        self._kkt = np.zeros((7, 7))
        self._rhs = np.zeros(7)
        # the fast path: Pinocchio's own data (terms() may run between two stages on the model's),
        # the link lengths as floats, and the Baumgarte gains
        self._pin_model = model.model
        self._pin_data = model.model.createData()
        self._lf = tuple(float(v) for v in self.lengths)
        w = self.config.baumgarte_omega
        self._b1, self._b2 = 2.0 * w, w * w
        # preallocated inputs of the Pinocchio calls, filled in place from floats (one slice
        # assignment instead of an np.array per argument): the state x = (q, q_dot) in Pinocchio's
        # order with its two halves as views, and the loop's Jacobian (2x5) and drift (2,) as views
        # of one 12-array. The calls copy what they read, so reusing the buffers is safe.
        # (struct's pack_into writes the doubles straight into the array's buffer: 2-3x cheaper than
        # a slice assignment from a tuple, which goes through numpy's sequence discovery)
        xbuf, jg = np.zeros(10), np.zeros(12)
        self._fast = (self._pin_model, self._pin_data, xbuf, xbuf[:5], xbuf[5:], jg, jg[:10].reshape(2, 5),
                      jg[10:], self._lf, self._b1, self._b2)
        #: kept for callers of ``project(q, qd, sim._last_M)``: None, so that they get the exact metric
        self._last_M: np.ndarray | None = None
        #: the plant's actuator gains (applied = gain * sent) and joint friction (model joint order)
        self.torque_gain = np.asarray(self.config.torque_gain, dtype=float)
        self._unit_gain = bool(np.all(self.torque_gain == 1.0))
        self._friction = _model_friction(model, self.config.joint_friction)
        #: whether the controller runs on this plant's own model (then it is handed the plant's terms,
        #: computed once per tick); a controller on another model computes its own
        self._shares_model = controller is None or controller.model is model
        #: the commands in flight from the step before (set by the multi-step runner before run()), and
        #: the delays of the last run (what its landing carries over)
        self.carry: Carry | None = None
        self.delays: Delays | None = None

    def generalized(self, torque: np.ndarray) -> np.ndarray:
        """The model generalised forces (5,, paper order) of the actuator torques the law sends
        (2,, N m): ``torque_columns @ (torque_gain * torque)``."""
        t = np.asarray(torque, dtype=float)
        return self.torque_columns @ (t if self._unit_gain else self.torque_gain * t)

    def predicts_plant(self) -> bool:
        """Whether the controller's own prediction of q_ddot (its step's ``qdd``) is the plant's: the
        controller runs on this plant's model, the torque gains are one and no joint has friction."""
        if self.controller is None or not self._unit_gain or self._friction is not None:
            return False
        law = self.controller.model
        # another CaseModel of the same robot (Pinocchio's model equality: every body, joint and frame)
        return law is self.model or (law.model == self.model.model and np.array_equal(law.lengths, self.lengths)
                                     and law.gravity_vector.tolist() == self.model.gravity_vector.tolist())

    def friction_force(self, qd: np.ndarray) -> np.ndarray:
        """The joints' friction as model generalised forces (5,, paper order) at rates ``qd`` (rad/s)."""
        out = np.zeros(5)
        if self._friction is None:
            return out
        d1, d2, d3, d4 = np.asarray(qd, dtype=float).tolist()[:4]
        f = _friction_terms(self._friction, d1, d2, d3, d4)
        out[:4] = f
        return out

    # -- plant -------------------------------------------------------------------------------
    def accelerations(self, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constrained forward dynamics: (q_ddot rad/s^2, constraint force f N), Baumgarte-stabilised.

        Solved by Pinocchio (``forwardDynamics`` with the loop-closure Jacobian, the Cholesky factor
        of M and the 2x2 Schur complement in C++); :meth:`accelerations_kkt` is the same system as
        one dense 7x7 solve (the reference the tests compare against).
        """
        ql = np.asarray(q, dtype=float).tolist()
        vl = np.asarray(qd, dtype=float).tolist()
        x = [ql[4], ql[1], ql[0], ql[2], ql[3], vl[4], vl[1], vl[0], vl[2], vl[3]]  # Pinocchio's order
        acc = self._acc_pin(x, np.asarray(tau_model, dtype=float).take(PIN_FROM_PAPER))
        return np.array(acc).take(PAPER_FROM_PIN), self._pin_data.lambda_c.copy()

    def accelerations_kkt(self, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`accelerations` as the dense KKT solve ``[M Psi'; Psi 0] (q_ddot, -f) = (tau - C - G,
        -Psi_dot q_dot - b)`` in the paper's order (the reference implementation; slower)."""
        M, bias = self.model.mass_and_bias(q, qd)
        c, P, pdq = kin.closure_terms(q[:4], qd[:4], self.lengths)
        w = self.config.baumgarte_omega
        kkt, rhs = self._kkt, self._rhs
        kkt[:5, :5] = M
        kkt[:5, 5:] = P.T
        kkt[5:, :5] = P
        rhs[:5] = tau_model + self.friction_force(qd) - bias
        rhs[5:] = -pdq - 2.0 * w * (P @ qd) - w * w * c
        sol = solve(kkt, rhs)
        return sol[:5], -sol[5:]

    def _acc_pin(self, x: list[float], tau_pin: np.ndarray) -> list[float]:
        """q_ddot in Pinocchio's order from ``x = (q, q_dot)`` in Pinocchio's order (10 floats).

        ``forwardDynamics`` solves ``M q_ddot + nle = tau + J' lambda``, ``J q_ddot = -gamma`` with
        ``J = Psi`` (columns in Pinocchio's order) and ``gamma = Psi_dot q_dot + b`` (Baumgarte).
        The closure terms are :func:`~fivebar_ros.model.kinematics.closure_floats`' arithmetic
        inlined (the same operations in the same order, so the same bits), written with the state
        into the preallocated Pinocchio inputs: 4 calls per RK4 step, Python's call and tuple costs
        were a third of a stage.
        """
        model, data, xbuf, qv, vv, jg, J, gamma, lengths, b1, b2 = self._fast
        _phi, t2, t1, t3, t4, _dphi, d2, d1, d3, d4 = x
        l1, l2, l3, l4, l5 = lengths
        s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
        s34, c34 = math.sin(t3 + t4), math.cos(t3 + t4)
        s2, c2, s3, c3 = math.sin(t2), math.cos(t2), math.sin(t3), math.cos(t3)
        w12, w34 = (d1 + d2) ** 2, (d3 + d4) ** 2
        a1s, a1c, a2s, a2c = l1 * s12, l1 * c12, l2 * s2, l2 * c2
        b5s, b5c, b4s, b4c = l5 * s34, l5 * c34, l4 * s3, l4 * c3
        d22, d33 = d2 * d2, d3 * d3
        p00, p01, p02, p03 = -a1s, -a1s - a2s, b5s + b4s, b5s
        p10, p11, p12, p13 = a1c, a1c + a2c, -b5c - b4c, -b5c
        _PACK12(jg, 0, 0.0, p01, p00, p02, p03, 0.0, p11, p10, p12, p13,
                (-a1c * w12 - a2c * d22 + b5c * w34 + b4c * d33)
                + b1 * (p00 * d1 + p01 * d2 + p02 * d3 + p03 * d4) + b2 * (a1c + a2c - l3 - b5c - b4c),
                (-a1s * w12 - a2s * d22 + b5s * w34 + b4s * d33)
                + b1 * (p10 * d1 + p11 * d2 + p12 * d3 + p13 * d4) + b2 * (a1s + a2s - b5s - b4s))
        _PACK10(xbuf, 0, *x)
        pin.crba(model, data, qv)
        pin.nonLinearEffects(model, data, qv, vv)
        fr = self._friction
        if fr is not None:  # joint friction at this stage's rates (Pinocchio order: phi, t2, t1, t3, t4)
            f1, f2, f3, f4 = _friction_terms(fr, d1, d2, d3, d4)
            tau_pin = tau_pin + np.array((0.0, f2, f1, f3, f4))
        acc: list[float] = pin.forwardDynamics(model, data, tau_pin, J, gamma, 0.0).tolist()
        return acc

    def rk4(self, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of (q, q_dot) with the torque held.

        The stages run on the stacked state ``x = (q, q_dot)`` in Pinocchio's coordinate order, as
        plain floats: the same IEEE operations, in the same order, as the element-wise numpy RK4 on
        (q, q_dot) (``x + (0.5 dt) k``, ``x + (dt/6) (((k1 + 2 k2) + 2 k3) + k4)``), at a fraction of
        the per-call cost.
        """
        xn = self._rk4_pin(_to_pin(q, qd), np.asarray(tau_model, dtype=float).take(PIN_FROM_PAPER), dt)
        self._last_M = None
        # back to the paper's order: paper coordinate i is Pinocchio's PAPER_FROM_PIN[i] = (2, 1, 3, 4, 0)
        return (np.array((xn[2], xn[1], xn[3], xn[4], xn[0])), np.array((xn[7], xn[6], xn[8], xn[9], xn[5])))

    def _rk4_pin(self, x: list[float], tau: np.ndarray, dt: float) -> list[float]:
        """:meth:`rk4` on ``x = (q, q_dot)`` in Pinocchio's order (floats in, floats out).

        Written out per coordinate (the stage states ``x + h k`` as list displays, not comprehensions
        over zip, which cost a fifth of the step): the same operations in the same order as the
        element-wise form, ``x + (dt/6) (((k1 + 2 k2) + 2 k3) + k4)``.
        """
        acc = self._acc_pin
        half = 0.5 * dt
        q0, q1, q2, q3, q4, v0, v1, v2, v3, v4 = x
        a0, a1, a2, a3, a4 = acc(x, tau)
        # stage 2 at x + (dt/2) k1, k1 = (v, a)
        u0, u1, u2, u3, u4 = v0 + half * a0, v1 + half * a1, v2 + half * a2, v3 + half * a3, v4 + half * a4
        b0, b1, b2, b3, b4 = acc([q0 + half * v0, q1 + half * v1, q2 + half * v2, q3 + half * v3, q4 + half * v4,
                                  u0, u1, u2, u3, u4], tau)
        # stage 3 at x + (dt/2) k2, k2 = (u, b)
        w0, w1, w2, w3, w4 = v0 + half * b0, v1 + half * b1, v2 + half * b2, v3 + half * b3, v4 + half * b4
        c0, c1, c2, c3, c4 = acc([q0 + half * u0, q1 + half * u1, q2 + half * u2, q3 + half * u3, q4 + half * u4,
                                  w0, w1, w2, w3, w4], tau)
        # stage 4 at x + dt k3, k3 = (w, c)
        z0, z1, z2, z3, z4 = v0 + dt * c0, v1 + dt * c1, v2 + dt * c2, v3 + dt * c3, v4 + dt * c4
        e0, e1, e2, e3, e4 = acc([q0 + dt * w0, q1 + dt * w1, q2 + dt * w2, q3 + dt * w3, q4 + dt * w4,
                                  z0, z1, z2, z3, z4], tau)
        s = dt / 6.0
        return [q0 + s * (v0 + 2.0 * u0 + 2.0 * w0 + z0), q1 + s * (v1 + 2.0 * u1 + 2.0 * w1 + z1),
                q2 + s * (v2 + 2.0 * u2 + 2.0 * w2 + z2), q3 + s * (v3 + 2.0 * u3 + 2.0 * w3 + z3),
                q4 + s * (v4 + 2.0 * u4 + 2.0 * w4 + z4),
                v0 + s * (a0 + 2.0 * b0 + 2.0 * c0 + e0), v1 + s * (a1 + 2.0 * b1 + 2.0 * c1 + e1),
                v2 + s * (a2 + 2.0 * b2 + 2.0 * c2 + e2), v3 + s * (a3 + 2.0 * b3 + 2.0 * c3 + e3),
                v4 + s * (a4 + 2.0 * b4 + 2.0 * c4 + e4)]

    def advance(self, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray, dt: float
                ) -> tuple[np.ndarray, np.ndarray]:
        """One physics step: :meth:`rk4` then :meth:`project` (the same numbers), without converting
        the state between them (the simulator's and the plant's physics tick)."""
        xn = self._rk4_pin(_to_pin(q, qd), np.asarray(tau_model, dtype=float).take(PIN_FROM_PAPER), dt)
        self._last_M = None
        theta, f = _project_closure([xn[2], xn[1], xn[3], xn[4]], self._lf)
        t1, t2, t3, t4 = theta
        model, data, xbuf, qv, vv, jg, J, _gamma, _lf, _b1, _b2 = self._fast
        _PACK10(jg, 0, 0.0, f[3], f[2], f[4], f[5], 0.0, f[8], f[7], f[9], f[10])
        _PACK10(xbuf, 0, xn[0], t2, t1, t3, t4, *xn[5:])  # the projected shape, Pinocchio's order
        vn = pin.impulseDynamics(model, data, qv, vv, J, 0.0, 0.0)
        return np.array((t1, t2, t3, t4, xn[0])), vn.take(PAPER_FROM_PIN)

    def project(self, q: np.ndarray, qd: np.ndarray, M: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Back onto the manifold: theta by least squares, q_dot by the mass-weighted projection.

        The velocity projection is the perfectly inelastic impulse onto ``Psi q_dot = 0`` (it leaves
        the kinetic energy of the admissible motion untouched): Pinocchio's ``impulseDynamics`` with
        the inertia at the projected q. ``M`` (5x5, paper order), when given, is used as the metric
        instead (any positive metric projects onto the same tangent space).
        """
        ql = np.asarray(q, dtype=float).tolist()
        theta, f = _project_closure(ql[:4], self._lf)
        q = np.array((*theta, ql[4]))
        if M is not None:
            P = kin.psi(q[:4], self.lengths)
            MiPt = solve(M, P.T)
            S = P @ MiPt
            return q, qd - MiPt @ solve(S, P @ qd)
        J = np.array(((0.0, f[3], f[2], f[4], f[5]), (0.0, f[8], f[7], f[9], f[10])))
        vn = pin.impulseDynamics(self._pin_model, self._pin_data, q.take(PIN_FROM_PAPER),
                                 np.asarray(qd, dtype=float).take(PIN_FROM_PAPER), J, 0.0, 0.0)
        return q, vn.take(PAPER_FROM_PIN)

    # -- run ---------------------------------------------------------------------------------
    def check_events(self, q: np.ndarray, step: StepResult | None, reaction: np.ndarray) -> str:
        """The first event at this state (empty string if none)."""
        if q[4] <= 0.0:
            return "fell_back"
        # the shared landing criterion (fivebar_ros/model/contact.py) on the exact vertices, asked only
        # when a candidate vertex is within NEAR_FLOOR of the floor by the cheap float heights
        # (they agree with the vertices to ~1e-16 m, so no decision changes)
        if min(_candidate_heights(self.model.vertex_heights(q))) <= NEAR_FLOOR \
                and landing_vertex(self.model.vertices(q)) is not None:
            return "landed"
        # the components along the floor normal (y) and tangent (x) of the floor frame
        tangential, normal = reaction.tolist()
        if normal <= 0.0:
            return "lift_off"
        if abs(tangential) > self.config.mu * normal:
            return "slip"
        if step is not None and step.singular:
            return "singular"
        return ""

    def _delayed_law(self, controller: SwitchingController, delays: Delays, t: float, q: np.ndarray,
                     qd: np.ndarray) -> tuple[StepResult, np.ndarray]:
        """A tick under the loop's delays: the law on the state it reads (``delays.observe``), its
        command sent; returns the law's step and the generalised forces the joints get now."""
        qo, qdo = delays.observe(t, q, qd)
        step = controller.step(t, qo, qdo, None)
        delays.send(t, step.torque)
        return step, self.generalized(delays.applied(t))

    def run(self, q0: np.ndarray = PAPER_Q0, qd0: np.ndarray = PAPER_QD0) -> SimLog:
        """Simulate from (q0, qd0) for ``config.duration`` s or until a terminal event."""
        q = np.array(q0, dtype=float)
        qd = np.array(qd0, dtype=float)
        if q.shape != (5,) or qd.shape != (5,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise InputError(f"initial state must be finite 5-vectors, got q0={q.tolist()} qd0={qd.tolist()}")
        res = kin.closure_residual(q[:4], self.lengths)
        if float(np.hypot(*res)) > 1e-6:
            raise InputError(f"initial shape theta={np.degrees(q[:4]).round(3).tolist()} deg does not close "
                             f"the loop (residual {float(np.hypot(*res)):.3g} m)")
        q, qd = self.project(q, qd)
        cfg = self.config
        period = 1.0 / cfg.rate_hz
        n_sub = max(1, int(math.ceil(period / cfg.physics_dt - 1e-9)))
        dt = period / n_sub
        n_steps = int(math.floor(cfg.duration * cfg.rate_hz + 1e-9))
        log = SimLog()
        if self.controller is not None:
            self.controller.reset()
        mass = self.model.mass
        g = self.model.gravity_vector
        gx, gy = g.tolist()
        controller, check_events, advance = self.controller, self.check_events, self.advance
        terms_of, torque_columns = self.model.terms, self.torque_columns
        zero_tau, nan = np.zeros(5), float("nan")
        shares, unit_gain, gain = self._shares_model, self._unit_gain, self.torque_gain
        # the law's q_ddot is its own model's under the torque it sent: the plant's only when the plant
        # is that model with unit gains and no joint friction; otherwise the floor reaction (slip,
        # lift-off) is taken from the plant's own forward dynamics under the torque it is applied
        exact = self.predicts_plant()
        delays = Delays.of(cfg)
        if delays is not None and self.carry is not None:
            delays.take(self.carry)
        self.delays = delays
        # the per-tick records that are functions of what the tick already has (kinetic and
        # potential energy, closure residual) are evaluated once after the loop, batched
        Ms: list[np.ndarray] = []
        coms: list[np.ndarray] = []
        closures: list[np.ndarray] = []
        for k in range(n_steps + 1):
            t = k * period
            terms = terms_of(q, qd)
            if controller is not None and delays is not None:
                step, tau_model = self._delayed_law(controller, delays, t, q, qd)
                torque, qdd = step.torque, self.accelerations(q, qd, tau_model)[0]
                mode = step.mode
                commanded, cond, cond_g, cond_s = step.torque_commanded, step.cond, step.cond_g, step.cond_s
            elif controller is not None:
                step = controller.step(t, q, qd, terms if shares else None)
                torque, qdd = step.torque, step.qdd
                if not exact:
                    qdd = self.accelerations(q, qd, self.generalized(torque))[0]
                mode = step.mode
                commanded, cond, cond_g, cond_s = step.torque_commanded, step.cond, step.cond_g, step.cond_s
            else:
                step, torque, mode = None, np.zeros(2), "passive"
                qdd, _ = self.accelerations(q, qd, zero_tau)
                commanded, cond, cond_g, cond_s = np.zeros(2), nan, nan, nan
            if delays is None or controller is None:
                tau_model = torque_columns @ torque if unit_gain else torque_columns @ (gain * torque)
            # F = m (a_G - g), a_G = J_com q_ddot + drift, on floats (two numpy 2-vector ops cost more)
            (j00, j01, j02, j03, j04), (j10, j11, j12, j13, j14) = terms.jcom.tolist()
            a0, a1, a2, a3, a4 = qdd.tolist()
            drift_x, drift_y = terms.com_drift.tolist()
            reaction = np.array((mass * ((j00 * a0 + j01 * a1 + j02 * a2 + j03 * a3 + j04 * a4 + drift_x) - gx),
                                 mass * ((j10 * a0 + j11 * a1 + j12 * a2 + j13 * a3 + j14 * a4 + drift_y) - gy)))
            event = check_events(q, step, reaction)
            log.t.append(t)
            log.mode.append(mode)
            # (no copies: q, qd and the step's arrays are fresh every tick, nothing writes into them)
            log.q.append(q)
            log.qd.append(qd)
            log.phi_g.append(terms.phi_g)
            log.phi_g_dot.append(terms.phi_g_dot)
            log.tau_model.append(tau_model)
            log.torque.append(torque)
            log.torque_commanded.append(commanded)
            log.cond.append(cond)
            log.cond_g.append(cond_g)
            log.cond_s.append(cond_s)
            log.reaction.append(reaction)
            log.event.append(event)
            Ms.append(terms.M)
            coms.append(terms.com)
            closures.append(terms.closure)
            if (event in TERMINAL_EVENTS and cfg.stop_on_event) or k == n_steps:
                break
            if delays is not None and controller is not None:
                for j in range(n_sub):  # the delayed command changes on the physics steps
                    q, qd = advance(q, qd, self.generalized(delays.applied(t + j * dt)) if j else tau_model, dt)
                continue
            for _ in range(n_sub):
                q, qd = advance(q, qd, tau_model, dt)  # rk4, then project
        QD = np.array(log.qd)
        kinetic = 0.5 * np.einsum("ni,nij,nj->n", QD, np.array(Ms), QD)
        potential = -mass * (np.array(coms) @ g)
        log.energy = (kinetic + potential).tolist()
        log.residual = np.hypot(*np.array(closures).T).tolist()
        return log


def write_csv(log: SimLog, path: str, case_torque_labels: np.ndarray | None = None,
              torque_gain: tuple[float, float] = (1.0, 1.0)) -> None:
    """Write the run as CSV with :data:`CSV_COLUMNS` (SI; theta and tau1..tau4 in the case's model labels).

    ``tau1..tau4`` are the generalised forces on theta1..theta4 (N m, model coordinates; see
    :data:`CSV_COLUMNS`); ``tau_left_motor``/``tau_right_motor`` the motors' torques on their joints
    (N m): the law's output after its saturation step times the plant's ``torque_gain`` (1 on a
    nominal plant). ``case_torque_labels`` is not used (kept for callers that pass it).
    """
    gain = np.asarray(torque_gain, dtype=float)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(CSV_COLUMNS) + "\n")
        for i, t in enumerate(log.t):
            q, qd, tau = log.q[i], log.qd[i], log.tau_model[i]
            motors = np.asarray(log.torque[i], dtype=float) * gain
            row = [f"{t:.6f}", log.mode[i], f"{q[4]:.9g}", f"{qd[4]:.9g}", f"{log.phi_g[i]:.9g}",
                   f"{log.phi_g_dot[i]:.9g}", *(f"{v:.9g}" for v in q[:4]), *(f"{v:.9g}" for v in qd[:4]),
                   *(f"{v:.9g}" for v in tau[:4]), *(f"{v:.9g}" for v in motors.tolist()), f"{log.cond[i]:.6g}",
                   log.event[i]]
            fh.write(",".join(row) + "\n")
