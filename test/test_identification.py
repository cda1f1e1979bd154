"""Identification of the loop lying on a floor link: the regressor against inverse dynamics, the
fixed-base plant against the shared resting dynamics, the excitation's limits, and the whole chain
(design, 60 s of excitation on a plant of the realistic uncertainty set, identification) against
that plant's hidden parameters: total mass within 1 %, the loop's COM within 1 mm at any shape,
torque gains within 2 %, Coulomb friction within 0.02 N m, held-out torques within 5 % RMS.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from fivebar_ros.cli import identify as identify_cli
from fivebar_ros.errors import InputError
from fivebar_ros.identification.excitation import Limits, design, evaluate, motion
from fivebar_ros.identification.identify import EFFORT_DELAY_PERIODS, Settings, identify, identify_with_effort_delay, samples
from fivebar_ros.identification.loop import FixedLoop, inertial_vector, robot_from_inertial
from fivebar_ros.identification.plant import (FixedBaseSim, plant_model, run_excitation, sample_realistic,
                                              truth_from_description)
from fivebar_ros.identification.recording import Payload, Recording
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import PAPER_FROM_PIN, PIN_FROM_PAPER, RobotModel
from fivebar_ros.model.plant_description import UncertaintySet, write_plant_dir
from fivebar_ros.sim.multistep import rest_accelerations
from fivebar_ros.sim.simulator import RollingSimulator, SimConfig

THETA0 = np.radians(identify_cli.DEFAULT_THETA0_DEG)
PAYLOAD = Payload("left_distal_link", 0.3, (0.125, 0.0), 1e-4)


@pytest.fixture(scope="module")
def nominal() -> RobotModel:
    return RobotModel.load()


def _random_state(loop: FixedLoop, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed shape with admissible rates and accelerations."""
    while True:
        try:
            th = kin.solve_closure((rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi)), (0, 3), loop.lengths, 1)
            N = loop.null_space(th)
            break
        except (InputError, ValueError, Exception):  # noqa: BLE001 - no closure there: draw again
            continue
    thd = N @ rng.normal(size=2)
    P = kin.psi(th, loop.lengths)[:, :4]
    thdd = N @ rng.normal(size=2) - np.linalg.pinv(P) @ kin.psi_dot_qdot(th, thd, loop.lengths)
    return th, thd, thdd


@pytest.mark.parametrize("case", ["A", "B", "E_rev", "C"])
def test_regressor_is_inverse_dynamics_of_a_perturbed_plant(case: str) -> None:
    """Y(q, qd, qdd) pi equals Pinocchio's RNEA of the plant's own model (its lengths, masses, COMs,
    inertias) at random states: the map from the physical link parameters to each case's body frames."""
    truth = sample_realistic(3, seed=11)
    model = plant_model(truth.robot)
    loop = FixedLoop(model, case)
    pi = inertial_vector(truth.robot)
    rng = np.random.default_rng(5)
    for _ in range(10):
        th, thd, thdd = _random_state(loop, rng)
        q, v, a = (np.append(x, 0.0)[PIN_FROM_PAPER] for x in (th, thd, thdd))
        tau = pin.rnea(loop.model, loop.model.createData(), q, v, a)[PAPER_FROM_PIN]
        np.testing.assert_allclose(loop.inertial_regressor(th, thd, thdd) @ pi, tau, atol=1e-10)
    # the round trip robot -> parameters -> robot
    back = robot_from_inertial(truth.robot, pi)
    np.testing.assert_allclose(inertial_vector(back), pi, atol=1e-12)


def test_motor_rows_vanish_on_the_plants_own_motion(nominal: RobotModel) -> None:
    """The constrained forward dynamics (friction, gains) and the projected regressor are one model:
    N'(Y pi + F f) - u k = 0 at the simulator's accelerations."""
    truth = sample_realistic(1, seed=2)
    for case in ("A", "B"):
        sim = FixedBaseSim(truth.robot, truth.friction, truth.gains, case)
        rng = np.random.default_rng(1)
        for _ in range(5):
            th, thd, _ = _random_state(sim.loop, rng)
            u = rng.normal(size=2)
            thdd = sim.accelerations(th, thd, u)
            rows = sim.loop.motor_rows(th, thd, thdd, u)
            # the sim's Coulomb term is tanh-smoothed: compare where every joint turns well above it
            if np.all(np.abs(sim.loop.joint_rates(thd)) > 20 * sim.SMOOTH):
                assert np.max(np.abs(rows @ truth.params())) < 1e-6


