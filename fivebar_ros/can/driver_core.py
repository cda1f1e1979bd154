"""The driver's pure logic (issue 5): commands in, frames out, frames in, samples and diagnostics out.

:class:`DriverCore` owns the device table and the codecs and never touches a bus or ROS: the driver
node (``fivebar_ros.nodes.driver``) sends the :class:`can.Message` objects it returns, feeds it every
received frame with :meth:`DriverCore.on_frame`, calls :meth:`DriverCore.tick` once per control
period and publishes what :meth:`DriverCore.complete_sample`, :meth:`DriverCore.gyro_sample` and
:meth:`DriverCore.diagnostics` return. All times are integers in nanoseconds of one clock chosen by
the caller (the node's clock; tests use synthetic clocks).

Safety behaviour, in one place (the command gate and watchdog are
:class:`fivebar_ros.command_gate.CommandGate`, the same implementation as the simulated robot's):

- Every effort command is checked: a message with a NaN/inf effort, an unknown or non-actuated joint
  name, a duplicate name, a names/efforts length mismatch, or a stamp older than ``command_timeout``
  (or further than that in the future, or zero) is rejected whole and counted by reason. Accepted
  efforts are clamped to the device limits (:func:`~fivebar_ros.can.devices.clamp_command`)
  and clamps are counted.
- Command watchdog: an actuator with no accepted command for ``command_timeout`` gets a zero-torque
  frame on every :meth:`DriverCore.tick` until commands resume. DBC actuators also get the
  device-side timeout (TimeoutConfig) before each enable.
- Faults: a device silent for ``device_timeout`` while enabled, or reporting a fault (feedback fault
  bit, heartbeat FAULT state or error flag, MIT error code), is latched until
  :meth:`DriverCore.clear_faults`; a bus-off bus is a live fault. While any fault is present every
  actuator gets zero torque, commands included.
- Error frames are counted; SocketCAN error classes (linux/can/error.h) set the bus health
  (warning, error-passive, bus-off, restarted). Malformed frames, unknown ids and unknown MIT motor
  ids are counted and dropped.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import can

from fivebar_ros.can import mit
from fivebar_ros.can.bus_budget import BusBudget, FrameRate, bus_load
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
    TorqueCommand,
    TorqueMode,
)
from fivebar_ros.can.devices import (
    PROTOCOL_DBC,
    PROTOCOL_MIT,
    Device,
    DeviceKind,
    DeviceTable,
    clamp_command,
)
from fivebar_ros.can.error_frames import (  # noqa: F401  (re-exported for the tests)
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_RX_WARNING,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_RESTARTED,
)
from fivebar_ros.command_gate import CommandGate
from fivebar_ros.errors import CanFrameError, ConfigError, DeviceConfigError

NS_PER_S = 1_000_000_000

# diagnostic_msgs/DiagnosticStatus levels.
OK = 0
WARN = 1
ERROR = 2
STALE = 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}

MIT_REPLY_DLC_BUDGET = mit.REPLY_DLC_EXTENDED  # worst case for the bus budget


class BusHealth(str, Enum):
    """Controller state as seen from error frames or the interface's state callback."""

    ACTIVE = "active"
    WARNING = "warning"
    PASSIVE = "error_passive"
    BUS_OFF = "bus_off"


@dataclass(frozen=True)
class JointSample:
    """One complete joint sample: joint-side rad, rad/s, N.m (NaN: no torque sensor).

    ``stamp_ns`` is the receive time of the newest frame in the sample.
    """

    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]
    stamp_ns: int


@dataclass(frozen=True)
class GyroSample:
    """One gyro sample: rate about ``link`` z in rad/s, receive time, covariance (row-major 3x3)."""

    link: str
    rate: float
    saturated: bool
    stamp_ns: int
    covariance: tuple[float, ...]


@dataclass(frozen=True)
class Recovery:
    """What :meth:`DriverCore.recover` decided: whether the node must reset the bus, and why."""

    reset_bus: bool
    message: str


@dataclass
class _Runtime:
    """Mutable per-device state."""

    device: Device
    last_seen_ns: int | None = None
    frames: int = 0
    frames_at_diag: int = 0
    malformed: int = 0
    counter_gaps: int = 0
    gaps_at_diag: int = 0
    last_counter: dict[int, int] = field(default_factory=dict)
    latched: dict[str, int] = field(default_factory=dict)  # reason -> first time, ns
    reports_fault: bool = False
    state: DeviceState | None = None
    errors: frozenset[str] = frozenset()
    temperature: float | None = None
    mit_error: int | None = None
    # joint feedback (joint side)
    position: float | None = None
    velocity: float | None = None
    effort: float | None = None
    feedback_ns: int | None = None
    enabled_reported: bool | None = None
    timeout_active: bool | None = None
    # actuator commands (the newest accepted one and its time: the command gate's)
    last_effort: float = 0.0
    commands_sent: int = 0
    zero_frames_sent: int = 0
    clamped: int = 0
    tx_counter: int = 0
    # gyro
    rate: float | None = None
    saturated: bool = False
    saturated_count: int = 0


