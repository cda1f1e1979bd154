"""``fivebar-trial``: one rolling trial with the node suite as processes, recorded and reported.

The trial itself (processes, recorder, sequence, clocks) is :mod:`fivebar_ros.trial.runner`; this
module maps the flags onto it. It imports rclpy (lazily): it needs the colcon build.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from fivebar_ros.control.law import STRATEGIES
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.topics import NODE_CONTROLLER, NODE_DRIVER, NODE_ESTIMATOR, NODE_MOCK_DRIVER
from fivebar_ros.trial.runner import CLOCKS, Trial, default_domain_id, log
from fivebar_ros.trial.settings import SUITES


def trial_settings(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The ``-p`` overrides the flags ask for, per node."""
    ov: dict[str, dict[str, Any]] = {NODE_CONTROLLER: {}, NODE_MOCK_DRIVER: {}, NODE_ESTIMATOR: {}, NODE_DRIVER: {}}
    if args.kappa is not None:
        ov[NODE_CONTROLLER]["kappa"] = float(args.kappa)
    if args.strategy is not None:
        ov[NODE_CONTROLLER]["strategy"] = args.strategy
    if args.case is not None:
        ov[NODE_MOCK_DRIVER]["contact_case"] = args.case
        ov[NODE_ESTIMATOR]["contact_case"] = args.case
    if args.steps is not None:
        ov[NODE_CONTROLLER]["steps"] = int(args.steps)
    if args.plan:
        # the plans are made for a 1 kHz law: the controller at 1 kHz, and on the sim clock (one cycle
        # per sample) the mock's sensors too
        from fivebar_ros.control.plans import DEFAULT_RATE_HZ, default_plans_path

        ov[NODE_CONTROLLER]["plan_file"] = str(Path(args.plans_file or default_plans_path()).resolve())
        ov[NODE_CONTROLLER]["rate_hz"] = DEFAULT_RATE_HZ
        ov[NODE_MOCK_DRIVER]["publish_rate_hz"] = DEFAULT_RATE_HZ
    if args.tracking:
        ov[NODE_CONTROLLER]["tracking"] = True
    if args.slope_deg is not None:
        ov[NODE_MOCK_DRIVER]["slope"] = math.radians(args.slope_deg)
        ov[NODE_CONTROLLER]["slope"] = math.radians(args.slope_deg)  # the law's model of the floor
    for item in args.param or []:
        try:
            node, rest = item.split(":", 1)
            name, value = rest.split(":=", 1)
        except ValueError:
            raise SystemExit(f"--param {item!r}: expected NODE:NAME:=VALUE") from None
        import yaml

        ov.setdefault(node, {})[name] = yaml.safe_load(value)
    return ov


#: the subdirectory of a trial's output that holds the mock's plant (``--plant-config``, ``--uncertainty``)
PLANT_SUBDIR = "plant"


