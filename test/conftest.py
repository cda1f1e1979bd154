"""Shared pytest setup for fivebar_ros.

- DDS traffic stays on this machine: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, and a ROS_DOMAIN_ID
  unique to this test run unless one is already set (scripts/env.sh sets one per shell).
- Fixtures ``install_prefix`` (the colcon install prefix of fivebar_ros, install/fivebar_ros) and
  ``node_executable`` (a function: node name -> path of lib/fivebar_ros/<name>).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

from fivebar_ros.resources import install_prefix as _install_prefix

# Before anything imports rclpy: rcl reads these at rclpy.init().
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "fivebar_ros"


def _find_install_prefix() -> Path | None:
    try:
        return _install_prefix()
    except FileNotFoundError:
        return None


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def install_prefix() -> Path:
    """The colcon install prefix of fivebar_ros (normally <repo>/install/fivebar_ros)."""
    prefix = _find_install_prefix()
    if prefix is None or not prefix.is_dir():
        pytest.fail("fivebar_ros is not built: run `make setup` (colcon build) first")
    return prefix


@pytest.fixture(scope="session")
def node_executable(install_prefix: Path) -> Callable[[str], Path]:
    """Return a function mapping a node name (driver, estimator, ...) to its executable."""

    def lookup(name: str) -> Path:
        path = install_prefix / "lib" / PACKAGE / name
        if not (path.is_file() and os.access(path, os.X_OK)):
            pytest.fail(f"node executable {path} is missing or not executable")
        return path

    return lookup
