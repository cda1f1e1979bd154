"""The CAN robot emulator's parts without a bus or a thread: device models, plant stepper, garbage frames.

Synthetic times (s) and a fixed plant view, so every comparison is exact; the emulator as a whole
(bus loop, fault injection, against the driver node) is tested in test_driver_node.py.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import yaml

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
from fivebar_ros.can.devices import DeviceTable, parse_device_table
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.can_devices import (
    DEFAULT_DBC_FIRMWARE_LIMIT,
    DbcActuatorModel,
    Firmware,
    GyroModel,
    MitActuatorModel,
    device_model,
)
from fivebar_ros.sim.can_garbage import GARBAGE_KINDS, GarbageFrames
from fivebar_ros.sim.plant import RollingPlant
from fivebar_ros.sim.plant_stepper import MAX_STEP_PERIODS, PlantStepper

REPO = Path(__file__).resolve().parents[1]
CODEC = DbcCodec.load()
MODELS = mit.load_mit_models()


def _data() -> dict[str, Any]:
    return yaml.safe_load((REPO / "config" / "devices.yaml").read_text())


def _table(use_mit: bool = False) -> DeviceTable:
    data = _data()
    if use_mit:
        for i, name in enumerate(("left_motor", "right_motor"), start=1):
            data["devices"][name].update(protocol="mit", mit_model="AK80-9", can_ids={"command": i, "reply": 0})
    return parse_device_table(data, MODELS, source="test.yaml")


@dataclass
class View:
    """A fixed plant view: every joint at ``q`` rad, ``qd`` rad/s."""

    position: dict[str, float] = field(default_factory=dict)
    velocity: dict[str, float] = field(default_factory=dict)
    gyro_rate: float = 0.0


def _view(table: DeviceTable, q: float = 0.0, qd: float = 0.0, gyro: float = 0.0) -> View:
    joints = [str(d.joint) for d in table.devices.values() if d.joint]
    return View(dict.fromkeys(joints, q), dict.fromkeys(joints, qd), gyro)


def _firmware(events: list[tuple[str, str, float]], **kw: Any) -> Firmware:
    return Firmware(CODEC, lambda d, k, v: events.append((d, k, v)), **kw)


def _control(frame_id: int, command: ControlCommand) -> can.Message:
    return CODEC.encode(frame_id, ControlFrame(command))


def test_dbc_actuator_enable_clamp_feedback_and_fault_refusal() -> None:
    table = _table()
    events: list[tuple[str, str, float]] = []
    model = device_model(table.devices["left_motor"], _firmware(events))
    assert isinstance(model, DbcActuatorModel) and model.stage is not None
    assert model.stage.limit == DEFAULT_DBC_FIRMWARE_LIMIT
    view = _view(table, q=0.3)
    assert sorted(model.rx_ids()) == [0x011, 0x021, 0x031]
    model.on_frame(_control(0x011, ControlCommand.ENABLE), 1.0, view)
    replies = model.on_frame(CODEC.encode(0x021, TorqueCommand(20.0, TorqueMode.TORQUE)), 1.001, view)
    assert model.stage.received == pytest.approx(20.0, abs=0.01) and model.stage.applied == DEFAULT_DBC_FIRMWARE_LIMIT
    (fb,) = [CODEC.decode(m) for m in replies]
    assert isinstance(fb, JointFeedback) and fb.enabled is True and fb.fault is False
    assert fb.torque == pytest.approx(DEFAULT_DBC_FIRMWARE_LIMIT, abs=0.01)
    assert fb.position == pytest.approx(table.devices["left_motor"].device_position(0.3), abs=1e-3)
    model.inject_fault("over_current")  # disables the stage; ENABLE is refused until CLEAR_FAULTS
    model.update(1.002, view)
    assert model.stage.applied == 0.0
    model.on_frame(_control(0x011, ControlCommand.ENABLE), 1.003, view)
    assert not model.stage.enabled and events[-1] == ("left_motor", "ignored", 0.0)
    model.on_frame(_control(0x011, ControlCommand.CLEAR_FAULTS), 1.004, view)
    model.on_frame(_control(0x011, ControlCommand.ENABLE), 1.005, view)
    assert model.stage.enabled and model.stage.received == 0.0  # re-armed at zero
    assert [k for _, k, _ in events] == ["enable", "torque", "ignored", "clear_faults", "enable"]


def test_dbc_actuator_device_side_watchdog() -> None:
    table = _table()
    events: list[tuple[str, str, float]] = []
    model = device_model(table.devices["right_motor"], _firmware(events))
    assert model.stage is not None
    view = _view(table)
    model.on_frame(CODEC.encode(0x032, TimeoutConfig(0.05)), 0.0, view)
    model.on_frame(_control(0x012, ControlCommand.ENABLE), 1.0, view)
    model.on_frame(CODEC.encode(0x022, TorqueCommand(2.0)), 1.01, view)
    model.update(1.055, view)  # within the timeout of the command: applied
    assert model.stage.applied == pytest.approx(2.0, abs=0.01) and not model.stage.timeout_active
    model.update(1.065, view)
    assert model.stage.applied == 0.0 and model.stage.timeout_active
    (hb,) = [CODEC.decode(m) for m in model.heartbeat(1.065)]
    assert isinstance(hb, Heartbeat) and hb.state is DeviceState.ENABLED and "command_timeout" in hb.errors
    model.on_frame(CODEC.encode(0x022, TorqueCommand(1.0)), 1.07, view)  # the next command resumes
    assert model.stage.applied == pytest.approx(1.0, abs=0.01) and not model.stage.timeout_active


def test_mit_actuator_pd_law_zero_offset_and_error_code() -> None:
    table = _table(use_mit=True)
    events: list[tuple[str, str, float]] = []
    device = table.devices["left_motor"]
    model = device_model(device, _firmware(events), mit_timeout=None)
    assert isinstance(model, MitActuatorModel) and model.stage is not None
    view = _view(table, q=0.2, qd=0.5)
    mmodel = MODELS["AK80-9"]
    model.on_frame(can.Message(arbitration_id=1, is_extended_id=False, data=mit.ENTER_MOTOR_MODE), 1.0, view)
    data = mit.pack_command(mit.MitCommand(0.4, 0.0, 10.0, 0.5, 0.3), mmodel)
    (reply,) = model.on_frame(can.Message(arbitration_id=1, is_extended_id=False, data=data), 1.001, view)
    c = mit.unpack_command(data, mmodel)  # the quantised command the firmware saw
    p, v = device.device_position(0.2), device.device_velocity(0.5)
    want = c.kp * (c.position - p) + c.kd * (c.velocity - v) + c.torque
    assert model.stage.applied == pytest.approx(want, abs=1e-12)
    r = mit.unpack_reply(bytes(reply.data), mmodel)
    assert reply.arbitration_id == 0 and r.motor_id == 1 and r.error == 0
    assert r.torque == pytest.approx(want, abs=2 * mit.quantum(mmodel.t_min, mmodel.t_max, mit.T_BITS))
    (zeroed,) = model.on_frame(can.Message(arbitration_id=1, is_extended_id=False, data=mit.SET_ZERO_POSITION),
                               1.002, view)
    assert mit.unpack_reply(bytes(zeroed.data), mmodel).position == pytest.approx(0.0, abs=1e-3)
    model.inject_fault("over_current")
    (faulted,) = model.on_frame(can.Message(arbitration_id=1, is_extended_id=False, data=mit.ENTER_MOTOR_MODE),
                                1.003, view)
    assert mit.unpack_reply(bytes(faulted.data), mmodel).error == 2  # over current
    assert not model.stage.enabled and model.heartbeat(5.0) == []  # MIT firmware has no heartbeat
    bad = model.on_frame(can.Message(arbitration_id=1, is_extended_id=False, data=b"\x01\x02"), 1.004, view)
    assert bad == [] and model.rx_malformed == 1  # a malformed command is not answered


def test_gyro_saturates_and_heartbeats_keep_their_cycle() -> None:
    table = _table()
    model = device_model(table.devices["gyro"], _firmware([]))
    assert isinstance(model, GyroModel)
    device = table.devices["gyro"]
    (frame,) = [CODEC.decode(m) for m in model.stream(_view(table, gyro=1.5))]
    assert isinstance(frame, GyroRate) and not frame.saturated
    assert frame.rate == pytest.approx(device.device_rate(1.5), abs=1e-3)
    (frame,) = [CODEC.decode(m) for m in model.stream(_view(table, gyro=100.0))]
    assert isinstance(frame, GyroRate) and frame.saturated
    assert abs(frame.rate) == pytest.approx(device.rate_range, abs=1e-2)
    sent = [t for t in (0.0, 0.05, 0.1, 0.15, 0.2, 0.35) if model.heartbeat(t)]
    assert sent == [0.0, 0.1, 0.2, 0.35]  # 100 ms cycle; a late one restarts the cycle from now


def test_plant_stepper_caps_a_late_step_and_holds() -> None:
    plant = RollingPlant(RobotModel.load(), case="A")
    stepper = PlantStepper(plant, period=0.002)
    stepper.start(10.0)
    t0 = plant.t
    stepper.step(11.0, {})  # one second late: at most MAX_STEP_PERIODS periods are integrated
    assert plant.t - t0 == pytest.approx(MAX_STEP_PERIODS * 0.002, abs=1e-9)
    assert stepper.error == "" and len(stepper.history()) == 1
    held = PlantStepper(RollingPlant(RobotModel.load(), case="A"), period=0.002, hold=True)
    before = dict(held.position)
    held.start(0.0)
    held.step(0.004, {})
    assert held.plant.t == 0.0 and held.position == before


def test_plant_stepper_readings_follow_the_joints_across_a_landing() -> None:
    """The Sec. 4.1 push with zero torque falls back and folds link 2 flat onto the floor, a landing
    into case B: the plant's physical view, defined to a turn, moves some joints by 2 pi there; the
    devices' readings follow each joint (no step of more than a few steps' motion) and keep the
    plant's readings to whole turns."""
    plant = RollingPlant(RobotModel.load(), case="A")
    stepper = PlantStepper(plant, period=0.002)
    stepper.start(0.0)
    jumps, largest = 0, 0.0
    for k in range(1, 200):
        before, raw_before = dict(stepper.position), plant.sensors().position.copy()
        stepper.step(0.002 * k, {})
        raw = plant.sensors().position
        jumps += int(np.max(np.abs(raw - raw_before)) > math.pi)
        largest = max(largest, max(abs(stepper.position[j] - before[j]) for j in before))
        turns = (np.array(list(stepper.position.values())) - raw) / (2.0 * math.pi)
        assert np.allclose(turns, np.round(turns), atol=1e-9)
    assert plant.landings == 1 and jumps >= 1  # the raw view jumps at the landing
    assert largest < 0.2  # rad in one 2 ms period: the joints move at most ~10 rad/s here


def test_garbage_frames_avoid_every_used_id_and_fit_the_table() -> None:
    dbc_table, mit_table = _table(), _table(use_mit=True)
    garbage = GarbageFrames(dbc_table, CODEC, random.Random(1))
    assert "mit_short" not in garbage.kinds() and "mit_short" in GarbageFrames(mit_table, CODEC, random.Random(1)).kinds()
    used = {i for d in dbc_table.devices.values() for i in d.can_ids.values()} | set(CODEC.frame_ids())
    ids = set()
    for _ in range(300):
        msg = garbage.frame("unknown_id")
        assert msg is not None
        ids.add(msg.arbitration_id)
    assert not ids & used
    assert garbage.frame("mit_short") is None  # nothing to imitate in an all-DBC table
    assert set(garbage.kinds()) <= set(GARBAGE_KINDS)
    with pytest.raises(ValueError, match="garbage kind"):
        garbage.frame("nonsense")
