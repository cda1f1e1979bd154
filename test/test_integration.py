"""Integration tests across processes: the node suite as ``ros2 run`` starts it.

Every node runs as its installed executable (``install/fivebar_ros/lib/fivebar_ros/<name>``) in its own
process with ``--ros-args --params-file config/params.yaml`` (plus ``-p`` overrides where a test
needs one), DDS on localhost with this test run's ROS_DOMAIN_ID (conftest.py). The test side is
:class:`fivebar_ros.cli.trial.Recorder` (its own rclpy context): it records every topic and calls the
parameter, lifecycle and release services, as ``ros2 param``/``ros2 lifecycle``/``ros2 service``
would.

Every test runs on **simulated time in lockstep** (``fivebar-trial --clock sim``; the protocol is in
docs/architecture.md): the mock driver publishes ``/clock`` and advances one sensor period only when
the command for its newest sample has arrived (or after ``lockstep_timeout`` of wall time, with what
its watchdog allows). So every assertion is exact in simulated time and holds on a loaded machine:
a stall slows a test down, it does not change what it sees. Real-time reaction times are measured
by ``python -m fivebar_ros.bench.reaction_bench``, not asserted.

- the mock driver alone, with this test as the controller (it answers each sample): its interface
  (names, wrapping, quantisation, Imu covariances, stamps, ground truth, freeze), parameters through
  the parameter services (live one applied, rejected ones changing nothing), commands (applied,
  clamped, NaN and unknown names rejected and counted) against an independent model of the
  watchdog rule, the watchdog zeroing exactly at command_timeout plus one period, lifecycle
  deactivate, SIGINT;
- Fig. 6 through topics with ``fivebar-trial --clock sim``: kappa 1.0 does not reach phi_G = 90 deg
  (falls back), 0.8 passes it, switches and lands; both REPRODUCED (phi_G within 0.3 deg of the
  offline run of the same settings up to the end, the same end event, the switch within one control
  period); a second kappa 0.8 trial with the same seed gives the same ground truth sample by sample;
- the bag fivebar-trial wrote, decoded by rosbags alone in a subprocess whose PYTHONPATH is only the
  venv's site-packages (fivebar_ros not importable there): every message of every topic, custom
  types included;
- mid-trial: controller kappa set through its parameter service takes effect at the next cycles, a
  rejected set (NaN kappa, unknown strategy) changes nothing; the mock's torque_limit set live clamps
  the applied torques; killing the controller (SIGKILL) makes the mock driver hold the last command
  for exactly command_timeout, then apply zero;
- killing the estimator makes the controller command zero torque within input_timeout + 2 periods of
  simulated time; the survivors exit 0 on SIGINT.

The mid-trial parameter test runs against both suites (``suite``: the separate processes, or the
robot executable's one loop, the same node names and services). Separate only: the mock driver's
interface test (this test answers each sample on ``effort_command``; the robot process' driver takes
the law's torques by a call), the controller's and the estimator's kill (in the robot process neither
can die without the driver), and the Fig. 6 / plan / bag trials (test_robot_node.py's composed trial
against a separate one covers the composed suite's trajectory and bag).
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

from fivebar_ros.trial.bag import read_bag  # noqa: E402
from fivebar_ros.trial.report import REPLAY_TOL_DEG  # noqa: E402
from fivebar_ros.trial.runner import NodeProcess, Recorder, Trial, load_params, suite_env, wait_until  # noqa: E402
from fivebar_ros.trial.settings import SUITES  # noqa: E402
from fivebar_ros.topics import (  # noqa: E402
    CONTROLLER_STATUS,
    DIAGNOSTICS,
    EFFORT_COMMAND,
    GROUND_TRUTH,
    IMU,
    JOINT_STATES,
    ROLLING_STATE,
    SUITE_TOPICS,
    suite_topics,
)

PHI_G_TOL_DEG = 0.3  # deg, the REPRODUCED criterion of fivebar_ros.trial.report
ESTIMATE_TOL_DEG = 0.5  # deg, as the estimator's own tests on recorded-like inputs
PERIOD = 1.0 / 500.0  # s, the control and sensor period of config/params.yaml (checked below)
#: s, event times (landing, fall-back) agree with the offline run within this: the plant checks
#: contacts every physics step, the offline simulator every control period
EVENT_TOL_S = 2 * PERIOD
#: s of wall time a silent lockstep tick waits in these tests (the default 0.5 s is for trials)
LOCKSTEP_TIMEOUT = 0.02
#: s: the lockstep timeout while this test answers every sample (the scripted commands): a stall of the
#: answering process shorter than this cannot change what the mock applies (with 0.02 s a 60 ms stall
#: under load let the watchdog zero three ticks that had answers in flight: seen once in CI's clone run)
SCRIPT_LOCKSTEP_TIMEOUT = 10.0
NS = 1_000_000_000
ACTUATED = ("left_motor_joint", "right_motor_joint")
ENCODERS = ("left_base_joint", "left_motor_joint", "right_base_joint", "right_motor_joint")

@pytest.fixture(scope="module")
def params_file(repo_root: Path) -> Path:
    return repo_root / "config" / "params.yaml"


@pytest.fixture(scope="module")
def file_params(params_file: Path) -> dict:
    return load_params(params_file)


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
def _script(t: float) -> tuple[tuple[str, ...], tuple[float, float]] | None:
    """The test's answer to the sample at t s of simulated time after the first one (None: silence)."""
    if t < 0.3:
        return ACTUATED, (1.0, -2.0)
    if t < 0.6:
        return ACTUATED, (10.0, -10.0)  # clamped to torque_limit
    if t < 0.8:
        return ACTUATED, (float("nan"), 1.0)  # rejected
    if t < 1.0:
        return ("left_motor_joint", "elbow_joint"), (1.0, 1.0)  # rejected
    if t < 1.3:
        return ACTUATED, (3.0, 3.0)
    return None  # the watchdog


