"""Plants that differ from the controller's model in the offline runners (the single-step simulator,
the multi-step runner, the MuJoCo plant, fivebar-sim's plant flags), and the CSVs' motor torques.

Cross-checks: the joint friction's dissipated energy against the energy the run loses (two
computations of one quantity), the torque gain against a run with the torque pre-multiplied (bit for
bit), the law's output against the CSV's motor columns, a plant written to a directory against the
run it came from (bit for bit)."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fivebar_ros.cli.sim import main as sim_main
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.model.plant_description import JointFriction, PlantDescription, UncertaintySet
from fivebar_ros.resources import config_dir
from fivebar_ros.sim.multistep import RollSpec, roll, run_roll, write_multistep_csv
from fivebar_ros.sim.simulator import (
    MOTOR_TORQUE_COLUMNS,
    PAPER_Q0,
    PAPER_QD0,
    RollingSimulator,
    SimConfig,
    plant_config,
    write_csv,
)

UNCERTAINTY = str(config_dir() / "uncertainty.yaml")
FRICTION = tuple((j, 0.05, 0.025) for j in ("left_base_joint", "left_motor_joint", "coupling_joint",
                                            "right_motor_joint", "right_base_joint"))


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load()


@pytest.fixture(scope="module")
def sample() -> PlantDescription:
    return UncertaintySet.from_yaml(UNCERTAINTY).sample(3, seed=0)


def _friction_power(sim: RollingSimulator, qd: np.ndarray) -> float:
    return float(sim.friction_force(qd) @ qd)


@pytest.mark.parametrize("case", ["A", "B"])
def test_joint_friction_only_dissipates_the_energy_it_works(model: RobotModel, case: str) -> None:
    cm = model.case_model(case)
    free = RollingSimulator(cm, None, SimConfig(duration=0.12, mu=100.0))
    sim = RollingSimulator(cm, None, SimConfig(duration=0.12, mu=100.0, joint_friction=FRICTION))
    # a start with every joint moving (the shape rates make each joint's friction act)
    qd0 = np.array([1.5, -1.0, 0.8, -0.6, 1.2])
    q, qd = free.project(PAPER_Q0, qd0)
    log_free, log = free.run(q, qd), sim.run(q, qd)
    e_free, e = np.asarray(log_free.energy), np.asarray(log.energy)
    assert abs(e_free[-1] - e_free[0]) < 1e-5  # frictionless: energy conserved (the integrator's error)
    t = np.asarray(log.t)
    power = np.array([_friction_power(sim, v) for v in log.qd])
    assert np.all(power <= 0.0)  # friction never gives energy
    work = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))  # trapezoid at 500 Hz
    assert work < -1e-3
    # the run's energy falls by the friction's work (the trapezoid's and the integrator's errors: 3 %)
    assert (e[-1] - e[0]) == pytest.approx(work, rel=0.03)


def test_friction_on_the_unlabelled_joint_acts_through_its_relative_rate(model: RobotModel) -> None:
    cm = model.case_model("A")  # the coupling joint is case A's fifth (no coordinate)
    sim = RollingSimulator(cm, None, SimConfig(joint_friction=(("coupling_joint", 0.0, 0.1),)))
    qd = np.array([0.3, -0.2, 0.5, 0.7, 1.0])
    w = qd[2] + qd[3] - qd[0] - qd[1]
    f = -0.1 * w
    np.testing.assert_allclose(sim.friction_force(qd), [-f, -f, f, f, 0.0], atol=1e-15)
    kkt = sim.accelerations_kkt(*sim.project(PAPER_Q0, qd), np.zeros(5))[0]
    fast = sim.accelerations(*sim.project(PAPER_Q0, qd), np.zeros(5))[0]
    np.testing.assert_allclose(fast, kkt, atol=1e-8)  # both solvers carry the friction
    with pytest.raises(ConfigError, match="elbow"):
        RollingSimulator(cm, None, SimConfig(joint_friction=(("elbow", 0.1, 0.0),)))


def test_torque_gain_is_the_torque_the_joint_gets(model: RobotModel) -> None:
    cm = model.case_model("B")
    tau = np.array([1.3, -2.1])
    gain = (1.08, 0.93)
    sim_g = RollingSimulator(cm, None, SimConfig(torque_gain=gain))
    sim_1 = RollingSimulator(cm, None, SimConfig())
    q, qd = sim_1.project(PAPER_Q0, PAPER_QD0)
    a = sim_g.advance(q, qd, sim_g.generalized(tau), 1e-3)
    b = sim_1.advance(q, qd, sim_1.generalized(np.asarray(gain) * tau), 1e-3)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # and a run: the law sends, the joints get gain x sent
    ctrl = SwitchingController(cm, ControlParams())
    log = RollingSimulator(cm, ctrl, SimConfig(duration=0.05, torque_gain=gain)).run(*sim_1.project(PAPER_Q0, PAPER_QD0))
    np.testing.assert_allclose(log.tau_model[3], cm.torque_columns @ (np.asarray(gain) * log.torque[3]), atol=1e-12)
    with pytest.raises(ConfigError, match="torque_gain"):
        SimConfig(torque_gain=(1.0, 0.0)).validate()


def test_the_controller_keeps_its_model_on_a_different_plant(model: RobotModel, sample: PlantDescription) -> None:
    prm = sample.robot_model()
    plant_cm, ctrl_cm = prm.case_model("A"), model.case_model("A")
    q0 = PAPER_Q0.copy()
    sim = RollingSimulator(plant_cm, SwitchingController(ctrl_cm, ControlParams()), plant_config(SimConfig(), sample))
    q, qd = sim.project(q0, PAPER_QD0)
    log = sim.run(q, qd)
    # the first command is the law on its own (nominal) model at the plant's true state
    ref = SwitchingController(ctrl_cm, ControlParams()).step(0.0, log.q[0], log.qd[0])
    np.testing.assert_array_equal(log.torque[0], ref.torque)
    on_plant = SwitchingController(plant_cm, ControlParams()).step(0.0, log.q[0], log.qd[0])
    assert np.max(np.abs(on_plant.torque - ref.torque)) > 1e-6  # a law on the plant's model sends another
    assert sim.config.mu == sample.mu and sim.config.torque_gain == tuple(sample.gains())


def _reaction_from_motion(cm: object, log: object, k: int) -> np.ndarray:
    """N, the floor's reaction at tick k from the logged motion alone: m (a_G - g), a_G the central
    difference of the COM velocity J_com q_dot over the neighbouring ticks."""
    t, q, qd = log.t, log.q, log.qd  # type: ignore[attr-defined]
    v = [cm.terms(q[i], qd[i]).jcom @ qd[i] for i in (k - 1, k + 1)]  # type: ignore[attr-defined]
    a = (v[1] - v[0]) / (t[k + 1] - t[k - 1])
    return cm.mass * (a - cm.gravity_vector)  # type: ignore[attr-defined]


@pytest.mark.parametrize("plant_error", ["gain", "friction", "links"])
def test_the_reaction_is_the_plants_when_the_plant_differs(model: RobotModel, sample: PlantDescription,
                                                           plant_error: str) -> None:
    """The slip and lift-off tests read the floor reaction: on a plant that differs from the law's
    model it must be what the plant does, not what the law predicted. Checked against a second
    computation, the finite difference of the COM velocity along the run (the central difference's
    error is O(T^2 jerk): under 1 % of the reaction here), where the law's prediction is off by more."""
    ctrl_cm = model.case_model("A")
    cfg = SimConfig(duration=0.3, mu=100.0)
    plant_cm = ctrl_cm
    if plant_error == "gain":
        cfg = replace(cfg, torque_gain=(1.2, 0.8))
    elif plant_error == "friction":
        cfg = replace(cfg, joint_friction=tuple((j, 0.1, 0.05) for j, _c, _v in FRICTION))
    else:
        plant_cm = sample.robot_model().case_model("A")
    ctrl = SwitchingController(ctrl_cm, ControlParams())
    sim = RollingSimulator(plant_cm, ctrl, cfg)
    assert not sim.predicts_plant()
    log = sim.run(*sim.project(PAPER_Q0, PAPER_QD0))
    assert len(log.t) > 100
    worst_sim = worst_law = 0.0
    for k in range(5, len(log.t) - 1, 10):
        ref = _reaction_from_motion(plant_cm, log, k)
        scale = float(np.linalg.norm(ref))
        worst_sim = max(worst_sim, float(np.linalg.norm(log.reaction[k] - ref)) / scale)
        pred = SwitchingController(ctrl_cm, ControlParams())
        pred.reset()
        qdd = pred.step(log.t[k], log.q[k], log.qd[k]).qdd  # the law's own prediction, latch aside
        terms = plant_cm.terms(log.q[k], log.qd[k])
        law_r = plant_cm.mass * (terms.jcom @ qdd + terms.com_drift - plant_cm.gravity_vector)
        worst_law = max(worst_law, float(np.linalg.norm(law_r - ref)) / scale)
    assert worst_sim < 0.01, worst_sim
    assert worst_law > 3 * worst_sim, (worst_law, worst_sim)  # the check tells the two apart


