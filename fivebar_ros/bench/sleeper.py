"""A bare periodic sleeper: the scheduling noise of this machine, measured beside a benchmark.

Every real-time figure the benchmarks print is printed beside this one from the same run, so that a
reader sees the ratio to what the operating system alone delivers, not only a time.
"""

from __future__ import annotations

import threading
import time

import numpy as np


class Sleeper:
    """Sleeps ``period`` s at a time (absolute deadlines) and records how late each wake-up is (s)."""

    def __init__(self, period: float = 1e-3) -> None:
        self.period = period
        self.late: list[float] = []
        self._stop = threading.Event()

    def run(self, duration: float | None = None) -> None:
        """Until :meth:`stop` (or ``duration`` s)."""
        t_next = time.perf_counter() + self.period
        end = None if duration is None else time.perf_counter() + duration
        while not self._stop.is_set() and (end is None or time.perf_counter() < end):
            time.sleep(max(0.0, t_next - time.perf_counter()))
            now = time.perf_counter()
            self.late.append(now - t_next)
            t_next += self.period
            if t_next < now:  # a long stall: start again from now rather than burst
                t_next = now + self.period

    def stop(self) -> None:
        self._stop.set()

    def summary(self) -> str:
        """One line: overshoot median, p99, max (ms) and the count above 20 ms."""
        if not self.late:
            return "bare 1 ms sleeper: no samples"
        a = np.asarray(self.late) * 1e3
        return (f"bare {self.period * 1e3:g} ms sleeper in the same run: overshoot median {np.median(a):.2f} ms, "
                f"p99 {np.percentile(a, 99):.2f} ms, max {a.max():.1f} ms, {int(np.sum(a > 20))} wake-ups > 20 ms "
                f"of {a.size}")
