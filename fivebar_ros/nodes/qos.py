"""The suite's QoS profiles, one place, named by role (who uses it for what), not by topic alone.

Every node and the trial recorder take their profiles from here. The rules behind them:

- a *publisher* of a stream is RELIABLE: a reliable writer matches reliable and best-effort readers,
  so any tool can subscribe either way;
- a *subscriber* on the robot (wall clock) is BEST_EFFORT: it matches either writer, and a late
  sample is worth less than the next one (a command or a state: keep-last 1, only the newest
  matters; sensors: keep-last 10, every sample feeds the estimator's integrals);
- in lockstep (simulated time) every message counts: subscribers are RELIABLE, keep-last 10;
- everything is VOLATILE (nothing latched) except what a recorder finds latched.

=========================  ===========  =====  =============================================================
profile                    reliability  depth  used by
=========================  ===========  =====  =============================================================
SENSOR_PUBLISHER           reliable     10     joint_states, imu/data_raw, ~/ground_truth (driver, mock)
SENSOR_SUBSCRIBER          best effort  10     joint_states, imu/data_raw (estimator, robot)
STATE_PUBLISHER            reliable     10     rolling_state (estimator)
STATE_SUBSCRIBER           best effort  1      rolling_state (controller, trigger timer)
COMMAND_PUBLISHER          reliable     1      effort_command (controller)
COMMAND_SUBSCRIBER         best effort  1      effort_command (driver, mock on the wall clock)
LOCKSTEP_SUBSCRIBER        reliable     10     sensors (estimator, pair_by_stamp), rolling_state (controller,
                                               trigger input), effort_command (mock, lockstep)
STATUS_PUBLISHER           reliable     10     ~/status (controller)
DIAGNOSTICS                reliable     10     /diagnostics (every node; what diagnostic_aggregator expects)
CLOCK_PUBLISHER            reliable     10     /clock (mock, lockstep; rclpy's time source subscribes best
                                               effort and matches)
TF_PUBLISHER               reliable     100    /tf (estimator, where tf2_msgs exists)
=========================  ===========  =====  =============================================================

:func:`recorder_profile` is the recorder's subscription: compatible with every publisher of a topic,
deep enough that a recorder which drains in batches loses nothing.
"""

from __future__ import annotations

import os

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _profile(reliable: bool, depth: int, latched: bool = False) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


SENSOR_PUBLISHER = _profile(True, 10)
SENSOR_SUBSCRIBER = _profile(False, 10)
STATE_PUBLISHER = _profile(True, 10)
STATE_SUBSCRIBER = _profile(False, 1)
COMMAND_PUBLISHER = _profile(True, 1)
COMMAND_SUBSCRIBER = _profile(False, 1)
LOCKSTEP_SUBSCRIBER = _profile(True, 10)
STATUS_PUBLISHER = _profile(True, 10)
DIAGNOSTICS = _profile(True, 10)
CLOCK_PUBLISHER = _profile(True, 10)
TF_PUBLISHER = _profile(True, 100)
#: the recorder's queue depth per topic (it drains every few ms; 500 is a second at 500 Hz)
RECORDER_DEPTH = 500


def publisher_events() -> PublisherEventCallbacks | None:
    """``event_callbacks`` of the suite's own publishers: rclpy's defaults (None) unless
    ``FIVEBAR_PUBLISHER_EVENTS=0``, which drops them.

    rclpy gives every publisher and subscription default QoS-event handlers (incompatible QoS and
    type: a warning in the log); each is a waitable that SingleThreadedExecutor puts into its wait set
    on every wake-up (10 per node here). Dropping the publishers' cut the waitables to 4-6 per node
    but measured 0-5 % of the CPU per message on this loaded machine (not resolved from the noise),
    so the default keeps the warnings: a QoS mismatch is then logged on both sides."""
    if os.environ.get("FIVEBAR_PUBLISHER_EVENTS", "1") == "0":
        return PublisherEventCallbacks(use_default_callbacks=False)
    return None


def recorder_profile(reliable: bool, latched: bool, depth: int = RECORDER_DEPTH) -> QoSProfile:
    """A recorder's subscription that matches the topic's publishers: reliable only if all of them
    are, transient-local only if all of them are."""
    return _profile(reliable, depth, latched)


__all__ = ["CLOCK_PUBLISHER", "COMMAND_PUBLISHER", "COMMAND_SUBSCRIBER", "DIAGNOSTICS", "LOCKSTEP_SUBSCRIBER",
           "RECORDER_DEPTH", "SENSOR_PUBLISHER", "SENSOR_SUBSCRIBER", "STATE_PUBLISHER", "STATE_SUBSCRIBER",
           "STATUS_PUBLISHER", "TF_PUBLISHER", "publisher_events", "recorder_profile"]
