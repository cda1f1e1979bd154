"""``python -m fivebar_ros.bench``: run every benchmark module that is present, one after another."""

from __future__ import annotations

import importlib
import sys

MODULES = ("core_bench", "estimator_bench", "controller_bench", "executor_bench", "driver_bench", "mock_bench", "reaction_bench",
           "trial_bench", "mujoco_bench", "robustness_bench", "replay_bench")


def main() -> int:
    """Run the benchmarks; a missing optional one (e.g. no rclpy) is reported, not fatal."""
    for name in MODULES:
        try:
            module = importlib.import_module(f"fivebar_ros.bench.{name}")
        except ModuleNotFoundError as exc:
            print(f"[{name}] skipped: {exc}")
            continue
        print(f"== {name}", flush=True)
        module.main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
