"""The robot executable (fivebar_ros.nodes.robot) over real DDS on simulated time.

The process runs the one-thread loop on the simulated robot with ``robot:clock:=sim`` (simulated time
as fast as the machine allows, /clock published, every cycle's messages published before the next
cycle), and is observed from a probe node: every topic of the separate suite is there with the
separate nodes' names; the ground truth is the lockstep replay's bit for bit (the same components in
the same order: the composed suite gives the separate suite's trajectory); parameter sets are checked
by the same schemas and settings (a refused set changes nothing, an accepted one reaches the loop);
the controller's lifecycle starts and stops the commands.
"""

from __future__ import annotations

import math
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from rcl_interfaces.msg import Parameter as ParamMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from fivebar_ros.msg import ControllerStatus, RollingState  # noqa: E402
from fivebar_ros.sim.lockstep import replay  # noqa: E402
from fivebar_ros.trial.settings import SUITES, sim_trial_settings  # noqa: E402

NANO = 1_000_000_000
#: s: the longest an awaited event (a DDS message, a service answer) may take; only a failure waits it
WAIT = 60.0
TOPICS: dict[str, Any] = {"joint_states": JointState, "imu/data_raw": Imu, "rolling_state": RollingState,
                          "effort_command": JointState, "controller/status": ControllerStatus,
                          "mock_driver/ground_truth": RollingState, "/diagnostics": DiagnosticArray, "/clock": Clock}


def _stamp(msg: Any) -> int:
    st = msg.clock if isinstance(msg, Clock) else msg.header.stamp
    return int(st.sec) * NANO + int(st.nanosec)


class Probe:
    """A node recording every message of :data:`TOPICS`, spun in a thread of its own."""

    def __init__(self, context: Any) -> None:
        self.node = rclpy.create_node("robot_probe", context=context)
        self.msgs: dict[str, list[Any]] = {t: [] for t in TOPICS}
        self.lock = threading.Lock()
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, kind in TOPICS.items():
            self.node.create_subscription(kind, topic, self._keep(topic), qos)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _keep(self, topic: str) -> Callable[[Any], None]:
        def keep(msg: Any) -> None:
            with self.lock:
                self.msgs[topic].append(msg)
        return keep

    def _spin(self) -> None:
        while not self.stop:
            self.executor.spin_once(timeout_sec=0.05)

    def wait(self, cond: Callable[[], Any], what: str) -> Any:
        end = time.monotonic() + WAIT
        while True:
            with self.lock:
                value = cond()
            if value:
                return value
            assert time.monotonic() < end, f"timed out waiting for {what}"
            time.sleep(0.01)

    def call(self, kind: Any, name: str, request: Any) -> Any:
        client = self.node.create_client(kind, name)
        assert client.wait_for_service(timeout_sec=WAIT), name
        future = client.call_async(request)
        end = time.monotonic() + WAIT
        while not future.done():
            assert time.monotonic() < end, f"no answer from {name}"
            time.sleep(0.005)
        self.node.destroy_client(client)
        return future.result()

    def transition(self, node: str, transition: int) -> bool:
        req = ChangeState.Request()
        req.transition.id = transition
        return bool(self.call(ChangeState, f"/{node}/change_state", req).success)

    def set_double(self, node: str, name: str, value: float) -> Any:
        req = SetParameters.Request()
        req.parameters = [ParamMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))]
        return self.call(SetParameters, f"/{node}/set_parameters", req).results[0]

    def close(self) -> None:
        self.stop = True
        self.thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()


def _params_file(tmp_path: Path, trial: dict[str, Any]) -> Path:
    doc = {node: {"ros__parameters": dict(trial[node])} for node in ("mock_driver", "estimator", "controller")}
    doc["mock_driver"]["ros__parameters"]["autostart"] = False  # the test configures and activates it
    doc["controller"]["ros__parameters"]["autostart"] = True
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _start(suite: str, params: Path, node_executable: Callable[[str], Path]) -> list[subprocess.Popen[str]]:
    """The suite's processes on one params file: the robot process, or one process per node."""
    if suite == "composed":
        cmds = [[str(node_executable("robot")), "--ros-args", "--params-file", str(params), "-p", "robot:clock:=sim"]]
    else:
        cmds = [[str(node_executable(node)), "--ros-args", "--params-file", str(params)]
                for node in ("mock_driver", "estimator", "controller")]
    return [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for cmd in cmds]


