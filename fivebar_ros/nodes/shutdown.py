"""A node process's signals and shutdown: :class:`ShutdownSignals`, :func:`is_shutdown_race`.

:class:`ShutdownSignals` is how every node's ``main`` (:func:`fivebar_ros.nodes.run.run_node`) sees
SIGINT and SIGTERM: Python handlers that only set a flag, which the spin loop reads between two
``spin_once`` calls; rclpy's own handlers are not installed (``SignalHandlerOptions.NO``). rclpy's
handlers shut the context down from the signal, while the executor may be in the middle of a wait
or of taking a message: rclpy 7.1's EventsExecutor segfaulted there (docs/realtime.md section 1).
With the flag, nothing is shut down until the executor has returned to the loop, and the whole
shutdown runs in the main thread in one order. A second signal while shutting down only sets the
flag again: it interrupts nothing (the driver's zero torque + disable always complete).

:func:`is_shutdown_race` tells a shutdown race from a real error when the context is shut down by
something else (rclpy's handlers if a caller still asks for them, another thread calling
``rclpy.shutdown``): a wait set being built, or a message being taken, in that window raises
``RCLError`` ("context is not valid") or pybind11's ``RuntimeError`` ("Unable to convert call
argument") instead of ``ExternalShutdownException``; the context may still report ok for a moment
after the exception.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterable
from types import FrameType
from typing import Any

import rclpy

#: the signals a node process turns into an orderly shutdown
SHUTDOWN_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class ShutdownSignals:
    """SIGINT/SIGTERM -> a flag (:attr:`received`); the handlers raise nothing and call no rclpy.

    Python runs a signal handler in the main thread between two bytecodes, so the flag is set once
    the main thread is back in Python (for a node: when ``spin_once`` returns, within its timeout).
    :attr:`first_time` is the ``time.monotonic()`` of the first signal's handler (s), :attr:`count`
    how many arrived (a second one is counted and otherwise ignored). Install in the main thread.
    """

    def __init__(self, signals: Iterable[int] = SHUTDOWN_SIGNALS) -> None:
        self.signals = tuple(signals)
        self.first: int | None = None
        self.first_time: float | None = None
        self.count = 0
        self._event = threading.Event()
        self._previous: dict[int, Any] = {}

    @property
    def received(self) -> bool:
        """True once one of :attr:`signals` has arrived (or :meth:`set` was called)."""
        return self._event.is_set()

    def set(self, signum: int = 0) -> None:
        """Record a shutdown request (what the handler does; thread-safe)."""
        self.count += 1
        if self.first is None:
            self.first, self.first_time = signum, time.monotonic()
        self._event.set()

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.set(signum)

    def install(self) -> ShutdownSignals:
        """Install the handlers (keeping the previous ones for :meth:`restore`); returns self."""
        for sig in self.signals:
            self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def restore(self) -> None:
        """Put back the handlers :meth:`install` replaced."""
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous = {}

    def name(self) -> str:
        """The first signal's name (``SIGTERM``), or ``request`` if :meth:`set` had no number."""
        if not self.first:
            return "request"
        try:
            return signal.Signals(self.first).name
        except ValueError:
            return f"signal {self.first}"


#: s to wait for the context to finish shutting down before calling an exception a real error
SHUTDOWN_SETTLE = 0.5


def is_shutdown_race(settle: float = SHUTDOWN_SETTLE) -> bool:
    """True if the default context shuts down within ``settle`` s (the exception was the race)."""
    end = time.monotonic() + settle
    while rclpy.ok():
        if time.monotonic() >= end:
            return False
        time.sleep(0.01)
    return True


__all__ = ["SHUTDOWN_SIGNALS", "SHUTDOWN_SETTLE", "ShutdownSignals", "is_shutdown_race"]
