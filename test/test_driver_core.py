"""DriverCore and device-table tests (no ROS): synthetic clocks, one python-can virtual bus test."""

from __future__ import annotations

import copy
import math
import weakref
import uuid
from pathlib import Path
from typing import Any

import can
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from fivebar_ros.can import mit
from fivebar_ros.can.dbc_codec import (
    ControlCommand,
    ControlFrame,
    DbcCodec,
    DeviceState,
    GyroRate,
    Heartbeat,
    JointFeedback,
    TimeoutConfig,
    TorqueCommand,
    TorqueMode,
)
from fivebar_ros.can.devices import (
    Device,
    DeviceKind,
    DeviceTable,
    Limits,
    clamp_command,
    load_device_table,
    parse_device_table,
)
from fivebar_ros.can.driver_core import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_RESTARTED,
    ERROR,
    OK,
    STALE,
    WARN,
    BusHealth,
    DriverCore,
)
from fivebar_ros.can.bus_io import close_bus, open_bus, send_frames, virtual_channel_buses
from fivebar_ros.can.fault_monitor import FaultMonitor
from fivebar_ros.can.protocol import DbcAdapter, FeedbackReading, MitAdapter, StatusReading, protocol_adapters
from fivebar_ros.errors import CanFrameError, DeviceConfigError
from fivebar_ros.model.robot import RobotParams

REPO = Path(__file__).resolve().parents[1]
CODEC = DbcCodec.load()
MODELS = mit.load_mit_models()
MS = 1_000_000  # ns
T0 = 1_000_000 * MS  # an arbitrary clock origin, ns

LEFT, RIGHT = "left_motor_joint", "right_motor_joint"
FEEDBACK_IDS = {"left_motor": 0x101, "right_motor": 0x102, "left_base_encoder": 0x103, "right_base_encoder": 0x104}


def default_data() -> dict[str, Any]:
    return yaml.safe_load((REPO / "config" / "devices.yaml").read_text())


def table_from(data: dict[str, Any]) -> DeviceTable:
    return parse_device_table(data, MODELS, source="test.yaml")


def make_core(data: dict[str, Any] | None = None, **kwargs: Any) -> DriverCore:
    return DriverCore(table_from(data or default_data()), CODEC, **kwargs)


def mit_data(model: str = "AK80-9") -> dict[str, Any]:
    data = default_data()
    for i, name in enumerate(("left_motor", "right_motor"), start=1):
        entry = data["devices"][name]
        entry["protocol"] = "mit"
        entry["mit_model"] = model
        entry["can_ids"] = {"command": i, "reply": 0}
    return data


def feedback(fid: int, position: float = 0.0, velocity: float = 0.0, torque: float = 0.0, counter: int = 0, fault: bool = False) -> can.Message:
    return CODEC.encode(fid, JointFeedback(position, velocity, torque, fault, counter, True, False))


_NEXT_COUNTER: weakref.WeakKeyDictionary[DriverCore, int] = weakref.WeakKeyDictionary()


def feed_all(core: DriverCore, now_ns: int, counter: int | None = None, **overrides: float) -> None:
    """One frame of every sensor stream; ``counter`` None: the successor of this core's previous one."""
    if counter is None:
        counter = _NEXT_COUNTER.get(core, 0)
        _NEXT_COUNTER[core] = (counter + 1) % 16
    for name, fid in FEEDBACK_IDS.items():
        core.on_frame(feedback(fid, position=overrides.get(name, 0.0), counter=counter), now_ns)
    core.on_frame(CODEC.encode(0x125, GyroRate(0.0, counter=counter)), now_ns)


def decode_torques(frames: list[can.Message]) -> dict[int, TorqueCommand]:
    out = {}
    for f in frames:
        if f.arbitration_id in (0x021, 0x022):
            decoded = CODEC.decode(f)
            assert isinstance(decoded, TorqueCommand)
            out[f.arbitration_id] = decoded
    return out


# --- device table ------------------------------------------------------------------------------


def test_default_table_covers_the_robot() -> None:
    table = load_device_table(REPO / "config" / "devices.yaml")
    robot = RobotParams.from_yaml(REPO / "config" / "robot.yaml")
    table.check_coverage(robot.encoder_joints, robot.actuated_joints, robot.gyro_link)
    assert table.encoder_joints() == ["left_motor_joint", "right_motor_joint", "left_base_joint", "right_base_joint"]
    assert table.actuated_joints() == [LEFT, RIGHT]
    assert (table.bus.interface, table.bus.channel, table.bus.bitrate) == ("socketcan", "can0", 1_000_000)
    assert table.driver.command_timeout == 0.020
    gyro = table.gyros()[0]
    assert gyro.link == "base_link" and len(gyro.angular_velocity_covariance) == 9
    with pytest.raises(DeviceConfigError, match="missing"):
        table.check_coverage(robot.encoder_joints + ("coupling_joint",), robot.actuated_joints)


@given(
    direction=st.sampled_from([1.0, -1.0]),
    offset=st.floats(-3.0, 3.0),
    gear=st.floats(0.1, 50.0),
    x=st.floats(-100.0, 100.0),
)
def test_device_conversions_are_inverse(direction: float, offset: float, gear: float, x: float) -> None:
    dev = Device("d", DeviceKind.ACTUATOR, "fivebar_dbc", {}, joint="j", direction=direction, offset=offset, gear_ratio=gear, limits=Limits(1.0))
    assert dev.joint_position(dev.device_position(x)) == pytest.approx(x, abs=1e-9)
    assert dev.joint_velocity(dev.device_velocity(x)) == pytest.approx(x, abs=1e-9)
    assert dev.joint_effort(dev.device_torque(x)) == pytest.approx(x, abs=1e-9)
    assert dev.device_torque(x) == pytest.approx(direction * x / gear)
    assert dev.joint_position(x) == pytest.approx(direction * x / gear + offset)


