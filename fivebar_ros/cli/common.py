"""Argument helpers shared by the ROS-free command-line tools."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path

from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import FivebarError

#: exit code of a bad flag or configuration (argparse's convention)
EXIT_USAGE = 2


def floats_deg(text: str, n: int) -> list[float]:
    """Parse ``n`` comma-separated degrees into radians (argparse type)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: expected {n} finite comma-separated numbers (deg)")
    return [math.radians(v) for v in vals]


def finite_float(text: str) -> float:
    """A finite float (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return value


def positive_float(text: str) -> float:
    """A finite float > 0 (argparse type)."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def load_model(config: str | None) -> RobotModel:
    """The robot model from ``--config`` (a directory, or its robot.yaml) or the package's config."""
    if config is None:
        return RobotModel.load()
    path = Path(config)
    return RobotModel.load(path.parent if path.is_file() else path)


def run_cli(main: Callable[[], int]) -> int:
    """Run ``main``; a :class:`FivebarError` becomes a one-line message and exit code 2."""
    try:
        return main()
    except FivebarError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
