"""Multi-step rolling: roll, land, map the impact, roll on in the next case.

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
``release`` impact (the old pivot lifts off) the step starts rolling. A step that starts from a landing
(either kind) may **rock**: when the old pivot comes back down (phi <= 0 while rolling) the floor
takes it plastically (phi_dot to 0 by the mass-weighted projection of the rest phase, the impulse
checked against the friction cone: ``touchdown_slip`` if |P_t| > mu P_n) and the step goes on lying on
its floor link, in the same law, whose clock runs on; up to :data:`MAX_TOUCHDOWNS` times per step, as
the mock's plant does. The first step from the caller's rolling state (the Sec. 4.1 push) has no such
rule: its fall-back is the paper's failure. Lying, the step can also land: link 2's far end coming
down flat beside the floor link (a crawl: the three vertices on one line) is a landing on the next
pivot, mapped as from rolling with a phi rate of 0 (the floor link's far end, on the floor too, takes
no impulse in the map). The run ends at the first other terminal event
(``fell_back``, ``lift_off``, ``slip``), a landing on another vertex (no next case models it), a
sticking impact that would need more friction than ``mu``, ``steps`` landings, or the duration.

Per step it reports the peak actuator torque (N m), the actuator energy ``int sum_j |tau_j w_j| dt``
over the two actuated joints (J), the signed work, the smallest normal force and largest friction use
``|F_t| / (mu N)`` at the pivot, the distance along the floor (pivot to pivot, m) and the cost of
transport ``energy / (m g distance)``.

Control grid. By default (the planner's model) each step's control grid and law start at its contact
instant. With ``tick_phase`` (the robot's model: what the suite's controller does, and the trial
report's offline reference) one grid of ticks runs through the whole run, the command of the tick
before a contact is held across it into the next case (the plant's physics steps stay on that grid:
the rest of the one the landing fell in, then whole ones, as fivebar_ros.sim.plant.RollingPlant), and
the next step's law takes over at the tick where the estimator declares the landing (the landing
vertex within ``landing_tolerance`` of the floor: with the estimator's 1 mm usually the tick *before*
the contact, on the pre-impact state in the new case's labels). The stored per-step plans are so
sensitive that this matters: 0.1 ms of grid phase moves steps 2-3 of config/plans.yaml's sequence A
by 0.8-1.1 deg of phi_G (the full turn amplifies a state error step to step).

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
from fivebar_ros.model.contact import landing_vertex
from fivebar_ros.control.law import ControlParams, StepResult, SwitchingController, solve
from fivebar_ros.model.dynamics import CaseModel, RobotModel, Terms
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.impact import CONTACT_HEIGHT_TOL, LANDING_VERTEX, ImpactResult, impact_map
from fivebar_ros.sim.simulator import (
    CSV_COLUMNS,
    TERMINAL_EVENTS,
    Carry,
    RollingSimulator,
    SimConfig,
    SimLog,
    write_csv,
)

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
#: a step that starts from a landing (lying after a ``rest`` impact, or rolling after a ``release``)
#: may rock: when its floor link comes back down (phi <= 0, the old pivot touches the floor again)
#: the floor takes it plastically and the step goes on lying, in the same law, as the mock's plant
#: does (fivebar_ros.sim.plant.RollingPlant). After this many touchdowns in one step the next one
#: ends it ``fell_back`` (a robot rocking on its floor link is not rolling on)
MAX_TOUCHDOWNS = 3
#: a touchdown whose plastic impulse needs more friction than mu (|P_t| > mu P_n, P the floor's total
#: impulse on the robot) ends the step: the contact would slide
END_TOUCHDOWN_SLIP = "touchdown_slip"
#: the floor link would lift in the ticks between a lying landing's declaration and its contact: the
#: runner does not follow that roll under the next step's law (the mock's plant would), so the step
#: ends there, named, rather than as a landing
END_HANDOVER_LIFT = "lifted_in_handover"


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
    #: plastic touchdowns of the old pivot in the step (rocking, :data:`MAX_TOUCHDOWNS`)
    touchdowns: int = 0
    #: the largest ``|P_t| / P_n`` of those touchdowns' floor impulses (0: none; inf: the floor pulled)
    touchdown_ratio: float = 0.0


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
        """How many steps ended in a landing on link 2 (mapped by the impact on the pinned plant; the
        MuJoCo plant's own contact, ``end`` ``landed`` without an impact map)."""
        return sum(1 for s in self.steps if s.impact is not None or s.end == "landed")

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
                f"{'impact':>7} {'KE- J':>7} {'KE+ J':>7} {'phid+':>7} {'td':>3}")
        lines = [head]
        for s in self.steps:
            imp = s.impact
            tail = (f"{imp.mode:>7} {imp.kinetic_before:7.4f} {imp.kinetic_after:7.4f} {imp.qd[4]:7.4f}"
                    if imp else f"{'-':>7} {'-':>7} {'-':>7} {'-':>7}")
            lines.append(f"{s.step:4d} {s.case:>5} {s.t_start:7.3f} {s.t_end:7.3f} {s.end:>19} "
                         f"{math.degrees(s.max_phi_g):8.2f} {s.peak_torque:8.3f} {s.energy:8.4f} {s.work:7.3f} "
                         f"{s.min_normal:8.3f} {s.max_friction_use:6.3f} {s.distance:7.4f} "
                         f"{s.cost_of_transport:6.3f} {tail} {s.touchdowns:3d}")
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
    rhs = np.concatenate([tau_model + sim.friction_force(qd) - bias, -pdq - 2.0 * w * (P @ qd) - w * w * c, [0.0]])
    sol = solve(kkt, rhs)
    return sol[:5], float(-sol[7])


