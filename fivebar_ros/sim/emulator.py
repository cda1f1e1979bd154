"""The robot on the CAN side: actuator, encoder and gyro firmware, driven by the plant.

:class:`RobotEmulator` answers the driver's frames the way the devices' firmware would and streams
what their sensors measure on the simulated robot (:class:`fivebar_ros.sim.plant.RollingPlant`), over a
python-can bus (the ``virtual`` interface in tests: buses on one channel name inside one process).
It never imports rclpy. Every device of the device table is emulated with its own protocol, so the
default table gives the all-DBC robot and a table with MIT actuators (``protocol: mit``) the
T-Motor/CubeMars variant; the encoders and the gyro are DBC devices in both.

Firmware behaviour
------------------

The devices are :mod:`fivebar_ros.sim.can_devices` (each device's state and frame handling, by
protocol and kind: DBC and MIT actuators, encoders, the gyro; the firmware behaviour is described
there); the plant is stepped by :class:`fivebar_ros.sim.plant_stepper.PlantStepper`. This module is
the bus loop that joins them: it routes each received frame to its device, sends what the devices
answer and stream (through the fault injection below), steps the plant every period and keeps the
truth. DBC actuators answer each ``TorqueCommand`` with one ``Feedback``; MIT actuators answer
every frame with one reply (``mit_reply_dlc``) and have no device-side timeout unless
``mit_timeout`` (s) is given. Encoders and the gyro stream every period (``rate_hz``, default the
table's control rate); every DBC device sends its ``Heartbeat`` at the DBC cycle time (100 ms).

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
- :meth:`RobotEmulator.add_talker`: a second talker on a device's receive id
  (:mod:`fivebar_ros.sim.can_talker`: random or healthy-looking foreign frames, replays of the
  device's old frames, bit flips of its newest), once or twice per period;
  :meth:`RobotEmulator.freeze_counter`: the device's frames keep one counter value (a frozen sender).

Stepped mode
------------

Without the thread, :meth:`RobotEmulator.open` opens the bus at simulated time ``t0`` and each
:meth:`RobotEmulator.step` (simulated s) handles every frame received since the previous step, then
runs one period (plant step, streams, heartbeats, talkers). A test then drives the emulator and the
driver in lockstep on one simulated clock, and every outcome is exact.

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
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from fivebar_ros.model.sensors import white_noise_sigma
from fivebar_ros.can import bus_io, mit
from fivebar_ros.can.dbc_codec import DbcCodec
from fivebar_ros.can.devices import PROTOCOL_DBC, DeviceTable, load_device_table
from fivebar_ros.can.error_frames import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_RESTARTED,
)
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.can_devices import DEFAULT_DBC_FIRMWARE_LIMIT, DeviceModel, Firmware, device_model
from fivebar_ros.sim.can_garbage import GARBAGE_KINDS, GarbageFrames
from fivebar_ros.sim.can_talker import Talker
from fivebar_ros.sim.plant import RollingPlant
from fivebar_ros.sim.plant_stepper import MAX_STEP_PERIODS, PlantStepper

__all__ = ["DEFAULT_DBC_FIRMWARE_LIMIT", "GARBAGE_KINDS", "MAX_STEP_PERIODS", "ActuatorTruth", "EmulatorEvent",
           "EmulatorTruth", "RobotEmulator"]

SEND_TIMEOUT = 0.01
"""s a device's send may block before it counts as a send error."""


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
        gyro_noise_density: rad/s/sqrt(Hz) white noise on the gyro, per sample
            ``white_noise_sigma(density, rate_hz)`` (fivebar_ros/model/sensors.py; 0: exact).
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
        gyro_noise_density: float = 0.0,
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
        self.rate_hz = float(rate_hz if rate_hz is not None else self.table.driver.control_rate)
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 20000.0):
            raise ValueError(f"rate_hz must be in [1, 20000], got {self.rate_hz!r}")
        self.period = 1.0 / self.rate_hz
        self.hold = bool(hold)
        self.mit_reply_dlc = mit_reply_dlc
        self.mit_timeout = mit_timeout
        self.gyro_noise_density = float(gyro_noise_density)
        self.gyro_noise_std = white_noise_sigma(self.gyro_noise_density, self.rate_hz)
        self.temperature = int(temperature)
        self.garbage_rate_hz = 0.0
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._tick = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._bus: can.BusABC | None = None

        self._stepper = PlantStepper(self.plant, self.period, self.hold)
        missing = [d.joint for d in self.table.actuators() if d.joint not in self._stepper.actuated]
        if missing:
            raise ValueError(f"actuated joints {missing} of the device table are not actuated in the plant")
        firmware = Firmware(codec, self._record, self.temperature, self.gyro_noise_std,
                            np.random.default_rng(seed), mit_reply_dlc)
        self._models: dict[str, DeviceModel] = {
            name: device_model(device, firmware, firmware_torque_limit, mit_timeout)
            for name, device in self.table.devices.items()
        }
        self._rx: dict[int, DeviceModel] = {i: m for m in self._models.values() for i in m.rx_ids()}
        self._garbage = GarbageFrames(self.table, codec, self._rng)
        self._events: deque[EmulatorEvent] = deque(maxlen=200_000)
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_dropped = 0
        self.send_errors = 0
        self.garbage_sent = 0
        self._drop_all = 0.0
        self._bus_off = False
        self._bus_off_until_restart = True
        self._bus_off_queues: set[int] = set()
        self._rx_wire = 0.0
        self._talkers: list[Talker] = []
        self._sim_now: float | None = None  # stepped mode: the simulated time of the present step

    @property
    def plant_error(self) -> str:
        """Why the plant stopped ("" while it runs)."""
        return self._stepper.error

    # --- lifecycle -------------------------------------------------------------------------

    def start(self) -> RobotEmulator:
        """Open the bus and start the firmware thread (heartbeats begin at once)."""
        with self._lock:
            if self._thread is not None:
                return self
            self._bus = bus_io.open_bus(self.interface, self.channel)
            now = time.monotonic()
            self._stepper.start(now)
            for i, model in enumerate(self._models.values()):
                model.next_heartbeat = now + 0.001 * i
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"emulator[{self.channel}]", daemon=True)
            self._thread.start()
        return self

    def open(self, t0: float) -> RobotEmulator:
        """Stepped mode: open the bus at simulated time ``t0`` (s), no thread; then :meth:`step`."""
        with self._lock:
            if self._thread is not None or self._bus is not None:
                raise RuntimeError("the emulator is already running")
            self._bus = bus_io.open_bus(self.interface, self.channel)
            self._sim_now = float(t0)
            self._stepper.start(t0)
            for i, model in enumerate(self._models.values()):
                model.next_heartbeat = t0 + 0.001 * i
        return self

    def step(self, now: float) -> None:
        """Stepped mode: every frame received so far handled at simulated ``now`` (s), then one period."""
        with self._tick:
            bus = self._bus
            if bus is None or self._thread is not None:
                raise RuntimeError("step() needs the stepped mode (open(), not start())")
            self._sim_now = float(now)
            msg = bus.recv(timeout=0.0)
            while msg is not None:
                self._on_frame(msg, now)
                msg = bus.recv(timeout=0.0)
            self._period(now)
            self._tick.notify_all()

    def stop(self) -> None:
        """Stop the thread and close the bus (the devices keep their state for :meth:`truth`)."""
        self._stop.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout=5.0)
        with self._lock:
            self._thread = None
            bus, self._bus = self._bus, None
            bus_io.close_bus(bus)

    def __enter__(self) -> RobotEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- truth -----------------------------------------------------------------------------

    def truth(self) -> EmulatorTruth:
        """A consistent snapshot of the plant sensors and the actuators."""
        with self._lock:
            actuators = {}
            for name, model in self._models.items():
                stage = model.stage
                if stage is None:
                    continue
                actuators[name] = ActuatorTruth(
                    enabled=stage.enabled,
                    received_torque=stage.received,
                    applied_torque=stage.applied,
                    joint_torque=model.device.nominal_joint_effort(stage.applied),
                    timeout_active=stage.timeout_active,
                    faults=frozenset(model.faults),
                    commands=stage.commands,
                    last_command=stage.last_command,
                )
            s = self._stepper
            return EmulatorTruth(
                wall=time.time(),
                plant_time=self.plant.t,
                position=dict(s.position),
                velocity=dict(s.velocity),
                effort=dict(s.effort),
                gyro_rate=s.gyro_rate,
                actuators=actuators,
                bus_off=self._bus_off,
                frames_sent=self.frames_sent,
                frames_received=self.frames_received,
                frames_dropped=self.frames_dropped,
                plant_error=s.error,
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
            return self._stepper.history()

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

    def set_hold(self, hold: bool) -> None:
        """Hold the plant (True: a constant state) or let it move from its current state (False): a
        test releases the robot once the driver is up, so that it is still moving then."""
        with self._lock:
            self.hold = bool(hold)
            self._stepper.hold = self.hold

    # --- fault injection -------------------------------------------------------------------

    def set_drop_probability(self, p: float, device: str | None = None) -> None:
        """Lose each frame sent by ``device`` (None: every device) with probability ``p``."""
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"drop probability must be in [0, 1], got {p!r}")
        with self._lock:
            if device is None:
                self._drop_all = float(p)
                for model in self._models.values():
                    model.drop = None
            else:
                self._model(device).drop = float(p)

    def silence(self, device: str, silent: bool = True) -> None:
        """Cut ``device`` off the bus (True) or reconnect it (False)."""
        with self._lock:
            self._model(device).silent = bool(silent)

    def inject_garbage(self, count: int = 1, kind: str = "mixed") -> list[str]:
        """Send ``count`` garbage frames of ``kind`` (one of :data:`GARBAGE_KINDS`, or ``mixed`` to
        cycle through those that apply to the table); returns the kinds sent."""
        kinds = self._garbage.kinds() if kind == "mixed" else [kind]
        if any(k not in GARBAGE_KINDS for k in kinds):
            raise ValueError(f"garbage kind {kind!r} is not one of {GARBAGE_KINDS} or 'mixed'")
        sent = []
        with self._lock:
            for i in range(count):
                k = kinds[i % len(kinds)]
                if self._send_garbage(k):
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
            self._model(device).inject_fault(flag)

    def add_talker(self, device: str, kind: str, per_period: int = 1, key: str | None = None,
                   replay_age: float = 0.1, seed: int = 0) -> Talker:
        """A second talker of ``kind`` (:data:`fivebar_ros.sim.can_talker.TALKER_KINDS`) on ``device``'s
        receive id ``key`` (default its feedback, rate or MIT reply id), ``per_period`` frames per period."""
        model = self._model(device)
        ids = model.device.can_ids
        key = key or next(k for k in ("feedback", "rate", "reply") if k in ids)
        talker = Talker(model.device, ids[key], kind, per_period, self.codec, self.period, replay_age, seed)
        with self._lock:
            self._talkers.append(talker)
        return talker

    def remove_talkers(self) -> None:
        """Stop every second talker."""
        with self._lock:
            self._talkers.clear()

    def freeze_counter(self, device: str, frozen: bool = True) -> None:
        """The device's frames keep the counter value they have now (True) or count on again (False)."""
        with self._lock:
            self._model(device).frozen_counter = bool(frozen)

    def clear_device_fault(self, device: str) -> None:
        """Remove every injected fault of ``device`` (the condition is gone)."""
        with self._lock:
            self._model(device).faults.clear()

    # --- internals: bus --------------------------------------------------------------------

    def _model(self, device: str) -> DeviceModel:
        try:
            return self._models[device]
        except KeyError:
            raise KeyError(f"no device {device!r}; devices: {sorted(self._models)}") from None

    def _channel_queues(self) -> set[int]:
        return bus_io.virtual_channel_buses(self.channel) if self.interface == "virtual" else set()

    def _send_error_frame(self, err_class: int, data: bytes) -> None:
        self._raw_send(can.Message(arbitration_id=err_class, is_error_frame=True, is_extended_id=False, data=data))

    def _raw_send(self, msg: can.Message) -> None:
        self.frames_sent += bus_io.send_frames(self._bus, [msg], SEND_TIMEOUT, self._on_send_error)

    def _on_send_error(self, msg: can.Message, exc: BaseException) -> None:
        self.send_errors += 1

    def _send(self, frames: list[can.Message], model: DeviceModel | None) -> None:
        """Send a device's frames (None: garbage) unless bus-off, cut off or dropped."""
        for msg in frames:
            if self._bus_off:
                self.frames_dropped += 1
                continue
            if model is not None:
                if model.silent:
                    continue
                p = self._drop_all if model.drop is None else model.drop
                if p > 0.0 and self._rng.random() < p:
                    self.frames_dropped += 1
                    continue
                for talker in self._talkers:
                    msg = talker.corrupt(msg)
                    talker.observe(msg)
            self._raw_send(msg)

    def _send_garbage(self, kind: str) -> bool:
        msg = self._garbage.frame(kind)
        if msg is None:
            return False
        self._send([msg], None)
        self.garbage_sent += 1
        return True

    def _record(self, device: str, kind: str, value: float) -> None:
        """A device acted on a frame (the devices' event sink)."""
        t = time.monotonic() if self._sim_now is None else self._sim_now
        self._events.append(EmulatorEvent(t, device, kind, float(value), self._rx_wire))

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
        """One period: bus restart check, plant step with the applied torques, streams, heartbeats, garbage."""
        if self._bus_off and self._bus_off_until_restart and self.interface == "virtual":
            if self._channel_queues() - self._bus_off_queues:  # a new host bus: a restart
                self.end_bus_off()
        s = self._stepper
        for model in self._models.values():
            model.update(now, s)
        torques = {str(m.device.joint): m.device.nominal_joint_effort(m.stage.applied)
                   for m in self._models.values() if m.stage is not None}
        s.step(now, torques)
        for model in self._models.values():
            model.update(now, s)  # MIT PD terms with the new state
        for model in self._models.values():
            self._send(model.stream(s) + model.heartbeat(now), model)
        for talker in self._talkers:
            self._send(talker.frames(), None)
        if self.garbage_rate_hz > 0.0 and self._rng.random() < self.garbage_rate_hz * self.period:
            kinds = self._garbage.kinds()
            self._send_garbage(kinds[self._rng.randrange(len(kinds))])

    def _on_frame(self, msg: can.Message, now: float) -> None:
        self.frames_received += 1
        self._rx_wire = float(msg.timestamp)
        if self._bus_off or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        model = self._rx.get(msg.arbitration_id)
        if model is None or model.silent:
            return
        self._send(model.on_frame(msg, now, self._stepper), model)
