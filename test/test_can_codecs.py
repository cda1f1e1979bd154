"""Codec tests (no ROS): the DBC layout, DBC and MIT round trips, MIT scaling at the range limits."""

from __future__ import annotations

import math
import random
import struct
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fivebar_ros.can import docgen, mit
from fivebar_ros.can.bus_budget import bus_load, frame_bits, FrameRate
from fivebar_ros.can.dbc_codec import (
    ERROR_FLAG_SIGNALS,
    KINDS,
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
    _Layout,
    kind_of_message,
)
from fivebar_ros.errors import CanFrameError, DeviceConfigError

REPO = Path(__file__).resolve().parents[1]

CODEC = DbcCodec.load()
MODELS = mit.load_mit_models()

EXPECTED_DLC = {"Control": 1, "TorqueCommand": 4, "TimeoutConfig": 2, "Feedback": 8, "Rate": 4, "Heartbeat": 4}
FUNCTION_BASE = {"Control": 0x010, "TorqueCommand": 0x020, "TimeoutConfig": 0x030, "Feedback": 0x100, "Rate": 0x120, "Heartbeat": 0x700}
NODE_ID = {"LeftMotor": 1, "RightMotor": 2, "LeftBaseEnc": 3, "RightBaseEnc": 4, "Gyro": 5}


def _scale(frame_id: int, signal: str) -> float:
    return float(CODEC.message(frame_id).get_signal_by_name(signal).scale)


def _range(frame_id: int, signal: str) -> tuple[float, float]:
    return CODEC.signal_range(frame_id, signal)


def _in_range(frame_id: int, signal: str) -> st.SearchStrategy[float]:
    lo, hi = _range(frame_id, signal)
    return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)


# --- DBC layout --------------------------------------------------------------------------------


def test_dbc_ids_are_unique_11_bit_and_follow_the_scheme() -> None:
    messages = CODEC.database.messages
    ids = [m.frame_id for m in messages]
    assert len(ids) == len(set(ids))
    for m in messages:
        assert not m.is_extended_frame, m.name
        assert 0 <= m.frame_id <= 0x7FF, m.name
        device, kind = m.name.rsplit("_", 1)
        assert kind in KINDS and kind_of_message(m) == kind
        assert m.frame_id == FUNCTION_BASE[kind] + NODE_ID[device], m.name


def test_dbc_dlc_per_kind_and_expected_messages() -> None:
    for m in CODEC.database.messages:
        assert m.length == EXPECTED_DLC[kind_of_message(m)], m.name
    names = {m.name for m in CODEC.database.messages}
    for device in NODE_ID:
        assert f"{device}_Control" in names and f"{device}_Heartbeat" in names
    for device in ("LeftMotor", "RightMotor"):
        assert {f"{device}_TorqueCommand", f"{device}_TimeoutConfig", f"{device}_Feedback"} <= names
    assert {"LeftBaseEnc_Feedback", "RightBaseEnc_Feedback", "Gyro_Rate"} <= names


def test_dbc_signals_do_not_overlap_and_fit_the_dlc() -> None:
    for m in CODEC.database.messages:
        used: dict[int, str] = {}
        for sig in m.signals:
            assert sig.byte_order == "little_endian", (m.name, sig.name)
            bits = range(sig.start, sig.start + sig.length)
            assert bits.stop <= 8 * m.length, (m.name, sig.name)
            for bit in bits:
                assert bit not in used, f"{m.name}: {sig.name} overlaps {used[bit]} at bit {bit}"
                used[bit] = sig.name


def test_dbc_torque_only_where_a_sensor_exists() -> None:
    assert CODEC.has_signal(0x101, "Torque") and CODEC.has_signal(0x102, "Torque")
    assert not CODEC.has_signal(0x103, "Torque") and not CODEC.has_signal(0x104, "Torque")
    for fid in CODEC.frame_ids("Feedback") + CODEC.frame_ids("Rate"):
        assert CODEC.has_signal(fid, "Counter") and CODEC.has_signal(fid, "Fault")
    assert CODEC.has_signal(0x125, "Saturated")
    for fid in CODEC.frame_ids("Heartbeat"):
        for sig in ERROR_FLAG_SIGNALS:
            assert CODEC.has_signal(fid, sig)