@pytest.fixture(params=SUITES)
def robot(request: pytest.FixtureRequest, tmp_path: Path, node_executable: Callable[[str], Path],
          rclpy_context: Any) -> Iterator[tuple[Probe, dict[str, Any]]]:
    """The suite (``separate``: the three node processes; ``composed``: the robot process) on the same
    settings, the mock driver configured, observed from a probe; yields the probe and the settings."""
    trial = sim_trial_settings(0.4, noise=True)
    trial["suite"] = request.param
    procs = _start(request.param, _params_file(tmp_path, trial), node_executable)
    probe = Probe(rclpy_context)
    try:
        assert probe.transition("mock_driver", Transition.TRANSITION_CONFIGURE)
        # every publisher of the suite known to the probe before the loop starts: no cycle is missed
        for topic in ("joint_states", "imu/data_raw", "rolling_state", "effort_command", "controller/status",
                      "mock_driver/ground_truth"):
            probe.wait(lambda t=topic: probe.node.count_publishers(t if t.startswith("/") else "/" + t) >= 1, topic)
        yield probe, trial
    finally:
        probe.close()
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                out, _ = proc.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
            print(out)


def test_every_topic_and_the_trajectory_of_the_separate_suite(robot: tuple[Probe, dict[str, Any]]) -> None:
    probe, trial = robot
    ref = replay(trial)
    end = ref.stamp_ns[-1]
    assert probe.transition("mock_driver", Transition.TRANSITION_ACTIVATE)
    probe.wait(lambda: probe.msgs["mock_driver/ground_truth"] and _stamp(probe.msgs["mock_driver/ground_truth"][-1]) >= end,
               "the ground truth up to the replay's end")
    with probe.lock:
        msgs = {t: list(v) for t, v in probe.msgs.items()}
    truth = {_stamp(m): m for m in msgs["mock_driver/ground_truth"]}
    got = np.array([truth[t].phi_g for t in ref.stamp_ns])
    np.testing.assert_array_equal(got, np.asarray(ref.phi_g))  # bit for bit, tick by tick
    # every cycle's messages, one per period, with the stamps of that cycle
    stamps = {t: [_stamp(m) for m in msgs[t]] for t in ("joint_states", "imu/data_raw", "rolling_state", "effort_command",
                                                         "controller/status", "/clock")}
    period = int(round(NANO / float(trial["mock_driver"]["publish_rate_hz"])))
    for topic, values in stamps.items():
        assert len(values) > 100, topic
        if trial["suite"] == "separate":  # the lockstep mock re-sends a sample whose answer is late
            values = sorted(set(values))
        assert set(np.diff(values)) == {period}, topic  # none lost, none repeated
    common = set(stamps["joint_states"]) & set(stamps["effort_command"]) & set(stamps["rolling_state"])
    assert len(common) > 100
    # the command of a cycle is what the status says was sent, and what the robot applied
    status = {_stamp(m): m for m in msgs["controller/status"]}
    both = [cmd for cmd in msgs["effort_command"] if _stamp(cmd) in status]  # (two topics: either may lag)
    assert len(both) > 100
    for cmd in both:
        assert list(cmd.effort) == list(status[_stamp(cmd)].torque_saturated)
        assert all(math.isfinite(v) for v in cmd.effort)
    if trial["suite"] == "separate":
        return  # the loop's own status: the robot process only
    loop = [st for arr in msgs["/diagnostics"] for st in arr.status if st.name == "robot: loop"]
    assert loop and {kv.key for kv in loop[-1].values} >= {"overruns", "cycles", "latency_p99_s", "telemetry_dropped"}


