"""Integration tests across processes: the node suite as ``ros2 run`` starts it (issue 6).

Every node runs as its installed executable (``install/fivebar_ros/lib/fivebar_ros/<name>``) in its own
process with ``--ros-args --params-file config/params.yaml`` (plus ``-p`` overrides where a test
needs one), DDS on localhost with this test run's ROS_DOMAIN_ID (conftest.py). The test side is
:class:`fivebar_ros.cli.trial.Recorder` (its own rclpy context): it records every topic and calls the
parameter, lifecycle and release services, as ``ros2 param``/``ros2 lifecycle``/``ros2 service``
would.

- the mock driver alone: its interface (names, wrapping, quantisation, Imu covariances, stamps,
  ground truth, freeze), parameters through the parameter services (live one applied, rejected ones
  changing nothing), commands (applied, clamped, NaN and unknown names rejected and counted), the
  command watchdog, lifecycle deactivate, SIGINT;
- Fig. 6 through topics with ``fivebar-trial``: kappa 1.0 does not reach phi_G = 90 deg (falls back),
  0.8 passes it, switches and lands; phi_G (ground truth) follows the offline simulator run of the
  same settings within PHI_G_TOL_DEG (max) / PHI_G_RMS_TOL_DEG (rms) over the rolling step, and the
  switch and landing within EVENT_TOL_S; every process exits 0 on SIGINT;
- the bag fivebar-trial wrote, decoded by rosbags alone in a subprocess whose PYTHONPATH is only the
  venv's site-packages (fivebar_ros not importable there): every message of every topic, custom
  types included;
- mid-trial: controller kappa set through its parameter service takes effect at the next cycles, a
  rejected set (NaN kappa, unknown strategy) changes nothing; the mock's torque_limit set live clamps
  the applied torques; killing the controller (SIGKILL) makes the mock driver zero the torques after
  command_timeout;
- killing the estimator makes the controller command zero torque within input_timeout + 2 periods;
  the survivors exit 0 on SIGINT.

Tolerances: the suite's loop adds the estimator's and DDS's delay (a few ms) and the start from a
frozen pose; measured differences to the offline run are ~0.2-0.6 deg max. Timing bounds get
TIMING_SLACK_S on top of the specified ones for scheduling on this 2-core machine.
"""

from __future__ import annotations

import json
import math
import itertools
import os
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from fivebar_ros.bag import read_bag  # noqa: E402
from fivebar_ros.cli.trial import NodeProcess, Recorder, Trial, load_params, suite_env, wait_until  # noqa: E402
from fivebar_ros.topics import (  # noqa: E402
    CONTROLLER_STATUS,
    DIAGNOSTICS,
    EFFORT_COMMAND,
    GROUND_TRUTH,
    IMU,
    JOINT_STATES,
    ROLLING_STATE,
    SUITE_TOPICS,
)

PHI_G_TOL_DEG = 3.0
PHI_G_RMS_TOL_DEG = 1.0
EVENT_TOL_S = 0.1  # kappa 1.0's fall-back time is sensitive: phi_dot dwells near 0 at the top
ESTIMATE_TOL_DEG = 1.0  # the estimator's own tests hold it to 0.5 deg on recorded-like inputs
TIMING_SLACK_S = 0.005
ACTUATED = ("left_motor_joint", "right_motor_joint")
ENCODERS = ("left_base_joint", "left_motor_joint", "right_base_joint", "right_motor_joint")

@pytest.fixture(scope="module")
def params_file(repo_root: Path) -> Path:
    return repo_root / "config" / "params.yaml"


@pytest.fixture(scope="module")
def file_params(params_file: Path) -> dict:
    return load_params(params_file)


# Each test here runs the whole suite as separate processes on this 2-core machine, where a
# scheduler or DDS stall of a few tens of ms can perturb a trial (the figures are real-time). A
# failing test is run once more (pytest-rerunfailures; the rerun is reported in the summary), so
# that one stall does not fail CI; a second failure fails it.
pytestmark = pytest.mark.flaky(reruns=1)

_DOMAINS = itertools.count(1)


