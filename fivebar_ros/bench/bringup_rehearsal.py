"""Bring-up rehearsal over the uncertainty set: does the identified model hold the full turn better?

For each sample K of the set (``--samples``, ``--seed``; the first ``--samples`` of them), ROS-free:

1. the plant is drawn and written as a plant directory (``fivebar-sim --write-plant``'s format);
2. the excitation files run on it offline (``fivebar-identify --simulate-plant``), 20 s each;
3. ``fivebar-calibrate`` on those recordings (encoder sweep pooled, gyro at rest on the first), then
   ``fivebar-identify --devices`` with the scale reading ``SCALE_ERROR`` off the plant's mass;
4. the stored plans with their feedback roll the full turn on the true plant (the pinned plant, the
   plant's floor mu, torque gains and joint friction) three times: the controller on the nominal
   model; on the identified one (``fivebar-sim --plan --tracking --steps 5 --robot
   identified/robot.yaml``); and on the identified one with the motors' identified gains in the
   driver (``fivebar-identify --devices-out``: each command divided by its gain, so the plant's
   effective gain is its own over the identified one), the effort limit derated by the gains' error
   bound (6 N m x (1 - :data:`GAIN_ERROR_BOUND`)). ``--friction-limit`` sets the controller's
   floor guard in all three. A full turn is the set's success (planning.robustness): five landings
   and no motor applying more than 6 N m (the torque sent times the plant's gain).

It prints a line per sample (landings and how each run ended, the identification's mass and gain
errors) and the totals: full turns and landings per controller model, and the samples whose
landings changed. ``--out DIR`` keeps each sample's plant, recordings and identified description and
writes ``runs.csv``. Figures only; nothing here is a timed assertion. It is a study of about half
an hour for 60 samples, not one of the timed benchmarks ``make bench`` runs (harness.CATALOG).
docs/bringup.md step 8 has the measured figures.

Run: ``python -m fivebar_ros.bench.bringup_rehearsal --excitation A.yaml A_payload.yaml B.yaml
[--samples 60] [--seed 0] [--workers 2] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import csv
import io
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from fivebar_ros.cli import calibrate as calibrate_cli
from fivebar_ros.cli import identify as identify_cli
from fivebar_ros.cli import sim as sim_cli
from fivebar_ros.cli.steps import roll_steps
from fivebar_ros.model.plant_description import UncertaintySet, write_plant_dir
from fivebar_ros.model.robot import RobotParams
from fivebar_ros.planning.robustness import SET_TORQUE_LIMIT

#: kg: the scale the robot is weighed on reads this much over its mass (torque data cannot see it)
SCALE_ERROR = 0.002
#: the identified gains' error bound the driver's effort limit is derated by in the third run (the
#: identification's largest error over 60 sampled robots was 0.41 %, docs/bringup.md)
GAIN_ERROR_BOUND = 0.005
#: the full turn's run, as docs/planner.md rolls it
RUN_FLAGS = ("--plan", "--tracking", "--steps", "5", "--mu", "0.6", "--torque-limit", "6", "--rate", "1000",
             "--duration", "8")
STEPS = 5


@dataclass
class SampleRow:
    """One sample's rehearsal: landings and ends per controller model, identification errors."""

    sample: int
    landings_nominal: int
    end_nominal: str
    landings_identified: int
    end_identified: str
    mass_error: float  # relative
    gain_error: tuple[float, float]  # relative, per motor
    #: the identified model with the identified gains in the driver (-1, "": not run)
    landings_calibrated: int = -1
    end_calibrated: str = ""


