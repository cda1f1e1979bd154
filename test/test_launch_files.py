"""launch/bringup.launch.py, checked without launch/launch_ros (not installable from PyPI).

- every file it names exists: the node executables (source launchers and installed), the params
  file (source and installed share), the package (package.xml);
- its recorded topic list is the suite's: it calls :func:`fivebar_ros.topics.suite_topics` (the list
  fivebar-trial's recorder uses) and names no topic literal of its own;
- the suite's list covers every topic the nodes publish (literal names in fivebar_ros/nodes/*.py,
  ``~/x`` resolved with the node's default name) and every publisher topic is listed;
- ``suite:=composed``: the robot executable's ``-p node:name:=value`` overrides (the launch file's
  :func:`robot_overrides`, loaded without launch_ros through stand-in modules) are the ones
  ``fivebar-trial --suite composed`` gives it (backend, clock, the parts' sim time, the estimator's
  start), each addressed to one node of the process;
- with launch_ros importable (a full Jazzy install), the launch description is built and the
  ``ros2 bag record`` command's topics are compared too.
"""

from __future__ import annotations

import ast
import importlib.util
import re
from pathlib import Path

import pytest

from fivebar_ros import topics as T

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "launch" / "bringup.launch.py"


def _tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(encoding="utf-8"), filename=str(LAUNCH))


def _constant(tree: ast.Module, name: str) -> object:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return node.value
    raise AssertionError(f"{LAUNCH.name} defines no {name}")


def test_launch_file_parses_and_names_existing_executables(node_executable) -> None:
    tree = _tree()
    value = _constant(tree, "EXECUTABLES")
    assert isinstance(value, ast.Tuple)
    from fivebar_ros.trial.settings import ROBOT_EXECUTABLE

    names = [ROBOT_EXECUTABLE if e.id == "ROBOT_EXECUTABLE" else getattr(T, e.id)
             for e in value.elts if isinstance(e, ast.Name)]
    assert sorted(names) == sorted([T.NODE_DRIVER, T.NODE_MOCK_DRIVER, T.NODE_ESTIMATOR, T.NODE_CONTROLLER,
                                    ROBOT_EXECUTABLE])
    for name in names:
        assert (REPO / "scripts" / "nodes" / name).is_file(), name
        assert node_executable(name).is_file()


def test_launch_file_package_and_params_file_exist(install_prefix: Path) -> None:
    tree = _tree()
    pkg = _constant(tree, "PACKAGE")
    assert isinstance(pkg, ast.Constant)
    assert f"<name>{pkg.value}</name>" in (REPO / "package.xml").read_text()
    rel = _constant(tree, "PARAMS_FILE")
    assert isinstance(rel, ast.Call)  # os.path.join("config", "params.yaml")
    parts = [a.value for a in rel.args if isinstance(a, ast.Constant)]
    assert (REPO.joinpath(*parts)).is_file()
    share = install_prefix / "share" / str(pkg.value)
    assert share.joinpath(*parts).is_file(), "params file not installed: run make setup"
    assert (share / "launch" / LAUNCH.name).is_file(), "launch file not installed: run make setup"


def test_launch_file_visualisation_files_and_dependencies(install_prefix: Path) -> None:
    """robot_state_publisher:=true / rviz:=true read the installed URDF and RViz config, and the two
    packages they start are exec_depends (rosdep installs them on the robot)."""
    tree = _tree()
    share = install_prefix / "share" / "fivebar_ros"
    for const in ("URDF_FILE", "RVIZ_FILE"):
        rel = _constant(tree, const)
        assert isinstance(rel, ast.Call)
        parts = [a.value for a in rel.args if isinstance(a, ast.Constant)]
        assert REPO.joinpath(*parts).is_file(), parts
        assert share.joinpath(*parts).is_file(), f"{parts} not installed: run make setup"
    package_xml = (REPO / "package.xml").read_text()
    text = LAUNCH.read_text()
    for pkg in ("robot_state_publisher", "rviz2"):
        assert f"<exec_depend>{pkg}</exec_depend>" in package_xml, pkg
        assert f'package="{pkg}"' in text, pkg
    declared = {c.args[0].value for c in ast.walk(tree) if isinstance(c, ast.Call)
                and getattr(c.func, "id", "") == "DeclareLaunchArgument" and isinstance(c.args[0], ast.Constant)}
    assert {"robot_state_publisher", "rviz"} <= declared


def test_launch_records_the_suite_topics() -> None:
    tree = _tree()
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "fivebar_ros.topics"
                for a in n.names}
    assert "suite_topics" in imported
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "suite_topics"]
    assert len(calls) == 1
    literals = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    stray = {s for s in literals if (s.startswith("/") and s != "/") or s in {t.lstrip("/") for t in T.SUITE_TOPICS}}
    assert not stray, f"topic literals in the launch file instead of fivebar_ros.topics: {stray}"
    # the same list fivebar-trial's recorder subscribes
    trial_src = (REPO / "fivebar_ros" / "trial" / "runner.py").read_text()
    assert "Recorder(suite_topics(self.robot, sim=self.sim)" in trial_src


