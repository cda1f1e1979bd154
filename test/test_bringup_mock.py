"""Bring-up through the mock driver over ROS, on simulated time: calibration and identification of a
plant of the realistic uncertainty set whose parameters the tools never see.

The mock driver (its installed executable, lockstep on simulated time) runs plant 4 of seed 20 of
config/uncertainty.yaml's realistic set (plant_config: masses, COMs, inertias, lengths, torque
gains, joint friction, encoder offsets, gyro bias and scale, sensor and command latencies), lying on
its floor link, its motors reporting their own torque estimates (effort_feedback: motor). The
excitation node (its installed executable) answers every joint sample with an effort command,
playing an excitation file; the project's recorder writes the bag (MCAP) as the trial does. Three
runs, 60 s of excitation: lying on base_link (3 s still first: the gyro's rest), the same with a
0.3 kg payload, lying on left_proximal_link. Then ``fivebar-calibrate`` (encoder zeros from the
first run's sweep of shapes, the gyro bias) and ``fivebar-identify`` (on the bags, read through the
calibrated table) run on those bags, and what they write is compared with the hidden plant:

- encoder offsets within 0.5 mrad, gyro bias within 1e-4 rad/s;
- total mass within 1 %, the loop's COM within 1 mm at any shape, torque gains within 2 %, Coulomb
  friction within 0.02 N m on every joint, held-out torque RMS error below 5 % of the torque RMS.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from fivebar_ros.can.devices import load_device_table  # noqa: E402
from fivebar_ros.cli import calibrate as calibrate_cli  # noqa: E402
from fivebar_ros.cli import identify as identify_cli  # noqa: E402
from fivebar_ros.identification.excitation import design  # noqa: E402
from fivebar_ros.identification.loop import FixedLoop, inertial_vector  # noqa: E402
from fivebar_ros.identification.player import ExcitationPlayer, PlayerSettings  # noqa: E402
from fivebar_ros.identification.plant import plant_model, truth_from_description  # noqa: E402
from fivebar_ros.identification.recording import Payload  # noqa: E402
from fivebar_ros.model import kinematics as kin  # noqa: E402
from fivebar_ros.model.dynamics import RobotModel  # noqa: E402
from fivebar_ros.model.plant_description import UncertaintySet, write_plant_dir  # noqa: E402
from fivebar_ros.resources import config_file  # noqa: E402
from fivebar_ros.topics import IMU, JOINT_STATES, SUITE_TOPICS  # noqa: E402
from fivebar_ros.trial.bag import write_bag  # noqa: E402
from fivebar_ros.trial.runner import NodeProcess, Recorder, suite_env, wait_until  # noqa: E402

PLANT = (4, 20)  # sample k of seed s of the realistic set
THETA0 = np.radians(identify_cli.DEFAULT_THETA0_DEG)
PAYLOAD = Payload("left_distal_link", 0.3, (0.125, 0.0), 1e-4)
DURATION = 20.0  # s of excitation per run
GYRO_REST = 3.0  # s lying still before the first run's excitation
NS = 1_000_000_000
#: m: the loop's COM error bound asserted: the bring-up target. fivebar-identify finds the mock's
#: effort reporting delay (1 ms: a sample reports the torque of the period before it) on the held-out
#: data; with it the COM is 0.86 mm (OpenBLAS's Haswell kernel) or 0.92 mm (the kernel it picks itself
#: on this machine), against 0.97 and 1.03 mm paired at zero delay (docs/bringup.md)
COM_TOL = 1e-3
#: s of wall time: failsafes only (a run takes about 2 x its simulated time here)
START_TIMEOUT = 60.0
RUN_TIMEOUT = 600.0


def _domain() -> int:
    return 1 + (int(os.environ["ROS_DOMAIN_ID"]) + 41) % 100


def _stamp(msg: object) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9  # type: ignore[attr-defined]


def _run(out: Path, name: str, plant_dir: Path, excitation: Path, model: RobotModel, hold: float) -> Path:
    """One run over ROS: the mock (lying on the excitation's floor link at its start shape) and the
    excitation node, recorded until the run is over in simulated time; returns the bag."""
    case, theta0, traj, payload = identify_cli.read_excitation(excitation)
    start = ExcitationPlayer(model, case, traj, theta0, PlayerSettings()).start
    domain = _domain()
    env = suite_env(domain)
    logs = out / "logs" / name
    rec = Recorder({t: SUITE_TOPICS[t] for t in (JOINT_STATES, IMU)}, domain, name=f"bringup_{name}")
    procs: list[NodeProcess] = []
    try:
        # the mock first: in lockstep it re-sends its first sample (every lockstep_timeout of wall time)
        # until it is answered, so the recorder, subscribed before the excitation node starts, has the
        # run from its first sample
        procs.append(NodeProcess("mock_driver", "mock_driver", config_file("params.yaml"), {
            "autostart": True, "lockstep": True, "use_sim_time": True, "lockstep_timeout": 2.0, "start_delay": 0.0,
            "plant_config": str(plant_dir), "effort_feedback": "motor", "contact_case": case,
            "initial_theta": [float(v) for v in start], "initial_theta_dot": [0.0] * 4, "initial_phi": 0.0,
            "initial_phi_dot": 0.0}, env, logs))
        wait_until(lambda: rec.subscribed([JOINT_STATES, IMU]) and rec.latest_msg(JOINT_STATES) is not None,
                   START_TIMEOUT, "the recorder's subscriptions", procs)
        t0 = _stamp(rec.latest_msg(JOINT_STATES))  # the first sample: nobody has answered it yet
        procs.append(NodeProcess("excitation", "excitation", None, {
            "excitation": str(excitation), "mode": "excitation", "duration": DURATION, "hold": hold}, env, logs))
        def over() -> bool:
            m = rec.latest_msg(JOINT_STATES)
            return _stamp(m) - t0 >= hold + DURATION
        wait_until(over, RUN_TIMEOUT, f"{hold + DURATION:g} s of simulated time ({name})", procs, period=0.1)
        # the run's span only (the recorder drains on the wall clock, so it holds a variable tail)
        records = _within(rec.stop_recording(), t0 + hold + DURATION)
        for p in reversed(procs):
            assert p.stop(10.0) == 0, p.tail()
        meta = {"case": case, "payload": payload.as_dict() if payload else None}
        topics = {t: m for t, m in rec.topics.items() if t in rec.subs}
        return write_bag(out / name, topics, records, qos=rec.qos,
                         custom_data={identify_cli.BAG_KEY: json.dumps(meta)})
    finally:
        for p in procs:
            if p.alive():
                p.stop(5.0)
        rec.close()


def _within(records: list[tuple[str, int, bytes]], end: float) -> list[tuple[str, int, bytes]]:
    """The records whose header stamp is at most ``end`` (s of simulated time)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu, JointState

    types = {JOINT_STATES: JointState, IMU: Imu}
    return [r for r in records if _stamp(deserialize_message(r[2], types[r[0]])) <= end + 1e-9]


def _com_error(truth_robot: object, identified: RobotModel, nominal: RobotModel) -> float:
    """m, the largest distance between the identified and the true loop COM over random closed shapes
    of the plant, lying on each of four links."""
    rng = np.random.default_rng(9)
    worst = 0.0
    pi_id = inertial_vector(identified.robot)
    for case in ("A", "B", "C", "D"):
        true_loop = FixedLoop(plant_model(truth_robot), case)  # type: ignore[arg-type]
        id_loop = FixedLoop(nominal, case)
        n = 0
        while n < 50:
            try:
                th = kin.solve_closure((rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi)), (0, 3),
                                       true_loop.lengths, 1)
                true_loop.null_space(th)
            except Exception:  # noqa: BLE001 - no closure (or a singular shape) there: draw again
                continue
            n += 1
            c_true = true_loop.com(inertial_vector(truth_robot), th)  # type: ignore[arg-type]
            worst = max(worst, float(np.linalg.norm(id_loop.com(pi_id, th) - c_true)))
    return worst


