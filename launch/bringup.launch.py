"""Bring up the fivebar_ros node suite on a machine with a full ROS 2 Jazzy install.

    ros2 launch fivebar_ros bringup.launch.py                      # robot: driver, estimator, controller
    ros2 launch fivebar_ros bringup.launch.py use_mock:=true       # simulated robot (mock_driver)
    ros2 launch fivebar_ros bringup.launch.py record:=true bag:=trial1
    ros2 launch fivebar_ros bringup.launch.py use_mock:=true lockstep:=true record:=true   # simulated time
    ros2 launch fivebar_ros bringup.launch.py namespace:=robot1     # every node and topic under /robot1
    ros2 launch fivebar_ros bringup.launch.py use_mock:=true rviz:=true   # and RViz on config/fivebar.rviz
    ros2 launch fivebar_ros bringup.launch.py suite:=composed      # one process, one loop (robot executable)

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

``suite:=composed`` starts the ``robot`` executable instead of the three node processes: driver (or
mock driver), estimator and controller on one real-time loop in one process, the same node names,
parameters, services and topics (docs/realtime.md). Its lifecycle nodes come up through their own
``autostart`` parameter (the driver configured and activated; the controller too when
``activate_controller`` says so, otherwise it stays unconfigured: ``ros2 lifecycle set /controller
configure``, then ``activate``); ``lockstep:=true`` runs its loop on simulated time
(``robot:clock:=sim``).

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
from fivebar_ros.trial.processes import ros_value
from fivebar_ros.trial.settings import ROBOT_EXECUTABLE, ROBOT_NODE

PACKAGE = "fivebar_ros"
#: the node executables this file starts (lib/fivebar_ros/<name>)
EXECUTABLES = (NODE_DRIVER, NODE_MOCK_DRIVER, NODE_ESTIMATOR, NODE_CONTROLLER, ROBOT_EXECUTABLE)
#: values of ``suite``: a process per node, or driver, estimator and controller on one loop (``robot``)
SUITES = ("separate", "composed")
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


def _separate_nodes(params_file: str, namespace: str, driver_name: str, estimator_overrides: dict, sim: bool,
                    autostart: bool, activate_controller: bool) -> list:
    """suite:=separate: the driver, the estimator and the controller, a process each."""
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
    if autostart:
        actions += _lifecycle_up(driver, activate=True)
        actions += _lifecycle_up(controller, activate=activate_controller)
    return actions


def robot_overrides(driver_name: str, estimator_overrides: dict, sim: bool, autostart: bool,
                    activate_controller: bool) -> dict[str, object]:
    """suite:=composed: the robot process' ``-p node:name:=value`` overrides (each applies to its own
    node only: a dict of parameters would reach every node of the process)."""
    out: dict[str, object] = {f"{ROBOT_NODE}:backend": "sim" if driver_name == NODE_MOCK_DRIVER else "can",
                              f"{ROBOT_NODE}:clock": "sim" if sim else "wall"}
    out.update({f"{NODE_ESTIMATOR}:{k}": v for k, v in estimator_overrides.items()})
    if sim:
        # the parts' clocks follow the /clock the loop publishes (as fivebar-trial --suite composed --clock sim)
        out.update({f"{node}:use_sim_time": True for node in (driver_name, NODE_ESTIMATOR, NODE_CONTROLLER)})
    if autostart:
        out[f"{driver_name}:autostart"] = True
        out[f"{NODE_CONTROLLER}:autostart"] = activate_controller
    return out


def _robot_process(params_file: str, namespace: str, driver_name: str, estimator_overrides: dict, sim: bool,
                   autostart: bool, activate_controller: bool) -> Node:
    """suite:=composed: the robot executable (no ``name``: it would rename every node of the process)."""
    overrides = robot_overrides(driver_name, estimator_overrides, sim, autostart, activate_controller)
    args = [a for k, v in overrides.items() for a in ("-p", f"{k}:={ros_value(v)}")]
    return Node(package=PACKAGE, executable=ROBOT_EXECUTABLE, namespace=namespace, parameters=[params_file],
                ros_arguments=args, output="screen")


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

    suite = LaunchConfiguration("suite").perform(context).strip()
    if suite not in SUITES:
        raise RuntimeError(f"suite:={suite} is not one of {list(SUITES)}")
    if suite == "composed":
        actions: list = [_robot_process(params_file, namespace, driver_name, estimator_overrides, sim, autostart,
                                        activate_controller)]
    else:
        actions = _separate_nodes(params_file, namespace, driver_name, estimator_overrides, sim, autostart,
                                  activate_controller)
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
        DeclareLaunchArgument("suite", default_value="separate",
                              description=f"one of {list(SUITES)}: a process per node, or driver, estimator and "
                                          "controller on one real-time loop in one process (robot)"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the suite's nodes"),
        DeclareLaunchArgument("robot_state_publisher", default_value="true",
                              description="robot_state_publisher on config/fivebar.urdf (the links' frames on /tf)"),
        DeclareLaunchArgument("rviz", default_value="false", description="rviz2 with config/fivebar.rviz"),
        OpaqueFunction(function=_setup),
    ])
