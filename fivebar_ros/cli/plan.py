"""fivebar-plan: plan one roll-over of a contact case within the robot's limits.

From the Sec. 4.1 start (pentagon, phi 20 deg, phi_dot 68 deg/s) it searches the controller settings
(kappa schedule, switch angle and delay, shape references and gain, COG-mode joint and its PD) that
pass phi_G = 90 deg and land with the commanded torque, the normal force, the friction and the mode
matrix's condition number within their limits all the way, using the least actuator energy. The
result, feasible or the evidence that it is not, goes into the plans file (one entry per case).

With ``--steps N`` it plans multi-step rolling instead: step 1 from the Sec. 4.1 start in ``--case``,
then each step k from the state step k-1's plan delivers (post-impact, lying on the new floor link after
a ``rest`` landing), stored per step under ``sequences`` with the start each was made for;
``--from-step K`` keeps the stored steps before K (step 1 defaults to the case's plan).

``--actuators FILE`` (fivebar-identify's actuators.yaml) simulates every candidate with that robot's
motor torque gains and joint friction; with ``--config`` the identified robot's directory, the plans
are made for the identified robot.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

from fivebar_ros.cli.common import load_model, positive_float, run_cli
from fivebar_ros.control.law import DEFAULT_COND_LIMIT
from fivebar_ros.control.plans import read_plans
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.plant_description import read_actuators
from fivebar_ros.planning.ensemble import ENSEMBLE_SEED, EnsembleJudge, EnsembleSpec, command_limit
from fivebar_ros.planning.planner import (DEFAULT_BUDGET, DEFAULT_DURATION, DEFAULT_MAXITER, DEFAULT_MU, DEFAULT_RATE_HZ,
                                 DEFAULT_TORQUE_LIMIT, LANDING_COND_FRACTION, LANDING_SHAPE_TOL_DEG,
                                 NORMAL_FORCE_MARGIN, Limits,
                                 plan_case, plan_sequence,
                                 stored_vector, warm_start, write_plan)
from fivebar_ros.planning.robustness import open_executor
from fivebar_ros.resources import config_dir


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags."""
    p = argparse.ArgumentParser(prog="fivebar-plan",
                                description="Plan one roll-over of each --case within the robot's limits (with --steps N,\n"
                                            "a multi-step sequence): the law's settings that pass phi_G = 90 deg and land\n"
                                            "with the torque, normal force, friction and condition number within their\n"
                                            "limits at the least actuator energy, or the evidence that none does, written\n"
                                            "to the plans file (one entry per case).",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--case", required=True, nargs="+",
                   help="contact case(s) of config/cases.yaml to plan, e.g. A or A B C")
    p.add_argument("--mu", type=positive_float, default=DEFAULT_MU,
                   help="pivot friction coefficient (default %(default)s)")
    p.add_argument("--torque-limit", type=positive_float, default=DEFAULT_TORQUE_LIMIT,
                   help="per actuator, N m, on the commanded (unclamped) torque (default %(default)s)")
    p.add_argument("--cond-limit", type=positive_float, default=DEFAULT_COND_LIMIT,
                   help="largest condition number of the active mode matrix (default %(default)s)")
    p.add_argument("--rate", type=positive_float, default=DEFAULT_RATE_HZ,
                   help="control rate of the simulations, Hz (default %(default)s)")
    p.add_argument("--duration", type=positive_float, default=DEFAULT_DURATION,
                   help="simulated time per candidate, s; it must land within it (default %(default)s)")
    p.add_argument("--budget", type=_positive_int, default=DEFAULT_BUDGET,
                   help="most simulations per case (default %(default)s)")
    p.add_argument("--maxiter", type=_positive_int, default=DEFAULT_MAXITER,
                   help="most differential-evolution generations per case (default %(default)s)")
    p.add_argument("--out", default="config/plans.yaml",
                   help="plans file to write; other cases' entries are kept (default %(default)s)")
    p.add_argument("--config", default=None, help="config directory (or its robot.yaml) (default: the package's)")
    p.add_argument("--replay-feedback", action="store_true",
                   help="with --from-step K: re-simulate the stored steps before K with the feedback stored with "
                        "them (as the controller runs them with tracking on), so that step K is planned from "
                        "where the tracked sequence gets (default: the plans' laws alone)")
    p.add_argument("--actuators", default=None, metavar="FILE",
                   help="simulate the candidates with the motor torque gains and joint friction of this actuators "
                        "file (fivebar-identify's actuators.yaml; default: ideal motors, no joint friction)")
    p.add_argument("--warm", action="store_true",
                   help="also start from the plan already in --out for the same limits (default %(default)s)")
    p.add_argument("--quiet", action="store_true", help="only the final line per case (default %(default)s)")
    p.add_argument("--steps", type=_positive_int, default=None,
                   help="plan a multi-step sequence of N steps from the Sec. 4.1 start in --case (one case), "
                        "each step from the previous step's landing (default: single roll-overs per case)")
    p.add_argument("--landing-shape-tol-deg", type=positive_float, default=LANDING_SHAPE_TOL_DEG,
                   help="with --steps: every step but the last lands with each joint within this of the "
                        "pentagon, deg (default %(default)s)")
    p.add_argument("--landing-cond-fraction", type=float, default=LANDING_COND_FRACTION,
                   help="with --steps: every step but the last lands where the next case's best COG joint has "
                        "cond below this fraction of --cond-limit; 0: off (default %(default)s)")
    p.add_argument("--landing-energy-min", type=float, default=0.0,
                   help="with --steps: every step but the last leaves at least this kinetic energy after its "
                        "landing impact, J; 0: off (default %(default)s)")
    p.add_argument("--profile-budget", type=int, default=0,
                   help="with --steps: where a step has no plan, also search open-loop torque profiles within the "
                        "limit, differential evolution and then CMA-ES from its best, for this many simulations each; "
                        "a feasible profile is stored as the step's plan (the law's profile mode), else the search is "
                        "the step's evidence; 0: off (default %(default)s)")
    p.add_argument("--from-step", type=_positive_int, default=1,
                   help="with --steps: keep the stored steps before this one (step 1: the case's plan if no "
                        "sequence is stored) and plan from here (default %(default)s)")
    g = p.add_argument_group(
        "plans made for many robots",
        "--ensemble N judges every candidate on the nominal plant and on N plants drawn from --uncertainty\n"
        "(the controller on the nominal model; each plant with its own floor mu, torque gains and joint\n"
        "friction): feasible only when feasible on each. Single steps from the Sec. 4.1 start.")
    g.add_argument("--ensemble", type=_positive_int, default=None,
                   help="plants drawn from the set besides the nominal one (default: the nominal plant only)")
    g.add_argument("--uncertainty", default=None,
                   help="uncertainty set file (default: the package's config/uncertainty.yaml)")
    g.add_argument("--set", default="realistic", help="set of the file (default %(default)s)")
    g.add_argument("--ensemble-seed", type=int, default=ENSEMBLE_SEED,
                   help="seed of the ensemble's draws; the set measurements use seed 0, so the default keeps "
                        "the plants planned for apart from the plants measured on (default %(default)s)")
    g.add_argument("--ensemble-latency", action="store_true",
                   help="the ensemble's plants run with their sensor and command latencies and jitter (the law "
                        "reads a delayed state; the nominal plant has none) (default: off)")
    g.add_argument("--workers", type=_positive_int, default=None,
                   help="local processes running the ensemble's plants (default: in this process)")
    g.add_argument("--cluster", default=None, help="Dask scheduler address tcp://host:port for the plants")
    g.add_argument("--warm-from", default=None,
                   help="also start from the plan of the case stored in this plans file, whatever limits it "
                        "was made for (default: none)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit code 0 when every case has a feasible plan, 1 when one has none, 2 on a bad flag."""
    args = build_parser().parse_args(argv)

    def run() -> int:
        model = load_model(args.config)
        if args.cond_limit <= 1.0:
            raise ConfigError(f"--cond-limit {args.cond_limit} must be > 1")
        limits = Limits(mu=args.mu, torque_limit=args.torque_limit, cond_limit=args.cond_limit,
                        rate_hz=args.rate, duration=args.duration).validate()
        if args.actuators is not None:
            if args.ensemble is not None:
                raise ConfigError("--actuators gives the one robot's motors and friction; --ensemble draws "
                                  "plants with their own: use one")
            gains, friction = read_actuators(args.actuators, model.robot.actuated_joints, model.robot.loop_joints)
            limits = replace(limits, torque_gain=gains, joint_friction=friction).validate()
            print(f"fivebar-plan: actuation of {args.actuators}: torque gains {gains[0]:.4f} {gains[1]:.4f}, "
                  f"friction on {len(friction)} joints", flush=True)
        for case in args.case:
            model.case(case)  # unknown case: ModelError before any work
        if args.steps is not None:
            return _run_steps(args, model, limits)
        if args.from_step != 1:
            raise ConfigError(f"--from-step {args.from_step} needs --steps")
        print(f"fivebar-plan: limits mu {limits.mu:g}, |tau| <= {limits.torque_limit:g} N m, N >= "
              f"{NORMAL_FORCE_MARGIN:g} N, cond <= {limits.cond_limit:g}; {limits.rate_hz:g} Hz, "
              f"{limits.duration:g} s; budget {args.budget} simulations / {args.maxiter} generations per case",
              flush=True)
        status = 0
        if args.ensemble is None and (args.workers is not None or args.cluster is not None or args.ensemble_latency):
            raise ConfigError("--workers / --cluster / --ensemble-latency are about an ensemble's plants: "
                              "give --ensemble N")
        with _executor(args) as executor:
            for case in args.case:
                result = _plan_one(args, model, case, limits, executor)
                if not result.feasible:
                    status = 1
        return status

    return run_cli(run)


@contextmanager
def _executor(args: argparse.Namespace) -> Iterator[Any]:
    """The futures executor of the ensemble's plants (None: in this process)."""
    if args.ensemble is None or (args.workers is None and args.cluster is None):
        yield None
        return
    with open_executor(args.cluster, args.workers) as executor:
        yield executor


def _plan_one(args: argparse.Namespace, model: Any, case: str, limits: Limits, executor: Any) -> Any:
    """Plan ``case`` (over the ensemble when asked), write it to ``--out`` and say it in one line."""
    warms = [w for w in (warm_start(args.out, case, limits) if args.warm else None,
                         stored_vector(read_plans(args.warm_from).get(case)) if args.warm_from else None)
             if w is not None]
    judge = None
    if args.ensemble is not None:
        spec = EnsembleSpec(uncertainty=args.uncertainty or str(config_dir() / "uncertainty.yaml"),
                            set_name=args.set, seed=args.ensemble_seed, samples=args.ensemble, config=args.config,
                            latency=args.ensemble_latency)
        judge = EnsembleJudge(spec, case, executor)
        cap = command_limit(spec.uncertainty, spec.set_name, config=args.config)
        print(f"case {case}: ensemble of the nominal plant and {spec.samples} plants of set {spec.set_name!r} "
              f"(seed {spec.seed}); a motor of the set applies up to 6 N m at a sent {cap:.3f} N m"
              + ("" if limits.torque_limit <= cap + 1e-9 else
                 f" (note: --torque-limit {limits.torque_limit:g} is above it)"), flush=True)
    result = plan_case(model.case_model(case), limits, budget=args.budget, maxiter=args.maxiter,
                       progress=None if args.quiet else (lambda msg: print(msg, flush=True)), warm=warms or None,
                       ensemble=judge)
    write_plan(args.out, result)
    ev = result.strict_evaluation
    verdict = "plan found" if result.feasible else "NO feasible plan found"
    over = ""
    if result.ensemble is not None:
        er = result.ensemble["result"]
        over = (f"; over the ensemble: feasible on {er['ensemble_feasible']} of {er['ensemble_plants']} plants, "
                f"worst friction used {er['friction_used']:.3f}, worst peak {er['peak_torque_commanded']:.2f} N m")
    print(f"case {case}: {verdict}: {ev.end} at {ev.t_end:.3f} s, max phi_G "
          f"{math.degrees(ev.max_phi_g):.2f} deg, peak |tau| {ev.peak_torque:.2f} N m, min N "
          f"{ev.min_normal:.2f} N, friction used {ev.friction_used:.3f}, energy {ev.energy:.3f} J" + over
          + ("" if result.feasible else f"; binding {result.evaluation.binding}, margins "
             + ", ".join(f"{k} {v:+.3f}" for k, v in result.evaluation.margins.items()))
          + f" -> {args.out}", flush=True)
    return result


def _run_steps(args: argparse.Namespace, model: Any, limits: Limits) -> int:
    """``--steps N``: the sequence planner; exit 0 when every step has a feasible plan, 1 otherwise."""
    if args.ensemble is not None:
        raise ConfigError("--ensemble plans single steps from the Sec. 4.1 start; it does not take --steps")
    if len(args.case) != 1:
        raise ConfigError(f"--steps plans one sequence: give one --case, got {args.case}")
    if args.from_step > args.steps:
        raise ConfigError(f"--from-step {args.from_step} is beyond --steps {args.steps}")
    case = args.case[0]
    print(f"fivebar-plan: sequence of {args.steps} steps from the Sec. 4.1 start in case {case}, planning from "
          f"step {args.from_step}", flush=True)
    out = plan_sequence(model, case, args.steps, limits, args.out, from_step=args.from_step, budget=args.budget,
                        maxiter=args.maxiter, warm=args.warm, landing_shape_tol_deg=args.landing_shape_tol_deg,
                        landing_cond_fraction=args.landing_cond_fraction if args.landing_cond_fraction > 0 else None,
                        landing_energy_min=args.landing_energy_min if args.landing_energy_min > 0 else None,
                        profile_budget=args.profile_budget, replay_feedback=args.replay_feedback,
                        progress=None if args.quiet else (lambda msg: print(msg, flush=True)))
    status = 0
    for row in out:
        r, land = row["result"], row["landing"]
        verdict = "plan found" if row["feasible"] else "NO feasible plan found"
        print(f"step {row['step']} ({row['case']}): {verdict}: {r['end']} at {r['t_end']:.3f} s, max phi_G "
              f"{r['max_phi_g_deg']:.2f} deg, peak |tau| {r['peak_torque_commanded']:.2f} N m, min N "
              f"{r['min_normal_force']:.2f} N, friction used {r['friction_used']:.3f}, energy {r['energy']:.3f} J"
              + (f", landing {land.get('impact_mode')} (KE {land.get('kinetic_before')} -> "
                 f"{land.get('kinetic_after')} J)" if "impact_mode" in land else "")
              + ("" if row["feasible"] else f"; binding {r['binding']}, margins "
                 + ", ".join(f"{k} {v:+.3f}" for k, v in r["margins"].items()))
              + f" -> {args.out}", flush=True)
        if not row["feasible"]:
            status = 1
    planned = [row["step"] for row in out]
    if not out or planned[-1] < args.steps:
        status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