def test_fixed_base_sim_matches_the_shared_resting_dynamics(nominal: RobotModel) -> None:
    """Without friction and with unit gains the fixed-base plant is sim.multistep's resting dynamics,
    and the floor's moment about the pivot is its floor force."""
    sim = FixedBaseSim(nominal.robot, np.zeros((5, 2)), np.ones(2), "A")
    rs = RollingSimulator(nominal.case_model("A"), None, SimConfig())
    rng = np.random.default_rng(3)
    for _ in range(5):
        th, thd, _ = _random_state(sim.loop, rng)
        u = rng.normal(size=2)
        mine = sim.accelerations(th, thd, u)
        shared, floor = rest_accelerations(rs, np.append(th, 0.0), np.append(thd, 0.0),
                                           nominal.case_model("A").torque_columns @ u)
        np.testing.assert_allclose(mine, shared[:4], rtol=1e-9, atol=1e-9)
        rc = sim.loop.reactions(inertial_vector(nominal.robot), th, thd, mine, u)
        assert rc.normal_far * float(sim.loop.lengths[2]) == pytest.approx(floor, rel=1e-9, abs=1e-9)
        # Newton for the whole robot: the vertical reactions carry the weight plus m a_G,y
        cm = nominal.case_model("A")
        q, v, a = (np.append(x, 0.0)[PIN_FROM_PAPER] for x in (th, thd, mine))
        pin.centerOfMass(cm.model, cm.data, q, v, a)
        weight = cm.mass * (cm.data.acom[0][1] + nominal.robot.gravity)
        assert rc.normal_pivot + rc.normal_far == pytest.approx(weight, rel=1e-9)


def test_loop_com_matches_pinocchio(nominal: RobotModel) -> None:
    loop = FixedLoop(nominal, "B")
    rng = np.random.default_rng(0)
    for _ in range(5):
        th, _, _ = _random_state(loop, rng)
        np.testing.assert_allclose(loop.com(inertial_vector(nominal.robot), th),
                                   nominal.case_model("B").com(np.append(th, 0.0)), atol=1e-12)


def test_excitation_motion_closes_and_is_differentiated_consistently(nominal: RobotModel) -> None:
    loop = FixedLoop(nominal, "A")
    traj, chk = design(loop, THETA0, seed=1, max_evals=30, samples=30)
    assert not chk.violations(Limits())
    t = np.linspace(0.0, traj.period, 601)
    th, thd, thdd = motion(loop, traj, t, THETA0)
    assert max(float(np.hypot(*kin.closure_residual(x, loop.lengths))) for x in th) < 1e-10
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(th, dt, axis=0)[5:-5], thd[5:-5], atol=2e-3)
    np.testing.assert_allclose(np.gradient(thd, dt, axis=0)[5:-5], thdd[5:-5], atol=2e-2)
    # the check on a denser grid agrees with the design's limits (no violation between its samples)
    dense, _ = evaluate(loop, traj, THETA0, Limits(), samples=120)
    assert dense.torque < Limits().torque * 1.05 and dense.min_normal > 0.0


