"""Serialized (CDR) messages without rclpy's per-message Python conversion, for the hot paths.

Why: rclpy turns every received message into a Python object (sub-messages, lists, numpy arrays for
fixed arrays) and every published one back; here that costs 26 us per JointState and 48 us per Imu
received, 13-19 us per message published (``python -m fivebar_ros.bench.executor_bench --only
conversions``), a large part of a node's CPU at 500 Hz. The nodes subscribe ``raw=True`` and read
the few fields they need from the bytes (:func:`read_imu`, :func:`read_joint_state`,
:func:`read_rolling_state`, a few us each), and publish bytes patched into a template that rclpy
serialized itself (:class:`Template`).

Format: XCDR1 little-endian (encapsulation ``00 01 00 00``), what rmw_fastrtps and rmw_cyclonedds
write for ROS 2 types; alignment of a primitive is its size, relative to the byte after the 4-byte
encapsulation header; strings are a uint32 length (with the NUL) and the bytes; a sequence is a
uint32 count and its elements (an empty sequence of doubles has no padding). Readers return None for
any other encapsulation (the caller then uses rclpy.serialization.deserialize_message) and raise
:class:`struct.error` / :class:`ValueError` on truncated data. Templates locate every patched field
by a unique sentinel in rclpy's own serialization and check it, so they cannot disagree with the rmw
about the layout (a field not found exactly once raises :class:`~fivebar_ros.errors.ConfigError`).
test/test_cdr.py compares every reader and template with rclpy's serialization.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Sequence
from typing import Any

from fivebar_ros.errors import ConfigError

#: the nodes use this module's serialized I/O; ``FIVEBAR_CDR=0`` in a node's environment makes them use
#: rclpy's message conversion instead (the A/B switch of the benchmarks, and a way out on an rmw
#: whose serialization the readers do not know: they would fall back message by message anyway)
ENABLED = os.environ.get("FIVEBAR_CDR", "1") != "0"
#: XCDR1 little-endian, no options
CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_D1 = struct.Struct("<d")
_D3 = struct.Struct("<3d")
_DOUBLES: dict[int, struct.Struct] = {}


def _doubles(n: int) -> struct.Struct:
    s = _DOUBLES.get(n)
    if s is None:
        s = _DOUBLES[n] = struct.Struct(f"<{n}d")
    return s


def _align(off: int, n: int) -> int:
    """``off`` (absolute, in the buffer) rounded up to a multiple of ``n`` after the 4-byte header."""
    return off + (-(off - 4) % n)


def _skip_string(b: bytes, off: int) -> int:
    off = _align(off, 4)
    return off + 4 + _U32.unpack_from(b, off)[0]


def _string(b: bytes, off: int) -> tuple[str, int]:
    off = _align(off, 4)
    n = _U32.unpack_from(b, off)[0]
    off += 4
    if n == 0 or off + n > len(b):
        raise ValueError(f"CDR string of length {n} at byte {off} in {len(b)} bytes")
    return b[off:off + n - 1].decode(), off + n


def _double_seq(b: bytes, off: int) -> tuple[tuple[float, ...], int]:
    off = _align(off, 4)
    n = _U32.unpack_from(b, off)[0]
    off += 4
    if n == 0:
        return (), off
    off = _align(off, 8)
    return _doubles(n).unpack_from(b, off), off + 8 * n


def stamp_of(b: bytes) -> tuple[int, int] | None:
    """(sec, nanosec) of a serialized message whose first field is a std_msgs/Header, or None."""
    if b[:4] != CDR_LE:
        return None
    return _TIME.unpack_from(b, 4)  # type: ignore[return-value]


def read_imu(b: bytes) -> tuple[int, int, float, tuple[float, float] | None] | None:
    """sensor_msgs/Imu bytes -> (sec, nanosec, angular_velocity.z rad/s, (linear_acceleration.x, .y)
    m/s^2 or None when ``linear_acceleration_covariance[0] == -1``), or None (not CDR_LE)."""
    if b[:4] != CDR_LE:
        return None
    sec, nsec = _TIME.unpack_from(b, 4)
    off = _align(_skip_string(b, 12), 8)  # orientation (4 d), its covariance (9 d), angular_velocity
    rate = _D1.unpack_from(b, off + 8 * (4 + 9 + 2))[0]
    off += 8 * (4 + 9 + 3 + 9)  # linear_acceleration
    ax, ay, _az = _D3.unpack_from(b, off)
    cov0 = _D1.unpack_from(b, off + 24)[0]
    return sec, nsec, rate, (None if cov0 == -1.0 else (ax, ay))


def read_joint_state(b: bytes) -> tuple[int, int, list[str], tuple[float, ...], tuple[float, ...],
                                         tuple[float, ...]] | None:
    """sensor_msgs/JointState bytes -> (sec, nanosec, names, position, velocity, effort), or None
    (not CDR_LE). Empty sequences are empty tuples."""
    if b[:4] != CDR_LE:
        return None
    sec, nsec = _TIME.unpack_from(b, 4)
    off = _align(_skip_string(b, 12), 4)
    count = _U32.unpack_from(b, off)[0]
    off += 4
    if count > len(b):
        raise ValueError(f"CDR sequence of {count} names in {len(b)} bytes")
    names = []
    for _ in range(count):
        name, off = _string(b, off)
        names.append(name)
    pos, off = _double_seq(b, off)
    vel, off = _double_seq(b, off)
    eff, off = _double_seq(b, off)
    return sec, nsec, names, pos, vel, eff


def read_rolling_state(b: bytes) -> tuple[int, int, bool, str, str, tuple[float, ...]] | None:
    """fivebar_ros/RollingState bytes -> (sec, nanosec, valid, reason, contact_case, the 17 doubles
    phi, phi_dot, phi_g, phi_g_dot, cog_x, cog_y, cog_x_dot, cog_y_dot, theta[4], theta_dot[4],
    closure_residual), or None (not CDR_LE). floor_link and pivot_joint are skipped."""
    if b[:4] != CDR_LE:
        return None
    sec, nsec = _TIME.unpack_from(b, 4)
    off = _skip_string(b, 12)
    valid = b[off] != 0
    reason, off = _string(b, off + 1)
    case, off = _string(b, off)
    off = _skip_string(b, _skip_string(b, off))
    off = _align(off, 8)
    return sec, nsec, valid, reason, case, _doubles(17).unpack_from(b, off)


#: sentinels for the template search: doubles no message holds (tiny, distinct), an int32 for sec
_SENTINEL_BASE = float.fromhex("0x1.5a5a5a5a5a5a5p-1000")
_SENTINEL_SEC = 0x5A5A1234


class Template:
    """A message type's serialization with its numeric fields as patchable slots.

    ``fill(msg)`` sets everything that is *not* patched (strings, sequence lengths, flags);
    ``slots``: field paths of doubles to patch, dotted (``"angular_velocity.z"``), an array or
    sequence field patching all its elements (``"theta"``), or ``"field[i]"`` one element. The
    header stamp is always a slot. :meth:`pack` writes a stamp and the values, in slot order, into a
    copy of the bytes: what ``Publisher.publish`` sends as is (about 1-2 us against 13-19 us for
    rclpy's conversion of the message).
    """

    def __init__(self, msg_type: Any, fill: Callable[[Any], None], slots: Sequence[str]) -> None:
        from rclpy.serialization import serialize_message

        msg = msg_type()
        fill(msg)
        msg.header.stamp.sec, msg.header.stamp.nanosec = _SENTINEL_SEC, 0x2B2B5678
        sentinels: list[float] = []
        self.sizes: list[int] = []
        for path in slots:
            n = _set_sentinels(msg, path, lambda: _SENTINEL_BASE * (1.0 + len(sentinels) / 64.0),
                                    sentinels)
            self.sizes.append(n)
        # rclpy's serialize_message may return more than the message (rmw_fastrtps gives its size
        # estimate, an upper bound): cut at the exact XCDR1 length, what DDS sends and a reader checks
        data = bytes(serialize_message(msg))
        length = 4 + _cdr_length(msg, 0)
        if length > len(data):
            raise ConfigError(f"{msg_type.__name__}: computed CDR length {length} B > the {len(data)} B serialized")
        data = data[:length]
        if data[:4] != CDR_LE or _TIME.unpack_from(data, 4) != (_SENTINEL_SEC, 0x2B2B5678):
            raise ConfigError(f"{msg_type.__name__}: serialization is not CDR little-endian with the stamp first")
        offsets = []
        for v in sentinels:
            packed = _D1.pack(v)
            at = data.find(packed)
            if at < 0 or data.find(packed, at + 1) >= 0:
                raise ConfigError(f"{msg_type.__name__}: a patched field ({v!r}) is not exactly once in its bytes")
            offsets.append(at)
        # contiguous doubles become one struct each (one pack_into per run, not per value)
        self._runs: list[tuple[struct.Struct, int, int, int]] = []  # (struct, offset, first index, count)
        i = 0
        while i < len(offsets):
            j = i + 1
            while j < len(offsets) and offsets[j] == offsets[j - 1] + 8:
                j += 1
            self._runs.append((_doubles(j - i), offsets[i], i, j - i))
            i = j
        self.count = len(offsets)
        self._data = data

    def pack(self, sec: int, nanosec: int, values: Sequence[float]) -> bytes:
        """The message's bytes with stamp (sec, nanosec) and ``values`` (floats, one per double of the
        slots, in order). Raises ValueError on a wrong count."""
        if len(values) != self.count:
            raise ValueError(f"{self.count} values expected, got {len(values)}")
        buf = bytearray(self._data)
        _TIME.pack_into(buf, 4, sec, nanosec)
        for st, off, first, n in self._runs:
            st.pack_into(buf, off, *values[first:first + n])
        return bytes(buf)


_PRIMITIVE_SIZES = {"boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1, "uint16": 2, "int16": 2,
                    "uint32": 4, "int32": 4, "float": 4, "uint64": 8, "int64": 8, "double": 8}


#: the doubles of a RollingState, in message order (the slots of its templates: estimator, mock driver)
ROLLING_STATE_SLOTS = ("phi", "phi_dot", "phi_g", "phi_g_dot", "cog_x", "cog_y", "cog_x_dot", "cog_y_dot", "theta",
                       "theta_dot", "closure_residual")


class TemplateCache:
    """Templates of one message type by the key of their unpatched fields (strings, flags).

    A template is made only for a key seen twice in a row: a text that changes every message (a
    count in a reason, a number in a fault text) would otherwise cost a template (about 0.1 ms) per
    message; :meth:`get` returns None for it and the caller publishes the message. At most ``limit``
    templates are kept (then all are dropped and made again as needed)."""

    def __init__(self, msg_type: Any, slots: Sequence[str], limit: int = 32) -> None:
        self.msg_type, self.slots, self.limit = msg_type, tuple(slots), limit
        self._templates: dict[Any, Template] = {}
        self._last: Any = None

    def get(self, key: Any, fill: Callable[[Any, Any], None]) -> Template | None:
        """The template of ``key`` (made with ``fill(msg, key)`` the second time in a row), or None."""
        tpl = self._templates.get(key)
        if tpl is None:
            repeated, self._last = key == self._last, key
            if not repeated:
                return None
            if len(self._templates) >= self.limit:
                self._templates.clear()
            tpl = self._templates[key] = Template(self.msg_type, lambda m: fill(m, key), self.slots)
        return tpl


def _cdr_length(msg: Any, off: int) -> int:
    """Offset (after the encapsulation header) where ``msg``, serialized at ``off``, ends (XCDR1)."""
    from rosidl_parser.definition import AbstractSequence, AbstractString, Array, BasicType, NamespacedType

    def one(value: Any, slot: Any, off: int) -> int:
        if isinstance(slot, BasicType):
            n = _PRIMITIVE_SIZES[slot.typename]
            return off + (-off % n) + n
        if isinstance(slot, AbstractString):
            off += -off % 4
            return off + 4 + len(value.encode()) + 1
        if isinstance(slot, NamespacedType):
            return _cdr_length(value, off)
        if isinstance(slot, (Array, AbstractSequence)):
            if isinstance(slot, AbstractSequence):
                off += -off % 4
                off += 4
            inner = slot.value_type
            if isinstance(inner, BasicType):
                n = _PRIMITIVE_SIZES[inner.typename]
                return off + ((-off % n) + n * len(value) if len(value) else 0)
            for v in value:
                off = one(v, inner, off)
            return off
        raise ConfigError(f"CDR length of a {type(slot).__name__} field is not implemented")

    names = [n for n in msg.__slots__ if n != "_check_fields"]
    for name, slot in zip(names, type(msg).SLOT_TYPES, strict=True):
        off = one(getattr(msg, name), slot, off)
    return off


def _set_sentinels(msg: Any, path: str, new: Callable[[], float], out: list[float]) -> int:
    """Set the double(s) at ``path`` to sentinels ``new()`` (appended to ``out``); returns how many."""

    def take() -> float:
        v = new()
        out.append(v)
        return v

    *parents, leaf = path.split(".")
    obj = msg
    for p in parents:
        obj = getattr(obj, p)
    index = None
    if leaf.endswith("]"):
        leaf, idx = leaf[:-1].split("[")
        index = int(idx)
    current = getattr(obj, leaf)
    if isinstance(current, float):
        setattr(obj, leaf, take())
        return 1
    values = [float(v) for v in current]
    if index is not None:
        values[index] = take()
        setattr(obj, leaf, values)
        return 1
    if not values:
        raise ConfigError(f"template slot {path!r} is an empty sequence: fill it with its length first")
    setattr(obj, leaf, [take() for _ in values])
    return len(values)


__all__ = ["CDR_LE", "Template", "read_imu", "read_joint_state", "read_rolling_state", "stamp_of"]
