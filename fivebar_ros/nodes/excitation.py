"""Excitation node: plays an excitation, a hold or a jog on the robot lying on its floor link.

The thin ROS shell of :class:`fivebar_ros.identification.player.ExcitationPlayer` (the module
docstring there is the reference for the modes, the saturation step and the end): each
``joint_states`` sample is answered by one ``effort_command`` stamped with the sample's own stamp
(so that the mock driver's lockstep takes it as the answer to that sample, and the real driver's
command gate sees a fresh stamp), the two motors' efforts in N m.

- subscribes ``joint_states`` (sensor_msgs/JointState: the four encoder joints, as the driver publishes);
- publishes ``effort_command`` (sensor_msgs/JointState: left_motor_joint, right_motor_joint, effort N m).

Parameters (read at start): ``excitation`` (an excitation file of ``fivebar-identify --design``: the
floor link's case, the start shape, the Fourier coefficients, the payload), ``mode`` (excitation,
hold, jog), ``duration`` (s), ``hold`` (s of holding the start shape first, excitation mode),
``torque_limit`` (N m per motor), ``kp`` (N m/rad), ``kd`` (N m s/rad), ``jog_amplitude`` (N m),
``config`` (a config directory with the robot; empty: the package's). A bad value or file: the node
exits with status 1 and the message names it.

Saturation: every clipped sample is counted and logged (a warning at most once a second, with the
count), and the summary line is logged at the end of the run and at shutdown. Stop: after the run
the reference stands still where the excitation ended (the motors hold the shape); on SIGINT or
SIGTERM the node publishes one zero-torque command before it goes (the driver's watchdog zeroes the
motors anyway once the commands stop).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.identification.excitation import load_excitation
from fivebar_ros.identification.player import ExcitationPlayer, PlayerSettings
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.nodes import qos as roles
from fivebar_ros.nodes.run import run_node

#: the node's parameters and their defaults (PlayerSettings' for the player's)
DEFAULTS: dict[str, Any] = {
    "excitation": "", "mode": PlayerSettings.mode, "duration": PlayerSettings.duration,
    "hold": PlayerSettings.hold, "torque_limit": PlayerSettings.torque_limit, "kp": PlayerSettings.kp,
    "kd": PlayerSettings.kd, "jog_amplitude": PlayerSettings.jog_amplitude, "config": "",
}


def player_from_values(values: dict[str, Any]) -> ExcitationPlayer:
    """The player of the parameter values; :class:`ConfigError` names a bad value or file."""
    if not values["excitation"]:
        raise ConfigError("parameter excitation is empty: give an excitation file (fivebar-identify --design)")
    try:
        case, theta0, traj, payload = load_excitation(str(values["excitation"]))
        settings = PlayerSettings(mode=str(values["mode"]), duration=float(values["duration"]),
                                  hold=float(values["hold"]), torque_limit=float(values["torque_limit"]),
                                  kp=float(values["kp"]), kd=float(values["kd"]),
                                  jog_amplitude=float(values["jog_amplitude"]))
        model = RobotModel.load(values["config"] or None)
        return ExcitationPlayer(model, case, traj, theta0, settings, payload)
    except InputError as exc:
        raise ConfigError(str(exc)) from exc


class ExcitationNode(Node):
    """joint_states -> effort_command through :class:`ExcitationPlayer` (module docstring)."""

    def __init__(self) -> None:
        super().__init__("excitation")
        values = {k: self.declare_parameter(k, v).value for k, v in DEFAULTS.items()}
        self.player = player_from_values(values)
        self.actuated = list(self.player.model.robot.actuated_joints)
        self._pub = self.create_publisher(JointState, "effort_command", roles.COMMAND_PUBLISHER)
        self._sub = self.create_subscription(JointState, "joint_states", self._on_joints, roles.LOCKSTEP_SUBSCRIBER)
        self._done = False
        self._last_stamp: Any = None
        #: samples received again with a stamp already answered (not answered twice)
        self.repeats = 0
        s = self.player.settings
        self.get_logger().info(f"{s.mode} of {values['excitation']} (case {self.player.loop.case.name}): "
                               f"{self.player.end:g} s, torque limit {s.torque_limit:g} N m")

    def _on_joints(self, msg: JointState) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if not self.player.is_new(stamp):
            self.repeats += 1  # a sample again (the lockstep mock's re-send): answered once already
            return
        try:
            cmd = self.player.command(stamp, list(msg.name), np.asarray(msg.position), np.asarray(msg.velocity))
        except InputError as exc:
            self.get_logger().warning(f"sample refused ({exc}): no command", throttle_duration_sec=1.0)
            return
        self._last_stamp = msg.header.stamp
        self._publish(cmd.effort, msg.header.stamp)
        if cmd.saturated:
            self.get_logger().warning(f"torque clipped at {self.player.settings.torque_limit:g} N m "
                                      f"({self.player.saturated} samples so far)", throttle_duration_sec=1.0)
        if cmd.done and not self._done:
            self._done = True
            self.get_logger().info(f"run over: holding the last shape; {self.player.summary()}")

    def _publish(self, effort: tuple[float, float], stamp: Any) -> None:
        out = JointState()
        out.header.stamp = stamp
        out.name = self.actuated
        out.effort = [float(e) for e in effort]
        self._pub.publish(out)

    def stop(self) -> None:
        """The safe stop: one zero-torque command (stamped like the newest sample), and the summary."""
        if self._last_stamp is not None:
            self._publish(self.player.stop(), self._last_stamp)
        self.get_logger().info(f"stopped: zero torque commanded; {self.player.summary()}")


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/excitation`` (``ros2 run fivebar_ros excitation``)."""
    run_node(ExcitationNode, "excitation", args, on_signal=_stop_on_signal)


def _stop_on_signal(node: Any) -> None:
    """run_node's ``on_signal``: the safe stop (one zero-torque command) while the node is alive."""
    node.stop()


__all__ = ["DEFAULTS", "ExcitationNode", "main", "player_from_values"]


if __name__ == "__main__":
    main()
