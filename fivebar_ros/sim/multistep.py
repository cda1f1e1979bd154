"""Multi-step rolling (issue 12, item 4): roll, land, map the impact, roll on in the next case.

Each step is one :class:`~fivebar_ros.sim.simulator.RollingSimulator` run of the current contact case
under a fresh :class:`~fivebar_ros.control.law.SwitchingController` (its :class:`ControlParams` from
``params_for(case_name)``). A step that ends ``landed`` on the far end of model link 2 is located to
the contact instant (the simulator detects the landing at the first control tick past it; the last
period is re-integrated with the same held torque and the crossing found by root finding), the impact
map of :mod:`fivebar_ros.model.impact` gives the post-impact state in ``case.next_case``, and the next step
starts there at that time. After a ``rest`` impact (both ends of link 2 stop) the robot lies on its
new floor link with both contacts on the floor; the rolling model (one pivot) cannot hold that state,
so the step starts with a **rest phase** (phi held at 0 by the floor, the controller running, the
plant's lift test of :class:`fivebar_ros.sim.plant.RollingPlant`: it rolls on once the phi acceleration
with phi free turns positive; still lying after :data:`REST_TIMEOUT` it is ``fell_back``). After a
``release`` impact (the old pivot lifts off) the step starts rolling; if the old pivot comes back down
before the roll gets going (a **hop**: the first fall-back of a step that started from a release
landing, before any rest phase), the floor takes it plastically (phi_dot to 0 by the mass-weighted
projection of the rest phase) and the step goes on lying on its floor link, in the same law. The run ends at the first other terminal event (``fell_back``,
``lift_off``, ``slip``), a landing on another vertex (no next case models it), a sticking impact
that would need more friction than ``mu``, ``steps`` landings, or the duration.

Per step it reports the peak actuator torque (N m), the actuator energy ``int sum_j |tau_j w_j| dt``
over the two actuated joints (J), the signed work, the smallest normal force and largest friction use
``|F_t| / (mu N)`` at the pivot, the distance along the floor (pivot to pivot, m) and the cost of
transport ``energy / (m g distance)``.

Log rows: a step's log ends with the **contact row**: the pre-impact state at the contact time
``t_c`` (it replaces the simulator's row at the first tick past the contact); the next step's first
row is the post-impact state at the same ``t_c``. Times are global (s from the start of the run).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from fivebar_ros.model import kinematics as kin
from fivebar_ros.control.law import ControlParams, StepResult, SwitchingController, solve
from fivebar_ros.model.dynamics import CaseModel, RobotModel, Terms
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.impact import LANDING_VERTEX, ImpactResult, impact_map
from fivebar_ros.sim.simulator import CSV_COLUMNS, TERMINAL_EVENTS, RollingSimulator, SimConfig, SimLog, write_csv

#: columns appended to the single-step CSV's (simulator.CSV_COLUMNS)
MULTISTEP_COLUMNS = ("step", "case")
#: the next case starts at this phi (rad) instead of its mapped ~1e-12 rad: the landing state lies on
#: the simulator's fell_back boundary (phi <= 0); 1e-9 rad moves no vertex by more than 1e-9 m
LAUNCH_PHI = 1e-9
#: the contact instant is located to this time tolerance (s)
CONTACT_TIME_TOL = 1e-13
#: end reasons besides the simulator's terminal events
END_STEPS = "steps"          # the requested number of landings is done
END_DURATION = "duration"    # out of time
END_LANDED_OTHER = "landed_other_vertex"  # the coupling or theta4 vertex reached the floor first
END_IMPACT_SLIP = "impact_slip"           # the sticking impact needs |Lambda_t| > mu Lambda_n
#: after a landing that stops both ends of link 2 (a ``rest`` impact) the robot lies on its new floor
#: link, both contacts on the floor, while the controller moves the shape; it rolls on when the floor
#: no longer has to push at the old pivot. Still lying there after this long (s), it has not rolled
#: on: the step ends ``fell_back``
REST_TIMEOUT = 0.5


@dataclass
class StepReport:
    """One step (one roll about one pivot). SI units; ``distance`` 0 and ``cost_of_transport`` nan for
    a step that does not land."""

    step: int
    case: str
    t_start: float
    t_end: float
    end: str
    peak_torque: float
    energy: float
    work: float
    energy_change: float
    min_normal: float
    max_friction_use: float
    distance: float
    cost_of_transport: float
    max_phi_g: float
    singular_steps: int
    saturated_steps: int
    impact: ImpactResult | None = None


@dataclass
class Segment:
    """The log of one step and the model it ran in; ``origin`` is the pivot's x on the strip (m)."""

    step: int
    case: str
    model: CaseModel
    log: SimLog
    origin: float


