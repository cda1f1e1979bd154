"""The excitation player (the excitation node's ROS-free core) and what bring-up on the mock needs
of the mock's core and the tools:

- the player on the mock driver's core (a plant of the realistic set with its latencies, lying on
  base_link): the robot stays lying on its floor link, the law tracks the excitation without
  touching the torque limit; the saturation step clips and counts; the hold, the end (the reference
  stands still) and the safe stop; bad settings, files and samples refused with the value named;
- the mock's ``effort_feedback``: ``motor`` reports the motor's own torque estimate (the commanded
  torque, the torque gain hidden), ``joint`` the torque on the joint; a bad value refused;
- the tools: a bag's repeated first sample (lockstep re-sends) read once; recordings re-read
  through a calibrated device table; the gyro bias from a recording lying on the gyro's link
  while the other links move.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from fivebar_ros.can.devices import load_device_table
from fivebar_ros.cli import identify as identify_cli
from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.identification.calibration import gyro_calibration
from fivebar_ros.identification.excitation import Fourier, load_excitation
from fivebar_ros.identification.loop import FixedLoop
from fivebar_ros.identification.player import ExcitationPlayer, PlayerSettings
from fivebar_ros.identification.recording import Recording
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.model.plant_description import PlantDescription, UncertaintySet, write_plant_dir
from fivebar_ros.resources import config_file
from fivebar_ros.sim.mock_robot import MockRobot, MockRobotSettings

THETA0 = np.radians(identify_cli.DEFAULT_THETA0_DEG)
PERIOD = 2_000_000  # ns, 500 Hz
#: a gentle excitation lying on base_link about the default start shape's motor angles (S theta0)
TRAJ = Fourier(FixedLoop(RobotModel.load(), "A")._S @ THETA0, np.array([[0.2, 0.1], [-0.15, 0.1]]),
               np.array([[0.0, 0.1], [0.1, 0.0]]), 10.0)


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load()


def _mock(model: RobotModel, player: ExcitationPlayer, plant_dir: str = "", **kw: object) -> MockRobot:
    s = MockRobotSettings(q0=(*player.start, 0.0), qd0=(0.0,) * 5, contact_case="A", plant_config=plant_dir,
                          start_delay=0.0)
    robot = MockRobot(model, replace(s, **kw))
    robot.enable()
    robot.start(0)
    return robot


def _play(robot: MockRobot, player: ExcitationPlayer, seconds: float) -> list[tuple[float, np.ndarray, tuple]]:
    """The lockstep loop by direct calls: (t, encoder positions, command) per tick."""
    out = []
    for k in range(int(round(seconds * 1e9 / PERIOD))):
        now = k * PERIOD
        smp = robot.read(now)
        if smp.joints is not None:
            cmd = player.command(now * 1e-9, smp.joints.names, np.array(smp.joints.position),
                                 np.array(smp.joints.velocity))
            robot.write(robot.actuated, cmd.effort, now, now)
            out.append((now * 1e-9, np.array(smp.joints.position), cmd))
        robot.step(now)
        assert not robot.fault and not robot.plant.blocked
    return out


def test_player_tracks_on_the_mock_core_lying_on_the_floor_link(model: RobotModel, tmp_path: Path) -> None:
    desc = UncertaintySet.from_yaml().sample(4, 20)  # latencies 3.6 ms + 2.2 ms + 2 ms jitter
    assert desc.sensor_latency > 0.003 and desc.command_latency > 0.002
    plant = str(write_plant_dir(desc, tmp_path / "plant"))
    player = ExcitationPlayer(model, "A", TRAJ, THETA0, PlayerSettings(duration=3.0))
    robot = _mock(model, player, plant, effort_feedback="motor")
    log = _play(robot, player, 3.0)
    assert robot.plant.resting  # lying on base_link throughout: the floor never had to pull
    assert player.saturated == 0 and player.samples == len(log)
    # the motor angles follow the reference within 20 mrad after the 1 s blend-in
    S = player.loop._S
    errs = [np.abs(kin.wrap_angle(S @ player.loop.model_angles(x[None])[0] - player.law.reference(t - log[0][0])[0]))
            for t, x, _ in log if t > 1.5]
    assert float(np.max(errs)) < 0.02


def test_a_sample_again_is_not_answered_again(model: RobotModel) -> None:
    """The lockstep mock re-sends its first sample until it is answered; a copy that arrives after
    the answer must not be answered again (that answer, stamped with the old sample, would reach the
    command gate after the next tick's and stand in for it): is_new is false for a stamp answered
    already or an older one, true for a newer one."""
    player = ExcitationPlayer(model, "A", TRAJ, THETA0, PlayerSettings(duration=1.0))
    robot = _mock(model, player)
    smp = robot.read(0)
    assert smp.joints is not None and player.is_new(0.0)
    args = (smp.joints.names, np.array(smp.joints.position), np.array(smp.joints.velocity))
    player.command(0.0, *args)
    assert not player.is_new(0.0) and not player.is_new(-PERIOD * 1e-9)
    assert player.is_new(PERIOD * 1e-9)
    player.command(2 * PERIOD * 1e-9, *args)
    assert not player.is_new(PERIOD * 1e-9)  # older than the newest answered


def test_saturation_is_its_own_step_clipped_and_counted(model: RobotModel) -> None:
    player = ExcitationPlayer(model, "A", TRAJ, THETA0, PlayerSettings(duration=1.0, torque_limit=0.2,
                                                                       jog_amplitude=0.0))
    robot = _mock(model, player)
    log = _play(robot, player, 0.2)  # holding the start shape needs 0.39 and 0.33 N m
    assert player.saturated == len(log) and player.max_excess > 0.1
    assert all(max(abs(e) for e in c.effort) <= 0.2 for _, _, c in log)
    assert all(c.saturated for _, _, c in log)
    assert "clipped at 0.2 N m" in player.summary()


def test_hold_end_and_stop(model: RobotModel) -> None:
    player = ExcitationPlayer(model, "A", TRAJ, THETA0, PlayerSettings(mode="hold", duration=0.3))
    robot = _mock(model, player)
    log = _play(robot, player, 0.6)
    done = [c.done for _, _, c in log]
    assert not any(done[:140]) and all(done[160:])  # over at 0.3 s
    x0 = log[0][1]
    assert max(float(np.max(np.abs(x - x0))) for _, x, _ in log) < 5e-3  # held still (12-bit steps)
    assert ExcitationPlayer.stop() == (0.0, 0.0)


def test_jog_adds_a_sine_on_one_motor_then_the_other(model: RobotModel) -> None:
    s = PlayerSettings(mode="jog", duration=2.0, jog_amplitude=0.5)
    jog, hold = (ExcitationPlayer(model, "A", TRAJ, THETA0, replace(s, mode=m)) for m in ("jog", "hold"))
    x = jog.loop.encoder_angles(jog.start[None])[0]
    for p in (jog, hold):
        p.command(0.0, model.robot.encoder_joints, x, np.zeros(4))  # the players' time starts here
    for t, motor in ((0.25, 0), (1.25, 1)):
        d = np.subtract(jog.command(t, model.robot.encoder_joints, x, np.zeros(4)).effort,
                        hold.command(t, model.robot.encoder_joints, x, np.zeros(4)).effort)
        assert d[motor] == pytest.approx(0.5 * math.sin(2 * math.pi * t), abs=1e-9) and d[1 - motor] == 0.0


@pytest.mark.parametrize(("kw", "match"), [({"mode": "dance"}, "mode"), ({"duration": -1.0}, "duration"),
                                           ({"kd": math.nan}, "kd"), ({"jog_amplitude": 9.0}, "jog_amplitude"),
                                           ({"hold": -0.5}, "hold")])
def test_bad_settings_are_refused(model: RobotModel, kw: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        ExcitationPlayer(model, "A", TRAJ, THETA0, PlayerSettings(**kw))


def test_bad_files_and_samples_are_refused(model: RobotModel, tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("case: A\ntheta0: [1, 2]\nfourier: {mu0: [0, 0], a: [[0], [0]], b: [[0], [0]], period: 1}\n")
    with pytest.raises(InputError, match="theta0"):
        load_excitation(bad)
    with pytest.raises(InputError, match="not an excitation file"):
        load_excitation(tmp_path / "missing.yaml")
    player = ExcitationPlayer(model, "A", TRAJ, THETA0, PlayerSettings())
    with pytest.raises(InputError, match="lack"):
        player.command(0.0, ["left_base_joint"], np.zeros(1), np.zeros(1))
    with pytest.raises(InputError, match="not finite"):
        player.command(0.0, model.robot.encoder_joints, np.array([math.nan, 0, 0, 0]), np.zeros(4))
    assert player.samples == 0


@pytest.mark.parametrize("feedback", ["motor", "joint"])
def test_mock_effort_feedback(model: RobotModel, tmp_path: Path, feedback: str) -> None:
    plant = str(write_plant_dir(PlantDescription(robot=model.robot, torque_gain={"left_motor_joint": 1.1}),
                                tmp_path / "p"))
    player = ExcitationPlayer(model, "A", TRAJ, THETA0, PlayerSettings())
    robot = _mock(model, player, plant, effort_feedback=feedback, encoder_counts=0)
    for k in range(3):
        robot.read(k * PERIOD)
        robot.write(robot.actuated, (0.5, -0.5), k * PERIOD, k * PERIOD)
        robot.step(k * PERIOD)
    effort = robot.read(3 * PERIOD).joints.effort  # type: ignore[union-attr]
    expected = 0.5 if feedback == "motor" else 0.55
    assert effort[1] == pytest.approx(expected, rel=1e-12) and effort[3] == -0.5
    with pytest.raises(ConfigError, match="effort_feedback"):
        MockRobotSettings(q0=(0.0,) * 5, qd0=(0.0,) * 5, effort_feedback="current").checked()


def test_bag_with_a_resent_first_sample_reads_each_stamp_once(tmp_path: Path) -> None:
    t = np.array([0.0, 0.0, 0.0, 0.002, 0.004])
    pos = np.arange(20, dtype=float).reshape(5, 4)
    pos[1:3] = pos[0]  # the re-sent copies
    rec = Recording(("a", "b", "c", "d"), t, pos, pos * 0, pos * 0, t.copy(), np.array([1.0, 1, 1, 2, 3]), "A")
    back = identify_cli.read_recording(identify_cli.write_recording_bag(rec, tmp_path / "bag"))
    np.testing.assert_array_equal(back.joint_t, [0.0, 0.002, 0.004])
    np.testing.assert_array_equal(back.position, pos[[0, 3, 4]])
    np.testing.assert_array_equal(back.gyro, [1.0, 2.0, 3.0])


def test_recordings_reread_through_a_calibrated_table(model: RobotModel, tmp_path: Path) -> None:
    raw = yaml.safe_load(config_file("devices.yaml").read_text())
    before = load_device_table()
    joints = model.robot.encoder_joints
    name = before.by_joint(joints[1]).name
    raw["devices"][name]["offset"] = 0.01
    raw["devices"][name]["direction"] = -before.by_joint(joints[1]).direction
    (tmp_path / "cal.yaml").write_text(yaml.safe_dump(raw))
    after = load_device_table(tmp_path / "cal.yaml")
    n = 3
    pos = np.tile([0.1, 0.2, 0.3, 0.4], (n, 1))
    rec = Recording(joints, np.arange(n) * 0.002, pos, pos * 2, pos * 3, case="A")
    out = identify_cli.recalibrated(rec, joints, before, after)
    old = before.by_joint(joints[1]).offset
    np.testing.assert_allclose(out.position[:, 1], -(0.2 - old) + 0.01)
    np.testing.assert_allclose(out.velocity[:, 1], -0.4)
    np.testing.assert_array_equal(out.position[:, [0, 2, 3]], pos[:, [0, 2, 3]])


def test_gyro_bias_from_a_recording_lying_on_the_gyros_link(model: RobotModel) -> None:
    rng = np.random.default_rng(3)
    n = 5000
    t = np.arange(n) * 0.002
    loop_x = np.column_stack([0.3 * np.sin(t), 0.2 * np.sin(0.7 * t), 0.1 * np.cos(t), 0.2 * np.sin(1.3 * t)])
    gyro = 0.0042 + 0.004 * rng.standard_normal(n)
    moving = Recording(model.robot.encoder_joints, t, loop_x, np.gradient(loop_x, t, axis=0), loop_x * 0, t.copy(),
                       gyro, "A")
    res = gyro_calibration(model, moving)
    assert res.rest_samples == n and abs(res.bias - 0.0042) < 3 * 0.004 / math.sqrt(n)
    # lying on another link, base_link (the gyro's) moves with the others: no rest to average
    with pytest.raises(InputError, match="no rest"):
        gyro_calibration(model, replace(moving, case="B"))