def _expected_applied(answers: list[tuple[int, tuple[str, ...], tuple[float, float]]], ticks: np.ndarray,
                      limit: float, timeout: float) -> np.ndarray:
    """The watchdog rule, independently: at each tick the newest accepted command, clamped, while it is
    at most ``timeout`` old, else zero (ns stamps; an answer takes effect at its own tick)."""
    out = np.zeros((len(ticks), 2))
    by_stamp = {st: (names, eff) for st, names, eff in answers}
    last: tuple[int, np.ndarray] | None = None
    for i, t in enumerate(ticks):
        if t in by_stamp:
            names, eff = by_stamp[t]
            if names == ACTUATED and all(math.isfinite(e) for e in eff):
                last = (int(t), np.clip(np.asarray(eff), -limit, limit))
        if last is not None and (t - last[0]) <= timeout * NS + 1:
            out[i] = last[1]
    return out


def test_mock_driver_interface_parameters_commands_watchdog(tmp_path: Path, params_file: Path,
                                                            file_params: dict) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    mock_cfg = file_params["mock_driver"]
    assert mock_cfg["publish_rate_hz"] == 1.0 / PERIOD
    domain = _domain()
    proc = NodeProcess("mock_driver", "mock_driver", params_file,
                       {"start_delay": 60.0, "lockstep": True, "use_sim_time": True,
                        "lockstep_timeout": SCRIPT_LOCKSTEP_TIMEOUT, "diagnostics_period": 0.05}, suite_env(domain),
                       tmp_path / "logs")
    rec = Recorder({t: SUITE_TOPICS[t] for t in (JOINT_STATES, IMU, GROUND_TRUTH, DIAGNOSTICS)}, domain)
    answers: list[tuple[int, tuple[str, ...], tuple[float, float]]] = []
    first: list[int] = []
    silent: list[int] = []  # the stamp of the first sample the script leaves unanswered
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = rec.node.create_publisher(JointState, "effort_command", qos)

    def answer(msg: JointState) -> None:  # this test is the controller: one answer per sample
        st = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        first[:] = first or [st]
        if answers and st < answers[-1][0]:
            return
        if answers and st == answers[-1][0]:  # a re-sent sample: the same answer again
            got = answers[-1][1], answers[-1][2]
        else:
            got = _script((st - first[0]) / NS)
        if got is None:
            silent[:] = silent or [st]
            return
        m = JointState()
        m.header.stamp = msg.header.stamp
        m.name, m.effort = list(got[0]), [float(e) for e in got[1]]
        if not answers or answers[-1][0] != st:
            answers.append((st, got[0], got[1]))
        pub.publish(m)

    rec.node.create_subscription(JointState, JOINT_STATES, answer, qos)

    def sim_now() -> float:  # s of simulated time since the first sample
        m = rec.latest_msg(JOINT_STATES)
        return 0.0 if m is None or not first else (m.header.stamp.sec * NS + m.header.stamp.nanosec - first[0]) / NS

    try:
        wait_until(lambda: rec.has_service("/mock_driver/change_state"), 30.0, "the mock driver", [proc])
        assert rec.lifecycle_state("mock_driver") == "unconfigured"  # autostart false in the params file
        assert rec.lifecycle("mock_driver", "configure")
        wait_until(lambda: rec.subscribed([JOINT_STATES, IMU, GROUND_TRUTH]) and pub.get_subscription_count() > 0,
                   10.0, "the recorder's subscriptions", [proc])
        assert rec.lifecycle("mock_driver", "activate")
        wait_until(lambda: sim_now() > 0.1, 30.0, "0.1 s of simulated time", [proc])
        # parameters through the parameter services: a live one is applied, rejected ones change nothing
        t_set = sim_now()
        assert rec.set_parameters("mock_driver", {"gyro_bias": 0.02}) == [(True, "")]
        t_bias = sim_now()
        for bad in ({"slope": 2.0}, {"publish_rate_hz": 1500.0}, {"initial_theta": [1.0, 2.0, 3.0, 4.0]},
                    {"contact_case": "Z"}, {"torque_limit": [6.0, float("nan")]}, {"encoder_counts": -1},
                    {"lockstep_timeout": 0.0}):
            ok, reason = rec.set_parameters("mock_driver", bad)[0]
            assert not ok and reason, bad
        now = rec.get_parameters("mock_driver", ["slope", "publish_rate_hz", "initial_theta", "contact_case",
                                                 "torque_limit", "gyro_bias", "lockstep_timeout"])
        assert now["slope"] == mock_cfg["slope"] and now["publish_rate_hz"] == mock_cfg["publish_rate_hz"]
        assert np.allclose(now["initial_theta"], mock_cfg["initial_theta"]) and now["contact_case"] == "A"
        assert now["torque_limit"] == [6.0, 6.0] and now["gyro_bias"] == 0.02
        assert now["lockstep_timeout"] == SCRIPT_LOCKSTEP_TIMEOUT
        # the script runs to its silence (no answer can be late: each tick waits up to 10 s for it); in
        # the silence nothing is answered, so the ticks may advance after LOCKSTEP_TIMEOUT of wall time
        # each (the first silent tick still waits its 10 s) until 0.1 s of simulated time later
        wait_until(lambda: bool(silent), 300.0, "the scripted commands", [proc])
        assert rec.set_parameters("mock_driver", {"lockstep_timeout": LOCKSTEP_TIMEOUT}) == [(True, "")]
        wait_until(lambda: sim_now() > 1.4, 120.0, "the silence after the scripted commands", [proc])
        assert rec.lifecycle("mock_driver", "deactivate")
        time.sleep(0.2)
        n_deact = rec.counts[JOINT_STATES]
        time.sleep(0.3)
        assert rec.counts[JOINT_STATES] - n_deact == 0, "joint_states still published after deactivate"
        proc.signal(signal.SIGINT)
        assert proc.wait(10.0) == 0, proc.tail()
        records = rec.stop_recording()
    finally:
        proc.stop(3.0)
        rec.close()
    from fivebar_ros.trial.bag import write_bag

    bag = read_bag(write_bag(tmp_path / "bag", {t: SUITE_TOPICS[t] for t in rec.subs}, records))
    js, imu, gt = bag[JOINT_STATES], bag[IMU], bag[GROUND_TRUTH]
    # interface
    assert all(tuple(n) == ENCODERS for n in js["name"])
    pos = js["position"]
    assert np.all(pos > -math.pi) and np.all(pos <= math.pi)
    counts = pos * 4096 / (2 * math.pi)
    assert np.allclose(counts, np.round(counts), atol=1e-6), "positions not quantised to 4096 counts"
    assert set(imu["header.frame_id"]) == {"base_link"}
    assert np.all(imu["orientation_covariance"][:, 0] == -1.0)
    assert np.all(imu["linear_acceleration_covariance"][:, 0] == -1.0)
    # simulated time: one sample per tick, every tick one period after the last, from the first answer on
    ticks_ns = np.unique(np.round(js.stamp * NS).astype(np.int64))
    assert ticks_ns[0] == first[0]
    assert np.all(np.diff(ticks_ns) == round(PERIOD * NS))
    imu_ns = np.unique(np.round(imu.stamp * NS).astype(np.int64))
    hi = min(imu_ns[-1], ticks_ns[-1])  # (the recording stops with the newest tick's messages in flight)
    assert np.array_equal(imu_ns[imu_ns <= hi], ticks_ns[ticks_ns <= hi])
    # frozen at the Sec. 4.1 pose with zero rates; the gyro reads bias + noise
    assert np.all(gt["valid"]) and set(gt["contact_case"]) == {"A"}
    assert np.allclose(gt["phi"], math.radians(20.0)) and np.allclose(gt["theta"][0], mock_cfg["initial_theta"])
    assert np.all(gt["phi_dot"] == 0.0) and np.all(js["velocity"] == 0.0)
    t_imu = imu.stamp - first[0] / NS
    before = imu["angular_velocity.z"][t_imu < t_set]
    after = imu["angular_velocity.z"][(t_imu > t_bias + 2 * PERIOD) & (t_imu < 1.3)]
    # the mean of n samples of white noise (per-sample sigma = density * sqrt(rate)) within 4.5 sigma/sqrt(n)
    sigma = mock_cfg["gyro_noise_density"] * math.sqrt(mock_cfg["publish_rate_hz"])
    for samples, bias in ((before, mock_cfg["gyro_bias"]), (after, 0.02)):
        assert samples.size >= 20
        assert abs(np.mean(samples) - bias) < 4.5 * sigma / math.sqrt(samples.size), (np.mean(samples), samples.size)
    # commands: the measured effort of each sample is the torque applied over the tick before it, and
    # that is exactly the watchdog rule applied to this test's answers (clamped, rejected, timed out)
    names = list(js["name"][0])
    assert np.all(js["effort"][:, [names.index("left_base_joint"), names.index("right_base_joint")]] == 0.0)
    js_ns = np.round(js.stamp * NS).astype(np.int64)
    eff = _actuated_effort(js)
    uniq, idx = np.unique(js_ns, return_index=True)  # (a re-sent first sample appears twice)
    eff = eff[idx]
    expected = _expected_applied(answers, uniq[:-1], 6.0, mock_cfg["command_timeout"])
    assert np.array_equal(eff[1:], expected), np.flatnonzero(np.any(eff[1:] != expected, axis=1))[:10]
    n = {k: sum(1 for st, nm, e in answers if k(nm, e)) for k in (
        lambda nm, e: nm == ACTUATED and not all(math.isfinite(v) for v in e),
        lambda nm, e: nm != ACTUATED,
        lambda nm, e: nm == ACTUATED and any(abs(v) > 6.0 for v in e if math.isfinite(v)))}
    n_nan, n_unknown, n_clamped = n.values()
    diag = _diag_values(bag)[-1]
    assert int(diag["rejected_nonfinite"]) == n_nan > 10 and int(diag["rejected_unknown_name"]) == n_unknown > 10
    assert int(diag["clamped"]) == 2 * n_clamped > 10  # counted per actuator
    assert int(diag["watchdog_trips"]) >= 2 and int(diag["lockstep_timeouts"]) >= 10
    # the command path's own status: the command gate's, as the CAN driver reports it
    cmd_status = _diag_values(bag, ": commands")[-1]
    assert {k: cmd_status[k] for k in ("rejected_nonfinite", "rejected_unknown_name", "clamped")} == \
        {k: diag[k] for k in ("rejected_nonfinite", "rejected_unknown_name", "clamped")}
    assert cmd_status["command_timeout_s"] == str(mock_cfg["command_timeout"])
    # the watchdog after the last command: held for exactly command_timeout, zero from one period later
    t_last = answers[-1][0]
    applied_at = uniq[:-1]
    held = applied_at[np.all(expected == 3.0, axis=1)]
    zero_after = applied_at[(applied_at > t_last) & np.all(expected == 0.0, axis=1)]
    assert held[-1] - t_last == round(mock_cfg["command_timeout"] * NS)
    assert zero_after[0] - t_last == round((mock_cfg["command_timeout"] + PERIOD) * NS)


