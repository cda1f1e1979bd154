"""The colcon install tree and the generated interfaces (fivebar_ros.msg)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

NODES = ("driver", "estimator", "controller", "mock_driver", "robot")
TOOLS = {
    "fivebar-sim": "fivebar_ros.cli.sim",
    "fivebar-singularity-map": "fivebar_ros.cli.singularity_map",
    "fivebar-trial": "fivebar_ros.cli.trial",
    "fivebar-plot": "fivebar_ros.cli.plot",
}


def _is_executable(path: Path) -> bool:
    return path.is_file() and os.access(path, os.X_OK)


@pytest.mark.parametrize("name", NODES)
def test_node_executables(node_executable: Callable[[str], Path], name: str) -> None:
    path = node_executable(name)
    text = path.read_text()
    assert text.startswith("#!/usr/bin/env python3\n"), f"{path} has shebang {text.splitlines()[0]!r}"
    assert f"from fivebar_ros.nodes.{name} import main" in text, f"{path} does not launch fivebar_ros.nodes.{name}"


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_cli_tools(install_prefix: Path, tool: str) -> None:
    path = install_prefix / "bin" / tool
    assert _is_executable(path), f"{path} is missing or not executable"
    assert f"from {TOOLS[tool]} import main" in path.read_text()


def test_share_dirs(install_prefix: Path, repo_root: Path) -> None:
    share = install_prefix / "share" / "fivebar_ros"
    for sub in ("config", "launch", "msg"):
        assert (share / sub).is_dir(), f"{share / sub} is missing"
    assert (share / "package.xml").is_file()
    for name in ("RollingState", "ControllerStatus"):
        assert (share / "msg" / f"{name}.msg").is_file()
    for src in (repo_root / "config").iterdir():
        if src.is_file() and not src.name.startswith("."):
            assert (share / "config" / src.name).is_file(), f"config/{src.name} is not installed"


def test_python_package_installed(install_prefix: Path) -> None:
    site = install_prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    pkg = site / "fivebar_ros"
    assert (pkg / "__init__.py").is_file()
    assert (pkg / "msg" / "__init__.py").is_file(), "generated fivebar_ros.msg is not installed"
    assert (pkg / "resources.py").is_file(), "the package's own modules are not installed"


def test_config_dir_from_install(install_prefix: Path) -> None:
    from fivebar_ros import config_dir

    env = {k: v for k, v in os.environ.items() if k != "FIVEBAR_CONFIG_DIR"}
    if str(install_prefix) not in os.environ.get("AMENT_PREFIX_PATH", ""):
        pytest.skip("install prefix is not on AMENT_PREFIX_PATH (scripts/env.sh not sourced)")
    out = subprocess.run(
        [sys.executable, "-c", "from fivebar_ros import config_dir; print(config_dir())"],
        env=env, capture_output=True, text=True, check=True, cwd="/",
    ).stdout.strip()
    assert Path(out) == install_prefix / "share" / "fivebar_ros" / "config"
    assert config_dir().is_dir()


def test_core_import_does_not_import_rclpy() -> None:
    code = "import sys, fivebar_ros, fivebar_ros.resources; assert 'rclpy' not in sys.modules, sorted(sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True, cwd="/")


def _roundtrip(msg: Any) -> Any:
    from rclpy.serialization import deserialize_message, serialize_message

    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 0
    return deserialize_message(data, type(msg))


def _assert_fields_equal(a: Any, b: Any) -> None:
    for field in a.get_fields_and_field_types():
        va, vb = getattr(a, field), getattr(b, field)
        if hasattr(va, "get_fields_and_field_types"):
            _assert_fields_equal(va, vb)
        elif isinstance(va, (str, bool, int, float)):
            assert va == vb, field
        else:
            np.testing.assert_array_equal(np.asarray(va), np.asarray(vb), err_msg=field)


def test_rolling_state_roundtrip() -> None:
    from fivebar_ros.msg import RollingState

    m = RollingState()
    assert m.valid is False and len(m.theta) == 4 and len(m.theta_dot) == 4
    m.header.stamp.sec = 1234
    m.header.stamp.nanosec = 567_000_000
    m.header.frame_id = "floor"
    m.valid = True
    m.reason = ""
    m.contact_case = "A"
    m.floor_link = "base_link"
    m.pivot_joint = "right_base_joint"
    m.phi = 0.1
    m.phi_dot = -0.2
    m.phi_g = 1.2
    m.phi_g_dot = 0.3
    m.cog_x = -0.05
    m.cog_y = 0.12
    m.cog_x_dot = 0.01
    m.cog_y_dot = -0.02
    m.theta = [1.1, 2.2, 3.3, -4.4]
    m.theta_dot = [0.5, -0.6, 0.7, 0.8]
    m.closure_residual = 1e-12
    back = _roundtrip(m)
    _assert_fields_equal(m, back)
    assert back.pivot_joint == "right_base_joint"
    assert back.theta[3] == -4.4
    assert back == m

    checked = RollingState(check_fields=True)  # as with ROS_PYTHON_CHECK_FIELDS=1
    with pytest.raises(AssertionError):
        checked.theta = [1.0, 2.0, 3.0]  # fixed size 4


def test_controller_status_roundtrip() -> None:
    from fivebar_ros.msg import ControllerStatus as CS

    assert (CS.MODE_IDLE, CS.MODE_COG, CS.MODE_SHAPE, CS.MODE_HOLD, CS.MODE_FAULT, CS.MODE_PROFILE) == (0, 1, 2, 3, 4, 5)
    from fivebar_ros.control.supervisor import Mode

    assert {m.name: int(m) for m in Mode} == {n[5:]: getattr(CS, n) for n in dir(CS) if n.startswith("MODE_")}
    assert (
        CS.FAULT_NONE, CS.FAULT_INPUT_TIMEOUT, CS.FAULT_INPUT_MISSING,
        CS.FAULT_INPUT_INVALID, CS.FAULT_SINGULAR, CS.FAULT_MODEL,
    ) == (0, 1, 2, 3, 4, 5)
    m = CS()
    m.header.stamp.sec = 42
    m.header.frame_id = "base_link"
    m.mode = CS.MODE_FAULT
    m.mode_name = "fault"
    m.strategy = "switching"
    m.contact_case = "C"
    m.kappa = 0.8
    m.phi_g = 1.0
    m.phi_g_ddot_desired = 2.5
    m.phi_g_ddot_achieved = 2.0
    m.phi_grav = 3.1
    m.condition_number = 250.0
    m.cond_limit = 200.0
    m.joint_names = ["left_motor_joint", "right_motor_joint"]
    m.torque_commanded = [1.5, -2.5]
    m.torque_saturated = [1.0, -1.0]
    m.saturated = True
    m.compute_time = 1.5e-4
    m.input_age = 0.004
    m.fault_code = CS.FAULT_SINGULAR
    m.fault_text = "condition_number 250 > cond_limit 200"
    back = _roundtrip(m)
    _assert_fields_equal(m, back)
    assert list(back.joint_names) == ["left_motor_joint", "right_motor_joint"]
    assert list(back.torque_saturated) == [1.0, -1.0]
    assert back.fault_code == CS.FAULT_SINGULAR
    assert back == m


def test_message_fields_exact() -> None:
    from fivebar_ros.msg import ControllerStatus, RollingState

    assert RollingState.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "valid": "boolean", "reason": "string",
        "contact_case": "string", "floor_link": "string", "pivot_joint": "string",
        "phi": "double", "phi_dot": "double", "phi_g": "double", "phi_g_dot": "double",
        "cog_x": "double", "cog_y": "double", "cog_x_dot": "double", "cog_y_dot": "double",
        "theta": "double[4]", "theta_dot": "double[4]", "closure_residual": "double",
    }
    assert ControllerStatus.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "mode": "uint8", "mode_name": "string", "strategy": "string",
        "contact_case": "string", "kappa": "double", "phi_g": "double",
        "phi_g_ddot_desired": "double", "phi_g_ddot_achieved": "double", "phi_grav": "double",
        "condition_number": "double", "cond_limit": "double", "joint_names": "sequence<string>",
        "torque_commanded": "sequence<double>", "torque_saturated": "sequence<double>",
        "saturated": "boolean", "compute_time": "double", "input_age": "double",
        "fault_code": "uint8", "fault_text": "string",
    }
