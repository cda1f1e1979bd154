"""``fivebar-sim``: one offline rolling simulation (Sec. 4), as CSV and/or a phi_G plot.

Defaults are Sec. 4.1's: case (A), shape (288, 108, 72, 72) deg, phi 20 deg, phi_dot 68 deg/s,
switching strategy with kappa 0.8. Angles on the command line are degrees (flags say ``_deg``);
everything written is SI (rad, s, N m).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from fivebar_ros.cli.common import finite_float, floats_deg, load_model, positive_float, run_cli
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.errors import ConfigError
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, write_csv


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
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (2 on a bad flag or configuration)."""
    args = build_parser().parse_args(argv)

    def run() -> int:
        model = load_model(args.config)
        case_model = model.case_model(args.case, math.radians(args.slope_deg))
        params = ControlParams(strategy="passive" if args.strategy == "passive" else args.strategy,
                               kappa=args.kappa, kp=args.kp, kd=args.kd, switch_delay=args.switch_delay,
                               torque_limit=(args.torque_limit, args.torque_limit)).validate()
        if args.plan:
            from fivebar_ros.planning.planner import plan_for_sim

            params = plan_for_sim(args)
        q0 = np.array(args.init_deg) if args.init_deg is not None else PAPER_Q0.copy()
        qd0 = np.zeros(5)
        qd0[4] = math.radians(args.phi_dot0_deg)
        if args.physics_dt > 1.0 / args.rate:
            raise ConfigError(f"--physics-dt {args.physics_dt} s exceeds the control period {1.0 / args.rate} s")
        if args.steps is not None:
            from fivebar_ros.cli.steps import run_steps_cli

            return run_steps_cli(args, model, params, q0, qd0)
        if args.plant == "mujoco":
            from fivebar_ros.sim.mujoco_plant import run_mujoco_cli

            log = run_mujoco_cli(args, model, case_model, params, q0, qd0)
        else:
            sim = RollingSimulator(case_model, SwitchingController(case_model, params),
                                   SimConfig(rate_hz=args.rate, physics_dt=args.physics_dt, duration=args.duration,
                                             mu=args.mu))
            log = sim.run(q0, qd0)
        if args.csv:
            write_csv(log, args.csv)
        if args.plot:
            from fivebar_ros.trial.plotting import plot_phi_g

            plot_phi_g([(f"case {args.case}, {args.strategy}, kappa {args.kappa:g}", log)], args.plot)
        print(f"case {args.case} strategy {args.strategy} kappa {args.kappa:g}: {log.summary()}")
        return 0

    return run_cli(run)


if __name__ == "__main__":
    sys.exit(main())