def touchdown_impulse_ratio(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray) -> float:
    """``|P_t| / P_n`` of the floor's impulse when the old pivot touches down plastically at (q, qd)
    (:func:`project_rest`): P = m (v_G+ - v_G-), the total impulse of the floor on the robot (both
    contacts; gravity and the motors' torques are not impulsive), floor frame. inf if the floor would
    have to pull (P_n <= 0)."""
    model = sim.model
    qp, qdp = project_rest(sim, q, qd)
    before = model.terms(q, qd)
    after = model.terms(qp, qdp)
    impulse = model.mass * (after.jcom @ qdp - before.jcom @ qd)
    normal, tangential = float(impulse[1]), float(impulse[0])
    return abs(tangential) / normal if normal > 0.0 else math.inf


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


def rest_step(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray,
              h: float) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of ``h`` s of the resting dynamics (phi held at 0 by the floor), torque held,
    then :func:`project_rest`; the mock's plant (``RollingPlant``) rests with this same step."""
    def deriv(qa: np.ndarray, qda: np.ndarray) -> np.ndarray:
        a, _ = rest_accelerations(sim, qa, qda, tau_model)
        a[4] = 0.0
        return a

    a1 = deriv(q, qd)
    q2, v2 = q + 0.5 * h * qd, qd + 0.5 * h * a1
    a2 = deriv(q2, v2)
    q3, v3 = q + 0.5 * h * v2, qd + 0.5 * h * a2
    a3 = deriv(q3, v3)
    q4, v4 = q + h * v3, qd + h * a3
    a4 = deriv(q4, v4)
    return project_rest(sim, q + h / 6.0 * (qd + 2.0 * v2 + 2.0 * v3 + v4),
                        qd + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4))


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

    k = 0
    while True:
        t = t0 + k * period
        terms = model.terms(q, qd)
        step = controller.step(t - t0, q, qd, terms if controller.model is model else None)
        tau_model = sim.generalized(step.torque)
        down = lying_vertex_down(model, q)  # reached the floor before this tick: it ends the phase
        free, _ = sim.accelerations(q, qd, tau_model)
        if free[4] > 0.0 and not down:
            return log, "lifted", t, q, qd
        qdd, _ = rest_accelerations(sim, q, qd, tau_model)
        reaction = model.mass * (terms.jcom @ qdd + terms.com_drift - model.gravity_vector)
        normal, tangential = float(reaction[1]), float(reaction[0])
        event = ""
        if down:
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
        for i in range(n_sub):  # RK4 of the resting dynamics, torque held
            qn, qdn = rest_step(sim, q, qd, tau_model, dt)
            if lying_vertex_down(model, qn):
                # a vertex reached the floor inside this physics step, before the next tick's lift
                # test: located to the instant, it ends the rest phase there (as the plant blocks)
                h, q, qd = locate_lying_contact(sim, q, qd, tau_model, dt)
                t_c = t + i * dt + h
                _append_row(log, t_c, model, model.terms(q, qd), step, tau_model, q, qd,
                            floor_reaction(sim, q, qd, tau_model, True), "landed")
                return log, "landed", t_c, q, qd
            q, qd = qn, qdn
        k += 1


def lying_vertex_down(model: CaseModel, q: np.ndarray) -> bool:
    """True if a vertex other than the floor link's ends (model vertices 1-3) is at or below the floor."""
    return bool(np.any(model.vertices(q)[1:4, 1] <= 0.0))


def locate_lying_contact(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray,
                         dt: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Lying on the floor link, from (q, qd) above the floor, the instant inside a physics step of
    ``dt`` s at which the lowest of model vertices 1-3 reaches the floor: (time after q s, q, qd).
    Brent's method on the length of the resting step (:func:`rest_step`, torque ``tau_model`` held)."""
    def lowest(h: float) -> float:
        return float(np.min(sim.model.vertices(rest_step(sim, q, qd, tau_model, h)[0])[1:4, 1]))

    if lowest(0.0) <= 0.0:
        return 0.0, q, qd
    h = brentq(lowest, 0.0, dt, xtol=CONTACT_TIME_TOL)
    qc, qdc = rest_step(sim, q, qd, tau_model, h)
    return h, qc, qdc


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
    # the state is past the step's end: no latch matters
    cond = controller.step(t, q, qd, terms if controller.model is model else None).cond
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
                actuated_idx: Sequence[int], impact: ImpactResult | None,
                torque_gain: tuple[float, float] = (1.0, 1.0)) -> StepReport:
    """The per-step figures from a step's log (see the module docstring). Torques are the motors'
    (N m, the law's output after saturation times the plant's ``torque_gain``: what the joints get),
    never the model's generalised forces ``tau_model``."""
    t = np.asarray(log.t)
    torque = np.asarray(log.torque) * np.asarray(torque_gain, dtype=float)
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

    def __init__(self, model: CaseModel, params: ControlParams | None = None,
                 next_model: CaseModel | None = None) -> None:
        self._started = False
        #: s added to the caller's time: the roll's simulator counts from the lift, the law from the
        #: step's start (so the latch and timers see one clock through the rest phase and the roll)
        self.time_offset = 0.0
        super().__init__(model, params, next_model)

    def reset(self) -> None:
        """The first call (at the step's start) resets; later calls keep the law's state."""
        if not self._started:
            super().reset()

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, terms: Terms | None = None) -> StepResult:
        """:meth:`SwitchingController.step` at time ``t + time_offset`` (s from the step's start)."""
        self._started = True
        return super().step(t + self.time_offset, q, qd, terms)


