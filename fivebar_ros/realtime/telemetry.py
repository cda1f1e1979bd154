"""The loop's topics leave it through a latest-value hand-off to a thread of their own.

:class:`Telemetry` is ``realtime_tools::RealtimePublisher``'s structure in Python: the loop thread
offers each cycle's record with a non-blocking try-lock (a record offered while the publisher thread
holds the slot is not kept: counted ``busy``; one overwritten before the thread took it: ``dropped``),
and a thread of its own converts and publishes what it finds, so that DDS never runs on the loop's
thread. ``every`` > 1 offers one cycle in that many (the telemetry rate). In ``lossless`` mode
(simulated time: the loop runs as fast as it can and every message of a cycle must go out, as in the
lockstep suite) the offer waits until the previous record is published, so nothing is lost and the
loop is paced by the publisher instead.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")

#: s, the longest the publisher thread waits before it looks at the stop flag again
WAKE_TIMEOUT = 0.05


class Telemetry(Generic[T]):
    """Records offered by the loop, published by a thread of their own (module docstring).

    Args:
        publish: called on the telemetry thread with each record taken (exceptions are counted in
            ``errors`` and the newest kept in ``last_error``; the thread goes on).
        every: offer one cycle in ``every`` (>= 1).
        lossless: wait for the previous record instead of dropping it (simulated time only).
    """

    def __init__(self, publish: Callable[[T], None], every: int = 1, lossless: bool = False,
                 name: str = "telemetry") -> None:
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every!r}")
        self.publish = publish
        self.every = int(every)
        self.lossless = bool(lossless)
        self.name = name
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._taken = threading.Event()
        self._taken.set()
        self._value: T | None = None
        self._n = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.offered = 0
        self.published = 0
        self.dropped = 0
        self.busy = 0
        self.errors = 0
        self.last_error = ""

    def offer(self, value: T) -> bool:
        """The loop thread's hand-off: never blocks unless ``lossless``. Returns whether it was kept."""
        self._n += 1
        if self._n < self.every:
            return False
        self._n = 0
        if self.lossless:
            while not self._taken.wait(WAKE_TIMEOUT):
                if self._stop.is_set():
                    return False
        if not self._lock.acquire(blocking=False):
            self.busy += 1
            return False
        try:
            if self._value is not None:
                self.dropped += 1
            self._value = value
            self._taken.clear()
            self.offered += 1
        finally:
            self._lock.release()
        self._ready.set()
        return True

    def _take(self) -> T | None:
        with self._lock:
            value, self._value = self._value, None
            self._ready.clear()
            return value

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._ready.wait(WAKE_TIMEOUT):
                continue
            value = self._take()
            if value is None:
                continue
            try:
                self.publish(value)
                self.published += 1
            except Exception as exc:  # noqa: BLE001 - one failed publish must not stop the telemetry
                self.errors += 1
                self.last_error = repr(exc)
            finally:
                self._taken.set()

    def start(self) -> Telemetry[T]:
        """Start the publisher thread."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self

    def stop(self, flush: bool = True) -> None:
        """Stop the thread (``flush``: the record waiting is published first)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if flush:
            value = self._take()
            if value is not None:
                try:
                    self.publish(value)
                    self.published += 1
                except Exception as exc:  # noqa: BLE001
                    self.errors += 1
                    self.last_error = repr(exc)
        self._taken.set()

    def counters(self) -> dict[str, int]:
        """The hand-off's counters by name (diagnostics)."""
        return {"telemetry_offered": self.offered, "telemetry_published": self.published,
                "telemetry_dropped": self.dropped, "telemetry_busy": self.busy, "telemetry_errors": self.errors}
