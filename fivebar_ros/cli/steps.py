"""``fivebar-sim --steps N``: multi-step rolling from the command line (fivebar_ros.sim.multistep),
with the stored plans per case (``--plan``), the per-step table, the CSV and the plots."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fivebar_ros.control.law import ControlParams
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.model.plant_description import PlantDescription
from fivebar_ros.sim.multistep import MultiStepResult, StepLawFactory, roll, write_multistep_csv
from fivebar_ros.sim.simulator import SimConfig, plant_config


def _stored_plans(args: argparse.Namespace, params: ControlParams) -> StepLawFactory:
    """``--plan --steps``: per step, the stored per-step plan of the sequence that starts in ``--case``
    (``fivebar-plan --steps N``, made from the state the step before delivers), if the file has one for
    this step and case (a gait's steps over and over after its last); else the case's stored plan (made
    from the Sec. 4.1 start: off its design point after a landing); a case the plans file lacks runs the
    command line's law. ``--tracking``: each plan with the feedback stored with it. Plans must have
    been made for the run's mu, torque limit and rate. Each choice is said once per step."""
    from fivebar_ros.control import plans as planner

    path = Path(args.plans_file) if getattr(args, "plans_file", None) else planner.default_plans_path()
    limits = planner.Limits(mu=float(args.mu), torque_limit=float(args.torque_limit), rate_hz=float(args.rate))
    tracking = bool(getattr(args, "tracking", False))
    say: Callable[[str], None] = (lambda _msg: None) if getattr(args, "quiet", False) else print
    stored = planner.read_plans(path)
    sequence: list[planner.StepPlan] = []
    repeat_from: int | None = None
    if not getattr(args, "init_deg", None) and abs(float(args.phi_dot0_deg) - 68.0) < 1e-12 and not args.slope_deg:
        # the stored sequence starts from the Sec. 4.1 start on a flat floor, so only such a run can follow it
        loaded = planner.load_gait(path, args.case, limits, allow_infeasible=True, tracking=tracking)
        sequence, repeat_from = list(loaded.steps), loaded.repeat_from
        for sp in sequence:
            if not sp.feasible:
                say(f"note: {path}: step {sp.step} ({sp.case}) of the sequence has no feasible plan; it runs the "
                    "planner's best candidate")
    noted: set[str] = set()

    def fallback(case: str) -> ControlParams:
        if case in stored:
            if sequence:
                say(f"{case}: no stored step plan for this step; the case's plan, made from the Sec. 4.1 start")
            return planner.load_plan(path, case, limits, allow_infeasible=True, tracking=tracking)
        if case not in noted:
            noted.add(case)
            say(f"note: {path} has no plan for case {case}: it runs the command line's law")
        return params

    if sequence:
        gait = (f"; a gait: after step {len(sequence)} it repeats steps {repeat_from}..{len(sequence)}"
                if repeat_from is not None else "")
        say(f"{path}: a sequence of {len(sequence)} per-step plan(s) from case {args.case}{gait}"
            + (", with the feedback stored with them" if tracking else ""))
    floor: dict[str, Any] = dict(params.floor_guard_settings())  # the command line's guard, over every plan
    if getattr(args, "effort_limit", None) is not None:  # and its clamp (fivebar-sim --effort-limit)
        floor["torque_limit"] = tuple(params.torque_limit)
    return planner.sequence_law(sequence, fallback, say=say, repeat_from=repeat_from, floor=floor)


def _roll_on_mujoco(args: argparse.Namespace, model: RobotModel, params: ControlParams, q0: np.ndarray,
                    qd0: np.ndarray, params_for: Callable[[str], ControlParams] | None,
                    per_step: StepLawFactory | None, plant: PlantDescription | None) -> MultiStepResult:
    """``--plant mujoco --steps N``: the run on the MuJoCo plant (its own contact at every landing).
    ``--tick-phase`` and ``--landing-tolerance`` belong to the pinned runner's grid model: refused."""
    from fivebar_ros.sim.mujoco_plant import mujoco_plant_of, roll_mujoco

    if getattr(args, "tick_phase", None) is not None or getattr(args, "landing_tolerance", None) is not None:
        raise ConfigError("--tick-phase/--landing-tolerance model the pinned runner's control grid; the MuJoCo "
                          "plant runs one grid from the start and learns each landing from its contact")
    mp = mujoco_plant_of(model, args.case, math.radians(args.slope_deg), q0, qd0, float(args.mu), plant)
    law = per_step or (lambda _k, case, _q, _qd, _lying: (params_for or (lambda _name: params))(case))
    return roll_mujoco(mp, model, int(args.steps), float(args.rate), float(args.duration), law)


def roll_steps(args: argparse.Namespace, model: RobotModel, params: ControlParams, q0: np.ndarray,
               qd0: np.ndarray, params_for: Callable[[str], ControlParams] | None = None,
               plant: PlantDescription | None = None) -> tuple[MultiStepResult, SimConfig]:
    """``fivebar-sim --steps N``'s run, without output: the result and the simulation it ran with.

    ``params`` is the law the command line describes; it serves every case unless ``params_for``
    is given (e.g. stored per-case plans). The laws run on ``model``; the plant is ``plant``'s
    (default: ``model`` itself), pinned (:func:`fivebar_ros.sim.multistep.roll`) or, with ``--plant
    mujoco``, on MuJoCo's floor contact (:func:`fivebar_ros.sim.mujoco_plant.roll_mujoco`).
    """
    config = SimConfig(rate_hz=args.rate, physics_dt=args.physics_dt, duration=args.duration, mu=args.mu)
    if plant is not None:
        config = plant_config(config, plant)
    per_step = _stored_plans(args, params) if params_for is None and getattr(args, "plan", False) else None
    slope = math.radians(args.slope_deg)
    if getattr(args, "plant", "pinocchio") == "mujoco":
        result = _roll_on_mujoco(args, model, params, q0, qd0, params_for, per_step, plant)
    else:
        # the robot's control grid (fivebar_ros.sim.multistep.roll): ``tick_phase`` s (one grid for the
        # run, the landing learnt from the estimate within ``landing_tolerance`` m); absent, the
        # planner's model (each step's grid and law start at its contact instant)
        phase = getattr(args, "tick_phase", None)
        result = roll(model, args.case, q0, qd0, args.steps, config, params_for or (lambda _name: params),
                      slope, params_for_step=per_step, tick_phase=phase,
                      landing_tolerance=float(getattr(args, "landing_tolerance", None) or 0.0),
                      plant_model=plant.robot_model() if plant is not None else None)
    return result, config


def run_steps_cli(args: argparse.Namespace, model: RobotModel, params: ControlParams, q0: np.ndarray,
                  qd0: np.ndarray, params_for: Callable[[str], ControlParams] | None = None,
                  plant: PlantDescription | None = None) -> int:
    """``fivebar-sim --steps N``: roll (:func:`roll_steps`), print the per-step table, write the CSV and
    the plots."""
    result, config = roll_steps(args, model, params, q0, qd0, params_for, plant)
    if args.csv:
        write_multistep_csv(result, args.csv, torque_gain=config.torque_gain)
    if args.plot:
        from fivebar_ros.trial.plotting import plot_phi_g

        plot_phi_g([(f"step {s.step} ({s.case})", s.log) for s in result.segments], args.plot,
                   title=f"phi_G per step (each in its own case) from case {args.case}")
    if getattr(args, "strip", None):
        from fivebar_ros.trial.plotting import plot_strip

        plot_strip(result, args.strip)
    if getattr(args, "energy_plot", None):
        from fivebar_ros.trial.plotting import plot_energy

        plot_energy(result, args.energy_plot)
    print(f"case {args.case} strategy {args.strategy} kappa {args.kappa:g}, up to {args.steps} steps: "
          f"{result.summary()}")
    print(result.table())
    return 0


def first_failure(result: MultiStepResult) -> str:
    """How a multi-step run ended: ``"steps"`` when every asked-for step landed, else the first step that
    did not land, as ``"step K (CASE): END"`` (e.g. ``"step 6 (A): slip"``)."""
    for rep in result.steps:
        if rep.end != "landed":
            return f"step {rep.step} ({rep.case}): {rep.end}"
    return result.end


def run_samples_cli(args: argparse.Namespace, roll_sample: Callable[[int], MultiStepResult]) -> int:
    """``fivebar-sim --steps N --uncertainty FILE --samples M``: the run of samples 0..M-1 in this
    process (``roll_sample(k)``), one line each (landings, how it ended), then the fraction that made
    all N landings and the others' ends by reason (the reason without its step and by step)."""
    from collections import Counter

    made, reasons, where = 0, Counter[str](), Counter[str]()
    for k in range(int(args.samples)):
        try:
            result = roll_sample(k)
        except FivebarError as exc:  # a run the simulator cannot continue: counted, named, and on to the next
            reasons["error"] += 1
            where[f"error: {type(exc).__name__}"] += 1
            print(f"sample {k}: error: {exc}", flush=True)
            continue
        end = first_failure(result)
        ok = result.landings >= int(args.steps)
        made += ok
        if not ok:
            reasons[end.split(": ", 1)[-1]] += 1
            where[end] += 1
        print(f"sample {k}: {result.landings} landing(s), {'all' if ok else 'ended ' + end}", flush=True)
    n = int(args.samples)
    print(f"{made} / {n} samples made {args.steps} landings ({made / n:.3f}); the others ended by reason: "
          f"{dict(reasons.most_common())}; by step: {dict(where.most_common())}")
    return 0
