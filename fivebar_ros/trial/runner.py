"""The trial API: one rolling trial with the node suite as processes, recorded and reported.

Used by ``fivebar-trial`` (fivebar_ros.cli.trial), the integration tests and the benchmarks.

Clocks (``--clock``). ``sim`` (default, mock only): simulated time in lockstep. Every node runs with
``use_sim_time``; the mock driver publishes ``/clock`` and advances one sensor period only when the
command for its newest sample has arrived (``lockstep``), the estimator pairs the two sensor inputs
by stamp (``pair_by_stamp``) and the controller runs one cycle per estimate (``trigger: input``). The
result then depends on the samples only, not on the machine: a busy or slow machine makes the trial
slower, not different, and two runs with the same seed give the same ground truth. The protocol is
in docs/architecture.md. ``wall``: the nodes on the wall clock at their own rates, as on the robot
(timing and robustness measurements; the result depends on the scheduler).

Starts ``mock_driver`` (or, with ``--robot``, the real ``driver`` and no simulator), ``estimator`` and
``controller`` from ``install/fivebar_ros/lib/fivebar_ros`` (what ``ros2 run`` starts), each in its own
process with ``--ros-args --params-file config/params.yaml`` and ``-p`` overrides, with DDS kept on
this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) on a ROS domain of its own. An in-process
rclpy recorder subscribes every topic of the suite (:data:`fivebar_ros.topics.SUITE_TOPICS`) with raw
(serialized CDR) subscriptions whose QoS matches the publishers', and the bag is written with
:mod:`fivebar_ros.trial.bag` (MCAP, definitions embedded) into ``--out DIR/bag``; then plots and a summary
(:mod:`fivebar_ros.trial.report`) go into ``--out DIR``, and the nodes' logs into ``DIR/logs``.

Scheduling: where SCHED_FIFO is permitted (``--no-realtime`` turns it off) the mock driver's clock
thread gets it (``realtime_priority:=10``); the trial process lowers its own priority (nice +5)
after starting the nodes. On a loaded 2-core machine this keeps the simulated sensor stream regular
(mock_bench measures it). The estimator gets ``max_sample_gap:=0.1`` unless the params file sets
one (:data:`TRIAL_MAX_SAMPLE_GAP`).

Sequence (mock): start the processes; configure+activate the lifecycle drivers; the mock driver
(``wait_for_release:=true``) holds the plant frozen at the initial state while the estimator
(``phi0:=initial_phi``) estimates the gyro bias; once the estimate is valid the controller is
configured+activated, and when its first command arrives the plant is released (``~/release``) and
``t = 0``. The trial runs ``--duration`` s, or until 0.3 s after a landing or a fall-back; then the
controller is deactivated (it commands zero torque), every process gets SIGINT, and the exit codes
go into the summary. With ``--robot`` there is no release: the robot must rest at ``phi0`` until the
estimate is valid, and ``t = 0`` is the controller's activation.

The parts: :class:`~fivebar_ros.trial.settings.TrialSettings` (what the trial runs),
:class:`~fivebar_ros.trial.processes.SuiteProcesses` (the node processes),
:class:`~fivebar_ros.trial.recorder.Recorder` (the in-process recorder and the suite's remote
control); :class:`Trial` here is the sequence above, and this module re-exports the parts' names
(the CLI, the tests and the benchmarks import them from here).

This module imports rclpy (lazily, in the functions that need it): it needs the colcon build.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from fivebar_ros.topics import NODE_CONTROLLER, suite_topics
from fivebar_ros.trial.bringup import (  # noqa: F401  (re-exported)
    LIFECYCLE_NODES, STEADY_MAX_GAP_PERIODS, STEADY_TIMEOUT, STEADY_WINDOW, SuiteBringUp,
)
from fivebar_ros.trial.monitor import (  # noqa: F401  (re-exported)
    AFTER_END, FELL_PHI, MAX_TOUCHDOWNS, ROLLING_PHI, SIM_WALL_FACTOR, EndWatch, RunMonitor,
)
from fivebar_ros.trial.processes import (  # noqa: F401  (re-exported)
    RECORDER_NICE, NodeProcess, SuiteProcesses, _nice_once, process_cpu_s, ros_value, suite_env,
    wait_until,
)
from fivebar_ros.trial.recorder import Recorder, SuiteClient, TopicRecorder  # noqa: F401  (re-exported)
from fivebar_ros.trial.settings import (  # noqa: F401  (re-exported)
    CLOCKS, COMPOSED_EXECUTABLE, MOCK_RT_PRIORITY, SIM_OVERRIDES, TRIAL_MAX_SAMPLE_GAP, TrialSettings,
    default_domain_id, default_params_file, load_params, realtime_available, sim_trial_settings, unique_domain_id,
)

PACKAGE = "fivebar_ros"


def log(msg: str) -> None:
    print(f"[trial] {msg}", flush=True)


# -- one trial -------------------------------------------------------------------------------------
class Trial:
    """One trial in steps (module docstring): :meth:`start`, :meth:`bring_up`, :meth:`go`,
    :meth:`run_for`, :meth:`stop`, :meth:`write`, :meth:`close`. What it runs is ``settings``
    (:class:`TrialSettings`: the arguments below but ``out``, ``quiet`` and ``nice``), its processes
    ``processes`` (:class:`SuiteProcesses`), its recorder and remote control ``recorder``
    (:class:`Recorder`, from :meth:`start` to :meth:`close`). ``executables`` maps a node name to
    another executable path (tests). ``composed``: the estimator and the controller in one process
    (``estimator_controller``; a ``-p`` override then applies to its own node only). ``prefixes`` maps
    a process name to a command prefix (``taskset -c 1``, ``chrt -f 20``: docs/realtime.md). ``suite``:
    ``separate`` (the default) or ``composed``: driver, estimator and controller on one loop in the
    ``robot`` executable (docs/realtime.md)."""

    def __init__(self, out: Path, robot: bool = False, params_file: Path | None = None,
                 overrides: dict[str, dict[str, Any]] | None = None, domain_id: int | None = None,
                 quiet: bool = False, executables: dict[str, str] | None = None, nice: bool = True,
                 realtime: bool = True, clock: str = "wall", composed: bool = False,
                 prefixes: dict[str, list[str]] | None = None, suite: str = "separate") -> None:
        self.settings = TrialSettings(robot=robot, params_file=params_file, overrides=overrides, domain_id=domain_id,
                                      executables=executables, realtime=realtime, clock=clock, composed=composed,
                                      prefixes=prefixes, suite=suite)
        self.out = Path(out)
        self.nice = nice
        self.quiet = quiet
        self.processes = SuiteProcesses()
        self.recorder: Recorder | None = None
        self.meta: dict[str, Any] = {"robot": robot, "domain_id": self.domain_id, "params_file": str(self.params_file),
                                     "clock": clock, "composed": composed, "suite": suite}
        self.t_release: float | None = None  # monotonic
        self.release_ns: int | None = None  # sim: the release stamp (simulated ns)
        self.bringup: SuiteBringUp | None = None  # from start()
        self.monitor: RunMonitor | None = None  # from go()

    # -- the settings' and the processes' names, as the trial's ------------------------------------
    @property
    def clock(self) -> str:
        return self.settings.clock

    @property
    def sim(self) -> bool:
        return self.settings.sim

    @property
    def robot(self) -> bool:
        return self.settings.robot

    @property
    def domain_id(self) -> int:
        return self.settings.domain_id

    @property
    def params_file(self) -> Path:
        return self.settings.params_file

    @property
    def overrides(self) -> dict[str, dict[str, Any]]:
        return self.settings.overrides

    @property
    def driver_name(self) -> str:
        return self.settings.driver_name

    @property
    def steps(self) -> int:
        return self.settings.steps

    @property
    def procs(self) -> dict[str, NodeProcess]:
        return self.processes.procs

    @property
    def node_procs(self) -> dict[str, NodeProcess]:
        return self.processes.node_procs

    @property
    def exit_codes(self) -> dict[str, int]:
        return self.processes.exit_codes

    @property
    def proc_list(self) -> list[NodeProcess]:
        return self.processes.proc_list

    def node_params(self, node: str) -> dict[str, Any]:
        """The params file's values for ``node`` with this trial's overrides on top."""
        return self.settings.node_params(node)

    def say(self, msg: str) -> None:
        if not self.quiet:
            log(msg)

    # -- the sequence -------------------------------------------------------------------------------
    def start(self) -> None:
        """Set the DDS environment, start the recorder and the node processes."""
        env = suite_env(self.domain_id)
        self.settings.apply_trial_defaults()
        self.processes.start(self.settings, env, self.out / "logs")
        if self.nice:
            _nice_once()
        self.recorder = Recorder(suite_topics(self.robot, sim=self.sim), self.domain_id)
        self.bringup = SuiteBringUp(self.settings, self.processes, self.recorder, self.out, self.meta, self.say)
        self.meta["realtime"] = self.settings.realtime and not self.sim
        self.say(self.settings.describe() + f"domain {self.domain_id}: started " + self.processes.describe())

    def bring_up(self, timeout: float = 60.0) -> None:
        """Drivers and estimator active, the estimate valid, the controller configured (inactive)
        (:meth:`SuiteBringUp.bring_up`)."""
        assert self.bringup is not None, "Trial.start() first"
        self.bringup.bring_up(timeout)

    def activate(self, node: str) -> None:
        """Configure (if need be) and activate the lifecycle node ``node``."""
        assert self.bringup is not None, "Trial.start() first"
        self.bringup.activate(node)

    def go(self, timeout: float = 10.0) -> None:
        """Activate the controller and (mock) release the plant: t = 0 (:meth:`SuiteBringUp.go`)."""
        assert self.bringup is not None and self.recorder is not None, "Trial.start() first"
        self.bringup.go(timeout)
        self.t_release, self.release_ns = self.bringup.t_release, self.bringup.release_ns
        self.monitor = RunMonitor(self.settings, self.processes, self.recorder, self.meta, self.say, self.quiet,
                                  self.t_release, self.release_ns)

    def note_settings(self, duration: float, case: str = "A") -> None:
        """Put the trial's settings into the bag's metadata (after :meth:`bring_up`, which read the
        nodes' parameters): gain, strategy, duration, case, slope and the initial state, what the
        report's offline reference run needs."""
        mock = self.meta.get(self.driver_name, {}) if not self.robot else {}
        ctrl = self.meta.get("controller", {})
        self.meta.update({"kappa": ctrl.get("kappa"), "strategy": ctrl.get("strategy"), "duration": duration,
                          "case": mock.get("contact_case", case), "slope": mock.get("slope", 0.0),
                          "slope_deg": math.degrees(mock.get("slope", 0.0))})
        if mock:
            self.meta["q0"] = [*mock.get("initial_theta", []), mock.get("initial_phi")]
            self.meta["qd0"] = [*mock.get("initial_theta_dot", [0.0] * 4), mock.get("initial_phi_dot")]

    def sim_time(self) -> float:
        """Sim clock: simulated seconds since the release (from the newest ground truth), or 0."""
        return self.monitor.sim_time() if self.monitor is not None else 0.0

    def progress_line(self) -> str:
        assert self.monitor is not None, "Trial.go() first"
        return self.monitor.progress_line()

    def run_for(self, duration: float, progress_period: float = 0.25, stop_on_end: bool = True) -> str:
        """Record for ``duration`` s after t = 0 (or until AFTER_END s after a landing/fall-back); how it
        ended (``duration``, ``landed``, ``fell back``, ``<process> exited``, ``stalled``).

        Also measures each process' CPU time over the run (``meta["cpu"]``): per wall second (the
        fraction of a core) and, on the sim clock, per simulated second (the fraction of a core the
        same work would take at real-time speed). :meth:`RunMonitor.run_for`."""
        assert self.monitor is not None, "Trial.go() first"
        return self.monitor.run_for(duration, progress_period, stop_on_end)

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """Deactivate the controller (zero torque), SIGINT every process, stop the recorder."""
        rec = self.recorder
        if rec is not None and self.lifecycle_nodes_ok(NODE_CONTROLLER):
            try:  # (an rclpy lifecycle node raises on a transition invalid in its state: ask first)
                if rec.lifecycle_state(NODE_CONTROLLER) == "active":
                    rec.lifecycle(NODE_CONTROLLER, "deactivate", 3.0)
                    time.sleep(0.05)
            except Exception:  # noqa: BLE001 - best effort: the processes are stopped anyway
                pass
        self.processes.stop(timeout)
        self.say("stopped: " + ", ".join(f"{n} exit {c}" for n, c in self.exit_codes.items()))
        return self.exit_codes

    @property
    def lifecycle_nodes(self) -> dict[str, bool]:
        """node -> whether it is a lifecycle node (known after :meth:`bring_up`)."""
        return self.bringup.lifecycle_nodes if self.bringup is not None else {}

    def lifecycle_nodes_ok(self, node: str) -> bool:
        return bool(self.lifecycle_nodes.get(node)) and self.node_procs[node].alive()

    def write(self) -> Path:
        """Write the bag (out/bag) with the trial metadata; returns its path."""
        from fivebar_ros.trial.bag import TRIAL_KEY, write_bag

        assert self.recorder is not None
        records = self.recorder.stop_recording()
        bag_dir = self.out / "bag"
        if bag_dir.exists():
            import shutil

            shutil.rmtree(bag_dir)
        topics = {t: m for t, m in self.recorder.topics.items() if t in self.recorder.subs}
        write_bag(bag_dir, topics, records, qos=self.recorder.qos,
                  custom_data={TRIAL_KEY: json.dumps(self.meta, default=str)})
        self.say(f"bag {bag_dir}: " + ", ".join(f"{t} {self.recorder.counts.get(t, 0)}" for t in topics))
        return bag_dir

    def finish(self) -> Path | None:
        """:meth:`stop`, then the bag written if anything was recorded (its path, else None), then
        :meth:`close`, whatever went wrong before (the processes never outlive the trial)."""
        try:
            self.stop()
        finally:
            bag = self.write() if self.recorder is not None and self.recorder.records else None
            self.close()
        return bag

    def close(self) -> None:
        self.processes.close()
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
