"""The node suite's topics: one list shared by ``fivebar-trial`` (its recorder), the bag tools and
``launch/bringup.launch.py`` (``record:=true`` runs ``ros2 bag record`` of the same list).

ROS-free. Names are the fully qualified names the suite uses in the root namespace with the default
node names (``driver``/``mock_driver``, ``estimator``, ``controller``); private topics (``~/...``)
resolve under the node's name.
"""

from __future__ import annotations

import importlib.util

#: default node names (scripts/nodes/* and the launch file keep them)
NODE_DRIVER = "driver"
NODE_MOCK_DRIVER = "mock_driver"
NODE_ESTIMATOR = "estimator"
NODE_CONTROLLER = "controller"

JOINT_STATES = "/joint_states"
IMU = "/imu/data_raw"
EFFORT_COMMAND = "/effort_command"
ROLLING_STATE = "/rolling_state"
GROUND_TRUTH = f"/{NODE_MOCK_DRIVER}/ground_truth"
CONTROLLER_STATUS = f"/{NODE_CONTROLLER}/status"
DIAGNOSTICS = "/diagnostics"
PARAMETER_EVENTS = "/parameter_events"
CLOCK = "/clock"
#: floor -> base_link from the estimator (REP 105 style; fivebar_ros/model/frames.py)
TF = "/tf"

#: every topic of the suite -> its ROS 2 message type (rosbag2 spelling ``pkg/msg/Name``)
SUITE_TOPICS: dict[str, str] = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    IMU: "sensor_msgs/msg/Imu",
    EFFORT_COMMAND: "sensor_msgs/msg/JointState",
    ROLLING_STATE: "fivebar_ros/msg/RollingState",
    GROUND_TRUTH: "fivebar_ros/msg/RollingState",
    CONTROLLER_STATUS: "fivebar_ros/msg/ControllerStatus",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    PARAMETER_EVENTS: "rcl_interfaces/msg/ParameterEvent",
    CLOCK: "rosgraph_msgs/msg/Clock",
    TF: "tf2_msgs/msg/TFMessage",
}

#: topics that exist only with the mock driver (not on the robot)
MOCK_ONLY_TOPICS: tuple[str, ...] = (GROUND_TRUTH, CLOCK)
#: topics that exist only on simulated time (the mock driver in lockstep publishes the clock)
SIM_ONLY_TOPICS: tuple[str, ...] = (CLOCK,)

#: topics whose message package is optional: the estimator publishes /tf only where tf2_msgs is
#: installed (every Jazzy install; not the PyPI wheels), and they are recorded only there
OPTIONAL_TOPICS: dict[str, str] = {TF: "tf2_msgs"}

#: the custom message types of this package (their .msg text lives in msg/)
CUSTOM_TYPES: tuple[str, ...] = ("fivebar_ros/msg/RollingState", "fivebar_ros/msg/ControllerStatus")


def suite_topics(robot: bool = False, sim: bool = False) -> dict[str, str]:
    """The topics to record: all of :data:`SUITE_TOPICS`, minus the mock-only ones with ``robot``, the
    simulated-time ones (``/clock``) unless ``sim``, and the :data:`OPTIONAL_TOPICS` whose message
    package is not installed here."""
    return {t: m for t, m in SUITE_TOPICS.items()
            if not (robot and t in MOCK_ONLY_TOPICS) and (sim or t not in SIM_ONLY_TOPICS)
            and (t not in OPTIONAL_TOPICS or importlib.util.find_spec(OPTIONAL_TOPICS[t]) is not None)}
