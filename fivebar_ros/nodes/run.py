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
- rclpy's shutdown race (another thread shuts the context down while the executor builds its wait
  set or takes a message: ``RCLError``/``RuntimeError`` instead of ``ExternalShutdownException``;
  rclpy's signal handlers did, and still do for a caller that asks for them) is the same orderly
  way out (:func:`fivebar_ros.nodes.shutdown.is_shutdown_race`); any other error is raised;
- ``autostart`` (a node's read-only parameter): configure and activate a lifecycle node at once;
  ``autostart_required`` makes a failed transition an error (exit 1), otherwise it is logged and the
  node waits, unconfigured or inactive, for the lifecycle services;
- the executor, chosen per process by the read-only parameter ``executor`` (:data:`EXECUTORS`):
  ``events`` (the default) is rclpy's ``rclpy.experimental.events_executor.EventsExecutor`` (C++
  event queue; about half the CPU per message of the other here, fivebar_ros/bench/executor_bench.py),
  ``single`` is ``SingleThreadedExecutor``. Either is driven by the same loop of
  ``spin_once(timeout)`` while the context is ok and no signal came (rclpy 7.1.5's ``EventsExecutor.spin()`` neither runs timers nor returns on shutdown
  here; ``spin_once`` does both). EventsExecutor does not support guard conditions: a node that wakes
  its executor from another thread gets ``executor.create_task`` (thread-safe in both executors)
  through its ``attach_executor(executor, kind)`` method, which :func:`run_node` calls if present.

Signals: rclpy's own handlers are not installed (``rclpy.init(..., signal_handler_options=
SignalHandlerOptions.NO)``): they shut the context down from the signal while the executor may be in
the middle of a wait, where rclpy 7.1's EventsExecutor segfaulted (docs/realtime.md section 1).
Instead :class:`~fivebar_ros.nodes.shutdown.ShutdownSignals` installs Python handlers for SIGINT and
SIGTERM that only set a flag; the spin loop reads it between two ``spin_once`` calls (each waits at
most :data:`SPIN_TIMEOUT`), so nothing is torn down while the executor is inside rclpy, and the
whole shutdown below runs in the main thread. A second signal during the shutdown is counted and
otherwise ignored: it interrupts nothing (the driver's zero torque + disable always complete; the
teardown steps are bounded: executor shutdown 1 s, thread joins 2 s). Exit status 0 either way.

