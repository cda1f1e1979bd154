"""fivebar-identify: the loop's dynamics from excitation bags (the robot lying on a floor link).

Three uses:

- ``fivebar-identify BAG... --total-mass KG --out DIR``: identify the base inertial parameters,
  every joint's Coulomb and viscous friction and the motors' torque gains from the bags (or .npz
  recordings); write DIR/robot.yaml (config/robot.yaml's format), DIR/fivebar.urdf and DIR/cases.yaml
  (so that ``--config DIR`` of fivebar-sim and fivebar-plan, or ``FIVEBAR_CONFIG_DIR``, takes it),
  DIR/actuators.yaml (friction, gains, standard errors) and DIR/identification.txt (the report).
- ``--design CASE --excitation FILE``: design a Fourier excitation for the robot lying on CASE's floor link.
- ``--simulate SEED --excitation FILE... --record DIR``: run the excitations offline on a seeded robot
  that differs from Table 1, written as bags with what the driver would record; ``--simulate-plant
  DIR`` instead runs them on a described plant (a plant directory: ``fivebar-sim --write-plant``'s, or
  a sample of the uncertainty set), so that a bring-up can be rehearsed on any robot and checked
  against what it was.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fivebar_ros.cli.common import load_model, positive_float, run_cli
from fivebar_ros.errors import InputError
from fivebar_ros.identification.excitation import Fourier, Limits, design, load_excitation
from fivebar_ros.identification.identify import Result, Settings, identify, identify_with_effort_delay
from fivebar_ros.identification.loop import FixedLoop, robot_from_inertial
from fivebar_ros.identification.recording import Payload, Recording
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.model.robot import RobotParams
from fivebar_ros.model.urdf import generate_urdf

#: bag custom_data key with the experiment's description (JSON: case, payload)
BAG_KEY = "fivebar_identification"
#: a default start shape for the loop lying on its floor link (model angles, deg): the proximal
#: links nearly upright, where gravity needs the least torque
DEFAULT_THETA0_DEG = (340.0, 85.294, 94.706, 20.0)


# -- bags <-> recordings ----------------------------------------------------------------------
def read_recording(path: str | Path, case: str | None = None, payload: Payload | None = None) -> Recording:
    """A :class:`Recording` from a bag (joint_states, imu/data_raw) or a .npz; ``case`` and ``payload``
    override what the file says."""
    path = Path(path)
    if path.suffix == ".npz":
        rec = Recording.load(path)
    else:
        from fivebar_ros.trial.bag import read_bag

        bag = read_bag(path, keep_messages=False)
        js = [t for t in bag.topics if t.rstrip("/").endswith("joint_states") and len(bag.topics[t])]
        if not js:
            raise InputError(f"bag {path} has no joint_states messages (topics: {sorted(bag.topics)})")
        j = bag.topics[js[0]]
        names = j["name"][0]
        if any(tuple(n) != tuple(names) for n in j["name"]):
            raise InputError(f"bag {path}: the joint_states name list changes between messages")
        pos, vel, eff = (np.asarray(j[f], dtype=float) for f in ("position", "velocity", "effort"))
        if pos.ndim != 2 or vel.shape != pos.shape or eff.shape != pos.shape:
            raise InputError(f"bag {path}: joint_states need position, velocity and effort for every joint")
        imu = [t for t in bag.topics if t.rstrip("/").endswith("imu/data_raw") and len(bag.topics[t])]
        gt, gz = (np.asarray(bag.topics[imu[0]].stamp), np.asarray(bag.topics[imu[0]]["angular_velocity.z"])) \
            if imu else (np.zeros(0), np.zeros(0))
        meta = json.loads(bag.custom_data.get(BAG_KEY, "{}") or "{}")
        jt, keep = _first_of_each_stamp(np.asarray(j.stamp, dtype=float))
        gt, gkeep = _first_of_each_stamp(gt)
        rec = Recording(tuple(names), jt, pos[keep], vel[keep], eff[keep], gt, gz[gkeep], str(meta.get("case", "")),
                        Payload.from_dict(meta["payload"]) if meta.get("payload") else None, str(path))
    if case is not None:
        rec.case = case
    if payload is not None:
        rec.payload = payload
    return rec


def _first_of_each_stamp(stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(increasing stamps, their indices): each stamp's first message only. A driver in lockstep
    re-sends its first sample until the chain answers; the copies carry the same stamp and data."""
    t, idx = np.unique(np.asarray(stamps, dtype=float), return_index=True)
    return t, idx


