"""The floor guard (control/floor_guard.py): its reaction against the simulator's, its projection
against a general solver, the law with it, and what it does to the full turn on a sampled robot."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog, minimize

from fivebar_ros.control import floor_guard as fg
from fivebar_ros.control.law import PAPER_SHAPE, ControlParams, ModeMatrices, SwitchingController
from fivebar_ros.control.supervisor import ControllerSettings, Supervisor, settings_from_values, settings_values
from fivebar_ros.errors import ConfigError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.sim.multistep import floor_reaction
from fivebar_ros.sim.simulator import RollingSimulator, SimConfig

#: N: the guard's affine reaction against the simulator's forward dynamics (Pinocchio's, Baumgarte
#: term included, on states closed to 1e-12 m)
REACTION_TOL = 1e-6
#: N m: the 2-D projection against SLSQP (SLSQP's own tolerance is 1e-10 on the objective)
PROJECTION_TOL = 1e-5


def _state(cm: CaseModel, rng: np.random.Generator, phi: float | None = None,
           phi_dot: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A closed shape near the pentagon with random rates (rad, rad/s)."""
    theta = kin.project_to_closure(np.array(PAPER_SHAPE) + 0.2 * rng.standard_normal(4), cm.lengths, tol=1e-12)
    q = np.array([*theta, rng.uniform(0.1, 1.2) if phi is None else phi])
    qd = np.array([*kin.project_velocity(theta, rng.standard_normal(4), cm.lengths),
                   rng.uniform(-1.0, 2.0) if phi_dot is None else phi_dot])
    return q, qd


def _law_system(cm: CaseModel, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, object]:
    """Eq. (14)'s [W Z] and h0 as the law builds them."""
    terms = cm.terms(q, qd)
    W = ModeMatrices(terms, cm.torque_columns).W
    h0 = np.concatenate([-(terms.C + terms.G), [-terms.K], -terms.psi_dot_qdot])
    return W, h0, terms


@pytest.mark.parametrize("case", ["A", "C", "D", "E"])
@pytest.mark.parametrize("lying", [False, True])
def test_the_reaction_is_the_simulators(model: RobotModel, case: str, lying: bool) -> None:
    """F0 + G tau from the law's Eq. (14) equals m (a_G - g) from the simulator's forward dynamics
    (pinned, or lying with phi held: the rest phase's), at seeded states and torques."""
    cm = model.case_model(case)
    sim = RollingSimulator(cm, None, SimConfig())
    rng = np.random.default_rng(3)
    for _ in range(6):
        q, qd = _state(cm, rng, *((0.0, 0.0) if lying else (None, None)))
        W, h0, terms = _law_system(cm, q, qd)
        F0, G = fg.reaction_map(W, h0, terms, cm.gravity_vector, lying)
        for tau in (np.zeros(2), rng.uniform(-6.0, 6.0, 2)):
            expected = floor_reaction(sim, q, qd, sim.generalized(tau), lying)
            assert np.allclose(F0 + G @ tau, expected, atol=REACTION_TOL, rtol=0.0)


def test_the_projection_is_the_closest_feasible_torque() -> None:
    """On seeded random 2-D sets (five to eight half-planes), ``closest_feasible`` agrees with SLSQP
    where the set is not empty and says None exactly where linprog finds it empty."""
    rng = np.random.default_rng(11)
    empty = nonempty = 0
    for _ in range(300):
        k = int(rng.integers(5, 9))
        A = rng.standard_normal((k, 2))
        A /= np.linalg.norm(A, axis=1)[:, None]
        b = rng.uniform(-2.0, 3.0, k)
        t0 = rng.uniform(-6.0, 6.0, 2)
        got = fg.closest_feasible(t0, A, b)
        lp = linprog(np.zeros(2), A_ub=A, b_ub=b, bounds=[(None, None)] * 2, method="highs")
        if lp.status == 2:  # infeasible
            assert got is None
            empty += 1
            continue
        assert got is not None
        nonempty += 1
        assert np.all(A @ got - b <= 1e-9)
        def distance(x: np.ndarray, t0: np.ndarray = t0) -> float:
            return float(np.sum((x - t0) ** 2))

        def slack(x: np.ndarray, A: np.ndarray = A, b: np.ndarray = b) -> np.ndarray:
            return b - A @ x

        ref = minimize(distance, lp.x, method="SLSQP", constraints=[{"type": "ineq", "fun": slack}],
                       options={"ftol": 1e-14})
        assert np.linalg.norm(got - t0) <= np.linalg.norm(ref.x - t0) + PROJECTION_TOL
    assert empty > 10 and nonempty > 100  # both kinds were exercised


