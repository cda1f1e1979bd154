"""fivebar-plot on a raw CAN log the driver wrote (``can_log``): decoded through the device table, the
log gives exactly the joint_states and imu values the driver published (a gyro with a scale and a
bias in the table included), and plots; a log of another device table or a bad file gets a clear
error. The run is in lockstep on simulated time (test/can_lockstep.py)."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from can_lockstep import LockstepRig, Ros, ros_fixture, stamp_ns, table_data, write_table  # type: ignore[import-not-found]
from fivebar_ros.can.devices import load_device_table
from fivebar_ros.can.log_decode import decode_log
from fivebar_ros.cli import plot as plot_cli
from fivebar_ros.errors import ConfigError

rclpy = pytest.importorskip("rclpy")

PERIODS = 80


@pytest.fixture(scope="module")
def ros() -> Iterator[Ros]:
    yield from ros_fixture()


def _record(ros: Ros, tmp_path: Path, suffix: str) -> tuple[Path, Path, list, list]:
    """A moving run of the driver with a scaled, biased gyro in its table, logged to ``run<suffix>``:
    (log, table path, joint_states, imus)."""
    data = copy.deepcopy(table_data("dbc"))
    data["devices"]["gyro"].update(scale=1.02, bias=0.01)
    path = tmp_path / f"run{suffix}"
    rig = LockstepRig(ros, tmp_path, "dbc", data=data, params={"can_log": str(path)}, hold=False)
    try:
        rig.start()
        rig.period(PERIODS // 2)
        rig.emu.set_drop_probability(0.05)  # lost frames: incomplete joint samples complete later
        rig.period(PERIODS // 2, each=lambda r: r.command(0.5, -0.5))
        joints, imus = list(rig.joint_states), list(rig.imus)
        table_path = rig.table_path
    finally:
        rig.close()
    return path, table_path, joints, imus


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_a_driver_log_decodes_to_what_the_driver_published(ros: Ros, tmp_path: Path, suffix: str) -> None:
    path, table_path, joints, imus = _record(ros, tmp_path, suffix)
    table = load_device_table(table_path)
    log = decode_log(path, table)
    assert len(joints) > PERIODS // 2 and len(log.joint_t) == len(joints) and len(log.gyro) == len(imus)
    assert log.joints == tuple(joints[0].name)
    for i, m in enumerate(joints):  # every value, in order (NaN effort: no torque sensor, in both)
        assert tuple(log.position[i]) == tuple(m.position)
        assert tuple(log.velocity[i]) == tuple(m.velocity)
        assert [repr(float(e)) for e in log.effort[i]] == [repr(float(e)) for e in m.effort]
    assert log.gyro.tolist() == [m.angular_velocity.z for m in imus]
    # stamps: the same intervals (BLF keeps its own time origin; ASC and candump are in microseconds)
    published = np.array([stamp_ns(m) for m in joints]) / 1e9
    assert np.max(np.abs(np.diff(log.joint_t) - np.diff(published))) < 2e-6
    # the table's gyro scale and bias are applied: through the unscaled table the rates differ
    plain = copy.deepcopy(table_data("dbc"))
    _, plain_table = write_table(tmp_path, plain)
    unscaled = decode_log(path, plain_table).gyro
    moving = np.abs(log.gyro) > 0.05
    assert moving.any()
    assert np.allclose(unscaled[moving], 1.02 * log.gyro[moving] + 0.01, atol=2e-5)


def test_fivebar_plot_takes_a_can_log(ros: Ros, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, table_path, joints, imus = _record(ros, tmp_path, ".blf")
    out = tmp_path / "plots"
    assert plot_cli.main([str(path), "--devices", str(table_path), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["joint_samples"] == len(joints) and summary["gyro_samples"] == len(imus)
    assert summary["frames"]["received"] == sum(1 for m in can.LogReader(path) if m.is_rx)
    left = summary["joints"]["left_motor_joint"]
    assert left["position_min"] == min(m.position[list(m.name).index("left_motor_joint")] for m in joints)
    assert summary["joints"]["left_base_joint"]["effort_abs_max"] is None  # an encoder: no torque
    assert math.isclose(summary["gyro_abs_max"], max(abs(m.angular_velocity.z) for m in imus))
    for name in ("joints.png", "gyro.png", "summary.txt"):
        assert (out / name).stat().st_size > 0
    assert "joint samples" in capsys.readouterr().out


def test_a_log_of_another_table_or_a_bad_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    table = load_device_table()
    other = tmp_path / "other.asc"
    with can.Logger(other) as writer:  # frames on ids the table does not receive
        for i in range(5):
            writer.on_message_received(can.Message(arbitration_id=0x3A0 + i, data=bytes(8), is_rx=True,
                                                   timestamp=1.0 + i * 0.002))
    with pytest.raises(ConfigError, match="another device table"):
        decode_log(other, table)
    out = tmp_path / "plots"
    assert plot_cli.main([str(other), "--out", str(out)]) == 1
    assert "another device table" in capsys.readouterr().err and not out.exists()
    with pytest.raises(ConfigError, match="does not exist"):
        decode_log(tmp_path / "missing.blf", table)
    sent_only = tmp_path / "sent.log"
    with can.Logger(sent_only) as writer:
        writer.on_message_received(can.Message(arbitration_id=0x21, data=bytes(4), is_rx=False, timestamp=1.0))
    with pytest.raises(ConfigError, match="no received frame"):
        decode_log(sent_only, table)


def test_a_blf_log_takes_a_channel_whose_name_ends_in_a_large_number(tmp_path: Path) -> None:
    from fivebar_ros.can.can_log import FrameLog

    log = FrameLog(tmp_path / "run.blf")
    for i, channel in enumerate(("vcan-123456", "can0", None)):  # BLF's channel field is 16 bits
        log.write(can.Message(arbitration_id=0x101, data=bytes(8), channel=channel), 1_000_000 * (i + 1), rx=True)
    log.close()
    frames = list(can.LogReader(tmp_path / "run.blf"))
    assert log.frames == 3 and len(frames) == 3 and all(m.is_rx for m in frames)