def _domain() -> int:
    """A DDS domain id per trial (1..100), so that no trial can ever see another's nodes."""
    return 1 + (int(os.environ["ROS_DOMAIN_ID"]) + next(_DOMAINS)) % 100


def _diag_values(bag_or_msgs, name_suffix: str = ": plant") -> list[dict[str, str]]:
    msgs = bag_or_msgs[DIAGNOSTICS].messages if hasattr(bag_or_msgs, "topics") else bag_or_msgs
    return [{kv.key: kv.value for kv in st.values} for m in msgs for st in m.status if st.name.endswith(name_suffix)]


def _actuated_effort(js) -> np.ndarray:
    names = list(js["name"][0])
    idx = [names.index(n) for n in ACTUATED]
    return np.asarray(js["effort"])[:, idx]


# -- the mock driver alone ------------------------------------------------------------------------
def test_mock_driver_interface_parameters_commands_watchdog(tmp_path: Path, params_file: Path,
                                                            file_params: dict) -> None:
    from sensor_msgs.msg import JointState

    mock_cfg = file_params["mock_driver"]
    domain = _domain()
    proc = NodeProcess("mock_driver", "mock_driver", params_file, {"start_delay": 60.0}, suite_env(domain),
                       tmp_path / "logs")
    rec = Recorder({t: SUITE_TOPICS[t] for t in (JOINT_STATES, IMU, GROUND_TRUTH, DIAGNOSTICS)}, domain)
    try:
        wait_until(lambda: rec.has_service("/mock_driver/change_state"), 30.0, "the mock driver", [proc])
        assert rec.lifecycle_state("mock_driver") == "unconfigured"  # autostart false in the params file
        assert rec.lifecycle("mock_driver", "configure") and rec.lifecycle("mock_driver", "activate")
        wait_until(lambda: rec.subscribed([JOINT_STATES, IMU, GROUND_TRUTH]) and rec.counts[JOINT_STATES] > 50,
                   10.0, "joint_states", [proc])
        # parameters through the parameter services: a live one is applied, rejected ones change nothing
        t_set = time.time()
        assert rec.set_parameters("mock_driver", {"gyro_bias": 0.02}) == [(True, "")]
        for bad in ({"slope": 2.0}, {"publish_rate_hz": 1500.0}, {"initial_theta": [1.0, 2.0, 3.0, 4.0]},
                    {"contact_case": "Z"}, {"torque_limit": [6.0, float("nan")]}, {"encoder_counts": -1}):
            ok, reason = rec.set_parameters("mock_driver", bad)[0]
            assert not ok and reason, bad
        now = rec.get_parameters("mock_driver", ["slope", "publish_rate_hz", "initial_theta", "contact_case",
                                                 "torque_limit", "gyro_bias"])
        assert now["slope"] == mock_cfg["slope"] and now["publish_rate_hz"] == mock_cfg["publish_rate_hz"]
        assert np.allclose(now["initial_theta"], mock_cfg["initial_theta"]) and now["contact_case"] == "A"
        assert now["torque_limit"] == [6.0, 6.0] and now["gyro_bias"] == 0.02
        t_bias = time.time()
        time.sleep(0.3)

        # commands from a publisher of our own (the controller's interface)
        pub = rec.node.create_publisher(JointState, "effort_command", 1)

        def send(names, effort, seconds):
            end = time.monotonic() + seconds
            last = 0
            while time.monotonic() < end:
                m = JointState()
                m.header.stamp = rec.node.get_clock().now().to_msg()
                m.name, m.effort = list(names), [float(e) for e in effort]
                pub.publish(m)
                last = rec.node.get_clock().now().nanoseconds
                time.sleep(0.002)
            return last * 1e-9

        t_cmd0 = time.time()
        send(ACTUATED, (1.0, -2.0), 0.3)
        t_clamp0 = time.time()
        send(ACTUATED, (10.0, -10.0), 0.3)
        t_nan0 = time.time()
        send(ACTUATED, (float("nan"), 1.0), 0.2)  # rejected: the watchdog zeroes
        send(("left_motor_joint", "elbow_joint"), (1.0, 1.0), 0.2)
        t_valid0 = time.time()
        t_last = send(ACTUATED, (3.0, 3.0), 0.3)
        time.sleep(0.3)  # no commands: watchdog
        assert rec.lifecycle("mock_driver", "deactivate")
        n_deact = rec.counts[JOINT_STATES]
        time.sleep(0.3)
        assert rec.counts[JOINT_STATES] - n_deact <= 2, "joint_states still published after deactivate"
        proc.signal(signal.SIGINT)
        assert proc.wait(10.0) == 0, proc.tail()
        records = rec.stop_recording()
    finally:
        proc.stop(3.0)
        rec.close()
    from fivebar_ros.bag import write_bag

    bag = read_bag(write_bag(tmp_path / "bag", {t: SUITE_TOPICS[t] for t in rec.subs}, records))
    js, imu, gt = bag[JOINT_STATES], bag[IMU], bag[GROUND_TRUTH]
    # interface
    assert all(tuple(n) == ENCODERS for n in js["name"])
    pos = js["position"]
    assert np.all(pos > -math.pi) and np.all(pos <= math.pi)
    counts = pos * 4096 / (2 * math.pi)
    assert np.allclose(counts, np.round(counts), atol=1e-6), "positions not quantised to 4096 counts"
    assert np.all(np.diff(js.stamp) > 0) and np.all(np.diff(imu.stamp) > 0)
    assert set(imu["header.frame_id"]) == {"base_link"}
    assert np.all(imu["orientation_covariance"][:, 0] == -1.0)
    assert np.all(imu["linear_acceleration_covariance"][:, 0] == -1.0)
    # frozen at the Sec. 4.1 pose with zero rates; the gyro reads bias + noise
    assert np.all(gt["valid"]) and set(gt["contact_case"]) == {"A"}
    assert np.allclose(gt["phi"], math.radians(20.0)) and np.allclose(gt["theta"][0], mock_cfg["initial_theta"])
    assert np.all(gt["phi_dot"] == 0.0) and np.all(js["velocity"] == 0.0)
    before = imu["angular_velocity.z"][imu.stamp < t_set]
    after = imu["angular_velocity.z"][(imu.stamp > t_bias + 0.05) & (imu.stamp < t_cmd0)]
    # the mean of n samples of white noise (per-sample sigma = density * sqrt(rate)) within 4.5 sigma/sqrt(n)
    sigma = mock_cfg["gyro_noise_density"] * math.sqrt(mock_cfg["publish_rate_hz"])
    for samples, bias in ((before, mock_cfg["gyro_bias"]), (after, 0.02)):
        assert samples.size >= 20
        assert abs(np.mean(samples) - bias) < 4.5 * sigma / math.sqrt(samples.size), (np.mean(samples), samples.size)
    # commands applied (measured effort), clamped to torque_limit, 0 on the passive joints
    eff, t = _actuated_effort(js), js.stamp
    names = list(js["name"][0])
    assert np.all(js["effort"][:, [names.index("left_base_joint"), names.index("right_base_joint")]] == 0.0)
    window = (t > t_cmd0 + 0.05) & (t < t_clamp0)
    assert np.allclose(eff[window], (1.0, -2.0))
    window = (t > t_clamp0 + 0.05) & (t < t_nan0)
    assert np.allclose(eff[window], (6.0, -6.0))
    # NaN and unknown names rejected: never applied; the watchdog zeroed the torque meanwhile
    window = (t > t_nan0 + 0.05) & (t < t_valid0)
    assert np.all(eff[window] == 0.0)
    diag = _diag_values(bag)[-1]
    assert int(diag["rejected_nan"]) > 10 and int(diag["rejected_unknown_name"]) > 10
    assert int(diag["commands_clamped"]) > 10 and int(diag["watchdog_trips"]) >= 2
    # watchdog after the last command: zero after command_timeout (+ one physics tick + one publish period)
    timeout = mock_cfg["command_timeout"]
    last_nonzero = t[(t > t_valid0) & np.all(eff == 3.0, axis=1)]
    first_zero = t[(t > t_last) & np.all(eff == 0.0, axis=1)][0]
    assert last_nonzero.size and first_zero - t_last >= timeout - 0.002
    assert first_zero - t_last <= timeout + 0.001 + 2.0 / mock_cfg["publish_rate_hz"] + TIMING_SLACK_S


