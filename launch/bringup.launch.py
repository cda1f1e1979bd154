"""Bring up the fivebar_ros node suite on a machine with a full ROS 2 Jazzy install.

    ros2 launch fivebar_ros bringup.launch.py                      # robot: driver, estimator, controller
    ros2 launch fivebar_ros bringup.launch.py use_mock:=true       # simulated robot (mock_driver)
    ros2 launch fivebar_ros bringup.launch.py record:=true bag:=trial1
    ros2 launch fivebar_ros bringup.launch.py use_mock:=true lockstep:=true record:=true   # simulated time
    ros2 launch fivebar_ros bringup.launch.py namespace:=robot1     # every node and topic under /robot1
    ros2 launch fivebar_ros bringup.launch.py use_mock:=true rviz:=true   # and RViz on config/fivebar.rviz

A thin mirror of what ``fivebar-trial`` starts (fivebar_ros/cli/trial.py): the same executables, the
same params file (``params_file``, default share/fivebar_ros/config/params.yaml), the estimator's
``phi0`` set to the mock driver's ``initial_phi`` with ``use_mock:=true``, and, with ``record:=true``,
``ros2 bag record`` (MCAP) of the suite's topics from :func:`fivebar_ros.topics.suite_topics`, the
list the trial's recorder uses.

Lifecycle: with ``autostart:=true`` (default) the driver (or mock driver) is configured and
activated, and the controller configured; the controller is activated too when
``activate_controller:=true`` (default with ``use_mock:=true``, not on the robot: there, activate it
with ``ros2 lifecycle set /controller activate`` once the robot rests and the estimate is valid).
The mock driver releases its plant ``start_delay`` s after activation (params file), or on
``ros2 service call /mock_driver/release std_srvs/srv/Trigger`` with ``wait_for_release:=true``.

``robot_state_publisher:=true`` (default) starts robot_state_publisher on config/fivebar.urdf in the
suite's namespace: with the estimator's ``floor -> base_link`` on /tf it gives every link's frame
(docs/visualisation.md); ``rviz:=true`` adds rviz2 with config/fivebar.rviz.

``lockstep:=true`` (with ``use_mock:=true``) runs the suite on simulated time in lockstep, as
``fivebar-trial --clock sim`` does (docs/architecture.md): the mock publishes ``/clock``, every node
has ``use_sim_time``, and the bag records with ``--use-sim-time``.

Not runnable on the PyPI-wheel machines (no launch, launch_ros, ros2cli there);
test/test_launch_files.py checks what can be checked without them.
"""

from __future__ import annotations

import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from fivebar_ros.topics import (
    CLOCK,
    DIAGNOSTICS,
    NODE_CONTROLLER,
    NODE_DRIVER,
    NODE_ESTIMATOR,
    NODE_MOCK_DRIVER,
    PARAMETER_EVENTS,
    suite_topics,
)

PACKAGE = "fivebar_ros"
#: the node executables this file starts (lib/fivebar_ros/<name>)
EXECUTABLES = (NODE_DRIVER, NODE_MOCK_DRIVER, NODE_ESTIMATOR, NODE_CONTROLLER)
#: the params file, relative to the package share directory
PARAMS_FILE = os.path.join("config", "params.yaml")
#: the robot's URDF (python -m fivebar_ros.model.urdf) and the RViz config, relative to the share directory
URDF_FILE = os.path.join("config", "fivebar.urdf")
RVIZ_FILE = os.path.join("config", "fivebar.rviz")


def _true(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "on")


def _lifecycle_up(node: LifecycleNode, activate: bool) -> list:
    """configure now; activate when it reaches inactive (if ``activate``)."""
    actions: list = [EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                                 transition_id=Transition.TRANSITION_CONFIGURE))]
    if activate:
        actions.insert(0, RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=node, goal_state="inactive",
            entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                                  transition_id=Transition.TRANSITION_ACTIVATE))])))
    return actions