def test_single_step_csv_has_the_motor_torques_the_law_sent(model: RobotModel, tmp_path: Path) -> None:
    cm = model.case_model("B")  # the coupling joint is a motor: tau1..tau4 are not the motors' torques
    sim = RollingSimulator(cm, SwitchingController(cm, ControlParams()), SimConfig(duration=0.2))
    log = sim.run(*sim.project(PAPER_Q0, PAPER_QD0))
    path = tmp_path / "b.csv"
    write_csv(log, str(path))
    rows = list(csv.DictReader(path.open()))
    sent = np.array([[float(r[c]) for c in MOTOR_TORQUE_COLUMNS] for r in rows])
    np.testing.assert_allclose(sent, np.asarray(log.torque), rtol=1e-8, atol=1e-12)
    gen = np.array([[float(r[f"tau{i}"]) for i in range(1, 5)] for r in rows])
    np.testing.assert_allclose(gen, np.asarray(log.tau_model)[:, :4], rtol=1e-8, atol=1e-12)
    # in case B the right motor is the loop's fifth joint: its torque enters every coordinate's force,
    # so tau2 (theta2 is the left motor's joint) is not the left motor's torque, and no column is it
    assert cm.case.joints[1] == "left_motor_joint" and cm.case.joints[4] == "right_motor_joint"
    assert np.max(np.abs(gen[:, 1] - sent[:, 0])) > 0.1
    assert np.all(np.abs(np.abs(gen[:, :, None]) - np.abs(sent[:, None, :])).max(axis=0)[:, 0] > 0.1)
    np.testing.assert_allclose(gen, sent @ cm.torque_columns[:4].T, rtol=1e-8, atol=1e-9)


