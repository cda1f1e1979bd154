"""Telling rclpy's shutdown races from real errors in a node's ``main``.

On SIGINT/SIGTERM rclpy's signal handler wakes the executor and shuts the context down from another
thread. A wait set being built, or a message being taken, in that window raises ``RCLError``
("context is not valid") or pybind11's ``RuntimeError`` ("Unable to convert call argument") instead
of ``ExternalShutdownException``; the context may still report ok for a moment after the exception.
:func:`fivebar_ros.nodes.run.run_node` (every node's ``main``) uses :func:`is_shutdown_race` for that.
"""

from __future__ import annotations

import time

import rclpy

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
