"""Multi-step rolling: a sequence of per-step plans, each made from the state the step before delivers.

:func:`plan_sequence` (``fivebar-plan --steps N``) plans step 1 from the Sec. 4.1 start and step k
from the post-impact state of step k-1's plan, exactly as the multi-step runner
(:func:`fivebar_ros.sim.multistep.roll`) starts it, with the law search
(:func:`~fivebar_ros.planning.law_search.plan_case`) and the landing constraints below. Where a step
has no plan, :func:`static_lift` and the torque-profile searches
(:mod:`fivebar_ros.planning.profiles`) are its evidence, and a feasible profile its plan
(:func:`_profile_plan`). Each step is stored as it is made (:mod:`fivebar_ros.planning.store`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fivebar_ros.control.law import PAPER_SHAPE, SHAPE_JOINTS
from fivebar_ros.control.plans import Limits, StepStart, params_from_dict, read_plans, read_sequences, tracking_of
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.planning.evaluation import (PROFILE_LAW, Evaluation, TorqueProfile, evaluate_step, next_start)
from fivebar_ros.planning.law_search import DEFAULT_BUDGET, DEFAULT_MAXITER, PAPER_VECTOR, PlanResult, plan_case
from fivebar_ros.planning.profiles import ProfileLift, profile_cma, profile_lift
from fivebar_ros.planning.store import steps_for_limits, stored_vector, write_sequence_step
from fivebar_ros.sim.multistep import MultiStepResult
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0

#: deg: a step of a sequence that has a step after it must land with every joint of the post-impact
#: shape (the next case's labels) within this of the pentagon's. Without it each step's least-energy
#: plan lands in whatever shape it ends in, and the next start drifts: planned greedily, the starts of
#: steps 2-4 were 12.5, 34.7 and 46 deg off the pentagon, and from the last (flattened, COG-mode cond
#: >= 377 for every joint, phi_G 27 deg) no plan was found. ``--landing-shape-tol-deg`` sets it
LANDING_SHAPE_TOL_DEG = 25.0
#: a step of a sequence that has a step after it must also land where the next case's COG-mode matrix
#: (its best COG joint) is below this fraction of the cond limit: otherwise the next step can only run
#: shape mode from its start (the law latches shape mode) with fixed references, which is how the
#: search found no plan for step 4 (D) after a landing where every COG joint had cond 205-2400
LANDING_COND_FRACTION = 0.8


def sec41_start(case: str) -> StepStart:
    """The Sec. 4.1 start (pentagon, phi 20 deg, phi_dot 68 deg/s) in ``case``: step 1 of a sequence."""
    return StepStart(case=case, q=tuple(float(v) for v in PAPER_Q0), qd=tuple(float(v) for v in PAPER_QD0))


def landing_summary(result: MultiStepResult) -> dict[str, Any]:
    """The landing of a step's strict run, for the plans file: impact mode, kinetic energy before and
    after (J), the sticking impulse's friction ratio, the phi rate after (rad/s)."""
    rep = result.steps[0]
    imp = rep.impact
    if imp is None:
        return {"end": rep.end}
    return {"end": rep.end, "impact_mode": imp.mode, "kinetic_before": round(imp.kinetic_before, 5),
            "kinetic_after": round(imp.kinetic_after, 5), "impulse_ratio": round(imp.impulse_ratio, 5),
            "phi_dot_after": round(float(imp.qd[4]), 5), "distance": round(rep.distance, 6),
            "next_case": imp.case}


