"""The CAN robot as a :class:`fivebar_ros.sim.mock_robot.RobotBackend`: the driver core over a bus.

The simulated robot (:class:`fivebar_ros.sim.mock_robot.MockRobot`) meets the backend interface
itself; :class:`CanBackend` makes the CAN driver's core (:class:`fivebar_ros.can.driver_core.DriverCore`)
meet it, so that one loop drives either: one driver, two backends.

- ``read(now)``: every frame received since the previous read through ``core.on_frame`` (receive
  time: the backend clock's time of the take), then ``complete_sample``/``gyro_sample``. With
  ``wait_ns`` > 0 and no complete joint sample yet, it waits up to that long for the rest of the
  period's replies (the sample then goes to the law at once instead of one period later).
- ``write``: ``core.command_frames`` (the command gate, clamp, fault zeroing) sent in order.
- ``step(now)``: ``core.tick`` (device timeouts, the watchdog's zero-torque frames) sent, and an
  automatic bus-off recovery decision when due.

Sends never raise: a frame that did not go out is counted by the core (``on_send_error``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import can

from fivebar_ros.can import bus_io
from fivebar_ros.can.driver_core import DriverCore
from fivebar_ros.sim.mock_robot import Samples

#: s: how long one send may block (a full queue: the frame is counted as failed, the loop goes on)
SEND_TIMEOUT = 0.0005


class CanBackend:
    """The driver core on a python-can bus as a robot backend (module docstring).

    Args:
        core: the driver core (its device table, gate and monitors).
        bus: an open python-can bus (socketcan, or a ``virtual`` channel with the emulator on it).
        now_ns: the receive-time clock (ns; the loop's clock, so that sample stamps and cycle times
            compare).
        wait_ns: how long a read may wait for the period's missing replies (ns, 0: never waits).
        before_read: called with the read's time first (a stepped emulator on simulated time).
    """

    def __init__(self, core: DriverCore, bus: can.BusABC, now_ns: Callable[[], int] = time.monotonic_ns, *,
                 wait_ns: int = 0, before_read: Callable[[int], None] | None = None) -> None:
        self.core = core
        self.bus = bus
        self._now = now_ns
        self.wait_ns = int(wait_ns)
        self.before_read = before_read
        self.frames_sent = 0
        #: s (the frames' own clock: python-can's receive or send timestamp), the newest frame taken by
        #: the latest read (0.0: none): where a benchmark measures sample-to-command latency from
        self.wire_s = 0.0
        self._arrival_ns: int | None = None

    def _send(self, frames: list[can.Message], now_ns: int) -> None:
        def failed(msg: can.Message, exc: BaseException) -> None:
            self.core.on_send_error(exc, now_ns)

        self.frames_sent += bus_io.send_frames(self.bus, frames, SEND_TIMEOUT, failed)

    def start(self, now_ns: int) -> None:
        """Arm the actuators (device timeout, enable, zero torque) at ``now_ns``."""
        self._send(self.core.enable_frames(now_ns), now_ns)

    def close(self, now_ns: int) -> None:
        """Zero torque and disable every actuator (the bus stays open: its owner closes it)."""
        self._send(self.core.disable_frames(), now_ns)

    def _take(self, timeout: float) -> bool:
        msg = self.bus.recv(timeout=timeout)
        if msg is None:
            return False
        if msg.timestamp > self.wire_s:
            self.wire_s = msg.timestamp
        self.core.on_frame(msg, self._now())
        return True

    def read(self, now_ns: int) -> Samples:
        """Every frame received by now handled; the complete joint sample and the gyro sample, if any."""
        if self.before_read is not None:
            self.before_read(now_ns)
        core = self.core
        self.wire_s = 0.0
        while self._take(0.0):
            pass
        joints = core.complete_sample()
        gyro = core.gyro_sample()
        if joints is None and self.wait_ns > 0:
            end = self._now() + self.wait_ns
            while joints is None:
                left = end - self._now()
                if left <= 0 or not self._take(left * 1e-9):
                    break
                joints = core.complete_sample()
            gyro = core.gyro_sample() or gyro
        self._arrival_ns = None
        if joints is not None and self.wire_s > 0.0:
            # the newest frame's arrival on the loop clock (its timestamp is the wall clock's)
            self._arrival_ns = self._now() - int((time.time() - self.wire_s) * 1e9)
        return Samples(joints, gyro)

    def sample_arrival_ns(self) -> int | None:
        """When the newest frame of the latest read's joint sample arrived (ns of the loop clock,
        from the frame's wall-clock timestamp), or None: no sample (:class:`PhaseLock`)."""
        return self._arrival_ns

    def write(self, names: Sequence[str], efforts: Sequence[float], stamp_ns: int,
              now_ns: int) -> dict[str, float] | None:
        """One command through the core (its gate and clamp), its frames sent; the efforts sent
        by joint (N m, 0 while faulted), or None if rejected."""
        frames = self.core.command_frames(names, efforts, stamp_ns, now_ns)
        if not frames:
            return None
        self._send(frames, now_ns)
        return self.core.sent_efforts()

    def step(self, now_ns: int) -> list[str]:
        """The period's end: the core's tick frames (watchdog, faults) sent; recovery decided."""
        core = self.core
        self._send(core.tick(now_ns), now_ns)
        if core.recovery_due(now_ns):
            core.recover(now_ns, manual=False)
        return []