# -- Fig. 6 with fivebar-trial --------------------------------------------------------------------
@pytest.fixture(scope="module")
def fig6_trials(tmp_path_factory: pytest.TempPathFactory) -> dict[float, Path]:
    """fivebar-trial for kappa 1.0 and 0.8 (subprocesses, each on a domain of its own)."""
    out = {}
    for kappa in (1.0, 0.8):
        d = tmp_path_factory.mktemp(f"trial_kappa_{kappa:g}")
        cmd = [sys.executable, "-m", "fivebar_ros.cli.trial", "--kappa", str(kappa), "--out", str(d), "--no-plots",
               "--quiet", "--domain-id", str(_domain())]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, f"fivebar-trial failed:\n{res.stdout}\n{res.stderr}"
        out[kappa] = d
    return out


def _summary(d: Path) -> dict:
    return json.loads((d / "summary.json").read_text())


def test_fig6_kappa_1_does_not_reach_90_deg(fig6_trials: dict[float, Path]) -> None:
    s = _summary(fig6_trials[1.0])
    assert s["phi_g_source"] == "ground truth" and s["settings"]["kappa"] == 1.0
    assert not s["passed_90"] and s["max_phi_g_deg"] < 90.0
    assert s["switch_time"] is None and s["fell_back_time"] is not None
    # (after the fall-back the controller keeps pushing in COG mode: a later tip-over is not rolling)
    assert s["landing_time"] is None or s["landing_time"] > s["fell_back_time"]
    o = s["offline"]
    assert not o["offline_passed_90"] and o["offline_end"] == "fell_back"
    assert o["max_abs_deg"] < PHI_G_TOL_DEG and o["rms_deg"] < PHI_G_RMS_TOL_DEG, o
    assert abs(s["fell_back_time"] - o["offline_end_time"]) < EVENT_TOL_S
    assert s["processes"] == {"mock_driver": 0, "estimator": 0, "controller": 0}


