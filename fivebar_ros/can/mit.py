"""MIT mini-cheetah CAN protocol (T-Motor AK and CubeMars actuators in "MIT mode").

Frame layouts follow the mini-cheetah motor controller firmware (bgkatz/motorcontrol,
``Core/Src/can.c``: ``unpack_cmd`` and ``pack_reply``; ``Core/Src/math_ops.c``: ``float_to_uint``
and ``uint_to_float``), which T-Motor and CubeMars kept for their MIT mode:

Command, host -> actuator, arbitration id = the actuator's CAN id, 8 bytes, big-endian fields::

    byte 0: p[15:8]   byte 1: p[7:0]
    byte 2: v[11:4]   byte 3: v[3:0] kp[11:8]   byte 4: kp[7:0]
    byte 5: kd[11:4]  byte 6: kd[3:0] t[11:8]   byte 7: t[7:0]

Reply, actuator -> host, arbitration id = the firmware's CAN_MASTER id (0 by default), 6 bytes
(8 on CubeMars firmware that appends temperature and an error code, as parsed by
neurobionics/TMotorCANControl ``mit_can.py`` ``parse_MIT_message``)::

    byte 0: actuator id   byte 1: p[15:8]  byte 2: p[7:0]
    byte 3: v[11:4]       byte 4: v[3:0] t[11:8]   byte 5: t[7:0]
    [byte 6: temperature, degC]  [byte 7: error code, 0 = none]

Special frames (8 bytes, to the actuator's id): ``FF FF FF FF FF FF FF FC`` enter motor mode,
``... FD`` exit motor mode, ``... FE`` set the current position as zero.

Every value is scaled linearly into an unsigned integer over the per-model range
(config/mit_models.yaml). Torque-only control sends kp = kd = 0 (the position and velocity
set-points then have no effect). Note the quantisation: 12-bit torque over [-T, T] has no code for
exactly 0; the nearest codes 2047 and 2048 decode to -T/4095 and +T/4095 (about 3 mN.m for T = 12).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fivebar_ros.errors import CanFrameError, DeviceConfigError

ENTER_MOTOR_MODE: bytes = bytes([0xFF] * 7 + [0xFC])
"""Special frame: enter motor mode (enable the output stage)."""
EXIT_MOTOR_MODE: bytes = bytes([0xFF] * 7 + [0xFD])
"""Special frame: exit motor mode (disable the output stage)."""
SET_ZERO_POSITION: bytes = bytes([0xFF] * 7 + [0xFE])
"""Special frame: set the present position as the encoder zero."""

SPECIAL_FRAMES: dict[bytes, str] = {
    ENTER_MOTOR_MODE: "enter",
    EXIT_MOTOR_MODE: "exit",
    SET_ZERO_POSITION: "zero",
}

COMMAND_DLC = 8
REPLY_DLC = 6
REPLY_DLC_EXTENDED = 8

P_BITS = 16
V_BITS = 12
KP_BITS = 12
KD_BITS = 12
T_BITS = 12

ERROR_CODES: dict[int, str] = {
    # CubeMars MIT-mode error byte, as listed by neurobionics/TMotorCANControl mit_can.py.
    0: "no error",
    1: "over temperature",
    2: "over current",
    3: "over voltage",
    4: "under voltage",
    5: "encoder fault",
    6: "phase current unbalance",
}


@dataclass(frozen=True)
class MitModel:
    """Per-model ranges of the MIT protocol scaling (config/mit_models.yaml).

    Units: position rad, velocity rad/s, torque N.m at the output shaft, kp N.m/rad, kd N.m.s/rad.
    """

    name: str
    p_min: float
    p_max: float
    v_min: float
    v_max: float
    t_min: float
    t_max: float
    kp_min: float = 0.0
    kp_max: float = 500.0
    kd_min: float = 0.0
    kd_max: float = 5.0

    def __post_init__(self) -> None:
        for lo_name in ("p", "v", "t", "kp", "kd"):
            lo = getattr(self, f"{lo_name}_min")
            hi = getattr(self, f"{lo_name}_max")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise DeviceConfigError(
                    f"MIT model {self.name!r}: {lo_name}_min={lo!r} must be finite and below "
                    f"{lo_name}_max={hi!r}"
                )

    @property
    def torque_limit(self) -> float:
        """Largest torque magnitude the command frame can carry, N.m."""
        return min(-self.t_min, self.t_max)


_MODEL_KEYS = ("p_min", "p_max", "v_min", "v_max", "t_min", "t_max", "kp_min", "kp_max", "kd_min", "kd_max")


def parse_mit_models(data: Any, source: str = "<mit models>") -> dict[str, MitModel]:
    """Build the model table from parsed YAML (``{"models": {name: {p_min: ..., ...}}}``).

    Raises :class:`DeviceConfigError` naming the model, the key and the bad value.
    """
    if not isinstance(data, Mapping) or not isinstance(data.get("models"), Mapping):
        raise DeviceConfigError(f"{source}: expected a mapping with a 'models' mapping, got {data!r}")
    models: dict[str, MitModel] = {}
    for name, entry in data["models"].items():
        if not isinstance(entry, Mapping):
            raise DeviceConfigError(f"{source}: models.{name}: expected a mapping, got {entry!r}")
        unknown = set(entry) - set(_MODEL_KEYS)
        if unknown:
            raise DeviceConfigError(f"{source}: models.{name}: unknown keys {sorted(unknown)}")
        values: dict[str, float] = {}
        for key in _MODEL_KEYS:
            if key not in entry:
                if key.startswith(("kp_", "kd_")):
                    continue
                raise DeviceConfigError(f"{source}: models.{name}.{key} is missing")
            value = entry[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise DeviceConfigError(f"{source}: models.{name}.{key}: expected a number, got {value!r}")
            values[key] = float(value)
        try:
            models[str(name)] = MitModel(name=str(name), **values)
        except DeviceConfigError as exc:
            raise DeviceConfigError(f"{source}: {exc}") from None
    return models


def load_mit_models(path: str | Path | None = None) -> dict[str, MitModel]:
    """Load config/mit_models.yaml (or ``path``) into ``{model name: MitModel}``."""
    if path is None:
        from fivebar_ros.resources import config_file

        path = config_file("mit_models.yaml")
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise DeviceConfigError(f"cannot read MIT model table {path}: {exc}") from exc
    return parse_mit_models(data, source=str(path))


# --- scaling, exactly as the firmware (float32 arithmetic, truncation toward zero) ---------------


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Firmware ``float_to_uint``: ``(int)((x - x_min) * (float)((1 << bits) - 1) / span)``.

    Evaluated in IEEE float32 like the C code (bgkatz/motorcontrol ``math_ops.c``); the C cast
    truncates toward zero. The firmware does not clamp: callers clamp ``x`` to [x_min, x_max] first
    (:func:`pack_command` and :func:`pack_reply` do).
    """
    f32 = np.float32
    span = f32(x_max) - f32(x_min)
    scaled = (f32(x) - f32(x_min)) * f32((1 << bits) - 1) / span
    return int(scaled)


