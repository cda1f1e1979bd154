"""Measurements of the feedback along the plans: deviation growth from landing to landing, and
success on plants that differ from the controller's model.

``python -m fivebar_ros.planning.tracking_eval design``   the gains of the stored plans -> config/plans.yaml
``python -m fivebar_ros.planning.tracking_eval growth``   closed vs open loop, a seeded start deviation
``python -m fivebar_ros.planning.tracking_eval mismatch --samples 30``  full turn and steps A-D
``python -m fivebar_ros.planning.tracking_eval paper --samples 30``     the paper's law in case A, mu 1.0

The mismatched plants are drawn from config/uncertainty.yaml (:class:`UncertaintySet`): their
rigid-body parameters (each link's mass, inertia, COM position, length) and the motors' torque
gains. The joint friction, the sensor errors and the latencies of a sample are not simulated here
(this runner has no sensor or friction model), so these figures are for the rigid-body and torque
errors alone. The plant runs in :func:`fivebar_ros.sim.multistep.roll` (its rest phase, roll, landing
impact and next case are the plant's), and the law on the nominal model: each control tick it
computes with its own model's terms from the plant's state, and the floor reaction the runner checks
is the plant's own (its accelerations under the torque sent). One exception, a limit of this runner:
while the robot lies on its floor link (the rest phase) the runner hands the law the plant's terms,
so a law that uses the model there (the shape mode's inverse dynamics of the stored plans) knows the
plant in that phase. The feedback's torque does not use the model's terms at all (the reference
torque plus the gains on the state deviation), so this favours the plans without feedback.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fivebar_ros.control import plans as plan_io
from fivebar_ros.control.law import ControlParams, StepResult, SwitchingController
from fivebar_ros.control.tracking import Tracking, minimal_state
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.model.dynamics import CaseModel, RobotModel, Terms
from fivebar_ros.model.plant_description import PlantDescription, UncertaintySet, read_actuators
from fivebar_ros.planning import tracking_design as td
from fivebar_ros.sim.multistep import END_STEPS, MultiStepResult, roll
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig

#: a deviation (rad, rad/s) below this is round-off of the run, not a state error
ROUND_OFF = 1e-11
#: the single-step cases measured (their stored plans from the Sec. 4.1 start)
SINGLE_CASES = ("A", "B", "C", "D")


class _NominalLaw:
    """The step's law as the simulator's controller: it computes with its own (nominal) model's terms
    from the plant's state, and the acceleration the runner derives the floor reaction from is the
    plant's under the torque sent."""

    def __init__(self, law: SwitchingController, sim: RollingSimulator) -> None:
        self.law, self.sim = law, sim

    def reset(self) -> None:
        self.law.reset()

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, terms: Terms | None = None) -> StepResult:
        st = self.law.step(t, q, qd)
        qdd, _ = self.sim.accelerations(q, qd, self.sim.model.torque_columns @ st.torque)
        return replace(st, qdd=qdd)


class _PlantSimulator(RollingSimulator):
    """A step's simulator on the plant's model, the law wrapped by :class:`_NominalLaw` in its run."""

    def run(self, q0: np.ndarray = PAPER_Q0, qd0: np.ndarray = PAPER_QD0) -> Any:
        law = self.controller
        self.controller = _NominalLaw(law, self) if law is not None else None  # type: ignore[assignment]
        try:
            return super().run(q0, qd0)
        finally:
            self.controller = law


def plant_factory(plant: RobotModel, nominal: RobotModel, gains: np.ndarray | None = None
                  ) -> Callable[[CaseModel, SwitchingController, SimConfig], RollingSimulator]:
    """``roll``'s simulator factory for a plant that differs from the law's model: the step's model
    (``roll`` builds it from ``plant``) is the plant's, its actuators' torque scaled by ``gains``; the
    law is pointed at ``nominal``'s model of the same case."""
    scaled: set[int] = set()

    def make(model: CaseModel, controller: SwitchingController, config: SimConfig) -> RollingSimulator:
        if gains is not None and id(model) not in scaled:
            # the plant's motors: each actuator's generalised force times its torque gain
            model.__dict__["torque_columns"] = model.case.torque_map * np.asarray(gains, dtype=float)[None, :]
            scaled.add(id(model))
        law_model = nominal.case_model(model.case.name, model.slope)
        if controller.model is not law_model:
            controller.model = law_model
            controller._w_buffer = None  # rebuilt from the law's model at its first step
        return _PlantSimulator(model, controller, config)

    return make


