"""The robot on the CAN side (issue 5): actuator, encoder and gyro firmware, driven by the plant.

:class:`RobotEmulator` answers the driver's frames the way the devices' firmware would and streams
what their sensors measure on the simulated robot (:class:`fivebar_ros.sim.plant.RollingPlant`), over a
python-can bus (the ``virtual`` interface in tests: buses on one channel name inside one process).
It never imports rclpy. Every device of the device table is emulated with its own protocol, so the
default table gives the all-DBC robot and a table with MIT actuators (``protocol: mit``) the
T-Motor/CubeMars variant; the encoders and the gyro are DBC devices in both.

Firmware behaviour
------------------

DBC actuators (config/fivebar.dbc):
  - ``Control`` ENABLE arms the output stage (refused while a fault is latched), DISABLE removes
    it, CLEAR_FAULTS clears the latched faults (the stage stays disabled); NOP does nothing.
  - ``TimeoutConfig`` sets the device-side command watchdog (0 disables it; 0 at power-up).
  - ``TorqueCommand`` mode TORQUE sets the torque, clamped to the firmware limit
    (``firmware_torque_limit``); mode ZERO_TORQUE sets 0 with the stage armed. Each command is
    answered by one ``Feedback`` frame (position, velocity, measured torque = applied torque,
    Enabled, Fault, TimeoutActive, a 4-bit counter).
  - applied torque is 0 while disabled or faulted, and while the device-side watchdog holds
    (no TorqueCommand for ``Timeout`` s since the last one or since ENABLE): TimeoutActive = 1
    and the heartbeat's Err_CommandTimeout flag are set until the next command.
MIT actuators (fivebar_ros/can/mit.py):
  - ``FF..FC`` enters motor mode, ``FF..FD`` exits it, ``FF..FE`` sets the present position as
    zero; a command frame sets p, v, kp, kd and the feed-forward torque, the firmware applies
    ``kp (p_des - p) + kd (v_des - v) + t_ff`` clamped to the model's torque range, and only in
    motor mode. Every frame (command or special) is answered by one reply (6 bytes, or 8 with
    temperature and error code, ``mit_reply_dlc``). No device-side timeout unless ``mit_timeout``
    (s) is given (some firmware has one; it cannot be set over CAN).
Encoders and the gyro stream ``Feedback`` / ``Rate`` frames every period (``rate_hz``, default
the table's control rate). Every DBC device sends its ``Heartbeat`` at the DBC cycle time (100 ms)
with its state (actuators ENABLED/DISABLED/FAULT, sensors ENABLED) and error flags.

Fault injection
---------------

- :meth:`RobotEmulator.set_drop_probability`: each frame a device sends is lost with probability
  p (its counter still advances, so the driver sees the gap).
- :meth:`RobotEmulator.silence`: the device is cut off (sends nothing, hears nothing; an actuator
  keeps its last torque until its device-side watchdog, if any, zeroes it).
- :meth:`RobotEmulator.inject_garbage` (and ``garbage_rate_hz``): unknown ids, known ids with the
  wrong DLC, extended and remote frames with known ids, out-of-range enums, short MIT replies.
- :meth:`RobotEmulator.bus_off`: a SocketCAN bus-off error frame (``CAN_ERR_BUSOFF``) to the host,
  then nothing is delivered either way until the host restarts its controller (with the virtual
  interface: until a new bus opens on the channel, which is what the driver's bus reset does)
  or :meth:`RobotEmulator.end_bus_off` (a ``CAN_ERR_RESTARTED`` error frame, as the kernel sends
  after ``restart-ms``). :meth:`RobotEmulator.error_passive` / :meth:`RobotEmulator.error_active`
  send controller-state error frames.
- :meth:`RobotEmulator.inject_device_fault`: a latched device fault (heartbeat error flag and
  Fault bit; MIT: the error code of 8-byte replies), which disables an actuator's output.

Truth for tests: :meth:`RobotEmulator.truth` (plant sensors, per-actuator enabled state, received
and applied torques), :meth:`RobotEmulator.events` (every frame a device acted on, with its
monotonic time), :meth:`RobotEmulator.history` (sensor snapshots with their ``time.time()``), and
:meth:`RobotEmulator.wait_until`. One background thread (:meth:`start` / :meth:`stop`) runs the
firmware loop; all public methods are thread-safe.
"""

