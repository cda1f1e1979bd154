"""fivebar-calibrate: encoder zeros and directions, motor torque signs and the gyro from recordings.

Inputs are bags of the driver (joint_states, imu/data_raw) or .npz recordings, made with the device
table given by ``--devices`` (its offsets, directions and bias are what the readings went through):

- ``--sweep BAG...``: the robot moved through many shapes (by hand or by the motors; several
  recordings are pooled): encoder offsets and directions from the loop closure; ``--jig-deg A B C D --jig BAG``: a known pose (encoder order,
  deg) and a recording on it, to fix what the sweep leaves weak;
- ``--jog BAG``: small torques on each motor in turn: the torque signs checked against the encoders;
- ``--gyro BAG``: the robot lying still, then (with ``--roll-cases C1 C2``, the floor links' cases
  before and after) rolled onto the next link and lying still again: gyro bias, and its scale
  (written as the gyro's ``scale``, device units per rad/s, with the bias it implies).

The new table goes to ``--out`` (default devices_calibrated.yaml) or, with ``--write``, over
``--devices``; a before/after report is printed. Bad input writes nothing.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np
import yaml

from fivebar_ros.can.devices import DeviceTable, parse_device_table
from fivebar_ros.cli.common import load_model, run_cli
from fivebar_ros.cli.identify import read_recording
from fivebar_ros.can.table_edit import Change, apply_changes
from fivebar_ros.errors import DeviceConfigError, InputError
from fivebar_ros.identification.calibration import encoder_offsets, gyro_calibration, torque_signs
from fivebar_ros.identification.recording import Recording
from fivebar_ros.model.dynamics import RobotModel


@dataclass
class Calibration:
    """Every change, and the report lines."""

    changes: list[Change] = field(default_factory=list)
    report: list[str] = field(default_factory=list)
    #: m, the link lengths the sweep fitted (the floor link's held at the model's), empty without a sweep
    lengths: dict[str, float] = field(default_factory=dict)


def check_joints(table: DeviceTable, rec: Recording, robot_joints: tuple[str, ...]) -> None:
    """:class:`InputError` unless ``rec`` carries exactly the table's encoder joints."""
    table_joints = set(table.encoder_joints())
    if set(rec.joints) != table_joints or table_joints != set(robot_joints):
        raise InputError(f"{rec.source}: recorded joints {list(rec.joints)} are not the device table's encoder "
                         f"joints {sorted(table_joints)} (a log of another device table?)")


def pooled(recs: list[Recording], joints: tuple[str, ...]) -> Recording:
    """The joint streams of ``recs`` one after the other (each shifted to start after the previous
    one's end): the shapes of several sweeps for one closure fit."""
    if len(recs) == 1:
        return recs[0]
    parts = [r.select(joints) for r in recs]
    t, start = [], 0.0
    for r in parts:
        t.append(r.joint_t - (r.joint_t[0] if len(r.joint_t) else 0.0) + start)
        start = float(t[-1][-1]) + 1.0 if len(t[-1]) else start
    pos, vel, eff = (np.vstack([getattr(r, f) for r in parts]) for f in ("position", "velocity", "effort"))
    return Recording(joints, np.concatenate(t), pos, vel, eff, source=" + ".join(r.source for r in parts))


