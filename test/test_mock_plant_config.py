"""The mock driver's ``plant_config``: a simulated robot that differs from the controller's model.

A plant directory (fivebar_ros.model.plant_description: robot.yaml and plant.yaml) gives the plant its
own rigid body and its sensor and actuator errors. Checked through the ROS-free core
(fivebar_ros.sim.mock_robot.MockRobot) against a nominal robot run beside it on the same synthetic
clock and seed, and once through the node on simulated time (lockstep, this test answering every
sample as the controller would): the encoder offset shows in joint_states, the torque gain in the
measured effort.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.model.plant_description import JointFriction, PlantDescription, write_plant_dir
from fivebar_ros.sim.mock_robot import MockRobot, MockRobotSettings
from fivebar_ros.sim.plant import RollingPlant
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0

T0 = 1_000_000_000  # ns, the first tick
PERIOD = 2_000_000  # ns, 500 Hz
ACTUATED = ("left_motor_joint", "right_motor_joint")
ENCODERS = ("left_base_joint", "left_motor_joint", "right_base_joint", "right_motor_joint")
OFFSET = 0.004  # rad, left_base_joint's encoder zero
GAIN = 1.1  # left_motor_joint's torque gain
NAMESPACE = "plant_config_test"  # the in-process node tests' topics


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load()


def settings(**kw: Any) -> MockRobotSettings:
    """Sec. 4.1's start, noise-free, no quantisation (exact comparisons), released at the first step."""
    base = MockRobotSettings(q0=tuple(PAPER_Q0), qd0=tuple(PAPER_QD0), encoder_counts=0, gyro_noise_density=0.0,
                             gyro_bias=0.0, start_delay=0.0)
    return replace(base, **kw)


def plant_dir(path: Path, model: RobotModel, heavier: float = 1.0, **errors: Any) -> str:
    """A plant directory: the nominal robot, its base link ``heavier`` times as heavy, plus ``errors``."""
    robot = model.robot
    if heavier != 1.0:
        base = robot.links["base_link"]
        robot = replace(robot, links={**robot.links, "base_link": replace(base, mass=base.mass * heavier)})
    write_plant_dir(PlantDescription(robot=robot, **errors), path)
    return str(path)


def pair(model: RobotModel, config: str, **kw: Any) -> tuple[MockRobot, MockRobot]:
    """A nominal robot and one with ``config``, both enabled and started at T0."""
    out = []
    for pc in ("", config):
        robot = MockRobot(model, settings(plant_config=pc, **kw))
        robot.enable()
        robot.start(T0)
        out.append(robot)
    return out[0], out[1]


def run(robots: tuple[MockRobot, ...], ticks: int, command: tuple[float, float] = (0.5, -0.5)) -> list[list[Any]]:
    """Every robot through ``ticks`` lockstep ticks with the same command; the reads per robot."""
    reads: list[list[Any]] = [[] for _ in robots]
    for k in range(ticks):
        now = T0 + k * PERIOD
        for robot, log in zip(robots, reads, strict=True):
            log.append(robot.read(now))
            robot.write(ACTUATED, command, now, now)
            robot.step(now)
    return reads


def test_torque_gain_and_encoder_offset_through_the_core(model: RobotModel, tmp_path: Path) -> None:
    """The plant (nominal rigid body) with a torque gain and an encoder offset, commanded (0.5, -0.5),
    against a nominal robot commanded (GAIN * 0.5, -0.5): the same trajectory bit for bit (the gain
    is applied to the joint, nothing else); the measured effort is the joint's torque; the encoders
    read the same but left_base_joint OFFSET more (wrapped)."""
    config = plant_dir(tmp_path / "p", model, torque_gain={"left_motor_joint": GAIN},
                       encoder_offset={"left_base_joint": OFFSET})
    plant = MockRobot(model, settings(plant_config=config))
    direct = MockRobot(model, settings())
    for robot in (plant, direct):
        robot.enable()
        robot.start(T0)
    (reads_p,) = run((plant,), 60)
    (reads_d,) = run((direct,), 60, command=(GAIN * 0.5, -0.5))
    assert np.array_equal(plant.plant.q, direct.plant.q) and plant.plant.t > 0.1
    assert abs(plant.plant.qd[4]) > 0.1  # (rolling)
    assert plant.applied.tolist() == [GAIN * 0.5, -0.5] and plant.commanded.tolist() == [0.5, -0.5]
    for k in (1, 30, 59):  # (read 0 is before the first command)
        p, d = reads_p[k].joints, reads_d[k].joints
        assert p.effort == d.effort == (0.0, GAIN * 0.5, 0.0, -0.5)
        diff = np.asarray(p.position) - np.asarray(d.position)
        wrapped = (diff + math.pi) % (2 * math.pi) - math.pi
        assert wrapped == pytest.approx([OFFSET, 0.0, 0.0, 0.0], abs=1e-12)
        assert p.velocity == d.velocity