def test_off_the_law_is_unchanged_and_on_it_keeps_the_floor(model: RobotModel) -> None:
    """friction_limit 0: bit for bit the law without a guard. On: every torque sent keeps the
    simulator's reaction within the limit (or the step says it could not), stays within the torque
    limit, and a torque the floor can give passes unchanged."""
    cm = model.case_model("A")
    sim = RollingSimulator(cm, None, SimConfig())
    base = ControlParams(strategy="shape", kp=400.0, kd=40.0)
    assert ControlParams().friction_limit == 0.0
    plain, off = SwitchingController(cm, base), SwitchingController(cm, base.with_(friction_limit=0.0))
    on = SwitchingController(cm, base.with_(friction_limit=0.3, normal_force_min=5.0))
    rng = np.random.default_rng(5)
    limited = unchanged = 0
    for _ in range(60):
        q, qd = _state(cm, rng)
        r0, r_off, r_on = plain.step(0.0, q, qd), off.step(0.0, q, qd), on.step(0.0, q, qd)
        assert np.array_equal(r0.torque, r_off.torque) and not r_off.floor_limited
        assert np.all(np.abs(r_on.torque) <= 6.0)
        if not r_on.floor_feasible:
            assert np.array_equal(r_on.torque, r0.torque)
            continue
        F = floor_reaction(sim, q, qd, sim.generalized(r_on.torque), False)
        assert F[1] >= 5.0 - 1e-6 and abs(F[0]) <= 0.3 * F[1] + 1e-6
        if r_on.floor_limited:
            limited += 1
            # it moved the torque only as far as the floor asks: on the boundary of the cone or the normal bound
            assert abs(F[0]) == pytest.approx(0.3 * F[1], abs=1e-6) or F[1] == pytest.approx(5.0, abs=1e-6) \
                or np.any(np.abs(r_on.torque) == 6.0)
        else:
            unchanged += 1
            assert np.array_equal(r_on.torque, r0.torque)
    assert limited >= 5 and unchanged >= 5
    # the prediction the step reports is under the torque sent
    q, qd = _state(cm, np.random.default_rng(6))
    r = on.step(0.0, q, qd)
    qdd, _ = sim.accelerations(q, qd, sim.generalized(r.torque))
    assert np.allclose(r.qdd, qdd, atol=1e-6)


def test_lying_the_contact_follows_the_torque(model: RobotModel) -> None:
    """At rest on the floor link, a torque that lifts the floor link is judged on the pivot, one that
    does not on the floor link lying: in both the reaction of the contact that torque makes keeps the
    limit."""
    cm = model.case_model("E")
    sim = RollingSimulator(cm, None, SimConfig())
    rng = np.random.default_rng(9)
    seen = set()
    for _ in range(40):
        q, qd = _state(cm, rng, 0.0, 0.0)
        W, h0, terms = _law_system(cm, q, qd)
        tau0 = rng.uniform(-6.0, 6.0, 2)
        g = fg.guard_state(tau0, W, h0, terms, cm.gravity_vector, 0.0, 0.0, 0.3, 0.0, (6.0, 6.0))
        if not g.feasible:
            continue
        lifts = sim.accelerations(q, qd, sim.generalized(g.torque))[0][4] > 0.0
        seen.add(lifts)
        F = floor_reaction(sim, q, qd, sim.generalized(g.torque), not lifts)
        assert abs(F[0]) <= 0.3 * F[1] + 1e-6
    assert seen == {False, True}


