"""Optional real-time setup of the loop's thread: SCHED_FIFO, CPU affinity, mlockall, gc control.

Each part is asked for separately and each may be refused by the system (no CAP_SYS_NICE, no
RLIMIT_MEMLOCK, a CPU that does not exist); nothing here raises for that: :func:`apply` returns one
line that says what was done and what was not, for the caller to log once. Call it from the loop's
thread (scheduling policy and affinity are per thread on Linux).

- ``priority`` > 0: ``sched_setscheduler(0, SCHED_FIFO, priority)`` (1-99);
- ``cpus``: ``sched_setaffinity(0, cpus)``;
- ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through libc (no page faults on the loop's
  memory; the process' whole address space);
- ``gc``: ``"freeze"`` moves every object alive now into the permanent generation (``gc.freeze``)
  and raises the young generation's threshold, so that a collection in the loop is rare and short;
  ``"auto"`` leaves Python's collector as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from collections.abc import Sequence
from dataclasses import dataclass

from fivebar_ros.errors import ConfigError

#: mlockall flags (linux/mman.h)
MCL_CURRENT, MCL_FUTURE = 1, 2
#: the young generation's threshold with ``gc: freeze`` (Python's default is 700 allocations)
FROZEN_GC_THRESHOLD = 50_000
GC_MODES = ("auto", "freeze")


@dataclass(frozen=True)
class RtSettings:
    """What to ask for: ``priority`` 0 (none) or 1-99 (SCHED_FIFO); ``cpus`` () for no affinity;
    ``lock_memory``; ``gc`` one of :data:`GC_MODES`."""

    priority: int = 0
    cpus: tuple[int, ...] = ()
    lock_memory: bool = False
    gc: str = "auto"

    def checked(self) -> RtSettings:
        """Self, or :class:`ConfigError` naming the bad value."""
        if not 0 <= int(self.priority) <= 99:
            raise ConfigError(f"realtime priority must be 0 (off) or 1-99, got {self.priority!r}")
        if any(int(c) < 0 for c in self.cpus):
            raise ConfigError(f"cpu affinity must list CPU numbers >= 0, got {list(self.cpus)!r}")
        if self.gc not in GC_MODES:
            raise ConfigError(f"gc={self.gc!r} is not one of {list(GC_MODES)}")
        return self


def _mlockall() -> str:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return f"mlockall refused ({os.strerror(ctypes.get_errno())})"
    return "memory locked"


def _fifo(priority: int) -> str:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return f"SCHED_FIFO {priority} refused ({exc.strerror or exc})"
    return f"SCHED_FIFO {priority}"


def _affinity(cpus: Sequence[int]) -> str:
    try:
        os.sched_setaffinity(0, set(cpus))
    except OSError as exc:
        return f"affinity {list(cpus)} refused ({exc.strerror or exc})"
    return f"on CPUs {sorted(cpus)}"


def apply(settings: RtSettings) -> tuple[bool, str]:
    """Apply ``settings`` to the calling thread (and the process' memory and collector). Returns
    (everything asked for was done, one line saying what was and was not)."""
    s = settings.checked()
    parts: list[str] = []
    ok = True
    if s.priority > 0:
        parts.append(_fifo(s.priority))
    if s.cpus:
        parts.append(_affinity(s.cpus))
    if s.lock_memory:
        parts.append(_mlockall())
    if s.gc == "freeze":
        gc.collect()
        gc.freeze()
        gc.set_threshold(FROZEN_GC_THRESHOLD, *gc.get_threshold()[1:])
        parts.append(f"gc frozen (threshold {FROZEN_GC_THRESHOLD})")
    ok = not any("refused" in p for p in parts)
    if not parts:
        return True, "real-time setup: none asked for (normal scheduling)"
    return ok, "real-time setup: " + "; ".join(parts)