from __future__ import annotations

import functools
import math
import random
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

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
    PROTOCOL_DBC,
    PROTOCOL_MIT,
    Device,
    DeviceKind,
    DeviceTable,
    load_device_table,
)
from fivebar_ros.can.error_frames import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_RESTARTED,
)
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import CanFrameError, FivebarError
from fivebar_ros.sim.plant import RollingPlant, Sensors

DEFAULT_DBC_FIRMWARE_LIMIT = 12.0
"""N.m at the shaft: the emulated DBC actuator's peak torque (above the table's 6 N.m limit, so that
tests see the driver's own clamp; the firmware clamp is the second line)."""

MAX_STEP_PERIODS = 5
"""A late loop steps the plant by at most this many periods (the rest of a deficit is dropped)."""

GARBAGE_KINDS = ("unknown_id", "short", "extended", "remote", "bad_enum", "mit_short")

_MIT_CODE_OF_FLAG = {name.replace(" ", "_"): code for code, name in mit.ERROR_CODES.items() if code}
_MIT_CODE_OF_FLAG["encoder"] = 5  # the heartbeat flag name of the same fault


@functools.lru_cache(maxsize=1)
def _default_model() -> RobotModel:
    return RobotModel.load()


@dataclass(frozen=True)
class EmulatorEvent:
    """One frame a device acted on: ``kind`` is enable, disable, clear_faults, timeout_config,
    torque, set_zero or ignored; ``value`` the torque (device N.m; 0 for ZERO_TORQUE; MIT: the
    feed-forward torque) or the timeout (s). ``t`` is when the emulator handled it
    (``time.monotonic()``), ``wire`` the frame's bus timestamp (``time.time()`` base; the virtual
    interface stamps the sender's send time, socketcan the kernel's receive time)."""

    t: float
    device: str
    kind: str
    value: float = 0.0
    wire: float = 0.0


@dataclass(frozen=True)
class ActuatorTruth:
    """An emulated actuator at one instant (device-side N.m unless named joint)."""

    enabled: bool
    received_torque: float
    applied_torque: float
    joint_torque: float
    timeout_active: bool
    faults: frozenset[str]
    commands: int
    last_command: float | None


@dataclass(frozen=True)
class EmulatorTruth:
    """What the emulated robot really is and does (physical joint names, rad, rad/s, N.m)."""

    wall: float
    plant_time: float
    position: Mapping[str, float]
    velocity: Mapping[str, float]
    effort: Mapping[str, float]
    gyro_rate: float
    actuators: Mapping[str, ActuatorTruth]
    bus_off: bool
    frames_sent: int
    frames_received: int
    frames_dropped: int
    plant_error: str

    @property
    def enabled(self) -> dict[str, bool]:
        """Actuator device name -> output stage armed."""
        return {name: a.enabled for name, a in self.actuators.items()}

    @property
    def applied(self) -> dict[str, float]:
        """Actuator device name -> joint-side torque applied to the plant, N.m."""
        return {name: a.joint_torque for name, a in self.actuators.items()}


@dataclass
class _Emu:
    """Mutable firmware state of one device."""

    device: Device
    enabled: bool = False
    timeout: float = 0.0
    last_command: float | None = None
    armed_at: float = 0.0
    received: float = 0.0
    mit_command: mit.MitCommand = field(default_factory=mit.MitCommand)
    applied: float = 0.0
    timeout_active: bool = False
    faults: set[str] = field(default_factory=set)
    silent: bool = False
    drop: float | None = None
    zero_offset: float = 0.0
    commands: int = 0
    counters: dict[int, int] = field(default_factory=dict)
    next_heartbeat: float = 0.0
    rx_malformed: int = 0


