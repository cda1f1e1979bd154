"""How a candidate plan is judged: one simulated run measured against the plan's objective and constraints.

A candidate (:class:`~fivebar_ros.control.law.ControlParams`) runs in
:class:`~fivebar_ros.sim.simulator.RollingSimulator` from the Sec. 4.1 start (:func:`simulate`,
:func:`evaluate`), or, as a step of a sequence, from a step's start through the multi-step runner
(:func:`simulate_step`, :func:`evaluate_step`: rest phase, roll, landing impact), optionally with
an open-loop :class:`TorqueProfile` up to the top. :func:`evaluate_log` measures the run
(:class:`Evaluation`: normalised margins, energy, the binding constraint) the same way for every
search of :mod:`fivebar_ros.planning.planner`: the law search, the torque-profile searches and the
sequences.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fivebar_ros.control.law import PAPER_SHAPE, SHAPE_JOINTS, ControlParams, SwitchingController
from fivebar_ros.control.plans import Limits, StepStart
from fivebar_ros.errors import FivebarError
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.sim.multistep import END_IMPACT_SLIP, LAUNCH_PHI, MultiStepResult, roll
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, SimLog

#: N, the smallest normal force at the pivot a plan may have (about 3.6 % of the 55.5 N weight): a
#: margin above lift-off for model error in the masses and for the estimator's noise
NORMAL_FORCE_MARGIN = 2.0
#: fixed seed of the search (the planner is deterministic)
SEED = 12
#: objective of an infeasible candidate: this plus its total violation (any feasible energy is far below)
INFEASIBLE_OFFSET = 1.0e3
#: a run is aborted (and scored from what it did so far) once a constraint is violated this many
#: times over (normalised): nothing near it can be feasible, and the integration may diverge
ABORT_VIOLATION = 3.0
#: rad: the shortfall of max phi_G below 90 deg is normalised by this (10 deg ~ one unit of violation)
GOAL_SCALE = math.radians(10.0)
#: rad/s: the smallest phi_G rate at which a plan may cross 90 deg (a quarter of the start's 68 deg/s).
#: The least-energy plan otherwise creeps over the top (0.02 rad/s found in case A), where any model
#: error in the COG height (0.1 mm is ~5 mJ) makes it fall back; the paper's law crosses at 0.43 rad/s
CREST_RATE_MIN = 0.3
#: violation of a run that passed 90 deg but did not land within the duration
NOT_LANDED_VIOLATION = 0.5
#: COG-mode joints tried (theta indices): the paper's theta2 and the other three
COG_JOINTS = (2, 1, 3, 4)


@dataclass
class Evaluation:
    """How one run did against the plan's objective and constraints (SI).

    Margins are normalised so that >= 0 is feasible: torque ``(T - max|tau_cmd|)/T``; normal force
    ``(min N - NORMAL_FORCE_MARGIN)/(m g)``; friction ``min(mu N - |F_t|)/(m g)``; cond
    ``(cond_limit - max cond)/cond_limit``; crest rate ``(phi_G_dot at 90 deg - CREST_RATE_MIN) /
    CREST_RATE_MIN`` (-1 if it never gets there); goal ``(max phi_G - 90 deg)/GOAL_SCALE`` (and
    ``-NOT_LANDED_VIOLATION`` when it passed but did not land). ``violation`` is the sum of the
    negative parts; ``binding`` the constraint (other than the goal) with the smallest margin.
    """

    end: str
    t_end: float
    passed: bool
    landed: bool
    max_phi_g: float
    peak_torque: float
    min_normal: float
    friction_used: float
    max_cond: float
    energy: float
    saturated_steps: int
    singular_steps: int
    margins: dict[str, float] = field(default_factory=dict)

    @property
    def violation(self) -> float:
        """Sum of the negative margins (0: feasible)."""
        return float(sum(max(0.0, -m) for m in self.margins.values()))

    @property
    def feasible(self) -> bool:
        """Passed 90 deg, landed, and every constraint held."""
        return self.violation == 0.0

    @property
    def binding(self) -> str:
        """The constraint (not the goal) with the smallest margin: the one that stops a better plan.

        The crest rate counts only once phi_G has passed 90 deg (before, it is implied by the goal).
        """
        names = [k for k in self.margins if k != "goal" and (self.passed or k != "crest_rate")]
        return min(names, key=lambda k: self.margins[k])

    def objective(self) -> float:
        """Energy (J) if feasible, otherwise ``INFEASIBLE_OFFSET + violation``."""
        return self.energy if self.feasible else INFEASIBLE_OFFSET + self.violation

    def as_dict(self) -> dict[str, Any]:
        """Plain-typed summary (for YAML and tables)."""
        return {"end": self.end, "t_end": round(self.t_end, 4), "passed_90deg": self.passed,
                "max_phi_g_deg": round(math.degrees(self.max_phi_g), 3),
                "peak_torque_commanded": round(self.peak_torque, 4),
                "min_normal_force": round(self.min_normal, 4), "friction_used": round(self.friction_used, 4),
                "max_cond": round(self.max_cond, 2), "energy": round(self.energy, 4),
                "saturated_steps": self.saturated_steps, "singular_steps": self.singular_steps,
                "margins": {k: round(v, 5) for k, v in self.margins.items()}, "binding": self.binding}


def actuator_energy(model: CaseModel, log: SimLog, rate_hz: float) -> float:
    """``int sum_i |tau_i omega_i| dt`` (J) over the run: the sent torques times the actuated joints'
    physical rates (``torque_columns^T q_dot``, virtual work), zero-order hold at the control rate."""
    tau = np.asarray(log.torque)
    omega = np.asarray(log.qd) @ model.torque_columns
    return float(np.sum(np.abs(tau * omega)) / rate_hz)


def evaluate_log(model: CaseModel, log: SimLog, limits: Limits, *, end: str | None = None,
                 impact_ratio: float | None = None) -> Evaluation:
    """Measure a run against the plan's constraints (the whole log up to its end).

    ``end``: how the run ended when the caller knows better than the log's events (the multi-step
    runner's, e.g. ``landed_other_vertex``); ``impact_ratio``: the landing impact's
    ``|Lambda_t| / Lambda_n`` (a step of a sequence: the sticking landing must hold within mu too),
    which adds the margin ``impact_friction = (mu - ratio) / mu``.
    """
    weight = model.mass * model.g
    arr = log.arrays()
    reaction = arr["reaction"]
    normal, tangential = reaction[:, 1], reaction[:, 0]
    tau_cmd = np.abs(arr["torque_commanded"])
    cond = arr["cond"]
    finite_cond = cond[np.isfinite(cond)]
    max_cond = float(finite_cond.max()) if finite_cond.size else 0.0
    phi_g = arr["phi_g"] - model.slope
    max_phi_g = float(phi_g.max())
    if end is None:
        events = [e for _, e in log.events if e != "singular"]
        end = events[0] if events else "duration"
    landed = end == "landed"
    passed = max_phi_g > math.pi / 2
    peak = float(tau_cmd.max())
    with np.errstate(divide="ignore", invalid="ignore"):
        used = np.where(normal > 0, np.abs(tangential) / normal, np.inf)
    goal = (max_phi_g - math.pi / 2) / GOAL_SCALE
    if passed and not landed:
        goal = -NOT_LANDED_VIOLATION
    crest = int(np.argmax(phi_g > math.pi / 2))  # first step past the top (0 if never)
    crest_rate = float(arr["phi_g_dot"][crest]) if passed else 0.0
    margins = {
        "goal": min(goal, 1.0),
        "crest_rate": min((crest_rate - CREST_RATE_MIN) / CREST_RATE_MIN, 1.0),
        "torque": (limits.torque_limit - peak) / limits.torque_limit,
        "normal_force": (float(normal.min()) - NORMAL_FORCE_MARGIN) / weight,
        "friction": float(np.min(limits.mu * normal - np.abs(tangential))) / weight,
        "cond": (limits.cond_limit - max_cond) / limits.cond_limit,
    }
    if impact_ratio is not None:
        margins["impact_friction"] = max((limits.mu - impact_ratio) / limits.mu, -ABORT_VIOLATION)
    return Evaluation(end=end, t_end=float(log.t[-1]), passed=passed, landed=landed, max_phi_g=max_phi_g,
                      peak_torque=peak, min_normal=float(normal.min()), friction_used=float(used.max()),
                      max_cond=max_cond, energy=actuator_energy(model, log, limits.rate_hz),
                      saturated_steps=int(np.sum(np.any(tau_cmd > limits.torque_limit, axis=1))),
                      singular_steps=int(np.sum(finite_cond > limits.cond_limit)), margins=margins)


class _PlanningSimulator(RollingSimulator):
    """The simulator with lift-off and slip recorded instead of ending the run (their size is the
    search's gradient), and runs aborted once hopeless (:data:`ABORT_VIOLATION`)."""

    def __init__(self, model: CaseModel, controller: SwitchingController, config: SimConfig,
                 limits: Limits) -> None:
        super().__init__(model, controller, config)
        self._limits = limits
        self._weight = model.mass * model.g

    def check_events(self, q: np.ndarray, step: Any, reaction: np.ndarray) -> str:
        event = super().check_events(q, step, reaction)
        if event in ("landed", "fell_back"):
            return event
        lim = self._limits
        normal, tangential = float(reaction[1]), float(reaction[0])
        over = max(float(np.max(np.abs(step.torque_commanded))) / lim.torque_limit - 1.0 if step else 0.0,
                   (NORMAL_FORCE_MARGIN - normal) / self._weight,
                   (abs(tangential) - lim.mu * normal) / self._weight)
        # "slip" ends the run (a terminal event of the simulator); evaluate_log reads the margins
        return "slip" if over > ABORT_VIOLATION else ""


def simulate(model: CaseModel, params: ControlParams, limits: Limits, *, strict: bool = True,
             q0: np.ndarray = PAPER_Q0, qd0: np.ndarray = PAPER_QD0) -> SimLog:
    """Run ``params`` on ``model`` from the Sec. 4.1 start at the limits' rate and duration.

    ``strict``: the project's simulator as ``fivebar-sim`` runs it (the first slip or lift-off ends the
    run); otherwise the planning variant that measures through them.
    """
    params = params.with_(torque_limit=(limits.torque_limit, limits.torque_limit), cond_limit=limits.cond_limit)
    cfg = _step_config(limits)
    ctrl = SwitchingController(model, params)
    sim = RollingSimulator(model, ctrl, cfg) if strict else _PlanningSimulator(model, ctrl, cfg, limits)
    return sim.run(q0, qd0)


def evaluate(model: CaseModel, params: ControlParams, limits: Limits, strict: bool = False) -> Evaluation:
    """Simulate and measure; a run that breaks the numerics scores as an infeasible failure."""
    try:
        log = simulate(model, params, limits, strict=strict)
    except (FivebarError, np.linalg.LinAlgError, FloatingPointError) as exc:
        return _failed(exc)
    return evaluate_log(model, log, limits)


def _failed(exc: Exception) -> Evaluation:
    """The evaluation of a run the numerics could not finish (infeasible, well past every limit)."""
    margins = {"goal": -1.0, "crest_rate": -1.0, "torque": -ABORT_VIOLATION, "normal_force": -ABORT_VIOLATION,
               "friction": -ABORT_VIOLATION, "cond": -1.0}
    return Evaluation(end=f"error: {exc}", t_end=0.0, passed=False, landed=False, max_phi_g=0.0,
                      peak_torque=math.inf, min_normal=-math.inf, friction_used=math.inf, max_cond=math.inf,
                      energy=math.inf, saturated_steps=0, singular_steps=0, margins=margins)


def _step_config(limits: Limits) -> SimConfig:
    """The simulation a candidate step is judged with: the limits' rate, duration and floor, and the
    actuation they carry (torque gains and joint friction; ideal by default)."""
    return SimConfig(rate_hz=limits.rate_hz, physics_dt=min(1e-3, 1.0 / limits.rate_hz), duration=limits.duration,
                     mu=limits.mu, torque_gain=limits.torque_gain, joint_friction=limits.joint_friction)


@dataclass(frozen=True)
class TorqueProfile:
    """An open-loop torque profile of one step: per actuator, torques (N m) at ``knots`` (s from the
    step's start), linear in between. The law runs it (mode ``profile`` of control/law.py, through
    :meth:`params`) from the step's start until phi_G first passes 90 deg or the last knot, whichever
    comes first; after that the step's law (:data:`PROFILE_LAW`: shape mode toward the pentagon)
    carries it to the landing.
    It is the richest "law" of all up to the top: any law's torques within the limit are such a
    profile (to the knots' resolution), so a profile search bounds what any controller could do."""

    knots: tuple[float, ...]
    values: tuple[tuple[float, float], ...]

    def at(self, t: float) -> np.ndarray:
        """The profile's torques (N m) at ``t`` (s from the step's start)."""
        v = np.asarray(self.values, dtype=float)
        return np.array([np.interp(t, self.knots, v[:, 0]), np.interp(t, self.knots, v[:, 1])])

    def params(self, law: ControlParams | None = None) -> ControlParams:
        """The law that runs this profile: ``law`` (default :data:`PROFILE_LAW`) with the profile as
        its ``profile_t``/``profile_torque`` (the law's ``profile`` mode, control/law.py): what a
        plan stores and the controller runs."""
        return (law or PROFILE_LAW).with_(profile_t=tuple(self.knots),
                                           profile_torque=tuple((float(a), float(b)) for a, b in self.values))


#: the law after a torque profile's end (shape mode toward the pentagon, the paper's PD)
PROFILE_LAW = ControlParams(strategy="shape", kp=100.0, kd=20.0)  # theta_ref: the pentagon (default)


def simulate_step(robot_model: RobotModel, start: StepStart, params: ControlParams, limits: Limits, *,
                  strict: bool = True, profile: TorqueProfile | None = None) -> MultiStepResult:
    """One step of a sequence from ``start`` (its rest phase first if it starts lying), exactly as the
    multi-step runner (:func:`fivebar_ros.sim.multistep.roll`) runs it, up to and through its landing
    impact. ``strict``: as ``fivebar-sim --steps`` runs it; otherwise slips and lift-offs of the roll
    are measured through (the search's variant). ``profile``: the law's torques replaced by this
    open-loop profile up to the top (evidence, :func:`profile_lift`)."""
    params = params.with_(torque_limit=(limits.torque_limit, limits.torque_limit), cond_limit=limits.cond_limit)
    factory: Callable[..., RollingSimulator] | None = (
        None if strict else (lambda m, c, conf: _PlanningSimulator(m, c, conf, limits)))
    if profile is not None:
        params = profile.params(params)
    return roll(robot_model, start.case, np.array(start.q, dtype=float), np.array(start.qd, dtype=float), 1,
                _step_config(limits), start_resting=start.resting, start_released=start.released,
                params_for_step=lambda *_a: params, simulator=factory)


def evaluate_step(robot_model: RobotModel, start: StepStart, params: ControlParams, limits: Limits, *,
                  strict: bool = False, landing_shape_tol: float | None = None,
                  landing_cond_limit: float | None = None, landing_energy_min: float | None = None,
                  profile: TorqueProfile | None = None, landing_target: LandingTarget | None = None,
                  landing_clearance: bool = False) -> tuple[Evaluation, MultiStepResult | None]:
    """Simulate one step from ``start`` and measure it (rest phase, roll and the landing impact's
    friction); a run that breaks the numerics scores as an infeasible failure (result None).

    ``landing_shape_tol`` (rad, for a step with a step after it): adds the margin ``landing_shape =
    (tol - max_i |theta_i+ - pentagon_i|) / tol`` on the post-impact shape (-1 without a landing);
    ``landing_cond_limit``: adds ``landing_cond = (limit - c) / limit`` with c the smallest COG-mode
    condition number over the COG joints of the next case at the post-impact state;
    ``landing_energy_min`` (J): adds ``landing_energy = (KE+ - min) / min``, KE+ the post-impact kinetic
    energy (what the next step starts with). ``landing_target``: adds ``landing_target = (tol - d) / tol``
    with d the :func:`gait_distance` of the next step's start from the target's (a gait's closing step:
    it must land where an earlier step of the sequence was planned from). ``landing_clearance``: adds
    ``landing_clearance`` on :func:`next_clearance` (no vertex but the next step's floor link's falls
    onto the floor right after the landing)."""
    try:
        res = simulate_step(robot_model, start, params, limits, strict=strict, profile=profile)
    except (FivebarError, np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
        return _failed(exc), None
    seg, rep = res.segments[0], res.steps[0]
    end = "landed" if rep.end == END_IMPACT_SLIP else rep.end
    ratio = rep.impact.impulse_ratio if rep.impact is not None else None
    ev = evaluate_log(seg.model, seg.log, limits, end=end, impact_ratio=ratio)
    if rep.touchdowns:  # the rocking touchdowns' plastic impulses must stay inside the friction cone too
        ev.margins["touchdown_friction"] = max((limits.mu - rep.touchdown_ratio) / limits.mu, -ABORT_VIOLATION)
    if landing_shape_tol is not None:
        ev.margins["landing_shape"] = -1.0
        if rep.impact is not None:
            dev = landing_shape_deviation(rep.impact.q)
            ev.margins["landing_shape"] = max((landing_shape_tol - dev) / landing_shape_tol, -ABORT_VIOLATION)
    if landing_cond_limit is not None:
        ev.margins["landing_cond"] = -1.0
        nxt = next_start(start, res)
        if nxt is not None:
            c = next_cog_cond(robot_model, nxt)
            ev.margins["landing_cond"] = max((landing_cond_limit - c) / landing_cond_limit, -1.0)
    if landing_energy_min is not None and landing_energy_min > 0:
        ke = rep.impact.kinetic_after if rep.impact is not None else 0.0
        ev.margins["landing_energy"] = min((ke - landing_energy_min) / landing_energy_min, 1.0)
    if landing_target is not None:
        ev.margins["landing_target"] = landing_target.margin(next_start(start, res))
    if landing_clearance:
        nxt = next_start(start, res)
        c = next_clearance(robot_model, nxt) if nxt is not None else -CLEARANCE_SCALE
        ev.margins["landing_clearance"] = max(min((c - CLEARANCE_MIN) / CLEARANCE_SCALE, 1.0), -ABORT_VIOLATION)
    return ev, res


#: s, m: :func:`next_clearance` predicts each free vertex's height this long after the next step's start
#: (falling at its post-impact rate); a landing with ``landing_clearance`` keeps it above
#: ``CLEARANCE_MIN`` (the violation normalised by ``CLEARANCE_SCALE``). A step that crawls over its
#: pivot (the floor link down all along, the next vertex brought to the floor by the shape) lands on
#: three collinear vertices, and the old floor link's far vertex falls back onto the floor at once
CLEARANCE_HORIZON = 0.05
CLEARANCE_MIN = 0.005
CLEARANCE_SCALE = 0.01


def next_clearance(robot_model: RobotModel, start: StepStart) -> float:
    """m: the lowest predicted height over :data:`CLEARANCE_HORIZON` of the vertices of ``start`` that
    are neither its pivot nor its floor link's far end (a vertex falling at its post-impact rate)."""
    cm = robot_model.case_model(start.case)
    q, qd = np.array(start.q, dtype=float), np.array(start.qd, dtype=float)
    dt = 1e-6
    v0, v1 = cm.vertices(q), cm.vertices(q + dt * qd)
    h = v0[1:4, 1]
    vel = (v1[1:4, 1] - h) / dt
    return float(np.min(h + np.minimum(vel, 0.0) * CLEARANCE_HORIZON))


#: s: rates are compared with angles at this scale in :func:`gait_distance` (0.01 rad ~ 0.1 rad/s, the
#: proportion of the deviations the feedback's growth measurement uses)
GAIT_RATE_SCALE = 10.0
#: the landing target's violation is clipped here (a search far from the target still sees its slope)
TARGET_VIOLATION_MAX = 10.0


def gait_distance(a: StepStart, b: StepStart) -> float:
    """How far two step starts are apart: the largest of |q_a - q_b| (rad, angles wrapped) and
    |qd_a - qd_b| / :data:`GAIT_RATE_SCALE` over the five coordinates, plus 1 when their case or their
    kind (lying / released / rolling) differ."""
    dq = max(abs(math.remainder(x - y, 2 * math.pi)) for x, y in zip(a.q, b.q, strict=True))
    dqd = max(abs(x - y) for x, y in zip(a.qd, b.qd, strict=True)) / GAIT_RATE_SCALE
    kind = 0.0 if (a.case, a.resting, a.released) == (b.case, b.resting, b.released) else 1.0
    return float(max(dq, dqd) + kind)


@dataclass(frozen=True)
class LandingTarget:
    """A landing a step must reach: the start ``target`` of the step the gait goes on with, within
    ``tol`` (:func:`gait_distance` units: rad, and rad/s over :data:`GAIT_RATE_SCALE`)."""

    target: StepStart
    tol: float

    def margin(self, start: StepStart | None) -> float:
        """Normalised margin of the step start ``start`` (None: the step did not land): >= 0 within ``tol``."""
        if start is None:
            return -TARGET_VIOLATION_MAX
        return max((self.tol - gait_distance(start, self.target)) / self.tol, -TARGET_VIOLATION_MAX)


def next_cog_cond(robot_model: RobotModel, start: StepStart) -> float:
    """The smallest COG-mode condition number over the COG joints (:data:`COG_JOINTS`) of ``start``'s
    case at ``start``'s state: how well-posed COG mode is where that step begins."""
    from fivebar_ros.control.law import condition_numbers

    cm = robot_model.case_model(start.case)
    terms = cm.terms(np.array(start.q, dtype=float), np.array(start.qd, dtype=float))
    a, b = SHAPE_JOINTS[cm.case.arrangement]
    return float(min(condition_numbers(terms, cm.torque_columns, j - 1, (a - 1, b - 1))[0] for j in COG_JOINTS))


def landing_shape_deviation(q: Sequence[float] | np.ndarray) -> float:
    """Largest |theta_i - pentagon_i| (rad, wrapped) of a shape (model labels)."""
    return float(max(abs(math.remainder(float(q[i]) - PAPER_SHAPE[i], 2 * math.pi)) for i in range(4)))


def next_start(start: StepStart, result: MultiStepResult) -> StepStart | None:
    """The start of the step after ``result``'s landing, exactly as the multi-step runner starts it
    (post-impact state, phi set to 0 after a rest landing, else to the runner's launch angle); None
    if the step did not land."""
    rep = result.steps[0]
    imp = rep.impact
    if imp is None or rep.end != "landed":
        return None
    q, qd = imp.q.copy(), imp.qd.copy()
    resting = imp.mode == "rest"
    q[4] = 0.0 if resting else LAUNCH_PHI
    if resting:
        qd[4] = 0.0
    return StepStart(case=imp.case, q=tuple(float(v) for v in q), qd=tuple(float(v) for v in qd),
                     resting=resting, released=not resting, t=start.t + float(result.segments[0].log.t[-1]))


def start_phi_g_of(model: CaseModel, start: StepStart) -> float:
    """phi_G (rad from the horizontal) of a step's start."""
    return model.terms(np.array(start.q, dtype=float), np.array(start.qd, dtype=float)).phi_g - model.slope


def start_phi_g(model: CaseModel) -> float:
    """phi_G (rad from the horizontal) of the Sec. 4.1 start in this case."""
    return model.terms(PAPER_Q0, PAPER_QD0).phi_g - model.slope


class BudgetSpent(Exception):
    """Raised inside a search's objective once its simulation budget is spent (ends the search)."""
