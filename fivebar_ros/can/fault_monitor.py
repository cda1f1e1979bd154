"""Faults of the CAN side: bus health from error frames, latched device faults and timeouts, bus-off recovery.

- Bus health: SocketCAN error frames (classes and controller bits of linux/can/error.h, see
  :mod:`fivebar_ros.can.error_frames`) or an interface's state callback set it to active, warning,
  error-passive or bus-off; a received data frame ends bus-off (a controller that receives is not
  bus-off any more). Bus-off is a live fault.
- Device faults: a reason (a timeout, a device-reported fault) is latched per device with the time
  it first appeared and stays until :meth:`FaultMonitor.clear`; a device is timed out when it has
  been silent for ``device_timeout`` since its last frame or since monitoring (re)started.
- Recovery: :meth:`FaultMonitor.recover` decides whether the node resets the bus; automatic attempts
  back off exponentially (``recover_backoff_initial`` doubling up to ``recover_backoff_max``), and
  the backoff resets after the bus has stayed active for ``recover_backoff_max``.

Times are integer ns of the driver's clock. Not thread-safe: the driver core calls it under its lock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum

import can

from fivebar_ros.can.devices import DriverSettings
from fivebar_ros.can.error_frames import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_RX_WARNING,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_RESTARTED,
)
from fivebar_ros.errors import DeviceConfigError

NS_PER_S = 1_000_000_000

#: the monitor's counters (keys of the driver's counters dict)
FAULT_COUNTERS = ("error_frames", "bus_off_events", "error_passive_events", "warning_events",
                  "device_timeouts", "device_faults", "faults_cleared", "recover_attempts")

TIMEOUT = "timeout"
"""The latch reason of a silent device."""


class BusHealth(str, Enum):
    """Controller state as seen from error frames or the interface's state callback."""

    ACTIVE = "active"
    WARNING = "warning"
    PASSIVE = "error_passive"
    BUS_OFF = "bus_off"


_HEALTH_OF_STATE = {
    can.BusState.ACTIVE: BusHealth.ACTIVE,
    can.BusState.PASSIVE: BusHealth.PASSIVE,
    can.BusState.ERROR: BusHealth.BUS_OFF,
}
_EVENT_COUNTER = {
    BusHealth.BUS_OFF: "bus_off_events",
    BusHealth.PASSIVE: "error_passive_events",
    BusHealth.WARNING: "warning_events",
}


@dataclass(frozen=True)
class Recovery:
    """What :meth:`FaultMonitor.recover` decided: whether the node must reset the bus, and why."""

    reset_bus: bool
    message: str


