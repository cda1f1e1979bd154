"""fivebar_ros.sim.lockstep: the sim-clock suite's components replayed without ROS (the mock's robot core,
the estimator and the supervisor in the lockstep order), the reference a trial is checked against tick by tick.

The replay against the suite itself is test_integration.py's (the trials' ground truth, tick by tick);
here, without ROS: its settings are checked, its seeded noise is deterministic, and it is cross-checked
against the other offline reference, the fixed-grid multi-step runner on the true state
(fivebar_ros.sim.multistep.roll with tick_phase), which it must follow within the estimator's error.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fivebar_ros.control.plans import default_plans_path
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.lockstep import LOCKSTEP_T0_NS, replay
from fivebar_ros.trial.runner import sim_trial_settings

#: deg: the replay (the law on the estimate) against the fixed-grid runner (the law on the true state)
#: in the sequence's steps 1-3, noise-free: the estimator's phi from the gyro is about 2e-4 deg off, and
#: the slow crests grow that to 0.012-0.016 deg by step 3 (measured through the suite)
ESTIMATE_TOL_DEG = 0.05
#: deg: the estimate's own error (noise-free) in step 1
STEP1_ESTIMATE_TOL_DEG = 1e-3


def _trial(duration: float = 1.0, noise: bool = False, **mock: Any) -> dict[str, Any]:
    """The suite's settings (config/params.yaml, sim clock) with the multi-step plan at 1 kHz;
    noise-free sensors unless ``noise``; ``mock`` mock driver parameters on top."""
    return sim_trial_settings(duration, noise, mock_driver={"publish_rate_hz": 1000.0, "physics_rate_hz": 1000.0, **mock},
                          controller={"rate_hz": 1000.0, "steps": 5, "plan_file": str(default_plans_path())})


def test_replay_refuses_what_it_does_not_model(model: RobotModel) -> None:
    with pytest.raises(ConfigError, match="sim-clock"):
        replay({**_trial(), "clock": "wall"}, model=model)
    with pytest.raises(ConfigError, match="dropout_probability"):
        replay(_trial(dropout_probability=0.1), model=model)
    with pytest.raises(ConfigError, match="plant"):
        replay(_trial(plant="mujoco"), model=model)
    with pytest.raises(ConfigError, match="release_stamp_ns=2500000000"):
        replay({**_trial(), "release_stamp_ns": 2_500_000_000}, model=model)  # on a tick, not half a tick after


def test_release_from_start_delay_or_the_recorded_stamp(model: RobotModel) -> None:
    """Without a recorded stamp the release is the mock's rule: start_delay after the first tick, half
    a tick after that tick's sample; with the recorded stamp the same run."""
    trial = _trial(duration=0.05)
    a = replay(trial, model=model)
    release = LOCKSTEP_T0_NS + int(round(float(trial["mock_driver"]["start_delay"]) * 1e9)) + 500_000
    b = replay({**trial, "release_stamp_ns": release}, model=model)
    assert a.stamp_ns[0] == release + 500_000 and a.t[0] == pytest.approx(0.0005)
    assert a.phi_g == b.phi_g and len(a.t) == 50


def test_seeded_noise_is_replayed_and_the_seed_matters(model: RobotModel) -> None:
    """The mock's default sensor noise (white gyro noise from its seeded generator, encoder
    quantisation): the same seed gives the same run bit for bit, another seed another estimate."""
    a = replay(_trial(duration=0.3, noise=True, seed=3), model=model).arrays()
    b = replay(_trial(duration=0.3, noise=True, seed=3), model=model).arrays()
    c = replay(_trial(duration=0.3, noise=True, seed=4), model=model).arrays()
    assert _trial(noise=True)["mock_driver"]["gyro_noise_density"] > 0.0
    assert np.all(np.isfinite(a["phi_g_est"])) and np.array_equal(a["phi_g_est"], b["phi_g_est"])
    assert np.array_equal(a["phi_g"], b["phi_g"])
    assert np.max(np.abs(a["phi_g_est"] - c["phi_g_est"])) > 1e-6