def test_encoder_offset_and_gyro_scale_exact(model: RobotModel, tmp_path: Path) -> None:
    """On a held plant (frozen: exactly the initial pose) the offset is the only difference in the
    encoders; released, the gyro reads scale * true rate + bias exactly (no noise)."""
    config = plant_dir(tmp_path / "p", model, encoder_offset={"left_base_joint": OFFSET}, gyro_bias=0.001,
                       gyro_scale=1.02)
    nominal = MockRobot(model, settings())
    plant = MockRobot(model, settings(plant_config=config))
    n, p = nominal.read(T0), plant.read(T0)
    diff = np.asarray(p.joints.position) - np.asarray(n.joints.position)
    wrapped = (diff + math.pi) % (2 * math.pi) - math.pi
    assert wrapped == pytest.approx([OFFSET, 0.0, 0.0, 0.0], abs=1e-12)
    assert p.gyro.rate == 0.001 and n.gyro.rate == 0.0  # frozen: bias only
    for robot in (nominal, plant):
        robot.enable()
        robot.start(T0)
        robot.step(T0)
    rate = plant.plant.sensors().gyro_rate
    assert plant.read(T0 + PERIOD).gyro.rate == pytest.approx(1.02 * rate + 0.001, abs=1e-15)
    assert nominal.read(T0 + PERIOD).gyro.rate == rate


def test_calibrated_encoder_offsets_and_gyro_scale_cancel_the_plants(model: RobotModel, tmp_path: Path) -> None:
    """encoder_offsets and gyro_scale, the calibration's results applied to each reading as the CAN
    driver's device table applies its offsets and scale: with the negated zeros of a plant whose four
    encoders are off and the scale of its gyro 2 % high, the readings are the nominal robot's (1e-12,
    no quantisation or noise), held and rolling; set live (update) they apply at the next reading; a
    wrong length, an offset beyond 0.5 rad or a scale outside [0.5, 2] is refused naming it."""
    zeros = {"left_base_joint": 0.004, "left_motor_joint": -0.003, "right_motor_joint": 0.002,
             "right_base_joint": -0.005}
    config = plant_dir(tmp_path / "p", model, encoder_offset=zeros, gyro_scale=1.02)
    fix = tuple(-zeros[j] for j in model.robot.encoder_joints)
    nominal = MockRobot(model, settings())
    plant = MockRobot(model, settings(plant_config=config))
    off = np.asarray(plant.read(T0).joints.position) - np.asarray(nominal.read(T0).joints.position)
    assert off == pytest.approx([-v for v in fix], abs=1e-12)
    plant.update(encoder_offsets=fix, gyro_scale=1.02)
    assert plant.read(T0).joints.position == pytest.approx(nominal.read(T0).joints.position, abs=1e-12)
    for robot in (nominal, plant):
        robot.enable()
        robot.start(T0)
        robot.step(T0)
    for k in range(1, 6):
        now = T0 + k * PERIOD
        p, n = plant.read(now), nominal.read(now)
        assert p.joints.position == pytest.approx(n.joints.position, abs=1e-12)
        assert p.gyro.rate == pytest.approx(n.gyro.rate, abs=1e-12) and abs(n.gyro.rate) > 0.5
        for robot in (nominal, plant):
            robot.write(ACTUATED, (0.5, -0.5), now, now)
            robot.step(now)
    for bad in ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.6)):
        with pytest.raises(ConfigError, match="encoder_offsets"):
            plant.update(encoder_offsets=bad)
    for scale in (0.0, 2.5, math.nan):
        with pytest.raises(ConfigError, match="gyro_scale"):
            plant.update(gyro_scale=scale)
    assert plant.settings.gyro_scale == 1.02  # a refused set changes nothing


