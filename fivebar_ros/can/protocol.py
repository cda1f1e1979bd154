"""Protocol adapters: everything the driver does differently for a ``fivebar_dbc`` and an ``mit`` device.

:class:`~fivebar_ros.can.driver_core.DriverCore` speaks to each device through the adapter of its
protocol (:func:`protocol_adapters`), so the policy (gate, watchdog, faults) never asks which protocol
a device uses. An adapter:

- checks a device's ids against the protocol and indexes them (:meth:`ProtocolAdapter.register`);
- routes a received frame to the device that sent it (:meth:`~ProtocolAdapter.route`) and decodes it
  into a protocol-neutral reading, device-side units (:meth:`~ProtocolAdapter.decode`):
  :class:`FeedbackReading` (rad, rad/s, N.m), :class:`RateReading` (rad/s), :class:`StatusReading`;
- encodes the host's frames: torque (:meth:`~ProtocolAdapter.torque`), enable, disable, clear faults;
- lists the periodic frames of a device for the bus budget (:meth:`~ProtocolAdapter.budget`).

Adapters hold per-driver state (the rx index, DBC transmit counters): one set per DriverCore.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import can

from fivebar_ros.can import mit
from fivebar_ros.can.bus_budget import FrameRate
from fivebar_ros.can.dbc_codec import (
    CAN_ID_KEYS,
    ControlCommand,
    ControlFrame,
    DbcCodec,
    DeviceState,
    GyroRate,
    Heartbeat,
    JointFeedback,
    TimeoutConfig,
    TorqueMode,
)
from fivebar_ros.can.devices import PROTOCOL_DBC, PROTOCOL_MIT, Device, DeviceTable
from fivebar_ros.errors import CanFrameError, DeviceConfigError

MIT_REPLY_DLC_BUDGET = mit.REPLY_DLC_EXTENDED
"""Bytes of an MIT reply in the bus budget: the worst case (8, with temperature and error code)."""

DEFAULT_HEARTBEAT_MS = 100
"""Heartbeat period when the DBC gives no cycle time, ms."""


# The readings are made for every received frame: plain slotted dataclasses, because a frozen
# dataclass costs about four times as much to construct (object.__setattr__ per field). Treat
# them as immutable.


@dataclass(slots=True)
class FrameCounter:
    """A frame's rolling counter: ``value`` of ``modulus``, per ``frame_id`` (gaps are lost frames)."""

    frame_id: int
    value: int
    modulus: int


@dataclass(slots=True)
class FeedbackReading:
    """Joint feedback at the device: rad, rad/s, N.m (``torque`` None: no torque sensor).

    ``faults`` are the latch reasons the frame reports; ``enabled`` / ``timeout_active`` are the
    DBC status bits (None: not reported); ``temperature`` degC and ``error_code`` from MIT replies.
    """

    position: float
    velocity: float
    torque: float | None
    faults: tuple[str, ...] = ()
    enabled: bool | None = None
    timeout_active: bool | None = None
    temperature: float | None = None
    error_code: int | None = None
    counter: FrameCounter | None = None


@dataclass(slots=True)
class RateReading:
    """A gyro rate at the device, rad/s; ``saturated`` as flagged by the device."""

    rate: float
    saturated: bool
    faults: tuple[str, ...] = ()
    counter: FrameCounter | None = None


@dataclass(slots=True)
class StatusReading:
    """A heartbeat: device state, error flags, temperature degC, and the latch reasons they imply."""

    state: DeviceState
    errors: frozenset[str]
    temperature: float
    faults: tuple[str, ...] = ()
    counter: FrameCounter | None = None


Reading = FeedbackReading | RateReading | StatusReading


class ProtocolAdapter(ABC):
    """The host side of one protocol (see the module docstring). ``source`` names the device table in errors."""

    name: str

    def __init__(self, source: str) -> None:
        self.source = source

    @abstractmethod
    def register(self, device: Device) -> tuple[set[int], set[int]]:
        """Check ``device``'s ids and index them; returns (ids it sends, ids it receives).

        Raises DeviceConfigError naming the bad id or limit."""

    @abstractmethod
    def route(self, msg: can.Message) -> str | None:
        """The name of the device that sent ``msg`` (one of the receive ids), None if no device of
        this protocol did. Raises CanFrameError for a frame that cannot be routed at all."""

    @abstractmethod
    def decode(self, device: Device, msg: can.Message) -> Reading | None:
        """``msg`` from ``device`` as a reading; None for a kind the host never receives.
        Raises CanFrameError for a malformed frame."""

    @abstractmethod
    def torque(self, device: Device, torque: float, zero: bool) -> can.Message:
        """The torque command of ``torque`` N.m at the device (``zero``: the protocol's zero-torque form)."""

    @abstractmethod
    def enable(self, device: Device, device_command_timeout: float) -> list[can.Message]:
        """Frames that arm the actuator (before its first zero-torque frame)."""

    @abstractmethod
    def disable(self, device: Device) -> list[can.Message]:
        """Frames that disarm the actuator (after a zero-torque frame)."""

    def clear_faults(self, device: Device) -> can.Message | None:
        """The frame that clears the device's latched faults, None if the protocol has none."""
        return None

    @abstractmethod
    def budget(self, device: Device, control_rate: float) -> list[FrameRate]:
        """The device's frames in the worst-case bus budget at ``control_rate`` Hz."""