def test_replay_follows_the_fixed_grid_runner_within_the_estimators_error(model: RobotModel) -> None:
    """Steps 1-3 of config/plans.yaml's sequence: the same cases in the same order, phi_G within
    ESTIMATE_TOL_DEG of roll(tick_phase=...) (the law on the true state); not identical (the law runs
    on the estimate here)."""
    from fivebar_ros.trial.report import offline_steps

    trial = _trial(duration=2.8)
    log = replay(trial, model=model)
    a = log.arrays()
    ref = offline_steps(trial, None)
    assert ref is not None and ref.landings >= 3
    cases = [c for i, c in enumerate(a["case"]) if i == 0 or c != a["case"][i - 1]]
    assert cases[:3] == [s.case for s in ref.segments[:3]] == ["A", "B", "C"]
    a1 = (a["case"] == "A") & (a["case_est"] == "A")  # (the estimate hands over to B a tick early)
    step1 = np.degrees(np.abs(a["phi_g_est"][a1] - a["phi_g"][a1]))
    assert 0.0 < np.nanmax(step1) < STEP1_ESTIMATE_TOL_DEG
    for seg, rep in zip(ref.segments[:3], ref.steps[:3], strict=True):
        ts, pg = np.asarray(seg.log.t), np.asarray(seg.log.phi_g)
        m = (a["case"] == seg.case) & (a["t"] >= rep.t_start) & (a["t"] <= rep.t_end - 0.05)
        err = np.degrees(np.abs(np.interp(a["t"][m], ts, pg) - a["phi_g"][m]))
        assert m.sum() > 300 and err.max() < ESTIMATE_TOL_DEG, (seg.step, err.max())
    landed = [t for t, e in log.events if e == "landed"]
    for t_replay, rep in zip(landed[:3], ref.steps[:3], strict=True):
        assert math.isclose(t_replay, rep.t_end, abs_tol=2e-3), (t_replay, rep.t_end)  # a tick (plus the contact)


def test_plant_reaction_is_the_momentum_rate_of_the_com(model: RobotModel) -> None:
    """RollingPlant.reaction (the replay's friction and normal force) against m (a_G - g) with a_G from
    central differences of the plant's own COM velocity, rolling (case A, the Sec. 4.1 start) under a
    held torque; 5 seeded torques, relative tolerance 1e-4 (the difference's O(h^2) error)."""
    from fivebar_ros.sim.plant import RollingPlant
    from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0

    rng = np.random.default_rng(12)
    h = 1e-4
    for _ in range(5):
        tau = rng.uniform(-3.0, 3.0, 2)
        plant = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, h / 4)
        plant.step(tau, 0.05)
        before = np.asarray(plant.ground_truth()["com_dot"], dtype=float)
        plant.step(tau, h)
        r = plant.reaction(tau)
        plant.step(tau, h)
        after = np.asarray(plant.ground_truth()["com_dot"], dtype=float)
        cm = plant.case_model  # (mass and gravity of the case: the floor frame's)
        fd = cm.mass * ((after - before) / (2 * h) - np.asarray(cm.gravity_vector, dtype=float))
        assert np.allclose(r, fd, rtol=1e-4, atol=1e-3), (tau, r, fd)  # (lift-off too: N < 0 is reported)


def test_replay_of_a_plant_of_its_own(model: RobotModel, tmp_path: Path) -> None:
    """The mock's plant_config replayed: a 10 % torque gain on the left motor changes the run (the
    controller keeps its model), the same plant replays bit for bit; so does a plant with a sensor
    and a command latency and their jitter (the suite's own equality is test_trial_plant's), whose
    delayed law differs from the undelayed one from the first ticks after the release on."""
    from fivebar_ros.model.plant_description import PlantDescription, write_plant_dir

    gain = write_plant_dir(PlantDescription(robot=model.robot, torque_gain={"left_motor_joint": 1.1}), tmp_path / "g")
    late = write_plant_dir(PlantDescription(robot=model.robot, sensor_latency=0.002, command_latency=0.003,
                                            latency_jitter=0.001), tmp_path / "l")
    nominal = replay(_trial(duration=0.3), model=model).arrays()
    a = replay(_trial(duration=0.3, plant_config=str(gain)), model=model).arrays()
    b = replay(_trial(duration=0.3, plant_config=str(gain)), model=model).arrays()
    assert np.array_equal(a["phi_g"], b["phi_g"]) and np.array_equal(a["torque"], b["torque"])
    assert np.max(np.abs(a["phi_g"] - nominal["phi_g"])) > 1e-5
    c = replay(_trial(duration=0.3, plant_config=str(late)), model=model).arrays()
    d = replay(_trial(duration=0.3, plant_config=str(late)), model=model).arrays()
    assert np.array_equal(c["phi_g"], d["phi_g"]) and np.array_equal(c["torque"], d["torque"])
    assert np.array_equal(c["stamp_ns"], nominal["stamp_ns"])  # the same ticks from the release on
    assert not np.array_equal(c["torque"][:5], nominal["torque"][:5])
    # the mock's own sensor latency setting is replayed too
    assert len(replay(_trial(duration=0.3, sensor_latency=0.002), model=model).t) == len(nominal["t"])


def test_the_logged_torque_is_the_command_through_the_latency_and_gain(model: RobotModel, tmp_path: Path) -> None:
    """Under a 3 ms command latency (no jitter) at 1 kHz and a 10 % torque gain on the left motor, the
    torque the replay logs (and judges the floor's reaction under) is the command written three ticks
    earlier times the gain, not the command of its own tick; before the first command that old has
    arrived the joints get what the gate held at the release."""
    from fivebar_ros.model.plant_description import PlantDescription, write_plant_dir

    gain = np.array([1.1, 1.0])
    late = write_plant_dir(PlantDescription(robot=model.robot, command_latency=0.003,
                                            torque_gain={"left_motor_joint": 1.1}), tmp_path / "l")
    a = replay(_trial(duration=0.1, plant_config=str(late)), model=model).arrays()
    assert np.array_equal(a["torque"][3:], a["command"][:-3] * gain)
    assert not np.allclose(a["torque"][3:], a["command"][3:] * gain)