# -- Fig. 6 with fivebar-trial --------------------------------------------------------------------
#: the trials of the module: kappa 1.0, 0.8, and 0.8 again (the same seed: the same ground truth)
FIG6_RUNS = (("1.0", 1.0), ("0.8", 0.8), ("0.8 again", 0.8))


@pytest.fixture(scope="module")
def fig6_trials(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """fivebar-trial --clock sim for kappa 1.0 and 0.8 (twice), subprocesses, each on a domain of its own."""
    out = {}
    for name, kappa in FIG6_RUNS:
        d = tmp_path_factory.mktemp(f"trial_kappa_{kappa:g}")
        cmd = [sys.executable, "-m", "fivebar_ros.cli.trial", "--clock", "sim", "--kappa", str(kappa), "--out",
               str(d), "--no-plots", "--quiet", "--domain-id", str(_domain())]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, f"fivebar-trial failed:\n{res.stdout}\n{res.stderr}"
        out[name] = d
    return out


def _summary(d: Path) -> dict:
    return json.loads((d / "summary.json").read_text())


def test_fig6_kappa_1_does_not_reach_90_deg(fig6_trials: dict[str, Path]) -> None:
    s = _summary(fig6_trials["1.0"])
    assert s["phi_g_source"] == "ground truth" and s["settings"]["kappa"] == 1.0
    assert not s["passed_90"] and s["max_phi_g_deg"] < 90.0
    assert s["switch_time"] is None and s["fell_back_time"] is not None
    # (after the fall-back the controller keeps pushing in COG mode: a later tip-over is not rolling)
    assert s["landing_time"] is None or s["landing_time"] > s["fell_back_time"]
    o = s["offline"]
    assert not o["offline_passed_90"] and o["offline_end"] == "fell_back"
    assert o["max_abs_deg"] < PHI_G_TOL_DEG, o
    assert abs(s["fell_back_time"] - o["offline_end_time"]) <= EVENT_TOL_S
    assert s["reproduced"], s["reproduced_reason"]
    assert s["replay"]["exact"], s["replay"]  # the same components without ROS: tick by tick, with the noise
    assert s["fault_steps"] == 0, s["faults"]
    assert s["processes"] == {"mock_driver": 0, "estimator": 0, "controller": 0}


def test_fig6_kappa_0_8_passes_90_deg_and_lands(fig6_trials: dict[str, Path]) -> None:
    s = _summary(fig6_trials["0.8"])
    assert s["passed_90"] and s["max_phi_g_deg"] > 110.0
    o = s["offline"]
    assert o["offline_passed_90"] and o["offline_end"] == "landed"
    assert o["max_abs_deg"] < PHI_G_TOL_DEG, o
    assert abs(s["switch_time"] - o["offline_switch_time"]) <= PERIOD + 1e-6
    assert s["landing_time"] is not None and abs(s["landing_time"] - o["offline_end_time"]) <= EVENT_TOL_S
    assert s["reproduced"], s["reproduced_reason"]
    assert s["min_cond_margin"] > 0 and s["peak_torque"] <= 6.0 + 1e-9
    assert s["estimate_phi_g_error_deg"]["max_abs"] < ESTIMATE_TOL_DEG
    assert s["replay"]["exact"], s["replay"]
    assert s["fault_steps"] == 0, s["faults"]
    assert s["processes"] == {"mock_driver": 0, "estimator": 0, "controller": 0}


def test_same_seed_same_ground_truth(fig6_trials: dict[str, Path]) -> None:
    a, b = (read_bag(fig6_trials[k] / "bag")[GROUND_TRUTH] for k in ("0.8", "0.8 again"))
    # the samples both recordings hold: each records from its subscription's match to its stop, so
    # they overlap over a window; inside it every tick is in both (none lost, none different)
    sa, sb = np.round(a.stamp * NS).astype(np.int64), np.round(b.stamp * NS).astype(np.int64)
    common, ia, ib = np.intersect1d(sa, sb, return_indices=True)
    lo, hi = max(sa[0], sb[0]), min(sa[-1], sb[-1])
    assert len(common) > 1000
    assert np.array_equal(common, np.unique(sa[(sa >= lo) & (sa <= hi)]))
    assert np.array_equal(common, np.unique(sb[(sb >= lo) & (sb <= hi)]))
    for field in ("phi_g", "phi", "phi_g_dot"):
        assert np.max(np.abs(a[field][ia] - b[field][ib])) <= 1e-6, field
    assert np.array_equal(a["contact_case"][ia], b["contact_case"][ib])


def test_demo_exits_1_with_the_reason_when_a_trial_is_not_reproduced(tmp_path: Path, params_file: Path) -> None:
    """``make demo``'s self-check: a params file whose robot cannot do what the offline run assumes
    (the mock's actuators limited to 2 N m, the controller's model still 6 N m) is NOT REPRODUCED."""
    import yaml

    params = yaml.safe_load(params_file.read_text())
    params["mock_driver"]["ros__parameters"]["torque_limit"] = [2.0, 2.0]
    bad = tmp_path / "weak_motors.yaml"
    bad.write_text(yaml.safe_dump(params))
    cmd = [sys.executable, "-m", "fivebar_ros.cli.demo", "--no-figures", "--kappas", "0.8", "--params-file", str(bad),
           "--out", str(tmp_path / "out")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 1, res.stdout[-2000:] + res.stderr[-2000:]
    assert "kappa 0.8: NOT REPRODUCED" in res.stdout
    reason = res.stderr.strip().splitlines()[-1]
    assert reason.startswith("make demo: kappa 0.8 not reproduced: ") and "offline" in reason, reason
    s = _summary(tmp_path / "out" / "trial_kappa_0.8")
    assert s["reproduced"] is False and s["reproduced_reason"] in reason


def test_multi_step_through_the_suite_matches_the_offline_run(tmp_path: Path) -> None:
    """``fivebar-trial --steps 5`` (sim clock): the controller carries on after the landing, the plant
    lands through the impact map, and every step's phi_G matches ``fivebar-sim --steps`` (0.5 deg)."""
    cmd = [sys.executable, "-m", "fivebar_ros.cli.trial", "--clock", "sim", "--kappa", "0.8", "--steps", "5",
           "--duration", "3", "--out", str(tmp_path), "--no-plots", "--quiet", "--domain-id", str(_domain())]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"fivebar-trial failed:\n{res.stdout}\n{res.stderr}"
    s = _summary(tmp_path)
    st = s["steps"]
    assert st["matched"], st
    compared = [r for r in st["rows"] if not r.get("shorter_than_margin")]
    assert len(compared) >= 2 and all(r["max_abs_deg"] < 0.5 for r in compared), st["rows"]
    assert [r["case"] for r in st["rows"][:2]] == ["A", "B"] and st["rows"][0]["offline_end"] == "landed"
    assert s["replay"]["exact"] and s["replay"]["rows"][1]["case"] == "B", s["replay"]  # with the noise
    # the trial itself went on in case B after the landing (no HOLD): the controller's modes there
    status = read_bag(tmp_path / "bag")[CONTROLLER_STATUS]
    in_b = [m for m, c in zip(status["mode_name"], status["contact_case"], strict=True) if c == "B"]
    assert in_b and "hold" not in in_b[:20] and {"cog"} & set(in_b), set(in_b)


def test_stored_plans_through_the_suite_match_the_offline_run(tmp_path: Path) -> None:
    """``fivebar-trial --plan --steps 5`` (sim clock, 1 kHz): the controller loads config/plans.yaml (the
    plan made offline is what runs) and the per-step plans of the sequence carry the trial through the
    full turn, five landings, in the same cases as offline.

    Two offline references. (1) The replay (fivebar_ros.sim.lockstep: the mock's plant and sensors,
    the estimator and the supervisor called without ROS in the lockstep order): the trial is it, tick
    by tick, in every step, to REPLAY_TOL_DEG (observed: bit for bit). (2) The multi-step runner on the
    true state (fivebar-sim --plan --steps on the suite's grid, fivebar_ros.trial.report.offline_steps):
    within 0.5 deg in steps 1-3. Not in steps 4-5 (1.1 and 6.8 deg): the law there runs on the
    estimate, whose phi (integrated gyro) is 2e-4 deg off, and the sequence's slow crests (~0.3 rad/s)
    grow that by about 40-fold per step; step 3's lift comes one tick later, step 4's touchdown one
    earlier (docs/planner.md has the measurement). The sensors are noise-free here so that (2) can be checked through
    step 3 (the default noise moves steps 2-3 by 0.8-1.1 deg); the replay is exact with the noise
    too (the Fig. 6 and paper-law multi-step trials)."""
    from fivebar_ros.trial.report import STEPS_PHI_G_TOL_DEG

    cmd = [sys.executable, "-m", "fivebar_ros.cli.trial", "--clock", "sim", "--plan", "--steps", "5", "--duration",
           "5.5", "--out", str(tmp_path), "--no-plots", "--quiet", "--domain-id", str(_domain()),
           "--param", "mock_driver:encoder_counts:=0", "--param", "mock_driver:gyro_noise_density:=0.0"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, f"fivebar-trial failed:\n{res.stdout}\n{res.stderr}"
    s = _summary(tmp_path)
    assert s["reproduced"], s["reproduced_reason"]
    assert s["passed_90"] and s["landing_time"] is not None
    # (1) the replay: every tick of the trial, the same contact case and phi_G, in each of the five steps
    rp = s["replay"]
    assert rp["exact"] and rp["case_differs"] == 0 and rp["max_abs_deg"] <= REPLAY_TOL_DEG, rp
    assert [r["case"] for r in rp["rows"]][:6] == ["A", "B", "C", "D", "E", "A"], rp["rows"]
    # every tick up to the fifth landing is in the bag and compared (after the trial's end the recorder
    # may miss some while the nodes stop: seen once under load, 27 ticks 70 ms after the end)
    after_turn = rp["rows"][5]["t_start"]
    assert rp["ticks"] > 4000 and (rp["first_missing_t"] is None or rp["first_missing_t"] > after_turn), rp
    # the trial's own landings (the mock's plant): five, the full turn, in the offline run's cases
    st = s["steps"]
    rows = st["rows"]
    assert [r["case"] for r in rows] == ["A", "B", "C", "D", "E"] and all(r["offline_end"] == "landed" for r in rows), rows
    truth = read_bag(tmp_path / "bag")[GROUND_TRUTH]
    cases = [c for i, c in enumerate(truth["contact_case"]) if i == 0 or c != truth["contact_case"][i - 1]]
    assert cases[:6] == ["A", "B", "C", "D", "E", "A"], cases
    # (2) the true-state runner, steps 1-3
    assert all(r["max_abs_deg"] <= STEPS_PHI_G_TOL_DEG for r in rows[:3]), rows


#: deg: the MuJoCo plant's phi_G against the pinned-pivot offline run up to the first event
MUJOCO_PHI_G_TOL_DEG = 0.5


def test_mujoco_plant_through_the_suite(tmp_path: Path) -> None:
    """The mock driver with ``plant: mujoco`` (floor contact) in a sim-time trial, recorded as a bag."""
    pytest.importorskip("mujoco")
    cmd = [sys.executable, "-m", "fivebar_ros.cli.trial", "--clock", "sim", "--kappa", "0.8", "--out", str(tmp_path),
           "--no-plots", "--quiet", "--domain-id", str(_domain()), "--param", "mock_driver:plant:=mujoco"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"fivebar-trial failed:\n{res.stdout}\n{res.stderr}"
    s = _summary(tmp_path)
    assert s["passed_90"] and s["end_event"] == "landed"
    assert s["offline"]["offline_end"] == "landed" and s["offline"]["max_abs_deg"] < MUJOCO_PHI_G_TOL_DEG, s["offline"]
    gt = read_bag(tmp_path / "bag")[GROUND_TRUTH]
    assert len(gt) > 500 and "B" in set(gt["contact_case"])  # it landed on link 2: case B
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


def test_trial_bag_decodes_with_rosbags_alone(fig6_trials: dict[str, Path], tmp_path: Path) -> None:
    bag = fig6_trials["0.8"] / "bag"
    site = sysconfig.get_paths()["purelib"]
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "PYTHONPATH": site, "HOME": str(tmp_path)}
    res = subprocess.run([sys.executable, "-c", CLEAN_READER, str(bag)], capture_output=True, text=True,
                         cwd=tmp_path, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    # every message the bag's index announces decodes (a topic recorded with none has no messages to read)
    assert out["counts"] == {t: n for t, n in out["expected"].items() if n}
    assert set(out["counts"]) >= set(suite_topics(sim=True)) - {"/parameter_events"}
    assert out["types"][ROLLING_STATE] == "fivebar_ros/msg/RollingState"
    assert out["types"][CONTROLLER_STATUS] == "fivebar_ros/msg/ControllerStatus"
    assert out["max_phi_g"][GROUND_TRUTH] > math.pi / 2 and out["max_phi_g"][ROLLING_STATE] > math.pi / 2
    assert {"cog", "shape"} <= set(out["modes"])


# -- mid-trial: parameters, killing the controller ------------------------------------------------
def _trial(tmp_path: Path, overrides: dict, suite: str = "separate") -> Trial:
    tr = Trial(tmp_path, overrides=overrides, domain_id=_domain(), quiet=True, nice=False, clock="sim", suite=suite)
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


def _newest_ns(rec: Recorder, topic: str) -> int:
    m = rec.latest_msg(topic)
    return 0 if m is None else m.header.stamp.sec * NS + m.header.stamp.nanosec


def _wait_sim(tr: Trial, t: float, what: str, stopped: tuple[str, ...] = ()) -> None:
    """Wait (wall time, generously) until the trial's simulated time has reached ``t`` s; every
    process but the ``stopped`` ones must stay alive."""
    wait_until(lambda: tr.sim_time() >= t, 300.0, what, [p for n, p in tr.procs.items() if n not in stopped])


@pytest.mark.parametrize("suite", SUITES)
def test_parameters_mid_trial_and_controller_killed(tmp_path: Path, file_params: dict, suite: str) -> None:
    """The parameter services mid-trial, the separate nodes or the one-process robot (the same nodes'
    names and services). The controller's SIGKILL and the driver's hold-then-zero after it: separate
    only (in the robot process the controller cannot die without the driver)."""
    # kappa 1.0: COG mode all along (no landing, the torques stay well away from zero)
    tr = _trial(tmp_path, {"controller": {"kappa": 1.0}, "mock_driver": {"lockstep_timeout": LOCKSTEP_TIMEOUT}}, suite)
    separate = suite == "separate"
    rec = tr.recorder
    assert rec is not None
    try:
        _wait_sim(tr, 0.1, "0.1 s of simulated time")
        t_before = _newest_ns(rec, CONTROLLER_STATUS)
        assert rec.set_parameters("controller", {"kappa": 0.95}) == [(True, "")]
        wait_until(lambda: rec.latest_msg(CONTROLLER_STATUS).kappa == 0.95, 30.0, "kappa 0.95 in ~/status")
        for bad in ({"kappa": float("nan")}, {"strategy": "bogus"}, {"kd": -1.0}, {"rate_hz": 0.0},
                    {"trigger": "timer"}):
            ok, reason = rec.set_parameters("controller", bad)[0]
            assert not ok and reason, bad
        got = rec.get_parameters("controller", ["kappa", "strategy", "kd", "rate_hz", "trigger"])
        assert got == {"kappa": 0.95, "strategy": "switching", "kd": file_params["controller"]["kd"],
                       "rate_hz": file_params["controller"]["rate_hz"], "trigger": "input"}
        t_limit = _newest_ns(rec, JOINT_STATES)  # (simulated time runs on while the service call is made)
        assert rec.set_parameters("mock_driver", {"torque_limit": [2.0, 2.0]}) == [(True, "")]
        assert not rec.set_parameters("mock_driver", {"torque_limit": [-1.0, 2.0]})[0][0]
        _wait_sim(tr, tr.sim_time() + 0.1, "0.1 s more")
        # back to the full limit before the shape, held with 2 N m only, collapses onto link 2 (a
        # landing: the controller would then rightly hold zero torque, and there is nothing to hold)
        t_restore = _newest_ns(rec, JOINT_STATES)
        assert rec.set_parameters("mock_driver", {"torque_limit": [6.0, 6.0]}) == [(True, "")]
        _wait_sim(tr, tr.sim_time() + 0.05, "0.05 s more")
        if separate:
            tr.procs["controller"].signal(signal.SIGKILL)
            t_kill = tr.sim_time()
            # no commands any more: each tick now waits LOCKSTEP_TIMEOUT of wall time
            _wait_sim(tr, t_kill + 0.1, "0.1 s of simulated time after the kill", stopped=("controller",))
    finally:
        tr.stop()
        bag = read_bag(tr.write())
        tr.close()
    st, js, cmd = bag[CONTROLLER_STATUS], bag[JOINT_STATES], bag[EFFORT_COMMAND]
    period_ns = round(PERIOD * NS)
    st_ns = np.round(st.stamp * NS).astype(np.int64)
    kappa = st["kappa"][st_ns <= int(cmd.stamp[-1] * NS)]
    # one clean switch at a cycle boundary after the set, kept (the rejected sets changed nothing)
    k = int(np.argmax(kappa == 0.95))
    assert kappa[k] == 0.95 and st_ns[k] > t_before
    assert np.all(kappa[:k] == 1.0) and np.all(kappa[k:] == 0.95)
    eff = _actuated_effort(js)
    t = np.round(js.stamp * NS).astype(np.int64)
    assert np.max(np.abs(eff[(t > t_limit - 50 * period_ns) & (t <= t_limit)])) > 2.0
    # the limit applies from one tick on, and holds (the rejected set changed nothing) until restored
    clamped = (t > t_limit) & (np.max(np.abs(eff), axis=1) <= 2.0 + 1e-12)
    k = int(np.argmax(clamped))
    assert clamped[k] and t[k] <= t_restore
    limited = (t >= t[k]) & (t <= t_restore)
    assert limited.sum() > 10 and np.max(np.abs(eff[limited])) <= 2.0 + 1e-12
    assert np.any(np.isclose(np.abs(eff[limited]), 2.0))  # the law wants more: clamped, not unused
    if not separate:
        assert tr.exit_codes == {"robot": 0}
        return
    # the controller is gone: the mock driver holds its last command for exactly command_timeout (the
    # applied torque is measured one sample later), then applies zero
    timeout_ns = round(file_params["mock_driver"]["command_timeout"] * NS)
    cmd_ns = np.round(cmd.stamp * NS).astype(np.int64)
    # the last command the mock applied: the sample after its tick shows it (a SIGKILL mid-publish can
    # deliver the very last command to this recorder and not to the mock, whose tick then times out)
    cmd_eff = np.clip(np.asarray(cmd["effort"]), -6.0, 6.0)
    sample = dict(zip(t.tolist(), eff, strict=True))
    applied = [k for k, c in enumerate(cmd_ns.tolist())
               if c + period_ns in sample and np.array_equal(sample[c + period_ns], cmd_eff[k])]
    assert applied and applied[-1] >= len(cmd_ns) - 2, (applied[-3:], len(cmd_ns))
    t_last = int(cmd_ns[applied[-1]])
    held = cmd_eff[applied[-1]]
    assert np.any(held != 0.0), "the controller was commanding zero torque when it was killed"
    window = (t > t_last) & (t <= t_last + timeout_ns + period_ns)
    assert window.sum() == timeout_ns // period_ns + 1 and np.array_equal(eff[window], np.tile(held, (window.sum(), 1)))
    after = t >= t_last + timeout_ns + 2 * period_ns
    assert after.sum() > 10 and np.all(eff[after] == 0.0)
    assert tr.exit_codes["mock_driver"] == 0 and tr.exit_codes["estimator"] == 0


def test_estimator_killed_controller_zero_torque_and_clean_sigint(tmp_path: Path, file_params: dict) -> None:
    tr = _trial(tmp_path, {"controller": {"kappa": 1.0}, "mock_driver": {"lockstep_timeout": LOCKSTEP_TIMEOUT}})
    try:
        _wait_sim(tr, 0.3, "0.3 s of simulated time")  # rolling in COG mode: nonzero torques
        tr.procs["estimator"].signal(signal.SIGTERM)
        t_kill = tr.sim_time()
        _wait_sim(tr, t_kill + 0.3, "0.3 s of simulated time after the estimator stopped", stopped=("estimator",))
        t_stop = tr.sim_time()
    finally:
        codes = tr.stop()
        bag = read_bag(tr.write())
        tr.close()
    rs, cmd, st = bag[ROLLING_STATE], bag[EFFORT_COMMAND], bag[CONTROLLER_STATUS]
    ctrl = file_params["controller"]
    bound = ctrl["input_timeout"] + 2.0 / ctrl["rate_hz"]
    # the last input the controller used: its last status before the fault (stamped with its input on
    # the sim clock). A SIGTERM mid-publish may deliver the estimator's last sample to one reader
    # and not the other, so the recorder's last rolling_state may be one sample later or earlier.
    modes = np.asarray(st["mode_name"])
    stale = np.array([m == "fault" and "old" in f for m, f in zip(modes, st["fault_text"], strict=True)])
    first_fault = st.stamp[stale][0]
    s_last = st.stamp[(modes != "fault") & (st.stamp < first_fault)][-1]
    assert abs(rs.stamp[-1] - s_last) <= 1.0 / ctrl["rate_hz"] + 1e-9, (s_last, rs.stamp[-1])
    eff = np.asarray(cmd["effort"])
    before = eff[(cmd.stamp > s_last - 0.05) & (cmd.stamp <= s_last)]
    assert before.size and np.all(np.abs(before).max(axis=1) > 0.5)
    zero = cmd.stamp[(cmd.stamp > s_last) & np.all(eff == 0.0, axis=1)]
    assert zero.size
    # the first zero command: after input_timeout of silence, within input_timeout + 2 periods
    assert ctrl["input_timeout"] < zero[0] - s_last <= bound + 1e-9, (zero[0] - s_last, bound)
    assert np.all(eff[cmd.stamp > zero[0]] == 0.0)
    t0 = tr.release_ns / NS
    during = (st.stamp > zero[0]) & (st.stamp < t0 + t_stop - 0.01)  # (stop() deactivates the controller: idle)
    assert during.sum() > 50
    assert set(st["mode_name"][during]) == {"fault"} and all("old" in f for f in st["fault_text"][during])
    # the suite minus the estimator shuts down cleanly on SIGINT
    assert codes["mock_driver"] == 0 and codes["controller"] == 0 and codes["estimator"] == 0