def _bad(mutate: Any) -> str:
    data = default_data()
    mutate(data)
    with pytest.raises(DeviceConfigError) as info:
        table_from(data)
    return str(info.value)


def test_table_errors_name_the_bad_value() -> None:
    assert "direction" in _bad(lambda d: d["devices"]["left_motor"].update(direction=2)) and "2" in _bad(
        lambda d: d["devices"]["left_motor"].update(direction=2)
    )
    assert "'rotor'" in _bad(lambda d: d["devices"]["left_motor"].update(kind="rotor"))
    assert "'canopen'" in _bad(lambda d: d["devices"]["left_motor"].update(protocol="canopen"))
    msg = _bad(lambda d: d["devices"]["right_motor"]["can_ids"].update(feedback=0x101))
    assert "0x101" in msg and "left_motor" in msg
    assert "0x800" in _bad(lambda d: d["devices"]["left_motor"]["can_ids"].update(feedback=0x800))
    assert "gear_ratio" in _bad(lambda d: d["devices"]["left_motor"].update(gear_ratio=0))
    assert "effort" in _bad(lambda d: d["devices"]["left_motor"]["limits"].update(effort=-1))
    assert "500" in _bad(lambda d: d["bus"].update(bitrate=500))
    assert "colour" in _bad(lambda d: d["devices"]["left_motor"].update(colour="red"))
    assert "'left_motor_joint'" in _bad(lambda d: d["devices"]["right_motor"].update(joint="left_motor_joint"))
    assert "missing" in _bad(lambda d: d["devices"]["left_motor"]["can_ids"].pop("heartbeat"))
    assert "rate_range" in _bad(lambda d: d["devices"]["gyro"].pop("rate_range"))
    assert "limits" in _bad(lambda d: d["devices"]["left_motor"].pop("limits"))


def test_mit_table_validation() -> None:
    table = table_from(mit_data())
    assert table.devices["left_motor"].mit_model == MODELS["AK80-9"]
    data = mit_data()
    data["devices"]["left_motor"]["mit_model"] = "AK99-1"
    with pytest.raises(DeviceConfigError, match="AK99-1"):
        table_from(data)
    data = mit_data("AK80-6")
    data["devices"]["left_motor"]["limits"]["effort"] = 15.0
    with pytest.raises(DeviceConfigError, match=r"15\.0.*AK80-6.*12\.0"):
        table_from(data)


def test_dbc_ids_must_be_the_right_kind() -> None:
    data = default_data()
    data["devices"]["left_motor"]["can_ids"].update(command=0x031, timeout_config=0x021)  # swapped
    with pytest.raises(DeviceConfigError, match=r"LeftMotor_TimeoutConfig.*TorqueCommand"):
        make_core(data)
    data = default_data()
    data["devices"]["left_motor"]["limits"]["effort"] = 40.0
    with pytest.raises(DeviceConfigError, match="DBC torque range"):
        make_core(data)


def test_clamp_command() -> None:
    dev = Device("m", DeviceKind.ACTUATOR, "fivebar_dbc", {}, joint="j", limits=Limits(2.0, (-1.0, 1.0), 10.0))
    assert clamp_command(dev, 1.5) == (1.5, False)
    assert clamp_command(dev, 5.0) == (2.0, True)
    assert clamp_command(dev, -5.0) == (-2.0, True)
    assert clamp_command(dev, 1.0, position=1.2) == (0.0, True)  # pushes further out
    assert clamp_command(dev, -1.0, position=1.2) == (-1.0, False)  # restoring
    assert clamp_command(dev, -1.0, position=-1.0) == (0.0, True)
    assert clamp_command(dev, 1.0, velocity=11.0) == (0.0, True)
    assert clamp_command(dev, -1.0, velocity=11.0) == (-1.0, False)
    with pytest.raises(ValueError):
        clamp_command(dev, math.nan)


# --- commands ----------------------------------------------------------------------------------


def test_enable_and_disable_frames() -> None:
    core = make_core()
    frames = core.enable_frames()
    assert [f.arbitration_id for f in frames] == [0x031, 0x011, 0x021, 0x032, 0x012, 0x022]
    timeout = CODEC.decode(frames[0])
    assert isinstance(timeout, TimeoutConfig) and timeout.timeout == pytest.approx(0.050)
    assert CODEC.decode(frames[1]) == ControlFrame(ControlCommand.ENABLE)
    zero = CODEC.decode(frames[2])
    assert isinstance(zero, TorqueCommand) and zero.torque == 0.0 and zero.mode is TorqueMode.ZERO_TORQUE
    assert core.enabled
    frames = core.disable_frames()
    assert [f.arbitration_id for f in frames] == [0x021, 0x022, 0x011, 0x012]
    assert CODEC.decode(frames[2]) == ControlFrame(ControlCommand.DISABLE)
    assert not core.enabled
    assert all(not f.is_extended_id for f in frames)


def test_commands_are_clamped_scaled_and_counted() -> None:
    core = make_core()
    core.enable_frames()
    frames = core.command_frames([LEFT, RIGHT], [1.5, -100.0], T0, T0)
    torques = decode_torques(frames)
    assert torques[0x021].torque == pytest.approx(1.5) and torques[0x021].mode is TorqueMode.TORQUE
    assert torques[0x022].torque == pytest.approx(-6.0)
    assert core.counters["clamped"] == 1 and core.counters["commands_accepted"] == 1
    # rolling counter advances per frame
    again = decode_torques(core.command_frames([LEFT], [0.0], T0 + MS, T0 + MS))
    assert again[0x021].counter == (torques[0x021].counter + 1) % 256


