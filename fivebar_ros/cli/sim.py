"""``fivebar-sim``: one offline rolling simulation (Sec. 4), as CSV and/or a phi_G plot.

Defaults are Sec. 4.1's: case (A), shape (288, 108, 72, 72) deg, phi 20 deg, phi_dot 68 deg/s,
switching strategy with kappa 0.8. Angles on the command line are degrees (flags say ``_deg``);
everything written is SI (rad, s, N m).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

import numpy as np

from fivebar_ros.cli.common import finite_float, floats_deg, load_model, positive_float, run_cli
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.errors import ConfigError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.model.plant_description import PlantDescription, UncertaintySet, write_plant_dir
from fivebar_ros.model.robot import RobotParams
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, plant_config, write_csv


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags."""
    p = argparse.ArgumentParser(prog="fivebar-sim",
                                description="One offline rolling simulation (Sec. 4): the paper's switching "
                                            "control on Pinocchio closed-chain dynamics, as CSV and/or a phi_G plot. "
                                            "Defaults: Sec. 4.1 (case A, pentagon, phi 20 deg, 68 deg/s, kappa 0.8). "
                                            "Angles on the command line in deg (flags say _deg); output SI.")
    p.add_argument("--case", default="A", help="contact case (config/cases.yaml) (default %(default)s)")
    p.add_argument("--strategy", default="switching", choices=("switching", "cog", "shape", "passive", "auto"),
                   help="switching: COG then shape mode (Sec. 3.4); cog / shape: one mode; passive: no torque; "
                        "auto: kappa from the energy margin (default %(default)s)")
    p.add_argument("--kappa", type=finite_float, default=0.8, help="Eq. (17) gain (default %(default)s)")
    p.add_argument("--rate", type=positive_float, default=500.0, help="control rate, Hz (default %(default)s)")
    p.add_argument("--duration", type=positive_float, default=1.5, help="simulated time, s (default %(default)s)")
    p.add_argument("--slope-deg", type=finite_float, default=0.0, help="floor slope, deg, + uphill (default %(default)s)")
    p.add_argument("--init-deg", type=lambda s: floats_deg(s, 5), default=None,
                   help="initial th1,th2,th3,th4,phi in deg (default 288,108,72,72,20)")
    p.add_argument("--phi-dot0-deg", type=finite_float, default=math.degrees(PAPER_QD0[4]),
                   help="initial phi_dot (= phi_G_dot with the shape at rest), deg/s (default 68)")
    p.add_argument("--kp", type=finite_float, default=ControlParams.kp, help="shape-mode PD gain Kp, 1/s^2 (default %(default)s)")
    p.add_argument("--kd", type=finite_float, default=ControlParams.kd, help="shape-mode PD gain Kd, 1/s (default %(default)s)")
    p.add_argument("--switch-delay", type=finite_float, default=0.0, help="s of COG mode after phi_G first exceeds 90 deg (default %(default)s)")
    p.add_argument("--torque-limit", type=positive_float, default=ControlParams.torque_limit[0],
                   help="per actuator, N m (default %(default)s)")
    p.add_argument("--physics-dt", type=positive_float, default=1e-3, help="integrator step, s (default %(default)s)")
    p.add_argument("--mu", type=positive_float, default=1.0, help="pivot friction coefficient (default %(default)s)")
    p.add_argument("--plant", default="pinocchio", choices=("pinocchio", "mujoco"),
                   help="pinocchio: the pinned-pivot model (--physics-dt applies); mujoco: floor contact "
                        "with friction --mu, MuJoCo's own step (default %(default)s)")
    p.add_argument("--config", default=None, help="config directory (or its robot.yaml) (default: the package's)")
    p.add_argument("--csv", default=None, help="write the run as CSV here (default: no CSV)")
    p.add_argument("--plot", default=None, help="write a phi_G plot (PNG) here (default: no plot)")
    p.add_argument("--plan", action="store_true",
                   help="run the stored plan of --case (fivebar-plan), made for --mu/--torque-limit/--rate")
    p.add_argument("--plans-file", default=None, help="with --plan: the plans file (default: config/plans.yaml)")
    p.add_argument("--tracking", action="store_true",
                   help="with --plan: run the feedback along the plans stored with them (time-varying LQR, "
                        "control/tracking.py); default: the plans' laws alone")
    p.add_argument("--friction-limit", type=float, default=0.0,
                   help="the floor guard (control/floor_guard.py): the largest |F_t|/F_n the law may ask of the "
                        "floor, in the controller's model, laid over every law run (0: off; default %(default)s)")
    p.add_argument("--normal-force-min", type=float, default=0.0,
                   help="with --friction-limit: the least normal force the law may leave, N (default %(default)s)")
    p.add_argument("--landing-horizon", type=float, default=0.0,
                   help="with --friction-limit and --steps: s, within this of the predicted landing the torque also "
                        "keeps the floor on the next pivot after the impact (control/landing_guard.py); the loop's "
                        "latency plus a period, e.g. 0.01 (0: off; default %(default)s)")
    p.add_argument("--effort-limit", type=float, default=None, metavar="N_M",
                   help="every law's clamp, N m, below the plans' --torque-limit: a driver's effort limit derated "
                        "for its gains' identification error, e.g. 5.97 for 6 N m and 0.5 %% (default: each law's own)")
    p.add_argument("--steps", type=int, default=None,
                   help="roll up to N steps through the cases' next, with the landing impact map "
                        "(default: one step, today's run)")
    p.add_argument("--strip", default=None, help="with --steps: PNG of the configurations along the floor (default: none)")
    p.add_argument("--energy-plot", default=None, help="with --steps: PNG of the energy per step (default: none)")
    p.add_argument("--tick-phase", type=float, default=None,
                   help="with --steps: s, one control grid for the whole run at this phase after the start, the "
                        "landing learnt from the estimate, as the node suite runs (fivebar-trial's reference); "
                        "default: each step's grid starts at its contact instant (the planner's model)")
    p.add_argument("--landing-tolerance", type=float, default=None,
                   help="with --tick-phase: m, the estimator's landing_tolerance (default: 0, the contact itself)")
    g = p.add_argument_group("plant that differs from the controller's model",
                             "The controller keeps its model (--config / --robot); the simulated robot is the plant "
                             "given here: its robot.yaml (masses, inertias, COMs, lengths), motor torque gains, "
                             "joint friction and floor mu (it overrides --mu for the floor; plans keep --mu). "
                             "Encoder offsets, gyro errors and latencies need a sensor model: they act only in the "
                             "mock driver, not offline.")
    g.add_argument("--plant-config", default=None,
                   help="plant directory: robot.yaml and plant.yaml, entries left out nominal (default: none, the "
                        "plant is the controller's model)")
    g.add_argument("--uncertainty", default=None,
                   help="uncertainty file (config/uncertainty.yaml format); with --sample K the plant is its sample K")
    g.add_argument("--set", default="realistic", help="with --uncertainty: the set (default %(default)s)")
    g.add_argument("--sample", type=int, default=None, help="with --uncertainty: the sample index K >= 0")
    g.add_argument("--samples", type=int, default=None,
                   help="with --uncertainty and --steps: run samples 0..M-1 in one process and print, per sample, "
                        "the landings and how it ended, then the fraction that made --steps landings (instead "
                        "of --sample K)")
    g.add_argument("--seed", type=int, default=0, help="with --uncertainty: the seed (default %(default)s)")
    g.add_argument("--write-plant", default=None,
                   help="write the plant (robot.yaml + plant.yaml) to this directory, to re-run it with "
                        "--plant-config (default: not written)")
    g.add_argument("--robot", default=None,
                   help="robot.yaml of the controller's model (default: that of --config, or the package's)")
    return p


