"""Torque-profile searches: what any controller could do from a step's start, within the torque limit.

Where the law family has no plan for a step, open-loop torque profiles
(:class:`~fivebar_ros.planning.evaluation.TorqueProfile`) bound what any controller could do:
:func:`profile_lift` searches them by differential evolution, :func:`profile_cma` refines the best by
CMA-ES. Each is scored exactly as a plan's step (:func:`~fivebar_ros.planning.evaluation.evaluate_step`);
a feasible profile becomes the step's plan (:mod:`fivebar_ros.planning.sequences`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fivebar_ros.control.plans import Limits, StepStart
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.planning.evaluation import (PROFILE_LAW, SEED, BudgetSpent, Evaluation, TorqueProfile,
                                             evaluate_step)

#: knots of the torque profile searched by :func:`profile_lift` and the time they span (s): a knot
#: every 67 ms over the first 0.6 s (the rest phase ends ``fell_back`` after multistep.REST_TIMEOUT,
#: 0.5 s, so a lift from lying must start within it)
PROFILE_KNOTS = 10
PROFILE_HORIZON = 0.6
#: the profile's torques are searched within this fraction of the torque limit (a margin for the
#: interpolation: the profile never reaches the limit itself)
PROFILE_TORQUE_FRACTION = 0.99
#: default budget (simulations) of :func:`profile_lift`
PROFILE_BUDGET = 1500


@dataclass
class ProfileLift:
    """The best open-loop torque profile :func:`profile_lift` found from one step's start.

    ``evaluation`` is that profile's run, measured exactly as a plan's step (:func:`evaluate_step`,
    the search's variant that measures through slips); ``profile`` the torques; ``evaluations`` and
    ``seconds`` the search's size. Where even this is infeasible, the law family is not what stops the
    step: no controller whose torques this profile family can approximate gets over within the limits.
    """

    case: str
    limits: Limits
    profile: TorqueProfile
    evaluation: Evaluation
    evaluations: int
    seconds: float
    #: "de": :func:`profile_lift`; "cma": :func:`profile_cma`
    method: str = "de"

    @property
    def feasible(self) -> bool:
        """The best profile passed 90 deg, landed and kept every constraint."""
        return self.evaluation.feasible

    def as_dict(self) -> dict[str, Any]:
        """Plain YAML types (the evidence entry)."""
        ev = self.evaluation
        method = ({"method": "CMA-ES (planner.profile_cma) over an open-loop torque profile", "seed": CMA_SEED,
                   "sigma": CMA_SIGMA, "mu_margin": CMA_MU_MARGIN} if self.method == "cma" else
                  {"method": "scipy.optimize.differential_evolution over an open-loop torque profile", "seed": SEED})
        bound = round(PROFILE_TORQUE_FRACTION * self.limits.torque_limit, 4)
        return {**method, "region": {"torque_per_knot_n_m": [-bound, bound], "knots": len(self.profile.knots),
                                     "span_s": round(self.profile.knots[-1] - self.profile.knots[0], 4)},
                "knots_s": [round(k, 4) for k in self.profile.knots],
                "torque_bound": round(PROFILE_TORQUE_FRACTION * self.limits.torque_limit, 4),
                "after_profile": "shape mode toward the pentagon (kp 100, kd 20)",
                "evaluations": self.evaluations, "seconds": round(self.seconds, 1), "feasible": self.feasible,
                "best_max_phi_g_deg": round(math.degrees(ev.max_phi_g), 3), "best_end": ev.end,
                "best_violation": round(ev.violation, 5), "binding": ev.binding,
                "best_margins": {k: round(v, 5) for k, v in ev.margins.items()},
                "best_profile": [[round(float(a), 4), round(float(b), 4)] for a, b in self.profile.values]}


def profile_lift(robot_model: RobotModel, start: StepStart, limits: Limits, *, budget: int = PROFILE_BUDGET,
                 knots: int = PROFILE_KNOTS, horizon: float = PROFILE_HORIZON,
                 progress: Callable[[str], None] | None = None, warm: TorqueProfile | None = None,
                 landing: Mapping[str, Any] | None = None) -> ProfileLift:
    """Search open-loop torque profiles (:class:`TorqueProfile`, ``knots`` knots over ``horizon`` s,
    each torque within :data:`PROFILE_TORQUE_FRACTION` of the limit) for step ``start`` of a sequence:
    differential evolution (seed :data:`SEED`, ``budget`` simulations) on the plan's own objective
    (:meth:`Evaluation.objective` of :func:`evaluate_step`: rest phase, roll, landing impact, every
    constraint of a plan). A bound beyond the law family: it asks whether any torques within the
    limit, not only the law's settings, carry the step over the top. ``warm``: an earlier best profile
    (resampled at these knots) joins the initial population, with six perturbations of it. ``landing``:
    the landing constraints of :func:`evaluate_step` (``landing_shape_tol``, ``landing_cond_limit``,
    ``landing_energy_min``, ``landing_target``) for a step with a step after it. Returns the best profile.
    """
    from scipy.optimize import differential_evolution

    limits = limits.validate()
    if knots < 2 or not (math.isfinite(horizon) and horizon > 0) or budget < 1:
        raise ConfigError(f"profile_lift: knots={knots!r} (>= 2), horizon={horizon!r} s (> 0), budget={budget!r} (>= 1)")
    say = progress or (lambda _msg: None)
    times = tuple(float(v) for v in np.linspace(0.0, horizon, knots))
    bound = PROFILE_TORQUE_FRACTION * limits.torque_limit
    label = f"{start.case} from t {start.t:.3f} s"
    t0 = time.monotonic()
    count = 0
    best: dict[str, Any] = {"f": math.inf}

    def to_profile(x: np.ndarray) -> TorqueProfile:
        v = np.asarray(x, dtype=float).reshape(knots, 2)
        return TorqueProfile(knots=times, values=tuple((float(a), float(b)) for a, b in v))

    def score(x: np.ndarray) -> float:
        nonlocal count
        if count >= budget:
            raise BudgetSpent
        count += 1
        prof = to_profile(x)
        ev, _res = evaluate_step(robot_model, start, PROFILE_LAW, limits, strict=False, profile=prof, **(landing or {}))
        f = ev.objective()
        if f < best["f"]:
            best.update(f=f, profile=prof, ev=ev)
            say(f"  [{count:4d} sims, {time.monotonic() - t0:6.1f} s] torque profile: "
                f"{'feasible, energy %.3f J' % ev.energy if ev.feasible else 'infeasible, violation %.4f' % ev.violation}"
                f", max phi_G {math.degrees(ev.max_phi_g):.2f} deg ({ev.end} at {ev.t_end:.3f} s, binding {ev.binding})")
        return f

    say(f"{label}: open-loop torque profiles, {knots} knots over {horizon:g} s, |tau| <= {bound:.3g} N m, "
        f"{budget} simulations")
    rng = np.random.default_rng(SEED)
    pop = 24
    init = rng.uniform(-bound, bound, (pop, 2 * knots))
    init[0] = 0.0  # no torque: what the landing alone does
    if warm is not None:
        # resampled at this search's knots (a coarser earlier profile refines into a finer one)
        w = np.clip(np.array([warm.at(t) for t in times]).reshape(-1), -bound, bound)
        init[1] = w
        for i in range(2, 8):
            init[i] = np.clip(w + rng.normal(0.0, 0.05 * bound, w.shape), -bound, bound)
    try:
        differential_evolution(score, [(-bound, bound)] * (2 * knots), init=init, maxiter=100000, seed=SEED, tol=0.0,
                               polish=False, updating="immediate", mutation=(0.5, 1.0), recombination=0.7)
    except BudgetSpent:
        pass
    out = ProfileLift(case=start.case, limits=limits, profile=best["profile"], evaluation=best["ev"],
                      evaluations=count, seconds=time.monotonic() - t0)
    ev = out.evaluation
    say(f"{label}: torque profiles: {'FEASIBLE' if out.feasible else 'none feasible'} after {count} simulations, "
        f"{out.seconds:.0f} s: best max phi_G {math.degrees(ev.max_phi_g):.2f} deg, {ev.end} at {ev.t_end:.3f} s, "
        f"peak {ev.peak_torque:.2f} N m, friction used {ev.friction_used:.3f}, violation {ev.violation:.4f}, "
        f"binding {ev.binding}")
    return out


#: CMA-ES refinement of a torque profile (:func:`profile_cma`): initial step size (N m), seed, and the
#: friction coefficient margin the search works with (it searches at mu - this, so that what it finds
#: keeps some slack at mu; each candidate that passes there is checked at the true limits)
CMA_SIGMA = 0.3
CMA_SEED = 1
CMA_MU_MARGIN = 0.05
#: a candidate within this violation at the search's limits is checked at the true ones
CMA_CHECK_VIOLATION = 0.05


def _cma_lambda(n: int) -> int:
    """CMA-ES population size for ``n`` dimensions (Hansen's default plus four)."""
    return 4 + int(3 * math.log(n)) + 4


class _CmaObjective:
    """:func:`profile_cma`'s objective: the summed violation of :func:`evaluate_step` at the search's
    limits (``mu - mu_margin``), torques clipped to ``bound`` with the excess penalised. A candidate
    feasible there (or passing, landing and within :data:`CMA_CHECK_VIOLATION`) is checked at the true
    limits, measured through slips and strictly; the first feasible in both is ``found`` (score -1)."""

    def __init__(self, robot_model: RobotModel, start: StepStart, limits: Limits, search: Limits,
                 knots: tuple[float, ...], bound: float, say: Callable[[str], None],
                 landing: Mapping[str, Any] | None = None) -> None:
        self.robot_model, self.start, self.limits, self.search = robot_model, start, limits, search
        self.landing: dict[str, Any] = dict(landing or {})
        self.knots, self.bound, self.say = knots, bound, say
        self.t0 = time.monotonic()
        self.count = 0
        self.best: dict[str, Any] = {"f": math.inf}
        self.found: dict[str, Any] = {}

    def profile(self, x: np.ndarray) -> TorqueProfile:
        return TorqueProfile(knots=self.knots,
                             values=tuple((float(a), float(b)) for a, b in x.reshape(len(self.knots), 2)))

    def __call__(self, x: np.ndarray) -> float:
        self.count += 1
        count, t0 = self.count, self.t0
        xc = np.clip(x, -self.bound, self.bound)
        prof = self.profile(xc)
        ev, _res = evaluate_step(self.robot_model, self.start, PROFILE_LAW, self.search, strict=False, profile=prof,
                                 **self.landing)
        f = ev.violation + float(np.sum((x - xc) ** 2))
        if f < self.best["f"]:
            self.best.update(f=f, profile=prof)
            self.say(f"  [{count:4d} sims, {time.monotonic() - t0:6.1f} s] CMA-ES at mu {self.search.mu:g}: violation "
                     f"{ev.violation:.4f}, max phi_G {math.degrees(ev.max_phi_g):.2f} deg ({ev.end} at "
                     f"{ev.t_end:.3f} s, binding {ev.binding})")
        if ev.violation <= 0.0 or (ev.passed and ev.landed and ev.violation < CMA_CHECK_VIOLATION):
            true, _ = evaluate_step(self.robot_model, self.start, PROFILE_LAW, self.limits, strict=False, profile=prof,
                                    **self.landing)
            strict, _ = evaluate_step(self.robot_model, self.start, PROFILE_LAW, self.limits, strict=True, profile=prof,
                                      **self.landing)
            self.say(f"  [{count:4d} sims] checked at mu {self.limits.mu:g}: measured through {true.violation:.5f}, "
                     f"strict {strict.violation:.5f} ({strict.end}, max phi_G {math.degrees(strict.max_phi_g):.2f} deg)")
            if true.feasible and strict.feasible:
                self.found.update(profile=prof, ev=true)
                return -1.0
        return f


def _cma_es(objective: _CmaObjective, x0: np.ndarray, sigma: float, seed: int, budget: int) -> None:
    """Hansen's (mu/mu_w, lambda)-CMA-ES with rank-one and rank-mu updates and cumulative step-size
    adaptation, from ``x0`` with step size ``sigma``, until ``objective`` has run ``budget``
    simulations or found a profile feasible at the true limits."""
    n = x0.size
    rng = np.random.default_rng(seed)
    lam = _cma_lambda(n)
    mu = lam // 2
    wts = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    wts /= wts.sum()
    mueff = 1.0 / float(np.sum(wts ** 2))
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    m, sig = x0.copy(), float(sigma)
    pc, ps, C = np.zeros(n), np.zeros(n), np.eye(n)
    if not objective(m) >= 0.0:  # found at the start point (or not a number): nothing to refine
        return
    while objective.count < budget and not objective.found:
        d2, basis = np.linalg.eigh(C)
        d = np.sqrt(np.maximum(d2, 1e-20))
        y = rng.standard_normal((lam, n)) * d @ basis.T
        scores = np.array([objective(x) for x in m + sig * y])
        if objective.found:
            break
        idx = np.argsort(scores)[:mu]
        yw = wts @ y[idx]
        m = m + sig * yw
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * (basis @ np.diag(1 / d) @ basis.T) @ yw
        hs = (np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * objective.count / lam)) / chi_n) < 1.4 + 2 / (n + 1)
        pc = (1 - cc) * pc + hs * math.sqrt(cc * (2 - cc) * mueff) * yw
        C = ((1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (1 - hs) * cc * (2 - cc) * C)
             + cmu * (y[idx].T * wts) @ y[idx])
        sig = min(sig * math.exp((cs / damps) * (np.linalg.norm(ps) / chi_n - 1)), 3.0)