def _published_topics() -> dict[str, set[str]]:
    """node default name -> topics its source publishes (literal names)."""
    out: dict[str, set[str]] = {}
    for path in sorted((REPO / "fivebar_ros" / "nodes").glob("*.py")):
        node = path.stem
        if node not in (T.NODE_DRIVER, T.NODE_MOCK_DRIVER, T.NODE_ESTIMATOR, T.NODE_CONTROLLER):
            continue
        src = path.read_text(encoding="utf-8")
        found = set()
        for m in re.finditer(r"create_(?:lifecycle_)?publisher\(\s*\w+\s*,\s*[\"']([^\"']+)[\"']", src):
            name = m.group(1)
            name = f"/{node}/{name[2:]}" if name.startswith("~/") else (name if name.startswith("/") else f"/{name}")
            found.add(name)
        out[node] = found
    return out


def test_suite_topics_cover_what_the_nodes_publish() -> None:
    published = _published_topics()
    assert T.NODE_MOCK_DRIVER in published and published[T.NODE_MOCK_DRIVER]
    every = set().union(*published.values())
    missing = every - set(T.SUITE_TOPICS)
    assert not missing, f"published but not recorded: {missing}"
    for topic in (T.JOINT_STATES, T.IMU, T.GROUND_TRUTH, T.DIAGNOSTICS):
        assert topic in published[T.NODE_MOCK_DRIVER]
    # the robot's list drops only the mock's ground truth
    assert set(T.suite_topics(robot=False)) - set(T.suite_topics(robot=True)) == {T.GROUND_TRUTH}


def _launch_module() -> object:
    """The launch file as a module, launch/launch_ros/ament_index replaced by stand-ins (only its own
    functions are called)."""
    import sys
    from unittest import mock

    stand_ins = {name: mock.MagicMock() for name in (
        "launch", "launch.actions", "launch.events", "launch.substitutions", "launch_ros", "launch_ros.actions",
        "launch_ros.event_handlers", "launch_ros.events", "launch_ros.events.lifecycle", "ament_index_python",
        "ament_index_python.packages", "lifecycle_msgs", "lifecycle_msgs.msg")}
    with mock.patch.dict(sys.modules, {k: v for k, v in stand_ins.items() if importlib.util.find_spec(k.split(".")[0]) is None}):
        spec = importlib.util.spec_from_file_location("bringup_offline", LAUNCH)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("sim", [False, True])
def test_composed_suite_overrides_are_the_trials(sim: bool) -> None:
    from fivebar_ros.trial.settings import ROBOT_NODE, SUITES, TrialSettings

    mod = _launch_module()
    assert tuple(mod.SUITES) == SUITES  # type: ignore[attr-defined]
    trial = TrialSettings(clock="sim" if sim else "wall", suite="composed")
    trial.apply_trial_defaults()
    (name, nodes), = trial.process_groups()
    theirs = trial.process_overrides(name, nodes)
    mock_params = trial.node_params(T.NODE_MOCK_DRIVER)
    est = {"phi0": float(mock_params["initial_phi"]), "contact_case": str(mock_params["contact_case"])}
    ours = mod.robot_overrides(T.NODE_MOCK_DRIVER, est, sim, True, False)  # type: ignore[attr-defined]
    assert ours[f"{ROBOT_NODE}:backend"] == "sim" and ours[f"{ROBOT_NODE}:clock"] == ("sim" if sim else "wall")
    assert ours[f"{T.NODE_MOCK_DRIVER}:autostart"] is True and ours[f"{T.NODE_CONTROLLER}:autostart"] is False
    for key, value in ours.items():
        node, _, param = key.partition(":")
        assert node in nodes and param, key  # every override is addressed to one node of the process
        if param != "autostart":  # (the trial brings the nodes up through their services)
            assert theirs.get(key) == value, (key, value, theirs.get(key))
    can = mod.robot_overrides(T.NODE_DRIVER, {}, False, False, False)  # type: ignore[attr-defined]
    assert can == {f"{ROBOT_NODE}:backend": "can", f"{ROBOT_NODE}:clock": "wall"}


@pytest.mark.skipif(importlib.util.find_spec("launch_ros") is None, reason="launch_ros not installed (PyPI wheels)")
def test_launch_description_record_command() -> None:  # pragma: no cover - needs a full Jazzy install
    from launch import LaunchContext
    from launch.actions import ExecuteProcess

    spec = importlib.util.spec_from_file_location("bringup", LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    ld = mod.generate_launch_description()
    ctx = LaunchContext()
    for action in ld.entities[:-1]:
        action.visit(ctx)
    ctx.launch_configurations.update({"use_mock": "true", "record": "true"})
    actions = mod._setup(ctx)
    rec = [a for a in actions if isinstance(a, ExecuteProcess)]
    assert len(rec) == 1
    cmd = [c.perform(ctx) if hasattr(c, "perform") else str(c) for c in rec[0].cmd]
    assert cmd[cmd.index("--topics") + 1:] == list(T.suite_topics(robot=False))