def _full_turn(plant_dir: Path, robot: Path | None, friction_limit: float = 0.0,
               effort_limit: float | None = None) -> tuple[int, str]:
    """The stored full turn with feedback on the plant of ``plant_dir``, the controller on ``robot``
    (None: the nominal model) with its floor guard at ``friction_limit`` (0: off) and its clamp at
    ``effort_limit`` (N m; None: the plans' 6): (landings, how it ended)."""
    clamp = [] if effort_limit is None else ["--effort-limit", str(effort_limit)]
    args = sim_cli.build_parser().parse_args([*RUN_FLAGS, "--plant-config", str(plant_dir), *clamp,
                                              "--friction-limit", str(friction_limit),
                                              *(["--robot", str(robot)] if robot is not None else [])])
    args.quiet = True
    model = sim_cli.controller_model(args)
    plant = sim_cli.plant_of(args)
    assert plant is not None
    with contextlib.redirect_stdout(io.StringIO()):  # the runner's per-step lines: the row says it
        params, q0, qd0 = sim_cli._law_and_start(args)
        q = sim_cli.start_on(plant.robot_model().case_model(args.case), q0)
        result, _ = roll_steps(args, model, params, q, qd0, plant=plant)
    landed = sum(s.end == "landed" for s in result.steps)
    failed = next((s for s in result.steps if s.end != "landed"), None)
    if failed is None and landed == STEPS:
        # the set's success rule (planning.robustness.classify_roll): no motor applies more than the
        # bound (the torque sent times the plant's gain), clamping allowed
        peak = max(float(np.max(np.abs(np.asarray(s.log.torque, dtype=float)) * plant.gains()))
                   for s in result.segments if len(s.log.torque))
        return landed, "full turn" if peak <= SET_TORQUE_LIMIT + 1e-9 else f"torque: {peak:.3f} N m applied"
    return landed, f"step {failed.step} ({failed.case}): {failed.end}" if failed is not None else result.end


def rehearse(sample: int, seed: int, set_name: str, excitation: list[str], out: Path,
             friction_limit: float = 0.0) -> SampleRow:
    """Steps 1-4 of the module docstring for one sample, in ``out``."""
    desc = UncertaintySet.from_yaml(name=set_name).sample(sample, seed)
    plant_dir = write_plant_dir(desc, out / "plant")
    bags = out / "bags"
    quiet = contextlib.redirect_stdout(io.StringIO())
    with quiet:
        if identify_cli.main(["--simulate-plant", str(plant_dir), "--excitation", *excitation,
                              "--record", str(bags), "--duration", "20"]) != 0:
            raise RuntimeError(f"sample {sample}: the excitations did not run")
        recs = [str(bags / f"{Path(e).stem}_{i}") for i, e in enumerate(excitation)]
        cal = out / "devices_cal.yaml"
        if calibrate_cli.main(["--sweep", *recs, "--gyro", recs[0], "--out", str(cal)]) != 0:
            raise RuntimeError(f"sample {sample}: calibration failed")
        ident = out / "identified"
        mass = desc.robot.total_mass + SCALE_ERROR
        if identify_cli.main([*recs, "--excitation", *excitation, "--devices", str(cal),
                              "--total-mass", f"{mass:.4f}", "--out", str(ident)]) != 0:
            raise RuntimeError(f"sample {sample}: identification failed")
    robot = RobotParams.from_yaml(ident / "robot.yaml")
    act = yaml.safe_load((ident / "actuators.yaml").read_text(encoding="utf-8"))
    found = np.array([act["torque_gain"][j]["gain"] for j in robot.actuated_joints])
    gains = found / desc.gains() - 1.0
    nominal = _full_turn(plant_dir, None, friction_limit)
    identified = _full_turn(plant_dir, ident / "robot.yaml", friction_limit)
    # through a driver that divides by the identified gains, each motor's gain is the plant's over it
    through = replace(desc, torque_gain={j: float(g / f) for j, g, f in zip(robot.actuated_joints, desc.gains(), found,
                                                                            strict=True)})
    calibrated = _full_turn(write_plant_dir(through, out / "plant_through_driver"), ident / "robot.yaml",
                            friction_limit, SET_TORQUE_LIMIT * (1.0 - GAIN_ERROR_BOUND))
    return SampleRow(sample, nominal[0], nominal[1], identified[0], identified[1],
                     robot.total_mass / desc.robot.total_mass - 1.0, (float(gains[0]), float(gains[1])),
                     calibrated[0], calibrated[1])


