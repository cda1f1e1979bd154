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

Shutdown: the controller's (without rclpy's signal handlers): SIGINT/SIGTERM end the spin loop, the
controller's lifecycle shutdown (one zero-torque command) runs in the main thread, then both nodes
are destroyed (controller first) and rclpy shut down. A second signal is ignored.
"""

from __future__ import annotations

from typing import Any

from fivebar_ros.nodes.controller import ControllerNode, _zero_on_signal
from fivebar_ros.nodes.estimator import EstimatorNode
from fivebar_ros.nodes.run import run_node


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/estimator_controller``: both nodes, one executor (module
    docstring); exit status 1 on bad parameters or configuration of either."""

    def on_signal(node: Any) -> None:
        if isinstance(node, ControllerNode):
            _zero_on_signal(node)

    run_node([EstimatorNode, ControllerNode], "estimator_controller", args, on_signal=on_signal,
             autostart_required=True)


if __name__ == "__main__":
    main()