class FaultMonitor:
    """Bus health, device fault latches and recovery for the devices named ``devices``.

    Args:
        devices: device names, in table order (the order of :meth:`reasons`).
        settings: the table's driver settings (recovery backoff).
        device_timeout: silent-device fault threshold, s (> 0).
        auto_recover: whether :meth:`recovery_due` ever says yes.
        counters: the driver's counters dict (it has every :data:`FAULT_COUNTERS` key).
    """

    def __init__(self, devices: Iterable[str], settings: DriverSettings, device_timeout: float,
                 auto_recover: bool, counters: dict[str, int]) -> None:
        if not (math.isfinite(device_timeout) and device_timeout > 0.0):
            raise DeviceConfigError(f"device_timeout must be a positive number of seconds, got {device_timeout!r}")
        missing = [k for k in FAULT_COUNTERS if k not in counters]
        if missing:
            raise DeviceConfigError(f"counters lack the fault monitor's keys {missing}")
        self.settings = settings
        self.device_timeout = float(device_timeout)
        self.timeout_ns = round(self.device_timeout * NS_PER_S)
        self.auto_recover = bool(auto_recover)
        self.counters = counters
        self.health = BusHealth.ACTIVE
        self.latched: dict[str, dict[str, int]] = {name: {} for name in devices}  # reason -> first time
        self.start_ns: int | None = None  # the silent-device grace period starts here
        self._active_since_ns: int | None = None
        self._recover_attempts = 0
        self._next_recover_ns = 0

    # --- devices ----------------------------------------------------------------------------

    def restart(self, now_ns: int | None) -> None:
        """Restart the silent-device grace period at ``now_ns`` (None: at the next :meth:`tick`)."""
        self.start_ns = now_ns

    def timed_out(self, last_seen_ns: int | None, now_ns: int) -> bool:
        """Silent for ``device_timeout`` since ``last_seen_ns`` and since monitoring started."""
        refs = [t for t in (last_seen_ns, self.start_ns) if t is not None]
        return bool(refs) and now_ns - max(refs) > self.timeout_ns

    def check_timeouts(self, last_seen: Iterable[tuple[str, int | None]], now_ns: int) -> None:
        """Latch :data:`TIMEOUT` for every (device, last frame time) that is timed out."""
        # timed_out inlined (every tick, every device): the newer of the two references, if any
        start, limit = self.start_ns, now_ns - self.timeout_ns
        for name, seen_ns in last_seen:
            ref = start if seen_ns is None or (start is not None and start > seen_ns) else seen_ns
            if ref is not None and ref < limit:
                self.latch(name, TIMEOUT, now_ns)

    def latch(self, device: str, reason: str, now_ns: int) -> None:
        """Latch ``reason`` for ``device`` (counted once, until cleared)."""
        latched = self.latched[device]
        if reason not in latched:
            latched[reason] = now_ns
            self.counters["device_timeouts" if reason == TIMEOUT else "device_faults"] += 1

    def clear(self, now_ns: int | None) -> None:
        """Clear every latch; a fresh grace period from ``now_ns`` (None: the next tick)."""
        for latched in self.latched.values():
            latched.clear()
        self.start_ns = now_ns
        self.counters["faults_cleared"] += 1

    @property
    def faulted(self) -> bool:
        """Bus-off or any latched device fault."""
        return self.health is BusHealth.BUS_OFF or any(self.latched.values())

    def reasons(self) -> list[str]:
        """Every present fault, ``"<device>: <reason>"`` (first ``"bus: bus_off"``)."""
        reasons = [f"{name}: {r}" for name, latched in self.latched.items() for r in latched]
        if self.health is BusHealth.BUS_OFF:
            reasons.insert(0, "bus: bus_off")
        return reasons

    # --- bus health -------------------------------------------------------------------------

    def set_health(self, health: BusHealth, now_ns: int) -> None:
        """A new controller state (each entry into warning, passive or bus-off counted)."""
        if health is self.health:
            return
        if health in _EVENT_COUNTER:
            self.counters[_EVENT_COUNTER[health]] += 1
        self.health = health
        self._active_since_ns = now_ns if health is BusHealth.ACTIVE else None

    def set_state(self, state: can.BusState | BusHealth | str, now_ns: int) -> None:
        """A python-can ``BusState`` (ERROR = bus-off), a :class:`BusHealth`, or its value."""
        self.set_health(_HEALTH_OF_STATE[state] if isinstance(state, can.BusState) else BusHealth(state), now_ns)

    def on_data_frame(self, now_ns: int) -> None:
        """A data frame was received: the controller is not bus-off."""
        if self.health is BusHealth.BUS_OFF:
            self.set_health(BusHealth.ACTIVE, now_ns)

    def on_error_frame(self, msg: can.Message, now_ns: int) -> None:
        """A SocketCAN error frame: the class in the id, the controller bits in data[1]."""
        self.counters["error_frames"] += 1
        err_class = msg.arbitration_id
        data = bytes(msg.data)
        ctrl = data[1] if len(data) > 1 else 0
        if err_class & CAN_ERR_BUSOFF:
            self.set_health(BusHealth.BUS_OFF, now_ns)
        elif err_class & CAN_ERR_RESTARTED:
            self.set_health(BusHealth.ACTIVE, now_ns)
        elif err_class & CAN_ERR_CRTL:
            if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
                self.set_health(BusHealth.PASSIVE, now_ns)
            elif ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
                if self.health is not BusHealth.BUS_OFF:
                    self.set_health(BusHealth.WARNING, now_ns)
            elif ctrl & CAN_ERR_CRTL_ACTIVE:
                self.set_health(BusHealth.ACTIVE, now_ns)

    # --- recovery ---------------------------------------------------------------------------

    def tick(self, now_ns: int) -> None:
        """Once per control period: start the grace period if unset, reset the backoff after a
        ``recover_backoff_max`` of active bus."""
        if self.start_ns is None:
            self.start_ns = now_ns
        if (self.health is BusHealth.ACTIVE and self._active_since_ns is not None
                and now_ns - self._active_since_ns >= self.settings.recover_backoff_max * NS_PER_S):
            self._recover_attempts = 0

    def _backoff_ns(self, attempts: int) -> int:
        s = self.settings
        delay = min(s.recover_backoff_max, s.recover_backoff_initial * 2.0 ** max(attempts - 1, 0))
        return round(delay * NS_PER_S)

    def recovery_due(self, now_ns: int) -> bool:
        """``auto_recover`` is set, the bus is off and the backoff delay has passed."""
        return self.auto_recover and self.health is BusHealth.BUS_OFF and now_ns >= self._next_recover_ns

    def recover(self, now_ns: int, manual: bool = True) -> Recovery:
        """Decide a recovery attempt (manual ones are never delayed; automatic ones back off).
        Latched device faults are not cleared here: that is :meth:`clear`."""
        if self.health is BusHealth.ACTIVE:
            return Recovery(False, "bus is active; nothing to recover")
        if self.health is not BusHealth.BUS_OFF:
            return Recovery(False, f"bus is {self.health.value}; it recovers by itself as error counters fall")
        if not manual and now_ns < self._next_recover_ns:
            wait = (self._next_recover_ns - now_ns) / NS_PER_S
            return Recovery(False, f"bus-off; next automatic attempt in {wait:.3f} s")
        self._recover_attempts += 1
        self.counters["recover_attempts"] += 1
        self._next_recover_ns = now_ns + self._backoff_ns(self._recover_attempts)
        return Recovery(True, f"bus-off; recovery attempt {self._recover_attempts}")