def _set_plan_trial(plant: Path, duration: float, **controller: Any) -> dict[str, Any]:
    """The suite's settings of plan A for the set (config/plans_realistic.yaml) with its feedback,
    sensor noise on, the mock's plant ``plant``; ``controller`` parameters on top."""
    from fivebar_ros.cli.trial import build_parser, trial_settings
    from fivebar_ros.resources import config_dir

    args = build_parser().parse_args([
        "--plan", "--plans-file", str(config_dir() / "plans_realistic.yaml"), "--tracking", "--steps", "1",
        "--param", "estimator:closure_tolerance:=0.01", "--param", "controller:torque_limit:=[5.45,5.45]",
        "--param", "controller:plan_mu:=0.45"])
    ov = trial_settings(args)
    ov.pop("driver", None)
    ov["mock_driver"]["plant_config"] = str(plant)
    ov["controller"].update(controller)
    return sim_trial_settings(duration, True, **ov)


def test_the_controller_waits_for_the_roll_and_the_release_keeps_the_pivot_down(tmp_path: Path) -> None:
    """Sample 0 of the realistic set (command latency 2.7 ms), plan A for the set with its feedback,
    the first 20 ms after the mock's release through the replay. With start_rate 0 the controller
    drives the held robot (zero rates read as a large deviation from the plan: saturated torques),
    those commands reach the joints after the release, and the floor would have to pull the pivot
    down (normal force < 0: a lift-off the pinned plant does not act on). With the default start_rate
    the joints get zero until the first command made on a rolling sample arrives, and the normal force
    stays positive and the friction inside the cone."""
    from fivebar_ros.control.supervisor import DEFAULT_START_RATE
    from fivebar_ros.model.plant_description import UncertaintySet, write_plant_dir

    desc = UncertaintySet.from_yaml().sample(0, 0)
    plant = write_plant_dir(desc, tmp_path / "plant")
    logs = {rate: replay(_set_plan_trial(plant, 0.02, start_rate=rate)).arrays() for rate in (0.0, DEFAULT_START_RATE)}
    eager, waiting = logs[0.0], logs[DEFAULT_START_RATE]
    assert np.max(np.abs(eager["torque"][0])) > 5.0 and eager["reaction"][0, 1] < 0.0  # lifts off at once
    late = int(np.ceil(desc.command_latency * 1000.0))  # ticks (1 kHz) before the first rolling command arrives
    assert waiting["mode"][0] != "idle" and not np.any(waiting["torque"][:late])
    assert np.any(waiting["torque"][late + 2:])  # the law's commands arrive
    r = waiting["reaction"]
    assert np.all(r[:, 1] > 0.0) and np.all(np.abs(r[:, 0]) < desc.mu * r[:, 1]), r


def test_the_landing_hold_keeps_the_old_pivot_within_its_friction(tmp_path: Path) -> None:
    """Sample 6 of the realistic set (floor mu 0.46) with a drive that answers within the tick (no
    command latency or jitter instead of its 2.1 + 0-2 ms), plan A for the set with its feedback,
    through the replay with the set's sensor errors and sensor latency: the estimator declares the
    landing within its 1 mm landing_tolerance one tick before the plant's touchdown. With
    landing_hold 0 the controller holds zero torque from that tick, the joints get it before the
    touchdown, and the old pivot's reaction leaves the friction cone (|R_x| > mu R_y: a slip); with
    the default hold (the law's last torque) it stays inside up to the touchdown. (Through the
    sample's own command latency the zero arrives after the touchdown either way.)"""
    from fivebar_ros.control.supervisor import DEFAULT_LANDING_HOLD
    from fivebar_ros.model.plant_description import UncertaintySet, write_plant_dir

    desc = replace(UncertaintySet.from_yaml().sample(6, 0), command_latency=0.0, latency_jitter=0.0)
    plant = write_plant_dir(desc, tmp_path / "plant")
    ratios = {}
    for hold in (0.0, DEFAULT_LANDING_HOLD):
        log = replay(_set_plan_trial(plant, 1.5, landing_hold=hold))
        a = log.arrays()
        landing = next(t for t, e in log.events if e == "landed")
        n = int(np.searchsorted(a["t"], landing))
        r = a["reaction"][:n]
        ratios[hold] = float(np.max(np.abs(r[:, 0]) / r[:, 1]))
        assert "hold" in set(a["mode"][:n])  # the estimator's landing came first
    assert ratios[0.0] > desc.mu > ratios[DEFAULT_LANDING_HOLD], (ratios, desc.mu)
