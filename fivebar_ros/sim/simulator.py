"""Rolling simulator: the closed chain rolling about the pivot under a fixed-rate controller.

The plant is Eq. (8) with the loop-closure constraint (7), integrated in the paper's coordinates
``q = (theta1..theta4, phi)`` with classical RK4 at ``physics_dt``. Each derivative solves the
constrained forward dynamics ``[M Psi'; Psi 0] (q_ddot, -f) = (tau - C - G, -Psi_dot q_dot - b)``
with Baumgarte stabilisation ``b = 2 zeta w Psi q_dot + w^2 c(q)``; after every step the state is
projected back onto the constraint manifold (positions by least squares, velocities by the
mass-weighted projection, which leaves the kinetic energy of the admissible motion untouched).

The controller runs at ``rate_hz`` with a zero-order hold on its torques. Events checked every
control period: ``landed`` (a vertex other than link 3's reaches the floor), ``fell_back`` (phi <= 0:
link 3 back on the floor), ``lift_off`` (normal force at the pivot <= 0), ``slip`` (|tangential| >
mu * normal) and ``singular`` (the active mode matrix above cond_limit; it flags, it does not stop).
The ground reaction at the pivot is ``F = m (a_G - g)`` (Newton for the whole robot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.contact import landing_vertex
from fivebar_ros.control.law import PAPER_SHAPE, StepResult, SwitchingController, solve
from fivebar_ros.model.dynamics import CaseModel
from fivebar_ros.errors import ConfigError, InputError

#: Sec. 4.1 initial state: shape (288, 108, 72, 72) deg, phi 20 deg, phi_dot = phi_G_dot = 68 deg/s
PAPER_Q0 = np.array([*PAPER_SHAPE, math.radians(20.0)])
PAPER_QD0 = np.array([0.0, 0.0, 0.0, 0.0, math.radians(68.0)])

#: events that end a run (``singular`` only flags)
TERMINAL_EVENTS = ("landed", "fell_back", "lift_off", "slip")

CSV_COLUMNS = ("t", "mode", "phi", "phi_dot", "phi_g", "phi_g_dot", "theta1", "theta2", "theta3", "theta4",
               "theta1_dot", "theta2_dot", "theta3_dot", "theta4_dot", "tau1", "tau2", "tau3", "tau4",
               "cond", "event")


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings (SI, rad). ``mu`` is the pivot's friction coefficient."""

    rate_hz: float = 500.0
    physics_dt: float = 1e-3
    duration: float = 1.5
    mu: float = 1.0
    baumgarte_omega: float = 20.0
    stop_on_event: bool = True

    def validate(self) -> SimConfig:
        """Return self or raise :class:`ConfigError` naming the bad value."""
        for name in ("rate_hz", "physics_dt", "duration", "mu", "baumgarte_omega"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name}={v!r} must be a finite number > 0")
        if self.physics_dt > 1.0 / self.rate_hz + 1e-15:
            raise ConfigError(f"physics_dt={self.physics_dt!r} s must not exceed the control period "
                              f"{1.0 / self.rate_hz!r} s")
        return self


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
        self._last_M: np.ndarray | None = None

    # -- plant -------------------------------------------------------------------------------
    def accelerations(self, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constrained forward dynamics: (q_ddot rad/s^2, constraint force f N), Baumgarte-stabilised."""
        M, bias = self.model.mass_and_bias(q, qd)
        c, P, pdq = kin.closure_terms(q[:4], qd[:4], self.lengths)
        w = self.config.baumgarte_omega
        kkt, rhs = self._kkt, self._rhs
        kkt[:5, :5] = M
        kkt[:5, 5:] = P.T
        kkt[5:, :5] = P
        rhs[:5] = tau_model - bias
        rhs[5:] = -pdq - 2.0 * w * (P @ qd) - w * w * c
        sol = solve(kkt, rhs)
        self._last_M = M
        return sol[:5], -sol[5:]

    def rk4(self, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of (q, q_dot) with the torque held."""
        a1, _ = self.accelerations(q, qd, tau_model)
        q2, v2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
        a2, _ = self.accelerations(q2, v2, tau_model)
        q3, v3 = q + 0.5 * dt * v2, qd + 0.5 * dt * a2
        a3, _ = self.accelerations(q3, v3, tau_model)
        q4, v4 = q + dt * v3, qd + dt * a3
        a4, _ = self.accelerations(q4, v4, tau_model)
        qn = q + dt / 6.0 * (qd + 2.0 * v2 + 2.0 * v3 + v4)
        vn = qd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return qn, vn

    def project(self, q: np.ndarray, qd: np.ndarray, M: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Back onto the manifold: theta by least squares, q_dot by the mass-weighted projection.

        ``M`` is the metric of the velocity projection; the inertia of the last RK4 stage (a step
        away) serves as well as the exact one, since any positive metric projects onto the same
        tangent space and the correction itself is at round-off level.
        """
        q = q.copy()
        q[:4] = kin.project_to_closure(q[:4], self.lengths, tol=1e-11)
        if M is None:
            M, _ = self.model.mass_and_bias(q, qd)
        P = kin.psi(q[:4], self.lengths)
        MiPt = solve(M, P.T)
        S = P @ MiPt
        qd = qd - MiPt @ solve(S, P @ qd)
        return q, qd

    # -- run ---------------------------------------------------------------------------------
    def check_events(self, q: np.ndarray, step: StepResult | None, reaction: np.ndarray) -> str:
        """The first event at this state (empty string if none)."""
        verts = self.model.vertices(q)
        if q[4] <= 0.0:
            return "fell_back"
        if landing_vertex(verts) is not None:  # fivebar_ros/model/contact.py
            return "landed"
        normal = float(reaction @ self._floor_normal)
        tangential = float(reaction @ self._floor_tangent)
        if normal <= 0.0:
            return "lift_off"
        if abs(tangential) > self.config.mu * normal:
            return "slip"
        if step is not None and step.singular:
            return "singular"
        return ""

    @property
    def _floor_normal(self) -> np.ndarray:
        return np.array([0.0, 1.0])

    @property
    def _floor_tangent(self) -> np.ndarray:
        return np.array([1.0, 0.0])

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
        for k in range(n_steps + 1):
            t = k * period
            terms = self.model.terms(q, qd)
            if self.controller is not None:
                step = self.controller.step(t, q, qd, terms)
                torque, qdd = step.torque, step.qdd
                mode = step.mode
            else:
                step, torque, mode = None, np.zeros(2), "passive"
                qdd, _ = self.accelerations(q, qd, np.zeros(5))
            tau_model = self.torque_columns @ torque
            a_g = terms.jcom @ qdd + terms.com_drift
            reaction = mass * (a_g - g)
            event = self.check_events(q, step, reaction)
            kinetic = 0.5 * float(qd @ terms.M @ qd)
            potential = -mass * float(g @ terms.com)
            log.t.append(t)
            log.mode.append(mode)
            log.q.append(q.copy())
            log.qd.append(qd.copy())
            log.phi_g.append(terms.phi_g)
            log.phi_g_dot.append(terms.phi_g_dot)
            log.tau_model.append(tau_model)
            log.torque.append(torque.copy())
            log.torque_commanded.append(step.torque_commanded.copy() if step else np.zeros(2))
            log.cond.append(step.cond if step else float("nan"))
            log.cond_g.append(step.cond_g if step else float("nan"))
            log.cond_s.append(step.cond_s if step else float("nan"))
            log.reaction.append(reaction)
            log.residual.append(math.hypot(*terms.closure))
            log.energy.append(kinetic + potential)
            log.event.append(event)
            if (event in TERMINAL_EVENTS and cfg.stop_on_event) or k == n_steps:
                break
            for _ in range(n_sub):
                q, qd = self.rk4(q, qd, tau_model, dt)
                q, qd = self.project(q, qd, self._last_M)
        return log


def write_csv(log: SimLog, path: str, case_torque_labels: np.ndarray | None = None) -> None:
    """Write the run as CSV with :data:`CSV_COLUMNS` (SI; theta and tau in the case's model labels).

    ``tau1..tau4`` are the generalised joint torques on theta1..theta4 (0 on passive joints).
    """
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(CSV_COLUMNS) + "\n")
        for i, t in enumerate(log.t):
            q, qd, tau = log.q[i], log.qd[i], log.tau_model[i]
            row = [f"{t:.6f}", log.mode[i], f"{q[4]:.9g}", f"{qd[4]:.9g}", f"{log.phi_g[i]:.9g}",
                   f"{log.phi_g_dot[i]:.9g}", *(f"{v:.9g}" for v in q[:4]), *(f"{v:.9g}" for v in qd[:4]),
                   *(f"{v:.9g}" for v in tau[:4]), f"{log.cond[i]:.6g}", log.event[i]]
            fh.write(",".join(row) + "\n")