@dataclass
class _SequenceRun:
    """One :func:`plan_sequence` call: its settings, the plans file's per-case plans, and the stored
    steps of the sequence (re-read from the file after each step is written)."""

    robot_model: RobotModel
    first_case: str
    steps: int
    limits: Limits
    path: Path
    budget: int
    maxiter: int
    warm: bool
    progress: Callable[[str], None] | None
    landing_shape_tol_deg: float | None
    landing_cond_fraction: float | None
    landing_energy_min: float | None
    profile_budget: int
    replay_feedback: bool = False
    plans: dict[str, Any] = field(default_factory=dict)
    stored_steps: list[Any] = field(default_factory=list)

    def say(self, msg: str) -> None:
        if self.progress is not None:
            self.progress(msg)

    def reread_steps(self) -> None:
        self.stored_steps = list(read_sequences(self.path)[self.first_case]["steps"])

    def landing_constraints(self, k: int) -> tuple[float | None, float | None, float | None]:
        """Step ``k``'s landing shape tolerance (rad), COG-mode cond limit and least kinetic energy (J)
        after the impact: None for the last step (nothing follows it) or a constraint switched off."""
        if k >= self.steps:
            return None, None, None
        tol = math.radians(self.landing_shape_tol_deg) if self.landing_shape_tol_deg is not None else None
        cond = self.landing_cond_fraction * self.limits.cond_limit if self.landing_cond_fraction is not None else None
        return tol, cond, self.landing_energy_min

    def replay(self, k: int, from_step: int, start: StepStart) -> StepStart:
        """Step ``k`` < ``from_step``: its stored plan (step 1 without a stored sequence: the per-case plan,
        which then becomes step 1 of the sequence) re-simulated from ``start``; the next step's start."""
        path, first_case = self.path, self.first_case
        if k <= len(self.stored_steps):
            entry = self.stored_steps[k - 1]
            where = f"{path}: sequence {first_case} step {k}"
        elif k == 1 and start.case in self.plans:
            entry = self.plans[start.case]
            where = f"{path}: case {start.case}"
        else:
            raise ConfigError(f"{path}: no stored step {k} of sequence {first_case} to start step {from_step} from")
        if not isinstance(entry, dict) or not entry.get("feasible"):
            raise ConfigError(f"{where}: not a feasible plan; plan from step {k}")
        params = params_from_dict(entry.get("params"), where)
        tracking = tracking_of(entry, where) if self.replay_feedback else None
        if tracking is not None:  # as the controller runs the step with tracking on
            params = params.with_(tracking_gains=tracking)
        ev, res = evaluate_step(self.robot_model, start, params, self.limits, strict=True)
        self.say(f"step {k} ({start.case}): stored plan{' with its feedback' if tracking is not None else ''}: "
                 f"{ev.end} at {ev.t_end:.3f} s, feasible {ev.feasible}"
                 + ("" if ev.feasible else f" (binding {ev.binding})"))
        # a tracked step is judged as a run is (docs/robustness: the outcome counts, the torque sent is
        # clamped): it must land; the planning margins are the plan's, which its feedback may spend
        usable = ev.feasible or (tracking is not None and ev.end == "landed")
        if res is None or not usable:
            raise ConfigError(f"{where}: re-simulated from its start it is not feasible ({ev.end}, binding "
                              f"{ev.binding}); plan from step {k}")
        if k == 1 and k > len(self.stored_steps):  # the per-case plan becomes step 1 of the sequence
            vec = stored_vector(entry)
            r1 = PlanResult(case=start.case, limits=self.limits, feasible=True, params=params,
                            vector=vec[0] if vec else tuple(PAPER_VECTOR), cog_joint=params.cog_joint,
                            evaluation=ev, strict_evaluation=ev, evaluations=0, seconds=0.0, start=start, step=1)
            write_sequence_step(path, first_case, self.limits, r1, landing_summary(res))
            self.reread_steps()
        nxt = next_start(start, res)
        if nxt is None:
            raise ConfigError(f"{where}: the stored step does not land")
        return nxt

    def warm_starts(self, k: int, start: StepStart) -> list[tuple[Sequence[float], int]]:
        """The per-case plan of the step's case, and with ``warm`` the step stored before."""
        warms: list[tuple[Sequence[float], int]] = []
        own = stored_vector(self.plans.get(start.case))
        if own is not None:
            warms.append(own)
        if self.warm and k <= len(self.stored_steps):
            prev = stored_vector(self.stored_steps[k - 1])
            if prev is not None:
                warms.append(prev)
        return warms

    def plan(self, k: int, start: StepStart, model: CaseModel
             ) -> tuple[dict[str, Any], PlanResult, MultiStepResult | None]:
        """Plan step ``k`` from ``start`` (the law search, then where it has none the evidence), store
        it, and return its summary, the plan and its strict run."""
        tol, cond, energy = self.landing_constraints(k)
        warms = self.warm_starts(k, start)
        result = plan_case(model, self.limits, budget=self.budget, maxiter=self.maxiter, progress=self.progress,
                           warm=warms or None, start=start, robot_model=self.robot_model, step=k,
                           landing_shape_tol=tol, landing_cond_limit=cond, landing_energy_min=energy)
        ev, res = evaluate_step(self.robot_model, start, result.params, self.limits, strict=True,
                                landing_shape_tol=tol, landing_cond_limit=cond, landing_energy_min=energy)
        landing = landing_summary(res) if res is not None else {"end": ev.end}
        extra = None
        if not result.feasible:
            result, ev, res, landing, extra = self.evidence(k, start, result, ev, res, landing)
        write_sequence_step(self.path, self.first_case, self.limits, result, landing, extra)
        self.reread_steps()
        summary = {"step": k, "case": start.case, "feasible": result.feasible, "result": ev.as_dict(),
                   "landing": landing}
        return summary, result, res

    def evidence(self, k: int, start: StepStart, result: PlanResult, ev: Evaluation, res: MultiStepResult | None,
                 landing: dict[str, Any]) -> tuple[PlanResult, Evaluation, MultiStepResult | None, dict[str, Any],
                                                   dict[str, Any] | None]:
        """A step the law family cannot carry: is a slow lift from lying possible at all within the torque
        limit (:func:`static_lift`), and, with ``profile_budget``, can an open-loop torque profile carry
        it (:func:`profile_lift`, then :func:`profile_cma`)? A profile that does is the step's plan.
        Returns the (plan, evaluation, run, landing, evidence) to store."""
        limits = self.limits
        lift = static_lift(self.robot_model, start.case, limits.torque_limit)
        self.say(f"step {k} ({start.case}): statically, lying on its floor link, the COG gets to phi_G "
                 f"{lift.max_phi_g_deg:.1f} deg within {limits.torque_limit:g} N m; over the pivot takes "
                 f"{lift.torque_to_tip:.2f} N m")
        extra: dict[str, Any] = {"static_lift": lift.as_dict()}
        if self.profile_budget > 0:
            prof = profile_lift(self.robot_model, start, limits, budget=self.profile_budget, progress=self.progress,
                                warm=self.stored_profile(k))
            extra["profile_lift"] = prof.as_dict()
            if not prof.feasible:  # differential evolution got close: CMA-ES from its best
                prof = profile_cma(self.robot_model, start, limits, prof.profile, budget=self.profile_budget,
                                   progress=self.progress)
                extra["profile_cma"] = prof.as_dict()
            tol, cond, energy = self.landing_constraints(k)
            found = _profile_plan(self.robot_model, start, limits, result, prof, tol, cond, energy, self.say,
                                  before={name: v for name, v in extra.items() if name != "profile_cma"})
            if found is not None:  # a torque profile carries the step: that is the plan
                plan, plan_ev, plan_res = found
                return plan, plan_ev, plan_res, landing_summary(plan_res), None
        return result, ev, res, landing, extra

    def stored_profile(self, k: int) -> TorqueProfile | None:
        """With ``warm``: the torque profile of step ``k`` as stored before, if its plan is one (a
        profile plan being refined); else None."""
        stored = self.stored_steps[k - 1] if self.warm and k <= len(self.stored_steps) else None
        law = stored.get("params") if isinstance(stored, dict) else None
        if not (isinstance(law, dict) and law.get("profile_t")):
            return None
        pl = params_from_dict(law, f"{self.path}: sequence {self.first_case} step {k}")
        return TorqueProfile(knots=pl.profile_t, values=pl.profile_torque)


