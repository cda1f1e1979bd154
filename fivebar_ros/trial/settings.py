"""What one trial runs: the params file, the clock, the overrides per node, the processes.

:class:`TrialSettings` resolves a trial's configuration (fivebar-trial's options, a test's or a
benchmark's arguments) into what the node processes are started with: the params file's values, the
sim clock's lockstep settings (:data:`SIM_OVERRIDES`), the trial's own defaults (the mock's release,
the estimator started where the mock's robot starts) and the processes (one per node, or the
estimator and the controller composed). :func:`sim_trial_settings` is the same for a sim-clock trial
that is not run (what :func:`fivebar_ros.sim.lockstep.replay` takes).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fivebar_ros.resources import config_dir, load_yaml
from fivebar_ros.topics import NODE_CONTROLLER, NODE_DRIVER, NODE_ESTIMATOR, NODE_MOCK_DRIVER

#: the estimator's max_sample_gap in mock trials unless the params file sets one (s): this machine
#: stalls even a SCHED_FIFO thread for up to ~20 ms every 5-20 s (a 1 ms sleeper measured 14-21 ms
#: maxima per 20 s, idle or loaded; 62 ms seen with the whole suite and pytest on 2 cores), and the
#: estimator drops its phi integral at a larger gap (config/params.yaml sets the same)
TRIAL_MAX_SAMPLE_GAP = 0.1
#: SCHED_FIFO priority of the mock driver's clock thread with ``realtime`` (its realtime_priority).
#: Only that thread (~0.4 core): the whole suite under SCHED_FIFO is ~1.7 cores of real-time load on
#: 2 cores, and the kernel's RT throttling (95 % per second) then stalls it for 50 ms at a time.
MOCK_RT_PRIORITY = 10
#: the executable of the estimator and controller composed in one process (Trial ``composed``)
COMPOSED_EXECUTABLE = "estimator_controller"
#: values of ``--clock``
CLOCKS = ("sim", "wall")
#: sim clock: the settings that make the suite a lockstep simulation (per node, ``-p`` overrides)
#: the one-process suite (``suite: composed``): driver, estimator and controller on one loop
ROBOT_EXECUTABLE = "robot"
#: its own node (the loop's parameters and diagnostics)
ROBOT_NODE = "robot"
#: values of ``suite``
SUITES = ("separate", "composed")
SIM_OVERRIDES: dict[str, dict[str, Any]] = {
    NODE_MOCK_DRIVER: {"use_sim_time": True, "lockstep": True, "wait_for_release": False, "clock": "thread"},
    NODE_ESTIMATOR: {"use_sim_time": True, "pair_by_stamp": True},
    NODE_CONTROLLER: {"use_sim_time": True, "trigger": "input"},
}


def sim_trial_settings(duration: float = 1.5, noise: bool = True, params_file: str | Path | None = None,
                       **overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A sim-clock mock trial's settings as ``fivebar-trial --clock sim`` records them, without running
    it: the params file (default: the package's config/params.yaml, which sets every parameter), the
    sim-clock overrides (:data:`SIM_OVERRIDES`), then ``overrides`` (node -> {parameter: value}), the
    estimator started in the mock's case at its phi as :meth:`TrialSettings.apply_trial_defaults` does; noise-free sensors
    unless ``noise``. What :func:`fivebar_ros.sim.lockstep.replay` takes."""
    path = Path(params_file) if params_file is not None else Path(config_dir()) / "params.yaml"
    file_params = load_params(path)
    nodes: dict[str, dict[str, Any]] = {}
    for node in (NODE_MOCK_DRIVER, NODE_ESTIMATOR, NODE_CONTROLLER):
        nodes[node] = {**file_params.get(node, {}), **SIM_OVERRIDES.get(node, {})}
    if not noise:
        nodes[NODE_MOCK_DRIVER].update({"encoder_counts": 0, "gyro_noise_density": 0.0})
    for node, values in overrides.items():
        nodes[node].update(values)
    mock, est = nodes[NODE_MOCK_DRIVER], dict(overrides.get(NODE_ESTIMATOR, {}))
    # as fivebar-trial does: the estimator starts where the mock's robot starts, unless told otherwise
    nodes[NODE_ESTIMATOR].update({"phi0": est.get("phi0", mock["initial_phi"]),
                                  "contact_case": est.get("contact_case", mock["contact_case"])})
    return {"clock": "sim", "robot": False, "duration": float(duration), "case": mock["contact_case"],
            "q0": [*mock["initial_theta"], mock["initial_phi"]], "qd0": [*mock["initial_theta_dot"], mock["initial_phi_dot"]],
            **nodes}


