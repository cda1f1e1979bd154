"""The full turn through the suite on sampled robots: ``python -m fivebar_ros.bench.suite_turn_bench``.

Each sample ``K`` of the uncertainty set is one sim-clock trial of

    fivebar-trial --clock sim --plan --tracking --steps 5 --uncertainty FILE --sample K \\
        --param estimator:closure_tolerance:=0.01 --param controller:friction_limit:=F [--param ...]

replayed without ROS (:func:`fivebar_ros.sim.lockstep.replay`: the mock's robot of the sample with its
sensor errors, noise and latencies, the estimator, the supervisor; the suite's trials match it tick by
tick). The robot is calibrated as the bring-up leaves it (docs/bringup.md): the mock's
``encoder_offsets`` and ``gyro_scale`` cancel the plant's zeros and gyro scale, and with
``--gain-error E`` its ``torque_gains`` are the plant's gains identified within E (uniform, seeded per
sample), as ``fivebar-identify --devices-out`` writes them to the driver's table. A sample succeeds
when the plant lands five times with the floor holding up to the fifth landing (no slip or lift-off of
the pinned pivot's reaction under the applied torque, at the plant's mu). It prints a row per sample
(landings, their times, where the floor failed) and the count with its Wilson 95 % lower bound.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures as cf
import dataclasses
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fivebar_ros.bench import harness
from fivebar_ros.planning.robustness import wilson_lower
from fivebar_ros.resources import config_file

#: landings of a full turn of the pentagon
FULL_TURN = 5
#: the stream of the identified gains' errors (one generator per sample, apart from the set's draws)
GAIN_STREAM = 0x6761696E


@dataclass(frozen=True)
class TurnRun:
    """One sample: its landings' times (s after the release), whether the floor held up to the fifth
    landing (or the run's end), and the first slip or lift-off time (s, None: none)."""

    sample: int
    landings: tuple[float, ...]
    held: bool
    slip_at: float | None
    lift_off_at: float | None

    @property
    def success(self) -> bool:
        """Five landings with the floor holding."""
        return len(self.landings) >= FULL_TURN and self.held


def run_sample(job: tuple[str, int, float, float, float | None, tuple[str, ...]]) -> TurnRun:
    """One replay: (uncertainty file, sample, friction limit, duration s, gain error or None, params)."""
    from fivebar_ros.cli.trial import build_parser, mock_plant_dir, trial_settings
    from fivebar_ros.model.plant_description import PlantDescription
    from fivebar_ros.sim.lockstep import replay
    from fivebar_ros.trial.report import floor_summary
    from fivebar_ros.trial.settings import sim_trial_settings

    uncertainty, k, friction, duration, gain_error, params = job
    args = build_parser().parse_args([
        "--clock", "sim", "--plan", "--tracking", "--steps", str(FULL_TURN), "--uncertainty", uncertainty,
        "--sample", str(k), "--param", "estimator:closure_tolerance:=0.01",
        "--param", f"controller:friction_limit:={friction}", *(a for p in params for a in ("--param", p))])
    with tempfile.TemporaryDirectory() as tmp:
        plant_dir = mock_plant_dir(args, Path(tmp) / "plant")
        assert plant_dir is not None  # (--uncertainty and --sample given)
        plant = PlantDescription.from_dir(plant_dir)
        overrides = trial_settings(args)
        overrides.pop("driver", None)
        calibrated: dict[str, object] = {"plant_config": str(plant_dir),
                                         "encoder_offsets": [-float(v) for v in plant.offsets()],
                                         "gyro_scale": float(plant.gyro_scale)}
        if gain_error is not None:
            rng = np.random.default_rng([0, k, GAIN_STREAM])
            calibrated["torque_gains"] = [float(g) * (1.0 + float(rng.uniform(-gain_error, gain_error)))
                                          for g in plant.gains()]
        overrides["mock_driver"].update(calibrated)
        log = replay(sim_trial_settings(duration, True, None, **overrides))
    landings = tuple(t for t, e in log.events if e == "landed")[:FULL_TURN]
    end = landings[-1] if len(landings) >= FULL_TURN else duration
    floor = floor_summary(log, end, plant.mu)
    slip, lift = floor.get("slip_at"), floor.get("lift_off_at")
    return TurnRun(k, landings, bool(floor.get("held")), None if slip is None else float(slip),  # type: ignore[arg-type]
                   None if lift is None else float(lift))  # type: ignore[arg-type]


NAME = "suite_turn_bench"


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's flags."""
    p = harness.parser(NAME, __doc__)
    p.add_argument("--uncertainty", default=None, help="uncertainty file (default: the package's config/uncertainty.yaml)")
    p.add_argument("--start", type=int, default=0, help="first sample (default %(default)s)")
    p.add_argument("--samples", type=harness.positive(int), default=20, help="samples from --start (default %(default)s)")
    p.add_argument("--friction-limit", type=float, default=0.4, help="the controller's floor guard (default %(default)s)")
    p.add_argument("--gain-error", type=float, default=0.005,
                   help="the motors' gains identified within this fraction (negative: not calibrated; default %(default)s)")
    p.add_argument("--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                   help="more parameters of the trial, e.g. controller:landing_horizon:=0.01 (repeatable)")
    p.add_argument("--duration", type=harness.positive(float), default=6.0, help="s after the release (default %(default)s)")
    p.add_argument("--workers", type=harness.positive(int), default=2, help="processes (default %(default)s)")
    return p


def measure(args: argparse.Namespace) -> dict[str, object]:
    """Run the samples, print a row each and the count."""
    uncertainty = args.uncertainty or str(config_file("uncertainty.yaml"))
    gain_error = args.gain_error if args.gain_error >= 0.0 else None
    jobs = [(uncertainty, k, args.friction_limit, args.duration, gain_error, tuple(args.param))
            for k in range(args.start, args.start + args.samples)]
    t0 = time.perf_counter()
    with cf.ProcessPoolExecutor(args.workers) as ex:
        runs = list(ex.map(run_sample, jobs))
    for r in runs:
        floor = ("held" if r.held else f"slip at {r.slip_at:.4f} s" if r.slip_at is not None
                 else f"lift-off at {r.lift_off_at:.4f} s" if r.lift_off_at is not None else "failed")
        print(f"sample {r.sample:4d}: {len(r.landings)} landings {[round(t, 3) for t in r.landings]}, floor {floor}")
    ok = sum(r.success for r in runs)
    landings = collections.Counter(len(r.landings) for r in runs)
    print(f"full turn with the floor held: {ok}/{len(runs)} (Wilson 95 % lower {wilson_lower(ok, len(runs)):.3f}); "
          f"landings {dict(sorted(landings.items()))}; params {args.param or '-'}; "
          f"{time.perf_counter() - t0:.0f} s")
    return {"successes": ok, "runs": len(runs), "wilson_lower_95": wilson_lower(ok, len(runs)),
            "landings": {str(k): v for k, v in sorted(landings.items())},
            "samples": [{**dataclasses.asdict(r), "success": r.success} for r in runs]}


def main(argv: list[str] | None = None) -> int:
    """Print the figures (and with ``--json PATH`` write them)."""
    return harness.run(NAME, build_parser(), measure, argv)


if __name__ == "__main__":
    raise SystemExit(main())