def test_fig6_kappa_0_8_passes_90_deg_and_lands(fig6_trials: dict[float, Path]) -> None:
    s = _summary(fig6_trials[0.8])
    assert s["passed_90"] and s["max_phi_g_deg"] > 110.0
    o = s["offline"]
    assert o["offline_passed_90"] and o["offline_end"] == "landed"
    assert o["max_abs_deg"] < PHI_G_TOL_DEG and o["rms_deg"] < PHI_G_RMS_TOL_DEG, o
    assert abs(s["switch_time"] - o["offline_switch_time"]) < EVENT_TOL_S
    assert s["landing_time"] is not None and abs(s["landing_time"] - o["offline_end_time"]) < EVENT_TOL_S
    assert s["min_cond_margin"] > 0 and s["peak_torque"] <= 6.0 + 1e-9
    assert s["estimate_phi_g_error_deg"]["max_abs"] < ESTIMATE_TOL_DEG
    assert s["fault_steps"] < 25, (s["faults"], os.getloadavg())  # < 50 ms of FAULT cycles
    assert s["processes"] == {"mock_driver": 0, "estimator": 0, "controller": 0}


CLEAN_READER = r"""
import json, sys
from pathlib import Path
try:
    import fivebar_ros  # noqa: F401
except ImportError:
    pass
else:
    raise SystemExit("fivebar_ros is importable: not a clean environment")
from rosbags.highlevel import AnyReader
counts, types, checks = {}, {}, {}
with AnyReader([Path(sys.argv[1])]) as reader:
    expected = {c.topic: c.msgcount for c in reader.connections}
    for conn, t_ns, raw in reader.messages():
        msg = reader.deserialize(raw, conn.msgtype)
        counts[conn.topic] = counts.get(conn.topic, 0) + 1
        types[conn.topic] = conn.msgtype
        if conn.msgtype == "fivebar_ros/msg/RollingState":
            assert len(msg.theta) == 4 and isinstance(msg.phi_g, float) and isinstance(msg.contact_case, str)
            if msg.valid:
                checks.setdefault(conn.topic, []).append(msg.phi_g)
        elif conn.msgtype == "fivebar_ros/msg/ControllerStatus":
            assert isinstance(msg.mode_name, str) and len(msg.torque_saturated) == 2
            checks.setdefault(conn.topic, []).append(msg.mode_name)
print(json.dumps({"counts": counts, "expected": expected, "types": types,
                  "max_phi_g": {k: max(v) for k, v in checks.items() if k.endswith(("ground_truth", "rolling_state"))},
                  "modes": sorted({m for k, v in checks.items() if k.endswith("status") for m in v})}))
"""


