"""One ``main`` for every node: :func:`run_node` (init, executor, autostart, spin, errors, shutdown).

The Jazzy form of a node's ``main``::

    rclpy.init(args=args)
    try:
        spin
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()

plus what every node of this package needs:

- bad parameters or configuration (:class:`~fivebar_ros.errors.FivebarError`,
  ``InvalidParameterValueException``) print ``<name>: <message>`` on stderr, no traceback, and the
  process exits with status 1;
- rclpy's shutdown race (a signal shuts the context down while the executor builds its wait set or
  takes a message: ``RCLError``/``RuntimeError`` instead of ``ExternalShutdownException``) is the same
  orderly way out (:func:`fivebar_ros.nodes.shutdown.is_shutdown_race`); any other error is raised;
- ``autostart`` (a node's read-only parameter): configure and activate a lifecycle node at once;
  ``autostart_required`` makes a failed transition an error (exit 1), otherwise it is logged and the
  node waits, unconfigured or inactive, for the lifecycle services;
- the executor, chosen per process by the read-only parameter ``executor`` (:data:`EXECUTORS`):
  ``events`` is rclpy's ``rclpy.experimental.events_executor.EventsExecutor`` (C++ event queue; about
  half the CPU per message of the other here, fivebar_ros/bench/executor_bench.py), ``single`` is
  ``SingleThreadedExecutor``. Either is driven by the same loop of ``spin_once(timeout)`` while the
  context is ok (rclpy 7.1.5's ``EventsExecutor.spin()`` neither runs timers nor returns on shutdown
  here; ``spin_once`` does both). EventsExecutor does not support guard conditions: a node that wakes
  its executor from another thread gets ``executor.create_task`` (thread-safe in both executors)
  through its ``attach_executor(executor, kind)`` method, which :func:`run_node` calls if present.

Shutdown order (every node): the spin loop ends (signal, external shutdown, or a callback raising
KeyboardInterrupt); the executor is shut down; ``node.destroy_node()`` (the node's own teardown runs
there: the driver's zero torque + disable, the mock driver's clock thread stopped and joined before
its ROS entities go, the controller's last zero command in its lifecycle shutdown); then ``cleanup``;
then ``rclpy.try_shutdown()``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.nodes.shutdown import is_shutdown_race

#: values of the ``executor`` parameter
EXECUTORS = ("single", "events")
#: the default executor. ``events`` halves the CPU per message (fivebar_ros/bench/executor_bench.py,
#: docs/realtime.md) but rclpy 7.1's EventsExecutor is experimental and segfaulted here on a signal's
#: shutdown (the driver under SIGTERM with two busy loops competing: 1 of 6 runs, so no zero-torque and
#: disable frames; ros2/rclpy#1644 and #1641 are open segfaults of it): the safe one is the default
DEFAULT_EXECUTOR = "single"
#: s, the longest one ``spin_once`` waits: how often the loop looks at the context
SPIN_TIMEOUT = 0.25

EXECUTOR_DESCRIPTOR = ParameterDescriptor(
    name="executor", type=ParameterType.PARAMETER_STRING, read_only=True,
    additional_constraints=f"one of {list(EXECUTORS)}",
    description="rclpy executor of the process (read at start): events (rclpy.experimental EventsExecutor, "
                "less CPU per message) or single (SingleThreadedExecutor)")


def executor_kind(node: Node) -> str:
    """The node's ``executor`` parameter (declared here, read-only, if the node has not declared it).

    Raises :class:`ConfigError` naming the value if it is not one of :data:`EXECUTORS`."""
    if not node.has_parameter("executor"):
        node.declare_parameter("executor", DEFAULT_EXECUTOR, EXECUTOR_DESCRIPTOR)
    kind = str(node.get_parameter("executor").value)
    if kind not in EXECUTORS:
        raise ConfigError(f"executor={kind!r} is not one of {list(EXECUTORS)}")
    return kind


def make_executor(kind: str, context: Any = None) -> Any:
    """A new executor of ``kind`` (:data:`EXECUTORS`) on ``context`` (default: the default context)."""
    if kind == "events":
        from rclpy.experimental.events_executor import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise ConfigError(f"executor={kind!r} is not one of {list(EXECUTORS)}")


def spin(executor: Any, context: Any = None) -> None:
    """Run ``executor`` until its context shuts down (or a callback raises): ``spin_once`` in a loop."""
    ctx = context if context is not None else rclpy.get_default_context()
    while ctx.ok():
        executor.spin_once(timeout_sec=SPIN_TIMEOUT)


def autostart(node: Any, required: bool) -> None:
    """Configure and activate a lifecycle node whose ``autostart`` parameter is true.

    ``required``: a failed transition raises :class:`ConfigError` (exit status 1); otherwise it is
    logged and the node stays where it is (unconfigured or inactive)."""
    if not (node.has_parameter("autostart") and node.get_parameter("autostart").value):
        return
    from rclpy.lifecycle import TransitionCallbackReturn

    for name, trigger in (("configure", node.trigger_configure), ("activate", node.trigger_activate)):
        if trigger() != TransitionCallbackReturn.SUCCESS:
            if required:
                raise ConfigError(f"autostart: {name} failed")
            node.get_logger().error(f"autostart: {name} failed; staying {'unconfigured' if name == 'configure' else 'inactive'}")
            return


def run_node(factories: Callable[[], Node] | Sequence[Callable[[], Node]], name: str,
             args: list[str] | None = None, *,
             signal_handler_options: SignalHandlerOptions = SignalHandlerOptions.ALL,
             after_init: Callable[[], None] | None = None,
             on_spin: Callable[[Node, Any], None] | None = None,
             cleanup: Callable[[Node], None] | None = None,
             autostart_required: bool = False,
             executor: str | None = None) -> None:
    """Run one node (or several in one process, one executor) until shutdown; exit status 1 on bad
    parameters or configuration (module docstring).

    ``factories``: a node class or factory, or several (composition: built in order, destroyed in
    reverse). ``name``: the prefix of error messages. ``after_init``: called right after
    ``rclpy.init`` (e.g. extra signal handlers). ``on_spin(node, executor)``: called per node once it
    is added to the executor, before autostart. ``cleanup(node)``: after ``destroy_node``.
    ``executor``: overrides the ``executor`` parameter (which the first node's value decides).
    """
    makers = list(factories) if isinstance(factories, Sequence) else [factories]
    rclpy.init(args=args, signal_handler_options=signal_handler_options)
    if after_init is not None:
        after_init()
    nodes: list[Node] = []
    ex: Any = None
    failed = False
    try:
        for make in makers:
            nodes.append(make())
        kinds = [executor_kind(n) for n in nodes]
        kind = executor or kinds[0]
        ex = make_executor(kind)
        for n in nodes:
            ex.add_node(n)
            attach = getattr(n, "attach_executor", None)
            if attach is not None:
                attach(ex, kind)
            if on_spin is not None:
                on_spin(n, ex)
        for n in nodes:
            autostart(n, autostart_required)
        spin(ex)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FivebarError, InvalidParameterValueException) as exc:  # bad parameters or config: no traceback
        print(f"{name}: {exc}", file=sys.stderr)
        failed = True
    except (RCLError, RuntimeError):
        if not is_shutdown_race():  # fivebar_ros/nodes/shutdown.py: a signal's shutdown in progress
            raise
    finally:
        if ex is not None:
            try:
                ex.shutdown(timeout_sec=1.0)
            except Exception:  # noqa: BLE001 - the context may be gone already
                pass
        for n in reversed(nodes):
            n.destroy_node()
            if cleanup is not None:
                cleanup(n)
        rclpy.try_shutdown()
    if failed:
        sys.exit(1)


__all__ = ["DEFAULT_EXECUTOR", "EXECUTORS", "autostart", "executor_kind", "make_executor", "run_node", "spin"]