def plant_start(plant: RobotModel, case: str, q0: Sequence[float] | np.ndarray, qd0: Sequence[float] | np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """A stored start placed on the plant's loop: the nearest closed shape (least squares in the joint
    angles) and the rates projected onto its tangent space."""
    return td.project_start(plant.case_model(case), np.asarray(q0), np.asarray(qd0))


def success(result: MultiStepResult, steps: int, torque_limit: float) -> tuple[bool, str]:
    """Every step ``landed`` (no slip, lift-off, fall-back or other vertex), no singular step, the
    applied torque within the limit; (ok, the first failure's reason or 'success')."""
    for s in result.steps:
        if s.end != "landed":
            return False, f"step {s.step} ({s.case}): {s.end}"
        if s.singular_steps:
            return False, f"step {s.step} ({s.case}): singular"
        if s.peak_torque > torque_limit + 1e-9:
            return False, f"step {s.step} ({s.case}): torque {s.peak_torque:.3f}"
    if len(result.steps) < steps or result.end != END_STEPS:
        return False, f"ended {result.end} after {len(result.steps)} step(s)"
    return True, "success"


def sequence_law(sequence: Sequence[plan_io.StepPlan]) -> Callable[..., ControlParams]:
    """``params_for_step`` of a stored sequence: step k's params when its case is the step's."""
    def law(k: int, case: str, *_a: Any) -> ControlParams:
        return sequence[k - 1].params if k <= len(sequence) and sequence[k - 1].case == case else ControlParams()
    return law


def run_sequence(rm: RobotModel, sequence: Sequence[plan_io.StepPlan], config: SimConfig, *,
                 plant: RobotModel | None = None, gains: np.ndarray | None = None,
                 qd_scale: float = 1.0, dx0: np.ndarray | None = None) -> MultiStepResult:
    """Roll ``sequence`` from its first step's stored start, on ``plant`` (default the nominal model),
    the start's phi rate times ``qd_scale`` and ``dx0`` added in minimal coordinates (rad, rad/s)."""
    start = sequence[0].start
    q, qd = np.array(start.q, dtype=float), np.array(start.qd, dtype=float)
    qd[4] *= qd_scale
    cm = rm.case_model(start.case)
    if dx0 is not None:
        joints = td.shape_joints(cm)
        q, qd = td.full_state(cm, np.array(minimal_state(q, qd, joints)) + dx0, joints, q)
    factory = None
    if plant is not None:
        q, qd = plant_start(plant, start.case, q, qd)
        factory = plant_factory(plant, rm, gains)
    return roll(plant or rm, start.case, q, qd, len(sequence), config, params_for_step=sequence_law(sequence),
                start_resting=start.resting, start_released=start.released, simulator=factory)


def landing_states(result: MultiStepResult) -> list[np.ndarray]:
    """Per landing, the post-impact state (theta1..4 rad, then the five rates rad/s)."""
    return [np.concatenate([s.impact.q[:4], s.impact.qd]) for s in result.steps if s.impact is not None]


@dataclass
class Growth:
    """Deviations (max |.| over theta1..4 rad and the five rates rad/s) of a perturbed run from the
    nominal one at the start and after each landing, and the per-landing ratios."""

    start: float
    landings: list[float]

    @property
    def ratios(self) -> list[float]:
        d = [self.start, *self.landings]
        return [d[i + 1] / d[i] if d[i] > 0 else math.nan for i in range(len(d) - 1)]

    @property
    def per_step(self) -> float:
        """Geometric-mean growth per landing from the start to the last landing."""
        n = len(self.landings)
        return (self.landings[-1] / self.start) ** (1.0 / n) if n and self.start > 0 else math.nan


def deviation_growth(rm: RobotModel, sequence: Sequence[plan_io.StepPlan], config: SimConfig,
                     dx0: np.ndarray) -> Growth:
    """Roll the sequence from its start and from the start plus ``dx0`` (minimal coordinates) and
    compare the states after each landing (both must land as often)."""
    nominal = run_sequence(rm, sequence, config)
    pert = run_sequence(rm, sequence, config, dx0=dx0)
    a, b = landing_states(nominal), landing_states(pert)
    start = sequence[0].start
    cm = rm.case_model(start.case)
    joints = td.shape_joints(cm)
    q0, qd0 = np.array(start.q), np.array(start.qd)
    q1, qd1 = td.full_state(cm, np.array(minimal_state(q0, qd0, joints)) + dx0, joints, q0)
    d0 = float(np.max(np.abs(np.concatenate([q1[:4] - q0[:4], qd1 - qd0]))))
    return Growth(start=d0, landings=[float(np.max(np.abs(x - y))) for x, y in zip(a, b, strict=False)])


def load_sequence(tracking: bool, limits: plan_io.Limits | None = None) -> list[plan_io.StepPlan]:
    """The stored full turn (sequence A), with or without its stored feedback."""
    return plan_io.load_step_plans(None, "A", limits or plan_io.Limits(), tracking=tracking)


def single_step(case: str, tracking: bool, limits: plan_io.Limits | None = None,
                path: str | None = None) -> list[plan_io.StepPlan]:
    """The stored single-step plan of ``case`` from the Sec. 4.1 start (in the plans file ``path``,
    default the package's), as a one-step sequence."""
    limits = limits or plan_io.Limits()
    params = plan_io.load_plan(path, case, limits, tracking=tracking)
    start = plan_io.StepStart(case=case, q=tuple(float(v) for v in PAPER_Q0), qd=tuple(float(v) for v in PAPER_QD0))
    return [plan_io.StepPlan(step=1, case=case, start=start, feasible=True, params=params)]


# -- the command line ------------------------------------------------------------------------
def _limits_of(entry: Any) -> plan_io.Limits:
    """The limits a stored plan or sequence entry was made for (the default limits if it has none)."""
    stored = entry.get("limits") if isinstance(entry, dict) else None
    return plan_io.Limits(**stored).validate() if isinstance(stored, dict) else plan_io.Limits()


def _entry_limits(path: str | None, case: str) -> plan_io.Limits:
    """The limits the plan of ``case`` in ``path`` was made for."""
    return _limits_of(plan_io.read_plans(path or plan_io.default_plans_path()).get(case))


def _sequence_limits(path: str | None, first_case: str) -> plan_io.Limits:
    """The limits the stored sequence of ``first_case`` in ``path`` was made for."""
    return _limits_of(plan_io.read_sequences(path or plan_io.default_plans_path()).get(first_case))


def _landed_reference(rm: RobotModel, seq: list[plan_io.StepPlan], config: SimConfig, what: str) -> MultiStepResult:
    """The plans' own run on ``rm`` (the feedback's reference); :class:`ConfigError` when a step of it
    does not land: the feedback tracks the plan, so a plan that fails on this robot is to be planned
    again for it (fivebar-plan --config/--actuators), not given gains."""
    ref = td.nominal_run(rm, seq, config)
    for step in ref.steps:
        if step.end != "landed":
            raise ConfigError(f"{what}: on this robot step {step.step} ({step.case}) of the plan ends {step.end}; "
                              "plan it again for this robot (fivebar-plan --config DIR --actuators FILE)")
    if len(ref.steps) < len(seq):
        raise ConfigError(f"{what}: on this robot the plan ends after {len(ref.steps)} of {len(seq)} steps")
    return ref


def _sequence_weights(path: str | None, n: int, phase_rate: Sequence[str]) -> list[td.Weights]:
    """Each step's design weights: as stored with the sequence, then ``--phase-rate STEP=RATE``
    (rad/s; ``inf`` leaves the term out)."""
    weights = (td.stored_weights(path, "A") + [td.Weights()] * n)[:n]
    for item in phase_rate:
        step, sep, value = item.partition("=")
        try:
            k, rate = int(step), float(value)
        except ValueError:
            k, rate = 0, math.nan
        if not sep or not 1 <= k <= n or not rate > 0.0:
            raise ConfigError(f"--phase-rate {item!r}: expected STEP=RATE with STEP 1..{n} and RATE > 0 rad/s")
        weights[k - 1] = replace(weights[k - 1], phase_rate=rate)
    return weights


def _design(args: argparse.Namespace) -> int:
    rm = RobotModel.load(args.config)
    actuation: dict[str, Any] = {}
    if args.actuators is not None:
        gains, friction = read_actuators(args.actuators, rm.robot.actuated_joints, rm.robot.loop_joints)
        actuation = {"torque_gain": gains, "joint_friction": friction}
    t0 = time.perf_counter()
    path = args.plans_file
    # every design first, then the writes: a plan this robot cannot run stops it with nothing written
    trs: list[Tracking] = []
    if not args.no_sequence:
        # the sequence with the limits it was made for, and the robot's actuation
        limits = replace(_sequence_limits(path, "A"), **actuation).validate()
        config = td.sequence_config(limits)
        seq = plan_io.load_step_plans(path, "A", limits)
        weights = _sequence_weights(path, len(seq), args.phase_rate)
        trs = td.design(rm, _landed_reference(rm, seq, config, "the sequence"), config, weights)
        print(f"sequence A: {len(trs)} steps, knots {[len(t.phase) for t in trs]}, "
              f"weights {[w.changed() or '-' for w in weights]}, {time.perf_counter() - t0:.1f} s")
    singles: dict[str, Tracking] = {}
    for case in args.cases:
        case_limits = replace(_entry_limits(path, case), **actuation).validate()
        config = td.sequence_config(case_limits)
        one = single_step(case, False, case_limits, path)
        singles[case] = td.design(rm, _landed_reference(rm, one, config, f"plan {case}"), config)[0]
        print(f"plan {case}: knots {len(singles[case].phase)}")
    if trs:
        path = str(td.store(path, "A", trs, weights))
    path = str(td.store_case_plans(path, singles))
    print(f"written to {path} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _growth(args: argparse.Namespace) -> int:
    rm = RobotModel.load()
    config = td.sequence_config(plan_io.Limits())
    rng = np.random.default_rng(args.seed)
    for size in args.size:
        dirs = [rng.standard_normal(6) for _ in range(args.directions)]
        for tracking in (False, True):
            seq = load_sequence(tracking)
            rows = []
            for d in dirs:
                dx0 = size * d / np.max(np.abs(d)) * np.array([1, 1, 1, 10, 10, 10])
                rows.append(deviation_growth(rm, seq, config, dx0))
            label = "feedback   " if tracking else "no feedback"
            for g in rows:
                print(f"size {size:g} {label}: start {g.start:.3g}, landings "
                      f"{' '.join(f'{v:.3g}' for v in g.landings)}; ratios {' '.join(f'{v:.3g}' for v in g.ratios)}; "
                      f"per landing {g.per_step:.3g}")
            # ratios from a deviation at round-off (below ROUND_OFF) say nothing about the dynamics
            worst = max((r for g in rows for r, d in zip(g.ratios, [g.start, *g.landings], strict=False)
                         if d > ROUND_OFF), default=math.nan)
            med = float(np.median([g.per_step for g in rows]))
            print(f"size {size:g} {label}: median per-landing growth {med:.3g}, worst landing-to-landing ratio "
                  f"{worst:.3g} ({len(rows)} directions)")
    return 0


def _single_of(case: str) -> Callable[[bool], list[plan_io.StepPlan]]:
    def make(tracking: bool) -> list[plan_io.StepPlan]:
        return single_step(case, tracking)
    return make


def _mismatch(args: argparse.Namespace) -> int:
    rm = RobotModel.load()
    limits = plan_io.Limits()
    config = td.sequence_config(limits)
    uset = UncertaintySet.from_yaml(args.uncertainty, name=args.set)
    cases: list[tuple[str, Callable[[bool], list[plan_io.StepPlan]]]] = [("full turn", load_sequence)]
    for c in args.cases:
        cases.append((f"single {c}", _single_of(c)))
    plants: list[tuple[PlantDescription, RobotModel]] = []
    for k in range(args.samples):
        pd = uset.sample(k, args.seed)
        plants.append((pd, pd.robot_model()))
    for name, make in cases:
        for tracking in (False, True):
            seq = make(tracking)
            reasons: dict[str, int] = {}
            ok = 0
            for pd, prm in plants:
                gains = pd.gains() if args.torque_gain else None
                try:
                    res = run_sequence(rm, seq, config, plant=prm, gains=gains)
                    good, why = success(res, len(seq), limits.torque_limit)
                except Exception as exc:  # a plant whose run breaks the numerics is a failure, said
                    good, why = False, f"error {type(exc).__name__}"
                ok += good
                if not good:
                    reasons[why] = reasons.get(why, 0) + 1
            label = "feedback" if tracking else "no feedback"
            print(f"{name:10s} {label:11s}: {ok}/{len(plants)} success; failures {reasons}", flush=True)
    return 0


def paper_law_step(rm: RobotModel, config: SimConfig, tracking: bool) -> list[plan_io.StepPlan]:
    """The paper's law (case A, kappa 0.8) from the Sec. 4.1 start as a one-step sequence, with (the
    gains designed now on its nominal run under ``config``) or without the feedback."""
    start = plan_io.StepStart(case="A", q=tuple(float(v) for v in PAPER_Q0), qd=tuple(float(v) for v in PAPER_QD0))
    one = [plan_io.StepPlan(step=1, case="A", start=start, feasible=True, params=ControlParams(kappa=0.8))]
    if not tracking:
        return one
    return td.with_tracking(one, td.design(rm, td.nominal_run(rm, one, config), config))


def _paper(args: argparse.Namespace) -> int:
    rm = RobotModel.load()
    config = replace(td.sequence_config(plan_io.Limits()), mu=args.mu)
    uset = UncertaintySet.from_yaml(args.uncertainty, name=args.set)
    plants = [uset.sample(k, args.seed).robot_model() for k in range(args.samples)]
    for tracking in (False, True):
        seq = paper_law_step(rm, config, tracking)
        reasons: dict[str, int] = {}
        ok = 0
        for prm in plants:
            good, why = success(run_sequence(rm, seq, config, plant=prm), 1, plan_io.Limits().torque_limit)
            ok += good
            if not good:
                reasons[why] = reasons.get(why, 0) + 1
        print(f"paper's law A (mu {args.mu:g}) {'feedback' if tracking else 'no feedback'}: {ok}/{len(plants)} "
              f"success; failures {reasons}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """The measurements' command line (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m fivebar_ros.planning.tracking_eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    d = sub.add_parser("design", help="the gains of the stored full turn and plans A-D, into the plans file")
    d.add_argument("--plans-file", default=None, help="read and write this plans file (default: the package's)")
    d.add_argument("--cases", nargs="*", default=list(SINGLE_CASES), help="single-step plans to design for")
    d.add_argument("--no-sequence", action="store_true", help="leave the stored sequence's gains as they are")
    d.add_argument("--phase-rate", action="append", default=[], metavar="STEP=RATE",
                   help="weigh the phase rate's deviation in that step of the sequence at RATE rad/s (inf: not "
                        "weighed); stored with the step, so later designs keep it (repeatable)")
    d.add_argument("--config", default=None,
                   help="config directory of the robot the gains are designed for, e.g. fivebar-identify's "
                        "output (default: the package's)")
    d.add_argument("--actuators", default=None,
                   help="that robot's motor torque gains and joint friction (fivebar-identify's actuators.yaml; "
                        "default: ideal)")
    g = sub.add_parser("growth", help="deviation growth from landing to landing, with and without feedback")
    g.add_argument("--size", type=float, nargs="+", default=[1e-4, 1e-3],
                   help="largest start deviation (rad; rates 10x in rad/s)")
    g.add_argument("--directions", type=int, default=5)
    g.add_argument("--seed", type=int, default=0)
    m = sub.add_parser("mismatch", help="success on plants drawn from the uncertainty set")
    m.add_argument("--samples", type=int, default=30)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--set", default="realistic")
    m.add_argument("--uncertainty", default=None)
    m.add_argument("--cases", nargs="*", default=list(SINGLE_CASES))
    m.add_argument("--torque-gain", action="store_true", help="the samples' motor torque gains too")
    a = sub.add_parser("paper", help="the paper's law in case A with and without feedback on sampled plants")
    a.add_argument("--samples", type=int, default=30)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--set", default="realistic")
    a.add_argument("--uncertainty", default=None)
    a.add_argument("--mu", type=float, default=1.0)
    args = p.parse_args(argv)
    try:
        return {"design": _design, "growth": _growth, "mismatch": _mismatch, "paper": _paper}[args.what](args)
    except FivebarError as exc:  # a bad file or a plan this robot cannot run: say so, write nothing
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
