"""The driver's pure logic: commands in, frames out, frames in, samples and diagnostics out.

:class:`DriverCore` owns the device table and never touches a bus or ROS: the driver node
(``fivebar_ros.nodes.driver``) sends the :class:`can.Message` objects it returns, feeds it every
received frame with :meth:`DriverCore.on_frame`, calls :meth:`DriverCore.tick` once per control
period and publishes what :meth:`DriverCore.complete_sample`, :meth:`DriverCore.gyro_sample` and
:meth:`DriverCore.diagnostics` return. All times are integers in nanoseconds of one clock chosen by
the caller (the node's clock; tests use synthetic clocks).

It composes one part per job, and holds the policy that joins them:

- :mod:`fivebar_ros.can.protocol`: the protocol adapters (DBC, MIT): id checks and routing,
  encoding, decoding into protocol-neutral readings, each device's bus budget;
- :mod:`fivebar_ros.can.device_state`: each device's newest readings (joint side) and frame counts;
- :mod:`fivebar_ros.can.integrity`: the receive check (counter sequence, physics, confirmation) that
  decides whether a well-formed frame is the device's own reading;
- :class:`fivebar_ros.command_gate.CommandGate`: command checks, clamps and the watchdog (the same
  implementation as the simulated robot's);
- :mod:`fivebar_ros.can.fault_monitor`: bus health, device fault latches and timeouts, recovery;
- :mod:`fivebar_ros.can.driver_diagnostics`: the diagnostic statuses.

Safety behaviour, in one place:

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
- Receive check: a well-formed frame on a receive id whose counter is repeated or out of sequence,
  or whose values are outside the device's physics, is dropped and counted (``repeated_frames``,
  ``sequence_errors``, ``implausible_frames``); it reaches no sample and does not count as heard, so
  a device whose frames keep failing times out. ``driver.integrity.fault_frames`` rejections within
  ``fault_window`` latch a fault naming the device, the id and the reason, and no value of that
  device is used until :meth:`DriverCore.clear_faults`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import can

from fivebar_ros.can.bus_budget import BusBudget, FrameRate, bus_load
from fivebar_ros.can.dbc_codec import DbcCodec
from fivebar_ros.can.device_state import DeviceRuntime
from fivebar_ros.can.devices import PROTOCOL_DBC, Device, DeviceKind, DeviceTable, clamp_command
from fivebar_ros.can.driver_diagnostics import LEVEL_NAMES, STALE, DriverDiagnostics  # noqa: F401  (re-exported)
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
from fivebar_ros.can.fault_monitor import BusHealth, FaultMonitor, Recovery
from fivebar_ros.can.integrity import COUNTER_OF, IntegrityMonitor, Observation
from fivebar_ros.can.integrity import OK as OK_FRAME
from fivebar_ros.can.protocol import (  # noqa: F401  (MIT_REPLY_DLC_BUDGET re-exported)
    MIT_REPLY_DLC_BUDGET,
    DbcAdapter,
    FeedbackReading,
    ProtocolAdapter,
    RateReading,
    Reading,
    StatusReading,
    protocol_adapters,
)
from fivebar_ros.command_gate import ERROR, OK, WARN, CommandGate  # noqa: F401  (levels re-exported)
from fivebar_ros.errors import CanFrameError, ConfigError, DeviceConfigError

NS_PER_S = 1_000_000_000

#: every counter of the driver (the gate's and the fault monitor's included), in diagnostics order
COUNTERS = (
    "commands_received", "commands_accepted", "rejected_nonfinite", "rejected_unknown_name", "rejected_stale",
    "rejected_malformed", "rejected_inactive", "clamped", "suppressed_by_fault", "watchdog_trips",
    "zero_torque_frames", "frames_received", "unknown_frames", "malformed_frames", "ignored_frames",
    "error_frames", "bus_off_events", "error_passive_events", "warning_events", "tx_errors", "device_timeouts",
    "device_faults", "faults_cleared", "recover_attempts", "joint_samples", "gyro_samples", "counter_gaps",
    *COUNTER_OF.values(),
)

__all__ = ["COUNTERS", "ERROR", "LEVEL_NAMES", "OK", "STALE", "WARN", "BusHealth", "DriverCore", "GyroSample",
           "JointSample", "Recovery"]


# The samples are made 500 times a second each: slotted plain dataclasses (a frozen one costs about
# four times as much to construct); treat them as immutable.


@dataclass(slots=True)
class JointSample:
    """One complete joint sample: joint-side rad, rad/s, N.m (NaN: no torque sensor).

    ``stamp_ns`` is the receive time of the newest frame in the sample.
    """

    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]
    stamp_ns: int


@dataclass(slots=True)
class GyroSample:
    """One gyro sample: rate about ``link`` z in rad/s, receive time, covariance (row-major 3x3)."""

    link: str
    rate: float
    saturated: bool
    stamp_ns: int
    covariance: tuple[float, ...]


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
        self._lock = threading.RLock()
        self._adapters = protocol_adapters(table, codec)
        dbc = self._adapters.get(PROTOCOL_DBC)
        self.codec = dbc.codec if isinstance(dbc, DbcAdapter) else codec
        # rx dispatch: frame id -> the adapter of the protocol that receives it
        self._rx: dict[int, ProtocolAdapter] = {}
        self._tx_ids: set[int] = set()
        for device in table.devices.values():
            adapter = self._adapters[device.protocol]
            tx, rx = adapter.register(device)
            self._tx_ids |= tx
            self._rx.update(dict.fromkeys(rx, adapter))

        self._rt: dict[str, DeviceRuntime] = {name: DeviceRuntime(device) for name, device in table.devices.items()}
        self._actuators = [rt for rt in self._rt.values() if rt.device.is_actuator]
        self._actuator_by_joint = {rt.device.joint: rt for rt in self._actuators if rt.device.joint}
        self._encoders = [rt for rt in self._rt.values() if rt.device.has_encoder]
        self._encoder_names = frozenset(rt.device.name for rt in self._encoders)
        self._encoder_joints = tuple(str(rt.device.joint) for rt in self._encoders)
        self._gyros = [rt for rt in self._rt.values() if rt.device.kind is DeviceKind.GYRO]

        self.enabled = False
        self._reported: set[str] = set()
        self._gyro_new = False
        self.last_malformed: str = ""
        self.counters: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.monitor = FaultMonitor(self._rt, settings, self.device_timeout, self.auto_recover, self.counters)
        self.integrity = IntegrityMonitor(dict(table.devices), settings.integrity, self.counters)
        try:
            self.gate = CommandGate(list(self._actuator_by_joint), self.command_timeout, clamp=self._clamp,
                                    allow_zero_stamp=allow_zero_stamp, counters=self.counters)
        except ConfigError as exc:
            raise DeviceConfigError(f"device table: {exc}") from None
        self._diagnostics = DriverDiagnostics(table)

    def _clamp(self, joint: str, effort: float) -> tuple[float, bool]:
        """The device's limits at its present position and velocity (the gate's clamp)."""
        rt = self._actuator_by_joint[joint]
        value, clamped = clamp_command(rt.device, effort, rt.position, rt.velocity)
        if clamped:
            rt.clamped += 1
        return value, clamped

    # --- outgoing frames -----------------------------------------------------------------------

    def _adapter(self, device: Device) -> ProtocolAdapter:
        return self._adapters[device.protocol]

    def _torque_frame(self, rt: DeviceRuntime, joint_effort: float, zero: bool) -> can.Message:
        device = rt.device
        msg = self._adapter(device).torque(device, 0.0 if zero else device.device_torque(joint_effort), zero)
        if zero:
            rt.zero_frames_sent += 1
            self.counters["zero_torque_frames"] += 1
        else:
            rt.commands_sent += 1
        return msg

    def zero_torque_frames(self) -> list[can.Message]:
        """One zero-torque frame per actuator (DBC mode ZERO_TORQUE; MIT kp = kd = t = 0)."""
        with self._lock:
            return [self._torque_frame(rt, 0.0, zero=True) for rt in self._actuators]

    def enable_frames(self, now_ns: int | None = None) -> list[can.Message]:
        """Frames that arm every actuator, in order: device-side timeout, enable, zero torque.

        DBC: TimeoutConfig(driver.device_command_timeout), Control ENABLE, zero torque.
        MIT: enter motor mode (FF..FC), zero torque. Starts the watchdog (zero torque until the
        first command) and the device-timeout grace period (from ``now_ns``, else the next tick).
        """
        with self._lock:
            frames: list[can.Message] = []
            for rt in self._actuators:
                frames += self._adapter(rt.device).enable(rt.device, self.table.driver.device_command_timeout)
                frames.append(self._torque_frame(rt, 0.0, zero=True))
            self.gate.forget()
            self.enabled = True
            self.monitor.restart(now_ns)
            return frames

    def disable_frames(self) -> list[can.Message]:
        """Frames that leave every actuator safe: zero torque, then DBC Control DISABLE / MIT exit (FF..FD)."""
        with self._lock:
            frames = self.zero_torque_frames()
            for rt in self._actuators:
                frames += self._adapter(rt.device).disable(rt.device)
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
            faulted = self.monitor.faulted
            if faulted:
                self.counters["suppressed_by_fault"] += 1
            frames: list[can.Message] = []
            for name, value in accepted.items():
                rt = self._actuator_by_joint[name]
                rt.last_effort = 0.0 if faulted else value
                frames.append(self._torque_frame(rt, rt.last_effort, zero=faulted))
            return frames

    def sent_efforts(self) -> dict[str, float]:
        """The effort of the newest torque frame per actuated joint (N m; 0 while faulted or zeroed)."""
        with self._lock:
            return {joint: rt.last_effort for joint, rt in self._actuator_by_joint.items()}

    def tick(self, now_ns: int) -> list[can.Message]:
        """Once per control period: device timeouts, watchdog, fault zeroing.

        Returns a zero-torque frame for every actuator whose last accepted command is older than
        ``command_timeout`` (or that never had one), and for every actuator while a fault is present.
        """
        with self._lock:
            monitor = self.monitor
            if monitor.start_ns is None:
                monitor.restart(now_ns)
            if self.enabled:
                monitor.check_timeouts(((name, rt.last_seen_ns) for name, rt in self._rt.items()), now_ns)
            monitor.tick(now_ns)
            if not self.enabled:
                return []
            faulted = monitor.faulted
            stale_joints = set(self.gate.tick(now_ns))
            frames: list[can.Message] = []
            for rt in self._actuators:
                if faulted or rt.device.joint in stale_joints:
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
                self.monitor.on_error_frame(msg, now_ns)
                return "error"
            frame_id = msg.arbitration_id
            adapter = self._rx.get(frame_id)
            if msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
                self.counters["unknown_frames" if adapter is None else "malformed_frames"] += 1
                if adapter is not None:
                    self.last_malformed = f"id 0x{frame_id:X}: extended, remote or FD frame"
                return None
            if adapter is None:
                self.counters["ignored_frames" if frame_id in self._tx_ids else "unknown_frames"] += 1
                return None
            return self._receive(adapter, msg, now_ns)

    def _receive(self, adapter: ProtocolAdapter, msg: can.Message, now_ns: int) -> str | None:
        """Route, decode and apply one data frame on a receive id."""
        rt = None
        try:
            name = adapter.route(msg)
            if name is None:
                self.counters["unknown_frames"] += 1  # e.g. an MIT reply of a motor not in the table
                return None
            rt = self._rt[name]
            reading = adapter.decode(rt.device, msg)
        except CanFrameError as exc:
            self._malformed(rt, exc)
            return None
        rt.frames += 1
        self.monitor.on_data_frame(now_ns)  # a controller that receives data frames is not bus-off
        if reading is None:
            self.counters["ignored_frames"] += 1  # a host-side kind on a receive id cannot happen
            return None
        if not self._passes(rt, msg.arbitration_id, reading, now_ns):
            return None
        if not isinstance(reading, StatusReading):
            rt.seen(now_ns)  # a heartbeat alone does not keep a device's readings fresh
        if reading.counter is not None:
            self.counters["counter_gaps"] += rt.check_counter(reading.counter)
        kind = rt.apply(reading, now_ns)
        for reason in reading.faults:
            self.monitor.latch(rt.device.name, reason, now_ns)
        if kind == "joint":
            self._reported.add(rt.device.name)
        elif kind == "gyro":
            self._gyro_new = True
        return kind

    def _passes(self, rt: DeviceRuntime, frame_id: int, reading: Reading, now_ns: int) -> bool:
        """The receive check (:mod:`fivebar_ros.can.integrity`) on joint-side values; a rejection
        that trips the device latches its fault."""
        device = rt.device
        counter = reading.counter
        value, modulus = (None, 0) if counter is None else (counter.value, counter.modulus)
        if isinstance(reading, FeedbackReading):
            obs = Observation(device.joint_position(reading.position), device.joint_velocity(reading.velocity),
                              None if reading.torque is None else device.joint_effort(reading.torque),
                              value, modulus, now_ns)
        elif isinstance(reading, RateReading):
            obs = Observation(None, device.gyro_rate(reading.rate), None, value, modulus, now_ns)
        else:  # a heartbeat: its counter only
            obs = Observation(None, 0.0, None, value, modulus, now_ns)
        verdict = self.integrity.check(device.name, frame_id, obs)
        if verdict == OK_FRAME:
            return True
        rt.rejected += 1
        trip = self.integrity.tripped[device.name]
        if trip:
            self.monitor.latch(device.name, trip, now_ns)
        return False

    def _malformed(self, rt: DeviceRuntime | None, exc: Exception) -> None:
        self.counters["malformed_frames"] += 1
        if rt is not None:
            rt.malformed += 1
        self.last_malformed = str(exc)

    def set_bus_state(self, state: can.BusState | BusHealth | str, now_ns: int) -> None:
        """State callback: python-can ``BusState`` (ERROR = bus-off), a :class:`BusHealth`, or its value."""
        with self._lock:
            self.monitor.set_state(state, now_ns)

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
            if not self._encoders or not self._encoder_names <= self._reported:
                return None
            self._reported.clear()
            self.counters["joint_samples"] += 1
            encoders = self._encoders
            return JointSample(
                self._encoder_joints,
                tuple([_f(rt.position) for rt in encoders]),
                tuple([_f(rt.velocity) for rt in encoders]),
                tuple([_f(rt.effort) for rt in encoders]),
                max([int(rt.feedback_ns or 0) for rt in encoders]),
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

    # --- faults and recovery (the fault monitor's, under the core's lock) -----------------------

    @property
    def bus_health(self) -> BusHealth:
        """The controller state (error frames, the state callback, received data frames)."""
        return self.monitor.health

    @property
    def faulted(self) -> bool:
        """True while any fault holds the actuators at zero torque."""
        with self._lock:
            return self.monitor.faulted

    def fault_reasons(self) -> list[str]:
        """Every present fault, ``"<device>: <reason>"`` (and ``"bus: bus_off"``)."""
        with self._lock:
            return self.monitor.reasons()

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
            self.monitor.clear(now_ns)
            self.integrity.clear()
            frames = [self._adapter(rt.device).clear_faults(rt.device) for rt in self._rt.values()]
            return [f for f in frames if f is not None]

    def recovery_due(self, now_ns: int) -> bool:
        """True if ``auto_recover`` is set, the bus is off and the backoff delay has passed."""
        with self._lock:
            return self.monitor.recovery_due(now_ns)

    def recover(self, now_ns: int, manual: bool = True) -> Recovery:
        """Decide a recovery attempt: ``reset_bus`` tells the node to restart/reopen the bus.

        Manual calls (``~/recover``) are never delayed; automatic ones respect the exponential
        backoff (``recover_backoff_initial`` doubling up to ``recover_backoff_max``), which resets
        after the bus has stayed active for ``recover_backoff_max``. Latched device faults are not
        cleared here: that is :meth:`clear_faults`.
        """
        with self._lock:
            return self.monitor.recover(now_ns, manual)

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
        for device in self.table.devices.values():
            frames += self._adapter(device).budget(device, rate)
        return bus_load(frames, bits)

    def diagnostics(self, now_ns: int) -> list[dict[str, Any]]:
        """Plain-dict diagnostics: one per device, one for the bus, one for the command path.

        Each dict has ``name``, ``hardware_id``, ``level`` (diagnostic_msgs levels: 0 OK, 1 WARN,
        2 ERROR, 3 STALE), ``message`` and ``values`` (str -> str), ready for a DiagnosticStatus.
        Frame rates are averaged since the previous call.
        """
        with self._lock:
            return self._diagnostics.statuses(now_ns, self._rt, self.monitor, self.gate, self.counters,
                                              enabled=self.enabled, budget=self.bus_budget(),
                                              last_malformed=self.last_malformed,
                                              rejected=self.integrity.rejected)


def _f(value: float | None) -> float:
    return math.nan if value is None else float(value)
