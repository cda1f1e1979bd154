"""The gyro's ``scale`` in the device table: validation, the driver's conversion (bit for bit unchanged
at the default 1.0), and fivebar-calibrate writing it so that a scaled gyro on the emulator's frames
is read back in SI."""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fivebar_ros.can.dbc_codec import DbcCodec, GyroRate
from fivebar_ros.can.devices import Device, DeviceKind, load_device_table, parse_device_table
from fivebar_ros.can.driver_core import DriverCore
from fivebar_ros.cli import calibrate as calibrate_cli
from fivebar_ros.errors import DeviceConfigError
from fivebar_ros.identification.recording import Recording
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.resources import config_file
from fivebar_ros.sim.can_devices import Firmware, GyroModel

CODEC = DbcCodec.load()
RATE = 500.0  # Hz, the gyro's stream
MS = 1_000_000  # ns


def shipped() -> dict[str, Any]:
    return yaml.safe_load(config_file("devices.yaml").read_text())


def test_the_shipped_table_has_scale_one_and_a_missing_scale_defaults_to_one() -> None:
    assert load_device_table().gyros()[0].scale == 1.0
    data = shipped()
    del data["devices"]["gyro"]["scale"]
    assert parse_device_table(data).gyros()[0].scale == 1.0


@pytest.mark.parametrize("bad", [0, 0.0, -1.02, float("nan"), float("inf"), "1.0", True, None, [1.0]])
def test_a_bad_scale_is_refused_naming_it(bad: Any) -> None:
    data = shipped()
    data["devices"]["gyro"]["scale"] = bad
    with pytest.raises(DeviceConfigError, match=r"devices\.gyro\.scale") as err:
        parse_device_table(data, source="t.yaml")
    assert repr(float(bad) if isinstance(bad, (int, float)) and not isinstance(bad, bool) else bad) in str(err.value)


def test_scale_is_gyro_only() -> None:
    data = shipped()
    data["devices"]["left_base_encoder"]["scale"] = 1.0
    with pytest.raises(DeviceConfigError, match=r"left_base_encoder.*\['scale'\] are gyro-only"):
        parse_device_table(data)


def test_scale_one_is_bit_for_bit_the_unscaled_conversion() -> None:
    rng = np.random.default_rng(4)
    for direction in (1.0, -1.0):
        g = Device("g", DeviceKind.GYRO, "fivebar_dbc", {}, link="base_link",
                   direction=direction, bias=0.0123)
        for raw in np.concatenate([rng.normal(0.0, 10.0, 500), [0.0, -0.0, 1e-300, 34.9]]):
            assert g.gyro_rate(float(raw)) == direction * float(raw) - 0.0123  # exact, not approx
            assert g.device_rate(float(raw)) == (float(raw) + 0.0123) * direction


def test_the_driver_applies_the_scale() -> None:
    data = shipped()
    data["devices"]["gyro"].update(scale=1.25, bias=0.05, direction=-1)
    core = DriverCore(parse_device_table(data), CODEC)
    core.on_frame(CODEC.encode(0x125, GyroRate(-1.30)), 10**15)
    sample = core.gyro_sample()
    assert sample is not None and sample.rate == pytest.approx((1.30 - 0.05) / 1.25, abs=1e-5)


# -- fivebar-calibrate writes the scale -----------------------------------------------------------
class _Plant:
    """What the emulated gyro measures: base_link's true rate (rad/s)."""

    def __init__(self) -> None:
        self.position: dict[str, float] = {}
        self.velocity: dict[str, float] = {}
        self.gyro_rate = 0.0


