"""Offline planning of one roll-over (issue 12): the controller settings that carry a case over the top.

The start is Sec. 4.1's (the pentagon, phi 20 deg, phi_dot 68 deg/s); the plan chooses the settings
of :class:`~fivebar_ros.control.law.ControlParams` for one contact case: a kappa schedule over phi_G
(three knots) and its ramp-in time, the switch angle and delay, the shape-mode references and
stiffness of the case's two shape joints, and the COG-mode joint with its PD (gains, reference). Each candidate is judged by a full simulation with
:class:`~fivebar_ros.sim.simulator.RollingSimulator` at the plan's rate. Objective: pass phi_G = 90 deg
and land. Constraints, at every control step until the landing:

- |tau| <= torque limit, on the law's *commanded* (unclamped) torque, so no saturation is needed;
- normal force at the pivot >= :data:`NORMAL_FORCE_MARGIN` (N);
- |F_t| <= mu N (no slip);
- the active mode matrix's condition number <= cond_limit;
- and, for robustness, phi_G crosses 90 deg at no less than :data:`CREST_RATE_MIN`.

Among feasible plans the actuator energy ``int sum_i |tau_i omega_i| dt`` is minimised (docs/planner.md
argues why energy, not peak torque). The search (:func:`plan_case`) is scipy's
``differential_evolution`` (fixed seed) then a Nelder-Mead polish, on a penalty objective: feasible candidates score their energy, infeasible ones
``INFEASIBLE_OFFSET + total violation`` (each constraint's violation normalised, see
:class:`Evaluation`), so any feasible plan beats any infeasible one and among infeasible ones the
search follows the violation down. Where nothing feasible is found, the best candidate and its
margins are the evidence, stored with the region searched.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fivebar_ros.control.law import PAPER_SHAPE, SHAPE_JOINTS, ControlParams, SwitchingController
from fivebar_ros.model.dynamics import CaseModel
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.control.plans import (  # noqa: F401  (the plan format, re-exported)
    DEFAULT_DURATION, DEFAULT_MU, DEFAULT_RATE_HZ, DEFAULT_TORQUE_LIMIT, LIMIT_RTOL, PLANS_FILE,
    PLANS_VERSION, Limits, check_limits, default_plans_path, load_plan, params_for,
    params_from_dict, params_to_dict, read_plans,
)
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, SimLog

#: N, the smallest normal force at the pivot a plan may have (about 3.6 % of the 55.5 N weight): a
#: margin above lift-off for model error in the masses and for the estimator's noise
NORMAL_FORCE_MARGIN = 2.0
#: default bounds on the search: simulations per case and differential-evolution generations
DEFAULT_BUDGET = 600
DEFAULT_MAXITER = 30
#: the share of the budget kept for the local polish (Nelder-Mead) after differential evolution
POLISH_FRACTION = 0.25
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

#: the parameter vector: name, lower bound, upper bound, unit (the region searched)
PARAMETERS: tuple[tuple[str, float, float, str], ...] = (
    ("kappa_0", -1.5, 1.5, "1, kappa at the start's phi_G"),
    ("kappa_1", -1.5, 1.5, "1, kappa halfway to 90 deg"),
    ("kappa_2", -1.5, 1.5, "1, kappa at 90 deg"),
    ("switch_phi_g_deg", 60.0, 120.0, "deg"),
    ("switch_delay", 0.0, 0.3, "s"),
    ("ref_a_deg", -60.0, 60.0, "deg, shape-mode reference of the first shape joint minus the pentagon's"),
    ("ref_b_deg", -60.0, 60.0, "deg, the same for the second shape joint"),
    ("shape_kp", 5.0, 200.0, "1/s^2, shape-mode PD stiffness (kd = 2 sqrt(kp): critically damped)"),
    ("cog_kp", 0.0, 200.0, "1/s^2, COG-mode joint PD stiffness"),
    ("cog_kd", 0.0, 30.0, "1/s, COG-mode joint PD damping"),
    ("cog_ref_deg", -40.0, 40.0, "deg, COG-mode joint reference minus the pentagon's"),
    ("kappa_ramp", 0.0, 0.2, "s, kappa blended in from 1 over this time after the start"),
)
PARAM_NAMES = tuple(p[0] for p in PARAMETERS)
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
    cfg = SimConfig(rate_hz=limits.rate_hz, physics_dt=min(1e-3, 1.0 / limits.rate_hz), duration=limits.duration,
                    mu=limits.mu)
    ctrl = SwitchingController(model, params)
    sim = RollingSimulator(model, ctrl, cfg) if strict else _PlanningSimulator(model, ctrl, cfg, limits)
    return sim.run(q0, qd0)


def evaluate(model: CaseModel, params: ControlParams, limits: Limits, strict: bool = False) -> Evaluation:
    """Simulate and measure; a run that breaks the numerics scores as an infeasible failure."""
    try:
        log = simulate(model, params, limits, strict=strict)
    except (FivebarError, np.linalg.LinAlgError, FloatingPointError) as exc:
        margins = {"goal": -1.0, "crest_rate": -1.0, "torque": -ABORT_VIOLATION, "normal_force": -ABORT_VIOLATION,
                   "friction": -ABORT_VIOLATION, "cond": -1.0}
        return Evaluation(end=f"error: {exc}", t_end=0.0, passed=False, landed=False, max_phi_g=0.0,
                          peak_torque=math.inf, min_normal=-math.inf, friction_used=math.inf, max_cond=math.inf,
                          energy=math.inf, saturated_steps=0, singular_steps=0, margins=margins)
    return evaluate_log(model, log, limits)


def start_phi_g(model: CaseModel) -> float:
    """phi_G (rad from the horizontal) of the Sec. 4.1 start in this case."""
    return model.terms(PAPER_Q0, PAPER_QD0).phi_g - model.slope


def params_from_vector(model: CaseModel, x: Sequence[float] | np.ndarray, cog_joint: int,
                       base: ControlParams | None = None, phi_g0: float | None = None) -> ControlParams:
    """The parameter vector (:data:`PARAMETERS` order, degrees where named) -> :class:`ControlParams`.

    ``phi_g0`` (rad from the horizontal): the start's phi_G, the first knot of the kappa schedule
    (default: the Sec. 4.1 start's in this case).
    """
    v = dict(zip(PARAM_NAMES, (float(a) for a in x), strict=True))
    base = base or ControlParams()
    phi0 = start_phi_g(model) if phi_g0 is None else min(float(phi_g0), math.radians(89.0))
    knots = (phi0, 0.5 * (phi0 + math.pi / 2), math.pi / 2)
    a, b = (j - 1 for j in SHAPE_JOINTS[model.case.arrangement])
    ref = list(PAPER_SHAPE)
    ref[a] += math.radians(v["ref_a_deg"])
    ref[b] += math.radians(v["ref_b_deg"])
    return base.with_(strategy="switching", kappa=v["kappa_2"], kappa_phi_g=knots,
                      kappa_values=(v["kappa_0"], v["kappa_1"], v["kappa_2"]),
                      switch_phi_g=math.radians(v["switch_phi_g_deg"]), switch_delay=v["switch_delay"],
                      theta_ref=tuple(ref), kp=v["shape_kp"], kd=2.0 * math.sqrt(v["shape_kp"]), cog_joint=cog_joint, cog_kp=v["cog_kp"], cog_kd=v["cog_kd"],
                      cog_ref=PAPER_SHAPE[cog_joint - 1] + math.radians(v["cog_ref_deg"]),
                      kappa_ramp=v["kappa_ramp"])


#: the paper's law as a parameter vector (kappa 0.8 everywhere, switch at 90 deg, pentagon references)
PAPER_VECTOR = (0.8, 0.8, 0.8, 90.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0)
#: extra starting points of the search: constant kappas that bracket the paper's, and shape mode alone
SEED_VECTORS = (*((k, k, k, 90.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0) for k in (1.0, 0.6, 0.4, 0.2, 0.0)),
                # shape mode from the start (every case starts above 60 deg): the pentagon held rigid
                (1.0, 1.0, 1.0, 60.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0))


@dataclass
class PlanResult:
    """The planner's answer for one case: the best candidate, whether it is feasible, the evidence."""

    case: str
    limits: Limits
    feasible: bool
    params: ControlParams
    vector: tuple[float, ...]
    cog_joint: int
    evaluation: Evaluation
    strict_evaluation: Evaluation
    evaluations: int
    seconds: float
    history: list[float] = field(default_factory=list)
    warm_started: bool = False

    def entry(self) -> dict[str, Any]:
        """The plans.yaml entry."""
        p = self.params
        out: dict[str, Any] = {
            "feasible": self.feasible,
            "limits": self.limits.as_dict(),
            "normal_force_margin": NORMAL_FORCE_MARGIN,
            "crest_rate_min": CREST_RATE_MIN,
            "objective": "actuator energy, J (int sum |tau_i omega_i| dt)",
            "params": params_to_dict(p),
            "vector": {n: round(float(v), 6) for n, v in zip(PARAM_NAMES, self.vector, strict=True)},
            "result": self.strict_evaluation.as_dict(),
            "search": {"method": "scipy.optimize: differential_evolution, then Nelder-Mead polish", "seed": SEED,
                       "warm_start": self.warm_started,
                       "evaluations": self.evaluations, "seconds": round(self.seconds, 1),
                       "cog_joints": list(COG_JOINTS),
                       "region": {n: [lo, hi] for n, lo, hi, _ in PARAMETERS}},
        }
        if not self.feasible:
            ev = self.evaluation
            out["evidence"] = {"goal_reached": bool(ev.passed and ev.landed),
                               "best_max_phi_g_deg": round(math.degrees(ev.max_phi_g), 3),
                               "best_violation": round(self.evaluation.violation, 5),
                               "best_margins": {k: round(v, 5) for k, v in self.evaluation.margins.items()},
                               "binding": self.evaluation.binding}
        return out


class _Budget(Exception):
    """Raised inside the objective once the simulation budget is spent (ends the search)."""


def plan_case(model: CaseModel, limits: Limits, *, budget: int = DEFAULT_BUDGET, maxiter: int = DEFAULT_MAXITER,
              progress: Callable[[str], None] | None = None,
              warm: tuple[Sequence[float], int] | None = None) -> PlanResult:
    """Search the parameters of :data:`PARAMETERS` (and the COG joint) for the case of ``model``.

    Stage 1 scores the paper's law, a few constant kappas and shape mode alone for every COG joint
    (and ``warm``, a (vector, COG joint) from an earlier plan), and keeps the best joint. Stage 2
    runs differential evolution (seed :data:`SEED`) from a population that contains the stage-1
    vectors, until ``maxiter`` generations or ``1 - POLISH_FRACTION`` of ``budget`` simulations in
    all. Stage 3 polishes the best with Nelder-Mead for the rest of the budget.
    """
    from scipy.optimize import differential_evolution, minimize

    limits = limits.validate()
    say = progress or (lambda _msg: None)
    t0 = time.monotonic()
    count = 0
    best: dict[str, Any] = {"f": math.inf}
    history: list[float] = []
    stop = {"at": budget}

    def score(x: np.ndarray, joint: int) -> float:
        nonlocal count
        if count >= stop["at"]:
            raise _Budget
        count += 1
        ev = evaluate(model, params_from_vector(model, x, joint), limits)
        f = ev.objective()
        if f < best["f"]:
            best.update(f=f, x=np.array(x, dtype=float), joint=joint, ev=ev)
            say(f"  [{count:4d} sims, {time.monotonic() - t0:6.1f} s] best so far: "
                f"{'feasible, energy %.3f J' % ev.energy if ev.feasible else 'infeasible, violation %.4f' % ev.violation}"
                f" (cog joint theta{joint}, {ev.end} at {ev.t_end:.3f} s, binding {ev.binding})")
        return f

    say(f"case {model.case.name}: stage 1, the paper's law and constant kappas for COG joints {COG_JOINTS}")
    bounds = [(lo, hi) for _, lo, hi, _ in PARAMETERS]
    lower, upper = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    try:
        if warm is not None:
            score(np.clip(np.asarray(warm[0], dtype=float), lower, upper), int(warm[1]))
        for joint in COG_JOINTS:
            for vec in (PAPER_VECTOR, *SEED_VECTORS):
                score(np.array(vec), joint)
        joint = int(best["joint"])
        say(f"case {model.case.name}: stage 2, differential evolution over {len(PARAMETERS)} parameters, "
            f"COG joint theta{joint}, up to {maxiter} generations / {budget} simulations in all")
        dim = len(bounds)
        rng = np.random.default_rng(SEED)
        popsize = max(2 * dim, 10)
        init = np.column_stack([lo + rng.random(popsize) * (hi - lo) for lo, hi in bounds])
        # the population starts from every stage-1 vector (the best joint's) plus random members
        seeds = [best["x"], *(np.array(v) for v in (PAPER_VECTOR, *SEED_VECTORS))]
        for i, vec in enumerate(seeds[:popsize]):
            init[i] = np.clip(vec, lower, upper)

        def generation(*_args: Any, **_kw: Any) -> bool:
            history.append(float(best["f"]))
            say(f"  generation {len(history)}: best objective {best['f']:.4f} ({count} sims)")
            return False

        stop["at"] = budget - int(POLISH_FRACTION * budget)
        try:
            differential_evolution(score, bounds, args=(joint,), init=init, maxiter=maxiter, seed=SEED, tol=0.0,
                                   polish=False, updating="immediate", callback=generation, mutation=(0.5, 1.0),
                                   recombination=0.7)
        except _Budget:
            pass
        stop["at"] = budget
        say(f"case {model.case.name}: stage 3, Nelder-Mead from the best, up to {budget - count} simulations")
        # the simplex spans a tenth of each range around the best point
        start = np.array(best["x"])
        simplex = np.vstack([start, start + np.diag(0.1 * (upper - lower) * np.where(start > 0.5 * (lower + upper),
                                                                                       -1.0, 1.0))])
        minimize(score, start, args=(int(best["joint"]),), method="Nelder-Mead", bounds=bounds,
                 options={"initial_simplex": np.clip(simplex, lower, upper), "maxfev": budget, "xatol": 1e-4,
                          "fatol": 1e-6})
    except _Budget:
        pass
    say(f"case {model.case.name}: {count} of {budget} simulations used")
    ev: Evaluation = best["ev"]
    params = params_from_vector(model, best["x"], int(best["joint"]))
    strict = evaluate(model, params, limits, strict=True)
    feasible = ev.feasible and strict.feasible
    seconds = time.monotonic() - t0
    say(f"case {model.case.name}: {'FEASIBLE' if feasible else 'NO PLAN FOUND'} after {count} simulations, "
        f"{seconds:.0f} s: {strict.end} at {strict.t_end:.3f} s, max phi_G {math.degrees(strict.max_phi_g):.2f} deg, "
        f"peak |tau_cmd| {strict.peak_torque:.2f} N m, min N {strict.min_normal:.2f} N, "
        f"friction used {strict.friction_used:.3f}, max cond {strict.max_cond:.1f}, energy {strict.energy:.3f} J"
        + ("" if feasible else f"; goal {'met' if ev.passed and ev.landed else 'not met'}, binding constraint "
                                f"{ev.binding}, violation {ev.violation:.4f}"))
    return PlanResult(case=model.case.name, limits=limits, feasible=feasible, params=params,
                      vector=tuple(float(v) for v in best["x"]), cog_joint=int(best["joint"]), evaluation=ev,
                      strict_evaluation=strict, evaluations=count, seconds=seconds, history=history,
                      warm_started=warm is not None)


# -- the plans file --------------------------------------------------------------------------------
def write_plan(path: str | Path, result: PlanResult) -> None:
    """Put ``result``'s entry into the plans file (other cases' entries are kept)."""
    path = Path(path)
    plans = read_plans(path) if path.is_file() else {}
    plans[result.case] = result.entry()
    doc = {"version": PLANS_VERSION,
           "about": "fivebar-plan output (issue 12): per contact case, the controller settings (SI, rad) "
                    "for one roll-over from the Sec. 4.1 start, the limits they were made for, the result "
                    "of re-simulating them, and where infeasible the evidence. See docs/planner.md.",
           "plans": {k: plans[k] for k in sorted(plans)}}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False, width=110), encoding="utf-8")


