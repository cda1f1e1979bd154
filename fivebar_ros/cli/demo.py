"""``make demo``: the paper's Figs. 6-8 offline, then the kappa 1.0 / 0.8 trials through the node suite.

Writes into ``--out`` (default out/): ``fig6_phi_g.png``, ``fig7_shapes.png``, ``fig8_singularity.png``,
one CSV per kappa (``sim_kappa_<k>.csv``, the ``fivebar-sim`` columns) and ``summary_offline.txt``;
then, unless ``--no-trials`` (or without ROS), ``trial_kappa_<k>/`` per trial: the rosbag2 bag (MCAP),
its plots and summary, as ``fivebar-trial`` writes them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from fivebar_ros.cli.common import load_model, run_cli
from fivebar_ros.control import DEFAULT_COND_LIMIT, ControlParams, SwitchingController
from fivebar_ros.plotting import plot_phi_g, plot_shapes, plot_singularity_map
from fivebar_ros.simulator import RollingSimulator, SimConfig, write_csv
from fivebar_ros.singularity import condition_map

KAPPAS = (1.0, 0.8, 0.1)
#: the trials through the node suite (issue 6): the paper's failing and passing gains
TRIAL_KAPPAS = (1.0, 0.8)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(prog="fivebar-demo", description=__doc__)
    p.add_argument("--out", default="out")
    p.add_argument("--config", default=None)
    p.add_argument("--grid", type=int, default=121)
    p.add_argument("--no-trials", action="store_true", help="offline figures only (no ROS needed)")
    args = p.parse_args(argv)

    def run() -> int:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        model = load_model(args.config).case_model("A")
        runs = []
        lines = ["Offline reproduction of Figs. 6-8 (case A, Sec. 4.1 initial state, 500 Hz control)"]
        for kappa in KAPPAS:
            ctrl = SwitchingController(model, ControlParams(kappa=kappa))
            log = RollingSimulator(model, ctrl, SimConfig(duration=2.0)).run()
            write_csv(log, str(out / f"sim_kappa_{kappa:g}.csv"))
            runs.append((kappa, log))
            lines.append(f"kappa {kappa:>4}: {log.summary()}")
            print(lines[-1], flush=True)
        plot_phi_g([(f"kappa {k:g}", log) for k, log in runs], out / "fig6_phi_g.png")
        plot_shapes([(f"kappa {k:g}", log, model) for k, log in runs], out / "fig7_shapes.png")
        t2, t4, cg, cs = condition_map(model, n=args.grid)
        trajs = [(f"kappa {k:g}", np.asarray(log.q)[:, 1], np.asarray(log.q)[:, 3], np.asarray(log.mode) == "shape")
                 for k, log in runs if k == 0.1]
        plot_singularity_map(t2, t4, cg, cs, DEFAULT_COND_LIMIT, out / "fig8_singularity.png", trajs)
        (out / "summary_offline.txt").write_text("\n".join(lines) + "\n")
        print(f"wrote {out}/fig6_phi_g.png fig7_shapes.png fig8_singularity.png, CSVs and summary_offline.txt")
        if args.no_trials:
            return 0
        try:
            from fivebar_ros.cli import trial
        except ImportError as exc:  # the pip-installed core has no ROS
            print(f"trials through the node suite skipped: {exc} (run make demo in the ROS environment)")
            return 0
        codes = []
        for kappa in TRIAL_KAPPAS:
            print(f"== trial through the node suite, kappa {kappa:g}", flush=True)
            codes.append(trial.main(["--kappa", str(kappa), "--out", str(out / f"trial_kappa_{kappa:g}")]))
        return max(codes)

    return run_cli(run)


if __name__ == "__main__":
    sys.exit(main())
