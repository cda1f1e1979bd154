"""``fivebar-plot BAG``: the plots and summary of ``fivebar-trial`` for any bag of the suite's topics.

Works on a bag written by ``fivebar-trial`` and on one recorded with ``ros2 bag record`` on the robot
(MCAP or sqlite3); ROS-free (rosbags). Writes ``phi_g.png``, ``torques.png``, ``shapes.png``,
``summary.json`` and ``summary.txt`` into ``--out`` (default: the directory that holds BAG) and
prints the summary.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fivebar_ros.errors import FivebarError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fivebar-plot",
                                description="The plots and summary of fivebar-trial for any bag of the suite's topics:\n"
                                            "one fivebar-trial wrote, or one recorded with ros2 bag record on the robot\n"
                                            "(MCAP or sqlite3; no ROS needed). Writes phi_g.png, torques.png, shapes.png,\n"
                                            "summary.json and summary.txt into --out and prints the summary.",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="rosbag2 directory (with metadata.yaml)")
    p.add_argument("--out", default=None, help="output directory (default: BAG's parent directory)")
    p.add_argument("--no-plots", action="store_true", help="summary only")
    p.add_argument("--no-offline", action="store_true", help="skip the offline-simulator comparison")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    bag = Path(args.bag)
    if not (bag / "metadata.yaml").is_file():
        print(f"error: {bag} is not a rosbag2 directory (no metadata.yaml)", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else bag.resolve().parent
    from fivebar_ros.trial.report import report, summary_text

    try:
        summary = report(bag, out, plots=not args.no_plots, offline=not args.no_offline)
    except (FivebarError, KeyError, ValueError) as err:
        print(f"error: {bag}: {err}", file=sys.stderr)
        return 1
    print(summary_text(summary), end="")
    print(f"wrote {out}/summary.json, summary.txt" + ("" if args.no_plots else ", phi_g.png, torques.png, shapes.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