@dataclass
class MultiStepResult:
    """A multi-step run: segments (logs), per-step reports, and why it ended."""

    segments: list[Segment] = field(default_factory=list)
    steps: list[StepReport] = field(default_factory=list)
    end: str = END_DURATION
    mass: float = 0.0
    gravity: float = 9.81

    @property
    def landings(self) -> int:
        """How many steps ended in a landing on link 2 (mapped by the impact)."""
        return sum(1 for s in self.steps if s.impact is not None)

    @property
    def distance(self) -> float:
        """Distance along the floor, first pivot to last (m)."""
        return float(sum(s.distance for s in self.steps))

    @property
    def energy(self) -> float:
        """Actuator energy of the whole run (J)."""
        return float(sum(s.energy for s in self.steps))

    @property
    def cost_of_transport(self) -> float:
        """Whole-run cost of transport (dimensionless); nan if it did not move."""
        d = self.distance
        return self.energy / (self.mass * self.gravity * d) if d > 0 else math.nan

    def table(self) -> str:
        """Per-step figures, one line each."""
        head = (f"{'step':>4} {'case':>5} {'t0 s':>7} {'t1 s':>7} {'end':>19} {'phiGmax':>8} {'|tau|max':>8} "
                f"{'E_act J':>8} {'W J':>7} {'N_min N':>8} {'fric':>6} {'dist m':>7} {'CoT':>6} "
                f"{'impact':>7} {'KE- J':>7} {'KE+ J':>7} {'phid+':>7}")
        lines = [head]
        for s in self.steps:
            imp = s.impact
            tail = (f"{imp.mode:>7} {imp.kinetic_before:7.4f} {imp.kinetic_after:7.4f} {imp.qd[4]:7.4f}"
                    if imp else f"{'-':>7} {'-':>7} {'-':>7} {'-':>7}")
            lines.append(f"{s.step:4d} {s.case:>5} {s.t_start:7.3f} {s.t_end:7.3f} {s.end:>19} "
                         f"{math.degrees(s.max_phi_g):8.2f} {s.peak_torque:8.3f} {s.energy:8.4f} {s.work:7.3f} "
                         f"{s.min_normal:8.3f} {s.max_friction_use:6.3f} {s.distance:7.4f} "
                         f"{s.cost_of_transport:6.3f} {tail}")
        return "\n".join(lines)

    def summary(self) -> str:
        """One line: landings, why it stopped, distance, energy, cost of transport."""
        return (f"{self.landings} landing(s) in {len(self.steps)} step(s), end: {self.end} at "
                f"{self.steps[-1].t_end if self.steps else 0.0:.3f} s, distance {self.distance:.4f} m, "
                f"actuator energy {self.energy:.3f} J, cost of transport {self.cost_of_transport:.3f}")


def actuator_rates(model: CaseModel, qd: np.ndarray, actuated_idx: Sequence[int]) -> np.ndarray:
    """Rates of the actuated joints (physical, rad/s) from model rates (rad/s)."""
    return model.case.to_physical_rate(qd)[list(actuated_idx)]