class DriverCore:
    """Pure driver logic over a :class:`DeviceTable` (see the module docstring for the policy).

    Args:
        table: the validated device table.
        codec: the DBC codec (default: config/fivebar.dbc, loaded if a device uses ``fivebar_dbc``).
        command_timeout: host watchdog, s (default: the table's ``driver.command_timeout``).
        device_timeout: silent-device fault threshold, s (default: the table's).
        auto_recover: recover from bus-off with backoff without ``~/recover`` (default: the table's).
        allow_zero_stamp: accept commands whose stamp is 0 (unstamped); rejected by default.

    Raises DeviceConfigError if a device's ids are not frames of the DBC of the right kind, or a
    torque limit exceeds what its protocol can carry.
    """

    def __init__(
        self,
        table: DeviceTable,
        codec: DbcCodec | None = None,
        *,
        command_timeout: float | None = None,
        device_timeout: float | None = None,
        auto_recover: bool | None = None,
        allow_zero_stamp: bool = False,
    ) -> None:
        self.table = table
        settings = table.driver
        self.command_timeout = float(settings.command_timeout if command_timeout is None else command_timeout)
        self.device_timeout = float(settings.device_timeout if device_timeout is None else device_timeout)
        self.auto_recover = bool(settings.auto_recover if auto_recover is None else auto_recover)
        self.allow_zero_stamp = allow_zero_stamp
        for name, value in (("command_timeout", self.command_timeout), ("device_timeout", self.device_timeout)):
            if not (math.isfinite(value) and value > 0.0):
                raise DeviceConfigError(f"{name} must be a positive number of seconds, got {value!r}")
        self._device_timeout_ns = round(self.device_timeout * NS_PER_S)
        if codec is None and any(d.protocol == PROTOCOL_DBC for d in table.devices.values()):
            codec = DbcCodec.load()
        self.codec = codec
        self._lock = threading.RLock()

        self._rt: dict[str, _Runtime] = {name: _Runtime(device) for name, device in table.devices.items()}
        self._actuator_by_joint: dict[str, _Runtime] = {
            rt.device.joint: rt for rt in self._rt.values() if rt.device.is_actuator and rt.device.joint
        }
        self._encoders: list[_Runtime] = [rt for rt in self._rt.values() if rt.device.has_encoder]
        self._gyros: list[_Runtime] = [rt for rt in self._rt.values() if rt.device.kind is DeviceKind.GYRO]
        # rx dispatch: DBC frame id -> runtime; MIT reply id -> {motor id -> runtime}
        self._dbc_rx: dict[int, _Runtime] = {}
        self._mit_rx: dict[int, dict[int, _Runtime]] = {}
        self._tx_ids: set[int] = set()
        self._validate_and_index()

        self.enabled = False
        self.bus_health = BusHealth.ACTIVE
        self._active_since_ns: int | None = None
        self._monitor_start_ns: int | None = None
        self._reported: set[str] = set()
        self._gyro_new = False
        self._recover_attempts = 0
        self._next_recover_ns = 0
        self._last_diag_ns: int | None = None
        self._frames_at_diag = 0
        self.last_malformed: str = ""
        self.counters: dict[str, int] = dict.fromkeys(
            (
                "commands_received",
                "commands_accepted",
                "rejected_nonfinite",
                "rejected_unknown_name",
                "rejected_stale",
                "rejected_malformed",
                "rejected_inactive",
                "clamped",
                "suppressed_by_fault",
                "watchdog_trips",
                "zero_torque_frames",
                "frames_received",
                "unknown_frames",
                "malformed_frames",
                "ignored_frames",
                "error_frames",
                "bus_off_events",
                "error_passive_events",
                "warning_events",
                "tx_errors",
                "device_timeouts",
                "device_faults",
                "faults_cleared",
                "recover_attempts",
                "joint_samples",
                "gyro_samples",
                "counter_gaps",
            ),
            0,
        )
        try:
            self.gate = CommandGate(list(self._actuator_by_joint), self.command_timeout, clamp=self._clamp,
                                    allow_zero_stamp=allow_zero_stamp, counters=self.counters)
        except ConfigError as exc:
            raise DeviceConfigError(f"device table: {exc}") from None

    def _clamp(self, joint: str, effort: float) -> tuple[float, bool]:
        """The device's limits at its present position and velocity (the gate's clamp)."""
        rt = self._actuator_by_joint[joint]
        value, clamped = clamp_command(rt.device, effort, rt.position, rt.velocity)
        if clamped:
            rt.clamped += 1
        return value, clamped

    # --- setup -------------------------------------------------------------------------------

    def _validate_and_index(self) -> None:
        for rt in self._rt.values():
            device = rt.device
            if device.protocol == PROTOCOL_DBC:
                assert self.codec is not None
                for key, frame_id in device.can_ids.items():
                    want = CAN_ID_KEYS[key]
                    if not self.codec.knows(frame_id):
                        raise DeviceConfigError(
                            f"{self.table.source}: devices.{device.name}.can_ids.{key} = 0x{frame_id:03X} "
                            f"is not a message of the DBC"
                        )
                    got = self.codec.kind(frame_id)
                    if got != want:
                        raise DeviceConfigError(
                            f"{self.table.source}: devices.{device.name}.can_ids.{key} = 0x{frame_id:03X} is "
                            f"{self.codec.message(frame_id).name} ({got}), expected a {want} frame"
                        )
                    if key in ("feedback", "rate", "heartbeat"):
                        self._dbc_rx[frame_id] = rt
                    else:
                        self._tx_ids.add(frame_id)
                if device.is_actuator:
                    assert device.limits is not None
                    lo, hi = self.codec.signal_range(device.can_ids["command"], "Torque")
                    device_limit = device.limits.effort / device.gear_ratio
                    if device_limit > min(-lo, hi):
                        raise DeviceConfigError(
                            f"{self.table.source}: devices.{device.name}.limits.effort {device.limits.effort!r} N.m "
                            f"exceeds the DBC torque range {min(-lo, hi)!r} N.m at the device"
                        )
            else:  # MIT
                self._tx_ids.add(device.can_ids["command"])
                self._mit_rx.setdefault(device.can_ids["reply"], {})[device.can_ids["command"]] = rt

    # --- outgoing frames -----------------------------------------------------------------------

    def _torque_frame(self, rt: _Runtime, joint_effort: float, zero: bool) -> can.Message:
        device = rt.device
        torque = 0.0 if zero else device.device_torque(joint_effort)
        if device.protocol == PROTOCOL_MIT:
            assert device.mit_model is not None
            data = mit.pack_torque_command(torque, device.mit_model)
            msg = can.Message(arbitration_id=device.can_ids["command"], is_extended_id=False, data=data)
        else:
            assert self.codec is not None
            mode = TorqueMode.ZERO_TORQUE if zero else TorqueMode.TORQUE
            msg = self.codec.encode(device.can_ids["command"], TorqueCommand(torque, mode, rt.tx_counter))
            rt.tx_counter = (rt.tx_counter + 1) % 256
        if zero:
            rt.zero_frames_sent += 1
            self.counters["zero_torque_frames"] += 1
        else:
            rt.commands_sent += 1
        return msg

    def _control_frame(self, rt: _Runtime, command: ControlCommand) -> can.Message | None:
        device = rt.device
        if device.protocol != PROTOCOL_DBC or "control" not in device.can_ids:
            return None
        assert self.codec is not None
        return self.codec.encode(device.can_ids["control"], ControlFrame(command))

    def zero_torque_frames(self) -> list[can.Message]:
        """One zero-torque frame per actuator (DBC mode ZERO_TORQUE; MIT kp = kd = t = 0)."""
        with self._lock:
            return [self._torque_frame(rt, 0.0, zero=True) for rt in self._actuators()]

    def enable_frames(self, now_ns: int | None = None) -> list[can.Message]:
        """Frames that arm every actuator, in order: device-side timeout, enable, zero torque.

        DBC: TimeoutConfig(driver.device_command_timeout), Control ENABLE, zero torque.
        MIT: enter motor mode (FF..FC), zero torque. Starts the watchdog (zero torque until the
        first command) and the device-timeout grace period (from ``now_ns``, else the next tick).
        """
        with self._lock:
            frames: list[can.Message] = []
            for rt in self._actuators():
                device = rt.device
                if device.protocol == PROTOCOL_MIT:
                    frames.append(
                        can.Message(arbitration_id=device.can_ids["command"], is_extended_id=False, data=mit.ENTER_MOTOR_MODE)
                    )
                else:
                    assert self.codec is not None
                    frames.append(
                        self.codec.encode(
                            device.can_ids["timeout_config"], TimeoutConfig(self.table.driver.device_command_timeout)
                        )
                    )
                    control = self._control_frame(rt, ControlCommand.ENABLE)
                    assert control is not None
                    frames.append(control)
                frames.append(self._torque_frame(rt, 0.0, zero=True))
                self.gate.forget()
            self.enabled = True
            self._monitor_start_ns = now_ns
            return frames

    def disable_frames(self) -> list[can.Message]:
        """Frames that leave every actuator safe: zero torque, then DBC Control DISABLE / MIT exit (FF..FD)."""
        with self._lock:
            frames = self.zero_torque_frames()
            for rt in self._actuators():
                device = rt.device
                if device.protocol == PROTOCOL_MIT:
                    frames.append(
                        can.Message(arbitration_id=device.can_ids["command"], is_extended_id=False, data=mit.EXIT_MOTOR_MODE)
                    )
                else:
                    control = self._control_frame(rt, ControlCommand.DISABLE)
                    assert control is not None
                    frames.append(control)
            self.enabled = False
            return frames

    @property
    def last_rejection(self) -> str:
        """Why the newest rejected command was rejected."""
        return self.gate.last_rejection

    def command_frames(
        self,
        names: Sequence[str],
        efforts: Sequence[float],
        stamp_ns: int,
        now_ns: int,
    ) -> list[can.Message]:
        """Check, clamp and encode one effort command (joint names, N.m, stamp and now in ns).

        Returns the torque frames to send (zero-torque frames while faulted), or [] if the command
        was rejected (the reason is counted and kept in :attr:`last_rejection`).
        """
        with self._lock:
            accepted = self.gate.offer(names, efforts, stamp_ns, now_ns, enabled=self.enabled)
            if accepted is None:
                return []
            faulted = self._faulted()
            if faulted:
                self.counters["suppressed_by_fault"] += 1
            frames: list[can.Message] = []
            for name, value in accepted.items():
                rt = self._actuator_by_joint[name]
                if faulted:
                    rt.last_effort = 0.0
                    frames.append(self._torque_frame(rt, 0.0, zero=True))
                    continue
                rt.last_effort = value
                frames.append(self._torque_frame(rt, value, zero=False))
            return frames

    def tick(self, now_ns: int) -> list[can.Message]:
        """Once per control period: device timeouts, watchdog, fault zeroing.

        Returns a zero-torque frame for every actuator whose last accepted command is older than
        ``command_timeout`` (or that never had one), and for every actuator while a fault is present.
        """
        with self._lock:
            if self._monitor_start_ns is None:
                self._monitor_start_ns = now_ns
            self._check_timeouts(now_ns)
            if (
                self.bus_health is BusHealth.ACTIVE
                and self._active_since_ns is not None
                and now_ns - self._active_since_ns >= self.table.driver.recover_backoff_max * NS_PER_S
            ):
                self._recover_attempts = 0
            if not self.enabled:
                return []
            faulted = self._faulted()
            stale_joints = set(self.gate.tick(now_ns))
            frames: list[can.Message] = []
            for rt in self._actuators():
                stale = rt.device.joint in stale_joints
                if stale or faulted:
                    rt.last_effort = 0.0
                    frames.append(self._torque_frame(rt, 0.0, zero=True))
            return frames

    # --- incoming frames -----------------------------------------------------------------------

    def on_frame(self, msg: can.Message, now_ns: int) -> str | None:
        """Decode one received frame (receive time ``now_ns``).

        Returns what it was: ``"joint"`` (feedback), ``"gyro"``, ``"heartbeat"``, ``"error"``
        (an error frame), or None (dropped: unknown, malformed, or one of our own command ids).
        """
        with self._lock:
            self.counters["frames_received"] += 1
            if msg.is_error_frame:
                self._on_error_frame(msg, now_ns)
                return "error"
            frame_id = msg.arbitration_id
            if msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
                known = frame_id in self._dbc_rx or frame_id in self._mit_rx
                self.counters["malformed_frames" if known else "unknown_frames"] += 1
                if known:
                    self.last_malformed = f"id 0x{frame_id:X}: extended, remote or FD frame"
                return None
            if frame_id in self._dbc_rx:
                return self._on_dbc(self._dbc_rx[frame_id], msg, now_ns)
            if frame_id in self._mit_rx:
                return self._on_mit(self._mit_rx[frame_id], msg, now_ns)
            if frame_id in self._tx_ids:
                self.counters["ignored_frames"] += 1
                return None
            self.counters["unknown_frames"] += 1
            return None

    def _seen(self, rt: _Runtime, now_ns: int) -> None:
        rt.last_seen_ns = now_ns
        rt.frames += 1
        if self.bus_health is BusHealth.BUS_OFF:
            # A controller that receives data frames is not bus-off any more.
            self._set_health(BusHealth.ACTIVE, now_ns)

    def _malformed(self, rt: _Runtime | None, exc: Exception) -> None:
        self.counters["malformed_frames"] += 1
        if rt is not None:
            rt.malformed += 1
        self.last_malformed = str(exc)

    def _check_counter(self, rt: _Runtime, frame_id: int, counter: int) -> None:
        assert self.codec is not None
        modulus = self.codec.counter_modulus(frame_id)
        if modulus is None:
            return
        last = rt.last_counter.get(frame_id)
        if last is not None:
            missed = (counter - last - 1) % modulus
            if missed:
                rt.counter_gaps += missed
                self.counters["counter_gaps"] += missed
        rt.last_counter[frame_id] = counter

    def _latch(self, rt: _Runtime, reason: str, now_ns: int) -> None:
        if reason not in rt.latched:
            rt.latched[reason] = now_ns
            self.counters["device_timeouts" if reason == "timeout" else "device_faults"] += 1

    def _on_dbc(self, rt: _Runtime, msg: can.Message, now_ns: int) -> str | None:
        assert self.codec is not None
        try:
            frame = self.codec.decode(msg)
        except CanFrameError as exc:
            self._malformed(rt, exc)
            return None
        self._seen(rt, now_ns)
        device = rt.device
        if isinstance(frame, JointFeedback):
            self._check_counter(rt, msg.arbitration_id, frame.counter)
            rt.position = device.joint_position(frame.position)
            rt.velocity = device.joint_velocity(frame.velocity)
            rt.effort = device.joint_effort(frame.torque) if frame.torque is not None else None
            rt.feedback_ns = now_ns
            rt.enabled_reported = frame.enabled
            rt.timeout_active = frame.timeout_active
            rt.reports_fault = frame.fault
            if frame.fault:
                self._latch(rt, "device reports fault (feedback)", now_ns)
            self._reported.add(device.name)
            return "joint"
        if isinstance(frame, GyroRate):
            self._check_counter(rt, msg.arbitration_id, frame.counter)
            rt.rate = device.gyro_rate(frame.rate)
            rt.saturated = frame.saturated or abs(frame.rate) >= device.rate_range
            if rt.saturated:
                rt.saturated_count += 1
            rt.feedback_ns = now_ns
            rt.reports_fault = frame.fault
            if frame.fault:
                self._latch(rt, "device reports fault (gyro)", now_ns)
            self._gyro_new = True
            return "gyro"
        if isinstance(frame, Heartbeat):
            rt.state = frame.state
            rt.errors = frame.errors
            rt.temperature = frame.temperature
            if frame.state is DeviceState.FAULT:
                self._latch(rt, "device state FAULT", now_ns)
            for flag in sorted(frame.errors - {"command_timeout"}):
                self._latch(rt, f"device error {flag}", now_ns)
            return "heartbeat"
        self.counters["ignored_frames"] += 1  # a host-side kind on a receive id cannot happen
        return None

    def _on_mit(self, by_motor: dict[int, _Runtime], msg: can.Message, now_ns: int) -> str | None:
        data = bytes(msg.data)
        if not data:
            self._malformed(None, CanFrameError(f"MIT reply id=0x{msg.arbitration_id:03X} with no data"))
            return None
        rt = by_motor.get(data[0])
        if rt is None:
            self.counters["unknown_frames"] += 1
            return None
        device = rt.device
        assert device.mit_model is not None
        try:
            reply = mit.unpack_reply(data, device.mit_model)
        except CanFrameError as exc:
            self._malformed(rt, CanFrameError(f"id=0x{msg.arbitration_id:03X}: {exc}"))
            return None
        self._seen(rt, now_ns)
        rt.position = device.joint_position(reply.position)
        rt.velocity = device.joint_velocity(reply.velocity)
        rt.effort = device.joint_effort(reply.torque)
        rt.feedback_ns = now_ns
        if reply.temperature is not None:
            rt.temperature = float(reply.temperature)
        rt.mit_error = reply.error
        rt.reports_fault = bool(reply.error)
        if reply.error:
            name = mit.ERROR_CODES.get(reply.error, "unknown")
            self._latch(rt, f"MIT error code {reply.error} ({name})", now_ns)
        self._reported.add(device.name)
        return "joint"

    def _set_health(self, health: BusHealth, now_ns: int) -> None:
        if health is self.bus_health:
            return
        if health is BusHealth.BUS_OFF:
            self.counters["bus_off_events"] += 1
        elif health is BusHealth.PASSIVE:
            self.counters["error_passive_events"] += 1
        elif health is BusHealth.WARNING:
            self.counters["warning_events"] += 1
        self.bus_health = health
        self._active_since_ns = now_ns if health is BusHealth.ACTIVE else None

    def _on_error_frame(self, msg: can.Message, now_ns: int) -> None:
        self.counters["error_frames"] += 1
        err_class = msg.arbitration_id
        data = bytes(msg.data)
        ctrl = data[1] if len(data) > 1 else 0
        if err_class & CAN_ERR_BUSOFF:
            self._set_health(BusHealth.BUS_OFF, now_ns)
        elif err_class & CAN_ERR_RESTARTED:
            self._set_health(BusHealth.ACTIVE, now_ns)
        elif err_class & CAN_ERR_CRTL:
            if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
                self._set_health(BusHealth.PASSIVE, now_ns)
            elif ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
                if self.bus_health is not BusHealth.BUS_OFF:
                    self._set_health(BusHealth.WARNING, now_ns)
            elif ctrl & CAN_ERR_CRTL_ACTIVE:
                self._set_health(BusHealth.ACTIVE, now_ns)

    def set_bus_state(self, state: can.BusState | BusHealth | str, now_ns: int) -> None:
        """State callback: python-can ``BusState`` (ERROR = bus-off), a :class:`BusHealth`, or its value."""
        with self._lock:
            if isinstance(state, can.BusState):
                health = {
                    can.BusState.ACTIVE: BusHealth.ACTIVE,
                    can.BusState.PASSIVE: BusHealth.PASSIVE,
                    can.BusState.ERROR: BusHealth.BUS_OFF,
                }[state]
            else:
                health = BusHealth(state)
            self._set_health(health, now_ns)

    def on_send_error(self, exc: BaseException, now_ns: int) -> None:
        """Count a failed ``bus.send`` (e.g. ``can.CanOperationError`` on a bus-off controller)."""
        with self._lock:
            self.counters["tx_errors"] += 1

    # --- samples -------------------------------------------------------------------------------

    def complete_sample(self) -> JointSample | None:
        """The joint sample once every encoder joint has reported since the last sample, else None.

        Joints in table order; effort NaN for joints whose device has no torque sensor.
        """
        with self._lock:
            if not self._encoders or any(rt.device.name not in self._reported for rt in self._encoders):
                return None
            self._reported.clear()
            self.counters["joint_samples"] += 1
            return JointSample(
                names=tuple(str(rt.device.joint) for rt in self._encoders),
                position=tuple(_f(rt.position) for rt in self._encoders),
                velocity=tuple(_f(rt.velocity) for rt in self._encoders),
                effort=tuple(_f(rt.effort) for rt in self._encoders),
                stamp_ns=max(int(rt.feedback_ns or 0) for rt in self._encoders),
            )

    def gyro_sample(self) -> GyroSample | None:
        """The newest gyro sample not returned yet, else None."""
        with self._lock:
            if not self._gyro_new or not self._gyros:
                return None
            self._gyro_new = False
            rt = self._gyros[0]
            self.counters["gyro_samples"] += 1
            return GyroSample(
                link=str(rt.device.link),
                rate=_f(rt.rate),
                saturated=rt.saturated,
                stamp_ns=int(rt.feedback_ns or 0),
                covariance=rt.device.angular_velocity_covariance,
            )

    # --- faults and recovery -------------------------------------------------------------------

    def _actuators(self) -> list[_Runtime]:
        return [rt for rt in self._rt.values() if rt.device.is_actuator]

    def _timed_out(self, rt: _Runtime, now_ns: int) -> bool:
        refs = [t for t in (rt.last_seen_ns, self._monitor_start_ns) if t is not None]
        return bool(refs) and now_ns - max(refs) > self._device_timeout_ns

    def _check_timeouts(self, now_ns: int) -> None:
        if not self.enabled:
            return
        for rt in self._rt.values():
            if self._timed_out(rt, now_ns):
                self._latch(rt, "timeout", now_ns)

    def _faulted(self) -> bool:
        return self.bus_health is BusHealth.BUS_OFF or any(rt.latched for rt in self._rt.values())

    @property
    def faulted(self) -> bool:
        """True while any fault holds the actuators at zero torque."""
        with self._lock:
            return self._faulted()

    def fault_reasons(self) -> list[str]:
        """Every present fault, ``"<device>: <reason>"`` (and ``"bus: bus_off"``)."""
        with self._lock:
            reasons = [f"{rt.device.name}: {r}" for rt in self._rt.values() for r in rt.latched]
            if self.bus_health is BusHealth.BUS_OFF:
                reasons.insert(0, "bus: bus_off")
            return reasons

    def watchdog_active(self, now_ns: int) -> bool:
        """True if any enabled actuator has had no fresh command for ``command_timeout``."""
        with self._lock:
            return self.enabled and self.gate.watchdog_active(now_ns)

    def clear_faults(self, now_ns: int | None = None) -> list[can.Message]:
        """Clear every latched fault; returns the CLEAR_FAULTS frames for the DBC devices.

        A device that is still silent or still reports a fault latches again (after a fresh
        ``device_timeout`` grace from ``now_ns``, else from the next tick). A bus-off bus stays a
        fault until the bus is active again (:meth:`recover`).
        """
        with self._lock:
            for rt in self._rt.values():
                rt.latched.clear()
            self._monitor_start_ns = now_ns
            self.counters["faults_cleared"] += 1
            frames = [self._control_frame(rt, ControlCommand.CLEAR_FAULTS) for rt in self._rt.values()]
            return [f for f in frames if f is not None]

    def _backoff_ns(self, attempts: int) -> int:
        settings = self.table.driver
        delay = min(settings.recover_backoff_max, settings.recover_backoff_initial * 2.0 ** max(attempts - 1, 0))
        return round(delay * NS_PER_S)

    def recovery_due(self, now_ns: int) -> bool:
        """True if ``auto_recover`` is set, the bus is off and the backoff delay has passed."""
        with self._lock:
            return self.auto_recover and self.bus_health is BusHealth.BUS_OFF and now_ns >= self._next_recover_ns

    def recover(self, now_ns: int, manual: bool = True) -> Recovery:
        """Decide a recovery attempt: ``reset_bus`` tells the node to restart/reopen the bus.

        Manual calls (``~/recover``) are never delayed; automatic ones respect the exponential
        backoff (``recover_backoff_initial`` doubling up to ``recover_backoff_max``), which resets
        after the bus has stayed active for ``recover_backoff_max``. Latched device faults are not
        cleared here: that is :meth:`clear_faults`.
        """
        with self._lock:
            if self.bus_health is BusHealth.ACTIVE:
                return Recovery(False, "bus is active; nothing to recover")
            if self.bus_health is not BusHealth.BUS_OFF:
                return Recovery(False, f"bus is {self.bus_health.value}; it recovers by itself as error counters fall")
            if not manual and now_ns < self._next_recover_ns:
                wait = (self._next_recover_ns - now_ns) / NS_PER_S
                return Recovery(False, f"bus-off; next automatic attempt in {wait:.3f} s")
            self._recover_attempts += 1
            self.counters["recover_attempts"] += 1
            self._next_recover_ns = now_ns + self._backoff_ns(self._recover_attempts)
            return Recovery(True, f"bus-off; recovery attempt {self._recover_attempts}")

    # --- budget and diagnostics ----------------------------------------------------------------

    def bus_budget(self, control_rate: float | None = None, bitrate: int | None = None) -> BusBudget:
        """Worst-case load of one control cycle's frames plus the periodic heartbeats.

        Per cycle: each actuator's torque command and reply, each encoder's feedback, each gyro's
        rate frame; heartbeats at their DBC cycle time. ``control_rate`` Hz and ``bitrate`` bit/s
        default to the table's.
        """
        rate = float(self.table.driver.control_rate if control_rate is None else control_rate)
        bits = int(self.table.bus.bitrate if bitrate is None else bitrate)
        frames: list[FrameRate] = []
        for rt in self._rt.values():
            device = rt.device
            if device.protocol == PROTOCOL_MIT:
                frames.append(FrameRate(f"{device.name} command", mit.COMMAND_DLC, rate))
                frames.append(FrameRate(f"{device.name} reply", MIT_REPLY_DLC_BUDGET, rate))
                continue
            assert self.codec is not None
            for key in ("command", "feedback", "rate"):
                if key in device.can_ids:
                    message = self.codec.message(device.can_ids[key])
                    frames.append(FrameRate(message.name, message.length, rate))
            if "heartbeat" in device.can_ids:
                message = self.codec.message(device.can_ids["heartbeat"])
                period_ms = message.cycle_time or 100
                frames.append(FrameRate(message.name, message.length, 1000.0 / period_ms))
        return bus_load(frames, bits)

    def diagnostics(self, now_ns: int) -> list[dict[str, Any]]:
        """Plain-dict diagnostics: one per device, one for the bus, one for the command path.

        Each dict has ``name``, ``hardware_id``, ``level`` (diagnostic_msgs levels: 0 OK, 1 WARN,
        2 ERROR, 3 STALE), ``message`` and ``values`` (str -> str), ready for a DiagnosticStatus.
        Frame rates are averaged since the previous call.
        """
        with self._lock:
            dt = None if self._last_diag_ns is None else (now_ns - self._last_diag_ns) / NS_PER_S
            out: list[dict[str, Any]] = []
            for rt in self._rt.values():
                out.append(self._device_status(rt, now_ns, dt))
                rt.frames_at_diag = rt.frames
                rt.gaps_at_diag = rt.counter_gaps
            total = self.counters["frames_received"]
            rx_rate = (total - self._frames_at_diag) / dt if dt else 0.0
            self._frames_at_diag = total
            self._last_diag_ns = now_ns
            budget = self.bus_budget()
            health = self.bus_health
            level = {BusHealth.ACTIVE: OK, BusHealth.WARNING: WARN, BusHealth.PASSIVE: WARN}.get(health, ERROR)
            if level == OK and budget.warning:
                level = WARN
            bus = self.table.bus
            out.append(
                {
                    "name": "fivebar_driver: CAN bus",
                    "hardware_id": f"{bus.interface}:{bus.channel}",
                    "level": level,
                    "message": f"bus {health.value}, load {100 * budget.load:.1f}%",
                    "values": _strs(
                        {
                            "bus_state": health.value,
                            "bitrate": bus.bitrate,
                            "load_fraction": f"{budget.load:.4f}",
                            "budget_frames_per_second": f"{budget.frames_per_second:.0f}",
                            "rx_frames_per_second": f"{rx_rate:.1f}",
                            **{k: self.counters[k] for k in (
                                "frames_received", "unknown_frames", "malformed_frames", "ignored_frames",
                                "error_frames", "bus_off_events", "error_passive_events", "warning_events",
                                "tx_errors", "counter_gaps", "recover_attempts",
                            )},
                            "auto_recover": self.auto_recover,
                            "last_malformed": self.last_malformed,
                        }
                    ),
                }
            )
            faulted = self._faulted()
            # the command path's status is the gate's (the mock driver reports the same one)
            level, message, gate_values = self.gate.status(
                now_ns, self.enabled, "; ".join(self.fault_reasons()) if faulted else "")
            out.append(
                {
                    "name": "fivebar_driver: commands",
                    "hardware_id": f"{bus.interface}:{bus.channel}",
                    "level": level,
                    "message": message,
                    "values": _strs(
                        {
                            **gate_values,
                            "faulted": faulted,
                            "device_timeout_s": self.device_timeout,
                            **{k: self.counters[k] for k in (
                                "suppressed_by_fault", "zero_torque_frames", "device_timeouts", "device_faults",
                                "faults_cleared", "joint_samples", "gyro_samples",
                            )},
                        }
                    ),
                }
            )
            return out

    def _device_status(self, rt: _Runtime, now_ns: int, dt: float | None) -> dict[str, Any]:
        device = rt.device
        age = None if rt.last_seen_ns is None else (now_ns - rt.last_seen_ns) / NS_PER_S
        rate = (rt.frames - rt.frames_at_diag) / dt if dt else 0.0
        timed_out = self._timed_out(rt, now_ns)
        new_gaps = rt.counter_gaps - rt.gaps_at_diag
        if rt.latched:
            level, message = ERROR, "fault: " + "; ".join(rt.latched)
        elif rt.last_seen_ns is None:
            level, message = STALE, "never heard"
        elif timed_out:
            level, message = STALE, f"silent for {age:.3f} s"
        elif new_gaps:
            level, message = WARN, f"{new_gaps} frames dropped since the last report"
        elif rt.saturated:
            level, message = WARN, "rate saturated"
        elif device.is_actuator and self.enabled and rt.enabled_reported is False:
            level, message = WARN, "device reports its output stage disabled"
        elif "command_timeout" in rt.errors or rt.timeout_active:
            level, message = WARN, "device-side command timeout active"
        else:
            level, message = OK, "ok"
        values: dict[str, Any] = {
            "kind": device.kind.value,
            "protocol": device.protocol,
            "joint": device.joint or "",
            "link": device.link or "",
            "can_ids": ", ".join(f"{k}=0x{v:03X}" for k, v in device.can_ids.items()),
            "frames": rt.frames,
            "frame_rate_hz": f"{rate:.1f}",
            "last_seen_age_s": "never" if age is None else f"{age:.4f}",
            "malformed": rt.malformed,
            "counter_gaps": rt.counter_gaps,
            "faults": "; ".join(rt.latched) or "none",
        }
        if rt.state is not None:
            values["device_state"] = rt.state.name
        if rt.errors:
            values["device_errors"] = ", ".join(sorted(rt.errors))
        if rt.temperature is not None:
            values["temperature_degC"] = f"{rt.temperature:.0f}"
        if rt.mit_error is not None:
            values["mit_error_code"] = rt.mit_error
        if device.has_encoder:
            values.update(position=_fmt(rt.position), velocity=_fmt(rt.velocity), effort=_fmt(rt.effort))
        if device.is_actuator:
            values.update(
                commands_sent=rt.commands_sent,
                zero_torque_frames=rt.zero_frames_sent,
                clamped=rt.clamped,
                last_effort=f"{rt.last_effort:.4f}",
                watchdog_zeroing=rt.device.joint is None or self.gate.is_stale(rt.device.joint, now_ns),
            )
        if device.kind is DeviceKind.GYRO:
            values.update(rate=_fmt(rt.rate), saturated=rt.saturated, saturated_count=rt.saturated_count)
        return {
            "name": f"fivebar_driver: {device.name}",
            "hardware_id": f"{self.table.bus.channel}:{device.protocol}:0x{min(device.can_ids.values()):03X}",
            "level": level,
            "message": message,
            "values": _strs(values),
        }


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def _f(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.5f}"


def _strs(values: dict[str, Any]) -> dict[str, str]:
    return {k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in values.items()}