def _task(job: tuple[int, int, str, list[str], str | None, float]) -> SampleRow:
    sample, seed, set_name, excitation, out, friction_limit = job
    if out is not None:
        d = Path(out) / f"sample_{sample:03d}"
        d.mkdir(parents=True, exist_ok=True)
        return rehearse(sample, seed, set_name, excitation, d, friction_limit)
    with tempfile.TemporaryDirectory(prefix="fivebar-bringup-") as tmp:
        return rehearse(sample, seed, set_name, excitation, Path(tmp), friction_limit)


def summary(rows: list[SampleRow]) -> list[str]:
    """The totals' lines: full turns and landings per controller model, the samples that changed."""
    full = {m: [r.sample for r in rows if getattr(r, f"end_{m}") == "full turn"] for m in ("nominal", "identified")}
    landings = {m: sum(getattr(r, f"landings_{m}") for r in rows) for m in ("nominal", "identified")}
    changed = [(r.sample, r.landings_nominal, r.landings_identified) for r in rows
               if r.landings_identified != r.landings_nominal]
    lines = [f"{len(rows)} samples: full turns, controller on the nominal model {len(full['nominal'])} "
             f"{full['nominal']}, on the identified model {len(full['identified'])} {full['identified']}",
             f"landings in all: nominal {landings['nominal']}, identified {landings['identified']}",
             f"samples whose landings changed (sample, nominal, identified): {changed}"]
    ran = [r for r in rows if r.landings_calibrated >= 0]
    if ran:
        cal = [r.sample for r in ran if r.end_calibrated == "full turn"]
        lines.append(f"with the identified gains in the driver: full turns {len(cal)} of {len(ran)} {cal}, landings "
                     f"{sum(r.landings_calibrated for r in ran)}")
    return lines


def main(argv: list[str] | None = None) -> int:
    """The bench's command line (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m fivebar_ros.bench.bringup_rehearsal", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--excitation", nargs="+", required=True,
                   help="excitation files (fivebar-identify --design), one run each; the first is the gyro's rest")
    p.add_argument("--samples", type=int, default=60, help="samples 0..N-1 of the set (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="the set's seed (default %(default)s)")
    p.add_argument("--set", default="realistic", help="set of config/uncertainty.yaml (default %(default)s)")
    p.add_argument("--workers", type=int, default=1, help="processes (default %(default)s)")
    p.add_argument("--out", default=None, help="keep every sample's files here and write runs.csv")
    p.add_argument("--friction-limit", type=float, default=0.0,
                   help="the controller's floor guard in every run (default %(default)s: off)")
    args = p.parse_args(argv)
    excitation = [str(Path(e).resolve()) for e in args.excitation]
    jobs = [(k, args.seed, args.set, excitation, args.out, args.friction_limit) for k in range(args.samples)]
    rows: list[SampleRow] = []
    with cf.ProcessPoolExecutor(max_workers=args.workers) as pool:
        for row in pool.map(_task, jobs):
            rows.append(row)
            print(f"sample {row.sample}: nominal {row.landings_nominal} ({row.end_nominal}), identified "
                  f"{row.landings_identified} ({row.end_identified}), identified with its gains in the driver "
                  f"{row.landings_calibrated} ({row.end_calibrated}); mass {100 * row.mass_error:+.3f} %, gains "
                  f"{100 * row.gain_error[0]:+.2f} {100 * row.gain_error[1]:+.2f} %", flush=True)
    for line in summary(rows):
        print(line)
    if args.out is not None:
        with open(Path(args.out) / "runs.csv", "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(["sample", "landings_nominal", "end_nominal", "landings_identified", "end_identified",
                        "mass_error", "gain_error_left", "gain_error_right", "landings_calibrated", "end_calibrated"])
            for r in rows:
                w.writerow([r.sample, r.landings_nominal, r.end_nominal, r.landings_identified, r.end_identified,
                            f"{r.mass_error:.6f}", f"{r.gain_error[0]:.6f}", f"{r.gain_error[1]:.6f}",
                            r.landings_calibrated, r.end_calibrated])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