def profile_cma(robot_model: RobotModel, start: StepStart, limits: Limits, warm: TorqueProfile, *,
                budget: int = PROFILE_BUDGET, sigma: float = CMA_SIGMA, seed: int = CMA_SEED,
                mu_margin: float = CMA_MU_MARGIN, progress: Callable[[str], None] | None = None,
                landing: Mapping[str, Any] | None = None) -> ProfileLift:
    """Refine the torque profile ``warm`` (its knots kept) by CMA-ES (:func:`_cma_es`, a plain numpy
    implementation) on the summed violation of :func:`evaluate_step` at the limits with ``mu -
    mu_margin`` (torques clipped to :data:`PROFILE_TORQUE_FRACTION` of the limit, the excess
    penalised). Each candidate feasible there (or passing, landing and within
    :data:`CMA_CHECK_VIOLATION`) is re-evaluated at the true ``limits``, measured through slips and
    strictly; the first feasible in both ends the search. Where differential evolution
    (:func:`profile_lift`) gets close and stalls, this local search with a learnt covariance is what
    found step 5's plan (docs/planner.md). ``landing``: as for :func:`profile_lift`. Returns the feasible
    profile, else the best (at the true limits)."""
    limits = limits.validate()
    if budget < 1 or not (math.isfinite(sigma) and sigma > 0) or not (0.0 <= mu_margin < limits.mu):
        raise ConfigError(f"profile_cma: budget={budget!r} (>= 1), sigma={sigma!r} N m (> 0), "
                          f"mu_margin={mu_margin!r} (in [0, mu={limits.mu!r}))")
    say = progress or (lambda _msg: None)
    search = replace(limits, mu=limits.mu - mu_margin)
    bound = PROFILE_TORQUE_FRACTION * limits.torque_limit
    knots = tuple(float(k) for k in warm.knots)
    x0 = np.clip(np.asarray(warm.values, dtype=float).reshape(-1), -bound, bound)
    objective = _CmaObjective(robot_model, start, limits, search, knots, bound, say, landing)
    say(f"{start.case} from t {start.t:.3f} s: CMA-ES over a torque profile ({len(knots)} knots), lambda "
        f"{_cma_lambda(x0.size)}, sigma {sigma:g} N m, seed {seed}, at mu {search.mu:g}, {budget} simulations")
    _cma_es(objective, x0, sigma, seed, budget)
    found, count = objective.found, objective.count
    prof = found.get("profile", objective.best["profile"])
    ev = found.get("ev") or evaluate_step(robot_model, start, PROFILE_LAW, limits, strict=False, profile=prof,
                                          **(landing or {}))[0]
    out = ProfileLift(case=start.case, limits=limits, profile=prof, evaluation=ev, evaluations=count,
                      seconds=time.monotonic() - objective.t0, method="cma")
    say(f"{start.case} from t {start.t:.3f} s: CMA-ES: {'FEASIBLE' if out.feasible else 'none feasible'} after {count} "
        f"simulations, {out.seconds:.0f} s: max phi_G {math.degrees(ev.max_phi_g):.2f} deg, {ev.end} at "
        f"{ev.t_end:.3f} s, peak {ev.peak_torque:.2f} N m, friction used {ev.friction_used:.3f}, violation "
        f"{ev.violation:.4f}")
    return out