def plan_sequence(robot_model: RobotModel, first_case: str, steps: int, limits: Limits, path: str | Path, *,
                  from_step: int = 1, budget: int = DEFAULT_BUDGET, maxiter: int = DEFAULT_MAXITER,
                  warm: bool = False, progress: Callable[[str], None] | None = None,
                  landing_shape_tol_deg: float | None = LANDING_SHAPE_TOL_DEG,
                  landing_cond_fraction: float | None = LANDING_COND_FRACTION,
                  landing_energy_min: float | None = None, profile_budget: int = 0,
                  replay_feedback: bool = False) -> list[dict[str, Any]]:
    """Plan steps ``from_step..steps`` of multi-step rolling from the Sec. 4.1 start in ``first_case``,
    each from the state the step before delivers, and store each in ``path`` as it is made.

    Steps before ``from_step`` are the stored sequence's (step 1 without a stored sequence: the
    per-case plan of ``first_case``), re-simulated to find the start of ``from_step``. Each step is
    searched by :func:`plan_case` from its start (warm-started from the per-case plan of its case,
    and with ``warm`` from the step stored before). Every step but the last must land within
    ``landing_shape_tol_deg`` of the pentagon, and where the next case's COG mode has a joint with cond
    below ``landing_cond_fraction`` of the cond limit, with at least ``landing_energy_min`` J of kinetic
    energy after the impact (None: no such constraint). Stops at the first step
    without a feasible plan (stored with its evidence: :func:`static_lift`, and with ``profile_budget``
    > 0 simulations :func:`profile_lift`, the open-loop torque profiles that bound any controller). Returns one summary per step handled (step,
    case, feasible, result). ``replay_feedback``: the steps before ``from_step`` are re-simulated with
    the feedback stored with them, as the controller runs them with tracking on (so a later step is
    planned from where the tracked sequence gets on this robot).
    """
    limits = limits.validate()
    if not isinstance(steps, int) or steps < 1 or not isinstance(from_step, int) or not 1 <= from_step <= steps:
        raise ConfigError(f"steps={steps!r}, from_step={from_step!r}: need 1 <= from_step <= steps")
    path = Path(path)
    run = _SequenceRun(robot_model, first_case, steps, limits, path, budget, maxiter, warm, progress,
                       landing_shape_tol_deg, landing_cond_fraction, landing_energy_min, profile_budget,
                       replay_feedback)
    run.plans = read_plans(path) if path.is_file() else {}
    seq = read_sequences(path).get(first_case) if path.is_file() else None
    run.stored_steps = steps_for_limits(seq, limits, f"{path}: sequence {first_case}")
    start: StepStart | None = sec41_start(first_case)
    out: list[dict[str, Any]] = []
    for k in range(1, steps + 1):
        assert start is not None
        model = robot_model.case_model(start.case)
        if k < from_step:
            start = run.replay(k, from_step, start)
            continue
        summary, result, res = run.plan(k, start, model)
        out.append(summary)
        if not result.feasible or res is None:
            run.say(f"step {k} ({start.case}): no feasible plan; the sequence stops here")
            break
        start = next_start(start, res)
        if start is None:
            break
    return out