def test_multistep_csv_motor_torques_and_the_report_use_the_motors(model: RobotModel, tmp_path: Path) -> None:
    gain = (1.05, 0.95)
    config = SimConfig(rate_hz=500.0, duration=3.0, mu=0.6, torque_gain=gain)
    result = roll(model, "A", PAPER_Q0, PAPER_QD0, 2, config, lambda c: ControlParams(kappa=0.8 if c == "A" else 0.5))
    assert result.landings >= 1 and result.segments[1].case == "B"
    path = tmp_path / "m.csv"
    write_multistep_csv(result, path, torque_gain=gain)
    rows = list(csv.DictReader(path.open()))
    sent = np.vstack([np.asarray(s.log.torque) for s in result.segments]) * np.asarray(gain)
    got = np.array([[float(r[c]) for c in MOTOR_TORQUE_COLUMNS] for r in rows])
    np.testing.assert_allclose(got, sent, rtol=1e-8, atol=1e-12)
    for s, seg in zip(result.steps, result.segments, strict=True):
        assert s.peak_torque == pytest.approx(float(np.max(np.abs(np.asarray(seg.log.torque) * gain))), rel=1e-12)


def test_roll_separates_plant_and_model(model: RobotModel, sample: PlantDescription) -> None:
    law = (lambda case: ControlParams(kappa=0.8 if case == "A" else 0.5))  # noqa: E731
    config = SimConfig(rate_hz=500.0, duration=3.0, mu=0.6)
    same = roll(model, "A", PAPER_Q0, PAPER_QD0, 2, config, law)
    explicit = run_roll(RollSpec(model, "A", PAPER_Q0, PAPER_QD0, 2, config, law, plant_model=model))
    assert [s.end for s in same.steps] == [s.end for s in explicit.steps]
    assert np.array_equal(np.asarray(same.segments[-1].log.q), np.asarray(explicit.segments[-1].log.q))
    prm = sample.robot_model()
    q0 = PAPER_Q0.copy()
    from fivebar_ros.model import kinematics as kin

    q0[:4] = kin.project_to_closure(q0[:4], prm.case_model("A").lengths, tol=1e-11)
    other = roll(model, "A", q0, PAPER_QD0, 2, plant_config(config, sample), law, plant_model=prm)
    assert other.mass == pytest.approx(prm.robot.total_mass) and other.mass != same.mass
    assert other.segments[0].model is prm.case_model("A")  # the plant's model integrates
    assert not np.allclose(np.asarray(other.segments[0].log.phi_g[:50]), np.asarray(same.segments[0].log.phi_g[:50]))
    for bad, match in (({"steps": 0}, "steps=0"), ({"tick_phase": 0.5}, "tick_phase"),
                       ({"start_resting": True, "start_released": True}, "either")):
        with pytest.raises(ConfigError, match=match):
            run_roll(replace(RollSpec(model, "A", PAPER_Q0, PAPER_QD0, 1, config), **bad))