def realtime_available() -> bool:
    """Whether this process may give a thread SCHED_FIFO (probed in a child process)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    try:
        return subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def default_params_file() -> Path:
    return config_dir() / "params.yaml"


def unique_domain_id() -> int:
    """A ROS domain id for this run (1..101, from the pid; Fast DDS's safe range on Linux)."""
    return 1 + os.getpid() % 101


def default_domain_id() -> int:
    """``ROS_DOMAIN_ID`` when the user has set it, else :func:`unique_domain_id`."""
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    return int(env) if env.isdigit() else unique_domain_id()


def load_params(path: Path) -> dict[str, dict[str, Any]]:
    """node name -> its ros__parameters in a params file."""
    raw = load_yaml(path, "params file", allow_empty=True)
    return {str(k).lstrip("/"): dict((v or {}).get("ros__parameters", {})) for k, v in raw.items()
            if isinstance(v, dict)}


class TrialSettings:
    """One trial's configuration, resolved: the clock (``sim``: lockstep, mock only; ``wall``), the
    robot or the mock, the params file and its values, the ``-p`` overrides per node, the ROS domain,
    and the processes (``executables``: node name -> another executable path, tests; ``composed``:
    the estimator and the controller in one process; ``prefixes``: process name -> a command prefix
    such as ``taskset -c 1``, docs/realtime.md). ``realtime``: SCHED_FIFO for the mock's clock thread,
    where this machine permits it."""

    def __init__(self, robot: bool = False, params_file: Path | None = None,
                 overrides: Mapping[str, Mapping[str, Any]] | None = None, domain_id: int | None = None,
                 executables: Mapping[str, str] | None = None, realtime: bool = True, clock: str = "wall",
                 composed: bool = False, prefixes: Mapping[str, list[str]] | None = None,
                 suite: str = "separate") -> None:
        if clock not in CLOCKS:
            raise ValueError(f"clock={clock!r} is not one of {CLOCKS}")
        if clock == "sim" and robot:
            raise ValueError("clock='sim' needs the simulated robot (not --robot)")
        self.clock = clock
        self.sim = clock == "sim"
        self.realtime = realtime and realtime_available()
        self.executables = dict(executables or {})
        self.robot = robot
        self.params_file = Path(params_file) if params_file is not None else default_params_file()
        self.overrides = {k: dict(v) for k, v in (overrides or {}).items()}
        self.domain_id = domain_id if domain_id is not None else unique_domain_id()
        self.driver_name = NODE_DRIVER if robot else NODE_MOCK_DRIVER
        self.file_params = load_params(self.params_file) if self.params_file.is_file() else {}
        self.composed = composed
        if suite not in SUITES:
            raise ValueError(f"suite={suite!r} is not one of {SUITES}")
        #: ``separate`` (a process per node, or ``composed`` estimator + controller) or ``composed``:
        #: driver, estimator and controller on one loop in the robot executable (ROBOT_EXECUTABLE)
        self.suite = suite
        self.prefixes = {k: list(v) for k, v in (prefixes or {}).items()}  # process name -> command prefix
        self.steps = int(self.node_params(NODE_CONTROLLER).get("steps", 1))  # the controller's: when to stop

    def node_params(self, node: str) -> dict[str, Any]:
        """The params file's values for ``node`` with this trial's overrides on top."""
        return {**self.file_params.get(node, {}), **self.overrides.get(node, {})}

    def apply_trial_defaults(self) -> None:
        """The overrides a trial adds where neither the params file's overrides nor the caller's set them:
        the sim clock's (:data:`SIM_OVERRIDES`); with the mock, its release on the trial's call and its
        lifecycle driven by the trial, the estimator started in the mock's case at its phi, the mock's
        clock thread under SCHED_FIFO (wall clock, where permitted) and the estimator's
        :data:`TRIAL_MAX_SAMPLE_GAP` unless the params file sets one."""
        if self.sim:
            for node, values in SIM_OVERRIDES.items():
                for k, v in values.items():
                    self.overrides.setdefault(node, {}).setdefault(k, v)
        if self.robot:
            return
        mock = self.node_params(NODE_MOCK_DRIVER)
        self.overrides.setdefault(NODE_MOCK_DRIVER, {}).setdefault("wait_for_release", True)
        self.overrides[NODE_MOCK_DRIVER].setdefault("autostart", False)
        est = self.overrides.setdefault(NODE_ESTIMATOR, {})
        est.setdefault("phi0", float(mock.get("initial_phi", math.radians(20.0))))
        est.setdefault("contact_case", str(mock.get("contact_case", "A")))
        if self.realtime and not self.sim:
            self.overrides[NODE_MOCK_DRIVER].setdefault("realtime_priority", MOCK_RT_PRIORITY)
        if "max_sample_gap" not in self.file_params.get(NODE_ESTIMATOR, {}):
            est.setdefault("max_sample_gap", TRIAL_MAX_SAMPLE_GAP)

    def process_groups(self) -> list[tuple[str, tuple[str, ...]]]:
        """(process name, the nodes it runs): the driver, then the estimator and the controller (one
        process each, or composed in :data:`COMPOSED_EXECUTABLE`)."""
        if self.suite == "composed":
            return [(ROBOT_EXECUTABLE, (ROBOT_NODE, self.driver_name, NODE_ESTIMATOR, NODE_CONTROLLER))]
        groups: list[tuple[str, tuple[str, ...]]] = [(self.driver_name, (self.driver_name,))]
        groups += ([(COMPOSED_EXECUTABLE, (NODE_ESTIMATOR, NODE_CONTROLLER))] if self.composed
                   else [(NODE_ESTIMATOR, (NODE_ESTIMATOR,)), (NODE_CONTROLLER, (NODE_CONTROLLER,))])
        return groups

    def process_overrides(self, name: str, nodes: tuple[str, ...]) -> dict[str, Any]:
        """The ``-p`` overrides of process ``name`` running ``nodes``: in a process of several nodes each
        override applies to its own node only (``-p node:name:=value``)."""
        if len(nodes) == 1:
            return self.overrides.get(name, {})
        out = {f"{n}:{k}": v for n in nodes for k, v in self.overrides.get(n, {}).items()}
        if ROBOT_NODE in nodes:  # the loop's own: the backend and the clock follow the trial's
            out.setdefault(f"{ROBOT_NODE}:backend", "can" if self.robot else "sim")
            out.setdefault(f"{ROBOT_NODE}:clock", "sim" if self.sim else "wall")
        return out

    def describe(self) -> str:
        """The clock in words, as the trial's start line says it."""
        return "simulated time in lockstep, " if self.sim else (
            "wall clock, mock clock SCHED_FIFO, " if self.realtime and not self.robot else "wall clock, ")