Shutdown order (every node): (1) the spin loop ends: the signal flag, an external shutdown (the
context is no longer ok), or a callback raising KeyboardInterrupt; (2) after a signal, ``on_signal``
(a ``main``'s hook) per node, entities still alive (the controller's lifecycle shutdown: one
zero-torque command); (3) the executor is shut down; (4) ``node.destroy_node()``, nodes in reverse
order (each node's own teardown runs there: the driver's zero torque + disable before its threads,
bus and ROS entities go, the mock driver's clock thread stopped and joined before its ROS entities
go); (5) ``cleanup``; (6) ``rclpy.try_shutdown()``: the context ends last, after everything that used
it. The driver also keeps an atexit zero torque + disable for an exit that skips (4).
"""

from __future__ import annotations

import signal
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
from fivebar_ros.nodes.shutdown import ShutdownSignals, is_shutdown_race

#: values of the ``executor`` parameter
EXECUTORS = ("single", "events")
#: the default executor: ``events`` halves the CPU per message (fivebar_ros/bench/executor_bench.py,
#: docs/realtime.md). rclpy 7.1's EventsExecutor segfaulted here when rclpy's signal handlers shut the
#: context down under it (the driver under SIGTERM: 2 of 14 runs, no zero-torque and disable frames);
#: with the signals turned into a flag (module docstring) it did not crash in 58 driver signal runs and
#: 138 signalled estimator/controller/mock_driver processes, under load (docs/realtime.md section 1)
DEFAULT_EXECUTOR = "events"
#: s, the longest one ``spin_once`` waits: how often the loop looks at the context and the signal flag
#: when no callback wakes it (the most a signal waits for the shutdown to start; 20 empty wake-ups a
#: second cost nothing measurable next to a node's messages)
SPIN_TIMEOUT = 0.05

EXECUTOR_DESCRIPTOR = ParameterDescriptor(
    name="executor", type=ParameterType.PARAMETER_STRING, read_only=True,
    additional_constraints=f"one of {list(EXECUTORS)}",
    description="rclpy executor of the process (read at start): events (rclpy.experimental EventsExecutor, "
                "less CPU per message; the default) or single (SingleThreadedExecutor)")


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


def spin(executor: Any, context: Any = None, signals: ShutdownSignals | None = None) -> None:
    """Run ``executor`` until its context shuts down, ``signals`` has received one, or a callback
    raises: ``spin_once`` (at most :data:`SPIN_TIMEOUT` s each) in a loop that checks both between
    two calls."""
    ctx = context if context is not None else rclpy.get_default_context()
    while ctx.ok() and not (signals is not None and signals.received):
        executor.spin_once(timeout_sec=SPIN_TIMEOUT)


def _signals_left(options: SignalHandlerOptions) -> tuple[int, ...]:
    """The shutdown signals that rclpy's handlers (``options``) leave to :class:`ShutdownSignals`."""
    if options == SignalHandlerOptions.ALL:
        return ()
    if options == SignalHandlerOptions.SIGINT:
        return (signal.SIGTERM,)
    if options == SignalHandlerOptions.SIGTERM:
        return (signal.SIGINT,)
    return (signal.SIGINT, signal.SIGTERM)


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
             signal_handler_options: SignalHandlerOptions = SignalHandlerOptions.NO,
             after_init: Callable[[], None] | None = None,
             on_spin: Callable[[Node, Any], None] | None = None,
             on_signal: Callable[[Node], None] | None = None,
             cleanup: Callable[[Node], None] | None = None,
             autostart_required: bool = False,
             executor: str | None = None) -> None:
    """Run one node (or several in one process, one executor) until shutdown; exit status 1 on bad
    parameters or configuration (module docstring).

    ``factories``: a node class or factory, or several (composition: built in order, destroyed in
    reverse). ``name``: the prefix of error messages. ``signal_handler_options``: which signals
    rclpy's own handlers take (default none: SIGINT and SIGTERM set this function's flag, module
    docstring). ``after_init``: called right after ``rclpy.init`` and the signal handlers.
    ``on_spin(node, executor)``: called per node once it is added to the executor, before autostart.
    ``on_signal(node)``: called per node in the main thread once a signal has ended the spin loop,
    before the executor shuts down (a KeyboardInterrupt it raises is the expected way out).
    ``cleanup(node)``: after ``destroy_node``. ``executor``: overrides the ``executor`` parameter
    (which the first node's value decides).
    """
    makers = list(factories) if isinstance(factories, Sequence) else [factories]
    rclpy.init(args=args, signal_handler_options=signal_handler_options)
    signals = ShutdownSignals(_signals_left(signal_handler_options)).install()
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
        spin(ex, signals=signals)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FivebarError, InvalidParameterValueException) as exc:  # bad parameters or config: no traceback
        print(f"{name}: {exc}", file=sys.stderr)
        failed = True
    except (RCLError, RuntimeError):
        if not is_shutdown_race():  # fivebar_ros/nodes/shutdown.py: the context shut down by another thread
            raise
    finally:
        if signals.received and nodes:
            _log(nodes[0], f"{signals.name()}: shutting down")
            for n in nodes:
                if on_signal is None:
                    break
                try:
                    on_signal(n)
                except KeyboardInterrupt:
                    pass
                except Exception as exc:  # noqa: BLE001 - the teardown below must still run
                    _log(n, f"on_signal raised {exc!r}")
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


def _log(node: Node, text: str) -> None:
    try:
        node.get_logger().info(text)
    except Exception:  # noqa: BLE001 - logging must not stop a shutdown
        pass


__all__ = ["DEFAULT_EXECUTOR", "EXECUTORS", "SPIN_TIMEOUT", "autostart", "executor_kind", "make_executor", "run_node", "spin"]