def test_direction_and_gear_apply_to_commands() -> None:
    data = default_data()
    data["devices"]["right_motor"].update(direction=-1, gear_ratio=2.0)
    data["devices"]["right_motor"]["limits"]["effort"] = 10.0
    core = make_core(data)
    core.enable_frames()
    torques = decode_torques(core.command_frames([RIGHT], [4.0], T0, T0))
    assert torques[0x022].torque == pytest.approx(-2.0)


def test_torque_gain_scales_commands_and_readings_and_the_limit_bounds_the_applied_torque() -> None:
    """A motor identified 10 % strong (torque_gain 1.1) is sent 1/1.1 of the torque asked, its readings
    are scaled back, and the 6 N.m limit bounds what it applies (6 / 1.1 N.m at the device)."""
    data = default_data()
    data["devices"]["left_motor"]["torque_gain"] = 1.1
    core = make_core(data)
    device = core.table.devices["left_motor"]
    assert device.device_torque(2.2) == pytest.approx(2.0) and device.joint_effort(2.0) == pytest.approx(2.2)
    assert device.nominal_joint_effort(2.0) == pytest.approx(2.0)  # the data sheet's, for emulators
    core.enable_frames()
    torques = decode_torques(core.command_frames([LEFT, RIGHT], [2.2, 2.2], T0, T0))
    assert torques[0x021].torque == pytest.approx(2.0, abs=1e-3) and torques[0x022].torque == pytest.approx(2.2, abs=1e-3)
    torques = decode_torques(core.command_frames([LEFT], [100.0], T0 + MS, T0 + MS))
    assert torques[0x021].torque == pytest.approx(6.0 / 1.1, abs=1e-3)
    for bad in (0.0, -1.0, 3.0, "x"):
        assert "torque_gain" in _bad(lambda d, b=bad: d["devices"]["left_motor"].update(torque_gain=b))
    assert "torque_gain" in _bad(lambda d: d["devices"]["gyro"].update(torque_gain=1.0))  # actuators only


@pytest.mark.parametrize(
    ("names", "efforts", "stamp", "counter"),
    [
        ([LEFT, RIGHT], [math.nan, 0.0], T0, "rejected_nonfinite"),
        ([LEFT], [math.inf], T0, "rejected_nonfinite"),
        ([LEFT], [-math.inf], T0, "rejected_nonfinite"),
        ([LEFT, "tail_joint"], [0.0, 0.0], T0, "rejected_unknown_name"),
        (["left_base_joint"], [0.0], T0, "rejected_unknown_name"),  # has an encoder, not an actuator
        ([LEFT], [0.0], T0 - 21 * MS, "rejected_stale"),
        ([LEFT], [0.0], T0 + 21 * MS, "rejected_stale"),
        ([LEFT], [0.0], 0, "rejected_stale"),
        ([LEFT, RIGHT], [0.0], T0, "rejected_malformed"),
        ([LEFT, LEFT], [0.0, 0.0], T0, "rejected_malformed"),
    ],
)
def test_bad_commands_are_rejected_and_counted(names: list[str], efforts: list[float], stamp: int, counter: str) -> None:
    core = make_core()
    core.enable_frames()
    assert core.command_frames(names, efforts, stamp, T0) == []
    assert core.counters[counter] == 1
    assert core.counters["commands_accepted"] == 0
    assert core.last_rejection
    # a rejected command does not feed the watchdog
    assert len(core.tick(T0 + MS)) == 2


def test_fresh_stamp_accepted_and_zero_stamp_optional() -> None:
    core = make_core()
    core.enable_frames()
    assert len(core.command_frames([LEFT], [0.1], T0 - 19 * MS, T0)) == 1
    core = make_core(allow_zero_stamp=True)
    core.enable_frames()
    assert len(core.command_frames([LEFT], [0.1], 0, T0)) == 1


def test_commands_before_enable_are_rejected() -> None:
    core = make_core()
    assert core.command_frames([LEFT], [0.1], T0, T0) == []
    assert core.counters["rejected_inactive"] == 1
    assert core.tick(T0) == []


def test_watchdog_timing_with_a_synthetic_clock() -> None:
    core = make_core()
    period = 2 * MS  # 500 Hz
    core.enable_frames()
    assert len(core.tick(T0)) == 2  # no command yet: zero torque
    core.command_frames([LEFT, RIGHT], [1.0, 1.0], T0, T0)
    t = T0
    first_zero = None
    while t <= T0 + 60 * MS:
        t += period
        frames = core.tick(t)
        if frames:
            first_zero = t
            break
    assert first_zero is not None
    # zero torque within command_timeout plus one period, and not before command_timeout
    assert 20 * MS < first_zero - T0 <= 20 * MS + period
    torques = decode_torques(frames)
    assert set(torques) == {0x021, 0x022}
    assert all(c.torque == 0.0 and c.mode is TorqueMode.ZERO_TORQUE for c in torques.values())
    assert core.counters["watchdog_trips"] == 2  # one per actuator
    assert core.watchdog_active(t)
    # stays zeroing every tick until commands resume
    for _ in range(5):
        t += period
        assert len(core.tick(t)) == 2
    core.command_frames([LEFT, RIGHT], [0.5, 0.5], t, t)
    t += period
    assert core.tick(t) == []
    assert not core.watchdog_active(t)
    assert core.counters["watchdog_trips"] == 2