def test_dbc_cycle_times() -> None:
    for m in CODEC.database.messages:
        kind = kind_of_message(m)
        if kind in ("TorqueCommand", "Feedback", "Rate"):
            assert m.cycle_time == 2
        elif kind == "Heartbeat":
            assert m.cycle_time == 100
        else:
            assert not m.cycle_time


def test_docs_are_generated_from_the_dbc() -> None:
    committed = (REPO / "docs" / "can_protocol.md").read_text()
    assert committed == docgen.render(), "regenerate: python -m fivebar_ros.can.docgen > docs/can_protocol.md"


# --- DBC round trips ---------------------------------------------------------------------------


@settings(max_examples=200)
@given(
    fid=st.sampled_from([0x021, 0x022]),
    torque=_in_range(0x021, "Torque"),
    mode=st.sampled_from(list(TorqueMode)),
    counter=st.integers(min_value=0, max_value=10_000),
)
def test_torque_command_round_trip(fid: int, torque: float, mode: TorqueMode, counter: int) -> None:
    msg = CODEC.encode(fid, TorqueCommand(torque, mode, counter))
    assert msg.arbitration_id == fid and not msg.is_extended_id and msg.dlc == 4
    out = CODEC.decode(msg)
    assert isinstance(out, TorqueCommand)
    assert abs(out.torque - torque) <= _scale(fid, "Torque") / 2 + 1e-9
    assert out.mode is mode and out.counter == counter % 256


@settings(max_examples=200)
@given(
    fid=st.sampled_from([0x101, 0x102, 0x103, 0x104]),
    position=_in_range(0x101, "Position"),
    velocity=_in_range(0x101, "Velocity"),
    torque=_in_range(0x101, "Torque"),
    fault=st.booleans(),
    enabled=st.booleans(),
    timeout=st.booleans(),
    counter=st.integers(min_value=0, max_value=15),
)
def test_feedback_round_trip(
    fid: int, position: float, velocity: float, torque: float, fault: bool, enabled: bool, timeout: bool, counter: int
) -> None:
    msg = CODEC.encode(fid, JointFeedback(position, velocity, torque, fault, counter, enabled, timeout))
    assert msg.dlc == 8
    out = CODEC.decode(msg)
    assert isinstance(out, JointFeedback)
    assert abs(out.position - position) <= _scale(fid, "Position") / 2 + 1e-9
    assert abs(out.velocity - velocity) <= _scale(fid, "Velocity") / 2 + 1e-9
    assert out.fault is fault and out.counter == counter
    if CODEC.has_signal(fid, "Torque"):
        assert out.torque is not None and abs(out.torque - torque) <= _scale(fid, "Torque") / 2 + 1e-9
        assert out.enabled is enabled and out.timeout_active is timeout
    else:
        assert out.torque is None and out.enabled is None and out.timeout_active is None


@settings(max_examples=200)
@given(rate=_in_range(0x125, "RateZ"), saturated=st.booleans(), fault=st.booleans(), counter=st.integers(0, 100))
def test_gyro_round_trip(rate: float, saturated: bool, fault: bool, counter: int) -> None:
    out = CODEC.decode(CODEC.encode(0x125, GyroRate(rate, saturated, fault, counter)))
    assert isinstance(out, GyroRate)
    assert abs(out.rate - rate) <= _scale(0x125, "RateZ") / 2 + 1e-9
    assert out.saturated is saturated and out.fault is fault and out.counter == counter % 16


@given(
    fid=st.sampled_from(list(range(0x701, 0x706))),
    state=st.sampled_from(list(DeviceState)),
    errors=st.frozensets(st.sampled_from(sorted(ERROR_FLAG_SIGNALS.values()))),
    temperature=st.integers(min_value=-128, max_value=127),
    counter=st.integers(min_value=0, max_value=255),
)
def test_heartbeat_round_trip(fid: int, state: DeviceState, errors: frozenset[str], temperature: int, counter: int) -> None:
    out = CODEC.decode(CODEC.encode(fid, Heartbeat(state, errors, float(temperature), counter)))
    assert out == Heartbeat(state, errors, float(temperature), counter)


@given(fid=st.sampled_from([0x031, 0x032]), timeout=_in_range(0x031, "Timeout"))
def test_timeout_config_round_trip(fid: int, timeout: float) -> None:
    out = CODEC.decode(CODEC.encode(fid, TimeoutConfig(timeout)))
    assert isinstance(out, TimeoutConfig) and abs(out.timeout - timeout) <= 0.0005 + 1e-12