@pytest.mark.parametrize("latency", [0.0, 0.004], ids=["no latency", "command latency 4 ms"])
def test_calibrated_torque_gains_cancel_the_plants(model: RobotModel, tmp_path: Path, latency: float) -> None:
    """torque_gains, the identification's result applied as the CAN driver's device table applies its
    torque_gain: each command divided by it, each motor's own reading multiplied by it. With the
    gains of a plant whose motors are 10 % strong and 8 % weak, commanded (0.5, -0.5), the joints get
    (0.5, -0.5) and the trajectory is the nominal robot's bit for bit to round-off (also when the
    command reaches the motors a latency late: the delayed torque is the divided one); the
    motor-reported effort is the joints' torque again; a wrong length or a gain outside [0.5, 2] is
    refused."""
    gains = {"left_motor_joint": 1.1, "right_motor_joint": 0.92}
    config = plant_dir(tmp_path / "p", model, torque_gain=gains, command_latency=latency)
    fix = tuple(gains[j] for j in model.robot.actuated_joints)
    plant = MockRobot(model, settings(plant_config=config, effort_feedback="motor", torque_gains=fix))
    nominal = MockRobot(model, settings(plant_config=plant_dir(tmp_path / "n", model, command_latency=latency)))
    for robot in (plant, nominal):
        robot.enable()
        robot.start(T0)
    reads_p, reads_n = run((plant, nominal), 60)
    assert plant.applied == pytest.approx([0.5, -0.5], abs=1e-12) and plant.motor_torque == pytest.approx(
        [0.5 / fix[0], -0.5 / fix[1]], abs=1e-12)
    assert plant.plant.q == pytest.approx(nominal.plant.q, abs=1e-9) and abs(plant.plant.qd[4]) > 0.1
    assert reads_p[30].joints.effort == pytest.approx(reads_n[30].joints.effort, abs=1e-12)
    for bad in ((1.0,), (1.0, 2.5), (math.nan, 1.0)):
        with pytest.raises(ConfigError, match="torque_gains"):
            plant.update(torque_gains=bad)
    assert plant.settings.torque_gains == fix  # a refused set changes nothing


