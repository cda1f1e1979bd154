"""Node parameters from the schema (config/parameters/<node>.yaml): descriptors, declaration, on-set checks.

The thin ROS side of :mod:`fivebar_ros.parameters`. :func:`declare` declares every parameter of a
node's schema with a :class:`ParameterDescriptor` built from it (description, the integer or
floating-point range, ``read_only`` for the structural ones, the checks in words as
``additional_constraints``) and returns the values checked by the same
:meth:`~fivebar_ros.parameters.schema.NodeSchema.check` that :func:`add_on_set_check` runs on every
set: a set is accepted only if the whole new parameter set passes the schema and then the node's
own ``apply`` (which builds and stores its settings); otherwise the callback returns
``SetParametersResult(successful=False, reason=...)`` naming the value and rclpy keeps the old one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from fivebar_ros.errors import FivebarError
from fivebar_ros.parameters.schema import Context, NodeSchema, ParamSpec

#: schema type -> ROS parameter type
ROS_TYPES: dict[str, int] = {
    "bool": ParameterType.PARAMETER_BOOL, "int": ParameterType.PARAMETER_INTEGER,
    "double": ParameterType.PARAMETER_DOUBLE, "string": ParameterType.PARAMETER_STRING,
    "bool_array": ParameterType.PARAMETER_BOOL_ARRAY, "int_array": ParameterType.PARAMETER_INTEGER_ARRAY,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY, "string_array": ParameterType.PARAMETER_STRING_ARRAY,
}
#: what an ``apply`` may raise for a set that the schema accepted but the node's settings refuse
APPLY_ERRORS = (FivebarError, TypeError, ValueError)


def descriptor(spec: ParamSpec, context: Context | None = None) -> ParameterDescriptor:
    """The ROS descriptor of one schema entry. Ranges are closed: an open bound (``gt<>``) is given as
    its closed hull, and the exact rule is in ``additional_constraints`` (and in the on-set check)."""
    constraints = spec.constraints()
    cases = (context or {}).get("cases")
    if cases is not None and any(v.startswith("fivebar_ros::contact_case") for v in spec.validation):
        constraints += f" ({', '.join(sorted(cases))})"
    d = ParameterDescriptor(name=spec.name, type=ROS_TYPES[spec.type], description=spec.description,
                            additional_constraints=constraints, read_only=spec.read_only)
    rng = spec.closed_range()
    if rng is not None:
        lo, hi = rng
        if spec.type == "int":
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def declare(node: Node, schema: NodeSchema, context: Context | None = None) -> dict[str, Any]:
    """Declare every parameter of ``schema`` on ``node`` (default, descriptor) and return the values
    after overrides and params files, checked (raises InvalidParameterValueException for a value
    outside a descriptor's range, ConfigError for any other bad value)."""
    for name, spec in schema.params.items():
        default = list(spec.default) if spec.is_array else spec.default
        node.declare_parameter(name, default, descriptor(spec, context))
    return schema.check(current(node, schema), context)


def current(node: Node, schema: NodeSchema, changes: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """name -> the node's current value of every schema parameter, with ``changes`` applied."""
    values = {name: node.get_parameter(name).value for name in schema.params}
    values.update(changes or {})
    return values


def add_on_set_check(node: Node, schema: NodeSchema,
                     apply: Callable[[dict[str, Any], dict[str, Any]], None],
                     context: Context | None = None) -> None:
    """Validate every set: the whole new set through ``schema.check`` (type, finite, bounds, one_of,
    sizes, cross-field rules), then ``apply(values, changes)`` (all the checked values, and the changed
    ones) which builds the node's settings and may raise one of :data:`APPLY_ERRORS` to refuse it.
    A refused set returns ``successful=False`` with the reason; rclpy then keeps the old values."""

    def on_set(params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in schema.params}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            values = schema.check(current(node, schema, changes), context)
            apply(values, {name: values[name] for name in changes})
        except APPLY_ERRORS as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


__all__ = ["APPLY_ERRORS", "ROS_TYPES", "add_on_set_check", "current", "declare", "descriptor"]