def test_the_guard_is_a_controller_parameter_laid_over_the_plans(model: RobotModel) -> None:
    """``friction_limit`` and ``normal_force_min`` reach every law the controller runs, a stored plan's
    included; a bad value is refused naming it; a change mid-step keeps the running plan's settings."""
    from fivebar_ros.control.plans import default_plans_path

    values = {**settings_values(ControllerSettings()), "plan_file": str(default_plans_path()), "rate_hz": 1000.0,
              "steps": 5, "tracking": True}
    off = settings_from_values(values, model.cases)
    on = settings_from_values({**values, "friction_limit": 0.4, "normal_force_min": 2.0,
                               "lying_phi_tolerance": 0.01}, model.cases)
    assert off.control_for("D", 4, "A").friction_limit == 0.0
    law = on.control_for("D", 4, "A")
    assert (law.friction_limit, law.normal_force_min, law.lying_phi_tolerance) == (0.4, 2.0, 0.01)
    assert law.with_(lying_phi_tolerance=fg.LYING_PHI) == settings_from_values(
        {**values, "friction_limit": 0.4, "normal_force_min": 2.0}, model.cases).control_for("D", 4, "A")
    assert law.with_(friction_limit=0.0, normal_force_min=0.0, lying_phi_tolerance=fg.LYING_PHI) == \
        off.control_for("D", 4, "A")
    assert settings_values(on)["friction_limit"] == 0.4
    for name, bad in (("friction_limit", -0.1), ("friction_limit", math.nan), ("friction_limit", 2.5),
                      ("lying_phi_tolerance", -1e-3), ("lying_rate_tolerance", math.inf)):
        with pytest.raises(ConfigError, match=name):
            settings_from_values({**values, name: bad}, model.cases)
    sup = Supervisor(model, off, epoch_ns=0)
    q = np.array([*PAPER_SHAPE, math.radians(20.0)])
    from fivebar_ros.control.supervisor import ControllerInput

    sup.cycle(0, ControllerInput(stamp_ns=0, valid=True, reason="", contact_case="A", q=q,
                                 qd=np.array([0, 0, 0, 0, math.radians(68.0)]), phi_g=1.318))
    assert sup.law is not None
    tracking = sup.law.params.tracking_gains
    sup.stage(on)
    sup.swap_staged()
    assert sup.law.params.friction_limit == 0.4 and sup.law.params.tracking_gains == tracking


def _turn(uncertainty: str, sample: int, friction_limit: float) -> list[tuple[str, str]]:
    from fivebar_ros.cli import sim as clisim
    from fivebar_ros.cli.steps import roll_steps

    args = clisim.build_parser().parse_args(
        ["--plan", "--steps", "5", "--mu", "0.6", "--torque-limit", "6", "--rate", "1000", "--duration", "10",
         "--tracking", "--uncertainty", uncertainty, "--sample", str(sample),
         "--friction-limit", str(friction_limit)])
    args.quiet = True
    plant = clisim.plant_of(args)
    params, q0, qd0 = clisim._law_and_start(args)
    q = clisim.start_on(plant.robot_model().case_model("A", 0.0), q0)
    result, _ = roll_steps(args, clisim.controller_model(args), params, q, qd0, plant=plant)
    return [(s.case, s.end) for s in result.steps]


def test_the_guard_keeps_step_4_on_its_pivot_on_a_sampled_robot(repo_root: Path) -> None:
    """Realistic sample 16 (floor mu 0.51), the stored full turn with its feedback: without the guard
    the first correction of step 4 (D) slips the pivot (friction use 1.7, where zero torque needs
    0.03); with the guard at 0.4 step 4 lands."""
    uncertainty = str(repo_root / "config" / "uncertainty.yaml")
    without = _turn(uncertainty, 16, 0.0)
    assert without[3] == ("D", "slip")
    with_guard = _turn(uncertainty, 16, 0.4)
    assert with_guard[3] == ("D", "landed")


def test_the_supervisor_counts_the_cycles_the_guard_changed(model: RobotModel) -> None:
    """A guard tighter than the state allows changes the torque (or says it could not): the
    supervisor counts it for the controller's /diagnostics, and the torque it sends is the guard's."""
    from fivebar_ros.control.supervisor import ControllerInput

    values = settings_values(ControllerSettings())
    q = np.array([*PAPER_SHAPE, math.radians(20.0)])
    qd = np.array([0, 0, 0, 0, math.radians(68.0)])
    outs = []
    for limit in (0.0, 0.05):
        sup = Supervisor(model, settings_from_values({**values, "friction_limit": limit, "start_rate": 0.0},
                                                     model.cases), epoch_ns=0)
        outs.append(sup.cycle(0, ControllerInput(stamp_ns=0, valid=True, reason="", contact_case="A", q=q, qd=qd,
                                                 phi_g=1.318)))
        counted = sup.floor_limited_cycles + sup.floor_infeasible_cycles
        assert counted == (1 if limit else 0)
    plain, guarded = outs
    assert guarded.result is not None and (guarded.result.floor_limited or not guarded.result.floor_feasible)
    if guarded.result.floor_limited:
        assert not np.array_equal(plain.torque, guarded.torque)
        assert np.array_equal(guarded.torque, guarded.result.torque)


