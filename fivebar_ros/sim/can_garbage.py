"""Garbage frames for the CAN robot emulator's fault injection: what a noisy or misconfigured bus carries.

Kinds (:data:`GARBAGE_KINDS`): ``unknown_id`` (an id no device and no DBC message uses, 0..8 random
bytes), ``short`` (a known DBC receive id with 3 bytes), ``extended`` and ``remote`` (a known
receive id as an extended or a remote frame), ``bad_enum`` (a heartbeat with an out-of-range
state), ``mit_short`` (a 3-byte MIT reply).
"""

from __future__ import annotations

import random

import can

from fivebar_ros.can.dbc_codec import DbcCodec
from fivebar_ros.can.devices import PROTOCOL_MIT, DeviceTable

GARBAGE_KINDS = ("unknown_id", "short", "extended", "remote", "bad_enum", "mit_short")
_RX_KEYS = ("feedback", "rate", "heartbeat", "reply")


class GarbageFrames:
    """Garbage frames for the devices of ``table``, drawn with ``rng`` (the emulator's generator)."""

    def __init__(self, table: DeviceTable, codec: DbcCodec | None, rng: random.Random) -> None:
        self.table = table
        self.codec = codec
        self.rng = rng
        devices = list(table.devices.values())
        self._used = {i for d in devices for i in d.can_ids.values()} | set(codec.frame_ids() if codec else ())
        self._known = sorted({d.can_ids[k] for d in devices for k in _RX_KEYS if k in d.can_ids})
        self._heartbeats = [d.can_ids["heartbeat"] for d in devices if "heartbeat" in d.can_ids]
        self._replies = [d.can_ids["reply"] for d in devices if d.protocol == PROTOCOL_MIT]

    def kinds(self) -> list[str]:
        """The kinds that apply to the table (``mixed`` cycles through these)."""
        kinds = ["unknown_id", "short", "extended", "remote"]
        if self.codec is not None and self._heartbeats:
            kinds.append("bad_enum")
        if self._replies:
            kinds.append("mit_short")
        return kinds

    def frame(self, kind: str) -> can.Message | None:
        """One garbage frame of ``kind`` (None if the table has nothing it applies to)."""
        rng = self.rng
        if kind == "unknown_id":
            while True:
                frame_id = rng.randrange(0x7FF)
                if frame_id not in self._used:
                    break
            return can.Message(arbitration_id=frame_id, is_extended_id=False,
                               data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
        if kind == "short":
            dbc_ids = [i for i in self._known if self.codec is not None and self.codec.knows(i)]
            if not dbc_ids:
                return None
            return can.Message(arbitration_id=rng.choice(dbc_ids), is_extended_id=False, data=b"\x01\x02\x03")
        if kind == "extended":
            return can.Message(arbitration_id=rng.choice(self._known), is_extended_id=True, data=bytes(8))
        if kind == "remote":
            return can.Message(arbitration_id=rng.choice(self._known), is_extended_id=False, is_remote_frame=True, dlc=8)
        if kind == "bad_enum":
            if not self._heartbeats:
                return None
            return can.Message(arbitration_id=rng.choice(self._heartbeats), is_extended_id=False,
                               data=bytes([9, 0, 30, 0]))
        if kind == "mit_short":
            if not self._replies:
                return None
            return can.Message(arbitration_id=self._replies[0], is_extended_id=False, data=bytes([1, 2, 3]))
        raise ValueError(f"garbage kind {kind!r} is not one of {GARBAGE_KINDS}")
