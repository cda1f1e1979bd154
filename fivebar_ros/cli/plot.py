"""``fivebar-plot BAG``: the plots and summary of ``fivebar-trial`` for any bag of the suite's topics.

Works on a bag written by ``fivebar-trial`` and on one recorded with ``ros2 bag record`` on the robot
(MCAP or sqlite3); ROS-free (rosbags). Writes ``phi_g.png``, ``torques.png``, ``shapes.png``,
``summary.json`` and ``summary.txt`` into ``--out`` (default: the directory that holds BAG) and
prints the summary.

``fivebar-plot LOG`` with a raw CAN log of the driver (its ``can_log``: .blf, .asc, candump .log)
decodes the received frames through the device table (``--devices``; fivebar_ros/can/log_decode.py)
into the joint states and gyro rates the driver published and writes ``joints.png``, ``gyro.png``,
``summary.json`` and ``summary.txt``: what was on the bus, without ROS or a bag.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fivebar_ros.errors import FivebarError

if TYPE_CHECKING:  # python-can and matplotlib load only when a log is plotted
    from fivebar_ros.can.log_decode import DecodedLog


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fivebar-plot",
                                description="The plots and summary of fivebar-trial for any bag of the suite's topics:\n"
                                            "one fivebar-trial wrote, or one recorded with ros2 bag record on the robot\n"
                                            "(MCAP or sqlite3; no ROS needed). Writes phi_g.png, torques.png, shapes.png,\n"
                                            "summary.json and summary.txt into --out and prints the summary.",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="rosbag2 directory (with metadata.yaml), or a raw CAN log of the driver "
                               "(.blf, .asc, candump .log)")
    p.add_argument("--devices", default=None,
                   help="with a CAN log: the device table it was recorded with (default: config/devices.yaml)")
    p.add_argument("--out", default=None, help="output directory (default: BAG's parent directory)")
    p.add_argument("--no-plots", action="store_true", help="summary only")
    p.add_argument("--no-offline", action="store_true", help="skip the offline-simulator comparison")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    bag = Path(args.bag)
    from fivebar_ros.can.log_decode import is_can_log

    if is_can_log(bag):
        return _plot_can_log(bag, args)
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


def _plot_can_log(path: Path, args: argparse.Namespace) -> int:
    """fivebar-plot LOG: decode, summarise, plot (module docstring); 1 with the reason on bad input."""
    from fivebar_ros.can.devices import load_device_table
    from fivebar_ros.can.log_decode import decode_log

    out = Path(args.out) if args.out else path.resolve().parent
    try:
        log = decode_log(path, load_device_table(args.devices))
    except FivebarError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    summary = can_log_summary(log)
    out.mkdir(parents=True, exist_ok=True)
    if not args.no_plots:
        plot_can_log(log, out)
    text = can_log_text(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    (out / "summary.txt").write_text(text, encoding="utf-8")
    print(text, end="")
    print(f"wrote {out}/summary.json, summary.txt" + ("" if args.no_plots else ", joints.png, gyro.png"))
    return 0


def _rate(t: np.ndarray) -> float | None:
    """Hz, the mean sample rate of stamps ``t`` (s), None below two samples."""
    return float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else None


def can_log_summary(log: DecodedLog) -> dict[str, Any]:
    """Frame counts, sample counts and rates (Hz), and per joint the position range (rad) and the
    largest |velocity| (rad/s) and |effort| (N m, None without a torque sensor); the gyro's largest |rate|."""
    joints: dict[str, Any] = {}
    for i, name in enumerate(log.joints):
        eff = log.effort[:, i]
        joints[name] = {
            "position_min": float(np.min(log.position[:, i])), "position_max": float(np.max(log.position[:, i])),
            "velocity_abs_max": float(np.max(np.abs(log.velocity[:, i]))),
            "effort_abs_max": float(np.nanmax(np.abs(eff))) if np.isfinite(eff).any() else None,
        } if len(eff) else {}
    return {"source": log.source, "frames": dict(log.counts), "duration": log.duration,
            "joint_samples": len(log.joint_t), "joint_rate_hz": _rate(log.joint_t),
            "gyro_samples": len(log.gyro_t), "gyro_rate_hz": _rate(log.gyro_t),
            "gyro_link": log.gyro_link,
            "gyro_abs_max": float(np.max(np.abs(log.gyro))) if len(log.gyro) else None, "joints": joints}


def can_log_text(summary: dict[str, Any]) -> str:
    """The summary as text."""
    def hz(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f} Hz"

    lines = [f"CAN log {summary['source']}: {summary['duration']:.3f} s, frames "
             + ", ".join(f"{k} {v}" for k, v in summary["frames"].items()),
             f"joint samples {summary['joint_samples']} ({hz(summary['joint_rate_hz'])}), "
             f"gyro samples {summary['gyro_samples']} ({hz(summary['gyro_rate_hz'])})"]
    for name, j in summary["joints"].items():
        if j:
            eff = "-" if j["effort_abs_max"] is None else f"{j['effort_abs_max']:.3f} N m"
            lines.append(f"  {name}: position {j['position_min']:.4f} .. {j['position_max']:.4f} rad, "
                         f"|velocity| <= {j['velocity_abs_max']:.3f} rad/s, |effort| <= {eff}")
    if summary["gyro_abs_max"] is not None:
        lines.append(f"  gyro ({summary['gyro_link']}): |rate| <= {summary['gyro_abs_max']:.4f} rad/s")
    return "\n".join(lines) + "\n"


def plot_can_log(log: DecodedLog, out: Path) -> None:
    """joints.png (positions, velocities, efforts over time) and gyro.png (the rate) into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = min([a[0] for a in (log.joint_t, log.gyro_t) if len(a)])
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for ax, values, label in zip(axes, (log.position, log.velocity, log.effort),
                                 ("position [rad]", "velocity [rad/s]", "effort [N m]"), strict=True):
        for i, name in enumerate(log.joints):
            if np.isfinite(values[:, i]).any():
                ax.plot(log.joint_t - t0, values[:, i], lw=0.8, label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    axes[-1].set_xlabel(f"time [s] from the log's first sample ({log.source})")
    fig.tight_layout()
    fig.savefig(out / "joints.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(log.gyro_t - t0, log.gyro, lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"gyro rate about {log.gyro_link} z [rad/s]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "gyro.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