# -- the whole chain on a plant of the realistic set ---------------------------------------------
@pytest.fixture(scope="module")
def chain(nominal: RobotModel, tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """60 s of excitation on realistic plant 4 (seed 20): lying on base_link (20 s, and 20 s with a
    0.3 kg payload), lying on left_proximal_link (20 s)."""
    truth = sample_realistic(4, seed=20)
    found = {c: design(FixedLoop(nominal, c), THETA0, seed=0, max_evals=100, samples=40) for c in ("A", "B")}
    designs = {c: f[0] for c, f in found.items()}
    recs = [run_excitation(truth, designs["A"], THETA0, "A", 20.0, seed=1),
            run_excitation(truth, designs["A"], THETA0, "A", 20.0, payload=PAYLOAD, seed=2),
            run_excitation(truth, designs["B"], THETA0, "B", 20.0, seed=3)]
    scale_reading = truth.robot.total_mass + 0.002  # a kitchen scale, 2 g off
    result = identify(nominal, recs, scale_reading)
    return {"truth": truth, "recs": recs, "result": result, "tmp": tmp_path_factory.mktemp("ident"),
            "designs": found}


def test_identification_meets_the_targets(chain: dict[str, object], nominal: RobotModel) -> None:
    truth, result = chain["truth"], chain["result"]
    assert sum(r.duration for r in chain["recs"]) <= 60.0  # type: ignore[attr-defined]
    assert result.total_mass == pytest.approx(truth.robot.total_mass, rel=0.01)  # type: ignore[attr-defined]
    np.testing.assert_allclose(result.theta[-2:], truth.gains, rtol=0.02)  # type: ignore[attr-defined]
    coulomb = result.theta[20:30:2]  # type: ignore[attr-defined]
    assert np.max(np.abs(coulomb - truth.friction[:, 0])) < 0.02  # type: ignore[attr-defined]
    assert result.holdout_rel < 0.05  # type: ignore[attr-defined]
    # the loop's COM at shapes all over the plant's closure, lying on either link
    rng = np.random.default_rng(9)
    worst = 0.0
    for case in ("A", "B", "C", "D"):
        true_loop = FixedLoop(plant_model(truth.robot), case)  # type: ignore[attr-defined]
        id_loop = FixedLoop(nominal, case)
        for _ in range(50):
            th, _, _ = _random_state(true_loop, rng)
            c_true = true_loop.com(inertial_vector(truth.robot), th)  # type: ignore[attr-defined]
            worst = max(worst, float(np.linalg.norm(id_loop.com(result.theta[:20], th) - c_true)))  # type: ignore[attr-defined]
    assert worst < 1e-3, f"COM error {worst * 1000:.3f} mm"
    # every standard error is finite and the report names every parameter
    assert np.all(np.isfinite(result.physical_std))  # type: ignore[attr-defined]
    assert all(n.split(".")[0] in result.report() for n in result.names)  # type: ignore[attr-defined]


def test_the_effort_delay_is_found_on_the_held_out_data(chain: dict[str, object], nominal: RobotModel) -> None:
    """The same recordings with every effort reported two samples later: the delay chosen on the
    held-out data is two sample periods longer than on the originals (to half a period, the grid's
    step), and on the late efforts pairing at zero delay predicts the held-out torque worse than the
    chosen delay does (the test can fail: a delay that the data do not show would not be found)."""
    from dataclasses import replace

    recs = chain["recs"]
    mass = chain["truth"].robot.total_mass  # type: ignore[attr-defined]
    dt = float(np.median(np.diff(recs[0].joint_t)))  # type: ignore[index]
    _, d0, _ = identify_with_effort_delay(nominal, recs, mass)  # type: ignore[arg-type]
    late = [replace(r, effort=np.vstack([np.repeat(r.effort[:1], 2, axis=0), r.effort[:-2]]))  # type: ignore[attr-defined]
            for r in recs]  # type: ignore[attr-defined]
    res, d2, table = identify_with_effort_delay(nominal, late, mass)
    assert len(table) == len(EFFORT_DELAY_PERIODS)
    assert abs((d2 - d0) - 2.0 * dt) <= 0.5 * dt + 1e-12, (d0, d2, dt, table)
    assert table[0][1] > 1.05 * res.holdout_rel  # zero delay on late efforts: at least 5 % worse
    assert any("effort delay" in n for n in res.notes)
    with pytest.raises(InputError, match="holdout"):
        identify_with_effort_delay(nominal, recs, mass, Settings(holdout=0.0))  # type: ignore[arg-type]


def test_without_a_payload_the_scale_rests_on_the_prior(chain: dict[str, object], nominal: RobotModel) -> None:
    """Torque data alone cannot tell the gains' scale: the report says so (and the gains are worse)."""
    recs = chain["recs"]
    res = identify(nominal, [recs[0], recs[2]], chain["truth"].robot.total_mass)  # type: ignore[index, attr-defined]
    assert any("payload" in n for n in res.notes)
    assert res.holdout_rel < 0.05  # the torque prediction does not need the scale


def test_cli_identifies_from_bags_and_writes_a_description(chain: dict[str, object]) -> None:
    tmp = Path(chain["tmp"])  # type: ignore[arg-type]
    bags = [str(identify_cli.write_recording_bag(r, tmp / f"bag{i}")) for i, r in enumerate(chain["recs"])]  # type: ignore[arg-type]
    back = identify_cli.read_recording(bags[1])
    assert back.case == "A" and back.payload == PAYLOAD
    np.testing.assert_array_equal(back.position, chain["recs"][1].position)  # type: ignore[index]
    out = tmp / "robot"
    truth = chain["truth"]
    assert identify_cli.main([*bags, "--total-mass", f"{truth.robot.total_mass:.4f}", "--out", str(out)]) == 0  # type: ignore[attr-defined]
    model = RobotModel.load(out)  # what fivebar-sim / fivebar-plan --config DIR read
    assert model.robot.total_mass == pytest.approx(truth.robot.total_mass, rel=0.01)  # type: ignore[attr-defined]
    assert (out / "actuators.yaml").is_file() and "held-out" in (out / "identification.txt").read_text()


def test_a_recording_without_excitation_is_refused_and_nothing_is_written(chain: dict[str, object],
                                                                          nominal: RobotModel) -> None:
    rec = chain["recs"][0]  # type: ignore[index]
    still = Recording(rec.joints, rec.joint_t, np.repeat(rec.position[:1], len(rec.joint_t), axis=0),
                      np.zeros_like(rec.velocity), np.repeat(rec.effort[:1], len(rec.joint_t), axis=0), case="A")
    with pytest.raises(InputError, match="no excitation"):
        samples(nominal, still, Settings())
    tmp = Path(chain["tmp"])  # type: ignore[arg-type]
    path = still.save(tmp / "still.npz")
    out = tmp / "nothing"
    assert identify_cli.main([str(path), "--out", str(out)]) == 2
    assert not out.exists()
    moving = rec.save(tmp / "moving.npz")  # a good recording, bad flags: refused, nothing written
    for flags in (["--effort-delay", "-0.001"], ["--effort-delay", "soon"], ["--holdout", "0"]):
        assert identify_cli.main([str(moving), "--case", "A", *flags, "--out", str(out)]) == 2, flags
        assert not out.exists()
    # a recording that does not say which link lay on the floor
    with pytest.raises(InputError, match="case"):
        samples(nominal, Recording(rec.joints, rec.joint_t, rec.position, rec.velocity, rec.effort), Settings())


def test_cli_simulates_the_excitations_on_a_described_plant(chain: dict[str, object]) -> None:
    """``--simulate-plant DIR`` runs the excitation on the plant of a plant directory (here a sample of
    the realistic set, as ``fivebar-sim --write-plant`` writes it): the bag holds exactly what
    :func:`run_excitation` records on that plant, and giving two plants is refused with nothing written."""
    tmp = Path(chain["tmp"])  # type: ignore[arg-type]
    desc = UncertaintySet.from_yaml().sample(4, 20)
    plant_dir = write_plant_dir(desc, tmp / "plant_4_20")
    exc = tmp / "exc_A.yaml"
    identify_cli.write_excitation(exc, "A", THETA0, *chain["designs"]["A"], None)  # type: ignore[index]
    bags = tmp / "simulated"
    assert identify_cli.main(["--simulate-plant", str(plant_dir), "--excitation", str(exc), "--record", str(bags),
                              "--duration", "1.0", "--seed", "5"]) == 0
    back = identify_cli.read_recording(bags / "exc_A_0")
    direct = run_excitation(truth_from_description(desc), chain["designs"]["A"][0], THETA0, "A", 1.0, seed=5)  # type: ignore[index]
    np.testing.assert_array_equal(back.position, direct.position)
    np.testing.assert_array_equal(back.effort, direct.effort)
    nominal_run = run_excitation(truth_from_description(replace(desc, robot=RobotModel.load().robot)),
                                 chain["designs"]["A"][0], THETA0, "A", 1.0, seed=5)  # type: ignore[index]
    assert not np.allclose(back.effort, nominal_run.effort, atol=1e-3)  # the plant's own robot, not Table 1
    twice = tmp / "twice"
    assert identify_cli.main(["--simulate", "3", "--simulate-plant", str(plant_dir), "--excitation", str(exc),
                              "--record", str(twice), "--duration", "1.0"]) == 2
    assert not twice.exists()
