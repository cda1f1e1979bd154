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
from typing import Any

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

_TORQUE_SIGNALS = frozenset(("Torque", "Mode", "Counter"))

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



class _Layout:
    """The signals of one DBC message as shifts and masks of the payload read as one little-endian
    integer: the same values as cantools' ``Message.decode`` / ``encode`` (scaling on, no choices, no
    padding, strict ranges) for about a fifth of the Python per frame. Built only for messages whose
    signals are all little-endian integers without multiplexing (:meth:`of` returns None otherwise:
    those go through cantools). Encoding hands back None for anything it does not take on itself
    (a value outside the signal range, a non-number), so that cantools raises its own error."""

    __slots__ = ("length", "fields", "names")

    def __init__(self, message: Message) -> None:
        self.length = message.length
        # (name, shift, mask, sign bit (0: unsigned), scale, offset, conversion, low, high)
        fields: list[tuple[str, int, int, int, float | int, float | int, Any, float, float]] = []
        for sig in message.signals:
            conv = sig.conversion
            scale = getattr(conv, "scale", 1)
            offset = getattr(conv, "offset", 0)
            slack = abs(scale) * 1e-6  # cantools' range tolerance
            low = -math.inf if sig.minimum is None else sig.minimum - slack
            high = math.inf if sig.maximum is None else sig.maximum + slack
            fields.append((sig.name, sig.start, (1 << sig.length) - 1, (1 << (sig.length - 1)) if sig.is_signed else 0,
                           scale, offset, conv, low, high))
        self.fields = tuple(fields)
        self.names = frozenset(f[0] for f in fields)

    @classmethod
    def of(cls, message: Message) -> _Layout | None:
        """The layout of ``message``, None if it needs cantools (big-endian, float or multiplexed signals,
        a container)."""
        if message.is_container or message.is_multiplexed() or not message.signals:
            return None
        for sig in message.signals:
            if (sig.byte_order != "little_endian" or sig.conversion.is_float
                    or sig.multiplexer_ids or sig.is_multiplexer or sig.start + sig.length > 8 * message.length):
                return None
        return cls(message)

    def unpack(self, data: bytes) -> dict[str, float]:
        """Physical values of ``data`` (its length checked by the caller), as floats."""
        word = int.from_bytes(data, "little")
        values: dict[str, float] = {}
        for name, shift, mask, sign, scale, offset, _conv, _low, _high in self.fields:
            raw = (word >> shift) & mask
            if raw & sign:
                raw -= sign << 1
            values[name] = float(raw * scale + offset)
        return values

    def pack(self, values: dict[str, float | int]) -> bytes | None:
        """The payload of ``values`` (every signal, physical units), None to let cantools decide."""
        if len(values) != len(self.fields):
            return None
        word = 0
        for name, shift, mask, sign, _scale, _offset, conv, low, high in self.fields:
            value = values.get(name)
            if type(value) is not float and type(value) is not int:
                return None
            if not low <= value <= high:
                return None
            raw = conv.numeric_scaled_to_raw(value)
            if sign:
                if not -sign <= raw < sign:
                    return None
            elif not 0 <= raw <= mask:
                return None
            word |= (raw & mask) << shift
        return word.to_bytes(self.length, "little")