def test_a_written_plant_reruns_bit_for_bit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    base = ["--duration", "0.3"]
    assert sim_main([*base, "--uncertainty", UNCERTAINTY, "--sample", "5", "--seed", "2",
                     "--write-plant", str(tmp_path / "plant"), "--csv", str(a)]) == 0
    assert sim_main([*base, "--plant-config", str(tmp_path / "plant"), "--csv", str(b)]) == 0
    assert a.read_text() == b.read_text()
    assert sim_main([*base, "--csv", str(tmp_path / "n.csv")]) == 0
    assert (tmp_path / "n.csv").read_text() != a.read_text()  # the nominal plant rolls otherwise
    capsys.readouterr()


@pytest.mark.parametrize(("argv", "named"), [
    (["--uncertainty", UNCERTAINTY], "go together"),
    (["--sample", "1"], "go together"),
    (["--plant-config", "/nonexistent/plant"], "does not exist"),
    (["--uncertainty", UNCERTAINTY, "--sample", "1", "--set", "gentle"], "no set 'gentle'"),
    (["--uncertainty", UNCERTAINTY, "--sample", "-1"], "sample index"),
    (["--plant-config", ".", "--uncertainty", UNCERTAINTY, "--sample", "1"], "use one"),
])
def test_bad_plant_flags_exit_2_and_write_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  argv: list[str], named: str) -> None:
    out = tmp_path / "run.csv"
    assert sim_main([*argv, "--csv", str(out), "--write-plant", str(tmp_path / "p")]) == 2
    assert named in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "p").exists()