class DbcAdapter(ProtocolAdapter):
    """config/fivebar.dbc: one frame id per device and kind; DBC actuators count their torque commands."""

    name = PROTOCOL_DBC
    RX_KEYS = ("feedback", "rate", "heartbeat")

    def __init__(self, source: str, codec: DbcCodec) -> None:
        super().__init__(source)
        self.codec = codec
        self._rx: dict[int, str] = {}
        self._modulus: dict[int, int | None] = {}  # receive id -> its counter's modulus (None: no counter)
        self._tx_counter: dict[str, int] = {}

    def register(self, device: Device) -> tuple[set[int], set[int]]:
        tx: set[int] = set()
        rx: set[int] = set()
        for key, frame_id in device.can_ids.items():
            want = CAN_ID_KEYS[key]
            where = f"{self.source}: devices.{device.name}.can_ids.{key} = 0x{frame_id:03X}"
            if not self.codec.knows(frame_id):
                raise DeviceConfigError(f"{where} is not a message of the DBC")
            got = self.codec.kind(frame_id)
            if got != want:
                raise DeviceConfigError(
                    f"{where} is {self.codec.message(frame_id).name} ({got}), expected a {want} frame")
            if key in self.RX_KEYS:
                self._rx[frame_id] = device.name
                self._modulus[frame_id] = self.codec.counter_modulus(frame_id)
                rx.add(frame_id)
            else:
                tx.add(frame_id)
        if device.is_actuator:
            assert device.limits is not None
            lo, hi = self.codec.signal_range(device.can_ids["command"], "Torque")
            if device.limits.effort / (device.gear_ratio * device.torque_gain) > min(-lo, hi):
                raise DeviceConfigError(
                    f"{self.source}: devices.{device.name}.limits.effort {device.limits.effort!r} N.m "
                    f"exceeds the DBC torque range {min(-lo, hi)!r} N.m at the device")
            self._tx_counter[device.name] = 0
        return tx, rx

    def route(self, msg: can.Message) -> str | None:
        return self._rx.get(msg.arbitration_id)

    def _counter(self, msg: can.Message, value: int) -> FrameCounter | None:
        modulus = self._modulus[msg.arbitration_id]
        return None if modulus is None else FrameCounter(msg.arbitration_id, value, modulus)

    def decode(self, device: Device, msg: can.Message) -> Reading | None:
        # The streams (feedback, gyro: thousands per second) straight from the signal values into
        # the reading, the same fields as through their JointFeedback / GyroRate dataclasses
        # (DbcCodec.decode) without building those; heartbeats (enums to check) through decode.
        kind, values = self.codec.signals(msg)
        if kind == "Feedback":
            get = values.get
            enabled, timeout_active = get("Enabled"), get("TimeoutActive")
            return FeedbackReading(
                values["Position"], values["Velocity"], get("Torque"),
                ("device reports fault (feedback)",) if get("Fault", 0.0) else (),
                None if enabled is None else bool(enabled),
                None if timeout_active is None else bool(timeout_active),
                None, None, self._counter(msg, int(get("Counter", 0.0))))
        if kind == "Rate":
            get = values.get
            return RateReading(values["RateZ"], bool(get("Saturated", 0.0)),
                               ("device reports fault (gyro)",) if get("Fault", 0.0) else (),
                               self._counter(msg, int(get("Counter", 0.0))))
        frame = self.codec.decode(msg)
        if isinstance(frame, JointFeedback):
            return FeedbackReading(
                frame.position, frame.velocity, frame.torque,
                faults=("device reports fault (feedback)",) if frame.fault else (),
                enabled=frame.enabled, timeout_active=frame.timeout_active,
                counter=self._counter(msg, frame.counter))
        if isinstance(frame, GyroRate):
            return RateReading(frame.rate, frame.saturated,
                               faults=("device reports fault (gyro)",) if frame.fault else (),
                               counter=self._counter(msg, frame.counter))
        if isinstance(frame, Heartbeat):
            # command_timeout is the device-side watchdog doing its job, not a fault
            faults = (("device state FAULT",) if frame.state is DeviceState.FAULT else ()) + tuple(
                f"device error {flag}" for flag in sorted(frame.errors - {"command_timeout"}))
            return StatusReading(frame.state, frame.errors, frame.temperature, faults,
                                 self._counter(msg, frame.counter))
        return None  # a host-side kind on a receive id cannot happen

    def torque(self, device: Device, torque: float, zero: bool) -> can.Message:
        counter = self._tx_counter[device.name]
        self._tx_counter[device.name] = (counter + 1) % 256
        mode = TorqueMode.ZERO_TORQUE if zero else TorqueMode.TORQUE
        return self.codec.torque_command(device.can_ids["command"], torque, mode, counter)

    def _control(self, device: Device, command: ControlCommand) -> can.Message:
        return self.codec.encode(device.can_ids["control"], ControlFrame(command))

    def enable(self, device: Device, device_command_timeout: float) -> list[can.Message]:
        """TimeoutConfig (the device-side watchdog), then Control ENABLE."""
        return [self.codec.encode(device.can_ids["timeout_config"], TimeoutConfig(device_command_timeout)),
                self._control(device, ControlCommand.ENABLE)]

    def disable(self, device: Device) -> list[can.Message]:
        return [self._control(device, ControlCommand.DISABLE)]

    def clear_faults(self, device: Device) -> can.Message | None:
        return self._control(device, ControlCommand.CLEAR_FAULTS) if "control" in device.can_ids else None

    def budget(self, device: Device, control_rate: float) -> list[FrameRate]:
        frames = []
        for key in ("command", "feedback", "rate"):
            if key in device.can_ids:
                message = self.codec.message(device.can_ids[key])
                frames.append(FrameRate(message.name, message.length, control_rate))
        if "heartbeat" in device.can_ids:
            message = self.codec.message(device.can_ids["heartbeat"])
            period_ms = message.cycle_time or DEFAULT_HEARTBEAT_MS
            frames.append(FrameRate(message.name, message.length, 1000.0 / period_ms))
        return frames


