"""The estimator and the controller in one process (``ros2 run fivebar_ros estimator_controller``).

An option, not the default interface: the separate ``estimator`` and ``controller`` executables stay
what the launch file, the trials and the robot use. Both nodes keep their names, topics, services and
parameters (the params file's ``estimator:`` and ``controller:`` sections apply as before; a ``-p``
override for one node only is ``-p estimator:phi0:=0.35``, a plain ``-p name:=value`` applies to both),
and ``rolling_state`` still goes through DDS between them (rclpy has no intra-process transport). What
composition saves is one Python interpreter and one executor's wake-ups per sample: both nodes are
served by one executor thread (the ``executor`` parameter of the estimator decides its kind), so an
estimate and the control cycle it triggers run back to back in one process
(fivebar_ros/bench/executor_bench.py and docs/realtime.md have the figures).

Shutdown: the controller's (without rclpy's signal handlers): SIGINT/SIGTERM hand the controller's
lifecycle shutdown (one zero-torque command) to the executor, the spin loop ends, then both nodes are
destroyed (controller first) and rclpy shut down. A second signal exits at once.
"""

from __future__ import annotations

from typing import Any

from rclpy.signals import SignalHandlerOptions

from fivebar_ros.nodes.controller import ControllerNode, _SignalWaker
from fivebar_ros.nodes.estimator import EstimatorNode
from fivebar_ros.nodes.run import run_node


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/estimator_controller``: both nodes, one executor (module
    docstring); exit status 1 on bad parameters or configuration of either."""
    waker = _SignalWaker()  # before rclpy.init, as in the controller's main

    def on_spin(node: Any, executor: Any) -> None:
        if isinstance(node, ControllerNode):
            waker.start(node.shutdown_on_signal(executor.create_task))

    run_node([EstimatorNode, ControllerNode], "estimator_controller", args,
             signal_handler_options=SignalHandlerOptions.NO, on_spin=on_spin, autostart_required=True)


if __name__ == "__main__":
    main()