def test_the_plants_rigid_body_drives_the_dynamics(model: RobotModel, tmp_path: Path) -> None:
    """A base link 10 % heavier: the plant follows a RollingPlant of the plant's own model (1e-12),
    and differs from the nominal plant (the controller's model) by far more."""
    config = plant_dir(tmp_path / "p", model, heavier=1.1)
    nominal, plant = pair(model, config)
    run((nominal, plant), 100, command=(0.0, 0.0))
    desc = PlantDescription.from_dir(config)
    ref = RollingPlant(desc.robot_model(), "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    ref.step(np.zeros(2), plant.plant.t)
    assert np.allclose(plant.plant.q, ref.q, atol=1e-12)
    assert np.max(np.abs(plant.plant.q - nominal.plant.q)) > 1e-4
    assert plant.plant_model is not model and nominal.plant_model is model


def test_command_latency_delays_the_torque(model: RobotModel, tmp_path: Path) -> None:
    """command latency 4 ms = 2 periods: the joint torque is the command of two ticks before (zero
    before that); the sensor latency 2 ms adds to the setting's 2 ms: samples 2 ticks old."""
    config = plant_dir(tmp_path / "p", model, command_latency=0.004, sensor_latency=0.002)
    robot = MockRobot(model, settings(plant_config=config, sensor_latency=0.002))
    robot.enable()
    robot.start(T0)
    applied, reads = [], []
    for k in range(8):
        now = T0 + k * PERIOD
        reads.append(robot.read(now))
        robot.write(ACTUATED, (0.1 * k, 0.0), now, now)
        robot.step(now)
        applied.append(robot.applied[0])
    assert applied == pytest.approx([0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert [r.joints is None for r in reads] == [True, True] + [False] * 6
    assert reads[5].joints.effort[1] == pytest.approx(applied[2])  # measured 2 ticks earlier


def test_latency_jitter_never_drops_a_command_or_a_sample(model: RobotModel, tmp_path: Path) -> None:
    """Latencies of 4.5 ms (command) and 2.5 ms (sensor) with 2 ms of jitter (a draw per read and per
    actuation) at 1 kHz, the plans' rate (a draw is often longer than the last, by up to two ticks,
    and then finds the newest arrived command younger than itself): once the first command has
    reached the joints and the first sample has been published, every tick applies the newest
    command that has arrived (never zero, never an older one) and publishes a sample."""
    config = plant_dir(tmp_path / "p", model, command_latency=0.0045, sensor_latency=0.0025, latency_jitter=0.002)
    robot = MockRobot(model, settings(plant_config=config, sensor_latency=0.0, publish_rate_hz=1000.0))
    period = 1_000_000
    robot.enable()
    robot.start(T0)
    applied, published = [], []
    for k in range(300):
        now = T0 + k * period
        published.append(robot.read(now).joints is not None)
        robot.write(ACTUATED, (1.0 + 0.01 * k, 0.0), now, now)  # a command that grows every tick
        robot.step(now)
        applied.append(float(robot.applied[0]))
    first = next(i for i, a in enumerate(applied) if a != 0.0)
    assert first <= 7  # 4.5-6.5 ms
    after = applied[first:]
    assert all(a > 0.0 for a in after)  # never zero once a command has arrived
    assert all(b >= a for a, b in zip(after, after[1:], strict=False))  # the newest arrived, never older
    delays = [first + i - round((a - 1.0) / 0.01) for i, a in enumerate(after)]
    assert set(delays) <= {5, 6, 7}  # 4.5-6.5 ms of command latency at 1 ms ticks
    first_sample = published.index(True)
    assert first_sample <= 5 and all(published[first_sample:])  # a sample at every tick once one is out


def test_joint_friction_dissipates_what_it_should(model: RobotModel, tmp_path: Path) -> None:
    """Viscous friction c on both motor joints and the left base joint (pinned plant), no motor
    torque, 0.08 s rolling (it falls back at 0.18 s): the plant's energy (the case model's kinetic +
    potential) falls by the friction's work, the integral of c w^2 over those joints' rates (the
    encoders' true rates; trapezoid over the ticks: 1 %), while the frictionless plant keeps its
    energy (1e-6 J)."""
    c = 0.05
    joints = ("left_base_joint", "left_motor_joint", "right_motor_joint")
    config = plant_dir(tmp_path / "p", model, friction={j: JointFriction(0.0, c) for j in joints})
    nominal = MockRobot(model, settings())
    plant = MockRobot(model, settings(plant_config=config))
    energy: dict[str, list[float]] = {"n": [], "p": []}
    power = []
    for robot in (nominal, plant):
        robot.enable()
        robot.start(T0)
        robot.step(T0)  # the release, half a tick in
    index = [ENCODERS.index(j) for j in joints]
    for k in range(1, 41):
        now = T0 + k * PERIOD
        w = plant.plant.sensors().velocity  # (the joints' rates, at the energy's instant)
        power.append(c * sum(w[i] ** 2 for i in index))
        for name, robot in (("n", nominal), ("p", plant)):
            energy[name].append(sum(robot.plant.case_model.energy(robot.plant.q, robot.plant.qd)))
            robot.write(ACTUATED, (0.0, 0.0), now, now)
            assert robot.step(now) == []  # (no contact event: a conservative plant without friction)
    work = float(np.trapezoid(power, dx=PERIOD * 1e-9))
    lost = energy["p"][0] - energy["p"][-1]
    assert abs(energy["n"][-1] - energy["n"][0]) < 1e-6
    assert work > 1e-3 and lost == pytest.approx(work, rel=0.01)


def test_mujoco_plant_of_the_description(model: RobotModel, tmp_path: Path) -> None:
    """plant mujoco with a plant directory: the MuJoCo plant of the description (its rigid body: the
    total mass; the floor's mu); its torque gain is the motor's (the robot gives it the commanded
    torque): commanded (0.5, -0.5) with a left gain 1.1 follows a gain-free plant commanded
    (0.55, -0.5) (1e-12), and reports the joint torque as effort; joint friction slows it."""
    pytest.importorskip("mujoco")
    import mujoco

    gain = plant_dir(tmp_path / "g", model, heavier=1.1, mu=0.55, torque_gain={"left_motor_joint": GAIN})
    same = plant_dir(tmp_path / "s", model, heavier=1.1, mu=0.55)
    rough = plant_dir(tmp_path / "r", model, heavier=1.1, mu=0.55,
                      friction={"left_motor_joint": JointFriction(0.0, 0.1), "coupling_joint": JointFriction(0.0, 0.1)})
    robots = {}
    for name, pc in (("gain", gain), ("same", same), ("rough", rough), ("nominal", "")):
        r = MockRobot(model, settings(plant="mujoco", plant_config=pc))
        r.enable()
        r.start(T0)
        robots[name] = r
    m = robots["gain"].plant.model  # type: ignore[attr-defined]
    extra = 0.1 * model.robot.links["base_link"].mass
    assert mujoco.mj_getTotalmass(m) == pytest.approx(mujoco.mj_getTotalmass(robots["nominal"].plant.model) + extra)  # type: ignore[attr-defined]
    assert robots["gain"].plant.params.mu == 0.55  # type: ignore[attr-defined]
    (reads_g,) = run((robots["gain"],), 30)
    (reads_s,) = run((robots["same"],), 30, command=(GAIN * 0.5, -0.5))
    run((robots["rough"],), 30, command=(GAIN * 0.5, -0.5))
    q_g, q_s = robots["gain"].plant.physical()[0], robots["same"].plant.physical()[0]
    assert np.allclose(q_g, q_s, atol=1e-12)
    assert reads_g[-1].joints.effort == reads_s[-1].joints.effort == (0.0, GAIN * 0.5, 0.0, -0.5)
    kinetic = {n: robots[n].plant.energy()[0] for n in ("same", "rough")}  # type: ignore[attr-defined]
    assert 0.0 < kinetic["rough"] < kinetic["same"]


def test_mujoco_plant_of_a_sampled_robot_starts_on_its_own_loop(model: RobotModel, tmp_path: Path) -> None:
    """plant mujoco with a sample of the realistic set (link lengths off by up to 0.5 mm): the
    initial shape, which closes the model's loop, is put on the plant's loop as the pinned plant puts
    it (the MuJoCo plant refuses a shape that does not close its loop), at the release as well; both
    plants start from the same state."""
    pytest.importorskip("mujoco")
    from fivebar_ros.model import kinematics as kin
    from fivebar_ros.model.plant_description import UncertaintySet, write_plant_dir

    desc = UncertaintySet.from_yaml().sample(0, 0)
    pc = str(write_plant_dir(desc, tmp_path / "s0"))
    lengths = desc.robot_model().case_model("A").lengths
    q0 = np.asarray(settings().q0, dtype=float)
    assert float(np.hypot(*kin.closure_residual(q0[:4], lengths))) > 1e-4  # m: the model's shape is open on it
    mj = MockRobot(model, settings(plant="mujoco", plant_config=pc))
    pinned = MockRobot(model, settings(plant_config=pc))
    for robot in (mj, pinned):
        robot.enable()
        robot.start(T0)
        robot.step(T0)  # the release, half a tick in
    assert not mj.frozen and not mj.fault
    q = pinned.plant.q
    assert float(np.hypot(*kin.closure_residual(q[:4], lengths))) < 1e-9
    np.testing.assert_allclose(mj.plant.physical()[0], pinned.plant.physical()[0], atol=1e-4)


def test_bad_plant_config_is_refused_naming_it(model: RobotModel, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="nowhere"):
        MockRobot(model, settings(plant_config=str(tmp_path / "nowhere")))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "plant.yaml").write_text("motors:\n  left_motor_joint:\n    torque_gain: -1.0\n")
    with pytest.raises(ConfigError, match="torque_gain"):
        MockRobot(model, settings(plant_config=str(bad)))


# -- the node on simulated time -----------------------------------------------------------------
def _lockstep_node(overrides: dict[str, Any], n: int) -> tuple[dict[int, Any], dict[int, Any]]:
    """The mock driver node in this process, lockstep on simulated time with ``overrides``; this test
    answers each joint sample with (1.0, -1.0) (as the controller would, stamped like the sample) until
    ``n`` samples: (joint_states by stamp ns, ground truth by stamp ns)."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from fivebar_ros.msg import RollingState
    from fivebar_ros.nodes.mock_driver import MockDriverNode

    ctx = Context()
    rclpy.init(context=ctx)
    over = {"lockstep": True, "use_sim_time": True, "lockstep_timeout": 10.0, "autostart": False, **overrides}
    # a namespace of their own: nodes other tests of this process left in the domain cannot reach them
    mock = MockDriverNode(context=ctx, namespace=NAMESPACE,
                          parameter_overrides=[Parameter(k, value=v) for k, v in over.items()])
    test = rclpy.create_node("plant_config_test", namespace=NAMESPACE, context=ctx)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = test.create_publisher(JointState, "effort_command", qos)
    samples: dict[int, Any] = {}
    truth: dict[int, Any] = {}

    def stamp(msg: Any) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def answer(msg: JointState) -> None:
        samples.setdefault(stamp(msg), msg)  # (a re-sent first sample: the same answer again)
        cmd = JointState()
        cmd.header.stamp = msg.header.stamp
        cmd.name, cmd.effort = list(ACTUATED), [1.0, -1.0]
        pub.publish(cmd)

    test.create_subscription(JointState, "joint_states", answer, qos)
    test.create_subscription(RollingState, "mock_driver/ground_truth", lambda m: truth.setdefault(stamp(m), m), qos)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(mock)
    ex.add_node(test)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        mock.trigger_configure()
        deadline = time.monotonic() + 30.0  # (wall time only bounds a failure; nothing is decided on it)
        while pub.get_subscription_count() == 0 or test.count_publishers("joint_states") == 0:
            assert time.monotonic() < deadline, "the mock's endpoints did not appear"
            time.sleep(0.05)
        mock.trigger_activate()
        while len(samples) < n:
            assert time.monotonic() < deadline + 60.0, f"only {len(samples)} samples"
            time.sleep(0.05)
    finally:
        stop.set()  # the spin ends before the executor and the nodes go
        spinner.join(timeout=5.0)
        ex.shutdown()
        mock.destroy_node()
        test.destroy_node()
        ctx.try_shutdown()
    return samples, truth


def test_node_publishes_the_plants_offset_and_gain(model: RobotModel, tmp_path: Path) -> None:
    """plant_config with an encoder offset and a torque gain, through the node on simulated time:
    joint_states' left_base_joint is the ground truth's angle plus the offset (quantised), and the
    measured effort of left_motor_joint is GAIN * 1.0 from the tick after the first answer on."""
    config = plant_dir(tmp_path / "p", model, torque_gain={"left_motor_joint": GAIN},
                       encoder_offset={"left_base_joint": OFFSET})
    by_stamp, truth = _lockstep_node({"plant_config": config, "start_delay": 0.02, "gyro_noise_density": 0.0}, 40)
    stamps = sorted(by_stamp)
    assert np.all(np.diff(stamps) == PERIOD)
    res = 2 * math.pi / 4096
    checked = 0
    for st in stamps[1:]:
        js, gt = by_stamp[st], truth.get(st)
        names = list(js.name)
        assert js.effort[names.index("left_motor_joint")] == GAIN * 1.0
        assert js.effort[names.index("right_motor_joint")] == -1.0
        if gt is None:
            continue
        true_angle = float(gt.theta[1])  # in case A the left base joint is theta2 (docs/architecture.md)
        want = np.round((true_angle + OFFSET) / res) * res
        got = js.position[names.index("left_base_joint")]
        assert (got - want + math.pi) % (2 * math.pi) - math.pi == pytest.approx(0.0, abs=1e-9), st
        plain = np.round(true_angle / res) * res
        assert abs((got - plain + math.pi) % (2 * math.pi) - math.pi) > 0.5 * OFFSET  # the offset shows
        checked += 1
    assert checked > 20


def test_node_lockstep_starts_under_a_sensor_latency(model: RobotModel, tmp_path: Path) -> None:
    """A plant with a sensor latency of two periods: the first ticks have no sample old enough, and the
    lockstep start passes them instead of waiting for an answer nobody can give; the first sample is
    stamped two ticks after the first tick, then one per tick."""
    from fivebar_ros.sim.lockstep import LOCKSTEP_T0_NS

    config = plant_dir(tmp_path / "p", model, sensor_latency=0.004)
    by_stamp, _ = _lockstep_node({"plant_config": config, "start_delay": 0.02}, 30)
    stamps = sorted(by_stamp)
    assert stamps[0] == LOCKSTEP_T0_NS + 2 * PERIOD and np.all(np.diff(stamps) == PERIOD)