class MitAdapter(ProtocolAdapter):
    """The MIT mini-cheetah protocol: the motor id is the command id; replies share an id and carry
    the motor id in their first byte."""

    name = PROTOCOL_MIT

    def __init__(self, source: str) -> None:
        super().__init__(source)
        self._rx: dict[int, dict[int, str]] = {}  # reply id -> {motor id -> device}

    def register(self, device: Device) -> tuple[set[int], set[int]]:
        self._rx.setdefault(device.can_ids["reply"], {})[device.can_ids["command"]] = device.name
        return {device.can_ids["command"]}, {device.can_ids["reply"]}

    def route(self, msg: can.Message) -> str | None:
        data = bytes(msg.data)
        if not data:
            raise CanFrameError(f"MIT reply id=0x{msg.arbitration_id:03X} with no data")
        return self._rx.get(msg.arbitration_id, {}).get(data[0])

    def decode(self, device: Device, msg: can.Message) -> Reading | None:
        assert device.mit_model is not None
        try:
            reply = mit.unpack_reply(bytes(msg.data), device.mit_model)
        except CanFrameError as exc:
            raise CanFrameError(f"id=0x{msg.arbitration_id:03X}: {exc}") from None
        faults: tuple[str, ...] = ()
        if reply.error:
            faults = (f"MIT error code {reply.error} ({mit.ERROR_CODES.get(reply.error, 'unknown')})",)
        return FeedbackReading(
            reply.position, reply.velocity, reply.torque, faults,
            temperature=None if reply.temperature is None else float(reply.temperature), error_code=reply.error)

    def _frame(self, device: Device, data: bytes) -> can.Message:
        return can.Message(arbitration_id=device.can_ids["command"], is_extended_id=False, data=data)

    def torque(self, device: Device, torque: float, zero: bool) -> can.Message:
        """kp = kd = 0 and the feed-forward torque (zero: t = 0 too)."""
        assert device.mit_model is not None
        return self._frame(device, mit.pack_torque_command(torque, device.mit_model))

    def enable(self, device: Device, device_command_timeout: float) -> list[can.Message]:
        """Enter motor mode (FF..FC); the device-side timeout cannot be set over CAN."""
        return [self._frame(device, mit.ENTER_MOTOR_MODE)]

    def disable(self, device: Device) -> list[can.Message]:
        """Exit motor mode (FF..FD)."""
        return [self._frame(device, mit.EXIT_MOTOR_MODE)]

    def budget(self, device: Device, control_rate: float) -> list[FrameRate]:
        return [FrameRate(f"{device.name} command", mit.COMMAND_DLC, control_rate),
                FrameRate(f"{device.name} reply", MIT_REPLY_DLC_BUDGET, control_rate)]


def protocol_adapters(table: DeviceTable, codec: DbcCodec | None = None) -> dict[str, ProtocolAdapter]:
    """One adapter per protocol the table uses (the DBC one with ``codec``, default config/fivebar.dbc)."""
    used = {d.protocol for d in table.devices.values()}
    adapters: dict[str, ProtocolAdapter] = {}
    if PROTOCOL_DBC in used:
        adapters[PROTOCOL_DBC] = DbcAdapter(table.source, codec if codec is not None else DbcCodec.load())
    if PROTOCOL_MIT in used:
        adapters[PROTOCOL_MIT] = MitAdapter(table.source)
    return adapters