def test_watchdog_is_per_actuator() -> None:
    core = make_core()
    core.enable_frames()
    t = T0
    for _ in range(20):
        t += 2 * MS
        core.command_frames([LEFT], [0.3], t, t)
        frames = core.tick(t)
    assert [f.arbitration_id for f in frames] == [0x022]


# --- received frames ---------------------------------------------------------------------------


def test_complete_sample() -> None:
    data = default_data()
    data["devices"]["left_base_encoder"].update(direction=-1, offset=0.5)
    core = make_core(data)
    for i, fid in enumerate(FEEDBACK_IDS.values()):
        assert core.complete_sample() is None
        assert core.on_frame(feedback(fid, position=0.1 * (i + 1), velocity=-0.2, torque=0.75), T0 + i * 100) == "joint"
    sample = core.complete_sample()
    assert sample is not None
    assert sample.names == ("left_motor_joint", "right_motor_joint", "left_base_joint", "right_base_joint")
    assert sample.position == pytest.approx((0.1, 0.2, -0.3 + 0.5, 0.4), abs=1e-4)
    assert sample.velocity == pytest.approx((-0.2, -0.2, 0.2, -0.2))
    assert sample.effort[:2] == pytest.approx((0.75, 0.75))
    assert math.isnan(sample.effort[2]) and math.isnan(sample.effort[3])
    assert sample.stamp_ns == T0 + 300  # the newest frame's receive time
    assert core.complete_sample() is None
    core.on_frame(feedback(0x101, counter=1), T0 + 1000)
    assert core.complete_sample() is None  # only one joint has reported again


def test_gyro_sample_and_saturation() -> None:
    core = make_core()
    assert core.gyro_sample() is None
    assert core.on_frame(CODEC.encode(0x125, GyroRate(1.25)), T0) == "gyro"
    sample = core.gyro_sample()
    assert sample is not None and sample.rate == pytest.approx(1.25) and not sample.saturated
    assert sample.link == "base_link" and sample.stamp_ns == T0 and len(sample.covariance) == 9
    assert core.gyro_sample() is None
    # at the full scale (rate_range 34.9 rad/s; 20 ms later: a plausible change of rate)
    core.on_frame(CODEC.encode(0x125, GyroRate(34.9, counter=1)), T0 + 20 * MS)
    sample = core.gyro_sample()
    assert sample is not None and sample.saturated
    core.on_frame(CODEC.encode(0x125, GyroRate(33.0, saturated=True, counter=2)), T0 + 22 * MS)
    sample = core.gyro_sample()
    assert sample is not None and sample.saturated


def test_malformed_unknown_and_own_frames_are_counted_and_dropped() -> None:
    core = make_core()
    assert core.on_frame(can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(7)), T0) is None
    assert core.on_frame(can.Message(arbitration_id=0x701, is_extended_id=False, data=bytes([9, 0, 0, 0])), T0) is None
    assert core.on_frame(can.Message(arbitration_id=0x101, is_extended_id=True, data=bytes(8)), T0) is None
    assert core.on_frame(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)), T0) is None
    assert core.on_frame(can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=bytes(8)), T0) is None
    assert core.on_frame(CODEC.encode(0x021, TorqueCommand(0.0)), T0) is None
    assert core.counters["malformed_frames"] == 3
    assert core.counters["unknown_frames"] == 2
    assert core.counters["ignored_frames"] == 1
    assert "0x101" in core.last_malformed or "0x701" in core.last_malformed
    status = {d["name"]: d for d in core.diagnostics(T0)}
    assert status["driver: left_motor"]["values"]["malformed"] == "2"
    assert core.complete_sample() is None


def test_counter_gaps_count_dropped_frames() -> None:
    core = make_core()
    core.diagnostics(T0)
    for c in (0, 1, 4, 5, 9, 12):  # 4-bit counter: 2, 3 dropped, then 6, 7, 8 and 10, 11 (within the allowance)
        core.on_frame(feedback(0x103, counter=c), T0)
    assert core.counters["counter_gaps"] == 7
    assert core.counters["sequence_errors"] == 0
    status = {d["name"]: d for d in core.diagnostics(T0 + 10 * MS)}
    assert status["driver: left_base_encoder"]["level"] == WARN
    assert "dropped" in status["driver: left_base_encoder"]["message"]