class DbcCodec:
    """cantools-backed codec for config/fivebar.dbc.

    Args:
        database: a loaded cantools CAN database whose message names follow ``<Device>_<Kind>``.
    """

    def __init__(self, database: Database) -> None:
        self.database = database
        self._messages: dict[int, Message] = {}
        self._kinds: dict[int, str] = {}
        self._layouts: dict[int, _Layout | None] = {}
        self._signal_names: dict[int, frozenset[str]] = {}
        self._bounds: dict[tuple[int, str], tuple[float, float]] = {}  # (id, signal) -> physical range
        self._moduli: dict[int, int | None] = {}
        for message in database.messages:
            if message.is_extended_frame or message.frame_id > 0x7FF:
                raise DeviceConfigError(f"DBC message {message.name!r}: id 0x{message.frame_id:X} is not 11-bit")
            self._messages[message.frame_id] = message
            self._kinds[message.frame_id] = kind_of_message(message)
            self._layouts[message.frame_id] = _Layout.of(message)
            self._signal_names[message.frame_id] = frozenset(s.name for s in message.signals)
            for sig in message.signals:
                self._bounds[(message.frame_id, sig.name)] = (
                    sig.minimum if sig.minimum is not None else -math.inf,
                    sig.maximum if sig.maximum is not None else math.inf)
            counter = next((s for s in message.signals if s.name == "Counter"), None)
            self._moduli[message.frame_id] = None if counter is None else 1 << counter.length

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
        self.message(frame_id)  # CanFrameError for an unknown id
        return self._moduli[frame_id]

    def frame_ids(self, kind: str | None = None) -> list[int]:
        """Ids of every message (of ``kind`` if given), ascending."""
        return sorted(i for i, k in self._kinds.items() if kind is None or k == kind)

    # --- encode ------------------------------------------------------------------------------

    def _clamp(self, message: Message, name: str, value: float) -> float:
        lo, hi = self._bounds[(message.frame_id, name)]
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
        if type(frame) is TorqueCommand:
            return self.torque_command(frame_id, frame.torque, frame.mode, frame.counter)
        kind = _KIND_OF_TYPE[type(frame)]
        return self._encode_generic(frame_id, self._message_for(frame_id, kind), frame)

    def _encode_generic(self, frame_id: int, message: Message, frame: DbcFrame) -> can.Message:
        values: dict[str, float | int] = {}
        signals = self._signal_names[frame_id]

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
        layout = self._layouts[frame_id]
        data = layout.pack(values) if layout is not None else None
        if data is None:  # no layout, or a value it leaves to cantools (which raises its own error)
            data = message.encode(values, scaling=True, padding=False, strict=True)
        return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data, dlc=len(data))

    def torque_command(self, frame_id: int, torque: float, mode: TorqueMode, counter: int) -> can.Message:
        """The frame of ``encode(frame_id, TorqueCommand(torque, mode, counter))``, without the
        dataclass and the generic signal plumbing (the command path: two frames per command)."""
        message = self._message_for(frame_id, "TorqueCommand")
        if self._signal_names[frame_id] != _TORQUE_SIGNALS:  # a DBC with other signals: the generic way
            return self._encode_generic(frame_id, message, TorqueCommand(torque, mode, counter))
        if not math.isfinite(float(torque)):
            raise ValueError(f"{message.name}.Torque: value {torque!r} is not finite")
        lo, hi = self._bounds[(frame_id, "Torque")]
        values: dict[str, float | int] = {"Torque": min(max(float(torque), lo), hi), "Mode": int(mode),
                                          "Counter": int(counter % 256)}
        layout = self._layouts[frame_id]
        data = layout.pack(values) if layout is not None else None
        if data is None:
            data = message.encode(values, scaling=True, padding=False, strict=True)
        return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data, dlc=len(data))

    # --- decode ------------------------------------------------------------------------------

    def signals(self, msg: can.Message) -> tuple[str, dict[str, float]]:
        """The kind of a received frame and its physical signal values (floats), checked as
        :meth:`decode` checks it but without building the dataclass (the driver's per-frame path).

        Raises :class:`CanFrameError` as :meth:`decode` does (enum values are not checked here)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            self.decode(msg)  # raises the error that names the frame's kind
        message, data = self._message_of(msg)
        return self._values(msg, message, data)

    def _message_of(self, msg: can.Message) -> tuple[Message, bytes]:
        """The DBC message of a data frame's id and its payload, whose length fits it."""
        message = self._messages.get(msg.arbitration_id)
        if message is None:
            raise frame_error(msg, "id not in the DBC")
        data = bytes(msg.data)
        if len(data) != message.length or msg.dlc != message.length:
            raise frame_error(msg, f"{message.name} needs DLC {message.length}")
        return message, data

    def _values(self, msg: can.Message, message: Message, data: bytes) -> tuple[str, dict[str, float]]:
        """(kind, physical values) of ``data``, whose length fits ``message``."""
        layout = self._layouts[msg.arbitration_id]
        if layout is not None:
            return self._kinds[msg.arbitration_id], layout.unpack(data)
        try:
            raw = message.decode(data, decode_choices=False, scaling=True, allow_truncated=False, allow_excess=False)
        except Exception as exc:  # cantools DecodeError and friends
            raise frame_error(msg, f"cannot decode as {message.name}: {exc}") from exc
        if not isinstance(raw, dict):  # containers are not used by this DBC
            raise frame_error(msg, f"{message.name} decoded to {type(raw).__name__}, not signals")
        return self._kinds[msg.arbitration_id], {k: float(v) for k, v in raw.items()}  # type: ignore[arg-type]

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
        message, data = self._message_of(msg)
        kind, values = self._values(msg, message, data)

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