def test_mujoco_plant_takes_the_gain_and_the_friction(model: RobotModel) -> None:
    from fivebar_ros.sim.mujoco_model import coupling_rate_signs
    from fivebar_ros.sim.mujoco_plant import MujocoPlant

    assert coupling_rate_signs(model.robot) == {"left_base_joint": -1.0, "left_motor_joint": -1.0,
                                                "right_base_joint": 1.0, "right_motor_joint": 1.0}
    plant = MujocoPlant(model, "A", torque_gain=(1.2, 0.8))
    plant.hold(np.array([1.0, 1.0]))
    m = plant.model
    dofs = [m.jnt_dofadr[m.joint(j).id] for j in model.robot.actuated_joints]
    # the joint gets gear x ctrl (the actuator's own force is the ctrl sent)
    np.testing.assert_allclose(plant.data.qfrc_actuator[dofs], [1.2, 0.8], rtol=1e-12)
    qd0 = np.array([1.5, -1.0, 0.8, -0.6, 1.2])
    runs = {}
    for name, fr in (("free", ()), ("friction", FRICTION)):
        p = MujocoPlant(model, "A", qd0=qd0, joint_friction=fr)
        e0 = sum(p.energy())
        p.step(np.zeros(2), 0.05)
        runs[name] = sum(p.energy()) - e0
    # the friction's loss: the same friction on the pinned plant over the same 50 ms
    sim = RollingSimulator(model.case_model("A"), None, SimConfig(duration=0.05, mu=100.0, joint_friction=FRICTION))
    log = sim.run(*sim.project(PAPER_Q0, qd0))
    pinned = log.energy[-1] - log.energy[0]
    assert runs["friction"] - runs["free"] == pytest.approx(pinned, rel=0.1)
    assert pinned < -1e-3


def test_mujoco_from_description_uses_the_plant(sample: PlantDescription) -> None:
    from fivebar_ros.sim.mujoco_plant import MujocoPlant

    q0 = PAPER_Q0.copy()
    from fivebar_ros.model import kinematics as kin

    q0[:4] = kin.project_to_closure(q0[:4], sample.robot_model().case_model("A").lengths, tol=1e-11)
    plant = MujocoPlant.from_description(sample, "A", q0=q0)
    assert plant.params.mu == sample.mu
    assert plant.robot_model.robot == sample.robot
    np.testing.assert_array_equal(plant.torque_gain, sample.gains())
    assert plant._friction is not None and len(plant._friction[1]) == 5


