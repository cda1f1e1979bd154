"""Encode and decode the default fivebar protocol (config/fivebar.dbc) with cantools.

Each DBC message is named ``<Device>_<Kind>``; the kind selects the dataclass it decodes into:

=================  ===================  ==========================================
kind               dataclass            direction
=================  ===================  ==========================================
``Control``        :class:`ControlFrame`    host -> device (enable/disable/clear faults)
``TorqueCommand``  :class:`TorqueCommand`   host -> actuator
``TimeoutConfig``  :class:`TimeoutConfig`   host -> actuator (device-side watchdog)
``Feedback``       :class:`JointFeedback`   encoder/actuator -> host
``Rate``           :class:`GyroRate`        gyro -> host
``Heartbeat``      :class:`Heartbeat`       every device -> host
=================  ===================  ==========================================

All values are device-side SI units (rad, rad/s, N.m, s); the device table
(:mod:`fivebar_ros.can.devices`) maps them to joints. A frame that does not fit its DBC
message (wrong DLC, extended or remote frame, enum value out of range) raises
:class:`~fivebar_ros.errors.CanFrameError` with its id and data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message

from fivebar_ros.errors import CanFrameError, DeviceConfigError

KINDS: tuple[str, ...] = ("Control", "TorqueCommand", "TimeoutConfig", "Feedback", "Rate", "Heartbeat")
"""Message kinds of config/fivebar.dbc (the suffix after the last ``_`` of a message name)."""

CAN_ID_KEYS: dict[str, str] = {
    "control": "Control",
    "command": "TorqueCommand",
    "timeout_config": "TimeoutConfig",
    "feedback": "Feedback",
    "rate": "Rate",
    "heartbeat": "Heartbeat",
}
"""Device-table ``can_ids`` key -> DBC message kind."""

ERROR_FLAG_SIGNALS: dict[str, str] = {
    "Err_OverTemperature": "over_temperature",
    "Err_OverCurrent": "over_current",
    "Err_OverVoltage": "over_voltage",
    "Err_UnderVoltage": "under_voltage",
    "Err_Encoder": "encoder",
    "Err_CommandTimeout": "command_timeout",
    "Err_Sensor": "sensor",
    "Err_Internal": "internal",
}
"""Heartbeat error-flag signal -> the name used in :attr:`Heartbeat.errors`."""


class ControlCommand(IntEnum):
    """``Command`` of a Control frame."""

    NOP = 0
    ENABLE = 1
    DISABLE = 2
    CLEAR_FAULTS = 3


class TorqueMode(IntEnum):
    """``Mode`` of a TorqueCommand frame."""

    ZERO_TORQUE = 0
    TORQUE = 1


class DeviceState(IntEnum):
    """``State`` of a Heartbeat frame."""

    BOOT = 0
    DISABLED = 1
    ENABLED = 2
    FAULT = 3


@dataclass(frozen=True)
class ControlFrame:
    """Host -> device command."""

    command: ControlCommand


@dataclass(frozen=True)
class TorqueCommand:
    """Host -> actuator torque command; ``torque`` in N.m at the device shaft."""

    torque: float
    mode: TorqueMode = TorqueMode.TORQUE
    counter: int = 0


@dataclass(frozen=True)
class TimeoutConfig:
    """Host -> actuator device-side command timeout in s (0 disables the device watchdog)."""

    timeout: float


@dataclass(frozen=True)
class JointFeedback:
    """Device -> host joint feedback: position rad, velocity rad/s, torque N.m (None: no sensor).

    ``enabled`` and ``timeout_active`` are None for devices whose DBC message lacks those bits.
    """

    position: float
    velocity: float
    torque: float | None = None
    fault: bool = False
    counter: int = 0
    enabled: bool | None = None
    timeout_active: bool | None = None


@dataclass(frozen=True)
class GyroRate:
    """Gyro -> host angular rate about z in rad/s, with saturation and fault bits."""

    rate: float
    saturated: bool = False
    fault: bool = False
    counter: int = 0


@dataclass(frozen=True)
class Heartbeat:
    """Device -> host heartbeat: state, set error flags (names of ERROR_FLAG_SIGNALS), degC."""

    state: DeviceState
    errors: frozenset[str] = frozenset()
    temperature: float = 0.0
    counter: int = 0


DbcFrame = ControlFrame | TorqueCommand | TimeoutConfig | JointFeedback | GyroRate | Heartbeat

_KIND_OF_TYPE: dict[type, str] = {
    ControlFrame: "Control",
    TorqueCommand: "TorqueCommand",
    TimeoutConfig: "TimeoutConfig",
    JointFeedback: "Feedback",
    GyroRate: "Rate",
    Heartbeat: "Heartbeat",
}


def frame_error(msg: can.Message, reason: str) -> CanFrameError:
    """A :class:`CanFrameError` naming the frame's id, DLC and data bytes and the reason."""
    data = bytes(msg.data).hex(" ")
    return CanFrameError(f"CAN frame id=0x{msg.arbitration_id:03X} dlc={msg.dlc} data=[{data}]: {reason}")