def mock_plant_dir(args: argparse.Namespace, out: Path) -> Path | None:
    """The mock's plant of ``--plant-config DIR`` or ``--uncertainty FILE --sample K`` (``--set``,
    ``--seed``), written into ``out/plant`` (so that the trial can be re-run and checked from its own
    output), or None (the controller's model is the plant). Creates ``out``. Raises
    :class:`~fivebar_ros.errors.ConfigError` on a bad combination or file, before anything is written."""
    from fivebar_ros.model.plant_description import PlantDescription, UncertaintySet, write_plant_dir

    if args.plant_config is not None and args.uncertainty is not None:
        raise ConfigError("--plant-config and --uncertainty both give the mock's plant: use one")
    if (args.uncertainty is None) != (args.sample is None):
        raise ConfigError("--uncertainty FILE and --sample K go together")
    if args.robot and (args.plant_config is not None or args.uncertainty is not None):
        raise ConfigError("--plant-config and --uncertainty set the mock's plant (not with --robot)")
    plant = None
    if args.plant_config is not None:
        plant = PlantDescription.from_dir(args.plant_config)
    elif args.uncertainty is not None:
        if args.sample < 0:
            raise ConfigError(f"--sample={args.sample!r} must be >= 0")
        plant = UncertaintySet.from_yaml(args.uncertainty, args.set).sample(args.sample, args.seed)
    out.mkdir(parents=True, exist_ok=True)
    if plant is None:
        return None
    path = out / PLANT_SUBDIR
    write_plant_dir(plant, path)
    return path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fivebar-trial",
        description="One rolling trial with the node suite as processes (mock_driver or, with --robot, the "
                    "driver; estimator; controller), recorded as a rosbag2 bag (MCAP) and reported: phi_G, "
                    "torques and shapes plots, summary.txt/json with REPRODUCED or NOT REPRODUCED against the "
                    "offline run of the same settings.",
        epilog="--clock sim (default) runs on simulated time in lockstep: deterministic on any machine. "
               "DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).")
    p.add_argument("--kappa", type=float, default=None, help="controller kappa (default: the params file's)")
    p.add_argument("--strategy", choices=STRATEGIES, default=None, help="controller strategy (default: the params file's)")
    p.add_argument("--plan", action="store_true",
                   help="run the stored plans (fivebar-plan): each planned case's law settings, at 1 kHz")
    p.add_argument("--plans-file", default=None, help="with --plan: the plans file (default: config/plans.yaml)")
    p.add_argument("--tracking", action="store_true",
                   help="with --plan: the feedback stored with the plans (the controller's tracking)")
    p.add_argument("--steps", type=int, default=None,
                   help="rolling steps: the controller carries on after each landing, up to N (default: the "
                        "params file's, 1: HOLD after the first landing)")
    p.add_argument("--duration", type=float, default=1.5, help="s recorded after t = 0 (default %(default)s)")
    p.add_argument("--out", default=None, help="output directory (default out/trial_<time>)")
    p.add_argument("--robot", action="store_true", help="the real driver, no simulator")
    p.add_argument("--case", default=None, help="initial contact case (default: the params file's, A)")
    p.add_argument("--slope-deg", type=float, default=None, help="floor slope in deg, mock only (default: the params file's)")
    p.add_argument("--plant-config", default=None,
                   help="mock only: the mock's plant, a directory (robot.yaml, plant.yaml) that differs from the "
                        "controller's model (fivebar-sim --write-plant); copied into OUT/plant")
    p.add_argument("--uncertainty", default=None,
                   help="mock only: an uncertainty file (config/uncertainty.yaml format); with --sample K the "
                        "mock's plant is its sample K, written to OUT/plant (re-run: --plant-config OUT/plant)")
    p.add_argument("--set", default="realistic", help="with --uncertainty: the set (default %(default)s)")
    p.add_argument("--sample", type=int, default=None, help="with --uncertainty: the sample index K >= 0")
    p.add_argument("--seed", type=int, default=0, help="with --uncertainty: the seed (default %(default)s)")
    p.add_argument("--params-file", default=None, help="params file (default config/params.yaml)")
    p.add_argument("--param", action="append", metavar="NODE:NAME:=VALUE", help="extra -p override (repeat)")
    p.add_argument("--clock", choices=CLOCKS, default="sim",
                   help="sim: simulated time in lockstep, deterministic (mock only); wall: the wall clock, as on "
                        "the robot (default %(default)s; --robot implies wall)")
    p.add_argument("--suite", choices=SUITES, default="separate",
                   help="separate: a process per node (default); composed: driver, estimator and controller on one "
                        "real-time loop in the robot executable (docs/realtime.md)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID if set, else one from the pid)")
    p.add_argument("--ready-timeout", type=float, default=60.0, help="s of wall time to wait for the suite to come up (default %(default)s)")
    p.add_argument("--no-plots", action="store_true", help="summary only")
    p.add_argument("--no-offline", action="store_true", help="skip the offline-simulator comparison")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--no-realtime", action="store_true", help="no SCHED_FIFO for the mock driver's clock")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        print("error: --duration must be > 0", file=sys.stderr)
        return 2
    if args.robot and args.slope_deg is not None:
        print("error: --slope-deg is a simulator setting (not with --robot)", file=sys.stderr)
        return 2
    if args.tracking and not args.plan:
        print("error: --tracking runs the feedback stored with the plans: it needs --plan", file=sys.stderr)
        return 2
    out = Path(args.out or f"out/trial_{time.strftime('%Y%m%d_%H%M%S')}")
    try:
        plant_dir = mock_plant_dir(args, out)
    except FivebarError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    overrides = trial_settings(args)
    if plant_dir is not None:
        overrides[NODE_MOCK_DRIVER]["plant_config"] = str(plant_dir.resolve())
    if args.robot:
        overrides.pop(NODE_MOCK_DRIVER, None)
    else:
        overrides.pop(NODE_DRIVER, None)
    clock = "wall" if args.robot else args.clock
    trial = Trial(out, robot=args.robot, params_file=Path(args.params_file) if args.params_file else None,
                  overrides=overrides, domain_id=args.domain_id if args.domain_id is not None else default_domain_id(),
                  quiet=args.quiet, realtime=not args.no_realtime, clock=clock, suite=args.suite)
    code = 0
    bag = None
    try:
        trial.start()
        trial.bring_up(args.ready_timeout)
        trial.note_settings(args.duration, args.case or "A")
        trial.go()
        end = trial.run_for(args.duration)
        trial.meta["end"] = end
    except (RuntimeError, TimeoutError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        code = 130
    finally:
        bag = trial.finish()
    if bag is None:
        return code or 1
    from fivebar_ros.trial.report import report, summary_text

    summary = report(bag, out, extra={"processes": trial.exit_codes, "end": trial.meta.get("end"),
                                      "cpu": trial.meta.get("cpu")},
                     plots=not args.no_plots, offline=not args.no_offline)
    print(summary_text(summary), end="")
    log(f"wrote {out}/summary.json, summary.txt" + ("" if args.no_plots else ", phi_g.png, torques.png, shapes.png"))
    return code


if __name__ == "__main__":
    sys.exit(main())