class RobotEmulator:
    """The robot's CAN devices on ``channel`` (see the module docstring).

    Args:
        channel: python-can channel (a unique name per test with the virtual interface).
        table: the device table (a :class:`DeviceTable` or a path; default config/devices.yaml).
        interface: python-can interface (``virtual``; never ``udp_multicast`` in tests).
        plant: the simulated robot (default ``RollingPlant(RobotModel.load(), case='A')``).
        rate_hz: sensor streaming and plant stepping rate (default the table's control rate).
        hold: do not integrate the plant (a constant state: exact truth comparisons).
        firmware_torque_limit: device-side N.m, one value or per device name (default: the MIT
            model's range, :data:`DEFAULT_DBC_FIRMWARE_LIMIT` for DBC actuators).
        mit_reply_dlc: 6 or 8 (8 carries temperature and the error code).
        mit_timeout: device-side command timeout of the MIT actuators, s (None: none).
        gyro_noise_std: rad/s white noise on the gyro (0: exact).
        seed: random generator seed (drops, garbage, noise).
    """

    def __init__(
        self,
        channel: str,
        table: DeviceTable | str | Path | None = None,
        *,
        interface: str = "virtual",
        plant: RollingPlant | None = None,
        rate_hz: float | None = None,
        hold: bool = False,
        firmware_torque_limit: float | Mapping[str, float] | None = None,
        mit_reply_dlc: int = mit.REPLY_DLC_EXTENDED,
        mit_timeout: float | None = None,
        gyro_noise_std: float = 0.0,
        seed: int = 0,
        codec: DbcCodec | None = None,
        temperature: int = 35,
    ) -> None:
        if interface == "udp_multicast":
            raise ValueError("udp_multicast sends to the network; use the virtual interface")
        if mit_reply_dlc not in (mit.REPLY_DLC, mit.REPLY_DLC_EXTENDED):
            raise ValueError(f"mit_reply_dlc must be 6 or 8, got {mit_reply_dlc!r}")
        self.channel = channel
        self.interface = interface
        self.table = table if isinstance(table, DeviceTable) else load_device_table(table)
        if codec is None and any(d.protocol == PROTOCOL_DBC for d in self.table.devices.values()):
            codec = DbcCodec.load()
        self.codec = codec
        self.plant = plant if plant is not None else RollingPlant(_default_model(), case="A")
        robot = self.plant.robot_model.robot
        self._actuated = list(robot.actuated_joints)
        self.rate_hz = float(rate_hz if rate_hz is not None else self.table.driver.control_rate)
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 20000.0):
            raise ValueError(f"rate_hz must be in [1, 20000], got {self.rate_hz!r}")
        self.period = 1.0 / self.rate_hz
        self.hold = bool(hold)
        self.mit_reply_dlc = mit_reply_dlc
        self.mit_timeout = mit_timeout
        self.gyro_noise_std = float(gyro_noise_std)
        self.temperature = int(temperature)
        self.garbage_rate_hz = 0.0
        self._rng = random.Random(seed)
        self._np_rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self._tick = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._bus: can.BusABC | None = None

        self._emus: dict[str, _Emu] = {}
        self._rx: dict[int, _Emu] = {}
        for name, device in self.table.devices.items():
            emu = _Emu(device)
            if device.is_actuator:
                emu.timeout = float(mit_timeout or 0.0) if device.protocol == PROTOCOL_MIT else 0.0
            self._emus[name] = emu
            if device.protocol == PROTOCOL_MIT:
                self._rx[device.can_ids["command"]] = emu
            else:
                for key in ("control", "command", "timeout_config"):
                    if key in device.can_ids:
                        self._rx[device.can_ids[key]] = emu
        self._limits: dict[str, float] = {}
        for device in self.table.actuators():
            if isinstance(firmware_torque_limit, Mapping):
                limit = firmware_torque_limit.get(device.name)
            else:
                limit = firmware_torque_limit
            if limit is None:
                limit = device.mit_model.torque_limit if device.mit_model is not None else DEFAULT_DBC_FIRMWARE_LIMIT
            self._limits[device.name] = float(limit)
        missing = [d.joint for d in self.table.actuators() if d.joint not in self._actuated]
        if missing:
            raise ValueError(f"actuated joints {missing} of the device table are not actuated in the plant")

        self._sensors: Sensors = self.plant.sensors()
        self._pos: dict[str, float] = {}
        self._vel: dict[str, float] = {}
        self._eff: dict[str, float] = {}
        self._update_sensor_maps()
        self._events: deque[EmulatorEvent] = deque(maxlen=200_000)
        self._history: deque[tuple[float, dict[str, float], dict[str, float], float]] = deque(maxlen=5_000)
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_dropped = 0
        self.send_errors = 0
        self.garbage_sent = 0
        self.plant_error = ""
        self._drop_all = 0.0
        self._bus_off = False
        self._bus_off_until_restart = True
        self._bus_off_queues: set[int] = set()
        self._last_step = 0.0
        self._rx_wire = 0.0

    # --- lifecycle -------------------------------------------------------------------------

    def start(self) -> RobotEmulator:
        """Open the bus and start the firmware thread (heartbeats begin at once)."""
        with self._lock:
            if self._thread is not None:
                return self
            self._bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False)
            now = time.monotonic()
            self._last_step = now
            for i, emu in enumerate(self._emus.values()):
                emu.next_heartbeat = now + 0.001 * i
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"emulator[{self.channel}]", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the bus (the devices keep their state for :meth:`truth`)."""
        self._stop.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout=5.0)
        with self._lock:
            self._thread = None
            if self._bus is not None:
                self._bus.shutdown()
                self._bus = None

    def __enter__(self) -> RobotEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- truth -----------------------------------------------------------------------------

    def truth(self) -> EmulatorTruth:
        """A consistent snapshot of the plant sensors and the actuators."""
        with self._lock:
            actuators = {}
            for name, emu in self._emus.items():
                if not emu.device.is_actuator:
                    continue
                actuators[name] = ActuatorTruth(
                    enabled=emu.enabled,
                    received_torque=emu.received,
                    applied_torque=emu.applied,
                    joint_torque=emu.device.joint_effort(emu.applied),
                    timeout_active=emu.timeout_active,
                    faults=frozenset(emu.faults),
                    commands=emu.commands,
                    last_command=emu.last_command,
                )
            return EmulatorTruth(
                wall=time.time(),
                plant_time=self.plant.t,
                position=dict(self._pos),
                velocity=dict(self._vel),
                effort=dict(self._eff),
                gyro_rate=float(self._sensors.gyro_rate),
                actuators=actuators,
                bus_off=self._bus_off,
                frames_sent=self.frames_sent,
                frames_received=self.frames_received,
                frames_dropped=self.frames_dropped,
                plant_error=self.plant_error,
            )

    def events(self, device: str | None = None, kinds: tuple[str, ...] | None = None, since: float = 0.0) -> list[EmulatorEvent]:
        """Events (optionally of one device, of some kinds, at or after monotonic time ``since``)."""
        with self._lock:
            return [
                e for e in self._events
                if (device is None or e.device == device) and (kinds is None or e.kind in kinds) and e.t >= since
            ]

    def history(self) -> list[tuple[float, dict[str, float], dict[str, float], float]]:
        """Recent sensor snapshots: (time.time(), joint positions, joint velocities, gyro rate)."""
        with self._lock:
            return list(self._history)

    def wait_until(self, predicate: Callable[[EmulatorTruth], bool], timeout: float) -> EmulatorTruth:
        """Wait (up to ``timeout`` s, checking every period) until ``predicate(truth())``; return the
        last truth (check it: the wait may have timed out)."""
        deadline = time.monotonic() + timeout
        with self._tick:
            while True:
                truth = self.truth()
                remaining = deadline - time.monotonic()
                if predicate(truth) or remaining <= 0.0:
                    return truth
                self._tick.wait(min(remaining, 0.05))

    # --- fault injection -------------------------------------------------------------------

    def set_drop_probability(self, p: float, device: str | None = None) -> None:
        """Lose each frame sent by ``device`` (None: every device) with probability ``p``."""
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"drop probability must be in [0, 1], got {p!r}")
        with self._lock:
            if device is None:
                self._drop_all = float(p)
                for emu in self._emus.values():
                    emu.drop = None
            else:
                self._emu(device).drop = float(p)

    def silence(self, device: str, silent: bool = True) -> None:
        """Cut ``device`` off the bus (True) or reconnect it (False)."""
        with self._lock:
            self._emu(device).silent = bool(silent)

    def inject_garbage(self, count: int = 1, kind: str = "mixed") -> list[str]:
        """Send ``count`` garbage frames of ``kind`` (one of :data:`GARBAGE_KINDS`, or ``mixed`` to
        cycle through those that apply to the table); returns the kinds sent."""
        kinds = self._garbage_kinds() if kind == "mixed" else [kind]
        if any(k not in GARBAGE_KINDS for k in kinds):
            raise ValueError(f"garbage kind {kind!r} is not one of {GARBAGE_KINDS} or 'mixed'")
        sent = []
        with self._lock:
            for i in range(count):
                k = kinds[i % len(kinds)]
                msg = self._garbage(k)
                if msg is not None:
                    self._send(msg, None)
                    self.garbage_sent += 1
                    sent.append(k)
        return sent

    def bus_off(self, until_restart: bool = True) -> None:
        """Report bus-off to the host (error frame) and stop delivering frames both ways.

        ``until_restart``: end when the host restarts (virtual interface: a new bus opens on the
        channel); otherwise only :meth:`end_bus_off` ends it.
        """
        with self._lock:
            self._send_error_frame(CAN_ERR_BUSOFF, bytes(8))
            self._bus_off = True
            self._bus_off_until_restart = until_restart
            self._bus_off_queues = self._channel_queues()

    def end_bus_off(self) -> None:
        """The controller is back (as after the kernel's restart-ms): RESTARTED error frame, delivery resumes."""
        with self._lock:
            if self._bus_off:
                self._bus_off = False
                self._send_error_frame(CAN_ERR_RESTARTED, bytes(8))

    def error_passive(self) -> None:
        """Send a controller error frame: TX error-passive."""
        with self._lock:
            self._send_error_frame(CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0]))

    def error_active(self) -> None:
        """Send a controller error frame: back to error-active."""
        with self._lock:
            self._send_error_frame(CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 0, 0]))

    def inject_device_fault(self, device: str, flag: str = "over_temperature") -> None:
        """Latch a device fault (a heartbeat error flag name, e.g. over_current); an actuator's
        output is disabled. DBC: cleared by CLEAR_FAULTS; MIT: by :meth:`clear_device_fault`."""
        with self._lock:
            emu = self._emu(device)
            emu.faults.add(flag)
            if emu.device.is_actuator:
                emu.enabled = False

    def clear_device_fault(self, device: str) -> None:
        """Remove every injected fault of ``device`` (the condition is gone)."""
        with self._lock:
            self._emu(device).faults.clear()

    # --- internals: bus --------------------------------------------------------------------

    def _emu(self, device: str) -> _Emu:
        try:
            return self._emus[device]
        except KeyError:
            raise KeyError(f"no device {device!r}; devices: {sorted(self._emus)}") from None

    def _channel_queues(self) -> set[int]:
        if self.interface != "virtual":
            return set()
        from can.interfaces import virtual

        with virtual.channels_lock:
            return {id(q) for q in virtual.channels.get(self.channel, [])}

    def _send_error_frame(self, err_class: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=err_class, is_error_frame=True, is_extended_id=False, data=data)
        self._raw_send(msg)

    def _raw_send(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            return
        try:
            bus.send(msg, timeout=0.01)
            self.frames_sent += 1
        except (can.CanError, OSError):
            self.send_errors += 1

    def _send(self, msg: can.Message, emu: _Emu | None) -> None:
        if self._bus_off:
            self.frames_dropped += 1
            return
        if emu is not None:
            if emu.silent:
                return
            p = self._drop_all if emu.drop is None else emu.drop
            if p > 0.0 and self._rng.random() < p:
                self.frames_dropped += 1
                return
        self._raw_send(msg)

    def _counter(self, emu: _Emu, frame_id: int) -> int:
        value = emu.counters.get(frame_id, 0)
        emu.counters[frame_id] = (value + 1) % 256
        return value

    def _event(self, emu: _Emu, kind: str, value: float = 0.0) -> None:
        self._events.append(EmulatorEvent(time.monotonic(), emu.device.name, kind, float(value), self._rx_wire))

    # --- internals: the loop ---------------------------------------------------------------

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_t:
                with self._tick:
                    self._period(now)
                    self._tick.notify_all()
                next_t += self.period
                if next_t < now - self.period:
                    next_t = now + self.period
            bus = self._bus
            if bus is None:
                return
            timeout = max(0.0, next_t - time.monotonic())
            try:
                msg = bus.recv(timeout=timeout)
                while msg is not None:
                    with self._lock:
                        self._on_frame(msg, time.monotonic())
                    if time.monotonic() >= next_t:  # the periodic work first, even under a flood
                        break
                    msg = bus.recv(timeout=0.0)
            except (can.CanError, OSError):
                if self._stop.is_set():
                    return
                time.sleep(self.period)

    def _period(self, now: float) -> None:
        if self._bus_off and self._bus_off_until_restart and self.interface == "virtual":
            if self._channel_queues() - self._bus_off_queues:  # a new host bus: a restart
                self.end_bus_off()
        dt = min(now - self._last_step, MAX_STEP_PERIODS * self.period)
        self._last_step = now
        for emu in self._emus.values():
            if emu.device.is_actuator:
                self._update_applied(emu, now)
        if not self.hold and not self.plant_error and dt > 0.0:
            torque = np.zeros(len(self._actuated))
            for emu in self._emus.values():
                if emu.device.is_actuator:
                    torque[self._actuated.index(str(emu.device.joint))] = emu.device.joint_effort(emu.applied)
            try:
                self.plant.step(torque, dt)
            except (FivebarError, np.linalg.LinAlgError, ValueError) as exc:
                self.plant_error = f"plant step failed at t={self.plant.t:.4f} s: {exc}"
        self._sensors = self.plant.sensors()
        self._update_sensor_maps()
        for emu in self._emus.values():
            if emu.device.is_actuator:
                self._update_applied(emu, now)  # MIT PD terms with the new state
        self._history.append((time.time(), dict(self._pos), dict(self._vel), float(self._sensors.gyro_rate)))
        for emu in self._emus.values():
            device = emu.device
            if device.kind is DeviceKind.ENCODER:
                self._send_feedback(emu)
            elif device.kind is DeviceKind.GYRO:
                self._send_rate(emu)
            if device.protocol == PROTOCOL_DBC and "heartbeat" in device.can_ids and now >= emu.next_heartbeat:
                assert self.codec is not None
                cycle = (self.codec.message(device.can_ids["heartbeat"]).cycle_time or 100) / 1000.0
                emu.next_heartbeat = max(emu.next_heartbeat + cycle, now)
                self._send_heartbeat(emu)
        if self.garbage_rate_hz > 0.0 and self._rng.random() < self.garbage_rate_hz * self.period:
            kinds = self._garbage_kinds()
            msg = self._garbage(kinds[self._rng.randrange(len(kinds))])
            if msg is not None:
                self._send(msg, None)
                self.garbage_sent += 1

    def _update_sensor_maps(self) -> None:
        s = self._sensors
        self._pos = {j: float(v) for j, v in zip(s.joint_names, s.position, strict=True)}
        self._vel = {j: float(v) for j, v in zip(s.joint_names, s.velocity, strict=True)}
        self._eff = {j: float(v) for j, v in zip(s.joint_names, s.effort, strict=True)}

    def _update_applied(self, emu: _Emu, now: float) -> None:
        device = emu.device
        ref = emu.last_command if emu.last_command is not None and emu.last_command >= emu.armed_at else emu.armed_at
        emu.timeout_active = emu.enabled and emu.timeout > 0.0 and now - ref > emu.timeout
        if not emu.enabled or emu.faults or emu.timeout_active:
            emu.applied = 0.0
            return
        limit = self._limits[device.name]
        if device.protocol == PROTOCOL_MIT:
            c = emu.mit_command
            p = self._device_position(emu)
            v = device.device_velocity(self._vel[str(device.joint)])
            torque = c.kp * (c.position - p) + c.kd * (c.velocity - v) + c.torque
            assert device.mit_model is not None
            torque = min(max(torque, device.mit_model.t_min), device.mit_model.t_max)
        else:
            torque = emu.received
        emu.applied = min(max(torque, -limit), limit)

    @staticmethod
    def _arm(emu: _Emu, enabled: bool, now: float) -> None:
        """Enable or disable the output stage; either way the set-point starts again at zero."""
        emu.enabled = enabled
        emu.armed_at = now
        emu.received = 0.0
        emu.mit_command = mit.MitCommand()

    def _device_position(self, emu: _Emu) -> float:
        return emu.device.device_position(self._pos[str(emu.device.joint)]) - emu.zero_offset

    # --- internals: frames in --------------------------------------------------------------

    def _on_frame(self, msg: can.Message, now: float) -> None:
        self.frames_received += 1
        self._rx_wire = float(msg.timestamp)
        if self._bus_off or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        emu = self._rx.get(msg.arbitration_id)
        if emu is None or emu.silent:
            return
        if emu.device.protocol == PROTOCOL_MIT:
            self._on_mit(emu, msg, now)
            return
        assert self.codec is not None
        try:
            frame = self.codec.decode(msg)
        except CanFrameError:
            emu.rx_malformed += 1
            return
        device = emu.device
        if isinstance(frame, ControlFrame):
            if frame.command is ControlCommand.CLEAR_FAULTS:
                emu.faults.clear()
                self._event(emu, "clear_faults")
            elif not device.is_actuator or frame.command is ControlCommand.NOP:
                self._event(emu, "ignored")
            elif frame.command is ControlCommand.ENABLE:
                if emu.faults:
                    self._event(emu, "ignored")
                else:
                    self._arm(emu, True, now)
                    self._event(emu, "enable")
            elif frame.command is ControlCommand.DISABLE:
                self._arm(emu, False, now)
                self._event(emu, "disable")
            self._update_applied(emu, now)
        elif isinstance(frame, TimeoutConfig):
            emu.timeout = float(frame.timeout)
            self._event(emu, "timeout_config", frame.timeout)
        elif isinstance(frame, TorqueCommand) and device.is_actuator:
            emu.received = float(frame.torque) if frame.mode is TorqueMode.TORQUE else 0.0
            emu.last_command = now
            emu.commands += 1
            self._update_applied(emu, now)
            self._event(emu, "torque", emu.received)
            self._send_feedback(emu)

    def _on_mit(self, emu: _Emu, msg: can.Message, now: float) -> None:
        data = bytes(msg.data)
        kind = mit.special_kind(data)
        device = emu.device
        assert device.mit_model is not None
        if kind == "enter":
            if emu.faults:
                self._event(emu, "ignored")
            else:
                self._arm(emu, True, now)
                self._event(emu, "enable")
        elif kind == "exit":
            self._arm(emu, False, now)
            self._event(emu, "disable")
        elif kind == "zero":
            emu.zero_offset += self._device_position(emu)
            self._event(emu, "set_zero")
        else:
            try:
                command = mit.unpack_command(data, device.mit_model)
            except CanFrameError:
                emu.rx_malformed += 1
                return
            emu.mit_command = command
            emu.received = command.torque
            emu.last_command = now
            emu.commands += 1
            self._event(emu, "torque", command.torque)
        self._update_applied(emu, now)
        self._send_mit_reply(emu)

    # --- internals: frames out -------------------------------------------------------------

    def _send_feedback(self, emu: _Emu) -> None:
        assert self.codec is not None
        device = emu.device
        joint = str(device.joint)
        frame_id = device.can_ids["feedback"]
        frame = JointFeedback(
            position=device.device_position(self._pos[joint]),
            velocity=device.device_velocity(self._vel[joint]),
            torque=emu.applied if device.is_actuator else None,
            fault=bool(emu.faults),
            counter=self._counter(emu, frame_id),
            enabled=emu.enabled if device.is_actuator else None,
            timeout_active=emu.timeout_active if device.is_actuator else None,
        )
        self._send(self.codec.encode(frame_id, frame), emu)

    def _send_rate(self, emu: _Emu) -> None:
        assert self.codec is not None
        device = emu.device
        rate = device.device_rate(float(self._sensors.gyro_rate))
        if self.gyro_noise_std > 0.0:
            rate += self.gyro_noise_std * float(self._np_rng.standard_normal())
        saturated = abs(rate) >= device.rate_range
        if saturated:
            rate = math.copysign(device.rate_range, rate)
        frame_id = device.can_ids["rate"]
        frame = GyroRate(rate, saturated, bool(emu.faults), self._counter(emu, frame_id))
        self._send(self.codec.encode(frame_id, frame), emu)

    def _send_heartbeat(self, emu: _Emu) -> None:
        assert self.codec is not None
        device = emu.device
        errors = set(emu.faults)
        if emu.timeout_active:
            errors.add("command_timeout")
        if emu.faults:
            state = DeviceState.FAULT
        elif device.is_actuator:
            state = DeviceState.ENABLED if emu.enabled else DeviceState.DISABLED
        else:
            state = DeviceState.ENABLED
        frame_id = device.can_ids["heartbeat"]
        frame = Heartbeat(state, frozenset(errors), float(self.temperature), self._counter(emu, frame_id))
        self._send(self.codec.encode(frame_id, frame), emu)

    def _send_mit_reply(self, emu: _Emu) -> None:
        device = emu.device
        assert device.mit_model is not None
        motor_id = device.can_ids["command"]
        extended = self.mit_reply_dlc == mit.REPLY_DLC_EXTENDED
        error = None
        if extended:
            error = min((_MIT_CODE_OF_FLAG.get(f, 6) for f in emu.faults), default=0)
        data = mit.pack_reply(
            motor_id,
            self._device_position(emu),
            device.device_velocity(self._vel[str(device.joint)]),
            emu.applied,
            device.mit_model,
            temperature=self.temperature if extended else None,
            error=error,
        )
        self._send(can.Message(arbitration_id=device.can_ids["reply"], is_extended_id=False, data=data), emu)

    # --- internals: garbage ----------------------------------------------------------------

    def _garbage_kinds(self) -> list[str]:
        kinds = ["unknown_id", "short", "extended", "remote"]
        if self.codec is not None and any("heartbeat" in d.can_ids for d in self.table.devices.values()):
            kinds.append("bad_enum")
        if any(d.protocol == PROTOCOL_MIT for d in self.table.devices.values()):
            kinds.append("mit_short")
        return kinds

    def _known_rx_ids(self) -> list[int]:
        ids = []
        for device in self.table.devices.values():
            for key in ("feedback", "rate", "heartbeat", "reply"):
                if key in device.can_ids:
                    ids.append(device.can_ids[key])
        return sorted(set(ids))

    def _garbage(self, kind: str) -> can.Message | None:
        rng = self._rng
        used = {i for d in self.table.devices.values() for i in d.can_ids.values()}
        if self.codec is not None:
            used |= set(self.codec.frame_ids())
        known = self._known_rx_ids()
        if kind == "unknown_id":
            while True:
                frame_id = rng.randrange(0x7FF)
                if frame_id not in used:
                    break
            return can.Message(arbitration_id=frame_id, is_extended_id=False,
                               data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
        if kind == "short":
            dbc_ids = [i for i in known if self.codec is not None and self.codec.knows(i)]
            if not dbc_ids:
                return None
            return can.Message(arbitration_id=rng.choice(dbc_ids), is_extended_id=False, data=b"\x01\x02\x03")
        if kind == "extended":
            return can.Message(arbitration_id=rng.choice(known), is_extended_id=True, data=bytes(8))
        if kind == "remote":
            return can.Message(arbitration_id=rng.choice(known), is_extended_id=False, is_remote_frame=True, dlc=8)
        if kind == "bad_enum":
            hb = [d.can_ids["heartbeat"] for d in self.table.devices.values() if "heartbeat" in d.can_ids]
            if not hb:
                return None
            return can.Message(arbitration_id=rng.choice(hb), is_extended_id=False, data=bytes([9, 0, 30, 0]))
        if kind == "mit_short":
            replies = [d.can_ids["reply"] for d in self.table.devices.values() if d.protocol == PROTOCOL_MIT]
            if not replies:
                return None
            return can.Message(arbitration_id=replies[0], is_extended_id=False, data=bytes([1, 2, 3]))
        raise ValueError(f"garbage kind {kind!r} is not one of {GARBAGE_KINDS}")
