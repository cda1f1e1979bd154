"""The device table (config/devices.yaml): which device on the bus is which joint, and its limits.

Device-side quantities (what a frame carries) and joint-side quantities (what ROS topics carry) are
related by each device's ``direction`` (+1/-1), ``offset`` (rad) and ``gear_ratio`` (device turns per
joint turn)::

    joint position = direction * device position / gear_ratio + offset        rad
    joint velocity = direction * device velocity / gear_ratio                 rad/s
    joint effort   = direction * device torque * gear_ratio * torque_gain     N.m
    device torque  = direction * joint effort / (gear_ratio * torque_gain)    N.m
    gyro rate      = (direction * device rate - bias) / scale                 rad/s

An actuator's ``torque_gain`` (> 0, default 1.0) is the joint torque it really applies per N m that
its own current-based torque says, at the joint: a motor's torque constant differs from its data
sheet's by several percent between units and with winding temperature. fivebar-identify measures
it (``--devices-out``); with it the driver sends the torque asked for, and its effort limit bounds
the torque applied, not the torque the device believes it applies.

A gyro's ``bias`` is what it reads at rest (after the direction sign, device units) and its ``scale``
(> 0, default 1.0) its sensitivity, device rate units per rad/s of the link, as fivebar-calibrate
finds it from the known rotation between two rests; the sign of the reading is ``direction``'s.

Every validation error is a :class:`~fivebar_ros.errors.DeviceConfigError` that names the file,
the key path and the bad value.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from pathlib import Path
from typing import Any

import yaml

from fivebar_ros.can.mit import MitModel, load_mit_models
from fivebar_ros.errors import DeviceConfigError

PROTOCOL_DBC = "fivebar_dbc"
PROTOCOL_MIT = "mit"
PROTOCOLS = (PROTOCOL_DBC, PROTOCOL_MIT)


class DeviceKind(str, Enum):
    """What a device is: an actuator (torque motor with encoder), an encoder, or a gyro."""

    ACTUATOR = "actuator"
    ENCODER = "encoder"
    GYRO = "gyro"


# can_ids keys each (protocol, kind) must / may have.
_REQUIRED_IDS: dict[tuple[str, DeviceKind], tuple[str, ...]] = {
    (PROTOCOL_DBC, DeviceKind.ACTUATOR): ("control", "command", "timeout_config", "feedback", "heartbeat"),
    (PROTOCOL_DBC, DeviceKind.ENCODER): ("feedback", "heartbeat"),
    (PROTOCOL_DBC, DeviceKind.GYRO): ("rate", "heartbeat"),
    (PROTOCOL_MIT, DeviceKind.ACTUATOR): ("command", "reply"),
}
_OPTIONAL_IDS: dict[tuple[str, DeviceKind], tuple[str, ...]] = {
    (PROTOCOL_DBC, DeviceKind.ACTUATOR): (),
    (PROTOCOL_DBC, DeviceKind.ENCODER): ("control",),
    (PROTOCOL_DBC, DeviceKind.GYRO): ("control",),
    (PROTOCOL_MIT, DeviceKind.ACTUATOR): (),
}

_DEVICE_KEYS = {
    "kind", "protocol", "joint", "link", "can_ids", "direction", "offset", "gear_ratio", "limits",
    "mit_model", "bias", "scale", "rate_range", "angular_velocity_covariance", "plausible", "torque_gain",
}
_DRIVER_KEYS = {
    "control_rate", "command_timeout", "device_timeout", "device_command_timeout", "auto_recover",
    "recover_backoff_initial", "recover_backoff_max", "integrity",
}

DEFAULT_PLAUSIBLE_VELOCITY = 60.0
"""rad/s, joint side: a joint reading faster than this is implausible unless the table says otherwise
(the actuators' command limit is 30 rad/s; a falling chain stays well below 60)."""

DEFAULT_PLAUSIBLE_ANGULAR_ACCELERATION = 2000.0
"""rad/s^2: the gyro's |rate| may grow by this times the time between two samples (plus the margin);
it may fall at once (a landing's impact stops the rotation of the emulated robot by 5 rad/s within
one 2 ms sample)."""


@dataclass(frozen=True)
class Plausibility:
    """What a reading may be, joint side: ``|velocity|`` <= velocity rad/s (the gyro: its rate), the
    position step between two accepted readings <= velocity * dt, ``|effort|`` <= effort N.m
    (actuators), and the growth of ``|velocity|`` <= acceleration * dt (rad/s^2; inf: unchecked; a
    fall is never bounded: impacts). The margins of :class:`IntegritySettings` are added to every bound."""

    velocity: float = DEFAULT_PLAUSIBLE_VELOCITY
    effort: float = math.inf
    acceleration: float = math.inf


@dataclass(frozen=True)
class IntegritySettings:
    """The driver's receive check (the table's ``driver.integrity``; fivebar_ros.can.integrity).

    - ``max_lost_frames``: a DBC counter may skip this many values (frames lost on the way) and still
      be the expected successor; a larger jump is a sequence error, the same value a repeated frame;
    - ``position_margin`` rad, ``velocity_margin`` rad/s, ``effort_margin`` N.m: added to the
      plausibility bounds (quantisation; the elapsed time is between receive times, which bunch
      after a stall of the receiving thread: the position margin covers 10 rad/s over 10 ms);
    - ``fault_frames`` rejected frames of one device within ``fault_window`` s latch an integrity
      fault (a second talker, a replaying gateway, a corrupt device);
    - ``confirm_frames``: after a rejected frame, this many frames in a row must pass before the
      device's values are used again; a stream whose frames agree with each other for this many
      frames but not with the last accepted one is taken as the new reference (a device restarted).
    """

    max_lost_frames: int = 3
    position_margin: float = 0.1
    velocity_margin: float = 0.5
    effort_margin: float = 0.5
    fault_frames: int = 4
    fault_window: float = 0.02
    confirm_frames: int = 2


@dataclass(frozen=True)
class Limits:
    """Joint-side command limits: |effort| <= effort N.m, position [lo, hi] rad, |velocity| rad/s."""

    effort: float
    position: tuple[float, float] = (-math.inf, math.inf)
    velocity: float = math.inf


@dataclass(frozen=True)
class Device:
    """One device of the table. Joint-side <-> device-side conversions are methods."""

    name: str
    kind: DeviceKind
    protocol: str
    can_ids: Mapping[str, int]
    joint: str | None = None
    link: str | None = None
    direction: float = 1.0
    offset: float = 0.0
    gear_ratio: float = 1.0
    torque_gain: float = 1.0
    limits: Limits | None = None
    mit_model: MitModel | None = None
    bias: float = 0.0
    scale: float = 1.0
    rate_range: float = math.inf
    angular_velocity_covariance: tuple[float, ...] = (0.0,) * 9
    plausible: Plausibility = field(default_factory=Plausibility)

    # --- device -> joint -------------------------------------------------------------------

    def joint_position(self, device_position: float) -> float:
        """Joint position (rad) from the device position (rad)."""
        return self.direction * device_position / self.gear_ratio + self.offset

    def joint_velocity(self, device_velocity: float) -> float:
        """Joint velocity (rad/s) from the device velocity (rad/s)."""
        return self.direction * device_velocity / self.gear_ratio

    def joint_effort(self, device_torque: float) -> float:
        """Joint effort (N.m) from the device torque (N.m), with the actuator's ``torque_gain``."""
        return self.direction * device_torque * self.gear_ratio * self.torque_gain

    def nominal_joint_effort(self, device_torque: float) -> float:
        """Joint effort (N.m) of a device torque (N.m) by the data sheet (``torque_gain`` 1): what a
        simulated motor applies before its own gain (the emulators)."""
        return self.direction * device_torque * self.gear_ratio

    def gyro_rate(self, device_rate: float) -> float:
        """Angular rate about the link's z (rad/s) from the device rate: (direction * rate - bias) / scale
        (scale 1.0 divides exactly: the reading is then bit for bit direction * rate - bias)."""
        return (self.direction * device_rate - self.bias) / self.scale

    # --- joint -> device -------------------------------------------------------------------

    def device_position(self, joint_position: float) -> float:
        """Device position (rad) for a joint position (rad)."""
        return (joint_position - self.offset) * self.gear_ratio * self.direction

    def device_velocity(self, joint_velocity: float) -> float:
        """Device velocity (rad/s) for a joint velocity (rad/s)."""
        return joint_velocity * self.gear_ratio * self.direction

    def device_torque(self, joint_effort: float) -> float:
        """Device torque (N.m) for a joint effort (N.m), with the actuator's ``torque_gain``."""
        return self.direction * joint_effort / (self.gear_ratio * self.torque_gain)

    def device_rate(self, rate: float) -> float:
        """Inverse of :meth:`gyro_rate` (for emulators): device rate for a link rate (rad/s)."""
        return (rate * self.scale + self.bias) * self.direction

    @property
    def is_actuator(self) -> bool:
        """True for a torque actuator."""
        return self.kind is DeviceKind.ACTUATOR

    @property
    def has_encoder(self) -> bool:
        """True if the device reports a joint position (actuators and encoders)."""
        return self.kind in (DeviceKind.ACTUATOR, DeviceKind.ENCODER)


@dataclass(frozen=True)
class BusConfig:
    """python-can bus parameters: ``can.Bus(interface=..., channel=..., bitrate=...)``."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000


@dataclass(frozen=True)
class DriverSettings:
    """Driver timing (s, Hz) and recovery policy, from the table's ``driver`` section."""

    control_rate: float = 500.0
    command_timeout: float = 0.020
    device_timeout: float = 0.100
    device_command_timeout: float = 0.050
    auto_recover: bool = False
    recover_backoff_initial: float = 0.1
    recover_backoff_max: float = 5.0
    integrity: IntegritySettings = field(default_factory=IntegritySettings)


@dataclass(frozen=True)
class DeviceTable:
    """The parsed, validated device table."""

    devices: Mapping[str, Device]
    bus: BusConfig = field(default_factory=BusConfig)
    driver: DriverSettings = field(default_factory=DriverSettings)
    source: str = "<dict>"

    def actuators(self) -> list[Device]:
        """Actuators in table order."""
        return [d for d in self.devices.values() if d.kind is DeviceKind.ACTUATOR]

    def encoder_devices(self) -> list[Device]:
        """Every device that reports a joint position (actuators and encoders), in table order."""
        return [d for d in self.devices.values() if d.has_encoder]

    def encoder_joints(self) -> list[str]:
        """Joint names with an encoder, in table order."""
        return [d.joint for d in self.encoder_devices() if d.joint is not None]

    def actuated_joints(self) -> list[str]:
        """Actuated joint names, in table order."""
        return [d.joint for d in self.actuators() if d.joint is not None]

    def gyros(self) -> list[Device]:
        """Gyro devices in table order."""
        return [d for d in self.devices.values() if d.kind is DeviceKind.GYRO]

    def by_joint(self, joint: str) -> Device:
        """The device that reports (or drives) ``joint``; raises KeyError if none."""
        for device in self.devices.values():
            if device.joint == joint:
                return device
        raise KeyError(joint)

    def check_coverage(
        self,
        encoder_joints: Iterable[str],
        actuated_joints: Iterable[str],
        gyro_link: str | None = None,
    ) -> None:
        """Check the table covers exactly the robot's joints (e.g. from config/robot.yaml).

        Raises DeviceConfigError naming the missing or extra joints.
        """
        want_enc, have_enc = set(encoder_joints), set(self.encoder_joints())
        want_act, have_act = set(actuated_joints), set(self.actuated_joints())
        problems = []
        if want_enc != have_enc:
            problems.append(
                f"encoder joints missing {sorted(want_enc - have_enc)}, extra {sorted(have_enc - want_enc)}"
            )
        if want_act != have_act:
            problems.append(
                f"actuated joints missing {sorted(want_act - have_act)}, extra {sorted(have_act - want_act)}"
            )
        if gyro_link is not None and [g.link for g in self.gyros()] != [gyro_link]:
            problems.append(f"expected one gyro on {gyro_link!r}, got {[g.link for g in self.gyros()]}")
        if problems:
            raise DeviceConfigError(f"{self.source}: " + "; ".join(problems))


def clamp_command(
    device: Device,
    effort: float,
    position: float | None = None,
    velocity: float | None = None,
) -> tuple[float, bool]:
    """Clamp a joint-side effort (N.m) to the device's limits; returns (effort, was_clamped).

    ``|effort|`` is limited to ``limits.effort``. If the joint's present ``position`` (rad) is at or
    beyond a position limit, or its ``velocity`` (rad/s) beyond the velocity limit, effort that
    pushes further out is removed (set to 0) while restoring effort passes. ``effort`` must be
    finite (the driver rejects NaN/inf before clamping); a non-finite value raises ValueError.
    """
    if not math.isfinite(effort):
        raise ValueError(f"effort {effort!r} for {device.name} is not finite")
    if device.limits is None:
        raise ValueError(f"device {device.name} has no limits (not an actuator)")
    lim = device.limits
    out = min(max(effort, -lim.effort), lim.effort)
    if position is not None and math.isfinite(position):
        lo, hi = lim.position
        if (position >= hi and out > 0.0) or (position <= lo and out < 0.0):
            out = 0.0
    if velocity is not None and math.isfinite(velocity) and abs(velocity) > lim.velocity and out * velocity > 0.0:
        out = 0.0
    return out, out != effort


# --- parsing -------------------------------------------------------------------------------------


def _number(value: Any, where: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DeviceConfigError(f"{where}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise DeviceConfigError(f"{where}: expected a finite number, got {value!r}")
    if positive and value <= 0.0:
        raise DeviceConfigError(f"{where}: expected a positive number, got {value!r}")
    if nonneg and value < 0.0:
        raise DeviceConfigError(f"{where}: expected a number >= 0, got {value!r}")
    return value


def _can_id(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise DeviceConfigError(f"{where}: expected an integer CAN id, got {value!r}")
    if not 0 <= value <= 0x7FF:
        raise DeviceConfigError(f"{where}: CAN id {value!r} (0x{value:X}) is not an 11-bit id (0..0x7FF)")
    return value


def _limits(raw: Any, where: str) -> Limits:
    if not isinstance(raw, Mapping):
        raise DeviceConfigError(f"{where}: expected a mapping with effort, position, velocity, got {raw!r}")
    unknown = set(raw) - {"effort", "position", "velocity"}
    if unknown:
        raise DeviceConfigError(f"{where}: unknown keys {sorted(unknown)}")
    if "effort" not in raw:
        raise DeviceConfigError(f"{where}.effort is missing")
    effort = _number(raw["effort"], f"{where}.effort", positive=True)
    position = (-math.inf, math.inf)
    if "position" in raw:
        pos = raw["position"]
        if not isinstance(pos, (list, tuple)) or len(pos) != 2:
            raise DeviceConfigError(f"{where}.position: expected [min, max] in rad, got {pos!r}")
        lo = _number(pos[0], f"{where}.position[0]")
        hi = _number(pos[1], f"{where}.position[1]")
        if not lo < hi:
            raise DeviceConfigError(f"{where}.position: min {lo!r} must be below max {hi!r}")
        position = (lo, hi)
    velocity = _number(raw["velocity"], f"{where}.velocity", positive=True) if "velocity" in raw else math.inf
    return Limits(effort=effort, position=position, velocity=velocity)


def _integrity(raw: Any, where: str) -> IntegritySettings:
    if not isinstance(raw, Mapping):
        raise DeviceConfigError(f"{where}: expected a mapping, got {raw!r}")
    defaults = IntegritySettings()
    unknown = set(raw) - {f.name for f in fields(IntegritySettings)}
    if unknown:
        raise DeviceConfigError(f"{where}: unknown keys {sorted(unknown)}")
    values: dict[str, Any] = {}
    for key in ("max_lost_frames", "fault_frames", "confirm_frames"):
        value = raw.get(key, getattr(defaults, key))
        low = 0 if key == "max_lost_frames" else 1
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= 14:
            raise DeviceConfigError(f"{where}.{key}: expected an integer {low}..14, got {value!r}")
        values[key] = value
    for key in ("position_margin", "velocity_margin", "effort_margin"):
        values[key] = _number(raw.get(key, getattr(defaults, key)), f"{where}.{key}", nonneg=True)
    values["fault_window"] = _number(raw.get("fault_window", defaults.fault_window), f"{where}.fault_window",
                                     positive=True)
    return IntegritySettings(**values)


def _covariance(raw: Any, where: str) -> tuple[float, ...]:
    if not isinstance(raw, (list, tuple)) or len(raw) not in (3, 9):
        raise DeviceConfigError(f"{where}: expected 3 (diagonal) or 9 (row-major) numbers, got {raw!r}")
    values = [_number(v, f"{where}[{i}]") for i, v in enumerate(raw)]
    if len(values) == 3:
        values = [values[0], 0.0, 0.0, 0.0, values[1], 0.0, 0.0, 0.0, values[2]]
    for i in (0, 4, 8):
        if values[i] < 0.0:
            raise DeviceConfigError(f"{where}: diagonal variance {values[i]!r} is negative")
    return tuple(values)


def _parse_device(name: str, raw: Any, models: Mapping[str, MitModel], src: str) -> Device:
    """One entry of ``devices``: each field group checked by its own function, in the order a
    reader of the entry meets them."""
    where = f"{src}: devices.{name}"
    if not isinstance(raw, Mapping):
        raise DeviceConfigError(f"{where}: expected a mapping, got {raw!r}")
    unknown = set(raw) - _DEVICE_KEYS
    if unknown:
        raise DeviceConfigError(f"{where}: unknown keys {sorted(unknown)}")
    kind, protocol = _kind_and_protocol(raw, where)
    can_ids = _device_can_ids(raw, kind, protocol, where)
    direction, gear_ratio, offset = _calibration(raw, where)
    joint, link = _joint_and_link(raw, kind, where)
    limits = _actuator_limits(raw, kind, where)
    torque_gain = _torque_gain(raw, kind, where)
    model = _mit_model(raw, protocol, limits, gear_ratio * torque_gain, models, where)
    bias, scale, rate_range, covariance = _gyro_fields(raw, kind, where)
    plausible = _plausibility(raw, kind, limits, rate_range, where)
    return Device(name=name, kind=kind, protocol=protocol, can_ids=can_ids, joint=joint, link=link,
                  direction=direction, offset=offset, gear_ratio=gear_ratio, torque_gain=torque_gain, limits=limits,
                  mit_model=model,
                  bias=bias, scale=scale, rate_range=rate_range, angular_velocity_covariance=covariance, plausible=plausible)


def _kind_and_protocol(raw: Mapping[str, Any], where: str) -> tuple[DeviceKind, str]:
    try:
        kind = DeviceKind(raw.get("kind"))
    except ValueError:
        raise DeviceConfigError(
            f"{where}.kind: expected one of {[k.value for k in DeviceKind]}, got {raw.get('kind')!r}"
        ) from None
    protocol = raw.get("protocol")
    if protocol not in PROTOCOLS:
        raise DeviceConfigError(f"{where}.protocol: expected one of {list(PROTOCOLS)}, got {protocol!r}")
    if (protocol, kind) not in _REQUIRED_IDS:
        raise DeviceConfigError(f"{where}: protocol {protocol!r} does not support kind {kind.value!r}")
    return kind, str(protocol)


def _device_can_ids(raw: Mapping[str, Any], kind: DeviceKind, protocol: str, where: str) -> dict[str, int]:
    ids_raw = raw.get("can_ids")
    if not isinstance(ids_raw, Mapping):
        raise DeviceConfigError(f"{where}.can_ids: expected a mapping, got {ids_raw!r}")
    required = _REQUIRED_IDS[(protocol, kind)]
    allowed = set(required) | set(_OPTIONAL_IDS[(protocol, kind)])
    missing = [k for k in required if k not in ids_raw]
    if missing:
        raise DeviceConfigError(f"{where}.can_ids: missing {missing} (a {protocol} {kind.value} needs {list(required)})")
    extra = set(ids_raw) - allowed
    if extra:
        raise DeviceConfigError(f"{where}.can_ids: unknown keys {sorted(extra)} (allowed: {sorted(allowed)})")
    return {str(k): _can_id(v, f"{where}.can_ids.{k}") for k, v in ids_raw.items()}


def _calibration(raw: Mapping[str, Any], where: str) -> tuple[float, float, float]:
    """(direction, gear_ratio, offset rad)."""
    direction = _number(raw.get("direction", 1), f"{where}.direction")
    if direction not in (1.0, -1.0):
        raise DeviceConfigError(f"{where}.direction: expected +1 or -1, got {raw.get('direction')!r}")
    gear_ratio = _number(raw.get("gear_ratio", 1.0), f"{where}.gear_ratio", positive=True)
    offset = _number(raw.get("offset", 0.0), f"{where}.offset")
    return direction, gear_ratio, offset


def _joint_and_link(raw: Mapping[str, Any], kind: DeviceKind, where: str) -> tuple[str | None, str | None]:
    joint = raw.get("joint")
    link = raw.get("link")
    if kind is DeviceKind.GYRO:
        if not isinstance(link, str) or not link:
            raise DeviceConfigError(f"{where}.link: a gyro needs the link it is on, got {link!r}")
        if joint is not None:
            raise DeviceConfigError(f"{where}.joint: a gyro has no joint, got {joint!r}")
    elif not isinstance(joint, str) or not joint:
        raise DeviceConfigError(f"{where}.joint: expected a joint name, got {joint!r}")
    return joint, link


def _actuator_limits(raw: Mapping[str, Any], kind: DeviceKind, where: str) -> Limits | None:
    if kind is DeviceKind.ACTUATOR:
        if "limits" not in raw:
            raise DeviceConfigError(f"{where}.limits is missing (every actuator needs torque limits)")
        return _limits(raw["limits"], f"{where}.limits")
    if "limits" in raw:
        raise DeviceConfigError(f"{where}.limits: only actuators take command limits")
    return None


def _torque_gain(raw: Mapping[str, Any], kind: DeviceKind, where: str) -> float:
    """An actuator's identified torque gain (default 1.0), within :data:`TORQUE_GAIN_RANGE`."""
    if "torque_gain" not in raw:
        return 1.0
    if kind is not DeviceKind.ACTUATOR:
        raise DeviceConfigError(f"{where}.torque_gain: only an actuator has a torque gain, got {raw['torque_gain']!r}")
    gain = _number(raw["torque_gain"], f"{where}.torque_gain", positive=True)
    lo, hi = TORQUE_GAIN_RANGE
    if not lo <= gain <= hi:
        raise DeviceConfigError(f"{where}.torque_gain: {gain!r} is outside [{lo}, {hi}]: a motor that far from its "
                                "data sheet is the wrong motor or a wrong gear_ratio, not a torque constant's spread")
    return gain


#: the torque gains a device table accepts (an identified gain beyond is a configuration error)
TORQUE_GAIN_RANGE = (0.5, 2.0)


def _mit_model(raw: Mapping[str, Any], protocol: str, limits: Limits | None, gear_ratio: float,
               models: Mapping[str, MitModel], where: str) -> MitModel | None:
    if protocol != PROTOCOL_MIT:
        if "mit_model" in raw:
            raise DeviceConfigError(f"{where}.mit_model: only protocol 'mit' takes a model, got {raw['mit_model']!r}")
        return None
    model_name = raw.get("mit_model")
    if not isinstance(model_name, str) or model_name not in models:
        raise DeviceConfigError(f"{where}.mit_model: {model_name!r} is not one of {sorted(models)}")
    model = models[model_name]
    assert limits is not None
    device_limit = limits.effort / gear_ratio
    if device_limit > model.torque_limit:
        raise DeviceConfigError(
            f"{where}.limits.effort: {limits.effort!r} N.m (= {device_limit!r} N.m at the device with "
            f"gear_ratio {gear_ratio!r}) exceeds the {model.name} MIT torque range {model.torque_limit!r} N.m"
        )
    return model


def _gyro_fields(raw: Mapping[str, Any], kind: DeviceKind, where: str
                 ) -> tuple[float, float, float, tuple[float, ...]]:
    """(bias rad/s, scale (device units per rad/s, > 0), rate_range rad/s, angular_velocity_covariance
    row-major 3x3)."""
    gyro_keys = {"bias", "scale", "rate_range", "angular_velocity_covariance"}
    if kind is not DeviceKind.GYRO:
        if gyro_keys & set(raw):
            raise DeviceConfigError(f"{where}: {sorted(gyro_keys & set(raw))} are gyro-only keys")
        return 0.0, 1.0, math.inf, (0.0,) * 9
    bias = _number(raw.get("bias", 0.0), f"{where}.bias")
    # the sign of the reading is the direction's: a scale <= 0 would flip or void it silently
    scale = _number(raw.get("scale", 1.0), f"{where}.scale", positive=True)
    if "rate_range" not in raw:
        raise DeviceConfigError(f"{where}.rate_range is missing (rad/s)")
    rate_range = _number(raw["rate_range"], f"{where}.rate_range", positive=True)
    if "angular_velocity_covariance" not in raw:
        raise DeviceConfigError(f"{where}.angular_velocity_covariance is missing")
    covariance = _covariance(raw["angular_velocity_covariance"], f"{where}.angular_velocity_covariance")
    return bias, scale, rate_range, covariance


def _plausibility(raw: Mapping[str, Any], kind: DeviceKind, limits: Limits | None, rate_range: float,
                  where: str) -> Plausibility:
    """The physics a reading of the device must respect (``plausible``; defaults below)."""
    entry = raw.get("plausible", {})
    if not isinstance(entry, Mapping):
        raise DeviceConfigError(f"{where}.plausible: expected a mapping with velocity, effort, acceleration, "
                                f"got {entry!r}")
    unknown = set(entry) - {"velocity", "effort", "acceleration"}
    if unknown:
        raise DeviceConfigError(f"{where}.plausible: unknown keys {sorted(unknown)}")
    if "effort" in entry and kind is not DeviceKind.ACTUATOR:
        raise DeviceConfigError(f"{where}.plausible.effort: only actuators measure a torque")
    if kind is DeviceKind.GYRO:
        velocity_default, acceleration_default = rate_range, DEFAULT_PLAUSIBLE_ANGULAR_ACCELERATION
    else:
        velocity_default, acceleration_default = DEFAULT_PLAUSIBLE_VELOCITY, math.inf
    defaults = {"velocity": velocity_default, "acceleration": acceleration_default,
                "effort": limits.effort if limits is not None else math.inf}
    values = {key: _number(entry[key], f"{where}.plausible.{key}", positive=True) if key in entry else default
              for key, default in defaults.items()}
    return Plausibility(**values)


def _check_ids(devices: Mapping[str, Device], src: str) -> None:
    owners: dict[int, tuple[str, str, str]] = {}
    for device in devices.values():
        for key, frame_id in device.can_ids.items():
            owner = owners.get(frame_id)
            # MIT actuators all reply on the firmware's CAN_MASTER id; data[0] tells them apart.
            shared_ok = (
                owner is not None
                and key == "reply"
                and owner[1] == "reply"
                and owner[2] == PROTOCOL_MIT
                and device.protocol == PROTOCOL_MIT
            )
            if owner is not None and not shared_ok:
                raise DeviceConfigError(
                    f"{src}: devices.{device.name}.can_ids.{key} = 0x{frame_id:03X} is already "
                    f"devices.{owner[0]}.can_ids.{owner[1]}"
                )
            owners[frame_id] = (device.name, key, device.protocol)
    mit_command_ids = [d.can_ids["command"] for d in devices.values() if d.protocol == PROTOCOL_MIT]
    for device in devices.values():
        if device.protocol == PROTOCOL_MIT and device.can_ids["command"] > 0xFF:
            raise DeviceConfigError(
                f"{src}: devices.{device.name}.can_ids.command = 0x{device.can_ids['command']:03X}: an MIT "
                "actuator id must fit in one byte (the reply carries it in data[0])"
            )
    if len(set(mit_command_ids)) != len(mit_command_ids):
        raise DeviceConfigError(f"{src}: MIT command ids {mit_command_ids} are not unique")


def _bus_config(data: Mapping[str, Any], src: str) -> BusConfig:
    """The table's ``bus`` section."""
    bus_raw = data.get("bus", {}) or {}
    if not isinstance(bus_raw, Mapping):
        raise DeviceConfigError(f"{src}: bus: expected a mapping, got {bus_raw!r}")
    unknown = set(bus_raw) - {"interface", "channel", "bitrate"}
    if unknown:
        raise DeviceConfigError(f"{src}: bus: unknown keys {sorted(unknown)}")
    interface = bus_raw.get("interface", "socketcan")
    channel = bus_raw.get("channel", "can0")
    bitrate = bus_raw.get("bitrate", 1_000_000)
    if not isinstance(interface, str) or not interface:
        raise DeviceConfigError(f"{src}: bus.interface: expected a python-can interface name, got {interface!r}")
    if not isinstance(channel, (str, int)) or isinstance(channel, bool):
        raise DeviceConfigError(f"{src}: bus.channel: expected a channel name, got {channel!r}")
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or not 10_000 <= bitrate <= 1_000_000:
        raise DeviceConfigError(f"{src}: bus.bitrate: expected an integer 10000..1000000 bit/s, got {bitrate!r}")
    return BusConfig(interface=interface, channel=str(channel), bitrate=bitrate)



def _driver_settings(data: Mapping[str, Any], src: str) -> DriverSettings:
    """The table's ``driver`` section (timing, recovery, the receive check)."""
    drv_raw = data.get("driver", {}) or {}
    if not isinstance(drv_raw, Mapping):
        raise DeviceConfigError(f"{src}: driver: expected a mapping, got {drv_raw!r}")
    unknown = set(drv_raw) - _DRIVER_KEYS
    if unknown:
        raise DeviceConfigError(f"{src}: driver: unknown keys {sorted(unknown)}")
    defaults = DriverSettings()
    auto = drv_raw.get("auto_recover", defaults.auto_recover)
    if not isinstance(auto, bool):
        raise DeviceConfigError(f"{src}: driver.auto_recover: expected true or false, got {auto!r}")
    driver = DriverSettings(
        control_rate=_number(drv_raw.get("control_rate", defaults.control_rate), f"{src}: driver.control_rate", positive=True),
        command_timeout=_number(
            drv_raw.get("command_timeout", defaults.command_timeout), f"{src}: driver.command_timeout", positive=True
        ),
        device_timeout=_number(
            drv_raw.get("device_timeout", defaults.device_timeout), f"{src}: driver.device_timeout", positive=True
        ),
        device_command_timeout=_number(
            drv_raw.get("device_command_timeout", defaults.device_command_timeout),
            f"{src}: driver.device_command_timeout",
            nonneg=True,
        ),
        auto_recover=auto,
        recover_backoff_initial=_number(
            drv_raw.get("recover_backoff_initial", defaults.recover_backoff_initial),
            f"{src}: driver.recover_backoff_initial",
            positive=True,
        ),
        recover_backoff_max=_number(
            drv_raw.get("recover_backoff_max", defaults.recover_backoff_max),
            f"{src}: driver.recover_backoff_max",
            positive=True,
        ),
    )
    driver = replace(driver, integrity=_integrity(drv_raw.get("integrity", {}), f"{src}: driver.integrity"))
    if driver.recover_backoff_max < driver.recover_backoff_initial:
        raise DeviceConfigError(
            f"{src}: driver.recover_backoff_max {driver.recover_backoff_max!r} is below "
            f"recover_backoff_initial {driver.recover_backoff_initial!r}"
        )
    return driver


def parse_device_table(
    data: Any,
    mit_models: Mapping[str, MitModel] | None = None,
    source: str = "<dict>",
) -> DeviceTable:
    """Validate parsed YAML into a :class:`DeviceTable`.

    ``mit_models`` is required only if a device uses protocol ``mit`` (default: config/mit_models.yaml).
    """
    src = source
    if not isinstance(data, Mapping):
        raise DeviceConfigError(f"{src}: expected a mapping with bus, driver, devices, got {data!r}")
    unknown = set(data) - {"bus", "driver", "devices"}
    if unknown:
        raise DeviceConfigError(f"{src}: unknown top-level keys {sorted(unknown)}")

    bus = _bus_config(data, src)
    driver = _driver_settings(data, src)

    devs_raw = data.get("devices")
    if not isinstance(devs_raw, Mapping) or not devs_raw:
        raise DeviceConfigError(f"{src}: devices: expected a non-empty mapping, got {devs_raw!r}")
    uses_mit = any(isinstance(v, Mapping) and v.get("protocol") == PROTOCOL_MIT for v in devs_raw.values())
    if uses_mit and mit_models is None:
        mit_models = load_mit_models()
    models = mit_models or {}
    devices: dict[str, Device] = {}
    joints: dict[str, str] = {}
    for name, raw in devs_raw.items():
        device = _parse_device(str(name), raw, models, src)
        if device.joint is not None:
            if device.joint in joints:
                raise DeviceConfigError(
                    f"{src}: devices.{name}.joint: {device.joint!r} is already devices.{joints[device.joint]}.joint"
                )
            joints[device.joint] = device.name
        devices[device.name] = device
    _check_ids(devices, src)
    if not any(d.is_actuator for d in devices.values()):
        raise DeviceConfigError(f"{src}: devices: no actuator in the table")
    return DeviceTable(devices=devices, bus=bus, driver=driver, source=src)


def load_device_table(
    path: str | Path | None = None,
    mit_models: Mapping[str, MitModel] | str | Path | None = None,
) -> DeviceTable:
    """Load and validate config/devices.yaml (or ``path``).

    ``mit_models``: a model table, or the path of one (default config/mit_models.yaml, read only if
    a device uses protocol ``mit``).
    """
    if path is None:
        from fivebar_ros.resources import config_file

        path = config_file("devices.yaml")
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise DeviceConfigError(f"cannot read device table {path}: {exc}") from exc
    models = load_mit_models(mit_models) if isinstance(mit_models, (str, Path)) else mit_models
    return parse_device_table(data, models, source=str(path))