def plant_of(args: argparse.Namespace) -> PlantDescription | None:
    """The plant of ``--plant-config`` or ``--uncertainty/--sample/--seed`` (None: the controller's
    model is the plant); :class:`ConfigError` on a bad combination or file, before anything runs."""
    if args.plant_config is not None and args.uncertainty is not None:
        raise ConfigError("--plant-config and --uncertainty both give the plant: use one")
    if (args.uncertainty is None) != (args.sample is None):
        raise ConfigError("--uncertainty FILE and --sample K (or --samples M) go together")
    if args.plant_config is not None:
        return PlantDescription.from_dir(args.plant_config)
    if args.uncertainty is not None:
        return UncertaintySet.from_yaml(args.uncertainty, args.set).sample(args.sample, args.seed)
    return None


def controller_model(args: argparse.Namespace) -> RobotModel:
    """The controller's model: ``--robot`` (a robot.yaml, the cases of the package), else ``--config``'s."""
    if getattr(args, "robot", None) is None:
        return load_model(args.config)
    robot = RobotParams.from_yaml(args.robot)
    return PlantDescription(robot).validate(str(args.robot)).robot_model()


def start_on(plant_cm: CaseModel, q0: np.ndarray) -> np.ndarray:
    """``q0`` with its shape moved onto ``plant_cm``'s closed loop (least squares in the joint angles):
    a shape that closes the model's loop does not close a plant's of other lengths."""
    q = np.array(q0, dtype=float)
    q[:4] = kin.project_to_closure(q[:4], plant_cm.lengths, tol=1e-11)
    return q