def _profile_plan(robot_model: RobotModel, start: StepStart, limits: Limits, family: PlanResult, prof: ProfileLift,
                  tol: float | None, cond: float | None, energy: float | None, say: Callable[[str], None],
                  before: dict[str, Any] | None = None) -> tuple[PlanResult, Evaluation, MultiStepResult] | None:
    """The plan of a step the law family cannot carry, if :func:`profile_lift` found a profile that
    does: its law (:meth:`TorqueProfile.params`, the limits applied) re-simulated strictly, as
    ``fivebar-sim --steps`` runs it, with the step's landing constraints. None if that run is not
    feasible (the search's variant measures through slips; the strict run must not slip at all)."""
    if not prof.feasible:
        return None
    law = prof.profile.params(PROFILE_LAW).with_(torque_limit=(limits.torque_limit, limits.torque_limit),
                                                 cond_limit=limits.cond_limit)
    ev, res = evaluate_step(robot_model, start, law, limits, strict=True, landing_shape_tol=tol,
                            landing_cond_limit=cond, landing_energy_min=energy)
    say(f"step {family.step} ({start.case}): the torque profile re-simulated strictly: {ev.end} at {ev.t_end:.3f} s, "
        f"feasible {ev.feasible} (binding {ev.binding})")
    if res is None or not ev.feasible:
        return None
    search = {**prof.as_dict(),
              "law_family": {"evaluations": family.evaluations, "best_violation": round(family.evaluation.violation, 5),
                             "binding": family.evaluation.binding}}
    if before:  # the searches before this one (the static bound, differential evolution): their summaries
        search["before"] = {k: {kk: vv for kk, vv in v.items() if kk != "best_profile"} if isinstance(v, dict) else v
                            for k, v in before.items()}
    plan = replace(family, feasible=True, params=law, evaluation=prof.evaluation, strict_evaluation=ev,
                   evaluations=family.evaluations + prof.evaluations, seconds=family.seconds + prof.seconds,
                   profile_search=search)
    return plan, ev, res