def calibrate_encoders(model: RobotModel, table: DeviceTable, rec: Recording, jig_deg: list[float] | None,
                       jig: Recording | None, out: Calibration) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets and directions of every encoder device from a sweep (the readings minus the table's offsets)."""
    joints = model.robot.encoder_joints
    rec = rec.select(joints)
    devs = [table.by_joint(j) for j in joints]
    old_off = np.array([d.offset for d in devs])
    terms = rec.position - old_off
    jig_pose = jig_read = None
    if jig_deg is not None:
        if jig is None:
            raise InputError("--jig-deg needs --jig BAG (the encoders read on the jig)")
        jig_pose = np.radians(np.asarray(jig_deg, dtype=float))
        jig_read = np.mean(np.unwrap(jig.select(joints).position, axis=0), axis=0) - old_off
    res = encoder_offsets(model, terms, jig_pose, jig_read)
    out.report.append(f"encoder sweep ({res.samples} distinct shapes): closure residual RMS "
                      f"{res.closure_rms * 1000:.3f} mm; closure singular values {np.round(res.singular_values, 3).tolist()}")
    if res.weak:
        out.report.append("  weakly determined by the sweep alone (use --jig-deg): " + "; ".join(res.weak))
    else:
        out.report.append("  all four offsets are determined by the sweep alone (no jig needed)")
    out.lengths = dict(res.lengths)
    nominal = {n: lp.length for n, lp in model.robot.links.items()}
    out.report.append("  link lengths fitted (m; " + ", ".join(
        f"{n} {v:.5f} ({(v - nominal[n]) * 1000:+.2f} mm)" for n, v in res.lengths.items()) + ")")
    for d, j, o, s, e in zip(devs, joints, res.offsets, res.directions, res.std, strict=True):
        out.changes.append(Change(d.name, "offset", d.offset, float(o), f"{j}: +- {e * 1000:.3f} mrad"))
        if s < 0:
            out.changes.append(Change(d.name, "direction", d.direction, -d.direction, f"{j}: the loop closes reversed"))
    return old_off, res.directions, res.offsets


def corrected(rec: Recording, joints: tuple[str, ...], old_off: np.ndarray, signs: np.ndarray, offsets: np.ndarray
              ) -> Recording:
    """``rec`` as the calibrated table would have read it (positions, rates and efforts)."""
    rec = rec.select(joints)
    return Recording(rec.joints, rec.joint_t, signs * (rec.position - old_off) + offsets, signs * rec.velocity,
                     signs * rec.effort, rec.gyro_t, rec.gyro, rec.case, rec.payload, rec.source)


def check_torque_signs(model: RobotModel, rec: Recording, flat: bool, out: Calibration) -> None:
    """The jog's torque signs (on the calibrated readings); an actuator whose torque is reversed against
    its own encoder is an error: devices.yaml has one direction for both."""
    if flat:
        from dataclasses import replace

        from fivebar_ros.identification.plant import plant_model

        model = plant_model(replace(model.robot, gravity=1e-9))
    res = torque_signs(model, rec)
    out.report.append(f"torque jog: slope of needed on reported torque {np.round(res.slope, 3).tolist()}, "
                      f"correlation {np.round(res.correlation, 3).tolist()} (positive: each torque turns its joint "
                      "the way its encoder counts)")
    bad = [j for j, sg in zip(res.joints, res.signs, strict=True) if sg < 0]
    if bad:
        raise InputError(f"the jog shows the torque of {bad} reversed against its encoder: one direction in the "
                         "device table cannot fix that (check the motor's torque-direction setting); nothing written")


def calibrate_gyro(model: RobotModel, table: DeviceTable, rec: Recording, cases: list[str] | None,
                   out: Calibration) -> None:
    """Gyro bias (and, with a roll, scale and direction) as read through the table; the new table values.

    The readings went through ``r = (d * raw - b) / s``; at rest they show a residual bias ``beta``
    (rad/s) and over the roll ``r - beta = k * rate`` (k: the scale :func:`gyro_calibration` finds). So
    ``rate = (d * raw - b - s * beta) / (s * k)``: the new bias is ``b + s * beta``, the new scale
    ``s * |k|``, and a negative k reverses the direction (and with it the bias's sign).
    """
    gyros = table.gyros()
    if len(gyros) != 1:
        raise InputError(f"the device table has {len(gyros)} gyros (need one)")
    g = gyros[0]
    res = gyro_calibration(model, rec, tuple(cases) if cases else None)  # type: ignore[arg-type]
    out.report.append(f"gyro at rest ({res.rest_samples} samples): residual bias {res.bias:.6f} +- {res.bias_std:.1e} rad/s")
    bias = g.bias + g.scale * res.bias
    if res.scale is not None:
        k = res.scale
        out.report.append(f"gyro scale {k:.5f} (of the readings through the table) over a base_link rotation of "
                          f"{math.degrees(res.rotation or 0):.2f} deg"
                          + ("" if abs(abs(k) - 1.0) < 0.01 else " (more than 1 % from 1: written, but check the gyro's range setting too)"))
        if k < 0:
            bias = -bias
            out.changes.append(Change(g.name, "direction", g.direction, -g.direction, "the gyro turns reversed"))
        out.changes.append(Change(g.name, "scale", g.scale, g.scale * abs(k), "device units per rad/s"))
    out.changes.append(Change(g.name, "bias", g.bias, bias, f"+- {g.scale * res.bias_std:.1e} (device units)"))


def write_lengths(path: Path, lengths: dict[str, float]) -> None:
    """The fitted link lengths as YAML (``links: {name: {length: m}}``, robot.yaml's layout)."""
    doc = {"links": {n: {"length": float(f"{v:.7g}")} for n, v in lengths.items()}}
    path.write_text("# Link lengths (m) fitted by fivebar-calibrate from the loop closure (the floor link's held at\n"
                    "# the model's); fivebar-identify --lengths takes them.\n" + yaml.safe_dump(doc, sort_keys=False),
                    encoding="utf-8")


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags."""
    p = argparse.ArgumentParser(prog="fivebar-calibrate",
                                description="Calibrate the encoders' zero offsets and directions (loop closure over a "
                                            "sweep of shapes, optionally a jig pose), check the motors' torque signs "
                                            "(a small-torque jog) and the gyro's bias and scale (rests and a roll), and "
                                            "write them into the device table with a before/after report.")
    p.add_argument("--devices", default=None, help="device table the recordings were made with (default: config/devices.yaml)")
    p.add_argument("--sweep", nargs="+", default=None,
                   help="bag(s) or .npz of the robot moved through many shapes (several recordings, lying on any "
                        "links, are pooled: the loop closes the same way in each)")
    p.add_argument("--jig", default=None, help="bag or .npz of the robot held on the jig (with --jig-deg)")
    p.add_argument("--jig-deg", type=float, nargs=4, default=None, metavar=("LB", "LM", "RB", "RM"),
                   help="the jig's true encoder angles, deg, encoder order (left_base, left_motor, right_base, right_motor)")
    p.add_argument("--jog", default=None, help="bag or .npz of a small-torque jog of each motor in turn")
    p.add_argument("--jog-case", default="A", help="contact case whose floor link the jog lay on (default %(default)s)")
    p.add_argument("--flat", action="store_true", help="the jog was made with the robot flat on a table (no gravity in its plane)")
    p.add_argument("--gyro", default=None, help="bag or .npz with the robot lying still (and, with --roll-cases, a roll)")
    p.add_argument("--roll-cases", nargs=2, default=None, metavar=("BEFORE", "AFTER"),
                   help="cases whose floor links lay on the floor at the first and the last rest of --gyro")
    p.add_argument("--config", default=None, help="config directory with the robot (default: the package's)")
    p.add_argument("--out", default="devices_calibrated.yaml", help="where to write the new table (default %(default)s)")
    p.add_argument("--write", action="store_true", help="write the new table over --devices instead of --out")
    p.add_argument("--lengths-out", default=None,
                   help="with --sweep: write the fitted link lengths (YAML, m) here, for fivebar-identify --lengths")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        if not (args.sweep or args.jog or args.gyro):
            raise InputError("nothing to calibrate: give --sweep, --jog and/or --gyro")
        model = load_model(args.config)
        from fivebar_ros.resources import config_file

        path = Path(args.devices) if args.devices else config_file("devices.yaml")
        text = path.read_text(encoding="utf-8")
        table = parse_device_table(yaml.safe_load(text), source=str(path))
        cal = Calibration()
        joints = model.robot.encoder_joints
        fix = (np.array([table.by_joint(j).offset for j in joints]), np.ones(4),
               np.array([table.by_joint(j).offset for j in joints]))
        if args.sweep:
            sweeps = [read_recording(p) for p in args.sweep]
            for r in sweeps:
                check_joints(table, r, joints)
            rec = pooled(sweeps, joints)
            jig = read_recording(args.jig) if args.jig else None
            fix = calibrate_encoders(model, table, rec, args.jig_deg, jig, cal)
        if args.jog:
            rec = read_recording(args.jog, args.jog_case)
            check_joints(table, rec, joints)
            check_torque_signs(model, corrected(rec, joints, *fix), args.flat, cal)
        if args.gyro:
            rec = read_recording(args.gyro)
            check_joints(table, rec, model.robot.encoder_joints)
            calibrate_gyro(model, table, corrected(rec, joints, *fix), args.roll_cases, cal)
        new_text = apply_changes(text, cal.changes)
        try:
            parse_device_table(yaml.safe_load(new_text), source="<calibrated table>")
        except DeviceConfigError as exc:
            raise InputError(f"the calibrated table does not validate (nothing written): {exc}") from exc
        target = path if args.write else Path(args.out)
        print("\n".join(cal.report))
        print("device table changes (before -> after):")
        for c in cal.changes:
            print(f"  {c.device}.{c.key}: {c.old:.6g} -> {c.new:.6g}  ({c.note})")
        if args.lengths_out and not cal.lengths:
            raise InputError("--lengths-out needs --sweep (the lengths come from the loop closure); nothing written")
        target.write_text(new_text, encoding="utf-8")
        print(f"written to {target}")
        if args.lengths_out:
            write_lengths(Path(args.lengths_out), cal.lengths)
            print(f"fitted link lengths written to {args.lengths_out}")
        return 0

    return run_cli(run)



if __name__ == "__main__":
    sys.exit(main())