@pytest.fixture(scope="module")
def bringup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    out = tmp_path_factory.mktemp("bringup")
    nominal = RobotModel.load()
    desc = UncertaintySet.from_yaml().sample(*PLANT)
    truth = truth_from_description(desc)
    plain = write_plant_dir(desc, out / "plant")
    loaded = write_plant_dir(replace(desc, robot=truth.with_payload(PAYLOAD)), out / "plant_payload")
    designs = {c: design(FixedLoop(nominal, c), THETA0, seed=0, max_evals=100, samples=40) for c in ("A", "B")}
    exc = {}
    for c, name, payload in (("A", "A", None), ("A", "A_payload", PAYLOAD), ("B", "B", None)):
        exc[name] = out / f"exc_{name}.yaml"
        identify_cli.write_excitation(exc[name], c, THETA0, *designs[c], payload)
    bags = {"A": _run(out, "A", plain, exc["A"], nominal, GYRO_REST),
            "A_payload": _run(out, "A_payload", loaded, exc["A_payload"], nominal, 0.0),
            "B": _run(out, "B", plain, exc["B"], nominal, 0.0)}
    return {"out": out, "desc": desc, "truth": truth, "bags": bags, "nominal": nominal}


def test_calibration_through_the_mock_recovers_offsets_and_gyro_bias(bringup: dict[str, object]) -> None:
    out, desc = Path(bringup["out"]), bringup["desc"]  # type: ignore[arg-type]
    bags = bringup["bags"]
    before = load_device_table()
    cal = out / "devices_cal.yaml"
    # the three runs' shapes pooled: one excitation alone leaves a combination of the zeros weak
    sweep = [str(b) for b in bags.values()]  # type: ignore[attr-defined]
    assert calibrate_cli.main(["--sweep", *sweep, "--gyro", str(bags["A"]), "--out", str(cal)]) == 0  # type: ignore[index]
    after = load_device_table(cal)
    joints = bringup["nominal"].robot.encoder_joints  # type: ignore[attr-defined]
    got = np.array([after.by_joint(j).offset - before.by_joint(j).offset for j in joints])
    # the mock reads true angle + offset: the table must take the offset off
    err = got + desc.offsets()  # type: ignore[attr-defined]
    assert np.max(np.abs(err)) < 5e-4, f"offset errors {np.round(err * 1000, 3).tolist()} mrad"
    params = yaml.safe_load(config_file("params.yaml").read_text())["mock_driver"]["ros__parameters"]
    true_bias = float(params["gyro_bias"]) + float(desc.gyro_bias)  # type: ignore[attr-defined]
    g_before, g_after = before.gyros()[0], after.gyros()[0]
    assert abs((g_after.bias - g_before.bias) - true_bias) < 1e-4
    bringup["calibrated"] = cal


