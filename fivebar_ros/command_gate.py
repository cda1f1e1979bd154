"""The command gate and watchdog of a torque driver: one implementation, ROS-free, for the CAN driver
(:class:`fivebar_ros.can.driver_core.DriverCore`) and the simulated robot (the mock driver).

An effort command (joint names, efforts in N m, its header stamp, and the receiver's time, integer
ns of one clock) is accepted or rejected whole, in this order, each reason counted under one name:

- ``rejected_inactive``: the actuators are not enabled;
- ``rejected_malformed``: names and efforts of different lengths, or a joint named twice;
- ``rejected_unknown_name``: a joint that is not one of the gate's actuated joints;
- ``rejected_nonfinite``: a NaN or infinite effort;
- ``rejected_stale``: a zero stamp (unless ``allow_zero_stamp``), or a stamp more than
  ``command_timeout`` older or newer than the receiver's time.

An accepted command's efforts are clamped per joint (``clamp``; default symmetric at ``limits``),
each clamped joint counted in ``clamped``, and become the joints' newest commands at the receive
time. Watchdog: a joint whose newest command is more than ``command_timeout`` old (or that has none)
is stale and must get zero torque; each time a joint turns stale ``watchdog_trips`` counts one.
The arithmetic is in integer ns, so that on simulated time the boundaries are exact: a command
received at t is fresh up to and including t + command_timeout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from fivebar_ros.diagnostics import ERROR, OK, WARN  # noqa: F401 - diagnostic_msgs levels, re-exported
from fivebar_ros.errors import ConfigError

NS_PER_S = 1_000_000_000

#: the gate's counters (the vocabulary of both drivers' diagnostics)
GATE_COUNTERS = ("commands_received", "commands_accepted", "rejected_inactive", "rejected_malformed",
                 "rejected_unknown_name", "rejected_nonfinite", "rejected_stale", "clamped", "watchdog_trips")

#: ``clamp(joint, effort) -> (clamped effort, whether it was clamped)``, N m
Clamp = Callable[[str, float], tuple[float, bool]]


def symmetric_clamp(limits: dict[str, float]) -> Clamp:
    """A clamp to ``[-limit, limit]`` per joint (N m)."""

    def clamp(joint: str, effort: float) -> tuple[float, bool]:
        lim = limits[joint]
        out = min(max(effort, -lim), lim)
        return out, out != effort

    return clamp


class CommandGate:
    """Checks, clamps and remembers effort commands for ``joints``; the watchdog over them.

    Not thread-safe: the caller serialises (each driver calls it under its own lock or thread).
    """

    def __init__(self, joints: Sequence[str], command_timeout: float, *, clamp: Clamp | None = None,
                 limits: Sequence[float] | None = None, allow_zero_stamp: bool = False,
                 counters: dict[str, int] | None = None) -> None:
        """``counters``: a dict to count into (a driver's own, which has every GATE_COUNTERS key), or a new one."""
        self.joints = tuple(joints)
        if not self.joints or len(set(self.joints)) != len(self.joints):
            raise ConfigError(f"command gate joints {list(self.joints)!r} must be distinct and not empty")
        if clamp is None:
            if limits is None or len(limits) != len(self.joints):
                raise ConfigError(f"limits {limits!r} must give one torque limit per joint of {list(self.joints)}")
            self.set_limits(limits)
        else:
            self._clamp = clamp
        self.set_timeout(command_timeout)
        self.allow_zero_stamp = bool(allow_zero_stamp)
        self.counters: dict[str, int] = dict.fromkeys(GATE_COUNTERS, 0) if counters is None else counters
        missing = [k for k in GATE_COUNTERS if k not in self.counters]
        if missing:
            raise ConfigError(f"counters lack the gate's keys {missing}")
        self.last_rejection = ""
        self.command: dict[str, float] = dict.fromkeys(self.joints, 0.0)
        self.received_ns: dict[str, int | None] = dict.fromkeys(self.joints, None)
        self._stale: dict[str, bool] = dict.fromkeys(self.joints, True)

    def set_timeout(self, command_timeout: float) -> None:
        """The watchdog and stamp-age limit, s (> 0)."""
        if not (math.isfinite(command_timeout) and command_timeout > 0.0):
            raise ConfigError(f"command_timeout={command_timeout!r} must be a positive number of seconds")
        self.command_timeout = float(command_timeout)
        self.timeout_ns = round(self.command_timeout * NS_PER_S)

    def set_limits(self, limits: Sequence[float]) -> None:
        """Symmetric torque limits per joint (N m, > 0), for the next commands."""
        lims = [float(v) for v in limits]
        if len(lims) != len(self.joints) or not all(math.isfinite(v) and v > 0.0 for v in lims):
            raise ConfigError(f"limits {list(limits)!r} must be {len(self.joints)} positive torques (N m)")
        self._clamp = symmetric_clamp(dict(zip(self.joints, lims, strict=True)))

    def _reject(self, reason: str, text: str) -> None:
        self.counters[reason] += 1
        self.last_rejection = text

    def offer(self, names: Sequence[str], efforts: Sequence[float], stamp_ns: int, now_ns: int,
              enabled: bool = True) -> dict[str, float] | None:
        """One command received at ``now_ns``: the clamped efforts by joint, or None if rejected
        (counted by reason; the text in :attr:`last_rejection`)."""
        self.counters["commands_received"] += 1
        if not enabled:
            self._reject("rejected_inactive", "command while the actuators are not enabled")
            return None
        names, efforts = list(names), list(efforts)
        if len(names) != len(efforts):
            self._reject("rejected_malformed", f"{len(names)} names but {len(efforts)} efforts: {names!r}")
            return None
        if len(set(names)) != len(names):
            self._reject("rejected_malformed", f"duplicate joint names in {names!r}")
            return None
        unknown = [n for n in names if n not in self.command]
        if unknown:
            self._reject("rejected_unknown_name",
                         f"unknown or non-actuated joints {unknown!r} (actuated: {sorted(self.joints)})")
            return None
        bad = [(n, e) for n, e in zip(names, efforts, strict=True)
               if not (isinstance(e, (int, float)) and math.isfinite(e))]
        if bad:
            self._reject("rejected_nonfinite", f"non-finite efforts {bad!r}")
            return None
        if stamp_ns <= 0 and not self.allow_zero_stamp:
            self._reject("rejected_stale", f"unstamped command (stamp {stamp_ns} ns)")
            return None
        age = now_ns - stamp_ns
        if stamp_ns > 0 and abs(age) > self.timeout_ns:
            self._reject("rejected_stale", f"command stamp {age / NS_PER_S:+.4f} s old, limit {self.command_timeout} s")
            return None
        self.counters["commands_accepted"] += 1
        out: dict[str, float] = {}
        for name, effort in zip(names, efforts, strict=True):
            value, clamped = self._clamp(name, float(effort))
            if clamped:
                self.counters["clamped"] += 1
            self.command[name] = out[name] = value
            self.received_ns[name] = now_ns
        return out

    def is_stale(self, joint: str, now_ns: int) -> bool:
        """No command for ``joint`` yet, or its newest is more than command_timeout old at ``now_ns``."""
        t = self.received_ns[joint]
        return t is None or now_ns - t > self.timeout_ns

    def tick(self, now_ns: int) -> list[str]:
        """The watchdog at ``now_ns``: the stale joints (zero torque for them); counts new trips."""
        stale = []
        for joint in self.joints:
            s = self.is_stale(joint, now_ns)
            if s and not self._stale[joint]:
                self.counters["watchdog_trips"] += 1
            self._stale[joint] = s
            if s:
                stale.append(joint)
        return stale

    def applied(self, now_ns: int) -> list[float]:
        """The torque each joint gets at ``now_ns`` (N m, ``joints`` order): its newest (clamped)
        command while fresh, zero when stale (runs :meth:`tick`)."""
        stale = set(self.tick(now_ns))
        return [0.0 if j in stale else self.command[j] for j in self.joints]

    def watchdog_active(self, now_ns: int) -> bool:
        """Whether any joint is stale at ``now_ns`` (no counting)."""
        return any(self.is_stale(j, now_ns) for j in self.joints)

    def forget(self) -> None:
        """Drop every command (deactivation): all joints stale, no trip counted for it."""
        for j in self.joints:
            self.command[j] = 0.0
            self.received_ns[j] = None
            self._stale[j] = True

    def status(self, now_ns: int, enabled: bool, fault: str = "") -> tuple[int, str, dict[str, object]]:
        """The command path's diagnostic status, the same for both drivers: (level, message, values).

        ERROR while ``fault`` (zero torque whatever the commands), WARN while enabled and the watchdog
        zeroes a joint, else OK; the values are the gate's counters, its settings and the newest
        rejection."""
        watchdog = enabled and self.watchdog_active(now_ns)
        if fault:
            level, message = ERROR, f"fault: zero torque: {fault}"
        elif not enabled:
            level, message = OK, "actuators disabled"
        elif watchdog:
            level, message = WARN, f"watchdog: no fresh command for {self.command_timeout:g} s, zero torque"
        else:
            level, message = OK, "commands fresh"
        values: dict[str, object] = {"enabled": enabled, "watchdog_active": watchdog,
                                     "command_timeout_s": self.command_timeout,
                                     **{k: self.counters[k] for k in GATE_COUNTERS},
                                     "last_rejection": self.last_rejection}
        return level, message, values