def _suite_turn(tmp_path: Path, uncertainty: str, sample: int, friction_limit: float, duration: float,
                after_landing: int, margin: float, params: tuple[str, ...] = ()
                ) -> tuple[list[float], dict[str, object]]:
    """The stored full turn with its feedback through the suite's chain (the replay: the mock's robot
    of the set's sample with its sensors and delays, the estimator, the supervisor), the mock's
    encoder zeros and gyro scale calibrated as fivebar-calibrate leaves them; (landing times, the
    floor verdict up to ``margin`` s after landing number ``after_landing``); ``params``: more
    ``node:name:=value`` parameters."""
    from fivebar_ros.cli.trial import build_parser, mock_plant_dir, trial_settings
    from fivebar_ros.model.plant_description import PlantDescription
    from fivebar_ros.sim.lockstep import replay
    from fivebar_ros.trial.report import floor_summary
    from fivebar_ros.trial.settings import sim_trial_settings

    args = build_parser().parse_args([
        "--clock", "sim", "--plan", "--tracking", "--steps", "5", "--uncertainty", uncertainty, "--sample", str(sample),
        "--param", "estimator:closure_tolerance:=0.01", "--param", f"controller:friction_limit:={friction_limit}",
        *(a for p in params for a in ("--param", p))])
    plant_dir = mock_plant_dir(args, tmp_path / f"guard_{friction_limit}_{len(params)}")
    assert plant_dir is not None
    plant = PlantDescription.from_dir(plant_dir)
    ov = trial_settings(args)
    ov.pop("driver", None)
    ov["mock_driver"].update(plant_config=str(plant_dir), encoder_offsets=[-float(v) for v in plant.offsets()],
                             gyro_scale=float(plant.gyro_scale))
    log = replay(sim_trial_settings(duration, True, **ov))
    landings = [t for t, e in log.events if e == "landed"]
    end = landings[after_landing - 1] + margin if len(landings) >= after_landing else duration
    return landings, floor_summary(log, end, plant.mu)


def test_through_the_suite_the_guard_keeps_the_pivot_after_the_second_landing(tmp_path: Path,
                                                                               repo_root: Path) -> None:
    """Realistic sample 2 through the suite's chain (sensor noise, latencies, the estimator in the
    loop): without the guard the pivot slips 4.5 ms after the second landing, at the first
    corrections of step 3; with the guard the floor holds through three landings."""
    uncertainty = str(repo_root / "config" / "uncertainty.yaml")
    landings, floor = _suite_turn(tmp_path, uncertainty, 2, 0.0, 2.3, 2, 0.02)
    assert len(landings) >= 2 and floor["slip_at"] is not None
    assert 0.0 < float(floor["slip_at"]) - landings[1] < 0.02  # type: ignore[arg-type]
    landings, floor = _suite_turn(tmp_path, uncertainty, 2, 0.4, 2.8, 3, 0.0)
    assert len(landings) >= 3 and floor["held"] is True


def test_through_the_suite_the_landing_guard_keeps_the_pivot_across_the_third_landing(tmp_path: Path,
                                                                                       repo_root: Path) -> None:
    """Realistic sample 0 through the suite's chain: with the floor guard alone the commands in
    flight at the third landing (step 3's, made for the old pivot) slip the new one within 3 ms of the
    contact; with the landing guard (horizon 10 ms, the sample's loop latency of 7 ms plus jitter)
    and the lying tolerances set for the estimator's phi, the floor holds through five landings."""
    uncertainty = str(repo_root / "config" / "uncertainty.yaml")
    landings, floor = _suite_turn(tmp_path, uncertainty, 0, 0.4, 3.0, 3, 0.01)
    assert len(landings) >= 3 and floor["slip_at"] is not None
    assert 0.0 <= float(floor["slip_at"]) - landings[2] < 0.003  # type: ignore[arg-type]
    landings, floor = _suite_turn(tmp_path, uncertainty, 0, 0.4, 5.0, 5, 0.0,
                                  ("controller:landing_horizon:=0.01", "controller:lying_phi_tolerance:=0.01",
                                   "controller:lying_rate_tolerance:=0.02"))
    assert len(landings) == 5 and floor["held"] is True


def test_through_the_suite_a_calibrated_robot_with_a_weak_motor_makes_the_full_turn() -> None:
    """Realistic sample 14 through the suite's replay, calibrated as the bring-up leaves it (encoder
    zeros, gyro scale, the motors' gains within 0.5 %), both guards, the lying tolerances set for the
    estimator's phi: its first motor is 6 % weak (gain 0.941), and step 1 holds the shape within
    0.2 N m of the clamp, so the calibrated gains must reach the motors through the plant's command
    latency (before, the shape folded after the first landing). Five landings, the floor held."""
    from fivebar_ros.bench.suite_turn_bench import run_sample
    from fivebar_ros.resources import config_file

    params = ("controller:landing_horizon:=0.03", "controller:lying_phi_tolerance:=0.02",
              "controller:lying_rate_tolerance:=0.02")
    run = run_sample((str(config_file("uncertainty.yaml")), 14, 0.4, 6.0, 0.005, params))
    assert len(run.landings) == 5 and run.held, run