@dataclass
class _Held:
    """A command held from the last control tick into the next step (the zero-order hold across a
    landing): actuator torques (N m), the mode and torques before saturation of the tick that made it."""

    torque: np.ndarray
    commanded: np.ndarray
    mode: str


@dataclass
class _Hold:
    """What a ``hold`` cycle commands (the controller after its last step: zero torque)."""

    mode: str = "hold"
    torque: np.ndarray = field(default_factory=lambda: np.zeros(2))
    torque_commanded: np.ndarray = field(default_factory=lambda: np.zeros(2))
    cond: float = math.nan
    cond_g: float = math.nan
    cond_s: float = math.nan
    singular: bool = False


def _in_case(robot_model: RobotModel, old: CaseModel, new_case: str, slope: float, q: np.ndarray,
             qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A state of ``old``'s model coordinates in ``new_case``'s (phi wrapped), as the estimator reports
    it once it has declared the landing: the same physical state, the new floor link's labels."""
    new = robot_model.case_model(new_case, slope).case
    qn = new.to_model(old.case.to_physical(q))
    qn[4] = kin.wrap(float(qn[4]))
    return qn, new.to_model_rate(old.case.to_physical_rate(qd))


def floor_reaction(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray, lying: bool
              ) -> np.ndarray:
    """The floor's total reaction m (a_G - g) (N, floor frame) rolling or lying on the floor link."""
    model = sim.model
    terms = model.terms(q, qd)
    qdd = rest_accelerations(sim, q, qd, tau_model)[0] if lying else sim.accelerations(q, qd, tau_model)[0]
    return model.mass * (terms.jcom @ qdd + terms.com_drift - model.gravity_vector)


def _bridge(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, lying: bool, tau_model: np.ndarray,
            t_from: float, t_to: float, grid_dt: float, grid_origin: float
            ) -> tuple[np.ndarray, np.ndarray, bool]:
    """The plant from ``t_from`` (a contact instant) to the next control tick ``t_to`` (s) under the held
    torque, as the mock's plant (fivebar_ros.sim.plant.RollingPlant) integrates it: the rest of the
    physics step the landing fell in, then whole physics steps (``grid_dt`` s, aligned to the control
    grid through ``grid_origin``); at the start of each, lying on the floor link, the lift test.
    Returns (q, qd, lying) at ``t_to``."""
    t = t_from
    while t < t_to - MIN_BRIDGE:
        m = math.floor((t - grid_origin) / grid_dt + 1e-9) + 1
        b = min(grid_origin + m * grid_dt, t_to)
        h = b - t
        if lying and sim.accelerations(q, qd, tau_model)[0][4] > 0.0:
            lying = False
        if lying:
            q, qd = rest_step(sim, q, qd, tau_model, h)
        else:
            q, qd = sim.advance(q, qd, tau_model, h)
            if q[4] <= 0.0 and qd[4] <= 0.0:  # back on the floor link (the plant's fall-back)
                q, qd = project_rest(sim, q, qd)
                lying = True
        t = b
    return q, qd, lying


#: s, a bridge shorter than this (a contact on a control tick, to round-off) is not integrated
MIN_BRIDGE = 1e-12


@dataclass(frozen=True)
class RollSpec:
    """What a multi-step run is (the arguments of :func:`roll`, see there): the controller's model
    ``robot_model`` and, if it differs, the plant's ``plant_model`` (default: the same model, the
    controller exact); the start (``case``, ``q0``, ``qd0`` in its model coordinates, rad, rad/s,
    ``start_resting``, ``start_released``); the number of landings ``steps``; the simulation
    ``config`` (its ``duration`` the whole run's, s; its torque gains, joint friction and mu the
    plant's); the laws (``params_for``, ``params_for_step``); the floor ``slope`` (rad); the
    simulator factory; the control grid (``tick_phase`` s, ``landing_tolerance`` m,
    ``first_sample_qd`` rad/s, ``start_rate`` rad/s)."""

    robot_model: RobotModel
    case: str
    q0: np.ndarray
    qd0: np.ndarray
    steps: int
    config: SimConfig = field(default_factory=SimConfig)
    params_for: Callable[[str], ControlParams] | None = None
    slope: float = 0.0
    start_resting: bool = False
    start_released: bool = False
    params_for_step: StepLawFactory | None = None
    simulator: SimulatorFactory | None = None
    tick_phase: float | None = None
    landing_tolerance: float = 0.0
    first_sample_qd: np.ndarray | None = None
    plant_model: RobotModel | None = None
    start_rate: float = 0.0

    def validate(self) -> RollSpec:
        """A copy with the config validated, or :class:`ConfigError` naming the bad value."""
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ConfigError(f"steps={self.steps!r} must be an integer >= 1")
        config = self.config.validate()
        if not config.stop_on_event:
            raise ConfigError("stop_on_event=False: a multi-step run needs the simulator to stop at each landing")
        period = 1.0 / config.rate_hz
        if self.tick_phase is not None and not (math.isfinite(float(self.tick_phase))
                                                and 0.0 <= float(self.tick_phase) < period):
            raise ConfigError(f"tick_phase={self.tick_phase!r} s must be in [0, {period!r}) (one control period)")
        if not (math.isfinite(self.landing_tolerance) and self.landing_tolerance >= 0.0):
            raise ConfigError(f"landing_tolerance={self.landing_tolerance!r} m must be a finite number >= 0")
        if self.start_resting and self.start_released:
            raise ConfigError("start_resting and start_released: a landing is either a rest or a release")
        if not (math.isfinite(self.start_rate) and self.start_rate >= 0.0):
            raise ConfigError(f"start_rate={self.start_rate!r} rad/s must be a finite number >= 0")
        return replace(self, config=config)

    @property
    def plant(self) -> RobotModel:
        """The plant's model (physics, contacts, impacts): ``plant_model`` or ``robot_model``."""
        return self.plant_model if self.plant_model is not None else self.robot_model

    @property
    def period(self) -> float:
        """The control period (s)."""
        return 1.0 / self.config.rate_hz

    @property
    def n_sub(self) -> int:
        """Physics steps per control period."""
        return max(1, int(math.ceil(self.period / self.config.physics_dt - 1e-9)))

    @property
    def fixed(self) -> bool:
        """True on the fixed control grid (``tick_phase`` given)."""
        return self.tick_phase is not None

    @property
    def phase(self) -> float:
        """The grid's phase (s; 0 without a fixed grid)."""
        return float(self.tick_phase) if self.tick_phase is not None else 0.0

    def law_of(self, k: int, case: str, q: np.ndarray, qd: np.ndarray, lying: bool) -> ControlParams:
        """The law of step ``k`` (1-based) in ``case`` from (q, qd)."""
        if self.params_for_step is not None:
            return self.params_for_step(k, case, q, qd, lying)
        return self.params_for(case) if self.params_for is not None else ControlParams()

    def step_law(self, k: int, case: str, q: np.ndarray, qd: np.ndarray, lying: bool) -> StepLaw:
        """The law of step ``k`` in ``case`` from (q, qd) on the controller's model, with the case it
        lands in (the landing guard's, ``ControlParams.landing_horizon``)."""
        cm = self.robot_model.case_model(case, self.slope)
        return StepLaw(cm, self.law_of(k, case, q, qd, lying),
                       self.robot_model.case_model(cm.case.next_case, self.slope))

    def make_sim(self, model: CaseModel, controller: SwitchingController, t_from: float) -> RollingSimulator:
        """The simulator of ``model`` (the plant's) from ``t_from`` s to the run's end (at least a period)."""
        make: SimulatorFactory = self.simulator or RollingSimulator
        return make(model, controller, replace(self.config, duration=max(self.config.duration - t_from, self.period)))


@dataclass
class _RollState:
    """Where a multi-step run is between steps: the case, the state (model coordinates of ``case``),
    the time (s), the pivot's x on the strip (m), how the step starts, and on the fixed grid the
    command held across the last contact and the next step's law if it already took over."""

    case: str
    q: np.ndarray
    qd: np.ndarray
    t0: float = 0.0
    origin: float = 0.0
    resting: bool = False
    released: bool = False
    held: _Held | None = None
    handed: StepLaw | None = None
    #: the commands in flight across the last landing (a run with latencies, off the fixed grid)
    carry: Carry | None = None


@dataclass
class _StepOutcome:
    """What one step did: its end, the impact (None: no landing on link 2), its log, the plant's
    case model, and its touchdowns (count, largest impulse ratio)."""

    end: str
    impact: ImpactResult | None
    log: SimLog
    model: CaseModel
    touchdowns: int = 0
    touchdown_ratio: float = 0.0


def roll(robot_model: RobotModel, case: str, q0: np.ndarray, qd0: np.ndarray, steps: int,
         config: SimConfig | None = None, params_for: Callable[[str], ControlParams] | None = None,
         slope: float = 0.0, *, start_resting: bool = False, start_released: bool = False,
         params_for_step: StepLawFactory | None = None, simulator: SimulatorFactory | None = None,
         tick_phase: float | None = None, landing_tolerance: float = 0.0,
         first_sample_qd: np.ndarray | None = None, plant_model: RobotModel | None = None,
         start_rate: float = 0.0) -> MultiStepResult:
    """Roll up to ``steps`` steps from (q0, qd0) in ``case`` (model coordinates, rad, rad/s).

    ``config.duration`` is the whole run's (s); ``params_for(case_name)`` gives each step's law
    (default: ``ControlParams()`` for every case); ``params_for_step`` (if given, instead) gives it per
    step from the state the step starts in (stored per-step plans). ``start_resting``: the first
    step starts lying on its floor link (the post-impact state of a ``rest`` landing: it begins with
    the rest phase); ``start_released``: it starts from the post-impact state of a ``release`` landing
    (it may hop, see the module docstring). ``simulator`` builds each step's simulator (default
    :class:`RollingSimulator`). ``config.stop_on_event`` must be True.

    Plant and model. The laws run on ``robot_model``; the plant (integration, contacts, landings,
    impacts, reactions) is ``plant_model`` (default: the same), with ``config``'s torque gains, joint
    friction and mu. The laws read the plant's true state (no sensor model).

    Control grid. ``tick_phase`` None (default, the planner's model): each step's control grid and
    law start at its contact instant. ``tick_phase`` in [0, period) (the robot's model, what the
    suite does): one fixed grid of control ticks at ``tick_phase + k / rate_hz`` s for the whole run.
    Then the controller learns of a landing from its estimate: at the first tick where the landing
    vertex is within ``landing_tolerance`` (m, the estimator's setting) of the floor, or the first
    tick after the contact, the next step's law takes over (if that tick is before the contact, on
    the pre-impact state in the new case's labels; after the last step, ``hold``: zero torque); the
    command of the tick before a contact is held across it into the next case until the next tick.
    With ``tick_phase`` > 0 the first command is the law's at ``tick_phase - period`` (the sample
    before the start: rates ``first_sample_qd``, default ``qd0``; a robot held still until released
    shows zeros), held until the first tick; zero instead when that sample's |phi_dot| is below
    ``start_rate`` (rad/s: the controller waits for the roll, its ``start_rate``).
    """
    return run_roll(RollSpec(robot_model, case, np.asarray(q0), np.asarray(qd0), steps, config or SimConfig(),
                             params_for, slope, start_resting, start_released, params_for_step, simulator,
                             tick_phase, landing_tolerance, first_sample_qd, plant_model, start_rate))


def run_roll(spec: RollSpec) -> MultiStepResult:
    """The step loop of :func:`roll` for a :class:`RollSpec`: one step per landing until the run ends."""
    spec = spec.validate()
    st = _RollState(spec.case, np.array(spec.q0, dtype=float), np.array(spec.qd0, dtype=float),
                    resting=bool(spec.start_resting), released=bool(spec.start_released))
    if st.resting:
        st.q[4], st.qd[4] = 0.0, 0.0
    result = MultiStepResult(mass=spec.plant.case_model(spec.case, spec.slope).mass, gravity=spec.plant.robot.gravity)
    robot = spec.robot_model.robot
    actuated_idx = [list(robot.encoder_joints).index(j) for j in robot.actuated_joints]
    for k in range(1, spec.steps + 1):
        if spec.config.duration - st.t0 < spec.period:
            result.end = END_DURATION
            break
        out = _roll_step(spec, st, k)
        report = replace(step_report(k, st.case, out.model, out.log, out.end, spec.config.mu, actuated_idx,
                                     out.impact, spec.config.torque_gain),
                         touchdowns=out.touchdowns, touchdown_ratio=out.touchdown_ratio)
        result.steps.append(report)
        result.segments.append(Segment(k, st.case, out.model, out.log, st.origin))
        if out.impact is None or out.end == END_IMPACT_SLIP:
            result.end = out.end
            break
        result.end = END_STEPS
        _next_step_state(spec, st, out.log, out.impact)
    return result


def _next_step_state(spec: RollSpec, st: _RollState, log: SimLog, impact: ImpactResult) -> None:
    """``st`` after a landing: the next case, its post-impact state, time and pivot position."""
    st.t0 = log.t[-1]
    st.origin += float(impact.contact_point[0])
    st.case = impact.case
    st.q, st.qd = impact.q.copy(), impact.qd.copy()
    st.resting = impact.mode == "rest"
    st.released = not st.resting
    st.q[4] = 0.0 if st.resting else LAUNCH_PHI
    if st.resting and spec.fixed:
        st.qd[4] = 0.0


def _roll_step(spec: RollSpec, st: _RollState, k: int) -> _StepOutcome:
    """Step ``k`` from ``st``: its law, the fixed grid's bridge, its phases; ``st.q``/``st.qd`` follow."""
    model = spec.plant.case_model(st.case, spec.slope)
    if st.handed is not None:
        controller, st.handed = st.handed, None
    else:
        controller = spec.step_law(k, st.case, st.q, st.qd, st.resting)
    parts: list[SimLog] = []
    lying, t_phase = st.resting, st.t0
    if spec.fixed:
        lying, t_phase = _fixed_grid_start(spec, st, k, model, controller, parts)
    out = _step_phases(spec, st, k, model, controller, parts, lying, t_phase)
    log = parts[0]
    for part in parts[1:]:
        log = _concat(log, part)
    out.log = log
    if out.impact is not None and out.impact.impulse_ratio > spec.config.mu:
        out.end = END_IMPACT_SLIP
    return out


def _fixed_grid_start(spec: RollSpec, st: _RollState, k: int, model: CaseModel, controller: StepLaw,
                      parts: list[SimLog]) -> tuple[bool, float]:
    """On the fixed grid: the first command (before the first tick of the run) and the bridge from the
    step's start (a contact instant) to its first tick under the command held across the contact.
    Returns (lying, the time the step's phases start)."""
    period, phase, t0 = spec.period, spec.phase, st.t0
    lying, t_phase = st.resting, t0
    tick = phase + math.ceil((t0 - phase) / period - 1e-9) * period  # first tick at or after t0
    if k == 1 and phase > 0.0:
        first_qd = st.qd if spec.first_sample_qd is None else np.asarray(spec.first_sample_qd, dtype=float)
        controller.time_offset = 0.0
        if abs(float(first_qd[4])) < spec.start_rate:  # the controller still waits for the roll
            st.held = _Held(np.zeros(2), np.zeros(2), "idle")
        else:
            s = controller.step(phase - period, st.q, first_qd)
            st.held = _Held(s.torque.copy(), s.torque_commanded.copy(), s.mode)
    sim = spec.make_sim(model, controller, t0)
    # the state as the plant holds it: on the loop's manifold (lying: phi and its rate 0)
    q, qd = sim.project(st.q, st.qd)
    if lying:
        q[4], qd[4] = 0.0, 0.0
    held = st.held
    if held is not None and tick > t0 + MIN_BRIDGE:
        tau_model = sim.generalized(held.torque)
        head = SimLog()
        _append_row(head, t0, model, model.terms(q, qd), _Hold(held.mode, held.torque, held.commanded),
                    tau_model, q, qd, floor_reaction(sim, q, qd, tau_model, lying), "")
        parts.append(head)
        q, qd, lying = _bridge(sim, q, qd, lying, tau_model, t0, tick, period / spec.n_sub, phase)
        if lying:
            q, qd = project_rest(sim, q, qd)
        elif st.resting:  # it lifted during the bridge: rolling from the tick on
            q[4] = max(q[4], LAUNCH_PHI)
        t_phase = tick
    st.held = None
    st.q, st.qd = q, qd
    return lying, t_phase


def _step_phases(spec: RollSpec, st: _RollState, k: int, model: CaseModel, controller: StepLaw,
                 parts: list[SimLog], lying: bool, t_phase: float) -> _StepOutcome:
    """The phases of one step: lying (rest phase), rolling; a touchdown after a landing goes back to
    lying (:data:`MAX_TOUCHDOWNS`). Appends the phases' logs to ``parts`` (global times)."""
    fixed, t0 = spec.fixed, st.t0
    may_rock = st.resting or st.released  # a step that starts from a landing may rock on its floor link
    out = _StepOutcome(END_DURATION, None, SimLog(), model)
    carry, st.carry = st.carry, None
    while True:
        controller.time_offset = t_phase if fixed else t_phase - t0  # one law clock from the step's start
        sim = spec.make_sim(model, controller, t_phase)
        if lying:
            carry = None  # (the rest phase has no delays: what was in flight is not modelled there)
            rest_log, rest_end, t_lift, st.q, st.qd = rest_phase(sim, controller, st.q, st.qd, t_phase,
                                                                 spec.config.duration)
            parts.append(rest_log)
            if rest_end == "landed" and lying_landing(model, st.q):
                _lying_landing(spec, st, k, sim, controller, parts, out)
                return out
            if rest_end != "lifted":
                out.end = END_LANDED_OTHER if rest_end == "landed" else rest_end
                return out
            st.q[4], st.qd[4] = LAUNCH_PHI, 0.0
            t_phase = t_lift
            controller.time_offset = t_phase if fixed else t_phase - t0
            sim = spec.make_sim(model, controller, t_phase)
        if carry is not None:
            sim.carry, carry = carry, None
        log = sim.run(st.q, st.qd)
        ends = [e for e in log.event if e in TERMINAL_EVENTS]
        out.end = ends[0] if ends else END_DURATION
        if out.end == "fell_back" and may_rock and out.touchdowns < MAX_TOUCHDOWNS and len(log.t) >= 2:
            lying = _touchdown(spec, st, sim, log, out, t_phase, parts)
            if not lying:
                return out
            t_phase = t_phase + log.t[-1]
            continue
        if out.end == "landed":
            log = _landing(spec, st, k, sim, controller, log, out, t_phase)
        _shift_time(log, t_phase)
        parts.append(log)
        return out


def _touchdown(spec: RollSpec, st: _RollState, sim: RollingSimulator, log: SimLog, out: _StepOutcome,
               t_phase: float, parts: list[SimLog]) -> bool:
    """A touchdown: the old pivot came back down. The floor takes it plastically (the rest phase's
    projection) and the step goes on lying on its floor link, in the same law, from the fell-back
    state at that time, if the impulse is inside the friction cone (returns True; the caller goes on
    from ``t_phase + log.t[-1]``); else the touchdown's row ends the step (returns False)."""
    st.q, st.qd = log.q[-1].copy(), log.qd[-1].copy()
    ratio = touchdown_impulse_ratio(sim, st.q, st.qd)
    out.touchdowns += 1
    out.touchdown_ratio = max(out.touchdown_ratio, ratio)
    if ratio > spec.config.mu:  # the row of the touchdown ends the step
        log.event[-1] = END_TOUCHDOWN_SLIP
        out.end = END_TOUCHDOWN_SLIP
        _shift_time(log, t_phase)
        parts.append(log)
        return False
    head = _slice_log(log, len(log.t) - 1)  # a copy: the caller reads the touchdown's time from ``log``
    _shift_time(head, t_phase)
    parts.append(head)
    return True


def _landing(spec: RollSpec, st: _RollState, k: int, sim: RollingSimulator, controller: StepLaw, log: SimLog,
             out: _StepOutcome, t_phase: float) -> SimLog:
    """A step that ended ``landed``: on another vertex (no next case), or on link 2's far end: the
    contact instant, its row and the impact (on the fixed grid with the handover to the next law).
    Sets ``out.end``/``out.impact`` (and ``st.held``/``st.handed``); returns the step's rolling log."""
    model, period = sim.model, spec.period
    if model.vertices(log.q[-1])[LANDING_VERTEX, 1] > 0.0:
        out.end = END_LANDED_OTHER
        return log
    if spec.fixed:
        out.end, out.impact, st.held, st.handed, log = _fixed_grid_landing(spec, sim, controller, log, k, st.case,
                                                                           t_phase)
        return log
    n = len(log.t)
    if n >= 2:
        h, qc, qdc = locate_contact(sim, log.q[-2], log.qd[-2], log.tau_model[-2], period)
        t_c = log.t[-2] + h
        log = _slice_log(log, n - 1)
        _contact_row(log, sim, controller, t_c, qc, qdc)
        delays = getattr(sim, "delays", None)  # (a simulator factory's own simulator may have none)
        if delays is not None:
            # the old step's commands in flight, and its law until the landing reaches it through
            # the sensor latency, go on into the next step
            st.carry = delays.carry_over(t_c, period, lambda t, q, qd: controller.step(t, q, qd).torque)
    else:
        qc, qdc = log.q[-1], log.qd[-1]
    out.impact = impact_map(spec.plant, st.case, qc, qdc, spec.slope)
    return log


def lying_landing(model: CaseModel, q: np.ndarray) -> bool:
    """Lying on the floor link at a located contact (a vertex of 1-3 on the floor), whether it is a
    landing on the next pivot: the lowest is :data:`LANDING_VERTEX` and on the floor to the impact
    map's tolerance. Link 2 comes down flat beside the floor link (a crawl: the three vertices on
    one line), a landing as one from rolling; the other vertices have no contact model, and a state
    that starts the rest phase with a vertex already below the floor is no located contact."""
    heights = model.vertices(q)[1:4, 1]
    k = int(np.argmin(heights))
    return 1 + k == LANDING_VERTEX and abs(float(heights[k])) <= CONTACT_HEIGHT_TOL


def _lying_landing(spec: RollSpec, st: _RollState, k: int, sim: RollingSimulator, controller: StepLaw,
                   parts: list[SimLog], out: _StepOutcome) -> None:
    """A landing on link 2's far end while the floor link lies (the rest phase located it; its log,
    global times, is ``parts[-1]``, its last row the contact): the impact map there, as for a landing
    from rolling (the pre-impact phi rate is 0). On the fixed grid the next step's law takes over at
    the tick the estimator declares the landing (:func:`_lying_handover`). Sets ``out``'s end and
    impact (and ``st.held``/``st.handed``)."""
    log = parts[-1]
    out.end = "landed"
    if not spec.fixed:
        out.impact = impact_map(spec.plant, st.case, st.q, st.qd, spec.slope)
        return
    n = len(log.t)
    first = _first_declared(sim.model, log, spec.landing_tolerance)
    if first == n - 1:  # declared at the tick after the contact: the contact's command is held across it
        st.held = _Held(log.torque[-1].copy(), log.torque_commanded[-1].copy(), log.mode[-1])
        out.impact = impact_map(spec.plant, st.case, st.q, st.qd, spec.slope)
        return
    parts[-1] = _slice_log(log, first)
    end, q, qd, held, new_law, tail = _lying_handover(spec, sim, k, st.case, log.q[first], log.qd[first],
                                                      log.t[first], controller.time_offset)
    parts.append(tail)
    out.end = end
    if end == "landed":
        st.q, st.qd, st.held, st.handed = q, qd, held, new_law
        out.impact = impact_map(spec.plant, st.case, q, qd, spec.slope)


def _lying_handover(spec: RollSpec, sim: RollingSimulator, k: int, case: str, q: np.ndarray, qd: np.ndarray,
                    t: float, time_offset: float
                    ) -> tuple[str, np.ndarray, np.ndarray, _Held | None, StepLaw | None, SimLog]:
    """From tick ``t`` (global, s), where the estimator declares a lying landing before its contact:
    the next step's law (hold after the last step) commands on the state in the next case's labels
    while the plant lies on in this case until link 2's far end reaches the floor. Returns (end, the
    contact state, the command held across it, the next law, the log of these ticks): ``landed``, or
    ``landed_other_vertex``/:data:`END_HANDOVER_LIFT` if another vertex touches or the floor link
    would lift first (the rolling handover of :func:`_fixed_grid_landing` covers a landing from
    rolling)."""
    model, plant, slope, period = sim.model, spec.plant, spec.slope, spec.period
    nxt = model.case.next_case
    new_law: StepLaw | None = None
    if k < spec.steps:
        qn, qdn = _in_case(plant, model, nxt, slope, q, qd)
        new_law = spec.step_law(k + 1, nxt, qn, qdn, False)
        new_law.time_offset = time_offset
    log, dt = SimLog(), period / spec.n_sub
    while True:
        if new_law is not None:
            qn, qdn = _in_case(plant, model, nxt, slope, q, qd)
            step: StepResult | _Hold = new_law.step(t - time_offset, qn, qdn)
        else:
            step = _Hold()
        tau_model = sim.generalized(step.torque)
        lifts = sim.accelerations(q, qd, tau_model)[0][4] > 0.0
        end = END_HANDOVER_LIFT if lifts else (END_DURATION if t + period > spec.config.duration + 1e-12 else "")
        _append_row(log, t, model, model.terms(q, qd), step, tau_model, q, qd,
                    floor_reaction(sim, q, qd, tau_model, True), end if end != END_DURATION else "")
        if end:
            return end, q, qd, None, None, log
        for i in range(spec.n_sub):
            qn_, qdn_ = rest_step(sim, q, qd, tau_model, dt)
            if lying_vertex_down(model, qn_):
                h, qc, qdc = locate_lying_contact(sim, q, qd, tau_model, dt)
                down = lying_landing(model, qc)
                _append_row(log, t + i * dt + h, model, model.terms(qc, qdc), step, tau_model, qc, qdc,
                            floor_reaction(sim, qc, qdc, tau_model, True), "landed")
                held = _Held(np.array(step.torque, dtype=float), np.array(step.torque_commanded, dtype=float),
                             str(step.mode))
                return ("landed" if down else END_LANDED_OTHER), qc, qdc, held, new_law, log
            q, qd = qn_, qdn_
        t += period


def _fixed_grid_landing(spec: RollSpec, sim: RollingSimulator, controller: StepLaw, log: SimLog, k: int,
                        case: str, t_phase: float
                        ) -> tuple[str, ImpactResult | None, _Held | None, StepLaw | None, SimLog]:
    """A landing on the fixed control grid (see :func:`roll`): the handover to the next step's law at
    the first tick the estimator would declare the landing, the ticks until the contact under that
    law, the contact row and the impact. ``log`` is the rolling part's (times from ``t_phase``); it
    ends at the first tick on or past the contact. Returns (end, impact or None, the command held
    across the contact, the next step's law if it already ran, the step's log)."""
    model, plant, slope, period = sim.model, spec.plant, spec.slope, spec.period
    n = len(log.t)
    first = _first_declared(model, log, spec.landing_tolerance)
    nxt = model.case.next_case
    if first == n - 1:
        # the controller learns of it at the tick after the contact: the old law's command of the tick
        # before is held across the contact (as today's runner, but the next law waits for that tick)
        if n >= 2:
            h, qc, qdc = locate_contact(sim, log.q[-2], log.qd[-2], log.tau_model[-2], period)
            t_c = log.t[-2] + h
            held = _Held(log.torque[-2].copy(), log.torque_commanded[-2].copy(), log.mode[-2])
            log = _slice_log(log, n - 1)
            _contact_row(log, sim, controller, t_c, qc, qdc)
        else:
            qc, qdc, held = log.q[-1], log.qd[-1], None
        return "landed", impact_map(plant, case, qc, qdc, slope), held, None, log
    # handover at tick ``first`` (before the contact): from there the next step's law (or hold after
    # the last step) commands, on the state in the new case's labels, while the plant rolls on in this
    # case until the contact
    q, qd = log.q[first], log.qd[first]
    t = log.t[first]
    log = _slice_log(log, first)
    new_law: StepLaw | None = None
    if k < spec.steps:
        qn, qdn = _in_case(plant, model, nxt, slope, q, qd)
        new_law = spec.step_law(k + 1, nxt, qn, qdn, False)
        new_law.time_offset = t_phase
    dt = period / spec.n_sub
    while True:
        if new_law is not None:
            qn, qdn = _in_case(plant, model, nxt, slope, q, qd)
            step: StepResult | _Hold = new_law.step(t, qn, qdn)
        else:
            step = _Hold()
        tau_model = sim.generalized(step.torque)
        reaction = floor_reaction(sim, q, qd, tau_model, False)
        # phi back to 0 ends the step; the reaction is recorded (the step's friction use and normal
        # force show it) but does not: the new law's first commands meet the old pivot a tick or two
        # before the impact, and the plant the trial runs holds its pivot (a pinned pivot, no slip)
        event = "fell_back" if q[4] <= 0.0 else ""
        _append_row(log, t, model, model.terms(q, qd), step, tau_model, q, qd, reaction, event)
        if event:
            return event, None, None, None, log
        if t_phase + t + period > spec.config.duration + 1e-12:
            return END_DURATION, None, None, None, log
        t_sub = 0.0
        for _ in range(spec.n_sub):
            qn_, qdn_ = sim.advance(q, qd, tau_model, dt)
            if float(model.vertices(qn_)[LANDING_VERTEX, 1]) <= 0.0:
                h, qc, qdc = locate_contact(sim, q, qd, tau_model, dt)
                _contact_row(log, sim, controller, t + t_sub + h, qc, qdc)
                held = _Held(np.array(step.torque, dtype=float), np.array(step.torque_commanded, dtype=float),
                             str(step.mode))
                return "landed", impact_map(plant, case, qc, qdc, slope), held, new_law, log
            q, qd, t_sub = qn_, qdn_, t_sub + dt
        t += period


def _first_declared(model: CaseModel, log: SimLog, tolerance: float) -> int:
    """The first row whose state the estimator reports in the next case (the landing vertex within
    ``tolerance`` m of the floor); the last row (on or past the contact) always is."""
    n = len(log.t)
    for i in range(n - 1):
        if model.vertex_heights(log.q[i])[LANDING_VERTEX] <= tolerance + 1e-6 and \
                landing_vertex(model.vertices(log.q[i]), tolerance) == LANDING_VERTEX:
            return i
    return n - 1


def write_multistep_csv(result: MultiStepResult, path: str | Path,
                        torque_gain: tuple[float, float] = (1.0, 1.0)) -> None:
    """CSV of the whole run: :data:`~fivebar_ros.sim.simulator.CSV_COLUMNS` as the single-step writer
    formats them (``tau1..tau4`` generalised forces in each step's case coordinates, the motors'
    torques by joint in ``tau_left_motor``/``tau_right_motor``, times the plant's ``torque_gain``),
    then ``step`` (1-based) and ``case``. Each landing appears as two rows at the same time: the
    pre-impact contact row (event ``landed``) and the next step's post-impact first row."""
    with tempfile.TemporaryDirectory() as tmp, open(path, "w", encoding="utf-8") as out:
        out.write(",".join((*CSV_COLUMNS, *MULTISTEP_COLUMNS)) + "\n")
        for seg in result.segments:
            part = os.path.join(tmp, f"step{seg.step}.csv")
            write_csv(seg.log, part, torque_gain=torque_gain)  # the single-step row format
            with open(part, encoding="utf-8") as fh:
                lines = fh.read().splitlines()[1:]
            for line in lines:
                out.write(f"{line},{seg.step},{seg.case}\n")