def _setup(context, *args, **kwargs) -> list:  # noqa: ANN001, ANN002, ANN003 - launch's OpaqueFunction API
    use_mock = _true(LaunchConfiguration("use_mock").perform(context))
    record = _true(LaunchConfiguration("record").perform(context))
    autostart = _true(LaunchConfiguration("autostart").perform(context))
    act_ctrl = LaunchConfiguration("activate_controller").perform(context).strip().lower()
    activate_controller = use_mock if act_ctrl in ("", "auto") else _true(act_ctrl)
    params_file = LaunchConfiguration("params_file").perform(context)
    bag = LaunchConfiguration("bag").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context)
    sim = _true(LaunchConfiguration("lockstep").perform(context))
    if sim and not use_mock:
        raise RuntimeError("lockstep:=true is simulated time in lockstep with the mock driver: it needs use_mock:=true")

    with open(params_file, encoding="utf-8") as fh:
        params = yaml.safe_load(fh) or {}
    driver_name = NODE_MOCK_DRIVER if use_mock else NODE_DRIVER
    estimator_overrides = {}
    if use_mock:
        mock = (params.get(NODE_MOCK_DRIVER) or {}).get("ros__parameters", {})
        estimator_overrides = {"phi0": float(mock.get("initial_phi", 0.0)),
                               "contact_case": str(mock.get("contact_case", "A"))}

    # lockstep:=true: simulated time in lockstep (docs/architecture.md), as fivebar-trial --clock sim
    sim_driver = {"use_sim_time": True, "lockstep": True} if sim else {}
    sim_estimator = {"use_sim_time": True, "pair_by_stamp": True} if sim else {}
    sim_controller = {"use_sim_time": True, "trigger": "input"} if sim else {}
    driver = LifecycleNode(package=PACKAGE, executable=driver_name, name=driver_name, namespace=namespace,
                           parameters=[params_file, sim_driver], output="screen")
    estimator = Node(package=PACKAGE, executable=NODE_ESTIMATOR, name=NODE_ESTIMATOR, namespace=namespace,
                     parameters=[params_file, estimator_overrides, sim_estimator], output="screen")
    controller = LifecycleNode(package=PACKAGE, executable=NODE_CONTROLLER, name=NODE_CONTROLLER,
                               namespace=namespace, parameters=[params_file, sim_controller], output="screen")
    actions: list = [driver, estimator, controller]
    share = get_package_share_directory(PACKAGE)
    if _true(LaunchConfiguration("robot_state_publisher").perform(context)):
        with open(os.path.join(share, URDF_FILE), encoding="utf-8") as fh:
            urdf = fh.read()
        actions.append(Node(package="robot_state_publisher", executable="robot_state_publisher",
                            namespace=namespace, output="screen",
                            parameters=[{"robot_description": urdf, "use_sim_time": sim}]))
    if _true(LaunchConfiguration("rviz").perform(context)):
        actions.append(Node(package="rviz2", executable="rviz2", arguments=["-d", os.path.join(share, RVIZ_FILE)],
                            parameters=[{"use_sim_time": sim}], output="screen"))
    if autostart:
        actions += _lifecycle_up(driver, activate=True)
        actions += _lifecycle_up(controller, activate=activate_controller)
    if record:
        cmd = ["ros2", "bag", "record", "-s", "mcap"]
        if bag:
            cmd += ["-o", bag]
        if sim:
            cmd += ["--use-sim-time"]
        topics = list(suite_topics(robot=not use_mock, sim=sim))
        if namespace:  # the suite's relative topics live under the namespace (the absolute ones do not)
            ns = namespace.strip("/")
            topics = [t if t in (DIAGNOSTICS, PARAMETER_EVENTS, CLOCK) else f"/{ns}{t}" for t in topics]
        cmd += ["--topics", *topics]  # (positional topics are deprecated in Jazzy)
        actions.append(ExecuteProcess(cmd=cmd, output="screen"))
    return actions


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory(PACKAGE)
    return LaunchDescription([
        DeclareLaunchArgument("use_mock", default_value="false", description="mock_driver instead of driver"),
        DeclareLaunchArgument("record", default_value="false", description="ros2 bag record the suite's topics"),
        DeclareLaunchArgument("bag", default_value="", description="bag directory for record:=true"),
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, PARAMS_FILE),
                              description="params file of the suite"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="configure+activate the driver, configure the controller"),
        DeclareLaunchArgument("activate_controller", default_value="auto",
                              description="activate the controller too (auto: only with use_mock)"),
        DeclareLaunchArgument("lockstep", default_value="false",
                              description="simulated time in lockstep with the mock driver (use_sim_time for every "
                                          "node; deterministic; needs use_mock:=true)"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the suite's nodes"),
        DeclareLaunchArgument("robot_state_publisher", default_value="true",
                              description="robot_state_publisher on config/fivebar.urdf (the links' frames on /tf)"),
        DeclareLaunchArgument("rviz", default_value="false", description="rviz2 with config/fivebar.rviz"),
        OpaqueFunction(function=_setup),
    ])
