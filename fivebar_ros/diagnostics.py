"""Diagnostics the ROS way, ROS-free: status names, hardware ids, and rate and stamp-age checks.

Every node of the suite publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` with
statuses named ``<node>: <component>`` (:func:`status_name`), the convention of diagnostic_updater
(``node.get_name() + ": " + task``), so that ``config/diagnostic_aggregator.yaml`` can group them by
node with ``startswith``. ``hardware_id`` names the hardware behind a status: a CAN device
(:func:`can_device_hardware_id`, e.g. ``can0:left_motor:0x011``), the bus
(:func:`can_bus_hardware_id`, ``socketcan:can0``), ``simulated`` for the mock driver's plant and
actuators, and the node's fully qualified name for the estimator and the controller (software only).

diagnostic_updater is not installable here, so :class:`FrequencyStatus` and :class:`TimeStampStatus`
are small equivalents of its ``FrequencyStatus`` and ``TimeStampStatus`` tasks (same rules, same
key names), driven by an explicit clock (integer ns) so that they are exact on simulated time and
testable on a synthetic one. :class:`TopicStatus` combines both for one input topic, as
diagnostic_updater's ``TopicDiagnostic`` does; :func:`merge_summary` is its ``mergeSummary``.

A status here is a plain dict ``{name, hardware_id, level, message, values}`` (values str -> str),
the form :class:`fivebar_ros.can.driver_core.DriverCore` returns and
``fivebar_ros.nodes.driver_interface.diagnostic_status`` converts. Checks return
``(level, message, values)`` triples. Levels are diagnostic_msgs/DiagnosticStatus': OK 0, WARN 1,
ERROR 2, STALE 3.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

from fivebar_ros.errors import ConfigError

NS_PER_S = 1_000_000_000
#: diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3
#: hardware_id of the mock driver's statuses: no hardware, the simulated robot
SIMULATED_HARDWARE_ID = "simulated"
#: the component separator of a status name (diagnostic_updater's)
SEPARATOR = ": "

#: (level, message, values): the result of one check
Check = tuple[int, str, dict[str, str]]


def node_base_name(node: str) -> str:
    """The node's own name without namespace or leading slash (``/robot1/estimator`` -> ``estimator``)."""
    base = str(node).rstrip("/").rsplit("/", 1)[-1]
    if not base or SEPARATOR.strip() in base:
        raise ConfigError(f"node name {node!r} must be a non-empty ROS node name")
    return base


def status_name(node: str, component: str) -> str:
    """``<node>: <component>``, the name of every status of the suite (``driver: left_motor``)."""
    if not str(component).strip():
        raise ConfigError(f"diagnostic component of node {node!r} must not be empty, got {component!r}")
    return f"{node_base_name(node)}{SEPARATOR}{component}"


def component_of(name: str) -> str:
    """The component of a ``<node>: <component>`` status name (the whole name if it has no node)."""
    return name.split(SEPARATOR, 1)[-1]


def for_node(statuses: Iterable[dict[str, Any]], node: str) -> list[dict[str, Any]]:
    """The statuses renamed to ``node`` (``driver: gyro`` -> ``left_driver: gyro``): for a core whose
    statuses carry its default node name when the node runs under another name. New dicts."""
    return [{**d, "name": status_name(node, component_of(str(d["name"])))} for d in statuses]


def can_bus_hardware_id(interface: str, channel: str) -> str:
    """hardware_id of a CAN bus and of what belongs to all of it: ``<interface>:<channel>``."""
    return f"{interface}:{channel}"


def can_device_hardware_id(channel: str, device: str, can_ids: Mapping[str, int]) -> str:
    """hardware_id of one CAN device of config/devices.yaml: ``<channel>:<device>:0x<id>``.

    The id is the device's lowest own CAN id; an MIT actuator's ``reply`` id is the host's
    (CAN_MASTER, shared by every motor) and is left out, so the id is the motor's command id.
    """
    own = [int(v) for k, v in can_ids.items() if k != "reply"] or [int(v) for v in can_ids.values()]
    if not own:
        raise ConfigError(f"device {device!r} on {channel!r} has no CAN ids")
    return f"{channel}:{device}:0x{min(own):03X}"