def test_device_timeout_fault_zeroes_every_actuator_until_cleared() -> None:
    core = make_core()
    core.enable_frames(T0)
    t = T0
    # everything reports except the right base encoder
    for k in range(60):  # 120 ms
        t += 2 * MS
        for name, fid in FEEDBACK_IDS.items():
            if name != "right_base_encoder":
                core.on_frame(feedback(fid, counter=k % 16), t)
        core.on_frame(CODEC.encode(0x125, GyroRate(0.0, counter=k % 16)), t)
        core.command_frames([LEFT, RIGHT], [1.0, 1.0], t, t)
        frames = core.tick(t)
        if core.faulted:
            break
    assert core.faulted
    assert 100 * MS < t - T0 <= 102 * MS
    assert any("right_base_encoder: timeout" == r for r in core.fault_reasons())
    assert {c.torque for c in decode_torques(frames).values()} == {0.0}
    torques = decode_torques(core.command_frames([LEFT, RIGHT], [1.0, 1.0], t, t))
    assert set(torques) == {0x021, 0x022}
    assert all(c.torque == 0.0 and c.mode is TorqueMode.ZERO_TORQUE for c in torques.values())
    assert core.counters["suppressed_by_fault"] >= 1 and core.counters["device_timeouts"] == 1
    status = {d["name"]: d for d in core.diagnostics(t)}
    assert status["driver: right_base_encoder"]["level"] == ERROR
    assert status["driver: commands"]["level"] == ERROR
    assert "right_base_encoder: timeout" in status["driver: commands"]["message"]
    # clear faults: CLEAR_FAULTS to every DBC device
    cleared = core.clear_faults(t)
    assert sorted(f.arbitration_id for f in cleared) == [0x011, 0x012, 0x013, 0x014, 0x015]
    assert all(CODEC.decode(f) == ControlFrame(ControlCommand.CLEAR_FAULTS) for f in cleared)
    assert not core.faulted
    torques = decode_torques(core.command_frames([LEFT, RIGHT], [1.0, 1.0], t, t))
    assert torques[0x021].torque == pytest.approx(1.0)
    # once every device reports again, no fault comes back
    for _ in range(51):
        t += 2 * MS
        feed_all(core, t)  # now all report, including the right base encoder
        core.tick(t)
    assert not core.faulted
    # a device still silent after clear_faults latches again after a fresh device_timeout
    core2 = make_core()
    core2.enable_frames(T0)
    core2.tick(T0 + 101 * MS)
    assert core2.faulted and len(core2.fault_reasons()) == 5
    core2.clear_faults(T0 + 101 * MS)
    assert core2.tick(T0 + 150 * MS) and not core2.faulted
    core2.tick(T0 + 202 * MS)
    assert core2.faulted


def test_device_timeout_is_not_latched_while_disabled() -> None:
    core = make_core()
    core.tick(T0)
    core.tick(T0 + 500 * MS)
    assert not core.faulted
    status = {d["name"]: d for d in core.diagnostics(T0 + 500 * MS)}
    assert status["driver: gyro"]["level"] == STALE


def test_heartbeat_faults_latch() -> None:
    core = make_core()
    core.enable_frames(T0)
    assert core.on_frame(CODEC.encode(0x701, Heartbeat(DeviceState.ENABLED, frozenset({"command_timeout"}))), T0) == "heartbeat"
    assert not core.faulted  # a device-side timeout alone is informational
    core.on_frame(CODEC.encode(0x703, Heartbeat(DeviceState.FAULT, frozenset({"encoder"}), 41.0)), T0)
    assert core.faulted
    reasons = core.fault_reasons()
    assert "left_base_encoder: device state FAULT" in reasons and "left_base_encoder: device error encoder" in reasons
    core.on_frame(feedback(0x102, fault=True), T0)
    assert "right_motor: device reports fault (feedback)" in core.fault_reasons()
    values = {d["name"]: d for d in core.diagnostics(T0)}["driver: left_base_encoder"]["values"]
    assert values["device_state"] == "FAULT" and values["temperature_degC"] == "41"


def test_error_frames_bus_off_and_manual_recover() -> None:
    core = make_core()
    core.enable_frames(T0)
    core.command_frames([LEFT, RIGHT], [1.0, 1.0], T0, T0)
    warn = can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True, is_extended_id=False, data=bytes([0, CAN_ERR_CRTL_TX_WARNING, 0, 0, 0, 0, 0, 0]))
    passive = can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True, is_extended_id=False, data=bytes([0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0]))
    busoff = can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, is_extended_id=False, data=bytes(8))
    assert core.on_frame(warn, T0) == "error"
    assert core.bus_health is BusHealth.WARNING
    core.on_frame(passive, T0)
    assert core.bus_health is BusHealth.PASSIVE and not core.faulted
    assert core.recover(T0).reset_bus is False
    core.on_frame(busoff, T0 + MS)
    assert core.bus_health is BusHealth.BUS_OFF and core.faulted
    assert core.fault_reasons()[0] == "bus: bus_off"
    assert {c.torque for c in decode_torques(core.tick(T0 + 2 * MS)).values()} == {0.0}
    assert core.counters["error_frames"] == 3
    assert core.counters["bus_off_events"] == 1 and core.counters["error_passive_events"] == 1
    assert {d["name"]: d for d in core.diagnostics(T0 + 2 * MS)}["driver: CAN bus"]["level"] == ERROR
    assert not core.recovery_due(T0 + 2 * MS)  # auto_recover is off by default
    decision = core.recover(T0 + 2 * MS)
    assert decision.reset_bus and "attempt 1" in decision.message
    restarted = can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True, is_extended_id=False, data=bytes(8))
    core.on_frame(restarted, T0 + 3 * MS)
    assert core.bus_health is BusHealth.ACTIVE and not core.faulted
    # a data frame while bus-off also shows the controller is back
    core.set_bus_state(can.BusState.ERROR, T0 + 4 * MS)
    assert core.bus_health is BusHealth.BUS_OFF
    core.on_frame(feedback(0x101), T0 + 5 * MS)
    assert core.bus_health is BusHealth.ACTIVE
    core.set_bus_state(can.BusState.PASSIVE, T0 + 6 * MS)
    assert core.bus_health is BusHealth.PASSIVE