def test_fivebar_sim_steps_on_mujoco_runs_mujoco(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    pinned, muj = tmp_path / "p.csv", tmp_path / "m.csv"
    args = ["--steps", "1", "--rate", "1000", "--duration", "1.5"]
    assert sim_main([*args, "--csv", str(pinned)]) == 0
    out_p = capsys.readouterr().out
    assert sim_main([*args, "--plant", "mujoco", "--csv", str(muj)]) == 0
    out_m = capsys.readouterr().out
    assert "1 landing(s)" in out_p and "1 landing(s)" in out_m
    assert out_p != out_m  # the table is MuJoCo's, not the pinned plant's
    rows_p = list(csv.DictReader(pinned.open()))
    rows_m = list(csv.DictReader(muj.open()))
    # the same law on two plants: phi_G agrees to the MuJoCo plant's bound (docs/mujoco.md) early on
    for rp, rm in zip(rows_p[:200], rows_m[:200], strict=True):
        assert abs(float(rp["phi_g"]) - float(rm["phi_g"])) < math.radians(0.5)
    assert rows_m[-1]["event"] == "landed"
    assert sim_main([*args, "--plant", "mujoco", "--tick-phase", "0.0"]) == 2
    assert "tick-phase" in capsys.readouterr().err


def test_nominal_description_is_the_default_plant(model: RobotModel) -> None:
    nominal = PlantDescription.nominal()
    assert plant_config(SimConfig(), nominal) == SimConfig()
    assert JointFriction().is_zero


def test_the_mock_drivers_plant_takes_the_gain_and_the_friction(model: RobotModel, sample: PlantDescription) -> None:
    from fivebar_ros.sim.plant import RollingPlant

    # the mock's plant against the simulator's physics step, with the same gain and friction
    gain = (1.07, 0.94)
    plant = RollingPlant(model, "A", torque_gain=gain, joint_friction=FRICTION)
    sim = RollingSimulator(model.case_model("A"), None, SimConfig(torque_gain=gain, joint_friction=FRICTION))
    q, qd = plant.q.copy(), plant.qd.copy()
    tau = np.array([1.0, -0.5])
    plant.step(tau, 1e-3)
    qn, qdn = sim.advance(q, qd, sim.generalized(tau), 1e-3)
    assert np.array_equal(plant.q, qn) and np.array_equal(plant.qd, qdn)
    nominal = RollingPlant(model, "A")
    nominal.step(tau, 1e-3)
    assert not np.array_equal(nominal.qd, plant.qd)
    q0 = PAPER_Q0.copy()
    from fivebar_ros.model import kinematics as kin

    q0[:4] = kin.project_to_closure(q0[:4], sample.robot_model().case_model("A").lengths, tol=1e-11)
    p = RollingPlant.from_description(sample, "A", q0=q0)
    assert p.robot_model.robot == sample.robot and p._sim.config.torque_gain == tuple(sample.gains())


class _Recording(SwitchingController):
    """The law, recording the state it is given at each tick (s, rad, rad/s)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.seen: list[np.ndarray] = []

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, terms: object = None) -> object:  # type: ignore[override]
        self.seen.append(np.array(q))
        return super().step(t, q, qd, terms)  # type: ignore[arg-type]


def _delayed_run(model: RobotModel, **latency: float) -> tuple[_Recording, object]:
    cm = model.case_model("A")
    law = _Recording(cm, ControlParams())
    sim = RollingSimulator(cm, law, SimConfig(duration=0.1, mu=100.0, **latency))  # type: ignore[arg-type]
    return law, sim.run(*sim.project(PAPER_Q0, PAPER_QD0))


def test_a_sensor_latency_gives_the_law_an_older_state(model: RobotModel) -> None:
    """4 ms at 500 Hz: the law reads the state of two ticks before (the start before that, the robot
    held at its start state); with 2 ms of jitter it reads one two or three ticks old, never newer
    than the one it read before."""
    law, log = _delayed_run(model, sensor_latency=0.004)
    n = len(log.t)  # type: ignore[attr-defined]
    assert n > 40
    for k in range(n):
        np.testing.assert_array_equal(law.seen[k], log.q[max(0, k - 2)])  # type: ignore[attr-defined]
    law, log = _delayed_run(model, sensor_latency=0.004, latency_jitter=0.002)
    index = {tuple(q): i for i, q in enumerate(log.q)}  # type: ignore[attr-defined]
    ages = [k - index[tuple(q)] for k, q in enumerate(law.seen)]
    ticks = [index[tuple(q)] for q in law.seen]
    assert set(ages[3:]) <= {2, 3} and {2, 3} <= set(ages)
    assert all(b >= a for a, b in zip(ticks, ticks[1:], strict=False))


def test_a_command_latency_gives_the_joints_an_older_command(model: RobotModel) -> None:
    """3 ms at 500 Hz: at a tick the joints get the command of two ticks before (due at 1 ms after
    the last tick; the first command before that); the law sends what it would without latency at
    the state it reads, and the run differs from the undelayed one."""
    law, log = _delayed_run(model, command_latency=0.003)
    _, plain = _delayed_run(model)
    cm = model.case_model("A")
    torque, tau = log.torque, log.tau_model  # type: ignore[attr-defined]
    for k in range(2, len(torque)):
        np.testing.assert_array_equal(tau[k], cm.torque_columns @ torque[k - 2])
    np.testing.assert_array_equal(tau[0], cm.torque_columns @ torque[0])
    assert np.max(np.abs(np.array(log.q[-1]) - np.array(plain.q[-1]))) > 1e-6  # type: ignore[attr-defined]


@pytest.mark.parametrize("field", ["sensor_latency", "command_latency", "latency_jitter"])
@pytest.mark.parametrize("value", [-0.001, 0.5, math.nan])
def test_bad_latency_is_refused_naming_it(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        SimConfig(**{field: value}).validate()  # type: ignore[arg-type]


def test_plant_config_takes_the_latencies_only_when_asked(sample: PlantDescription) -> None:
    assert sample.sensor_latency > 0 and sample.command_latency > 0
    plain, late = plant_config(SimConfig(), sample), plant_config(SimConfig(), sample, latency=True)
    assert (plain.sensor_latency, plain.command_latency, plain.latency_jitter) == (0.0, 0.0, 0.0)
    assert (late.sensor_latency, late.command_latency, late.latency_jitter) == (
        sample.sensor_latency, sample.command_latency, sample.latency_jitter)
