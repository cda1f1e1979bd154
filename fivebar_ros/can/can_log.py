"""Raw CAN logs: every frame the driver sends and receives, written and replayed with python-can.

:class:`FrameLog` writes the driver's view of the bus to a python-can log (``can.Logger``: the format
from the suffix, ``.blf``, ``.asc`` or candump ``.log``): each received frame with its receive time
on the driver's clock (the time its samples are stamped with), ``is_rx`` true; each sent frame with
its send time, ``is_rx`` false. :class:`LogReplay` reads such a log back (``can.LogReader``) and hands
out the received frames up to a time (the log's first frame at the replay's first step, the others at
their recorded intervals after it), so a recorded run can be fed through the driver on a virtual bus
in lockstep on simulated time (the driver's stepped mode) and analysed, or tested, without the robot.
Nothing here imports rclpy.
"""

from __future__ import annotations

import copy
import threading
from pathlib import Path

import can
from can.util import channel2int

from fivebar_ros.errors import ConfigError

SUFFIXES = (".blf", ".asc", ".log")
NS_PER_S = 1_000_000_000
TIME_RESOLUTION_NS = 1_000
"""The coarsest timestamp of the three formats (ASC and candump: microseconds): a frame is due at the
first time within this of its recorded one."""


def _check_suffix(path: Path) -> None:
    if path.suffix.lower() not in SUFFIXES:
        raise ConfigError(f"CAN log {str(path)!r}: the suffix must be one of {', '.join(SUFFIXES)} "
                          f"(python-can's BLF, ASC and candump formats), got {path.suffix!r}")


class FrameLog:
    """A python-can log of the frames the driver sends and receives (thread-safe: the reader, the
    tick and the executor all write to it). Raises ConfigError for a suffix python-can cannot write
    or a file that cannot be opened."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        _check_suffix(self.path)
        self._writer: can.io.generic.MessageWriter | None
        try:
            self._writer = can.Logger(self.path)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot open CAN log {str(self.path)!r}: {exc}") from None
        self._lock = threading.Lock()
        self.frames = 0
        # BLF stores the channel as an unsigned 16-bit number (python-can: the name's trailing digits,
        # + 1): a name ending in a larger number would make every write raise (and the driver drop the frame)
        self._blf = self.path.suffix.lower() == ".blf"

    def write(self, msg: can.Message, now_ns: int, rx: bool) -> None:
        """Log ``msg`` (received if ``rx``, else sent) at ``now_ns`` of the driver's clock."""
        entry = copy.copy(msg)
        entry.timestamp = now_ns / NS_PER_S
        entry.is_rx = rx
        if self._blf:
            number = channel2int(entry.channel)
            if number is not None and not 0 <= number < 0xFFFF:
                entry.channel = None  # the writer's default channel
        with self._lock:
            if self._writer is None:
                return
            self._writer.on_message_received(entry)
            self.frames += 1

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        with self._lock:
            writer, self._writer = self._writer, None
        if writer is not None:
            writer.stop()


class LogReplay:
    """The received frames of a python-can log, in order, handed out by time (:meth:`until`).

    Raises ConfigError for a missing file, an unknown suffix or a log without received frames.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        _check_suffix(self.path)
        if not self.path.is_file():
            raise ConfigError(f"CAN log {str(self.path)!r} does not exist")
        try:
            frames = [m for m in can.LogReader(self.path) if m.is_rx]
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read CAN log {str(self.path)!r}: {exc}") from None
        if not frames:
            raise ConfigError(f"CAN log {str(self.path)!r} holds no received frame")
        self._frames = frames
        self._next = 0
        self._offset_ns: int | None = None  # the replay's clock minus the log's (BLF keeps no epoch time)

    @property
    def start_ns(self) -> int:
        """Receive time of the first frame, ns."""
        return round(self._frames[0].timestamp * NS_PER_S)

    @property
    def end_ns(self) -> int:
        """Receive time of the last frame, ns."""
        return round(self._frames[-1].timestamp * NS_PER_S)

    def __len__(self) -> int:
        return len(self._frames)

    def until(self, t_ns: int) -> list[can.Message]:
        """The frames not handed out yet whose receive time is at or before ``t_ns`` (within the
        formats' resolution, :data:`TIME_RESOLUTION_NS`). The first call's ``t_ns`` is the first
        frame's time: the log's times count from there (BLF files keep their own time origin)."""
        if self._offset_ns is None:
            self._offset_ns = t_ns - self.start_ns
        out = []
        frames = self._frames
        due = t_ns - self._offset_ns + TIME_RESOLUTION_NS // 2
        while self._next < len(frames) and round(frames[self._next].timestamp * NS_PER_S) <= due:
            msg = copy.copy(frames[self._next])
            msg.timestamp = 0.0  # the virtual bus stamps its own send time
            out.append(msg)
            self._next += 1
        return out