def make_status(node: str, component: str, hardware_id: str, level: int, message: str,
                values: Mapping[str, Any]) -> dict[str, Any]:
    """A plain-dict status ``<node>: <component>``; values are turned into strings."""
    if level not in (OK, WARN, ERROR, STALE):
        raise ConfigError(f"diagnostic level {level!r} of {component!r} must be 0..3")
    return {"name": status_name(node, component), "hardware_id": str(hardware_id), "level": int(level),
            "message": str(message), "values": {str(k): _str(v) for k, v in values.items()}}


def merge_summary(parts: Iterable[tuple[int, str]]) -> tuple[int, str]:
    """diagnostic_updater's ``mergeSummary`` over (level, message) pairs: the highest level; the
    messages of every part at a non-OK level joined by ``; `` (all OK: the OK messages joined)."""
    level, message = OK, ""
    for lvl, msg in parts:
        if not msg:
            level = max(level, lvl)
            continue
        if (lvl > OK) == (level > OK):
            message = f"{message}; {msg}" if message else msg
        elif lvl > level:
            message = msg
        level = max(level, lvl)
    return level, message


def merge_checks(first: Check, *more: Check) -> Check:
    """Checks merged: :func:`merge_summary` of their summaries, their values in order."""
    level, message = merge_summary((c[0], c[1]) for c in (first, *more))
    values: dict[str, str] = {}
    for c in (first, *more):
        values.update(c[2])
    return level, message, values


def informational(check: Check) -> Check:
    """The check's values only, at OK: for a check that must not raise the level in a state where
    it does not apply (e.g. the command rate while the actuators are disabled)."""
    return OK, "", check[2]