def test_identification_through_the_mock_meets_the_targets(bringup: dict[str, object]) -> None:
    out, truth, nominal = Path(bringup["out"]), bringup["truth"], bringup["nominal"]  # type: ignore[arg-type]
    cal = bringup.get("calibrated")
    if cal is None:  # run alone: the calibration first
        test_calibration_through_the_mock_recovers_offsets_and_gyro_bias(bringup)
        cal = bringup["calibrated"]
    bags = [str(b) for b in bringup["bags"].values()]  # type: ignore[attr-defined]
    recs = [identify_cli.read_recording(b) for b in bags]
    assert sum(r.duration for r in recs) <= 60.0 + GYRO_REST + 1e-6  # 60 s of excitation and the 3 s rest
    ident = out / "identified"
    scale = truth.robot.total_mass + 0.002  # type: ignore[attr-defined]  # a kitchen scale, 2 g off
    table_out = out / "devices_identified.yaml"
    assert identify_cli.main([*bags, "--devices", str(cal), "--total-mass", f"{scale:.4f}", "--out", str(ident),
                              "--devices-out", str(table_out)]) == 0
    model = RobotModel.load(ident)
    act = yaml.safe_load((ident / "actuators.yaml").read_text())
    robot = truth.robot  # type: ignore[attr-defined]
    assert model.robot.total_mass == pytest.approx(robot.total_mass, rel=0.01)
    gains = np.array([act["torque_gain"][j]["gain"] for j in robot.actuated_joints])
    np.testing.assert_allclose(gains, truth.gains, rtol=0.02)  # type: ignore[attr-defined]
    # the driver's table: the calibrated one with each motor's identified gain (recorded at gain 1)
    written, calibrated = load_device_table(table_out), load_device_table(cal)
    for joint, gain in zip(robot.actuated_joints, gains, strict=True):
        assert written.by_joint(joint).torque_gain == pytest.approx(gain, rel=1e-5)
        assert written.by_joint(joint).offset == calibrated.by_joint(joint).offset
    coulomb = np.array([act["friction"][j]["coulomb"] for j in robot.loop_joints])
    assert np.max(np.abs(coulomb - truth.friction[:, 0])) < 0.02  # type: ignore[attr-defined]
    report = (ident / "identification.txt").read_text()
    held = [ln for ln in report.splitlines() if ln.startswith("held-out")]
    rel = float(held[0].split("(")[1].split("%")[0]) / 100.0
    assert rel < 0.05
    com = _com_error(robot, model, nominal)  # type: ignore[arg-type]
    assert com < COM_TOL, f"COM error {com * 1000:.3f} mm"