@pytest.mark.parametrize("fid", list(range(0x011, 0x016)))
@pytest.mark.parametrize("command", list(ControlCommand))
def test_control_round_trip(fid: int, command: ControlCommand) -> None:
    msg = CODEC.encode(fid, ControlFrame(command))
    assert msg.dlc == 1 and bytes(msg.data) == bytes([int(command)])
    assert CODEC.decode(msg) == ControlFrame(command)


def test_encode_saturates_out_of_range_and_rejects_nan() -> None:
    out = CODEC.decode(CODEC.encode(0x021, TorqueCommand(1e6)))
    assert isinstance(out, TorqueCommand) and out.torque == pytest.approx(32.767)
    out = CODEC.decode(CODEC.encode(0x021, TorqueCommand(-1e6)))
    assert isinstance(out, TorqueCommand) and out.torque == pytest.approx(-32.768)
    with pytest.raises(ValueError, match="not finite"):
        CODEC.encode(0x021, TorqueCommand(float("nan")))
    with pytest.raises(CanFrameError, match="not a Feedback frame"):
        CODEC.encode(0x021, JointFeedback(0.0, 0.0))


def test_torque_layout_is_int16_millinewton_metres_little_endian() -> None:
    msg = CODEC.encode(0x021, TorqueCommand(1.234, TorqueMode.TORQUE, 7))
    assert bytes(msg.data) == struct.pack("<hBB", 1234, 1, 7)
    msg = CODEC.encode(0x022, TorqueCommand(-0.5, TorqueMode.ZERO_TORQUE, 255))
    assert bytes(msg.data) == struct.pack("<hBB", -500, 0, 255)


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(7)), "needs DLC 8"),
        (can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(6), dlc=8), "needs DLC 8"),
        (can.Message(arbitration_id=0x101, is_extended_id=True, data=bytes(8)), "extended"),
        (can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True, dlc=8), "remote"),
        (can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)), "not in the DBC"),
        (can.Message(arbitration_id=0x021, is_extended_id=False, data=bytes([0, 0, 9, 0])), "Mode=9"),
        (can.Message(arbitration_id=0x701, is_extended_id=False, data=bytes([7, 0, 0, 0])), "State=7"),
        (can.Message(arbitration_id=0x011, is_extended_id=False, data=bytes([4])), "Command=4"),
    ],
)
def test_malformed_frames_raise_with_id_and_data(msg: can.Message, reason: str) -> None:
    with pytest.raises(CanFrameError) as info:
        CODEC.decode(msg)
    text = str(info.value)
    assert reason in text
    assert f"id=0x{msg.arbitration_id:03X}" in text
    assert "data=[" in text


def test_codec_rejects_a_dbc_with_a_bad_kind(tmp_path: Path) -> None:
    text = (REPO / "config" / "fivebar.dbc").read_text().replace("Gyro_Rate", "Gyro_Spin")
    path = tmp_path / "bad.dbc"
    path.write_text(text)
    with pytest.raises(DeviceConfigError, match="Spin"):
        DbcCodec.load(path)


# --- MIT ---------------------------------------------------------------------------------------