def _str(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ConfigError(f"{name}={value!r} must be a finite number > 0")
    return v


def _finite_nonneg(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ConfigError(f"{name}={value!r} must be a finite number >= 0")
    return v


class FrequencyStatus:
    """Rate of an event over the last ``window`` reports, like diagnostic_updater's FrequencyStatus.

    :meth:`tick` counts one event; :meth:`run` (one diagnostics report, at ``now_ns``) computes the
    rate over the last ``window`` report intervals. Levels: ERROR ``No events recorded.`` when
    there was no event in the window; WARN ``Frequency too low.`` below
    ``min_freq * (1 - tolerance)``, ``Frequency too high.`` above ``max_freq * (1 + tolerance)``;
    else OK ``Desired frequency met``. ``min_freq`` 0 and ``max_freq`` inf disable a bound. Hz, s.
    The window starts at :meth:`clear` (or the first :meth:`run`, which then has no window yet: ERROR
    ``No events recorded.`` if there was none, else WARN ``No frequency window yet.``). A clock that goes backwards (a restarted simulation) restarts the window.
    """

    def __init__(self, min_freq: float, max_freq: float = math.inf, tolerance: float = 0.1,
                 window: int = 5) -> None:
        self.set_bounds(min_freq, max_freq, tolerance)
        if int(window) != window or window < 1:
            raise ConfigError(f"window={window!r} must be a whole number of reports >= 1")
        self.window = int(window)
        self.count = 0
        self._history: deque[tuple[int, int]] = deque(maxlen=self.window)

    def set_bounds(self, min_freq: float, max_freq: float = math.inf, tolerance: float | None = None) -> None:
        """New acceptable rates (Hz; a changed parameter), from the next report; a bad value changes nothing."""
        lo = _finite_nonneg("min_freq", min_freq)
        hi = float(max_freq)
        if math.isnan(hi) or hi < lo:
            raise ConfigError(f"max_freq={max_freq!r} must be >= min_freq={min_freq!r} (inf: no upper bound)")
        tol = getattr(self, "tolerance", 0.1) if tolerance is None else _finite_nonneg("tolerance", tolerance)
        if tol >= 1.0:
            raise ConfigError(f"tolerance={tolerance!r} must be below 1")
        self.min_freq, self.max_freq, self.tolerance = lo, hi, tol

    @property
    def started(self) -> bool:
        """Whether the window has a start (:meth:`clear` or a first :meth:`run`)."""
        return bool(self._history)

    def clear(self, now_ns: int) -> None:
        """Restart the statistics at ``now_ns`` (events since startup keep counting)."""
        self._history.clear()
        self._history.append((int(now_ns), self.count))

    def tick(self) -> None:
        """One event."""
        self.count += 1

    def run(self, now_ns: int) -> Check:
        """The report at ``now_ns``: (level, message, values); advances the window."""
        now_ns = int(now_ns)
        if not self._history or now_ns < self._history[-1][0]:
            self.clear(now_ns)
            if self.count == 0:  # nothing ever: as diagnostic_updater's first report would say
                return ERROR, "No events recorded.", self._values(0, 0.0, math.nan)
            return WARN, "No frequency window yet.", self._values(0, 0.0, math.nan)
        t0, c0 = self._history[0]
        events = self.count - c0
        span = (now_ns - t0) / NS_PER_S
        freq = events / span if span > 0 else math.nan
        self._history.append((now_ns, self.count))
        lo, hi = self.min_freq * (1.0 - self.tolerance), self.max_freq * (1.0 + self.tolerance)
        if events == 0:
            level, message = ERROR, "No events recorded."
        elif not math.isfinite(freq):
            level, message = WARN, "No time elapsed in the window."
        elif freq < lo:
            level, message = WARN, "Frequency too low."
        elif freq > hi:
            level, message = WARN, "Frequency too high."
        else:
            level, message = OK, "Desired frequency met"
        return level, message, self._values(events, span, freq)

    def _values(self, events: int, span: float, freq: float) -> dict[str, str]:
        values = {"Events in window": str(events), "Events since startup": str(self.count),
                  "Duration of window (s)": f"{span:.6f}", "Actual frequency (Hz)": f"{freq:.6f}"}
        if self.min_freq == self.max_freq:
            values["Target frequency (Hz)"] = f"{self.min_freq:.6f}"
        if self.min_freq > 0:
            values["Minimum acceptable frequency (Hz)"] = f"{self.min_freq * (1.0 - self.tolerance):.6f}"
        if math.isfinite(self.max_freq):
            values["Maximum acceptable frequency (Hz)"] = f"{self.max_freq * (1.0 + self.tolerance):.6f}"
        return values


class TimeStampStatus:
    """Age of message stamps at their arrival, like diagnostic_updater's TimeStampStatus.

    :meth:`tick` takes one stamp and the receiver's time (integer ns, one clock); the delay is
    ``now - stamp`` (s). :meth:`run` reports since the previous report: ERROR ``Timestamps too far
    in future seen.`` when a delay was below ``min_acceptable``, ``Timestamps too far in past
    seen.`` when one was above ``max_acceptable``, ``Zero timestamp seen.`` for a zero stamp (each
    also counted in the matching ``... diagnostic update count``); WARN ``No data since last
    update.`` without stamps; else OK ``Timestamps are reasonable.``. s.
    """

    def __init__(self, min_acceptable: float = -1.0, max_acceptable: float = 5.0) -> None:
        self.set_bounds(min_acceptable, max_acceptable)
        self.early_count = self.late_count = self.zero_count = 0
        self._min: float | None = None
        self._max: float | None = None
        self._zero = False

    def set_bounds(self, min_acceptable: float, max_acceptable: float) -> None:
        """New acceptable delays (s; a changed parameter); a bad value changes nothing."""
        lo, hi = float(min_acceptable), float(max_acceptable)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ConfigError(f"min_acceptable={min_acceptable!r} s must be below max_acceptable="
                              f"{max_acceptable!r} s, both finite")
        self.min_acceptable, self.max_acceptable = lo, hi

    def tick(self, stamp_ns: int, now_ns: int) -> None:
        """One message stamped ``stamp_ns``, received at ``now_ns``."""
        if stamp_ns == 0:
            self._zero = True
            return
        delay = (int(now_ns) - int(stamp_ns)) / NS_PER_S
        self._min = delay if self._min is None else min(self._min, delay)
        self._max = delay if self._max is None else max(self._max, delay)

    def run(self) -> Check:
        """The report since the previous one: (level, message, values); starts a new interval."""
        parts: list[tuple[int, str]] = []
        if self._min is None or self._max is None:
            if not self._zero:
                parts.append((WARN, "No data since last update."))
        else:
            if self._min < self.min_acceptable:
                parts.append((ERROR, "Timestamps too far in future seen."))
                self.early_count += 1
            if self._max > self.max_acceptable:
                parts.append((ERROR, "Timestamps too far in past seen."))
                self.late_count += 1
        if self._zero:
            parts.append((ERROR, "Zero timestamp seen."))
            self.zero_count += 1
        level, message = merge_summary(parts) if parts else (OK, "Timestamps are reasonable.")
        values = {"Earliest timestamp delay (s)": "n/a" if self._min is None else f"{self._min:.6f}",
                  "Latest timestamp delay (s)": "n/a" if self._max is None else f"{self._max:.6f}",
                  "Earliest acceptable timestamp delay (s)": f"{self.min_acceptable:.6f}",
                  "Latest acceptable timestamp delay (s)": f"{self.max_acceptable:.6f}",
                  "Late diagnostic update count": str(self.late_count),
                  "Early diagnostic update count": str(self.early_count),
                  "Zero seen diagnostic update count": str(self.zero_count)}
        self._min = self._max = None
        self._zero = False
        return level, message, values


class TopicStatus:
    """Rate and stamp age of one input topic (diagnostic_updater's TopicDiagnostic, ROS-free).

    :meth:`tick` per message (its header stamp and the receive time, ns; a receive time of 0, a
    simulated clock that has not started, counts the message but not its stamp); :meth:`update` at
    each periodic diagnostics report (never on the on-change ones, which would shorten the window);
    :attr:`last` is the newest update's check, the one every report merges (before the first
    update: OK with no message). Key names carry ``prefix`` (e.g. ``joint_states ``).
    """

    def __init__(self, frequency: FrequencyStatus, stamps: TimeStampStatus | None = None,
                 prefix: str = "") -> None:
        self.frequency = frequency
        self.stamps = stamps
        self.prefix = prefix
        self.last: Check = (OK, "", {})

    @classmethod
    def within(cls, max_gap: float, prefix: str = "", future: float | None = None) -> TopicStatus:
        """An input that must come at least every ``max_gap`` s, its stamps at most ``max_gap`` s old
        and ``future`` s (default ``max_gap``) ahead of the receiver's clock."""
        status = cls(FrequencyStatus(1.0 / _positive("max_gap", max_gap)), TimeStampStatus(), prefix)
        status.set_max_gap(max_gap, future)
        return status

    def set_max_gap(self, max_gap: float, future: float | None = None) -> None:
        """New bounds as :meth:`within`'s (a changed parameter), from the next report."""
        gap = _positive("max_gap", max_gap)
        ahead = gap if future is None else _finite_nonneg("future", future)
        self.frequency.set_bounds(1.0 / gap)
        if self.stamps is not None:
            self.stamps.set_bounds(-ahead, gap)

    def tick(self, stamp_ns: int, now_ns: int) -> None:
        """One message stamped ``stamp_ns`` received at ``now_ns``; the first one starts the rate window
        (so the first report's window is from the first message on, not from the node's start)."""
        if not self.frequency.started and now_ns != 0:
            self.frequency.clear(now_ns)
        self.frequency.tick()
        if self.stamps is not None and now_ns != 0:
            self.stamps.tick(stamp_ns, now_ns)

    def update(self, now_ns: int) -> Check:
        """The periodic report at ``now_ns`` (kept in :attr:`last`)."""
        checks = [self.frequency.run(now_ns)]
        if self.stamps is not None:
            checks.append(self.stamps.run())
        level, message, values = merge_checks(*checks)
        p = self.prefix
        self.last = (level, f"{p.strip()}: {message}" if p and message else message,
                     {f"{p}{k}": v for k, v in values.items()})
        return self.last


__all__ = ["Check", "ERROR", "FrequencyStatus", "OK", "SIMULATED_HARDWARE_ID", "STALE", "TimeStampStatus",
           "TopicStatus", "WARN", "can_bus_hardware_id", "can_device_hardware_id", "component_of", "for_node",
           "informational", "make_status", "merge_checks", "merge_summary", "node_base_name", "status_name"]
