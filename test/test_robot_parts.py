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