def test_auto_recover_backoff() -> None:
    data = default_data()
    data["driver"].update(auto_recover=True, recover_backoff_initial=0.1, recover_backoff_max=0.4)
    core = make_core(data)
    core.set_bus_state(BusHealth.BUS_OFF, T0)
    t = T0
    attempts = []
    while t <= T0 + 2000 * MS:
        if core.recovery_due(t):
            assert core.recover(t, manual=False).reset_bus
            attempts.append((t - T0) // MS)
        else:
            assert not core.recover(t, manual=False).reset_bus
        t += 10 * MS
    # delays 0.1, 0.2, 0.4, 0.4, ... s after the first immediate attempt
    assert attempts[:5] == [0, 100, 300, 700, 1100]
    assert core.recover(t, manual=True).reset_bus  # manual is never delayed
    # backoff resets after the bus stayed active for recover_backoff_max
    core.set_bus_state("active", t)
    core.tick(t + 400 * MS)
    core.set_bus_state("bus_off", t + 401 * MS)
    assert core.recovery_due(t + 401 * MS + 200 * MS)
    core.recover(t + 601 * MS, manual=False)
    assert core.recovery_due(t + 601 * MS + 100 * MS)


def test_send_errors_are_counted() -> None:
    core = make_core()
    core.on_send_error(can.CanOperationError("bus off"), T0)
    assert core.counters["tx_errors"] == 1


def test_diagnostics_are_plain_dicts() -> None:
    core = make_core()
    core.enable_frames(T0)
    core.diagnostics(T0)
    for k in range(50):
        feed_all(core, T0 + 2 * MS * (k + 1), counter=k % 16)
    core.command_frames([LEFT, RIGHT], [0.1, 0.1], T0 + 100 * MS, T0 + 100 * MS)
    status = core.diagnostics(T0 + 100 * MS)
    names = [d["name"] for d in status]
    assert names == [
        "driver: left_motor",
        "driver: right_motor",
        "driver: left_base_encoder",
        "driver: right_base_encoder",
        "driver: gyro",
        "driver: CAN bus",
        "driver: commands",
    ]
    for d in status:
        assert set(d) == {"name", "hardware_id", "level", "message", "values"}
        assert d["level"] in (OK, WARN, ERROR, STALE)
        assert all(isinstance(k, str) and isinstance(v, str) for k, v in d["values"].items())
    by_name = {d["name"]: d for d in status}
    assert all(by_name[n]["level"] == OK for n in names), [(d["name"], d["message"]) for d in status]
    assert float(by_name["driver: left_motor"]["values"]["frame_rate_hz"]) == pytest.approx(500.0)
    assert float(by_name["driver: CAN bus"]["values"]["load_fraction"]) == pytest.approx(0.4066)
    assert by_name["driver: commands"]["values"]["commands_accepted"] == "1"


# --- bus budget --------------------------------------------------------------------------------


def test_bus_budget_default_table_500hz_1mbit() -> None:
    budget = make_core().bus_budget()
    # per 2 ms cycle: 2 TorqueCommand (4 B, 92 bit) + 4 Feedback (8 B, 132 bit) + 1 Gyro_Rate (4 B, 92 bit)
    # = 804 bit -> 402000 bit/s; 5 heartbeats (4 B, 92 bit) at 10 Hz = 4600 bit/s
    assert budget.bits_per_second == pytest.approx(406_600)
    assert budget.load == pytest.approx(0.4066)
    assert budget.frames_per_second == pytest.approx(3550)
    assert not budget.warning
    fast = make_core().bus_budget(control_rate=1000.0)
    assert fast.load == pytest.approx(0.8086) and fast.warning
    slow_bus = make_core().bus_budget(bitrate=500_000)
    assert slow_bus.load == pytest.approx(0.8132) and slow_bus.warning


def test_bus_budget_mit_actuators() -> None:
    budget = make_core(mit_data()).bus_budget()
    # MIT: 8-byte command + worst-case 8-byte reply per actuator per cycle
    expected = 500 * (2 * (132 + 132) + 2 * 132 + 92) + 3 * 92 * 10
    assert budget.bits_per_second == pytest.approx(expected)


# --- MIT actuators through the core ------------------------------------------------------------


def test_mit_actuators_enable_command_reply() -> None:
    core = make_core(mit_data("AK80-9"))
    model = MODELS["AK80-9"]
    frames = core.enable_frames(T0)
    assert [(f.arbitration_id, bytes(f.data)) for f in frames[:1]] == [(1, mit.ENTER_MOTOR_MODE)]
    assert frames[2].arbitration_id == 2 and bytes(frames[2].data) == mit.ENTER_MOTOR_MODE
    zero = mit.unpack_command(bytes(frames[1].data), model)
    assert (zero.kp, zero.kd) == (0.0, 0.0) and abs(zero.torque) <= mit.quantum(-18, 18, 12)
    cmd = core.command_frames([LEFT, RIGHT], [2.5, -100.0], T0, T0)
    out = [mit.unpack_command(bytes(f.data), model) for f in cmd]
    assert out[0].torque == pytest.approx(2.5, abs=mit.quantum(-18, 18, 12))
    assert out[1].torque == pytest.approx(-6.0, abs=mit.quantum(-18, 18, 12))
    assert all(c.kp == 0.0 and c.kd == 0.0 for c in out)
    reply = can.Message(arbitration_id=0, is_extended_id=False, data=mit.pack_reply(1, 0.5, -1.0, 2.0, model))
    assert core.on_frame(reply, T0) == "joint"
    values = {d["name"]: d for d in core.diagnostics(T0)}["driver: left_motor"]["values"]
    assert float(values["position"]) == pytest.approx(0.5, abs=1e-3)
    assert float(values["effort"]) == pytest.approx(2.0, abs=0.01)
    # unknown motor id in data[0]
    assert core.on_frame(can.Message(arbitration_id=0, is_extended_id=False, data=mit.pack_reply(7, 0, 0, 0, model)), T0) is None
    assert core.counters["unknown_frames"] == 1
    # short reply is malformed
    assert core.on_frame(can.Message(arbitration_id=0, is_extended_id=False, data=bytes([1, 2, 3])), T0) is None
    assert core.counters["malformed_frames"] == 1
    # 8-byte reply with an error code latches a fault
    core.on_frame(can.Message(arbitration_id=0, is_extended_id=False, data=mit.pack_reply(2, 0, 0, 0, model, 40, 2)), T0)
    assert "right_motor: MIT error code 2 (over current)" in core.fault_reasons()
    frames = core.disable_frames()
    assert [bytes(f.data) for f in frames[2:]] == [mit.EXIT_MOTOR_MODE, mit.EXIT_MOTOR_MODE]


# --- a real python-can virtual bus -------------------------------------------------------------


def test_frames_over_a_python_can_virtual_bus() -> None:
    channel = f"fivebar-test-{uuid.uuid4()}"
    core = make_core()
    with can.Bus(interface="virtual", channel=channel) as host, can.Bus(interface="virtual", channel=channel) as device:
        for frame in core.enable_frames(T0):
            host.send(frame)
        got = [device.recv(timeout=1.0) for _ in range(6)]
        assert all(m is not None for m in got)
        assert [m.arbitration_id for m in got if m is not None] == [0x031, 0x011, 0x021, 0x032, 0x012, 0x022]
        for frame in core.command_frames([LEFT, RIGHT], [0.8, -0.4], T0, T0):
            host.send(frame)
        commands = [device.recv(timeout=1.0) for _ in range(2)]
        torques = decode_torques([m for m in commands if m is not None])
        assert torques[0x021].torque == pytest.approx(0.8) and torques[0x022].torque == pytest.approx(-0.4)
        # the "devices" answer
        for i, fid in enumerate(FEEDBACK_IDS.values()):
            device.send(feedback(fid, position=0.25 * i, velocity=0.5, torque=0.1, counter=3))
        device.send(CODEC.encode(0x125, GyroRate(-0.75)))
        device.send(can.Message(arbitration_id=0x3FF, is_extended_id=False, data=b"\x01\x02"))
        device.send(can.Message(arbitration_id=0x104, is_extended_id=False, data=b"\x00" * 3))
        kinds = []
        for k in range(7):
            msg = host.recv(timeout=1.0)
            assert msg is not None
            kinds.append(core.on_frame(msg, T0 + (k + 1) * MS))
        assert kinds == ["joint", "joint", "joint", "joint", "gyro", None, None]
        sample = core.complete_sample()
        assert sample is not None
        assert sample.position == pytest.approx((0.0, 0.25, 0.5, 0.75), abs=1e-4)
        assert sample.stamp_ns == T0 + 4 * MS
        gyro = core.gyro_sample()
        assert gyro is not None and gyro.rate == pytest.approx(-0.75)
        assert core.counters["unknown_frames"] == 1 and core.counters["malformed_frames"] == 1
        for frame in core.disable_frames():
            host.send(frame)
        tail = [device.recv(timeout=1.0) for _ in range(4)]
        assert [m.arbitration_id for m in tail if m is not None] == [0x021, 0x022, 0x011, 0x012]


def test_table_copy_is_independent() -> None:
    # parse_device_table must not keep references into the caller's dict
    data = default_data()
    table = table_from(copy.deepcopy(data))
    data["devices"]["left_motor"]["can_ids"]["command"] = 0x7FF
    assert table.devices["left_motor"].can_ids["command"] == 0x021


# --- the parts DriverCore composes: protocol adapters, fault monitor, bus I/O ----------------------


def test_protocol_adapters_are_made_for_the_protocols_in_use() -> None:
    assert set(protocol_adapters(table_from(default_data()), CODEC)) == {"fivebar_dbc"}
    adapters = protocol_adapters(table_from(mit_data()), CODEC)
    assert set(adapters) == {"fivebar_dbc", "mit"}  # MIT actuators, DBC sensors
    assert isinstance(adapters["fivebar_dbc"], DbcAdapter) and adapters["fivebar_dbc"].codec is CODEC


def test_dbc_adapter_counts_torque_commands_per_actuator_and_splits_heartbeat_faults() -> None:
    table = table_from(default_data())
    dbc = DbcAdapter("test.yaml", CODEC)
    for device in table.devices.values():
        dbc.register(device)
    left, right = table.devices["left_motor"], table.devices["right_motor"]
    counters = [CODEC.decode(dbc.torque(left, 0.5, zero=False)).counter for _ in range(257)]
    assert counters[:3] == [0, 1, 2] and counters[255:] == [255, 0]  # mod 256
    zero = CODEC.decode(dbc.torque(right, 3.0, zero=True))  # right's own counter starts at 0
    assert isinstance(zero, TorqueCommand) and zero.counter == 0 and zero.mode is TorqueMode.ZERO_TORQUE
    hb = CODEC.encode(0x701, Heartbeat(DeviceState.FAULT, frozenset({"command_timeout", "over_current"})))
    assert dbc.route(hb) == "left_motor"
    reading = dbc.decode(left, hb)
    # the device-side watchdog doing its job is not a fault; the rest latch in a fixed order
    assert isinstance(reading, StatusReading)
    assert reading.faults == ("device state FAULT", "device error over_current")
    fb = dbc.decode(left, feedback(0x101, 0.25, fault=True, counter=7))
    assert isinstance(fb, FeedbackReading) and fb.position == pytest.approx(0.25, abs=1e-3)
    assert fb.faults == ("device reports fault (feedback)",) and fb.counter is not None and fb.counter.value == 7
    assert dbc.route(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8))) is None