def test_parameters_are_checked_and_reach_the_loop_and_the_lifecycle_stops_the_commands(
        robot: tuple[Probe, dict[str, Any]]) -> None:
    probe, _ = robot
    refused = probe.set_double("controller", "kappa", math.nan)
    assert not refused.successful and "kappa" in refused.reason
    assert not probe.set_double("estimator", "phi0", math.inf).successful
    assert probe.transition("mock_driver", Transition.TRANSITION_ACTIVATE)
    probe.wait(lambda: len(probe.msgs["controller/status"]) > 10, "the controller's status")
    assert all(m.kappa == 0.8 for m in probe.msgs["controller/status"])  # the refused set changed nothing
    assert probe.set_double("controller", "kappa", 0.5).successful
    probe.wait(lambda: probe.msgs["controller/status"][-1].kappa == 0.5, "kappa 0.5 at a cycle boundary")
    # the estimator re-initialised (a new phi0): its estimate is invalid while it estimates the bias,
    # the controller faults on it and commands zero torque, as in the separate suite
    assert probe.set_double("estimator", "phi0", 0.35).successful
    probe.wait(lambda: probe.msgs["controller/status"][-1].fault_code == ControllerStatus.FAULT_INPUT_INVALID,
               "the controller's fault on the invalid estimate")
    with probe.lock:
        faulted = {_stamp(m) for m in probe.msgs["controller/status"] if m.fault_code == ControllerStatus.FAULT_INPUT_INVALID}
        zero = [list(m.effort) for m in probe.msgs["effort_command"] if _stamp(m) in faulted]
        invalid = [m for m in probe.msgs["rolling_state"] if _stamp(m) in faulted]
    assert zero and all(e == [0.0, 0.0] for e in zero)
    assert invalid and not any(m.valid for m in invalid)
    assert probe.transition("controller", Transition.TRANSITION_DEACTIVATE)
    # simulated time goes on as the lockstep suite's does without answers (a period per lockstep_timeout,
    # 0.1 s of wall time). The probe's subscriptions may lag the robot by some periods, and messages of
    # two topics have no order between them, so the check does not count from the probe's view at the
    # deactivation: it waits until /clock is three periods past the newest command it has, and then
    # asserts that four more periods (0.4 s of wall time) bring no command at all.
    def _clock_past_commands(periods: int) -> bool:
        clocks = [_stamp(m) for m in probe.msgs["/clock"][-periods - 1:]]
        newest = max(_stamp(m) for m in probe.msgs["effort_command"])
        return len(clocks) == periods + 1 and clocks[0] > newest
    probe.wait(lambda: _clock_past_commands(3), "the clock three periods past the last command")
    with probe.lock:
        n_cmd = len(probe.msgs["effort_command"])
        newest_cmd = max(_stamp(m) for m in probe.msgs["effort_command"])
        n_clock = len(probe.msgs["/clock"])
    probe.wait(lambda: len(probe.msgs["/clock"]) >= n_clock + 4, "four periods more")
    with probe.lock:
        assert len(probe.msgs["effort_command"]) == n_cmd  # inactive: no command published
        assert _stamp(probe.msgs["/clock"][-1]) > newest_cmd
    assert probe.transition("controller", Transition.TRANSITION_ACTIVATE)
    probe.wait(lambda: len(probe.msgs["effort_command"]) > n_cmd, "commands again after activation")


def _trial(out: Path, suite: str) -> dict[str, Any]:
    import json
    import os
    import sys

    domain = 1 + (os.getpid() + (7 if suite == "composed" else 13)) % 100
    cmd = [sys.executable, "-m", "fivebar_ros.cli.trial", "--clock", "sim", "--kappa", "0.8", "--suite", suite,
           "--out", str(out), "--no-plots", "--quiet", "--domain-id", str(domain)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"fivebar-trial failed:\n{res.stdout}\n{res.stderr}"
    return dict(json.loads((out / "summary.json").read_text()))


def test_a_composed_trial_is_a_separate_trial(tmp_path: Path) -> None:
    """fivebar-trial --suite composed against --suite separate, the same settings: the same topics in
    the bag, the same ground truth at every tick both recorded, both their replay exactly."""
    from fivebar_ros.trial.bag import read_bag
    from fivebar_ros.topics import GROUND_TRUTH

    runs = {suite: _trial(tmp_path / suite, suite) for suite in ("separate", "composed")}
    for suite, s in runs.items():
        assert s["reproduced"], (suite, s["reproduced_reason"])
        assert s["replay"]["exact"], (suite, s["replay"])
        assert s["passed_90"] and s["landing_time"] is not None
    assert runs["composed"]["processes"] == {"robot": 0}
    assert runs["composed"]["landing_time"] == runs["separate"]["landing_time"]
    bags = {suite: read_bag(tmp_path / suite / "bag") for suite in runs}
    assert set(bags["composed"].topics) == set(bags["separate"].topics)
    a, b = bags["separate"][GROUND_TRUTH], bags["composed"][GROUND_TRUTH]
    sa, sb = np.round(a.stamp * NANO).astype(np.int64), np.round(b.stamp * NANO).astype(np.int64)
    common, ia, ib = np.intersect1d(sa, sb, return_indices=True)
    assert len(common) > 500
    np.testing.assert_array_equal(a["phi_g"][ia], b["phi_g"][ib])