def _run_samples(args: argparse.Namespace) -> int:
    """``--samples M``: the multi-step run on each of the uncertainty set's samples 0..M-1 (the
    controller on its model, as ``--sample K`` runs one), in this process."""
    from fivebar_ros.cli.steps import roll_steps, run_samples_cli

    if args.uncertainty is None or args.sample is not None or args.steps is None:
        raise ConfigError("--samples M needs --uncertainty FILE and --steps N, and replaces --sample K")
    if args.samples < 1 or args.plant != "pinocchio" or args.write_plant or args.csv or args.plot:
        raise ConfigError(f"--samples={args.samples!r} must be >= 1, on the pinned plant, without --write-plant, "
                          "--csv or --plot (re-run one sample with --sample K for those)")
    model = controller_model(args)
    uset = UncertaintySet.from_yaml(args.uncertainty, args.set)
    slope = math.radians(args.slope_deg)
    args.quiet = True
    params, q0, qd0 = _law_and_start(args)

    def roll_sample(k: int) -> Any:
        plant = uset.sample(k, args.seed)
        q = start_on(plant.robot_model().case_model(args.case, slope), q0)
        return roll_steps(args, model, params, q, qd0, plant=plant)[0]

    return run_samples_cli(args, roll_sample)


def _law_and_start(args: argparse.Namespace) -> tuple[ControlParams, np.ndarray, np.ndarray]:
    """The run's law (the flags', or with --plan the stored plan) and its start (q0 rad, qd0 rad/s)."""
    params = ControlParams(strategy=args.strategy, kappa=args.kappa, kp=args.kp, kd=args.kd,
                           switch_delay=args.switch_delay,
                           torque_limit=(args.torque_limit, args.torque_limit)).validate()
    if args.plan:
        from fivebar_ros.planning.planner import plan_for_sim

        params = plan_for_sim(args)
    params = params.with_(friction_limit=args.friction_limit, normal_force_min=args.normal_force_min,
                          landing_horizon=args.landing_horizon)
    if args.effort_limit is not None:
        if not (math.isfinite(args.effort_limit) and args.effort_limit > 0.0):
            raise ConfigError(f"--effort-limit={args.effort_limit!r} must be a finite torque > 0 (N m)")
        params = params.with_(torque_limit=tuple(min(float(t), args.effort_limit) for t in params.torque_limit))
    q0 = np.array(args.init_deg) if args.init_deg is not None else PAPER_Q0.copy()
    qd0 = np.zeros(5)
    qd0[4] = math.radians(args.phi_dot0_deg)
    return params, q0, qd0


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (2 on a bad flag or configuration)."""
    args = build_parser().parse_args(argv)

    def run() -> int:
        if args.tracking and not args.plan:
            raise ConfigError("--tracking runs the feedback stored with the plans: it needs --plan")
        if args.samples is not None:
            return _run_samples(args)
        plant = plant_of(args)
        model = controller_model(args)
        slope = math.radians(args.slope_deg)
        case_model = model.case_model(args.case, slope)
        plant_rm = plant.robot_model() if plant is not None else model
        params, q0, qd0 = _law_and_start(args)
        if args.physics_dt > 1.0 / args.rate:
            raise ConfigError(f"--physics-dt {args.physics_dt} s exceeds the control period {1.0 / args.rate} s")
        plant_cm = plant_rm.case_model(args.case, slope)
        if plant is not None:
            q0 = start_on(plant_cm, q0)
            if args.write_plant:
                write_plant_dir(plant, args.write_plant)
                print(f"plant written to {args.write_plant} (re-run: --plant-config {args.write_plant})")
        if args.steps is not None:
            from fivebar_ros.cli.steps import run_steps_cli

            return run_steps_cli(args, model, params, q0, qd0, plant=plant)
        config = SimConfig(rate_hz=args.rate, physics_dt=args.physics_dt, duration=args.duration, mu=args.mu)
        if plant is not None:
            config = plant_config(config, plant)
        if args.plant == "mujoco":
            from fivebar_ros.sim.mujoco_plant import run_mujoco_cli

            log = run_mujoco_cli(args, model, case_model, params, q0, qd0, plant=plant)
        else:
            sim = RollingSimulator(plant_cm, SwitchingController(case_model, params), config)
            log = sim.run(q0, qd0)
        if args.csv:
            write_csv(log, args.csv, torque_gain=config.torque_gain)
        if args.plot:
            from fivebar_ros.trial.plotting import plot_phi_g

            plot_phi_g([(f"case {args.case}, {args.strategy}, kappa {args.kappa:g}", log)], args.plot)
        print(f"case {args.case} strategy {args.strategy} kappa {args.kappa:g}: {log.summary()}")
        return 0

    return run_cli(run)


if __name__ == "__main__":
    sys.exit(main())
