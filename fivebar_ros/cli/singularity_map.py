"""``fivebar-singularity-map``: Fig. 8, the singular configurations over (theta2, theta4).

Areas: (a) cond(M_G) above the limit, (b) cond(M_S) above it, (c) shapes that cannot close. With
``--kappa`` the trajectory of the default Sec. 4.1 switching run is drawn on it (x: the switch).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from fivebar_ros.cli.common import finite_float, load_model, positive_float, run_cli
from fivebar_ros.control.law import DEFAULT_COND_LIMIT, ControlParams, SwitchingController
from fivebar_ros.sim.simulator import RollingSimulator, SimConfig
from fivebar_ros.control.singularity import condition_map


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags."""
    p = argparse.ArgumentParser(prog="fivebar-singularity-map",
                                description="Fig. 8: condition numbers of M_G and M_S over (theta2, theta4), the "
                                            "singular areas (a), (b), (c) and a switching run's trajectory.")
    p.add_argument("--case", default="A", help="contact case of config/cases.yaml (default %(default)s)")
    p.add_argument("--grid", type=int, default=121, help="points per axis (default %(default)s)")
    p.add_argument("--cond-limit", type=positive_float, default=DEFAULT_COND_LIMIT,
                   help="condition number above which a configuration is singular (default %(default)s, Sec. 4.3)")
    p.add_argument("--kappa", type=finite_float, default=0.1,
                   help="kappa of the switching run whose trajectory is drawn (default %(default)s)")
    p.add_argument("--no-trajectory", action="store_true", help="the map alone, no run drawn on it")
    p.add_argument("--config", default=None, help="config directory or its robot.yaml (default: the package's)")
    p.add_argument("--out", default="fig8_singularity.png", help="PNG path (default %(default)s)")
    p.add_argument("--npz", default=None, help="also save the grid (rad) and condition numbers here (default: not saved)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit code 2 on a bad flag or configuration."""
    args = build_parser().parse_args(argv)

    def run() -> int:
        from fivebar_ros.trial.plotting import plot_singularity_map

        if args.grid < 3:
            raise SystemExit("error: --grid must be >= 3")
        model = load_model(args.config).case_model(args.case)
        t2, t4, cg, cs = condition_map(model, n=args.grid)
        trajs = []
        if not args.no_trajectory:
            ctrl = SwitchingController(model, ControlParams(kappa=args.kappa))
            log = RollingSimulator(model, ctrl, SimConfig(duration=1.5)).run()
            q = np.asarray(log.q)
            trajs.append((f"kappa {args.kappa:g}", q[:, 1], q[:, 3], np.asarray(log.mode) == "shape"))
        plot_singularity_map(t2, t4, cg, cs, args.cond_limit, args.out, trajs)
        if args.npz:
            np.savez(args.npz, theta2=t2, theta4=t4, cond_g=cg, cond_s=cs)
        closed = np.isfinite(cg)
        print(f"case {args.case}: {args.grid}x{args.grid} grid, closes at {closed.mean():.1%} of points; "
              f"cond(M_G) > {args.cond_limit:g} at {(cg[closed] > args.cond_limit).mean():.1%}, "
              f"cond(M_S) > {args.cond_limit:g} at {(cs[closed] > args.cond_limit).mean():.1%} of closing points; "
              f"wrote {args.out}")
        return 0

    return run_cli(run)


if __name__ == "__main__":
    sys.exit(main())