def step_energy(t: np.ndarray, torque: np.ndarray, rates: np.ndarray) -> tuple[float, float]:
    """(actuator energy sum_j int |tau_j w_j| dt, signed work sum_j int tau_j w_j dt), J.

    ``torque[i]`` (N m) is held from ``t[i]`` to ``t[i+1]`` (the controller's zero-order hold), so each
    interval is the trapezoid of the held torque times the rates at both ends.
    """
    if len(t) < 2:
        return 0.0, 0.0
    dt = np.diff(t)[:, None]
    p0, p1 = torque[:-1] * rates[:-1], torque[:-1] * rates[1:]
    return float(np.sum(0.5 * (np.abs(p0) + np.abs(p1)) * dt)), float(np.sum(0.5 * (p0 + p1) * dt))


def _slice_log(log: SimLog, n: int) -> SimLog:
    out = SimLog()
    for key, values in log.__dict__.items():
        getattr(out, key).extend(values[:n])
    return out


def _shift_time(log: SimLog, t0: float) -> None:
    log.t[:] = [t + t0 for t in log.t]


def locate_contact(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray,
                   period: float) -> tuple[float, np.ndarray, np.ndarray]:
    """From the tick before a landing, the contact instant: (time after the tick s, q, qd).

    Re-integrates the control period with the simulator's own RK4 substeps and projection under the
    held ``tau_model``, then finds the landing vertex's floor crossing inside the substep that holds it
    (Brent's method on the substep length).
    """
    n_sub = max(1, int(math.ceil(period / sim.config.physics_dt - 1e-9)))
    dt = period / n_sub

    def advance(qa: np.ndarray, qda: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        qn, qdn = sim.rk4(qa, qda, tau_model, h)
        return sim.project(qn, qdn)

    def height(qa: np.ndarray) -> float:
        return float(sim.model.vertices(qa)[LANDING_VERTEX, 1])

    if height(q) <= 0.0:  # already on the floor at the tick (a step that starts landed)
        return 0.0, q, qd
    t_sub = 0.0
    for _ in range(n_sub):
        qn, qdn = advance(q, qd, dt)
        if height(qn) <= 0.0:
            break
        q, qd, t_sub = qn, qdn, t_sub + dt
    else:
        # the tick saw the vertex on the floor, the re-integration did not (round-off at the boundary)
        return t_sub, q, qd
    h = brentq(lambda s: height(advance(q, qd, s)[0]), 0.0, dt, xtol=CONTACT_TIME_TOL)
    qc, qdc = advance(q, qd, h)
    return t_sub + h, qc, qdc


def rest_accelerations(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray,
                       tau_model: np.ndarray) -> tuple[np.ndarray, float]:
    """Accelerations lying on the floor link (phi held at 0 by the floor at the old pivot) and the
    floor's generalised force on phi (N m, the old pivot's normal force times l3; >= 0 pushes)."""
    M, bias = sim.model.mass_and_bias(q, qd)
    c, P, pdq = kin.closure_terms(q[:4], qd[:4], sim.lengths)
    A = np.vstack([P, np.eye(5)[4]])
    w = sim.config.baumgarte_omega
    kkt = np.zeros((8, 8))
    kkt[:5, :5], kkt[:5, 5:], kkt[5:, :5] = M, A.T, A
    rhs = np.concatenate([tau_model - bias, -pdq - 2.0 * w * (P @ qd) - w * w * c, [0.0]])
    sol = solve(kkt, rhs)
    return sol[:5], float(-sol[7])


def project_rest(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back onto the resting manifold: loop closed, phi = 0, phi_dot = 0, the rest M-projected."""
    q = q.copy()
    q[:4] = kin.project_to_closure(q[:4], sim.lengths, tol=1e-11)
    q[4] = 0.0
    M, _ = sim.model.mass_and_bias(q, qd)
    A = np.vstack([kin.psi(q[:4], sim.lengths), np.eye(5)[4]])
    MiAt = np.linalg.solve(M, A.T)
    qd = qd - MiAt @ np.linalg.solve(A @ MiAt, A @ qd)
    qd[4] = 0.0  # exactly, not to round-off: the floor holds link 3
    return q, qd


def _append_row(log: SimLog, t: float, model: CaseModel, terms: object, step: object, tau_model: np.ndarray,
                q: np.ndarray, qd: np.ndarray, reaction: np.ndarray, event: str) -> None:
    log.t.append(t)
    log.mode.append(step.mode)  # type: ignore[attr-defined]
    log.q.append(q.copy())
    log.qd.append(qd.copy())
    log.phi_g.append(terms.phi_g)  # type: ignore[attr-defined]
    log.phi_g_dot.append(terms.phi_g_dot)  # type: ignore[attr-defined]
    log.tau_model.append(tau_model.copy())
    log.torque.append(step.torque.copy())  # type: ignore[attr-defined]
    log.torque_commanded.append(step.torque_commanded.copy())  # type: ignore[attr-defined]
    log.cond.append(step.cond)  # type: ignore[attr-defined]
    log.cond_g.append(step.cond_g)  # type: ignore[attr-defined]
    log.cond_s.append(step.cond_s)  # type: ignore[attr-defined]
    log.reaction.append(reaction)
    log.residual.append(math.hypot(*terms.closure))  # type: ignore[attr-defined]
    log.energy.append(0.5 * float(qd @ terms.M @ qd)  # type: ignore[attr-defined]
                      - model.mass * float(model.gravity_vector @ terms.com))  # type: ignore[attr-defined]
    log.event.append(event)


def rest_phase(sim: RollingSimulator, controller: SwitchingController, q: np.ndarray, qd: np.ndarray,
               t0: float, t_end: float) -> tuple[SimLog, str, float, np.ndarray, np.ndarray]:
    """Lie on the floor link under the controller until the floor stops carrying the old pivot.

    Returns (log with global times, end, t, q, qd): end ``lifted`` (t, q, qd: the state the roll
    starts from; not in the log), or a terminal event logged on the last row: ``fell_back`` (still
    lying after :data:`REST_TIMEOUT`), ``slip``/``lift_off`` (the total floor reaction), ``landed``
    (another vertex reached the floor), or ``duration``. The lift test is the plant's
    (plant.RollingPlant): the phi acceleration with phi free turns positive.
    """
    model, cfg = sim.model, sim.config
    period = 1.0 / cfg.rate_hz
    n_sub = max(1, int(math.ceil(period / cfg.physics_dt - 1e-9)))
    dt = period / n_sub
    log = SimLog()
    controller.reset()
    q, qd = project_rest(sim, q, qd)

    def deriv(qa: np.ndarray, qda: np.ndarray, tau: np.ndarray) -> np.ndarray:
        a, _ = rest_accelerations(sim, qa, qda, tau)
        a[4] = 0.0
        return a

    k = 0
    while True:
        t = t0 + k * period
        terms = model.terms(q, qd)
        step = controller.step(t - t0, q, qd, terms)
        tau_model = model.torque_columns @ step.torque
        free, _ = sim.accelerations(q, qd, tau_model)
        if free[4] > 0.0:
            return log, "lifted", t, q, qd
        qdd, _ = rest_accelerations(sim, q, qd, tau_model)
        reaction = model.mass * (terms.jcom @ qdd + terms.com_drift - model.gravity_vector)
        normal, tangential = float(reaction[1]), float(reaction[0])
        event = ""
        if np.any(model.vertices(q)[1:4, 1] <= 0.0):
            event = "landed"
        elif normal <= 0.0:
            event = "lift_off"
        elif abs(tangential) > cfg.mu * normal:
            event = "slip"
        elif t - t0 >= REST_TIMEOUT - 1e-12:
            event = "fell_back"
        elif t + period > t_end + 1e-12:
            event = END_DURATION
        _append_row(log, t, model, terms, step, tau_model, q, qd, reaction,
                    event if event != END_DURATION else ("singular" if step.singular else ""))
        if event:
            return log, event, t, q, qd
        if step.singular:
            log.event[-1] = "singular"
        for _ in range(n_sub):  # RK4 of the resting dynamics, torque held
            a1 = deriv(q, qd, tau_model)
            q2, v2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
            a2 = deriv(q2, v2, tau_model)
            q3, v3 = q + 0.5 * dt * v2, qd + 0.5 * dt * a2
            a3 = deriv(q3, v3, tau_model)
            q4, v4 = q + dt * v3, qd + dt * a3
            a4 = deriv(q4, v4, tau_model)
            q, qd = project_rest(sim, q + dt / 6.0 * (qd + 2.0 * v2 + 2.0 * v3 + v4),
                                  qd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4))
        k += 1


def _concat(first: SimLog, second: SimLog) -> SimLog:
    for key, values in second.__dict__.items():
        getattr(first, key).extend(values)
    return first


def _contact_row(log: SimLog, sim: RollingSimulator, controller: SwitchingController, t: float,
                 q: np.ndarray, qd: np.ndarray) -> None:
    """Append the pre-impact contact row: held torque, the reaction it gives, the mode matrix there."""
    model = sim.model
    terms = model.terms(q, qd)
    tau_model = log.tau_model[-1]
    qdd, _ = sim.accelerations(q, qd, tau_model)
    reaction = model.mass * (terms.jcom @ qdd + terms.com_drift - model.gravity_vector)
    cond = controller.step(t, q, qd, terms).cond  # the state is past the step's end: no latch matters
    log.t.append(t)
    log.mode.append(log.mode[-1])
    log.q.append(q.copy())
    log.qd.append(qd.copy())
    log.phi_g.append(terms.phi_g)
    log.phi_g_dot.append(terms.phi_g_dot)
    log.tau_model.append(tau_model.copy())
    log.torque.append(log.torque[-1].copy())
    log.torque_commanded.append(log.torque_commanded[-1].copy())
    log.cond.append(cond)
    log.cond_g.append(log.cond_g[-1])
    log.cond_s.append(log.cond_s[-1])
    log.reaction.append(reaction)
    log.residual.append(math.hypot(*terms.closure))
    log.energy.append(0.5 * float(qd @ terms.M @ qd) - model.mass * float(model.gravity_vector @ terms.com))
    log.event.append("landed")


def step_report(step: int, case: str, model: CaseModel, log: SimLog, end: str, mu: float,
                actuated_idx: Sequence[int], impact: ImpactResult | None) -> StepReport:
    """The per-step figures from a step's log (see the module docstring)."""
    t = np.asarray(log.t)
    torque = np.asarray(log.torque)
    rates = np.array([actuator_rates(model, qd, actuated_idx) for qd in log.qd])
    energy, work = step_energy(t, torque, rates)
    reaction = np.asarray(log.reaction)
    normal, tangential = reaction[:, 1], reaction[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        use = np.where(normal > 0, np.abs(tangential) / (mu * normal), math.inf)
    distance = abs(float(impact.contact_point[0])) if impact is not None else 0.0
    cot = energy / (model.mass * model.g * distance) if distance > 0 else math.nan
    return StepReport(step=step, case=case, t_start=float(t[0]), t_end=float(t[-1]), end=end,
                      peak_torque=float(np.max(np.abs(torque))), energy=energy, work=work,
                      energy_change=float(log.energy[-1] - log.energy[0]), min_normal=float(np.min(normal)),
                      max_friction_use=float(np.max(use)), distance=distance, cost_of_transport=cot,
                      max_phi_g=float(np.max(log.phi_g)), singular_steps=sum(e == "singular" for e in log.event),
                      saturated_steps=int(np.sum(np.any(np.asarray(log.torque) != np.asarray(log.torque_commanded),
                                                        axis=1))),
                      impact=impact)


#: ``params_for_step(step, case, q, qd, resting)``: the law of one step (1-based step number, its case,
#: the state it starts from in model coordinates, rad and rad/s, and whether it starts lying on the floor)
StepLawFactory = Callable[[int, str, np.ndarray, np.ndarray, bool], ControlParams]
#: builds the simulator of one step (the planner measures through slips with its own)
SimulatorFactory = Callable[[CaseModel, SwitchingController, SimConfig], RollingSimulator]


class StepLaw(SwitchingController):
    """The law of one step. It is reset once, when the step starts, and not again when a rest phase
    ends and the roll begins: the controller node runs one law per step and knows nothing of the
    rest phase, so its switch latch, switch-delay timer and kappa ramp run on through the lift."""

    def __init__(self, model: CaseModel, params: ControlParams | None = None) -> None:
        self._started = False
        #: s added to the caller's time: the roll's simulator counts from the lift, the law from the
        #: step's start (so the latch and timers see one clock through the rest phase and the roll)
        self.time_offset = 0.0
        super().__init__(model, params)

    def reset(self) -> None:
        """The first call (at the step's start) resets; later calls keep the law's state."""
        if not self._started:
            super().reset()

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, terms: Terms | None = None) -> StepResult:
        """:meth:`SwitchingController.step` at time ``t + time_offset`` (s from the step's start)."""
        self._started = True
        return super().step(t + self.time_offset, q, qd, terms)


def roll(robot_model: RobotModel, case: str, q0: np.ndarray, qd0: np.ndarray, steps: int,
         config: SimConfig | None = None, params_for: Callable[[str], ControlParams] | None = None,
         slope: float = 0.0, *, start_resting: bool = False, start_released: bool = False,
         params_for_step: StepLawFactory | None = None, simulator: SimulatorFactory | None = None) -> MultiStepResult:
    """Roll up to ``steps`` steps from (q0, qd0) in ``case`` (model coordinates, rad, rad/s).

    ``config.duration`` is the whole run's (s); ``params_for(case_name)`` gives each step's law
    (default: ``ControlParams()`` for every case); ``params_for_step`` (if given, instead) gives it per
    step from the state the step starts in (stored per-step plans). ``start_resting``: the first
    step starts lying on its floor link (the post-impact state of a ``rest`` landing: it begins with
    the rest phase); ``start_released``: it starts from the post-impact state of a ``release`` landing
    (it may hop, see the module docstring). ``simulator`` builds each step's simulator (default
    :class:`RollingSimulator`).
    ``config.stop_on_event`` must be True.
    """
    if not isinstance(steps, int) or steps < 1:
        raise ConfigError(f"steps={steps!r} must be an integer >= 1")
    config = (config or SimConfig()).validate()
    if not config.stop_on_event:
        raise ConfigError("stop_on_event=False: a multi-step run needs the simulator to stop at each landing")
    params_for = params_for or (lambda _name: ControlParams())
    make_sim: SimulatorFactory = simulator or RollingSimulator
    robot = robot_model.robot
    actuated_idx = [list(robot.encoder_joints).index(j) for j in robot.actuated_joints]
    period = 1.0 / config.rate_hz
    result = MultiStepResult(mass=robot_model.case_model(case, slope).mass, gravity=robot_model.robot.gravity)
    q, qd = np.array(q0, dtype=float), np.array(qd0, dtype=float)
    t0, origin = 0.0, 0.0
    resting = bool(start_resting)  # the first step starts rolling unless the caller says it lies
    released = bool(start_released)  # ... or that it starts from a release landing (it may hop)
    if resting and released:
        raise ConfigError("start_resting and start_released: a landing is either a rest or a release")
    if resting:
        q[4], qd[4] = 0.0, 0.0
    for k in range(1, steps + 1):
        remaining = config.duration - t0
        if remaining < period:
            result.end = END_DURATION
            break
        model = robot_model.case_model(case, slope)
        law = params_for_step(k, case, q, qd, resting) if params_for_step is not None else params_for(case)
        controller = StepLaw(model, law)
        impact: ImpactResult | None = None
        parts: list[SimLog] = []
        lying, t_phase, hopped = resting, t0, False
        while True:  # the step's phases: lying (rest phase), rolling; a hop after a release goes back to lying
            controller.time_offset = t_phase - t0  # one law clock from the step's start
            sim = make_sim(model, controller, replace(config, duration=max(config.duration - t_phase, period)))
            if lying:
                rest_log, rest_end, t_lift, q, qd = rest_phase(sim, controller, q, qd, t_phase, config.duration)
                parts.append(rest_log)
                if rest_end != "lifted":
                    end = END_LANDED_OTHER if rest_end == "landed" else rest_end
                    break
                q[4], qd[4] = LAUNCH_PHI, 0.0
                t_phase = t_lift
                controller.time_offset = t_phase - t0
                sim = make_sim(model, controller, replace(config, duration=max(config.duration - t_phase, period)))
            log = sim.run(q, qd)
            ends = [e for e in log.event if e in TERMINAL_EVENTS]
            end = ends[0] if ends else END_DURATION
            if end == "fell_back" and released and not lying and not hopped and len(log.t) >= 2:
                # a hop: after a release landing the old pivot came back down before the roll got going.
                # The floor takes it plastically (the rest phase's projection) and the step goes on
                # lying on its floor link, in the same law, from the fell-back state at that time
                hopped, lying = True, True
                q, qd = log.q[-1].copy(), log.qd[-1].copy()
                t_next = t_phase + log.t[-1]
                log = _slice_log(log, len(log.t) - 1)
                _shift_time(log, t_phase)
                parts.append(log)
                t_phase = t_next
                continue
            if end == "landed":
                if model.vertices(log.q[-1])[LANDING_VERTEX, 1] > 0.0:
                    end = END_LANDED_OTHER
                else:
                    n = len(log.t)
                    if n >= 2:
                        h, qc, qdc = locate_contact(sim, log.q[-2], log.qd[-2], log.tau_model[-2], period)
                        t_c = log.t[-2] + h
                        log = _slice_log(log, n - 1)
                        _contact_row(log, sim, controller, t_c, qc, qdc)
                    else:
                        qc, qdc = log.q[-1], log.qd[-1]
                    impact = impact_map(robot_model, case, qc, qdc, slope)
            _shift_time(log, t_phase)
            parts.append(log)
            break
        log = parts[0]
        for part in parts[1:]:
            log = _concat(log, part)
        if impact is not None and impact.impulse_ratio > config.mu:
            end = END_IMPACT_SLIP
        report = step_report(k, case, model, log, end, config.mu, actuated_idx, impact)
        result.steps.append(report)
        result.segments.append(Segment(k, case, model, log, origin))
        if impact is None or end == END_IMPACT_SLIP:
            result.end = end
            break
        result.end = END_STEPS
        t0 = log.t[-1]
        origin += float(impact.contact_point[0])
        case = impact.case
        q, qd = impact.q.copy(), impact.qd.copy()
        resting = impact.mode == "rest"
        released = not resting
        q[4] = 0.0 if resting else LAUNCH_PHI
    return result


def write_multistep_csv(result: MultiStepResult, path: str | Path) -> None:
    """CSV of the whole run: :data:`~fivebar_ros.sim.simulator.CSV_COLUMNS` as the single-step writer
    formats them, then ``step`` (1-based) and ``case``. Each landing appears as two rows at the same
    time: the pre-impact contact row (event ``landed``) and the next step's post-impact first row."""
    with tempfile.TemporaryDirectory() as tmp, open(path, "w", encoding="utf-8") as out:
        out.write(",".join((*CSV_COLUMNS, *MULTISTEP_COLUMNS)) + "\n")
        for seg in result.segments:
            part = os.path.join(tmp, f"step{seg.step}.csv")
            write_csv(seg.log, part)  # today's row format, unchanged
            with open(part, encoding="utf-8") as fh:
                lines = fh.read().splitlines()[1:]
            for line in lines:
                out.write(f"{line},{seg.step},{seg.case}\n")