def test_trial_bag_decodes_with_rosbags_alone(fig6_trials: dict[float, Path], tmp_path: Path) -> None:
    bag = fig6_trials[0.8] / "bag"
    site = sysconfig.get_paths()["purelib"]
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "PYTHONPATH": site, "HOME": str(tmp_path)}
    res = subprocess.run([sys.executable, "-c", CLEAN_READER, str(bag)], capture_output=True, text=True,
                         cwd=tmp_path, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["counts"] == out["expected"]
    assert set(out["counts"]) >= set(SUITE_TOPICS) - {"/parameter_events"}
    assert out["types"][ROLLING_STATE] == "fivebar_ros/msg/RollingState"
    assert out["types"][CONTROLLER_STATUS] == "fivebar_ros/msg/ControllerStatus"
    assert out["max_phi_g"][GROUND_TRUTH] > math.pi / 2 and out["max_phi_g"][ROLLING_STATE] > math.pi / 2
    assert {"cog", "shape"} <= set(out["modes"])


# -- mid-trial: parameters, killing the controller ------------------------------------------------
def _trial(tmp_path: Path, overrides: dict) -> Trial:
    tr = Trial(tmp_path, overrides=overrides, domain_id=_domain(), quiet=True, nice=False)
    try:
        tr.start()
        tr.bring_up(60.0)
        tr.go()
    except BaseException:
        # a trial that did not come up must not leave its processes running into the next test
        tr.stop()
        tr.close()
        raise
    return tr


def test_parameters_mid_trial_and_controller_killed(tmp_path: Path, file_params: dict) -> None:
    # kappa 1.0: COG mode all along (no landing, the torques stay well away from zero)
    tr = _trial(tmp_path, {"controller": {"kappa": 1.0}})
    rec = tr.recorder
    try:
        time.sleep(0.1)
        t_before = time.time()
        assert rec.set_parameters("controller", {"kappa": 0.95}) == [(True, "")]
        t_kappa = time.time()
        wait_until(lambda: rec.latest_msg(CONTROLLER_STATUS).kappa == 0.95, 1.0, "kappa 0.95 in ~/status")
        for bad in ({"kappa": float("nan")}, {"strategy": "bogus"}, {"kd": -1.0}, {"rate_hz": 0.0}):
            ok, reason = rec.set_parameters("controller", bad)[0]
            assert not ok and reason, bad
        time.sleep(0.05)
        got = rec.get_parameters("controller", ["kappa", "strategy", "kd", "rate_hz"])
        assert got == {"kappa": 0.95, "strategy": "switching", "kd": file_params["controller"]["kd"],
                       "rate_hz": file_params["controller"]["rate_hz"]}
        assert rec.set_parameters("mock_driver", {"torque_limit": [2.0, 2.0]}) == [(True, "")]
        t_limit = time.time()
        assert not rec.set_parameters("mock_driver", {"torque_limit": [-1.0, 2.0]})[0][0]
        time.sleep(0.1)
        # back to the full limit before the shape, held with 2 N m only, collapses onto link 2 (a
        # landing: the controller would then rightly hold zero torque, and there is nothing to hold)
        t_restore = time.time()
        assert rec.set_parameters("mock_driver", {"torque_limit": [6.0, 6.0]}) == [(True, "")]
        time.sleep(0.05)
        t_kill = time.time()
        tr.procs["controller"].signal(signal.SIGKILL)
        time.sleep(0.5)
    finally:
        tr.stop()
        bag = read_bag(tr.write())
        tr.close()
    st, js, cmd = bag[CONTROLLER_STATUS], bag[JOINT_STATES], bag[EFFORT_COMMAND]
    period = 1.0 / file_params["controller"]["rate_hz"]
    kappa = st["kappa"]
    assert np.all(kappa[st.stamp < t_before] == 1.0)
    assert np.all(kappa[st.stamp > t_kappa + 2 * period] == 0.95)  # the rejected sets changed nothing
    eff, t = _actuated_effort(js), js.stamp
    assert np.max(np.abs(eff[(t > t_limit - 0.1) & (t < t_limit - 0.01)])) > 2.0
    assert np.max(np.abs(eff[(t > t_limit + 0.01) & (t < t_restore)])) <= 2.0 + 1e-12  # the rejected set changed nothing
    # the controller is gone: the mock driver zeroes the torques after command_timeout
    timeout = file_params["mock_driver"]["command_timeout"]
    k_last = np.flatnonzero(cmd.stamp < t_kill + 0.01)[-1]
    t_last_cmd = cmd.stamp[k_last]
    held = np.clip(np.asarray(cmd["effort"])[k_last], -6.0, 6.0)
    assert np.any(held != 0.0), "the controller was commanding zero torque when it was killed"
    # the last command is held until command_timeout, then zero torque
    window = (t > t_last_cmd + 0.003) & (t < t_last_cmd + timeout - 0.002)
    assert window.any() and np.allclose(eff[window], held)
    deadline = t_last_cmd + timeout + 0.001 + 2 * 0.002 + TIMING_SLACK_S
    assert np.all(eff[t > deadline] == 0.0)
    zeros = t[(t > t_last_cmd) & np.all(eff == 0.0, axis=1)]
    assert zeros.size, (f"no zero-torque joint_states after the last command at {t_last_cmd:.3f}; "
                        f"joint_states recorded until {t[-1]:.3f}, kill at {t_kill:.3f}")
    first_zero = zeros[0]
    assert timeout - 0.002 <= first_zero - t_last_cmd
    assert tr.exit_codes["mock_driver"] == 0 and tr.exit_codes["estimator"] == 0


def test_estimator_killed_controller_zero_torque_and_clean_sigint(tmp_path: Path, file_params: dict) -> None:
    tr = _trial(tmp_path, {"controller": {"kappa": 1.0}})
    try:
        time.sleep(0.3)  # rolling in COG mode: nonzero torques
        t_kill = time.time()
        # SIGTERM, not SIGKILL: with Fast DDS's shared-memory transport a writer towards a reader
        # whose process was SIGKILLed blocks for ~1 s (the SHM port health check; measured: every
        # topic of the suite stalled 1.005 s), which would hide the controller's own reaction
        tr.procs["estimator"].signal(signal.SIGTERM)
        time.sleep(0.3)
        t_stop = time.time()
    finally:
        codes = tr.stop()
        bag = read_bag(tr.write())
        tr.close()
    rs, cmd, st = bag[ROLLING_STATE], bag[EFFORT_COMMAND], bag[CONTROLLER_STATUS]
    ctrl = file_params["controller"]
    bound = ctrl["input_timeout"] + 2.0 / ctrl["rate_hz"]
    s_last = rs.stamp[rs.stamp < t_kill + 0.01][-1]
    eff = np.asarray(cmd["effort"])
    before = eff[(cmd.stamp > s_last - 0.05) & (cmd.stamp < s_last)]
    assert np.all(np.abs(before).max(axis=1) > 0.5)
    zero = cmd.stamp[(cmd.stamp > s_last) & np.all(eff == 0.0, axis=1)]
    assert zero.size and zero[0] - s_last <= bound + TIMING_SLACK_S, (zero[0] - s_last, bound)
    assert np.all(eff[cmd.stamp > zero[0]] == 0.0)
    during = (st.stamp > zero[0]) & (st.stamp < t_stop)  # (stop() deactivates the controller: idle)
    assert set(st["mode_name"][during]) == {"fault"} and all("old" in f for f in st["fault_text"][during])
    # the suite minus the estimator shuts down cleanly on SIGINT
    assert codes["mock_driver"] == 0 and codes["controller"] == 0 and codes["estimator"] == 0