def test_mit_adapter_routes_by_motor_id_and_names_the_id_of_bad_replies() -> None:
    table = table_from(mit_data("AK80-9"))
    adapter = MitAdapter("test.yaml")
    left = table.devices["left_motor"]
    assert adapter.register(left) == ({1}, {0})
    model = MODELS["AK80-9"]
    reply = can.Message(arbitration_id=0, is_extended_id=False,
                        data=mit.pack_reply(1, 0.5, 0.0, 1.0, model, temperature=40, error=2))
    assert adapter.route(reply) == "left_motor"
    reading = adapter.decode(left, reply)
    assert isinstance(reading, FeedbackReading) and reading.error_code == 2 and reading.temperature == 40.0
    assert reading.faults == ("MIT error code 2 (over current)",)
    other_motor = can.Message(arbitration_id=0, is_extended_id=False, data=mit.pack_reply(9, 0, 0, 0, model))
    assert adapter.route(other_motor) is None
    with pytest.raises(CanFrameError, match="with no data"):
        adapter.route(can.Message(arbitration_id=0, is_extended_id=False, data=b""))
    with pytest.raises(CanFrameError, match="id=0x000"):
        adapter.decode(left, can.Message(arbitration_id=0, is_extended_id=False, data=bytes([1, 2, 3])))
    assert [bytes(f.data) for f in adapter.enable(left, 0.05) + adapter.disable(left)] == [
        mit.ENTER_MOTOR_MODE, mit.EXIT_MOTOR_MODE]
    assert adapter.clear_faults(left) is None  # MIT firmware has no clear over CAN


