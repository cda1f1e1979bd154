"""A socketcand server: one python-can bus served over TCP in socketcand's raw mode.

socketcand (github.com/linux-can/socketcand) is the daemon that exposes a SocketCAN interface over
TCP; python-can's ``socketcand`` interface is its client. This module is the server side for a
python-can bus of this process, so that a bus can be reached from another process (or computer)
without a kernel CAN interface: the robot emulator in a process of its own on a machine without
``vcan``, or a CAN adapter on a small computer beside the robot. The driver then opens
``can_interface: socketcand`` with the server's host and port in python-can's configuration
(``CAN_CONFIG='{"host": "127.0.0.1", "port": 29536}'`` or a ``[default]`` section of ``~/can.conf``).

The protocol's raw mode only (what the python-can client speaks), one client at a time:

- server ``< hi >``; client ``< open CHANNEL >``, server ``< ok >``; client ``< rawmode >``, server
  ``< ok >``;
- then every frame of the bus goes to the client as ``< frame ID SEC.USEC DATA >`` (ID 3 hex digits
  for a standard id, 8 for an extended one; DATA the bytes as contiguous hex, socketcand's format) and
  every ``< send ID DLC B0 B1 ... >`` of the client is sent on the bus.

A malformed command is counted (``malformed``) and dropped; it never reaches the bus. Frames
the bus receives before the client's raw mode is settled (``SETTLE_S`` after the last ``< ok >``,
because python-can's client reads the handshake's replies as whole segments and a frame in the
same segment would break its handshake) are dropped and counted (``dropped_settling``).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

SETTLE_S = 0.05
"""s after the raw mode's ``< ok >`` before frames go to the client (see the module docstring)."""

MAX_COMMAND_CHARS = 256
"""A command longer than this without its closing ``>`` is malformed (a CAN FD frame is < 220)."""

RECV_POLL_S = 0.05
"""s the bus-to-client thread waits per ``recv`` (the bound of its reaction to a disconnect)."""


@dataclass
class ServerCounters:
    """What the server did, for tests and benchmarks (thread-safe enough: ints written by one thread each)."""

    clients: int = 0
    to_client: int = 0
    to_bus: int = 0
    malformed: int = 0
    dropped_settling: int = 0
    send_errors: int = 0


def frame_to_ascii(msg: can.Message) -> str:
    """``msg`` as socketcand's raw-mode ``< frame ... >`` (timestamp ``msg.timestamp``, s)."""
    ident = f"{msg.arbitration_id & 0x1FFFFFFF:08X}" if msg.is_extended_id else f"{msg.arbitration_id & 0x7FF:03X}"
    sec = int(msg.timestamp)
    usec = int(round((msg.timestamp - sec) * 1e6))
    if usec >= 1_000_000:
        sec, usec = sec + 1, usec - 1_000_000
    return f"< frame {ident} {sec}.{usec:06d} {bytes(msg.data).hex().upper()} >"


def parse_send(command: str) -> can.Message:
    """A client's ``< send ID DLC B0 B1 ... >`` as a message; ``ValueError`` naming what is wrong."""
    if not (command.startswith("< send ") and command.endswith(" >")):
        raise ValueError(f"not a send command: {command!r}")
    parts = command[7:-2].split()
    if len(parts) < 2:
        raise ValueError(f"send command without id and length: {command!r}")
    ident_s, dlc_s, data_s = parts[0], parts[1], parts[2:]
    ident, dlc = int(ident_s, 16), int(dlc_s, 16)
    extended = len(ident_s) > 3
    if ident > (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"id {ident_s} is out of range in {command!r}")
    if dlc != len(data_s) or dlc > 8:
        raise ValueError(f"length {dlc_s} does not match {len(data_s)} data bytes (at most 8) in {command!r}")
    data = bytes(int(b, 16) for b in data_s)  # int() raises on a byte that is not hex; bytes() on one > 0xff
    return can.Message(arbitration_id=ident, is_extended_id=extended, data=data, dlc=dlc)


