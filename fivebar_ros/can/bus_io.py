"""The python-can bus itself: open, send, close, restart; shared by the driver node and the robot emulator.

Nothing here decides anything: the driver core computes the frames, the callers count what fails.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterable
from typing import Any

import can

SEND_ERRORS = (can.CanError, OSError, ValueError)
"""What ``bus.send`` raises for a frame that did not go out (full queue, bus-off, closed bus)."""


def open_bus(interface: str, channel: str, bitrate: int | None = None, *, error_frames: bool = False) -> can.BusABC:
    """A python-can bus that does not receive its own frames.

    ``bitrate`` bit/s is passed to interfaces that set it (socketcan's is the interface's, set with
    ``ip link``, so it is not passed there); ``error_frames`` asks socketcan for error frames (they
    give the bus state)."""
    kwargs: dict[str, Any] = {"receive_own_messages": False}
    if interface == "socketcan":
        if error_frames:
            kwargs["ignore_rx_error_frames"] = False
    elif bitrate is not None:
        kwargs["bitrate"] = bitrate
    return can.Bus(interface=interface, channel=channel, **kwargs)


def send_frames(bus: can.BusABC | None, frames: Iterable[can.Message], timeout: float,
                on_error: Callable[[can.Message, BaseException], None] | None = None) -> int:
    """Send ``frames`` in order, each blocking at most ``timeout`` s; a failed one is passed to
    ``on_error`` and the rest still go. Returns the number sent (0 without a bus)."""
    if bus is None:
        return 0
    sent = 0
    for msg in frames:
        try:
            bus.send(msg, timeout=timeout)
            sent += 1
        except SEND_ERRORS as exc:
            if on_error is not None:
                on_error(msg, exc)
    return sent


def close_bus(bus: can.BusABC | None) -> None:
    """Shut ``bus`` down; a bus that fails to close is closed as far as the caller is concerned."""
    if bus is None:
        return
    try:
        bus.shutdown()
    except Exception:  # noqa: BLE001 - python-can backends raise many types here
        pass


def socketcan_restart(channel: str) -> str:
    """``ip link set <channel> type can restart`` (needs CAP_NET_ADMIN); returns what happened."""
    try:
        done = subprocess.run(["ip", "link", "set", channel, "type", "can", "restart"], capture_output=True,
                              text=True, timeout=2.0, check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"ip link restart not run ({err}); relying on restart-ms"
    if done.returncode != 0:
        return f"ip link restart failed ({done.stderr.strip() or done.returncode}); relying on restart-ms"
    return "ip link restart done"


def virtual_channel_buses(channel: str) -> set[int]:
    """Identities of the buses open on a python-can ``virtual`` channel (a new one: a host reopened)."""
    from can.interfaces import virtual

    with virtual.channels_lock:
        return {id(q) for q in virtual.channels.get(channel, [])}