def uint_to_float(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    """Firmware ``uint_to_float``: ``(float)x_int * span / (float)((1 << bits) - 1) + x_min``, float32."""
    f32 = np.float32
    span = f32(x_max) - f32(x_min)
    return float(f32(x_int) * span / f32((1 << bits) - 1) + f32(x_min))


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def _to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    if not math.isfinite(x):
        raise ValueError(f"MIT value {x!r} is not finite")
    # Host-side clamp as in the T-Motor manual's pack_cmd (fminf(fmaxf(min, x), max)).
    value = float_to_uint(_clamp(x, lo, hi), lo, hi, bits)
    return min(max(value, 0), (1 << bits) - 1)


@dataclass(frozen=True)
class MitCommand:
    """One MIT command: set-points and gains (rad, rad/s, N.m/rad, N.m.s/rad, N.m)."""

    position: float = 0.0
    velocity: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    torque: float = 0.0


@dataclass(frozen=True)
class MitReply:
    """One decoded MIT reply: output-shaft position rad, velocity rad/s, torque N.m.

    ``temperature`` (degC) and ``error`` are present only in 8-byte replies.
    """

    motor_id: int
    position: float
    velocity: float
    torque: float
    temperature: int | None = None
    error: int | None = None


def pack_command(cmd: MitCommand, model: MitModel) -> bytes:
    """Pack a command into the 8 data bytes; every field is clamped to the model range first.

    Raises ValueError for a non-finite field (the driver rejects those before they get here).
    """
    p = _to_uint(cmd.position, model.p_min, model.p_max, P_BITS)
    v = _to_uint(cmd.velocity, model.v_min, model.v_max, V_BITS)
    kp = _to_uint(cmd.kp, model.kp_min, model.kp_max, KP_BITS)
    kd = _to_uint(cmd.kd, model.kd_min, model.kd_max, KD_BITS)
    t = _to_uint(cmd.torque, model.t_min, model.t_max, T_BITS)
    return bytes(
        [
            p >> 8,
            p & 0xFF,
            v >> 4,
            ((v & 0xF) << 4) | (kp >> 8),
            kp & 0xFF,
            kd >> 4,
            ((kd & 0xF) << 4) | (t >> 8),
            t & 0xFF,
        ]
    )


def pack_torque_command(torque: float, model: MitModel) -> bytes:
    """Torque-only command: kp = kd = 0, position and velocity set-points 0; torque in N.m."""
    return pack_command(MitCommand(torque=torque), model)


def unpack_command(data: bytes | bytearray, model: MitModel) -> MitCommand:
    """Decode an 8-byte command as the firmware's ``unpack_cmd`` does (for the emulator and tests).

    Raises :class:`CanFrameError` for a wrong length or a special (enter/exit/zero) frame.
    """
    data = bytes(data)
    if len(data) != COMMAND_DLC:
        raise CanFrameError(f"MIT command must have {COMMAND_DLC} bytes, got {len(data)}: {data.hex(' ')}")
    if data in SPECIAL_FRAMES:
        raise CanFrameError(f"MIT special frame ({SPECIAL_FRAMES[data]}) is not a command: {data.hex(' ')}")
    p_int = (data[0] << 8) | data[1]
    v_int = (data[2] << 4) | (data[3] >> 4)
    kp_int = ((data[3] & 0xF) << 8) | data[4]
    kd_int = (data[5] << 4) | (data[6] >> 4)
    t_int = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(
        position=uint_to_float(p_int, model.p_min, model.p_max, P_BITS),
        velocity=uint_to_float(v_int, model.v_min, model.v_max, V_BITS),
        kp=uint_to_float(kp_int, model.kp_min, model.kp_max, KP_BITS),
        kd=uint_to_float(kd_int, model.kd_min, model.kd_max, KD_BITS),
        torque=uint_to_float(t_int, model.t_min, model.t_max, T_BITS),
    )


def pack_reply(
    motor_id: int,
    position: float,
    velocity: float,
    torque: float,
    model: MitModel,
    temperature: int | None = None,
    error: int | None = None,
) -> bytes:
    """Pack a reply as the firmware's ``pack_reply`` (6 bytes; 8 with temperature and error)."""
    if not 0 <= motor_id <= 0xFF:
        raise ValueError(f"MIT motor id {motor_id!r} does not fit in one byte")
    p = _to_uint(position, model.p_min, model.p_max, P_BITS)
    v = _to_uint(velocity, model.v_min, model.v_max, V_BITS)
    t = _to_uint(torque, model.t_min, model.t_max, T_BITS)
    out = bytes([motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF])
    if temperature is not None or error is not None:
        out += bytes([int(temperature or 0) & 0xFF, int(error or 0) & 0xFF])
    return out


def unpack_reply(data: bytes | bytearray, model: MitModel) -> MitReply:
    """Decode a 6- or 8-byte reply. Raises :class:`CanFrameError` for any other length."""
    data = bytes(data)
    if len(data) not in (REPLY_DLC, REPLY_DLC_EXTENDED):
        raise CanFrameError(
            f"MIT reply must have {REPLY_DLC} or {REPLY_DLC_EXTENDED} bytes, got {len(data)}: {data.hex(' ')}"
        )
    p_int = (data[1] << 8) | data[2]
    v_int = (data[3] << 4) | (data[4] >> 4)
    t_int = ((data[4] & 0xF) << 8) | data[5]
    temperature = data[6] if len(data) == REPLY_DLC_EXTENDED else None
    error = data[7] if len(data) == REPLY_DLC_EXTENDED else None
    return MitReply(
        motor_id=data[0],
        position=uint_to_float(p_int, model.p_min, model.p_max, P_BITS),
        velocity=uint_to_float(v_int, model.v_min, model.v_max, V_BITS),
        torque=uint_to_float(t_int, model.t_min, model.t_max, T_BITS),
        temperature=temperature,
        error=error,
    )


def special_kind(data: bytes | bytearray) -> str | None:
    """``"enter"``, ``"exit"`` or ``"zero"`` for a special frame, else None."""
    return SPECIAL_FRAMES.get(bytes(data))


def quantum(lo: float, hi: float, bits: int) -> float:
    """One least-significant bit of the scaling over [lo, hi] with ``bits`` bits (units of lo/hi)."""
    return (hi - lo) / ((1 << bits) - 1)
