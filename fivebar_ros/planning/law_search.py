"""The law search: the settings of the switching law that carry one case (or one step) over the top.

:func:`plan_case` searches the parameter vector (:data:`PARAMETERS`, and the COG-mode joint) with
scipy's ``differential_evolution`` (fixed seed) and a Nelder-Mead polish, on the penalty objective of
:meth:`~fivebar_ros.planning.evaluation.Evaluation.objective`; :class:`PlanResult` is its answer and
the plans file's entry.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fivebar_ros.control.law import PAPER_SHAPE, SHAPE_JOINTS, ControlParams
from fivebar_ros.control.plans import Limits, StepStart, params_to_dict
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.planning.evaluation import (COG_JOINTS, CREST_RATE_MIN, NORMAL_FORCE_MARGIN, SEED, BudgetSpent,
                                             Evaluation, evaluate, evaluate_step, start_phi_g, start_phi_g_of)

if TYPE_CHECKING:
    from fivebar_ros.planning.ensemble import EnsembleJudge

#: default bounds on the search: simulations per case and differential-evolution generations
DEFAULT_BUDGET = 600
DEFAULT_MAXITER = 30
#: the share of the budget kept for the local polish (Nelder-Mead) after differential evolution
POLISH_FRACTION = 0.25
#: the parameter vector: name, lower bound, upper bound, unit (the region searched)
PARAMETERS: tuple[tuple[str, float, float, str], ...] = (
    ("kappa_0", -1.5, 1.5, "1, kappa at the start's phi_G"),
    ("kappa_1", -1.5, 1.5, "1, kappa halfway to 90 deg"),
    ("kappa_2", -1.5, 1.5, "1, kappa at 90 deg"),
    ("switch_phi_g_deg", 30.0, 120.0, "deg, below the start's phi_G: shape mode from the start"),
    ("switch_delay", 0.0, 0.3, "s"),
    ("ref_a_deg", -60.0, 60.0, "deg, shape-mode reference of the first shape joint minus the pentagon's"),
    ("ref_b_deg", -60.0, 60.0, "deg, the same for the second shape joint"),
    ("shape_kp", 5.0, 200.0, "1/s^2, shape-mode PD stiffness"),
    ("cog_kp", 0.0, 200.0, "1/s^2, COG-mode joint PD stiffness"),
    ("cog_kd", 0.0, 30.0, "1/s, COG-mode joint PD damping"),
    ("cog_ref_deg", -40.0, 40.0, "deg, COG-mode joint reference minus the pentagon's"),
    ("kappa_ramp", 0.0, 0.2, "s, kappa blended in from 1 over this time after the start"),
    ("shape_damping", 0.0, 3.0, "1, shape-mode kd / (2 sqrt(kp)): 1 critically damped (older plans lack it: 1)"),
)
PARAM_NAMES = tuple(p[0] for p in PARAMETERS)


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
                      theta_ref=tuple(ref), kp=v["shape_kp"],
                      kd=2.0 * v["shape_damping"] * math.sqrt(v["shape_kp"]), cog_joint=cog_joint, cog_kp=v["cog_kp"], cog_kd=v["cog_kd"],
                      cog_ref=PAPER_SHAPE[cog_joint - 1] + math.radians(v["cog_ref_deg"]),
                      kappa_ramp=v["kappa_ramp"])


#: shape mode from the start (the switch angle below any start's phi_G), the pentagon's references
SHAPE_ONLY_VECTOR = (1.0, 1.0, 1.0, 30.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 1.0)
#: the parameters that matter when shape mode runs from the start (stage 1b searches only these)
SHAPE_ONLY_PARAMETERS = ("ref_a_deg", "ref_b_deg", "shape_kp", "shape_damping")
#: the share of the budget for stage 1b (shape mode from the start, :data:`SHAPE_ONLY_PARAMETERS`)
SHAPE_ONLY_FRACTION = 0.25
#: the paper's law as a parameter vector (kappa 0.8 everywhere, switch at 90 deg, pentagon references)
PAPER_VECTOR = (0.8, 0.8, 0.8, 90.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 1.0)
#: extra starting points of the search: constant kappas that bracket the paper's, and shape mode alone
SEED_VECTORS = (*((k, k, k, 90.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 1.0) for k in (1.0, 0.6, 0.4, 0.2, 0.0)),
                # shape mode from the start (every Sec. 4.1 start is above 70 deg, a robot lying on a
                # link after a rest landing above 50 deg): the pentagon held rigid
                SHAPE_ONLY_VECTOR)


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
    start: StepStart | None = None
    step: int | None = None
    #: the torque-profile search that made this plan (:func:`profile_lift`'s summary), when the law
    #: family had none and a profile is the plan (its params carry ``profile_t``/``profile_torque``)
    profile_search: dict[str, Any] | None = None
    #: the ensemble the plan was judged on (:class:`~fivebar_ros.planning.ensemble.EnsembleSpec` as a
    #: dict, with the strict run's figures over it), when it was made for many robots
    ensemble: dict[str, Any] | None = None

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
        if self.profile_search is not None:  # the plan is a torque profile: its search, not the family's
            out.pop("vector")
            out["search"] = dict(self.profile_search)
        if self.ensemble is not None:
            out["ensemble"] = dict(self.ensemble)
        if self.start is not None:
            out = {"step": self.step, "case": self.case, "start": self.start.as_dict(), **out}
        if not self.feasible:
            ev = self.evaluation
            out["evidence"] = {"goal_reached": bool(ev.passed and ev.landed),
                               "best_max_phi_g_deg": round(math.degrees(ev.max_phi_g), 3),
                               "best_violation": round(self.evaluation.violation, 5),
                               "best_margins": {k: round(v, 5) for k, v in self.evaluation.margins.items()},
                               "binding": self.evaluation.binding}
        return out


def _shape_only_stage(score: Callable[[np.ndarray, int], float], joint: int, lower: np.ndarray, upper: np.ndarray,
                      budget: int, count: int, label: str, say: Callable[[str], None],
                      seeds: Sequence[np.ndarray] = ()) -> np.ndarray | None:
    """Stage 1b: differential evolution over :data:`SHAPE_ONLY_PARAMETERS` alone, shape mode from the
    start (the rest of the vector :data:`SHAPE_ONLY_VECTOR`'s). A robot lying on its floor link after a
    ``rest`` landing may have no well-conditioned COG mode there (case B: cond >= 217 for every COG
    joint at the lying pentagon), so its plan must start, and stay, in shape mode: four parameters,
    which the 13-dimensional search of stage 2 finds only by chance. Runs for
    :data:`SHAPE_ONLY_FRACTION` of ``budget``; ``seeds`` (full vectors, e.g. warm starts in shape mode
    from the start) join the initial population. Returns the best full vector it scored (None if none)."""
    from scipy.optimize import differential_evolution

    n = int(SHAPE_ONLY_FRACTION * budget)
    if n < 8:
        return None
    idx = [PARAM_NAMES.index(name) for name in SHAPE_ONLY_PARAMETERS]
    base = np.array(SHAPE_ONLY_VECTOR, dtype=float)
    found: dict[str, Any] = {"f": math.inf, "x": None}

    def full(y: np.ndarray) -> np.ndarray:
        x = base.copy()
        x[idx] = y
        return x

    def sub_score(y: np.ndarray) -> float:
        if sub_count["n"] >= n:
            raise BudgetSpent
        sub_count["n"] += 1
        x = full(y)
        f = score(x, joint)
        if f < found["f"]:
            found.update(f=f, x=x)
        return f

    sub_count = {"n": 0}
    say(f"{label}: stage 1b, shape mode from the start: differential evolution over {SHAPE_ONLY_PARAMETERS}, "
        f"{n} simulations")
    bounds = [(float(lower[i]), float(upper[i])) for i in idx]
    rng = np.random.default_rng(SEED + 1)
    pop = 16
    init = np.column_stack([lo + rng.random(pop) * (hi - lo) for lo, hi in bounds])
    for i, vec in enumerate([base, *seeds][:pop]):
        init[i] = np.clip(np.asarray(vec)[idx], [b[0] for b in bounds], [b[1] for b in bounds])
    try:
        differential_evolution(sub_score, bounds, init=init, maxiter=1000, seed=SEED + 1, tol=0.0, polish=False,
                               updating="immediate", mutation=(0.5, 1.0), recombination=0.7)
    except BudgetSpent:
        pass
    return None if found["x"] is None else np.asarray(found["x"])


class _LawSearch:
    """One :func:`plan_case` search: how a candidate is judged (from the Sec. 4.1 start or a step's
    start, with the step's landing constraints), the simulations counted against the budget, and the
    best candidate so far with its objective's history (one entry per generation of stage 2)."""

    def __init__(self, model: CaseModel, limits: Limits, budget: int, progress: Callable[[str], None] | None,
                 start: StepStart | None, robot_model: RobotModel | None, step: int | None,
                 landing: tuple[float | None, float | None, float | None],
                 ensemble: EnsembleJudge | None = None) -> None:
        self.model, self.limits, self.budget = model, limits, budget
        self.ensemble = ensemble
        self.start, self.robot_model = start, robot_model
        self.landing_shape_tol, self.landing_cond_limit, self.landing_energy_min = landing
        #: further landing constraints of evaluate_step (a gait's ``landing_target``, ``landing_clearance``)
        self.landing_extra: dict[str, Any] = {}
        self.phi0 = None if start is None else start_phi_g_of(model, start)
        self.label = model.case.name if step is None else f"step {step} ({model.case.name})"
        self.say = progress or (lambda _msg: None)
        self.t0 = time.monotonic()
        self.count = 0
        self.best: dict[str, Any] = {"f": math.inf}
        self.history: list[float] = []
        #: the simulation count at which the objective raises BudgetSpent (stage 2 stops short of it)
        self.stop_at = budget

    @property
    def start_deg(self) -> float:
        """deg: phi_G of the start searched from (a switch angle below it is shape mode from the start)."""
        return math.degrees(self.phi0 if self.phi0 is not None else start_phi_g(self.model))

    def judge(self, params: ControlParams, strict: bool) -> Evaluation:
        if self.ensemble is not None:
            return self.ensemble(params, self.limits, strict)
        if self.start is None:
            return evaluate(self.model, params, self.limits, strict=strict)
        assert self.robot_model is not None
        return evaluate_step(self.robot_model, self.start, params, self.limits, strict=strict,
                             landing_shape_tol=self.landing_shape_tol, landing_cond_limit=self.landing_cond_limit,
                             landing_energy_min=self.landing_energy_min, **self.landing_extra)[0]

    def score(self, x: np.ndarray, joint: int) -> float:
        """The objective of vector ``x`` with COG joint ``joint`` (counted; the best is kept and said)."""
        if self.count >= self.stop_at:
            raise BudgetSpent
        self.count += 1
        ev = self.judge(params_from_vector(self.model, x, joint, phi_g0=self.phi0), False)
        f = ev.objective()
        if f < self.best["f"]:
            self.best.update(f=f, x=np.array(x, dtype=float), joint=joint, ev=ev)
            self.say(f"  [{self.count:4d} sims, {time.monotonic() - self.t0:6.1f} s] best so far: "
                     f"{'feasible, energy %.3f J' % ev.energy if ev.feasible else 'infeasible, violation %.4f' % ev.violation}"
                     f" (cog joint theta{joint}, {ev.end} at {ev.t_end:.3f} s, binding {ev.binding})")
        return f

    def stage1(self, warms: Sequence[tuple[Sequence[float], int]], lower: np.ndarray, upper: np.ndarray) -> None:
        """The warm starts, then the paper's law and the seed vectors for every COG joint."""
        for vec, jnt in warms:
            self.score(np.clip(np.asarray(vec, dtype=float), lower, upper), int(jnt))
        for joint in COG_JOINTS:
            for vec in (PAPER_VECTOR, *SEED_VECTORS):
                self.score(np.array(vec), joint)

    def stage2(self, bounds: list[tuple[float, float]], lower: np.ndarray, upper: np.ndarray,
               shape_best: np.ndarray | None, maxiter: int) -> None:
        """Differential evolution over every parameter with the best joint so far, from a population that
        holds the stage-1 vectors, up to ``1 - POLISH_FRACTION`` of the budget."""
        from scipy.optimize import differential_evolution

        joint = int(self.best["joint"])
        self.say(f"{self.label}: stage 2, differential evolution over {len(PARAMETERS)} parameters, "
                 f"COG joint theta{joint}, up to {maxiter} generations / {self.budget} simulations in all")
        dim = len(bounds)
        rng = np.random.default_rng(SEED)
        popsize = max(2 * dim, 10)
        init = np.column_stack([lo + rng.random(popsize) * (hi - lo) for lo, hi in bounds])
        # the population starts from every stage-1 vector (the best joint's) plus random members
        seeds = [self.best["x"], *([shape_best] if shape_best is not None else []),
                 *(np.array(v) for v in (PAPER_VECTOR, *SEED_VECTORS))]
        for i, vec in enumerate(seeds[:popsize]):
            init[i] = np.clip(vec, lower, upper)

        def generation(*_args: Any, **_kw: Any) -> bool:
            self.history.append(float(self.best["f"]))
            self.say(f"  generation {len(self.history)}: best objective {self.best['f']:.4f} ({self.count} sims)")
            return False

        self.stop_at = self.budget - int(POLISH_FRACTION * self.budget)
        try:
            differential_evolution(self.score, bounds, args=(joint,), init=init, maxiter=maxiter, seed=SEED, tol=0.0,
                                   polish=False, updating="immediate", callback=generation, mutation=(0.5, 1.0),
                                   recombination=0.7)
        except BudgetSpent:
            pass
        self.stop_at = self.budget

    def stage3(self, bounds: list[tuple[float, float]], lower: np.ndarray, upper: np.ndarray) -> None:
        """Nelder-Mead from the best for the rest of the budget."""
        from scipy.optimize import minimize

        x0 = np.array(self.best["x"])
        # a best plan in shape mode from the start depends on the shape parameters alone: polish those
        # (in all 13 the simplex would spend its moves on parameters that change nothing)
        sub = ([PARAM_NAMES.index(n) for n in SHAPE_ONLY_PARAMETERS]
               if x0[PARAM_NAMES.index("switch_phi_g_deg")] < self.start_deg else list(range(len(x0))))
        self.say(f"{self.label}: stage 3, Nelder-Mead from the best over {len(sub)} parameters, up to "
                 f"{self.budget - self.count} simulations")
        lo_s, hi_s, y0 = lower[sub], upper[sub], x0[sub]
        # the simplex spans a tenth of each range around the best point
        simplex = np.vstack([y0, y0 + np.diag(0.1 * (hi_s - lo_s) * np.where(y0 > 0.5 * (lo_s + hi_s), -1.0, 1.0))])

        def polish(y: np.ndarray, joint: int) -> float:
            x = x0.copy()
            x[sub] = y
            return self.score(x, joint)

        minimize(polish, y0, args=(int(self.best["joint"]),), method="Nelder-Mead",
                 bounds=[bounds[i] for i in sub],
                 options={"initial_simplex": np.clip(simplex, lo_s, hi_s), "maxfev": self.budget, "xatol": 1e-4,
                          "fatol": 1e-6})

    def result(self, warm_started: bool, step: int | None) -> PlanResult:
        """The best candidate re-simulated strictly, as ``fivebar-sim`` runs it: the plan, said in one line."""
        self.say(f"{self.label}: {self.count} of {self.budget} simulations used")
        ev: Evaluation = self.best["ev"]
        params = params_from_vector(self.model, self.best["x"], int(self.best["joint"]), phi_g0=self.phi0)
        strict = self.judge(params, True)
        feasible = ev.feasible and strict.feasible
        ensemble = None
        if self.ensemble is not None:
            ensemble = {**self.ensemble.spec.as_dict(), "result": strict.as_dict()}
            strict = evaluate(self.model, params, self.limits, strict=True)  # the nominal run, as fivebar-sim's
        seconds = time.monotonic() - self.t0
        self.say(f"{self.label}: {'FEASIBLE' if feasible else 'NO PLAN FOUND'} after {self.count} simulations, "
                 f"{seconds:.0f} s: {strict.end} at {strict.t_end:.3f} s, max phi_G "
                 f"{math.degrees(strict.max_phi_g):.2f} deg, peak |tau_cmd| {strict.peak_torque:.2f} N m, min N "
                 f"{strict.min_normal:.2f} N, friction used {strict.friction_used:.3f}, max cond "
                 f"{strict.max_cond:.1f}, energy {strict.energy:.3f} J"
                 + ("" if feasible else f"; goal {'met' if ev.passed and ev.landed else 'not met'}, binding "
                                         f"constraint {ev.binding}, violation {ev.violation:.4f}"))
        return PlanResult(case=self.model.case.name, limits=self.limits, feasible=feasible, params=params,
                          vector=tuple(float(v) for v in self.best["x"]), cog_joint=int(self.best["joint"]),
                          evaluation=ev, strict_evaluation=strict, evaluations=self.count, seconds=seconds,
                          history=self.history, warm_started=warm_started, start=self.start, step=step,
                          ensemble=ensemble)


def _warm_list(warm: tuple[Sequence[float], int] | Sequence[tuple[Sequence[float], int]] | None
               ) -> list[tuple[Sequence[float], int]]:
    """``plan_case``'s ``warm``: one (vector, COG joint) or a list of them -> a list."""
    if warm is None:
        return []
    if len(warm) == 2 and isinstance(warm[1], (int, np.integer)):
        return [warm]  # type: ignore[list-item]
    return list(warm)  # type: ignore[arg-type]


def plan_case(model: CaseModel, limits: Limits, *, budget: int = DEFAULT_BUDGET, maxiter: int = DEFAULT_MAXITER,
              progress: Callable[[str], None] | None = None,
              warm: tuple[Sequence[float], int] | Sequence[tuple[Sequence[float], int]] | None = None,
              start: StepStart | None = None, robot_model: RobotModel | None = None,
              step: int | None = None, landing_shape_tol: float | None = None,
              landing_cond_limit: float | None = None, landing_energy_min: float | None = None,
              ensemble: EnsembleJudge | None = None,
              landing_extra: Mapping[str, Any] | None = None) -> PlanResult:
    """Search the parameters of :data:`PARAMETERS` (and the COG joint) for the case of ``model``.

    Stage 1 scores the paper's law, a few constant kappas and shape mode alone for every COG joint
    (and ``warm``, a (vector, COG joint) from an earlier plan), and keeps the best joint. Stage 1b
    (:func:`_shape_only_stage`) searches shape mode from the start alone. Stage 2 runs differential
    evolution (seed :data:`SEED`) from a population that contains the stage-1 vectors, until
    ``maxiter`` generations or ``1 - POLISH_FRACTION`` of ``budget`` simulations in all. Stage 3
    polishes the best with Nelder-Mead for the rest of the budget.

    ``start`` (with ``robot_model``): plan step ``step`` of a sequence from that state instead of the
    Sec. 4.1 start (:func:`~fivebar_ros.planning.evaluation.evaluate_step`: its rest phase, its roll
    and its landing impact; the kappa schedule's first knot at the start's phi_G);
    ``landing_shape_tol`` (rad), ``landing_cond_limit``, ``landing_energy_min`` (J): the landing
    constraints of a step with a step after it (``evaluate_step``); ``landing_extra``: more of
    ``evaluate_step``'s landing constraints by name (a gait's ``landing_target``, ``landing_clearance``).
    ``warm``: one (vector, COG joint) or a list of them. ``ensemble``: judge every candidate on its
    plants instead of the nominal one (:mod:`fivebar_ros.planning.ensemble`; single steps from the
    Sec. 4.1 start only).
    """
    limits = limits.validate()
    if start is not None and robot_model is None:
        raise ConfigError("plan_case(start=...) needs the robot_model to roll the step")
    if start is not None and start.case != model.case.name:
        raise ConfigError(f"plan_case: start.case={start.case!r} is not the model's case {model.case.name!r}")
    if ensemble is not None and (start is not None or ensemble.case != model.case.name):
        raise ConfigError(f"plan_case(ensemble=...): an ensemble of case {ensemble.case!r} plans one step of that "
                          f"case from the Sec. 4.1 start (case {model.case.name!r}, start {start!r})")
    warms = _warm_list(warm)
    search = _LawSearch(model, limits, budget, progress, start, robot_model, step,
                        (landing_shape_tol, landing_cond_limit, landing_energy_min), ensemble)
    search.landing_extra = dict(landing_extra or {})
    phi0 = search.phi0
    search.say(f"{search.label}: stage 1, the paper's law and constant kappas for COG joints {COG_JOINTS}"
               + (f", from t {start.t:.3f} s, phi_G {math.degrees(phi0 or 0.0):.2f} deg"
                  f"{' lying on the floor link' if start.resting else ' after a release landing' if start.released else ''}"
                  if start is not None else ""))
    bounds = [(lo, hi) for _, lo, hi, _ in PARAMETERS]
    lower, upper = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    try:
        search.stage1(warms, lower, upper)
        shape_seeds = [np.asarray(v, dtype=float) for v, _j in warms
                       if float(v[PARAM_NAMES.index("switch_phi_g_deg")]) < search.start_deg]
        shape_best = _shape_only_stage(search.score, int(search.best["joint"]), lower, upper, budget, search.count,
                                       search.label, search.say, shape_seeds)
        search.stage2(bounds, lower, upper, shape_best, maxiter)
        search.stage3(bounds, lower, upper)
    except BudgetSpent:
        pass
    return search.result(bool(warms), step)
