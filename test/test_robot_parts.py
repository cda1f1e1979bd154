"""The robot process' nodes (fivebar_ros.nodes.robot) take and refuse parameters as the separate nodes do.

Each part of the one-process robot and the separate node of the same name are built side by side in
one process (unconfigured, nothing spun: an in-process ``set_parameters`` runs the on-set check), and
every writable parameter of the node's schema is set to the same sequence of values, good and bad
(non-finite, negative, huge, empty, unknown): both must accept or refuse each set alike, with the
same reason. The schemas are the separate nodes', so this checks that the parts' on-set validation
(the schema check, then the same settings constructors) is the separate nodes'.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from fivebar_ros.model.dynamics import RobotModel  # noqa: E402
from fivebar_ros.parameters import schema as parameters  # noqa: E402

TRIES: dict[str, list[Any]] = {
    "double": [math.nan, math.inf, -1.0, 0.0, 1e9, 0.3],
    "int": [-1, 0, 10**9, 3],
    "bool": [True, False],
    "string": ["", "nonsense"],
    "double_array": [[], [math.nan], [-1.0, -1.0], [0.5, 0.5]],
    "int_array": [[], [-1]],
    "string_array": [[], ["nonsense"]],
    "bool_array": [[]],
}


def _pairs(ctx: Any, model: RobotModel) -> dict[str, tuple[Any, Any]]:
    from fivebar_ros.nodes.controller import ControllerNode
    from fivebar_ros.nodes.driver import DriverNode
    from fivebar_ros.nodes.estimator import EstimatorNode
    from fivebar_ros.nodes.mock_driver import MockDriverNode
    from fivebar_ros.nodes.robot import CanDriverPart, ControllerPart, EstimatorPart, RobotHost, SimDriverPart

    host = RobotHost(model, context=ctx, namespace="/composed")
    can_host = RobotHost(model, context=ctx, namespace="/composed_can",
                         parameter_overrides=[Parameter("backend", value="can")])
    sep = {"context": ctx, "namespace": "/separate"}
    com = {"context": ctx, "namespace": "/composed"}
    return {
        "estimator": (EstimatorNode(model, **sep), EstimatorPart(host, **com)),
        "controller": (ControllerNode(model, **sep), ControllerPart(host, **com)),
        "mock_driver": (MockDriverNode(**sep), SimDriverPart(host, **com)),
        "driver": (DriverNode(**sep), CanDriverPart(can_host, context=ctx, namespace="/composed_can")),
    }


def _result(node: Any, name: str, value: Any) -> tuple[bool, str]:
    res = node.set_parameters([Parameter(name, value=value)])[0]
    return bool(res.successful), str(res.reason)


@pytest.mark.parametrize("node_name", ["estimator", "controller", "mock_driver", "driver"])
def test_each_part_accepts_and_refuses_as_the_separate_node(rclpy_context: Any, model: RobotModel,
                                                            node_name: str) -> None:
    pairs = _pairs(rclpy_context, model)
    separate, composed = pairs[node_name]
    schema = parameters.load(node_name)
    n = refused = 0
    try:
        for name, spec in schema.params.items():
            if spec.read_only or spec.type not in TRIES:
                continue
            for value in TRIES[spec.type]:
                a, b = _result(separate, name, value), _result(composed, name, value)
                assert a == b, f"{node_name}.{name}={value!r}: separate {a}, composed {b}"
                n += 1
                refused += not a[0]
    finally:
        for sep, com in pairs.values():
            sep.destroy_node()
            com.destroy_node()
    print(f"{node_name}: {n} sets compared, {refused} refused by both")
    assert n > 20 and refused > 5  # the sequence did try bad values, and some were refused


def test_the_parts_telemetry_bytes_are_the_messages_serialization(rclpy_context: Any, model: RobotModel) -> None:
    """effort_command, ~/status and rolling_state leave the robot process as bytes patched into the
    separate nodes' templates: for every cycle of a rolling step on the simulated robot (bias window,
    COG, shape and the landing's hold) the bytes are rclpy's serialization of the message the part
    would otherwise fill, deserialized to the same message, every field the same float (compared by
    repr, so that a NaN equals a NaN; the padding bytes of rclpy's own buffer are not initialised, so
    bytes are not compared)."""
    from sensor_msgs.msg import JointState

    from fivebar_ros.msg import ControllerStatus, RollingState

    from fivebar_ros.nodes.convert import estimate_to_rolling_state
    from fivebar_ros.nodes.driver_interface import stamp_msg
    from fivebar_ros.nodes.robot import ControllerPart, EstimatorPart, RobotHost
    from fivebar_ros.realtime.loop import SimulatedClock, sim_loop
    from fivebar_ros.sim.lockstep import LOCKSTEP_T0_NS
    from fivebar_ros.trial.settings import sim_trial_settings

    trial = sim_trial_settings(0.6, noise=True, controller={"kappa": 0.8})  # kappa 0.8: it switches to the shape
    loop, _robot = sim_loop(trial, model, clock=SimulatedClock(LOCKSTEP_T0_NS))
    records: list[Any] = []
    loop.on_cycle = records.append
    loop.run(cycles=1000)
    host = RobotHost(model, context=rclpy_context)
    est, ctl = EstimatorPart(host, context=rclpy_context), ControllerPart(host, context=rclpy_context)
    try:
        n = {"status": 0, "command": 0, "state": 0}
        for i, rec in enumerate(records):
            sec, nsec = divmod(LOCKSTEP_T0_NS + i * 2_000_000, 1_000_000_000)
            data = ctl._status_data(rec, sec, nsec)
            if data is not None:
                assert _same(data, ctl._status_msg(rec, sec, nsec), ControllerStatus), i
                n["status"] += 1
            assert _same(ctl._command(rec, sec, nsec), _command_msg(ctl, rec, sec, nsec), JointState), i
            n["command"] += 1
            if rec.estimate is not None and est._bytes is not None:
                data = est._bytes(rec.estimate, sec, nsec)
                if data is not None:
                    msg = estimate_to_rolling_state(rec.estimate, stamp_msg(sec * 1_000_000_000 + nsec))
                    assert _same(data, msg, RollingState), i
                    n["state"] += 1
        modes = {rec.output.mode for rec in records}
        print(n, sorted(modes))
        assert {"cog", "shape"} <= modes and min(n.values()) >= 300  # the templates were used, through the modes
    finally:
        for node in (ctl, est, host):
            node.destroy_node()


def _same(data: Any, msg: Any, kind: Any) -> bool:
    """Template bytes ``data`` deserialize to ``msg`` (a message of type ``kind``), every field alike."""
    from rclpy.serialization import deserialize_message

    return isinstance(data, bytes) and repr(deserialize_message(data, kind)) == repr(msg)


def _command_msg(ctl: Any, rec: Any, sec: int, nsec: int) -> Any:
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    msg.name = list(ctl.joint_names)
    msg.effort = [float(v) for v in rec.torque]
    return msg
