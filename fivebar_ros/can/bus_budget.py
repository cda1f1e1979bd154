"""CAN bus budget: worst-case bit-stuffed frame lengths against the bus capacity.

A classic CAN 2.0A (11-bit id) data frame with ``n`` data bytes has ``8n + 44`` bits before
stuffing: SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15, CRC delimiter 1, ACK 2, EOF 7.
Stuff bits are inserted after every 5 equal bits in the 34 + 8n bits from SOF to the end of the CRC;
the worst case is ``floor((34 + 8n - 1) / 4)`` of them (Davis, Burns, Bril, Lukkien, "Controller Area
Network (CAN) schedulability analysis: refuted, revisited and revised", Real-Time Systems 35, 2007,
eq. for C_m with g = 34). Hence

    bits(n) = 8n + 44 + floor((34 + 8n - 1) / 4)        e.g. 132 bits for 8 bytes

Davis et al. also count the 3-bit interframe space (their total is 8n + 47 + ...); pass
``interframe=True`` to include it. The load is the sum over frames of bits * rate, over the bitrate;
above :data:`WARN_LOAD` (50 %) arbitration delays become significant and the driver warns.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

WARN_LOAD = 0.5
"""Load fraction above which the driver warns at configure."""

INTERFRAME_BITS = 3


def frame_bits(data_length: int, interframe: bool = False) -> int:
    """Worst-case length in bits of a stuffed 11-bit classic CAN data frame with ``data_length`` bytes."""
    if not 0 <= data_length <= 8:
        raise ValueError(f"classic CAN data length must be 0..8 bytes, got {data_length!r}")
    n8 = 8 * data_length
    bits = n8 + 44 + (34 + n8 - 1) // 4
    return bits + (INTERFRAME_BITS if interframe else 0)


@dataclass(frozen=True)
class FrameRate:
    """One periodic frame on the bus: ``name``, data length (bytes), rate (frames/s)."""

    name: str
    data_length: int
    rate: float


@dataclass(frozen=True)
class BusBudget:
    """Result of :func:`bus_load`: bits/s and frames/s on the bus, load fraction of the bitrate."""

    bitrate: int
    bits_per_second: float
    frames_per_second: float
    load: float
    frames: tuple[FrameRate, ...]

    @property
    def warning(self) -> bool:
        """True if the load is above :data:`WARN_LOAD`."""
        return self.load > WARN_LOAD

    def summary(self) -> str:
        """One line for a log, e.g. ``bus load 40.7% (406600 bit/s of 1000000, 3550 frames/s, ...)``."""
        text = (
            f"bus load {100.0 * self.load:.1f}% ({self.bits_per_second:.0f} bit/s of {self.bitrate}, "
            f"{self.frames_per_second:.0f} frames/s, worst-case stuffed 11-bit frames)"
        )
        if self.warning:
            text += f": above {100.0 * WARN_LOAD:.0f}%, expect arbitration delays"
        return text


def bus_load(frames: Iterable[FrameRate], bitrate: int, interframe: bool = False) -> BusBudget:
    """Load fraction of ``frames`` (each at its rate, frames/s) on a bus of ``bitrate`` bit/s."""
    if bitrate <= 0:
        raise ValueError(f"bitrate must be positive, got {bitrate!r}")
    frames = tuple(frames)
    bits = sum(frame_bits(f.data_length, interframe) * f.rate for f in frames)
    count = sum(f.rate for f in frames)
    return BusBudget(
        bitrate=bitrate, bits_per_second=bits, frames_per_second=count, load=bits / bitrate, frames=frames
    )


def cycle_load(
    frames_per_cycle: Iterable[tuple[str, int]],
    control_rate: float,
    bitrate: int,
    periodic: Iterable[FrameRate] = (),
    interframe: bool = False,
) -> BusBudget:
    """Load of ``frames_per_cycle`` ((name, data length) sent once per control cycle at
    ``control_rate`` Hz) plus ``periodic`` frames with their own rates."""
    frames = [FrameRate(name, n, control_rate) for name, n in frames_per_cycle]
    frames.extend(periodic)
    return bus_load(frames, bitrate, interframe)