def _monitor(**driver: float) -> tuple[FaultMonitor, dict[str, int]]:
    data = default_data()
    data["driver"].update(driver)
    table = table_from(data)
    counters = dict.fromkeys(("error_frames", "bus_off_events", "error_passive_events", "warning_events",
                              "device_timeouts", "device_faults", "faults_cleared", "recover_attempts"), 0)
    return FaultMonitor(table.devices, table.driver, 0.1, False, counters), counters


def test_fault_monitor_timeout_counts_from_the_later_of_last_frame_and_restart() -> None:
    monitor, counters = _monitor()
    assert not monitor.timed_out(None, T0)  # not started, never heard: nothing to time from
    monitor.restart(T0)
    assert not monitor.timed_out(None, T0 + 100 * MS)  # exactly device_timeout: still fine
    assert monitor.timed_out(None, T0 + 100 * MS + 1)
    assert not monitor.timed_out(T0 + 50 * MS, T0 + 150 * MS)
    assert monitor.timed_out(T0 + 50 * MS, T0 + 150 * MS + 1)
    monitor.restart(T0 + 200 * MS)  # a restart is a fresh grace even for a long-silent device
    assert not monitor.timed_out(T0, T0 + 250 * MS)
    monitor.check_timeouts([("gyro", T0), ("left_motor", T0 + 240 * MS)], T0 + 301 * MS)
    assert monitor.reasons() == ["gyro: timeout"] and counters["device_timeouts"] == 1
    monitor.latch("gyro", "timeout", T0 + 400 * MS)  # latched once, counted once
    monitor.latch("gyro", "device error over_current", T0 + 400 * MS)
    assert (counters["device_timeouts"], counters["device_faults"]) == (1, 1)
    assert monitor.latched["gyro"] == {"timeout": T0 + 301 * MS, "device error over_current": T0 + 400 * MS}
    monitor.clear(None)
    assert not monitor.faulted and monitor.start_ns is None and counters["faults_cleared"] == 1


def test_fault_monitor_warning_does_not_hide_bus_off() -> None:
    monitor, counters = _monitor()
    busoff = can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, is_extended_id=False, data=bytes(8))
    warn = can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True, is_extended_id=False,
                       data=bytes([0, CAN_ERR_CRTL_TX_WARNING, 0, 0, 0, 0, 0, 0]))
    monitor.on_error_frame(busoff, T0)
    monitor.on_error_frame(warn, T0 + MS)
    assert monitor.health is BusHealth.BUS_OFF and monitor.faulted
    monitor.on_error_frame(busoff, T0 + 2 * MS)  # still the same bus-off: one event
    assert counters["bus_off_events"] == 1 and counters["warning_events"] == 0 and counters["error_frames"] == 3
    monitor.on_data_frame(T0 + 3 * MS)
    assert monitor.health is BusHealth.ACTIVE and not monitor.faulted


def test_bus_io_sends_in_order_and_reports_each_failed_frame() -> None:
    channel = f"fivebar-test-{uuid.uuid4().hex}"
    host, device = open_bus("virtual", channel, 1_000_000), open_bus("virtual", channel)
    try:
        assert len(virtual_channel_buses(channel)) == 2
        frames = [can.Message(arbitration_id=i, is_extended_id=False, data=bytes([i])) for i in (1, 2, 3)]
        assert send_frames(host, frames, 0.01) == 3
        got = [device.recv(timeout=1.0) for _ in frames]
        assert [m.arbitration_id for m in got if m is not None] == [1, 2, 3]
        close_bus(host)
        close_bus(host)  # twice is harmless
        failed: list[int] = []
        assert send_frames(host, frames, 0.01, lambda m, exc: failed.append(m.arbitration_id)) == 0
        assert failed == [1, 2, 3]  # each failure reported, the rest still tried
        assert send_frames(None, frames, 0.01) == 0
        assert len(virtual_channel_buses(channel)) == 1
    finally:
        close_bus(host)
        close_bus(device)