class SocketcandServer:
    """Serve the bus ``open_bus(channel)`` gives to socketcand clients on ``host``:``port``.

    Args:
        open_bus: opens the bus of the channel a client names (called once per client; the bus is
            shut down when the client leaves).
        host: address to listen on (``127.0.0.1``: this machine only).
        port: TCP port; 0 lets the system choose one (read :attr:`port` after :meth:`start`).
    """

    def __init__(self, open_bus: Callable[[str], can.BusABC], host: str = "127.0.0.1", port: int = 0) -> None:
        self._open_bus = open_bus
        self._listener = socket.create_server((host, port))
        self.host, self.port = self._listener.getsockname()[:2]
        self.counters = ServerCounters()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> SocketcandServer:
        """Accept clients from a thread of this process, one after the other."""
        self._thread = threading.Thread(target=self._serve, name=f"socketcand[{self.port}]", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Close the listener and the present client's connection; join the thread."""
        self._stop.set()
        try:
            self._listener.close()
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            self.counters.clients += 1
            with conn:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._session(conn)

    def _session(self, conn: socket.socket) -> None:
        """One client: the handshake, then both directions until it leaves."""
        reader = _CommandReader(conn, self.counters)
        conn.sendall(b"< hi >")
        opened = reader.next()
        if opened is None or not opened.startswith("< open ") or not opened.endswith(" >"):
            self.counters.malformed += opened is not None
            return
        bus = self._open_bus(opened[7:-2].strip())
        try:
            conn.sendall(b"< ok >")
            if reader.next() != "< rawmode >":
                self.counters.malformed += 1
                return
            conn.sendall(b"< ok >")
            gone = threading.Event()
            out = threading.Thread(target=self._to_client, args=(bus, conn, gone), name="socketcand-out", daemon=True)
            out.start()
            self._to_bus(reader, bus)
            gone.set()
            out.join(timeout=2.0)
        finally:
            bus.shutdown()

    def _to_client(self, bus: can.BusABC, conn: socket.socket, gone: threading.Event) -> None:
        settled = time.monotonic() + SETTLE_S
        while not (gone.is_set() or self._stop.is_set()):
            try:
                msg = bus.recv(timeout=RECV_POLL_S)
            except (can.CanError, OSError):
                return
            if msg is None:
                continue
            if time.monotonic() < settled:
                self.counters.dropped_settling += 1
                continue
            try:
                conn.sendall(frame_to_ascii(msg).encode("ascii"))
            except OSError:
                return
            self.counters.to_client += 1

    def _to_bus(self, reader: _CommandReader, bus: can.BusABC) -> None:
        while not self._stop.is_set():
            command = reader.next()
            if command is None:
                return
            try:
                msg = parse_send(command)
            except ValueError:
                self.counters.malformed += 1
                continue
            try:
                bus.send(msg)
            except (can.CanError, OSError, ValueError):
                self.counters.send_errors += 1
                continue
            self.counters.to_bus += 1


class _CommandReader:
    """The client's ``< ... >`` commands, one at a time, from a TCP stream that splits them anywhere."""

    def __init__(self, conn: socket.socket, counters: ServerCounters) -> None:
        self._conn = conn
        self._buf = ""
        self._counters = counters

    def next(self) -> str | None:
        """The next whole command (``None`` when the client has left)."""
        while True:
            start = self._buf.find("<")
            end = self._buf.find(">", start + 1) if start >= 0 else -1
            if end >= 0:
                self._counters.malformed += bool(self._buf[:start].strip())  # text before the command
                inner = self._buf.rfind("<", start, end)
                if inner > start:  # an unclosed "<" before this command: drop it
                    self._counters.malformed += 1
                    start = inner
                command, self._buf = self._buf[start:end + 1], self._buf[end + 1:]
                return command
            if start < 0:
                self._counters.malformed += bool(self._buf.strip())  # text outside any command
                self._buf = ""
            elif len(self._buf) - start > MAX_COMMAND_CHARS:
                self._counters.malformed += 1  # no closing ">": resynchronise on the next "<"
                nxt = self._buf.find("<", start + 1)
                self._buf = self._buf[nxt:] if nxt >= 0 else ""
            try:
                chunk = self._conn.recv(4096)
            except OSError:
                return None
            if not chunk:
                return None
            self._buf += chunk.decode("ascii", errors="replace")