def kind_of_message(message: Message) -> str:
    """The kind of a DBC message (suffix of its name), raising DeviceConfigError if unknown."""
    kind = message.name.rsplit("_", 1)[-1]
    if kind not in KINDS:
        raise DeviceConfigError(f"DBC message {message.name!r}: kind {kind!r} is not one of {list(KINDS)}")
    return kind


class DbcCodec:
    """cantools-backed codec for config/fivebar.dbc.

    Args:
        database: a loaded cantools CAN database whose message names follow ``<Device>_<Kind>``.
    """

    def __init__(self, database: Database) -> None:
        self.database = database
        self._messages: dict[int, Message] = {}
        self._kinds: dict[int, str] = {}
        for message in database.messages:
            if message.is_extended_frame or message.frame_id > 0x7FF:
                raise DeviceConfigError(f"DBC message {message.name!r}: id 0x{message.frame_id:X} is not 11-bit")
            self._messages[message.frame_id] = message
            self._kinds[message.frame_id] = kind_of_message(message)

    @classmethod
    def load(cls, path: str | Path | None = None) -> DbcCodec:
        """Load config/fivebar.dbc (or ``path``)."""
        if path is None:
            from fivebar_ros.resources import config_file

            path = config_file("fivebar.dbc")
        try:
            database = cantools.database.load_file(str(path), database_format="dbc")
        except Exception as exc:  # cantools raises several unrelated types for a bad file
            raise DeviceConfigError(f"cannot load DBC {path}: {exc}") from exc
        if not isinstance(database, Database):
            raise DeviceConfigError(f"{path} is not a CAN database")
        return cls(database)

    # --- lookup ------------------------------------------------------------------------------

    def knows(self, frame_id: int) -> bool:
        """True if ``frame_id`` is a message of the DBC."""
        return frame_id in self._messages

    def kind(self, frame_id: int) -> str:
        """Kind of the message with ``frame_id`` (KeyError-free: raises CanFrameError if unknown)."""
        try:
            return self._kinds[frame_id]
        except KeyError:
            raise CanFrameError(f"CAN id 0x{frame_id:03X} is not in the DBC") from None

    def message(self, frame_id: int) -> Message:
        """The cantools message with ``frame_id``."""
        try:
            return self._messages[frame_id]
        except KeyError:
            raise CanFrameError(f"CAN id 0x{frame_id:03X} is not in the DBC") from None

    def has_signal(self, frame_id: int, signal: str) -> bool:
        """True if the message with ``frame_id`` has ``signal``."""
        return any(s.name == signal for s in self.message(frame_id).signals)

    def signal_range(self, frame_id: int, signal: str) -> tuple[float, float]:
        """(minimum, maximum) physical value of ``signal`` in the message with ``frame_id``."""
        sig = self.message(frame_id).get_signal_by_name(signal)
        lo = sig.minimum if sig.minimum is not None else -math.inf
        hi = sig.maximum if sig.maximum is not None else math.inf
        return float(lo), float(hi)

    def counter_modulus(self, frame_id: int) -> int | None:
        """Number of values of the message's ``Counter`` signal (16 for 4 bits), None if it has none."""
        if not self.has_signal(frame_id, "Counter"):
            return None
        return 1 << self.message(frame_id).get_signal_by_name("Counter").length

    def frame_ids(self, kind: str | None = None) -> list[int]:
        """Ids of every message (of ``kind`` if given), ascending."""
        return sorted(i for i, k in self._kinds.items() if kind is None or k == kind)

    # --- encode ------------------------------------------------------------------------------

    def _clamp(self, message: Message, name: str, value: float) -> float:
        sig = message.get_signal_by_name(name)
        lo = sig.minimum if sig.minimum is not None else -math.inf
        hi = sig.maximum if sig.maximum is not None else math.inf
        return min(max(float(value), lo), hi)

    def _message_for(self, frame_id: int, kind: str) -> Message:
        message = self.message(frame_id)
        if self._kinds[frame_id] != kind:
            raise CanFrameError(
                f"CAN id 0x{frame_id:03X} is {message.name} ({self._kinds[frame_id]}), not a {kind} frame"
            )
        return message

    def encode(self, frame_id: int, frame: DbcFrame) -> can.Message:
        """Encode ``frame`` as the DBC message ``frame_id`` (its kind must match the dataclass).

        Scaled values are saturated to the signal range before encoding (so a command beyond the
        DBC range is sent as the range limit, never wrapped); counters wrap modulo their range.
        Raises ValueError for a non-finite value.
        """
        kind = _KIND_OF_TYPE[type(frame)]
        message = self._message_for(frame_id, kind)
        values: dict[str, float | int] = {}
        signals = {s.name for s in message.signals}

        def put(name: str, value: float | int | bool | None, *, scaled: bool = False) -> None:
            if name not in signals:
                return
            if value is None:
                value = 0
            if scaled:
                if not math.isfinite(float(value)):
                    raise ValueError(f"{message.name}.{name}: value {value!r} is not finite")
                values[name] = self._clamp(message, name, float(value))
            else:
                values[name] = int(value)

        if isinstance(frame, ControlFrame):
            put("Command", int(frame.command))
        elif isinstance(frame, TorqueCommand):
            put("Torque", frame.torque, scaled=True)
            put("Mode", int(frame.mode))
            put("Counter", frame.counter % 256)
        elif isinstance(frame, TimeoutConfig):
            put("Timeout", frame.timeout, scaled=True)
        elif isinstance(frame, JointFeedback):
            put("Position", frame.position, scaled=True)
            put("Velocity", frame.velocity, scaled=True)
            put("Torque", frame.torque if frame.torque is not None else 0.0, scaled=True)
            put("Enabled", bool(frame.enabled))
            put("Fault", frame.fault)
            put("TimeoutActive", bool(frame.timeout_active))
            put("Counter", frame.counter % (self.counter_modulus(frame_id) or 1))
        elif isinstance(frame, GyroRate):
            put("RateZ", frame.rate, scaled=True)
            put("Saturated", frame.saturated)
            put("Fault", frame.fault)
            put("Counter", frame.counter % (self.counter_modulus(frame_id) or 1))
        elif isinstance(frame, Heartbeat):
            put("State", int(frame.state))
            for signal, flag in ERROR_FLAG_SIGNALS.items():
                put(signal, flag in frame.errors)
            put("Temperature", frame.temperature, scaled=True)
            put("Counter", frame.counter % 256)
        data = message.encode(values, scaling=True, padding=False, strict=True)
        return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data, dlc=len(data))

    # --- decode ------------------------------------------------------------------------------

    def decode(self, msg: can.Message) -> DbcFrame:
        """Decode a received frame into its dataclass.

        Raises :class:`CanFrameError` (message naming id and data) if the frame is not a DBC
        message or does not fit it.
        """
        if msg.is_error_frame:
            raise frame_error(msg, "error frame, not a data frame")
        if msg.is_remote_frame:
            raise frame_error(msg, "remote frame, not a data frame")
        if msg.is_extended_id:
            raise frame_error(msg, "extended (29-bit) id; the fivebar protocol uses 11-bit ids")
        if msg.is_fd:
            raise frame_error(msg, "CAN FD frame; the fivebar protocol is classic CAN")
        message = self._messages.get(msg.arbitration_id)
        if message is None:
            raise frame_error(msg, "id not in the DBC")
        data = bytes(msg.data)
        if len(data) != message.length or msg.dlc != message.length:
            raise frame_error(msg, f"{message.name} needs DLC {message.length}")
        try:
            raw = message.decode(data, decode_choices=False, scaling=True, allow_truncated=False, allow_excess=False)
        except Exception as exc:  # cantools DecodeError and friends
            raise frame_error(msg, f"cannot decode as {message.name}: {exc}") from exc
        if not isinstance(raw, dict):  # containers are not used by this DBC
            raise frame_error(msg, f"{message.name} decoded to {type(raw).__name__}, not signals")
        values: dict[str, float] = {k: float(v) for k, v in raw.items()}  # type: ignore[arg-type]
        kind = self._kinds[msg.arbitration_id]

        def enum(cls: type[IntEnum], name: str) -> IntEnum:
            value = int(values[name])
            try:
                return cls(value)
            except ValueError:
                raise frame_error(msg, f"{message.name}.{name}={value} is not one of {[e.value for e in cls]}") from None

        def flag(name: str) -> bool | None:
            return bool(values[name]) if name in values else None

        if kind == "Control":
            return ControlFrame(command=ControlCommand(enum(ControlCommand, "Command")))
        if kind == "TorqueCommand":
            return TorqueCommand(
                torque=values["Torque"], mode=TorqueMode(enum(TorqueMode, "Mode")), counter=int(values["Counter"])
            )
        if kind == "TimeoutConfig":
            return TimeoutConfig(timeout=values["Timeout"])
        if kind == "Feedback":
            return JointFeedback(
                position=values["Position"],
                velocity=values["Velocity"],
                torque=values.get("Torque"),
                fault=bool(values.get("Fault", 0.0)),
                counter=int(values.get("Counter", 0.0)),
                enabled=flag("Enabled"),
                timeout_active=flag("TimeoutActive"),
            )
        if kind == "Rate":
            return GyroRate(
                rate=values["RateZ"],
                saturated=bool(values.get("Saturated", 0.0)),
                fault=bool(values.get("Fault", 0.0)),
                counter=int(values.get("Counter", 0.0)),
            )
        # Heartbeat
        errors = frozenset(flag_name for sig, flag_name in ERROR_FLAG_SIGNALS.items() if values.get(sig, 0.0))
        return Heartbeat(
            state=DeviceState(enum(DeviceState, "State")),
            errors=errors,
            temperature=values.get("Temperature", 0.0),
            counter=int(values.get("Counter", 0.0)),
        )