def _f32(x: float) -> float:
    """Round to IEEE float32 (one rounding per operation, as in the firmware's float arithmetic)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def firmware_float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """bgkatz/motorcontrol math_ops.c: (int)((x - offset) * ((float)((1 << bits) - 1)) / span)."""
    span = _f32(_f32(x_max) - _f32(x_min))
    offset = _f32(x_min)
    return int(_f32(_f32(_f32(_f32(x) - offset) * _f32((1 << bits) - 1)) / span))


def firmware_uint_to_float(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    """bgkatz/motorcontrol math_ops.c: ((float)x_int) * span / ((float)((1 << bits) - 1)) + offset."""
    span = _f32(_f32(x_max) - _f32(x_min))
    offset = _f32(x_min)
    return _f32(_f32(_f32(_f32(float(x_int)) * span) / _f32((1 << bits) - 1)) + offset)


def _fields(model: mit.MitModel) -> list[tuple[str, float, float, int]]:
    return [
        ("p", model.p_min, model.p_max, mit.P_BITS),
        ("v", model.v_min, model.v_max, mit.V_BITS),
        ("kp", model.kp_min, model.kp_max, mit.KP_BITS),
        ("kd", model.kd_min, model.kd_max, mit.KD_BITS),
        ("t", model.t_min, model.t_max, mit.T_BITS),
    ]


def test_mit_models_have_the_documented_ranges() -> None:
    assert {"AK80-6", "AK80-9", "AK70-10"} <= set(MODELS)
    for model in MODELS.values():
        assert (model.kp_min, model.kp_max, model.kd_min, model.kd_max) == (0.0, 500.0, 0.0, 5.0)
    # neurobionics/TMotorCANControl mit_can.py MIT_Params (CubeMars datasheet values).
    assert (MODELS["AK80-6"].v_max, MODELS["AK80-6"].t_max) == (76.0, 12.0)
    assert (MODELS["AK80-9"].v_max, MODELS["AK80-9"].t_max) == (50.0, 18.0)
    assert (MODELS["AK70-10"].v_max, MODELS["AK70-10"].t_max) == (50.0, 25.0)
    for name in ("AK80-6", "AK80-9", "AK70-10"):
        assert (MODELS[name].p_min, MODELS[name].p_max) == (-12.5, 12.5)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_mit_scaling_at_range_limits_matches_the_firmware(name: str) -> None:
    model = MODELS[name]
    for field_name, lo, hi, bits in _fields(model):
        top = (1 << bits) - 1
        for x in (lo, hi, 0.5 * (lo + hi), lo + (hi - lo) / top, hi - (hi - lo) / top):
            assert mit.float_to_uint(x, lo, hi, bits) == firmware_float_to_uint(x, lo, hi, bits), (field_name, x)
        assert mit.float_to_uint(lo, lo, hi, bits) == 0, field_name
        assert mit.float_to_uint(hi, lo, hi, bits) == top, field_name
        for k in (0, 1, top // 2, top // 2 + 1, top - 1, top):
            assert mit.uint_to_float(k, lo, hi, bits) == firmware_uint_to_float(k, lo, hi, bits), (field_name, k)
        assert mit.uint_to_float(0, lo, hi, bits) == _f32(lo)
        assert mit.uint_to_float(top, lo, hi, bits) == pytest.approx(hi, rel=1e-6)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_mit_zero_torque_quantisation(name: str) -> None:
    model = MODELS[name]
    data = mit.pack_torque_command(0.0, model)
    t_int = ((data[6] & 0xF) << 8) | data[7]
    assert t_int == 2047
    assert mit.unpack_command(data, model).torque == pytest.approx(-model.t_max / 4095, abs=1e-5 * model.t_max)
    # torque-only: kp = kd = 0
    kp_int = ((data[3] & 0xF) << 8) | data[4]
    kd_int = (data[5] << 4) | (data[6] >> 4)
    assert kp_int == 0 and kd_int == 0


def _parse_command_ints(data: bytes) -> tuple[int, int, int, int, int]:
    # Layout of bgkatz/motorcontrol can.c unpack_cmd, written out independently.
    word = int.from_bytes(data, "big")
    return (word >> 48) & 0xFFFF, (word >> 36) & 0xFFF, (word >> 24) & 0xFFF, (word >> 12) & 0xFFF, word & 0xFFF


@settings(max_examples=300)
@given(
    name=st.sampled_from(sorted(MODELS)),
    a=st.floats(0.0, 1.0),
    b=st.floats(0.0, 1.0),
    c=st.floats(0.0, 1.0),
    d=st.floats(0.0, 1.0),
    e=st.floats(0.0, 1.0),
)
def test_mit_command_round_trip(name: str, a: float, b: float, c: float, d: float, e: float) -> None:
    model = MODELS[name]
    values = [lo + u * (hi - lo) for u, (_, lo, hi, _) in zip((a, b, c, d, e), _fields(model), strict=True)]
    cmd = mit.MitCommand(*values)
    data = mit.pack_command(cmd, model)
    assert len(data) == 8
    ints = _parse_command_ints(data)
    for k, x, (_, lo, hi, bits) in zip(ints, values, _fields(model), strict=True):
        assert k == firmware_float_to_uint(x, lo, hi, bits)
    out = mit.unpack_command(data, model)
    for x, y, (_, lo, hi, bits) in zip(values, (out.position, out.velocity, out.kp, out.kd, out.torque), _fields(model), strict=True):
        lsb = mit.quantum(lo, hi, bits)
        # truncation toward zero of a non-negative value: decoded <= x, by less than one LSB (+ float32 rounding)
        assert -1e-5 * max(1.0, abs(hi)) <= x - y <= lsb * (1 + 1e-4) + 1e-5 * max(1.0, abs(hi))


@given(
    name=st.sampled_from(sorted(MODELS)),
    ints=st.tuples(st.integers(0, 0xFFFF), st.integers(0, 0xFFF), st.integers(0, 0xFFF), st.integers(0, 0xFFF), st.integers(0, 0xFFF)),
)
def test_mit_unpack_command_layout(name: str, ints: tuple[int, int, int, int, int]) -> None:
    model = MODELS[name]
    p, v, kp, kd, t = ints
    data = ((p << 48) | (v << 36) | (kp << 24) | (kd << 12) | t).to_bytes(8, "big")
    if data in mit.SPECIAL_FRAMES:
        return
    out = mit.unpack_command(data, model)
    expect = [firmware_uint_to_float(k, lo, hi, bits) for k, (_, lo, hi, bits) in zip(ints, _fields(model), strict=True)]
    assert [out.position, out.velocity, out.kp, out.kd, out.torque] == expect


@settings(max_examples=200)
@given(
    name=st.sampled_from(sorted(MODELS)),
    motor_id=st.integers(0, 255),
    a=st.floats(0.0, 1.0),
    b=st.floats(0.0, 1.0),
    c=st.floats(0.0, 1.0),
    extended=st.booleans(),
    temperature=st.integers(0, 255),
    error=st.integers(0, 6),
)
def test_mit_reply_round_trip(
    name: str, motor_id: int, a: float, b: float, c: float, extended: bool, temperature: int, error: int
) -> None:
    model = MODELS[name]
    p = model.p_min + a * (model.p_max - model.p_min)
    v = model.v_min + b * (model.v_max - model.v_min)
    t = model.t_min + c * (model.t_max - model.t_min)
    data = mit.pack_reply(motor_id, p, v, t, model, *((temperature, error) if extended else (None, None)))
    assert len(data) == (8 if extended else 6) and data[0] == motor_id
    word = int.from_bytes(data[1:6], "big")
    assert (word >> 24) == firmware_float_to_uint(p, model.p_min, model.p_max, 16)
    assert (word >> 12) & 0xFFF == firmware_float_to_uint(v, model.v_min, model.v_max, 12)
    assert word & 0xFFF == firmware_float_to_uint(t, model.t_min, model.t_max, 12)
    out = mit.unpack_reply(data, model)
    assert out.motor_id == motor_id
    for x, y, lo, hi, bits in (
        (p, out.position, model.p_min, model.p_max, 16),
        (v, out.velocity, model.v_min, model.v_max, 12),
        (t, out.torque, model.t_min, model.t_max, 12),
    ):
        assert abs(x - y) <= mit.quantum(lo, hi, bits) * (1 + 1e-4) + 1e-5 * abs(hi)
    assert (out.temperature, out.error) == ((temperature, error) if extended else (None, None))


def test_mit_clamps_out_of_range_and_rejects_nan() -> None:
    model = MODELS["AK80-9"]
    ints = _parse_command_ints(mit.pack_command(mit.MitCommand(1e3, -1e3, 1e4, -1.0, 1e3), model))
    assert ints == (0xFFFF, 0, 0xFFF, 0, 0xFFF)
    with pytest.raises(ValueError, match="not finite"):
        mit.pack_torque_command(float("nan"), model)


def test_mit_special_frames() -> None:
    assert mit.ENTER_MOTOR_MODE == bytes.fromhex("FFFFFFFFFFFFFFFC")
    assert mit.EXIT_MOTOR_MODE == bytes.fromhex("FFFFFFFFFFFFFFFD")
    assert mit.SET_ZERO_POSITION == bytes.fromhex("FFFFFFFFFFFFFFFE")
    assert mit.special_kind(mit.ENTER_MOTOR_MODE) == "enter"
    assert mit.special_kind(mit.EXIT_MOTOR_MODE) == "exit"
    assert mit.special_kind(mit.SET_ZERO_POSITION) == "zero"
    assert mit.special_kind(bytes(8)) is None
    with pytest.raises(CanFrameError, match="special"):
        mit.unpack_command(mit.ENTER_MOTOR_MODE, MODELS["AK80-6"])


@pytest.mark.parametrize("length", [0, 5, 7, 9])
def test_mit_reply_wrong_length_raises(length: int) -> None:
    with pytest.raises(CanFrameError, match=f"got {length}"):
        mit.unpack_reply(bytes(length), MODELS["AK80-6"])


def test_mit_model_table_validation() -> None:
    with pytest.raises(DeviceConfigError, match=r"models\.X\.t_max"):
        mit.parse_mit_models({"models": {"X": {"p_min": -1, "p_max": 1, "v_min": -1, "v_max": 1, "t_min": -1}}})
    with pytest.raises(DeviceConfigError, match="t_min=2.0"):
        mit.parse_mit_models(
            {"models": {"X": {"p_min": -1, "p_max": 1, "v_min": -1, "v_max": 1, "t_min": 2, "t_max": 1}}}
        )
    with pytest.raises(DeviceConfigError, match="'p_max'.*'a'|'a'"):
        mit.parse_mit_models({"models": {"X": {"p_min": -1, "p_max": "a"}}})


# --- bus budget --------------------------------------------------------------------------------


@pytest.mark.parametrize("n", range(9))
def test_frame_bits_formula(n: int) -> None:
    assert frame_bits(n) == 8 * n + 44 + (34 + 8 * n - 1) // 4
    # closed forms: 52 + 10 n without, 55 + 10 n with the 3-bit interframe space (Davis et al. 2007)
    assert frame_bits(n) == 52 + 10 * n
    assert frame_bits(n, interframe=True) == 55 + 10 * n


def test_frame_bits_rejects_bad_length() -> None:
    with pytest.raises(ValueError):
        frame_bits(9)


def test_bus_load_warns_above_half() -> None:
    budget = bus_load([FrameRate("a", 8, 3000.0)], 1_000_000)
    assert budget.bits_per_second == 396_000 and not budget.warning
    budget = bus_load([FrameRate("a", 8, 4000.0)], 1_000_000)
    assert budget.load == pytest.approx(0.528) and budget.warning
    assert "above 50%" in budget.summary()


# --- the driver's fast path (shift and mask) against cantools -----------------------------


def test_layout_matches_cantools_on_every_message() -> None:
    """The shift-and-mask path (the driver's per-frame decode and encode) gives cantools' values and bytes."""
    codec = DbcCodec.load()
    rng = random.Random(1)
    for m in codec.database.messages:
        layout = _Layout.of(m)
        assert layout is not None, m.name
        for _ in range(2000):
            data = bytes(rng.randrange(256) for _ in range(m.length))
            ref = m.decode(data, decode_choices=False, scaling=True, allow_truncated=False, allow_excess=False)
            assert layout.unpack(data) == {k: float(v) for k, v in ref.items()}
            values = {s.name: (rng.uniform(s.minimum, s.maximum) if m.get_signal_by_name(s.name).conversion.is_float
                               or isinstance(s.scale, float) else rng.randint(int(s.minimum), int(s.maximum)))
                      for s in m.signals}
            assert layout.pack(values) == m.encode(values, scaling=True, padding=False, strict=True)
        out_of_range = {s.name: (s.maximum or 0) + 10 for s in m.signals}
        assert layout.pack(out_of_range) is None  # left to cantools, which raises its own error


def test_torque_command_is_the_generic_encoding() -> None:
    codec = DbcCodec.load()
    fid = codec.frame_ids("TorqueCommand")[0]
    message = codec.message(fid)
    for torque, mode, counter in [(0.0, TorqueMode.ZERO_TORQUE, 0), (1.2345, TorqueMode.TORQUE, 300), (-99.0, TorqueMode.TORQUE, -1)]:
        got = codec.encode(fid, TorqueCommand(torque, mode, counter))
        lo, hi = codec.signal_range(fid, "Torque")
        ref = message.encode({"Torque": min(max(torque, lo), hi), "Mode": int(mode), "Counter": counter % 256},
                             scaling=True, padding=False, strict=True)
        assert bytes(got.data) == ref
    with pytest.raises(ValueError, match="not finite"):
        codec.encode(fid, TorqueCommand(math.nan))