def recalibrated(rec: Recording, encoders: tuple[str, ...], recorded_with: Any, calibrated: Any) -> Recording:
    """``rec`` (read through the device table ``recorded_with``) as the table ``calibrated`` reads it:
    each encoder's offset and direction changed (positions, rates, efforts; :class:`DeviceTable` s)."""
    rec = rec.select(encoders)
    old = [recorded_with.by_joint(j) for j in encoders]
    new = [calibrated.by_joint(j) for j in encoders]
    sign = np.array([float(n.direction * o.direction) for o, n in zip(old, new, strict=True)])
    off_old = np.array([o.offset for o in old])
    off_new = np.array([n.offset for n in new])
    return Recording(rec.joints, rec.joint_t, sign * (rec.position - off_old) + off_new, sign * rec.velocity,
                     sign * rec.effort, rec.gyro_t, rec.gyro, rec.case, rec.payload, rec.source)


def write_recording_bag(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` as a rosbag2 (MCAP) bag: joint_states and imu/data_raw as the driver publishes them."""
    from fivebar_ros.trial.bag import BagWriter, make_typestore

    store = make_typestore()
    T = store.types
    meta = {"case": rec.case, "payload": rec.payload.as_dict() if rec.payload else None}

    def stamp(t: float) -> Any:
        ns = int(round(t * 1e9))
        return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    with BagWriter(path, store, custom_data={BAG_KEY: json.dumps(meta)}) as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.add_topic("/imu/data_raw", "sensor_msgs/msg/Imu")
        for k, t in enumerate(rec.joint_t):
            msg = T["sensor_msgs/msg/JointState"](
                header=T["std_msgs/msg/Header"](stamp=stamp(float(t)), frame_id=""), name=list(rec.joints),
                position=rec.position[k].copy(), velocity=rec.velocity[k].copy(), effort=rec.effort[k].copy())
            bag.write_message("/joint_states", int(round(t * 1e9)), msg)
        cov = np.zeros(9)
        for k, t in enumerate(rec.gyro_t):
            v3 = T["geometry_msgs/msg/Vector3"]
            msg = T["sensor_msgs/msg/Imu"](
                header=T["std_msgs/msg/Header"](stamp=stamp(float(t)), frame_id="base_link"),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.array([-1.0, *([0.0] * 8)]),
                angular_velocity=v3(x=0.0, y=0.0, z=float(rec.gyro[k])), angular_velocity_covariance=cov.copy(),
                linear_acceleration=v3(x=0.0, y=0.0, z=0.0), linear_acceleration_covariance=cov.copy())
            bag.write_message("/imu/data_raw", int(round(t * 1e9)), msg)
    return Path(path)


# -- excitation files -----------------------------------------------------------------------
def write_excitation(path: str | Path, case: str, theta0: np.ndarray, traj: Fourier, check: Any,
                     payload: Payload | None = None) -> None:
    """The excitation file: case, start shape (model angles, rad), Fourier coefficients, payload, check."""
    doc = {"case": case, "theta0": [float(v) for v in theta0], "fourier": traj.as_dict(),
           "payload": payload.as_dict() if payload else None,
           "check": {k: float(v) for k, v in vars(check).items()}}
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def read_excitation(path: str | Path) -> tuple[str, np.ndarray, Fourier, Payload | None]:
    """(case, theta0, trajectory, payload) of an excitation file
    (:func:`fivebar_ros.identification.excitation.load_excitation`)."""
    return load_excitation(path)


# -- the robot description ------------------------------------------------------------------
def robot_yaml(robot: RobotParams) -> str:
    """``robot`` in config/robot.yaml's format."""
    links = {name: {"paper_label": lp.paper_label, "length": lp.length, "mass": round(lp.mass, 6),
                    "com_from": lp.com_from, "com_distance": round(lp.com_distance, 6),
                    "com_offset": round(lp.com_offset, 6), "inertia": float(f"{lp.inertia:.6g}")}
             for name, lp in robot.links.items()}
    doc = {"gravity": robot.gravity, "links": links,
           "loop": {"joints": list(robot.loop_joints), "links": list(robot.loop_links)},
           "actuated_joints": list(robot.actuated_joints), "encoder_joints": list(robot.encoder_joints),
           "gyro_link": robot.gyro_link}
    return "# Identified by fivebar-identify (see identification.txt for the standard errors).\n" + \
        yaml.safe_dump(doc, sort_keys=False)


def write_description(out: Path, model: RobotModel, result: Result, config: Path) -> RobotParams:
    """DIR/robot.yaml, fivebar.urdf, cases.yaml, actuators.yaml and identification.txt."""
    robot = robot_from_inertial(model.robot, result.theta[:4 * len(model.robot.loop_links)])
    out.mkdir(parents=True, exist_ok=True)
    (out / "robot.yaml").write_text(robot_yaml(robot), encoding="utf-8")
    (out / "fivebar.urdf").write_text(generate_urdf(robot), encoding="utf-8")
    shutil.copyfile(config / "cases.yaml", out / "cases.yaml")
    nl = 4 * len(robot.loop_links)
    fr, fs = result.physical[nl:-2], result.physical_std[nl:-2]
    act = {"friction": {j: {"coulomb": float(fr[2 * i]), "coulomb_std": float(fs[2 * i]),
                            "viscous": float(fr[2 * i + 1]), "viscous_std": float(fs[2 * i + 1])}
                        for i, j in enumerate(robot.loop_joints)},
           "torque_gain": {j: {"gain": float(result.physical[nl + len(fr) + i]),
                               "gain_std": float(result.physical_std[nl + len(fr) + i])}
                           for i, j in enumerate(robot.actuated_joints)},
           "units": "coulomb N m, viscous N m s/rad, gain = applied joint torque / reported effort"}
    (out / "actuators.yaml").write_text(yaml.safe_dump(act, sort_keys=False), encoding="utf-8")
    (out / "identification.txt").write_text(result.report() + "\n", encoding="utf-8")
    return robot


def write_gains(out: Path, model: RobotModel, result: Result, devices: str | None, recorded_with: str | None) -> str:
    """``out``: the device table's text (``devices``, else ``recorded_with``, else config/devices.yaml)
    with each actuator's ``torque_gain`` set to the identified one. The efforts were reported through
    ``recorded_with``'s gains, so the new gain is that table's times the identified ratio of applied
    joint torque to reported effort. Returns the before/after report."""
    from fivebar_ros.can.devices import load_device_table
    from fivebar_ros.can.table_edit import Change, apply_changes
    from fivebar_ros.resources import config_file

    recorded = load_device_table(recorded_with or config_file("devices.yaml"))
    source = Path(devices or recorded_with or config_file("devices.yaml"))
    target = load_device_table(source)
    nl = 4 * len(model.robot.loop_links) + 2 * len(model.robot.loop_joints)
    changes, lines = [], [f"torque gains -> {out} (from {source}):"]
    for i, joint in enumerate(model.robot.actuated_joints):
        gain, std = float(result.physical[nl + i]), float(result.physical_std[nl + i])
        dev = target.by_joint(joint)
        new = recorded.by_joint(joint).torque_gain * gain
        changes.append(Change(dev.name, "torque_gain", dev.torque_gain, new))
        lines.append(f"  {dev.name} ({joint}): torque_gain {dev.torque_gain:.6g} -> {new:.6g} (+- {std * new / gain:.2g})")
    text = apply_changes(source.read_text(encoding="utf-8"), changes)
    out.write_text(text, encoding="utf-8")
    load_device_table(out)  # the table written is one the driver loads
    return "\n".join(lines)


def read_lengths(path: str | Path, robot: RobotParams) -> dict[str, float]:
    """Link lengths (m) of a fivebar-calibrate --lengths-out file; :class:`InputError` names a bad entry
    (an unknown link, a length not positive or more than 5 % from the model's)."""
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        out = {str(n): float(v["length"]) for n, v in doc["links"].items()}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise InputError(f"{path} is not a lengths file (links: {{name: {{length: m}}}}): {exc}") from exc
    for n, v in out.items():
        if n not in robot.links:
            raise InputError(f"{path}: link {n!r} is not one of {sorted(robot.links)}")
        if not (math.isfinite(v) and abs(v / robot.links[n].length - 1.0) < 0.05):
            raise InputError(f"{path}: {n} length {v!r} m is not within 5 % of the model's {robot.links[n].length} m")
    return out


def with_lengths(model: RobotModel, lengths: dict[str, float]) -> RobotModel:
    """``model`` with the link lengths replaced (its cases rebuilt on them)."""
    from dataclasses import replace

    from fivebar_ros.identification.plant import plant_model

    links = {n: replace(lp, length=lengths.get(n, lp.length)) for n, lp in model.robot.links.items()}
    return plant_model(replace(model.robot, links=links))


def _effort_delay(text: str) -> float:
    """--effort-delay S: a finite number of seconds in [0, 0.1], or :class:`InputError` naming it."""
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"--effort-delay={text!r} must be seconds or 'auto'") from None
    if not (math.isfinite(value) and 0.0 <= value <= 0.1):
        raise InputError(f"--effort-delay={text!r} must be in [0, 0.1] s or 'auto'")
    return value


def _payload(values: list[str] | None) -> Payload | None:
    if not values:
        return None
    try:
        link, mass, x, y = values[0], float(values[1]), float(values[2]), float(values[3])
    except (ValueError, IndexError) as exc:
        raise InputError(f"--payload {values}: expected LINK MASS_KG X_M Y_M") from exc
    return Payload.from_dict({"link": link, "mass": mass, "com": [x, y]})


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags."""
    p = argparse.ArgumentParser(prog="fivebar-identify",
                                description="Identify the loop's base inertial parameters, joint friction and motor "
                                            "torque gains from excitation bags of the robot lying on a floor link, and "
                                            "write a robot description (robot.yaml, URDF, actuators.yaml); or design an "
                                            "excitation (--design), or run excitations offline on a seeded robot (--simulate).")
    p.add_argument("inputs", nargs="*", help="excitation bags or .npz recordings to identify from")
    p.add_argument("--case", default=None, help="contact case whose floor link lay on the floor, for inputs that do "
                                                "not say (default: what each input says)")
    p.add_argument("--payload", nargs=4, metavar=("LINK", "KG", "X", "Y"), default=None,
                   help="a known mass clamped on LINK at (X, Y) m of its URDF frame, for inputs that do not say")
    p.add_argument("--total-mass", type=positive_float, default=None,
                   help="kg, the robot weighed on a scale (torque data cannot see the total mass; default: Table 1's, "
                        "with a 10 %% prior)")
    p.add_argument("--config", default=None, help="config directory with the nominal robot (default: the package's)")
    p.add_argument("--devices", default=None,
                   help="a calibrated device table (fivebar-calibrate --out): the inputs are read as it would have "
                        "read them (its encoder offsets and directions instead of --recorded-with's)")
    p.add_argument("--devices-out", default=None, metavar="FILE",
                   help="write the device table (--devices', else --recorded-with's) with each motor's torque_gain "
                        "set to the identified gain, so that the driver applies the torque asked for and its effort "
                        "limit bounds the torque applied")
    p.add_argument("--recorded-with", default=None,
                   help="the device table the inputs were recorded with, for --devices (default: config/devices.yaml)")
    p.add_argument("--lengths", default=None,
                   help="link lengths fitted by fivebar-calibrate --lengths-out (YAML, m): the model's lengths for the "
                        "identification and the written robot.yaml")
    p.add_argument("--out", default="identified", help="directory for the robot description (default %(default)s)")
    p.add_argument("--effort-delay", default="auto", metavar="S|auto",
                   help="s by which a reported effort lags the motion it acts on (the drive's reporting and the "
                        "bus); auto: chosen from 0-3 sample periods on the held-out data, which needs --holdout > 0 "
                        "(default %(default)s)")
    p.add_argument("--holdout", type=float, default=Settings.holdout,
                   help="share of each recording's end held out to check the torque prediction (default %(default)s)")
    p.add_argument("--design", default=None, metavar="CASE", help="design an excitation for CASE's floor link instead")
    p.add_argument("--excitation", nargs="+", default=None,
                   help="excitation file(s): written by --design, read by --simulate; with inputs, one per input "
                        "(its case and payload describe that run, e.g. a bag of ros2 bag record)")
    p.add_argument("--torque-limit", type=positive_float, default=Limits.torque,
                   help="N m, per motor, for --design (default %(default)s)")
    p.add_argument("--speed-limit", type=positive_float, default=Limits.speed,
                   help="rad/s, per joint, for --design (default %(default)s)")
    p.add_argument("--period", type=positive_float, default=10.0, help="s, the excitation's period (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of --design's search and --simulate's noise (default %(default)s)")
    p.add_argument("--simulate", type=int, default=None, metavar="PLANT_SEED",
                   help="run the --excitation files on the seeded robot PLANT_SEED and write bags into --record")
    p.add_argument("--simulate-plant", default=None, metavar="DIR",
                   help="run the --excitation files on the plant of this plant directory (robot.yaml and plant.yaml, "
                        "as fivebar-sim --write-plant writes; entries left out nominal) instead of a seeded robot")
    p.add_argument("--record", default="excitation_bags", help="directory for --simulate's bags (default %(default)s)")
    p.add_argument("--duration", type=positive_float, default=20.0, help="s per excitation for --simulate (default %(default)s)")
    return p


def _design(args: argparse.Namespace, model: RobotModel) -> int:
    if not args.excitation or len(args.excitation) != 1:
        raise InputError("--design needs one output file: --excitation FILE")
    loop = FixedLoop(model, args.design)
    lim = Limits(torque=args.torque_limit, speed=args.speed_limit)
    theta0 = np.radians(DEFAULT_THETA0_DEG)
    traj, chk = design(loop, theta0, lim, period=args.period, seed=args.seed)
    bad = chk.violations(lim)
    if bad:
        raise InputError(f"the excitation found for case {args.design} breaks its limits: {bad}")
    write_excitation(args.excitation[0], args.design, theta0, traj, chk, _payload(args.payload))
    print(f"excitation for case {args.design}: regressor condition number {chk.cond:.3g}, peak torque "
          f"{chk.torque:.2f} N m, peak speed {chk.speed:.2f} rad/s, least floor normal force {chk.min_normal:.2f} N, "
          f"friction use {chk.friction_use:.2f}; written to {args.excitation[0]}")
    return 0


def _simulate(args: argparse.Namespace, model: RobotModel) -> int:
    from fivebar_ros.identification.plant import run_excitation, sample_plant, truth_from_description
    from fivebar_ros.model.plant_description import PlantDescription

    if not args.excitation:
        raise InputError("--simulate and --simulate-plant need --excitation FILE...")
    if args.simulate is not None and args.simulate_plant is not None:
        raise InputError("--simulate SEED and --simulate-plant DIR both give the plant: use one")
    if args.simulate_plant is not None:
        truth = truth_from_description(PlantDescription.from_dir(args.simulate_plant))
        name = str(args.simulate_plant)
    else:
        truth = sample_plant(model.robot, args.simulate)
        name = str(args.simulate)
    out = Path(args.record)
    out.mkdir(parents=True, exist_ok=True)
    for i, path in enumerate(args.excitation):
        case, theta0, traj, payload = read_excitation(path)
        rec = run_excitation(truth, traj, theta0, case, args.duration, payload=payload, seed=args.seed + i)
        bag = write_recording_bag(rec, out / f"{Path(path).stem}_{i}")
        print(f"{path}: {args.duration:g} s on plant {name} (case {case}) -> {bag}")
    print(f"the plant's total mass is {truth.robot.total_mass:.4f} kg (what a scale would show)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        model = load_model(args.config)
        if args.design is not None:
            return _design(args, model)
        if args.simulate is not None or args.simulate_plant is not None:
            return _simulate(args, model)
        if not args.inputs:
            raise InputError("no inputs: give excitation bags (or --design / --simulate)")
        if not (0.0 <= args.holdout < 0.9) or not math.isfinite(args.holdout):
            raise InputError(f"--holdout={args.holdout!r} must be in [0, 0.9)")
        payload = _payload(args.payload)
        if args.lengths:
            model = with_lengths(model, read_lengths(args.lengths, model.robot))
        recs = [read_recording(p, args.case, payload) for p in args.inputs]
        if args.excitation:
            if len(args.excitation) != len(recs):
                raise InputError(f"{len(args.excitation)} --excitation files for {len(recs)} inputs: give one per "
                                 "input, in the same order (each says its run's case and payload)")
            for rec, path in zip(recs, args.excitation, strict=True):
                case, _, _, pl = read_excitation(path)
                rec.case, rec.payload = case, pl
        if args.devices:
            from fivebar_ros.can.devices import load_device_table
            from fivebar_ros.resources import config_file

            before = load_device_table(args.recorded_with or config_file("devices.yaml"))
            after = load_device_table(args.devices)
            recs = [recalibrated(r, model.robot.encoder_joints, before, after) for r in recs]
        if args.effort_delay == "auto" and args.holdout == 0.0:
            raise InputError("--effort-delay auto chooses the delay on the held-out data: with --holdout 0 give "
                             "--effort-delay S")
        if args.effort_delay == "auto":
            result = identify_with_effort_delay(model, recs, args.total_mass, Settings(holdout=args.holdout))[0]
        else:
            delay = _effort_delay(args.effort_delay)
            result = identify(model, recs, args.total_mass, Settings(holdout=args.holdout, effort_delay=delay))
        config = Path(args.config) if args.config else None
        from fivebar_ros.resources import config_dir

        cdir = (config.parent if config and config.is_file() else config) or config_dir()
        write_description(Path(args.out), model, result, cdir)
        print(result.report())
        if args.devices_out:
            print(write_gains(Path(args.devices_out), model, result, args.devices, args.recorded_with))
        print(f"robot description written to {args.out}/ (robot.yaml, fivebar.urdf, cases.yaml, actuators.yaml)")
        return 0

    return run_cli(run)


if __name__ == "__main__":
    sys.exit(main())