def plan_for_sim(args: Any) -> ControlParams:
    """``fivebar-sim --plan``: the stored plan of ``args.case`` for the run's limits (``args.mu``,
    ``args.torque_limit``, ``args.rate``; the plans file ``args.plans_file`` or the default). A plan
    stored as infeasible runs too (it is the planner's best candidate) after a note saying so."""
    path = Path(args.plans_file) if getattr(args, "plans_file", None) else default_plans_path()
    limits = Limits(mu=float(args.mu), torque_limit=float(args.torque_limit), rate_hz=float(args.rate))
    params = load_plan(path, args.case, limits, allow_infeasible=True)
    entry = read_plans(path)[args.case]
    if not entry["feasible"]:
        ev = entry.get("evidence", {})
        print(f"note: {path}: case {args.case} has no feasible plan (binding {ev.get('binding', '?')!r}, best "
              f"violation {ev.get('best_violation', '?')}); running the planner's best candidate")
    print(f"plan of case {args.case} from {path}: kappa schedule {[round(v, 3) for v in params.kappa_values]} at "
          f"phi_G {[round(math.degrees(v), 1) for v in params.kappa_phi_g]} deg, switch at "
          f"{math.degrees(params.switch_phi_g):.1f} deg + {params.switch_delay:.3f} s, COG joint theta{params.cog_joint}")
    return params


def warm_start(path: str | Path, case: str, limits: Limits) -> tuple[tuple[float, ...], int] | None:
    """(vector, COG joint) of the plan stored for ``case`` with the same limits, or None.

    Parameters the stored vector lacks (an older parametrisation) take the paper's value.
    """
    path = Path(path)
    if not path.is_file():
        return None
    entry = read_plans(path).get(case)
    if not isinstance(entry, dict):
        return None
    try:
        check_limits(entry.get("limits"), limits, f"{path}: case {case}")
    except ConfigError:
        return None
    stored = entry.get("vector")
    joint = entry.get("params", {}).get("cog_joint") if isinstance(entry.get("params"), dict) else None
    if not isinstance(stored, dict) or joint not in COG_JOINTS:
        return None
    try:
        vec = tuple(float(stored.get(n, d)) for n, d in zip(PARAM_NAMES, PAPER_VECTOR, strict=True))
    except (TypeError, ValueError):
        return None
    return vec, int(joint)