# -- evidence: can the robot lying on a link put its COG over the pivot at all, statically? ---------------
@dataclass(frozen=True)
class StaticLift:
    """Statically, lying on the case's floor link (phi 0): over the shapes of a grid of the two shape
    joints (each within ``span_deg`` of the pentagon, the loop closed, no other vertex within 5 mm of
    the floor), the highest COG angle phi_G (deg) whose holding torques are within the torque limit,
    and the smallest holding torque (N m, largest of the two actuators) of a shape with phi_G >= 90
    deg (the COG over the pivot: the robot tips over of itself); inf if none in the grid."""

    case: str
    torque_limit: float
    max_phi_g_deg: float
    torque_to_tip: float
    shapes: int

    def as_dict(self) -> dict[str, Any]:
        """Plain YAML types."""
        return {"case": self.case, "torque_limit": self.torque_limit, "max_phi_g_deg": round(self.max_phi_g_deg, 2),
                "torque_to_tip": round(self.torque_to_tip, 3), "shapes": self.shapes}


def static_lift(robot_model: RobotModel, case: str, torque_limit: float, *, span_deg: float = 120.0,
                n: int = 121) -> StaticLift:
    """:class:`StaticLift` of ``case``: a bound on what a slow (quasi-static) lift from lying can do.

    The holding torques solve the static equilibrium lying on the floor link, ``G(q) = Z tau + Psi^T f
    + e_phi lambda`` (gravity, the two actuators, the loop's internal force, the floor's moment on
    phi); a shape with phi_G >= 90 deg has lambda <= 0, i.e. it lifts. A plan needs kinetic energy
    (a dynamic lift) where no such shape is within the torque limit.
    """
    from fivebar_ros.model import kinematics as kin
    from scipy.optimize import fsolve

    cm = robot_model.case_model(case)
    a, b = (j - 1 for j in SHAPE_JOINTS[cm.case.arrangement])
    free = [i for i in range(4) if i not in (a, b)]
    best_phi, best_tip, shapes = -math.inf, math.inf, 0
    for da in np.linspace(-span_deg, span_deg, n):
        for db in np.linspace(-span_deg, span_deg, n):
            th = np.array(PAPER_SHAPE, dtype=float)
            th[a] += math.radians(da)
            th[b] += math.radians(db)

            def residual(x: np.ndarray, th: np.ndarray = th) -> np.ndarray:
                t = th.copy()
                t[free] = x
                return kin.closure_residual(t, cm.lengths)

            x, _info, ier, _msg = fsolve(residual, th[free], full_output=True)
            t = th.copy()
            t[free] = x
            if ier != 1 or float(np.hypot(*kin.closure_residual(t, cm.lengths))) > 1e-9:
                continue
            q = np.array([*t, 0.0])
            if np.any(cm.vertices(q)[1:4, 1] <= 0.005):
                continue
            _m, gravity = cm.mass_and_bias(q, np.zeros(5))
            A = np.zeros((5, 5))
            A[:, :2] = cm.torque_columns
            A[:, 2:4] = kin.psi(t, cm.lengths).T
            A[4, 4] = 1.0
            try:
                tau = np.linalg.solve(A, gravity)[:2]
            except np.linalg.LinAlgError:
                continue
            shapes += 1
            com = cm.com(q)
            phi_g = math.degrees(math.atan2(float(com[1]), float(com[0])))
            peak = float(np.max(np.abs(tau)))
            if peak <= torque_limit:
                best_phi = max(best_phi, phi_g)
            if phi_g >= 90.0:
                best_tip = min(best_tip, peak)
    return StaticLift(case=case, torque_limit=float(torque_limit), max_phi_g_deg=best_phi, torque_to_tip=best_tip,
                      shapes=shapes)


