"""A raw CAN log (the driver's ``can_log``: .blf, .asc, candump .log) decoded offline into what the
driver published: joint samples (rad, rad/s, N m, joint side) and gyro rates (rad/s).

The received frames are fed, in the log's order and at their logged receive times, through a
:class:`~fivebar_ros.can.driver_core.DriverCore` of the device table, and a sample is taken after
each frame exactly as the driver does on receipt (a joint sample once every encoder joint has
reported again, a gyro sample per rate frame). So a log decodes to the driver's joint_states and imu
values, with stamps on the log's clock (BLF keeps its own time origin). Nothing here imports rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from fivebar_ros.can.can_log import NS_PER_S, SUFFIXES
from fivebar_ros.can.dbc_codec import DbcCodec
from fivebar_ros.can.devices import PROTOCOL_DBC, DeviceTable
from fivebar_ros.can.driver_core import DriverCore
from fivebar_ros.errors import ConfigError

__all__ = ["DecodedLog", "decode_log", "is_can_log"]


def is_can_log(path: str | Path) -> bool:
    """True if ``path`` has the suffix of a python-can log the driver writes."""
    return Path(path).suffix.lower() in SUFFIXES


@dataclass
class DecodedLog:
    """The driver's view of a log: ``joint_t`` (N,) s, ``position``/``velocity``/``effort`` (N x J) in
    rad, rad/s, N m (NaN effort: no torque sensor), ``gyro_t`` (M,) s, ``gyro`` (M,) rad/s about the
    gyro link's z, and the frame counts (received, sent, not the table's)."""

    source: str
    joints: tuple[str, ...]
    joint_t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    gyro_t: np.ndarray
    gyro: np.ndarray
    gyro_link: str | None
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """s, from the first to the last sample."""
        t = np.concatenate([self.joint_t, self.gyro_t])
        return float(t.max() - t.min()) if len(t) else 0.0


def _read(path: Path) -> list[can.Message]:
    if path.suffix.lower() not in SUFFIXES:
        raise ConfigError(f"CAN log {str(path)!r}: the suffix must be one of {', '.join(SUFFIXES)}, got {path.suffix!r}")
    if not path.is_file():
        raise ConfigError(f"CAN log {str(path)!r} does not exist")
    try:
        return list(can.LogReader(path))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read CAN log {str(path)!r}: {exc}") from None


def decode_log(path: str | Path, table: DeviceTable, codec: DbcCodec | None = None) -> DecodedLog:
    """Decode the received frames of ``path`` through ``table`` (module docstring).

    Raises ConfigError for an unreadable log, one without received frames, or one none of whose
    received frames is a receive id of the table (a log of another device table).
    """
    path = Path(path)
    frames = _read(path)
    rx = [m for m in frames if m.is_rx]
    if not rx:
        raise ConfigError(f"CAN log {str(path)!r} holds no received frame")
    if codec is None and any(d.protocol == PROTOCOL_DBC for d in table.devices.values()):
        codec = DbcCodec.load()
    core = DriverCore(table, codec)
    joint_rows: list[tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = []
    gyro_rows: list[tuple[int, float]] = []
    kinds: dict[str, int] = {}
    joints: tuple[str, ...] = tuple(table.encoder_joints())
    for msg in rx:
        now = round(msg.timestamp * NS_PER_S)
        kind = core.on_frame(msg, now)
        kinds[str(kind)] = kinds.get(str(kind), 0) + 1
        if kind == "joint":
            sample = core.complete_sample()
            if sample is not None:
                joints = tuple(sample.names)
                joint_rows.append((sample.stamp_ns, sample.position, sample.velocity, sample.effort))
        elif kind == "gyro":
            g = core.gyro_sample()
            if g is not None:
                gyro_rows.append((g.stamp_ns, g.rate))
    if not joint_rows and not gyro_rows:
        raise ConfigError(f"CAN log {str(path)!r}: none of its {len(rx)} received frames decodes to a joint or gyro "
                          f"sample of the device table {table.source} (a log of another device table?)")
    counts = {"received": len(rx), "sent": len(frames) - len(rx), **{f"received_{k}": v for k, v in kinds.items()}}
    n = len(joints)

    def column(i: int) -> np.ndarray:
        return np.array([r[i] for r in joint_rows], dtype=float).reshape(len(joint_rows), n)

    gyros = table.gyros()
    return DecodedLog(
        source=str(path), joints=joints,
        joint_t=np.array([r[0] for r in joint_rows], dtype=float) / NS_PER_S,
        position=column(1), velocity=column(2), effort=column(3),
        gyro_t=np.array([r[0] for r in gyro_rows], dtype=float) / NS_PER_S,
        gyro=np.array([r[1] for r in gyro_rows], dtype=float),
        gyro_link=gyros[0].link if gyros else None, counts=counts)