def roll(nominal: RobotModel, rest: float = 6.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lying on base_link (case A) in the regular pentagon, rolled onto left_proximal_link (case B) in
    1.5 s, lying there: (t s, encoder positions rad, base_link's true rate rad/s)."""
    shape = np.radians([288.0, 108.0, 72.0, 72.0])
    x_enc = nominal.case("A").to_physical(np.append(shape, 0.0))[:4]
    base0 = nominal.case("A").to_physical(np.append(shape, 0.0))[4]
    qb = nominal.case("B").to_model(np.append(x_enc, 0.0))
    base1 = base0 - math.remainder(float(qb[4]), 2.0 * math.pi)
    t = np.arange(0.0, 2 * rest + 1.5, 1.0 / RATE)
    s = np.clip((t - rest) / 1.5, 0.0, 1.0)
    rate = np.gradient(base0 + (base1 - base0) * (10 * s**3 - 15 * s**4 + 6 * s**5), t)
    pos = np.repeat(x_enc[None], len(t), axis=0) + 0.05 * np.sin(np.pi * s)[:, None] * (s < 1.0)[:, None]
    return t, pos, rate


def through_driver(truth: Device, table_data: dict[str, Any], rate: np.ndarray, seed: int) -> np.ndarray:
    """The true rates sent as the emulator's gyro frames (its device: ``truth``) and read by a driver
    with ``table_data``: the driver's gyro samples, rad/s."""
    gyro = GyroModel(truth, Firmware(CODEC, lambda *_: None, gyro_noise_std=2e-3, rng=np.random.default_rng(seed)))
    core = DriverCore(parse_device_table(table_data), CODEC)
    plant, out = _Plant(), []
    for i, r in enumerate(rate):
        plant.gyro_rate = float(r)
        (msg,) = gyro.stream(plant)
        assert core.on_frame(msg, 10**15 + i * 2 * MS) == "gyro"
        sample = core.gyro_sample()
        assert sample is not None
        out.append(sample.rate)
    return np.array(out)


def test_calibration_writes_the_scale_and_the_driver_then_reads_si(tmp_path: Path) -> None:
    nominal = RobotModel.load()
    base = load_device_table().gyros()[0]
    truth = replace(base, scale=1.037, bias=0.0042)  # the real gyro, hidden from the tools
    t, pos, rate = roll(nominal)
    table = tmp_path / "devices.yaml"
    table.write_text(config_file("devices.yaml").read_text())
    read = through_driver(truth, yaml.safe_load(table.read_text()), rate, seed=1)
    rec = Recording(tuple(nominal.robot.encoder_joints), t, pos, np.zeros_like(pos), np.zeros_like(pos), t, read)
    # before: the rates read through the shipped table are 3.7 % high and biased
    assert np.max(np.abs(read - rate)) > 0.02
    assert calibrate_cli.main(["--gyro", str(rec.save(tmp_path / "roll")), "--roll-cases", "A", "B",
                               "--devices", str(table), "--write"]) == 0
    gyro = load_device_table(table).gyros()[0]
    assert gyro.scale == pytest.approx(1.037, abs=2e-3)
    assert gyro.bias == pytest.approx(0.0042, abs=1e-4)
    assert "# Device table of the fivebar CAN bus" in table.read_text()  # comments kept
    # after: a fresh run (other noise) through the written table reads the true rate, in SI
    after = through_driver(truth, yaml.safe_load(table.read_text()), rate, seed=2)
    err = after - rate
    assert abs(float(np.mean(err))) < 2e-4
    assert np.max(np.abs(err)) < 2e-3 * 6 + 2e-3 * np.max(np.abs(rate))


@pytest.mark.parametrize("bad", ["0", "-1.0", ".nan", "'fast'"])
def test_calibration_refuses_a_table_with_a_bad_scale_and_changes_nothing(
        tmp_path: Path, bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    nominal = RobotModel.load()
    t, pos, rate = roll(nominal, rest=3.0)
    rec = Recording(tuple(nominal.robot.encoder_joints), t, pos, np.zeros_like(pos), np.zeros_like(pos), t,
                    copy.copy(rate))
    table = tmp_path / "devices.yaml"
    text = config_file("devices.yaml").read_text()
    assert "    scale: 1.0 " in text
    table.write_text(text.replace("    scale: 1.0 ", f"    scale: {bad} ", 1))
    before = table.read_bytes()
    assert calibrate_cli.main(["--gyro", str(rec.save(tmp_path / "roll")), "--roll-cases", "A", "B",
                               "--devices", str(table), "--write"]) == 2
    assert table.read_bytes() == before
    assert "devices.gyro.scale" in capsys.readouterr().err
