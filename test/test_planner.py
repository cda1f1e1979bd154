"""Planner (fivebar-plan): stored plans checked by an independent evaluation, plan loading, strategy auto.

The independent evaluation re-simulates a stored plan with the project's simulator as
``fivebar-sim`` runs it, then recomputes what the planner's constraints are about from the state
trajectory alone: the pivot reaction by Newton's law for the whole robot, ``F = m (a_G - g)``, with
``a_G`` the finite difference of the COG velocity over each control period (Pinocchio's COG
Jacobian times the logged q_dot), phi_G as ``atan2`` of the COG positions (centerOfMass), the landing from the vertices, the cond of the active mode
from :func:`fivebar_ros.control.law.condition_numbers` (numpy's SVD, not the law's LAPACK call), the
energy from the physical joint rates (the case's labelling matrix, not the torque columns).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fivebar_ros.cli import plan as plan_cli
from fivebar_ros.cli import sim as sim_cli
from fivebar_ros.control.law import (AUTO_SAFETY_FACTOR, SHAPE_JOINTS, ControlParams, SwitchingController,
                                 condition_numbers)
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.model.plant_description import read_actuators
from fivebar_ros.errors import ConfigError
from fivebar_ros.planning.planner import (CREST_RATE_MIN, NORMAL_FORCE_MARGIN, PLANS_VERSION, START_TOL, Limits,
                                          StepPlan, default_plans_path, evaluate, evaluate_step, load_plan,
                                          load_step_plans, next_start, params_for, params_from_vector, read_plans,
                                          read_sequences, sec41_start, simulate, static_lift,
                                          warm_start)
from fivebar_ros.planning.planner import PROFILE_LAW, StepStart, TorqueProfile, profile_lift, simulate_step
from fivebar_ros.sim.multistep import MultiStepResult, roll
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, SimConfig

LIMITS = Limits()  # the plans' defaults: mu 0.6, 6 N m, cond 200, 1000 Hz, 3 s
#: N: the reaction from the COG velocity's change over a control period is the mean over the
#: period, the simulator's is at its start (O(dt * jerk)); measured below 0.04 N on the stored plans
FD_TOL = 0.2


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load()


def stored_feasible_cases() -> list[str]:
    if not default_plans_path().is_file():  # reported by the next test, not as a collection error
        return []
    plans = read_plans(default_plans_path())
    return sorted(c for c, e in plans.items() if e["feasible"])


# -- independent check of the stored plans -----------------------------------------------------------
@pytest.mark.parametrize("case", stored_feasible_cases())
def test_stored_plan_meets_its_constraints_independently(model: RobotModel, case: str) -> None:
    params = load_plan(None, case, LIMITS)
    cm = model.case_model(case)
    log = simulate(cm, params, LIMITS, strict=True)
    q = np.asarray(log.q)
    dt = 1.0 / LIMITS.rate_hz
    assert np.allclose(np.diff(log.t), dt)
    # the run ends on a landing after passing phi_G = 90 deg (phi_G from the COG positions)
    com = np.array([cm.com(qk) for qk in q])
    phi_g = np.arctan2(com[:, 1], com[:, 0])
    assert phi_g.max() > math.pi / 2
    crest = int(np.argmax(phi_g > math.pi / 2))  # crossing rate, central difference of the angle
    assert (phi_g[crest + 1] - phi_g[crest - 1]) / (2 * dt) >= CREST_RATE_MIN * (1 - 1e-3)
    assert [e for _, e in log.events] == ["landed"]
    assert np.any(cm.vertices(q[-1])[1:4, 1] <= 0.0) and not np.any(cm.vertices(q[-2])[1:4, 1] <= 0.0)
    # torque: the commanded (unclamped) torque is within the limit, so nothing was clamped
    tau_cmd, tau = np.asarray(log.torque_commanded), np.asarray(log.torque)
    assert np.abs(tau_cmd).max() <= LIMITS.torque_limit
    assert np.array_equal(tau, tau_cmd)
    # reaction by Newton, m (a_G - g), with a_G the change of the COG velocity (Pinocchio's COG
    # Jacobian times the logged q_dot) over each control period: the torque is held over a period,
    # so this difference stays inside one; a second difference of positions straddles the torque
    # steps of the zero-order hold (18 N off at case C's mode switch)
    v_g = np.array([cm.com_jacobian(qk) @ vk for qk, vk in zip(q, log.qd, strict=True)])
    a_g = np.diff(v_g, axis=0) / dt
    reaction = cm.mass * (a_g - cm.gravity_vector)
    normal, tangential = reaction[:, 1], reaction[:, 0]
    logged = np.asarray(log.reaction)[:-1]
    assert np.abs(reaction - logged).max() < FD_TOL
    assert normal.min() >= NORMAL_FORCE_MARGIN - FD_TOL
    assert np.all(np.abs(tangential) <= LIMITS.mu * normal + FD_TOL)
    # condition number of the active mode's matrix, recomputed
    ctrl = SwitchingController(cm, params)
    shape = tuple(j - 1 for j in SHAPE_JOINTS[cm.case.arrangement])
    for k in range(0, len(q), 10):
        cg, cs = condition_numbers(cm.terms(q[k], log.qd[k]), cm.torque_columns, params.cog_joint - 1, shape)
        active = cg if log.mode[k] == "cog" else cs
        assert active <= LIMITS.cond_limit
        assert active == pytest.approx(log.cond[k], rel=1e-6)
    del ctrl
    # the stored figures are this run's (energy through the physical joint rates)
    act = [list(model.robot.encoder_joints).index(j) for j in model.robot.actuated_joints]
    omega = np.array([cm.case.to_physical_rate(v)[act] for v in log.qd])
    energy = float(np.sum(np.abs(tau * omega)) * dt)
    stored = read_plans(default_plans_path())[case]["result"]
    assert energy == pytest.approx(stored["energy"], abs=1e-3)
    assert np.abs(tau_cmd).max() == pytest.approx(stored["peak_torque_commanded"], abs=1e-3)


def test_stored_file_records_every_planned_case_with_limits_and_evidence() -> None:
    plans = read_plans(default_plans_path())
    assert {"A", "B", "C", "D", "E"} <= set(plans)
    for case, entry in plans.items():
        assert entry["limits"]["mu"] == pytest.approx(0.6) and entry["limits"]["torque_limit"] == pytest.approx(6.0)
        if not entry["feasible"]:  # the evidence of infeasibility: region, best margin, binding constraint
            ev = entry["evidence"]
            assert ev["best_violation"] > 0 and ev["binding"] in ev["best_margins"], case
            assert entry["search"]["region"] and entry["search"]["evaluations"] > 0


# -- the planner end to end on a tiny budget, and fivebar-sim --plan ---------------------------------
def test_tiny_plan_of_case_a_round_trips_through_the_file_and_fivebar_sim(
        model: RobotModel, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plans.yaml"
    # stage 1 alone (28 simulations): the paper's law is among its candidates and is feasible in A
    assert plan_cli.main(["--case", "A", "--budget", "29", "--maxiter", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "case A: plan found" in text and "best so far" in text
    entry = read_plans(out)["A"]
    assert entry["feasible"] and entry["search"]["evaluations"] <= 29
    params = load_plan(out, "A", LIMITS)
    assert params.torque_limit == (6.0, 6.0)
    # --warm reads the stored vector back, for the same limits only
    warm = warm_start(out, "A", LIMITS)
    assert warm is not None and warm[1] == params.cog_joint
    assert params_from_vector(model.case_model("A"), warm[0], warm[1]) == load_plan(out, "A", LIMITS).with_(
        torque_limit=ControlParams.torque_limit)
    assert warm_start(out, "A", Limits(mu=1.0)) is None and warm_start(out, "B", LIMITS) is None
    assert sim_cli.main(["--case", "A", "--plan", "--plans-file", str(out), "--mu", "0.6", "--torque-limit", "6",
                         "--rate", "1000", "--duration", "3"]) == 0
    text = capsys.readouterr().out
    assert "passed 90 deg: yes" in text and "end: landed" in text and "singular steps 0" in text


# -- load_plan rejects what it must ----------------------------------------------------------------
@pytest.fixture()
def plans_file(tmp_path: Path) -> Path:
    params = {"strategy": "switching", "kappa": 0.8, "kappa_phi_g": [1.0, 1.5], "kappa_values": [0.5, 0.8],
              "cog_joint": 2, "theta_ref": [5.0, 1.9, 1.2, 1.2]}
    doc = {"version": PLANS_VERSION, "plans": {
        "A": {"feasible": True, "limits": LIMITS.as_dict(), "params": params},
        "D": {"feasible": False, "limits": LIMITS.as_dict(), "params": params,
              "evidence": {"binding": "goal", "best_violation": 0.4}}}}
    path = tmp_path / "plans.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_load_plan_returns_the_stored_params(plans_file: Path) -> None:
    p = load_plan(plans_file, "A", LIMITS)
    assert p.kappa_values == (0.5, 0.8) and p.kappa_phi_g == (1.0, 1.5) and p.cond_limit == 200.0
    assert params_for("A", path=plans_file) == p


@pytest.mark.parametrize("case, limits, match", [
    ("B", LIMITS, "no plan for case 'B'"),
    ("A", Limits(mu=1.0), "made for mu=0.6, asked for mu=1.0"),
    ("A", Limits(torque_limit=4.0), "torque_limit=6.0, asked for torque_limit=4.0"),
    ("A", Limits(rate_hz=500.0), "rate_hz"),
    ("D", LIMITS, "stored as infeasible"),
])
def test_load_plan_rejects(plans_file: Path, case: str, limits: Limits, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_plan(plans_file, case, limits)


def test_load_plan_takes_an_infeasible_plan_only_when_asked(plans_file: Path) -> None:
    assert load_plan(plans_file, "D", LIMITS, allow_infeasible=True).kappa == 0.8


@pytest.mark.parametrize("text, match", [
    ("plans: [A: {feasible: true", "not valid YAML"),
    ("- just\n- a list\n", "expected a mapping"),
    ("version: 99\nplans: {}\n", "version=99"),
])
def test_load_plan_rejects_malformed_files(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "plans.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_plan(path, "A")


def test_load_plan_rejects_a_missing_file_and_bad_values(tmp_path: Path, plans_file: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read plans file"):
        load_plan(tmp_path / "nope.yaml", "A")
    doc = yaml.safe_load(plans_file.read_text())
    for key, value, match in (("kappa", "fast", "kappa='fast' must be a number"),
                              ("kappa_phi_g", [1.5, 1.0], "strictly increasing"),
                              ("cog_joint", 7, "cog_joint=7"), ("warp", 1.0, "unknown params"),
                              ("theta_ref", [1.0], "theta_ref")):
        bad = yaml.safe_load(yaml.safe_dump(doc))
        bad["plans"]["A"]["params"][key] = value
        plans_file.write_text(yaml.safe_dump(bad))
        with pytest.raises(ConfigError, match=match):
            load_plan(plans_file, "A", LIMITS)
    bad = yaml.safe_load(yaml.safe_dump(doc))
    del bad["plans"]["A"]["limits"]["mu"]
    plans_file.write_text(yaml.safe_dump(bad))
    with pytest.raises(ConfigError, match="limits.mu=None is missing"):
        load_plan(plans_file, "A", LIMITS)


def test_fivebar_sim_plan_with_other_limits_is_a_usage_error(plans_file: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert sim_cli.main(["--case", "A", "--plan", "--plans-file", str(plans_file), "--mu", "1.0",
                         "--torque-limit", "6", "--rate", "1000"]) == 2
    assert "made for mu=0.6" in capsys.readouterr().err


# -- the kappa schedule and strategy auto ----------------------------------------------------------
def test_constant_schedule_equals_constant_kappa_and_default_is_unchanged(model: RobotModel) -> None:
    cm = model.case_model("C")
    qd = PAPER_QD0 + np.array([0.1, -0.2, 0.3, 0.0, 0.0])
    plain = SwitchingController(cm, ControlParams(kappa=0.45)).step(0.0, PAPER_Q0, qd)
    sched = SwitchingController(cm, ControlParams(kappa=0.8, kappa_phi_g=(0.2, 1.0, 2.0),
                                                  kappa_values=(0.45, 0.45, 0.45))).step(0.0, PAPER_Q0, qd)
    assert np.array_equal(plain.torque_commanded, sched.torque_commanded)
    # a schedule is read at the COG angle: a ramp through the current phi_G gives the interpolated kappa
    phi_g = cm.terms(PAPER_Q0, qd).phi_g
    ramp = SwitchingController(cm, ControlParams(kappa_phi_g=(phi_g - 0.1, phi_g + 0.1),
                                                 kappa_values=(0.2, 0.7))).step(0.0, PAPER_Q0, qd)
    half = SwitchingController(cm, ControlParams(kappa=0.45)).step(0.0, PAPER_Q0, qd)
    assert ramp.phi_g_ddot_desired == pytest.approx(half.phi_g_ddot_desired, rel=1e-12)
    with pytest.raises(ConfigError, match="equal length"):
        ControlParams(kappa_phi_g=(0.1, 0.2), kappa_values=(1.0,)).validate()


def test_kappa_ramp_blends_in_from_one_after_the_first_step(model: RobotModel) -> None:
    cm = model.case_model("D")
    terms = cm.terms(PAPER_Q0, PAPER_QD0)
    ctrl = SwitchingController(cm, ControlParams(kappa=0.2, kappa_ramp=0.1))
    desired = [ctrl.step(t, PAPER_Q0, PAPER_QD0, terms).phi_g_ddot_desired for t in (5.0, 5.05, 5.1, 6.0)]
    expect = [1.0, 0.6, 0.2, 0.2]  # kappa 1 -> 0.2 over 0.1 s from the first step (t = 5 s), then held
    assert desired == pytest.approx([k * terms.phi_grav for k in expect], rel=1e-12)
    ctrl.reset()  # the ramp restarts with the next step
    assert ctrl.step(7.0, PAPER_Q0, PAPER_QD0, terms).phi_g_ddot_desired == pytest.approx(terms.phi_grav, rel=1e-12)
    with pytest.raises(ConfigError, match="kappa_ramp"):
        ControlParams(kappa_ramp=-0.1).validate()


def test_auto_kappa_is_the_energy_ratio(model: RobotModel) -> None:
    cm = model.case_model("D")
    ctrl = SwitchingController(cm, ControlParams(strategy="auto"))
    terms = cm.terms(PAPER_Q0, PAPER_QD0)
    phi_g, phi_g_dot, com, _ = cm.phi_g(PAPER_Q0, PAPER_QD0)
    r = float(np.hypot(*com))
    need = cm.mass * cm.g * (r - com[1])
    have = 0.5 * (cm.inertia_about_com(PAPER_Q0) + cm.mass * r * r) * phi_g_dot**2
    assert ctrl.energy_margin(terms) == pytest.approx((need, have), rel=1e-9)
    kappa = ctrl.auto_kappa(terms)
    assert 0 < kappa < 1 and kappa == pytest.approx(have / (AUTO_SAFETY_FACTOR * need), rel=1e-9)
    step = ctrl.step(0.0, PAPER_Q0, PAPER_QD0, terms)
    assert step.phi_g_ddot_desired == pytest.approx(kappa * terms.phi_grav, rel=1e-12)
    # enough energy: kappa 1 (the rigid roll, no help); past the top: no climb left, kappa 1
    fast = PAPER_QD0 * 3.0
    assert ctrl.auto_kappa(cm.terms(PAPER_Q0, fast)) == 1.0
    assert ctrl.energy_margin(cm.terms(PAPER_Q0, -PAPER_QD0))[1] == 0.0


@pytest.fixture(scope="module")
def paper_vs_auto(model: RobotModel) -> dict[tuple[str, str], object]:
    out = {}
    for case in ("A", "B", "C", "D", "E", "A_rev", "B_rev", "C_rev", "D_rev", "E_rev"):
        cm = model.case_model(case)
        for law, p in (("paper", ControlParams()), ("auto", ControlParams(strategy="auto"))):
            out[(case, law)] = evaluate(cm, p, LIMITS, strict=True)
    return out


def test_auto_passes_case_a_within_the_limits(paper_vs_auto: dict) -> None:  # type: ignore[type-arg]
    ev = paper_vs_auto[("A", "auto")]
    assert ev.feasible and ev.landed and ev.passed and ev.peak_torque <= 6.0


def test_auto_lands_wherever_the_paper_law_does_with_no_more_energy(paper_vs_auto: dict) -> None:  # type: ignore[type-arg]
    clean = [c for (c, law), ev in paper_vs_auto.items() if law == "paper" and ev.feasible]
    assert clean  # A, A_rev, B_rev at these limits
    for case in clean:
        auto = paper_vs_auto[(case, "auto")]
        assert auto.feasible, case
        assert auto.energy <= paper_vs_auto[(case, "paper")].energy, case
    # and it lands some case the paper's law does not (C, over the top with the torque briefly above 6 N m)
    assert any(paper_vs_auto[(c, "auto")].landed and paper_vs_auto[(c, "auto")].passed
               and not paper_vs_auto[(c, "paper")].landed for c in ("A", "B", "C", "D", "E"))


# -- multi-step: per-step plans of a sequence, checked by an independent evaluation ---------------------
SEQ_CONFIG = SimConfig(rate_hz=LIMITS.rate_hz, physics_dt=1e-3, duration=10.0, mu=LIMITS.mu)


def stored_sequence() -> list[StepPlan]:
    if not default_plans_path().is_file():
        return []
    return load_step_plans(None, "A", LIMITS)


@pytest.fixture(scope="module")
def sequence_run(model: RobotModel) -> tuple[list[StepPlan], list[tuple[Any, ...]], MultiStepResult]:
    """The stored sequence of case A rolled by the multi-step runner (as ``fivebar-sim --plan --steps``),
    recording the state each step starts from."""
    steps = stored_sequence()
    starts: list[tuple[Any, ...]] = []

    def law(step: int, case: str, q: np.ndarray, qd: np.ndarray, resting: bool) -> ControlParams:
        starts.append((step, case, q.copy(), qd.copy(), resting))
        assert steps[step - 1].case == case
        return steps[step - 1].params

    return steps, starts, roll(model, "A", PAPER_Q0, PAPER_QD0, len(steps), SEQ_CONFIG, params_for_step=law)


def test_stored_sequence_holds_per_step_plans_with_the_starts_they_were_made_for() -> None:
    steps = stored_sequence()
    assert len(steps) >= 2  # step 1 from the Sec. 4.1 start, then at least one from a landing
    first = sec41_start("A")
    assert steps[0].start.distance(first.case, first.q, first.qd, first.resting) == 0.0
    raw = read_sequences(default_plans_path())["A"]
    assert raw["limits"]["mu"] == pytest.approx(0.6) and raw["limits"]["torque_limit"] == pytest.approx(6.0)
    for k, entry in enumerate(raw["steps"], start=1):
        assert entry["step"] == k and entry["case"] == entry["start"]["case"]
        if k > 1:  # planned from a landing: each step's case is the case after the step before
            assert entry["case"] == raw["steps"][k - 2]["landing"]["next_case"]
            assert entry["search"]["evaluations"] > 0 and entry["search"]["region"]
        if not entry["feasible"]:
            assert entry["evidence"]["binding"] in entry["evidence"]["best_margins"]


def test_stored_sequence_rolls_from_the_starts_its_steps_were_made_for(sequence_run: Any) -> None:
    steps, starts, res = sequence_run
    assert res.landings == len(steps) and [s.case for s in res.steps] == [sp.case for sp in steps]
    for sp, (k, case, q, qd, resting) in zip(steps, starts, strict=True):
        assert sp.step == k
        assert sp.start.distance(case, q, qd, resting) <= START_TOL


@pytest.mark.parametrize("k", range(len(stored_sequence())))
def test_stored_sequence_step_meets_its_constraints_independently(model: RobotModel, sequence_run: Any,
                                                                  k: int) -> None:
    """Each step of the stored sequence as the runner rolls it (rest phase, roll, landing), with the
    planner's constraints recomputed from the state trajectory: the floor's reaction by Newton's law
    (in the rest phase the total of both contacts, which is what the friction cone of a rigid floor
    link bounds), the cond of the active mode, the torque, the landing impulse's friction."""
    steps, _starts, res = sequence_run
    seg, rep = res.segments[k], res.steps[k]
    cm, log, params = seg.model, seg.log, steps[k].params
    q, t = np.asarray(log.q), np.asarray(log.t)
    dt = np.diff(t)
    assert np.all(dt > 0) and np.all(dt <= 1.0 / LIMITS.rate_hz + 1e-9)
    com = np.array([cm.com(qk) for qk in q])
    phi_g = np.arctan2(com[:, 1], com[:, 0])
    assert phi_g.max() > math.pi / 2
    crest = int(np.argmax(phi_g > math.pi / 2))
    # the rate at the crest by central differences; where the COG passes the top only at the contact
    # row (step 5's torque profile lands as it passes: the last row), by the backward difference
    after = min(crest + 1, len(t) - 1)
    assert (phi_g[after] - phi_g[crest - 1]) / (t[after] - t[crest - 1]) >= CREST_RATE_MIN * (1 - 1e-3)
    # it ends on the landing of model link 2's far end, and only there
    assert rep.end == "landed" and rep.impact is not None
    assert abs(cm.vertices(q[-1])[1, 1]) < 1e-9 and not np.any(cm.vertices(q[-2])[1:4, 1] <= 0.0)
    assert np.all(np.asarray([cm.vertices(qk)[2:4, 1] for qk in q]) > 0.0)
    tau_cmd, tau = np.asarray(log.torque_commanded), np.asarray(log.torque)
    assert np.abs(tau_cmd).max() <= LIMITS.torque_limit and np.array_equal(tau, tau_cmd)
    v_g = np.array([cm.com_jacobian(qk) @ vk for qk, vk in zip(q, log.qd, strict=True)])
    a_g = np.diff(v_g, axis=0) / dt[:, None]
    reaction = cm.mass * (a_g - cm.gravity_vector)
    normal, tangential = reaction[:, 1], reaction[:, 0]
    r_log = np.asarray(log.reaction)
    logged = r_log[:-1]
    # the difference quotient is the mean force over each period (the torque held), the log the
    # force at its start: they differ by about half the change over the period, which step 5's fast
    # fold makes 0.6 N (where the others stay below 0.07 N); so the tolerance per row is FD_TOL plus
    # half the logged change to the next row (the logged force after the tick's new torque, an upper
    # bound wherever the torque changes little)
    tol = FD_TOL + 0.5 * np.abs(np.diff(r_log, axis=0))
    # a hop's touchdown (the old pivot back on the floor, plastically) is inside its period: there the
    # difference is the mean force with the impulse in it, which the log's instantaneous one is not
    touchdown = (q[:-1, 4] > 0.0) & (q[1:, 4] == 0.0)
    assert touchdown.sum() <= 1
    assert np.all((np.abs(reaction - logged) < tol)[~touchdown])
    assert normal.min() >= NORMAL_FORCE_MARGIN - FD_TOL
    assert np.all(np.abs(tangential) <= LIMITS.mu * normal + FD_TOL)  # the touchdown's impulse too
    shape = tuple(j - 1 for j in SHAPE_JOINTS[cm.case.arrangement])
    for i in range(0, len(q), 10):
        cg, cs = condition_numbers(cm.terms(q[i], log.qd[i]), cm.torque_columns, params.cog_joint - 1, shape)
        assert (cg if log.mode[i] == "cog" else cs) <= LIMITS.cond_limit
    # the sticking landing needs no more friction than mu
    assert rep.impact.impulse_ratio <= LIMITS.mu
    stored = read_sequences(default_plans_path())["A"]["steps"][k]["result"]
    act = [list(model.robot.encoder_joints).index(j) for j in model.robot.actuated_joints]
    omega = np.array([cm.case.to_physical_rate(v)[act] for v in log.qd])
    assert float(np.sum(np.abs(tau * omega)) / LIMITS.rate_hz) == pytest.approx(stored["energy"], abs=1e-3)


def test_tiny_sequence_plan_round_trips_through_the_file_and_fivebar_sim(
        model: RobotModel, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plans.yaml"
    doc = yaml.safe_load(default_plans_path().read_text())
    doc.pop("sequences", None)  # step 1 then comes from the per-case plan of A
    out.write_text(yaml.safe_dump(doc))
    code = plan_cli.main(["--case", "A", "--steps", "2", "--from-step", "2", "--budget", "30", "--maxiter", "1",
                          "--out", str(out)])
    text = capsys.readouterr().out
    assert "step 1 (A): stored plan: landed" in text and "step 2 (B): stage 1" in text
    seq = load_step_plans(out, "A", LIMITS, allow_infeasible=True)
    assert [s.case for s in seq] == ["A", "B"] and code == (0 if seq[1].feasible else 1)
    assert seq[0].params == load_plan(out, "A", LIMITS)
    assert read_plans(out) == doc["plans"]  # the per-case plans are kept
    # step 2's stored start is step 1's landing, as the planner's evaluation finds it
    _ev, res1 = evaluate_step(model, seq[0].start, seq[0].params, LIMITS, strict=True)
    assert res1 is not None
    nxt = next_start(seq[0].start, res1)
    assert nxt is not None and seq[1].start.distance(nxt.case, nxt.q, nxt.qd, nxt.resting) == 0.0
    assert nxt.resting  # a landing of this chain stops link 2: the next step starts lying on it
    assert sim_cli.main(["--plan", "--plans-file", str(out), "--steps", "2", "--mu", "0.6", "--torque-limit", "6",
                         "--rate", "1000", "--duration", "4"]) == 0
    text = capsys.readouterr().out
    assert "the sequence's plan of step 2" in text and "off its design point" not in text
    # --from-step needs --steps; --steps needs one case
    assert plan_cli.main(["--case", "A", "--from-step", "2", "--out", str(out)]) == 2
    assert plan_cli.main(["--case", "A", "B", "--steps", "2", "--out", str(out)]) == 2


def test_load_step_plans_rejects_what_it_must(tmp_path: Path, plans_file: Path) -> None:
    start = sec41_start("A").as_dict()
    params = {"strategy": "switching", "kappa": 0.8, "cog_joint": 2}
    seq = {"limits": LIMITS.as_dict(), "steps": [
        {"step": 1, "case": "A", "start": start, "feasible": True, "params": params},
        {"step": 2, "case": "B", "start": {**start, "case": "B", "resting": True}, "feasible": False,
         "params": params}]}
    doc = yaml.safe_load(plans_file.read_text())
    path = tmp_path / "seq.yaml"
    path.write_text(yaml.safe_dump({**doc, "sequences": {"A": seq}}))
    assert [s.case for s in load_step_plans(path, "A", LIMITS)] == ["A"]  # up to the first infeasible step
    got = load_step_plans(path, "A", LIMITS, allow_infeasible=True)
    assert [s.step for s in got] == [1, 2] and got[1].start.resting and got[1].params.torque_limit == (6.0, 6.0)
    assert load_step_plans(path, "B", LIMITS) == [] and load_step_plans(plans_file, "A", LIMITS) == []
    assert read_plans(path) == doc["plans"]  # an older reader sees the same per-case plans
    with pytest.raises(ConfigError, match="made for mu=0.6, asked for mu=1.0"):
        load_step_plans(path, "A", Limits(mu=1.0))
    for change, match in ((lambda s: s["steps"][1].update(step=3), "step=3, expected 2"),
                          (lambda s: s["steps"][0]["start"].update(q=[1.0, 2.0]), "start.q"),
                          (lambda s: s["steps"][0]["start"].update(resting="yes"), "start.resting"),
                          (lambda s: s["steps"][0].update(case="C"), "differs from its start's case"),
                          (lambda s: s["steps"][0]["params"].update(kappa="x"), "kappa='x'")):
        bad = yaml.safe_load(yaml.safe_dump(seq))
        change(bad)
        path.write_text(yaml.safe_dump({**doc, "sequences": {"A": bad}}))
        with pytest.raises(ConfigError, match=match):
            load_step_plans(path, "A", LIMITS, allow_infeasible=True)


def test_static_lift_bounds_what_a_slow_lift_from_lying_can_do(model: RobotModel) -> None:
    """Lying on the floor link, the holding torques of a shape by static equilibrium; recomputed here
    for the best shapes by the pinned model's own balance (the floor's moment on phi >= 0 while it
    lies, < 0 once the COG is beyond the pivot)."""
    b = static_lift(model, "B", 6.0, n=31)
    e = static_lift(model, "E", 6.0, n=31)
    assert b.shapes > 100 and e.shapes > 100
    assert b.max_phi_g_deg > 90.0 and b.torque_to_tip <= 6.0  # B can tip over slowly
    assert e.max_phi_g_deg < 90.0 and e.torque_to_tip > 6.0  # E cannot within 6 N m
    assert static_lift(model, "E", e.torque_to_tip + 1e-9, n=31).max_phi_g_deg >= 90.0
    # the balance it uses, checked through the rest phase's dynamics (multistep.rest_accelerations): the
    # pentagon lying in E under its holding torques stays at rest, with the floor pushing at the old pivot
    from fivebar_ros.model import kinematics as kin
    from fivebar_ros.sim.multistep import rest_accelerations
    from fivebar_ros.sim.simulator import RollingSimulator

    cm = model.case_model("E")
    q = np.array([*PAPER_Q0[:4], 0.0])
    _m, grav = cm.mass_and_bias(q, np.zeros(5))
    A = np.zeros((5, 5))
    A[:, :2], A[:, 2:4], A[4, 4] = cm.torque_columns, kin.psi(q[:4], cm.lengths).T, 1.0
    tau = np.linalg.solve(A, grav)[:2]
    qdd, push = rest_accelerations(RollingSimulator(cm, None, SimConfig()), q, np.zeros(5), cm.torque_columns @ tau)
    assert np.abs(qdd).max() < 1e-9 and push > 0.0


def test_a_single_case_plan_keeps_the_stored_sequences(tmp_path: Path) -> None:
    out = tmp_path / "plans.yaml"
    out.write_text(default_plans_path().read_text())
    before = read_sequences(out)
    assert plan_cli.main(["--case", "A", "--budget", "29", "--maxiter", "1", "--out", str(out), "--quiet"]) == 0
    assert read_sequences(out) == before


def _lying_start(case: str = "E") -> StepStart:
    """The pentagon lying on the case's floor link at rest (a start like step 5's after a rest landing)."""
    return StepStart(case=case, q=(*PAPER_Q0[:4], 0.0), qd=(0.0,) * 5, resting=True)


def test_torque_profile_is_what_is_sent_through_the_rest_phase_and_the_roll(model: RobotModel) -> None:
    """The evidence search's open-loop profile replaces the law's torque in the rest phase and in the
    roll (the runner passes one law object to both), up to its last knot; after it the law runs."""
    prof = TorqueProfile(knots=(0.0, 0.1, 0.2), values=((0.0, 0.0), (2.0, -1.5), (-1.0, 0.5)))
    res = simulate_step(model, _lying_start(), PROFILE_LAW, LIMITS, strict=False, profile=prof)
    log = res.segments[0].log
    t = np.asarray(log.t) - log.t[0]
    tau = np.asarray(log.torque)
    inside = t <= 0.2 - 1e-9
    assert inside.sum() >= 150
    expected = np.array([prof.at(float(v)) for v in t[inside]])
    assert np.allclose(tau[inside], expected, atol=1e-12)
    assert np.allclose(np.asarray(log.torque_commanded)[inside], expected, atol=1e-12)
    after = ~inside
    if after.any():  # the law's own torques afterwards (not the profile's held last value)
        assert not np.allclose(tau[after][:5], prof.at(0.2))
    # the law with no profile sends something else from the first step on
    plain = simulate_step(model, _lying_start(), PROFILE_LAW, LIMITS, strict=False).segments[0].log
    assert not np.allclose(np.asarray(plain.torque)[1:20], tau[1:20])


def test_profile_lift_reports_an_evaluation_its_profile_reproduces(model: RobotModel) -> None:
    """A tiny profile search: the best profile it reports, re-run, measures exactly as reported, keeps
    its torques inside the bound, and the evidence entry names the region and the binding constraint."""
    out = profile_lift(model, _lying_start(), LIMITS, budget=6, knots=4, horizon=0.3)
    assert out.evaluations == 6
    vals = np.asarray(out.profile.values)
    assert vals.shape == (4, 2) and np.abs(vals).max() <= 0.99 * LIMITS.torque_limit
    again, _res = evaluate_step(model, _lying_start(), PROFILE_LAW, LIMITS, strict=False, profile=out.profile)
    assert again.margins == pytest.approx(out.evaluation.margins, abs=1e-12)
    d = out.as_dict()
    assert d["evaluations"] == 6 and len(d["knots_s"]) == 4 and d["binding"] == out.evaluation.binding
    assert d["feasible"] is out.feasible
    with pytest.raises(ConfigError):
        profile_lift(model, _lying_start(), LIMITS, knots=1)


def test_a_torque_profile_plan_round_trips_through_the_plans_format() -> None:
    """A profile law (control/law.py's ``profile`` mode) is stored and read back exactly; a law-setting
    plan's entry has no profile keys; malformed profiles are refused with the value."""
    from fivebar_ros.control.plans import params_from_dict, params_to_dict

    prof = TorqueProfile(knots=(0.0, 0.25, 0.5), values=((1.5, -2.0), (0.0, 5.9), (-5.9, 0.25)))
    law = prof.params()
    assert law.strategy == PROFILE_LAW.strategy and law.profile_t == prof.knots
    d = params_to_dict(law)
    assert d["profile_t"] == [0.0, 0.25, 0.5] and d["profile_torque"][2] == [-5.9, 0.25]
    assert params_from_dict(d) == law
    assert "profile_t" not in params_to_dict(ControlParams())
    bad = dict(d, profile_torque=[[1.0, 2.0], [3.0], [4.0, 5.0]])
    with pytest.raises(ConfigError, match="profile_torque"):
        params_from_dict(bad, "here")
    with pytest.raises(ConfigError, match="here: .*profile_t"):
        params_from_dict(dict(d, profile_t=[0.0, 0.5]), "here")


def test_a_profile_of_a_laws_own_torques_replays_it_and_is_stored_as_a_plan(model: RobotModel, tmp_path: Path) -> None:
    """Cross-check of the law's ``profile`` mode against the law itself: the torques the stored step-3
    plan (case C, lying after B's rest landing) sends at its ticks, as a profile with a knot at each
    tick up to the top, give the same trajectory bit for bit up to there; then the profile law's shape
    mode lands it within the limits. Stored by the planner's profile path (``_profile_plan``,
    ``write_sequence_step``), it reads back as the same law, as the controller loads it."""
    import math

    from fivebar_ros.control.plans import load_step_plans, params_from_dict
    from fivebar_ros.planning.planner import (PAPER_VECTOR, PlanResult, ProfileLift, _profile_plan,
                                              write_sequence_step)

    seq = yaml.safe_load(default_plans_path().read_text())["sequences"]["A"]
    entry = seq["steps"][2]
    st = entry["start"]
    start = StepStart(case=st["case"], q=tuple(st["q"]), qd=tuple(st["qd"]), resting=st["resting"],
                      released=st["released"], t=st["t"])
    law = params_from_dict(entry["params"])
    ev, res = evaluate_step(model, start, law, LIMITS, strict=True)
    assert res is not None and ev.feasible
    log = res.segments[0].log
    t = np.asarray(log.t) - log.t[0]
    n = int(np.argmax(np.asarray(log.phi_g) > math.pi / 2)) + 1  # up to the first row past the top
    prof = TorqueProfile(knots=tuple(float(v) for v in t[:n]),
                         values=tuple((float(a), float(b)) for a, b in np.asarray(log.torque)[:n]))
    pev, pres = evaluate_step(model, start, PROFILE_LAW, LIMITS, strict=False, profile=prof)
    assert pres is not None
    plog = pres.segments[0].log
    assert np.array_equal(np.asarray(plog.q)[:n], np.asarray(log.q)[:n])
    assert set(plog.mode[: n - 1]) == {"profile"} and plog.mode[n] == "shape"
    assert pev.feasible, pev.margins
    family = PlanResult(case=start.case, limits=LIMITS, feasible=False, params=law, vector=tuple(PAPER_VECTOR),
                        cog_joint=2, evaluation=ev, strict_evaluation=ev, evaluations=7, seconds=1.0, start=start,
                        step=3)
    lift = ProfileLift(case=start.case, limits=LIMITS, profile=prof, evaluation=pev, evaluations=1, seconds=0.5)
    found = _profile_plan(model, start, LIMITS, family, lift, None, None, None, lambda _m: None)
    assert found is not None
    plan, sev, _sres = found
    assert plan.feasible and sev.feasible and plan.params.profile_t == prof.knots
    # stored as step 3 after the sequence's first two steps, and read back as the controller reads it
    out = tmp_path / "plans.yaml"
    raw = yaml.safe_load(default_plans_path().read_text())
    raw["sequences"]["A"]["steps"] = raw["sequences"]["A"]["steps"][:2]
    out.write_text(yaml.safe_dump(raw, sort_keys=False))
    write_sequence_step(out, "A", LIMITS, plan)
    stored = yaml.safe_load(out.read_text())["sequences"]["A"]["steps"][2]
    assert "vector" not in stored and "torque profile" in stored["search"]["method"]
    steps = load_step_plans(out, "A", LIMITS)
    assert steps[2].params == plan.params
    # and a profile that does not carry the step is no plan
    short = ProfileLift(case=start.case, limits=LIMITS, profile=prof, evaluation=replace_margins(ev, goal=-1.0),
                        evaluations=1, seconds=0.5)
    assert _profile_plan(model, start, LIMITS, family, short, None, None, None, lambda _m: None) is None


def replace_margins(ev: Any, **margins: float) -> Any:
    """A copy of an Evaluation with some margins replaced."""
    from dataclasses import replace

    return replace(ev, margins={**ev.margins, **margins})


def test_profile_cma_stops_at_a_warm_start_that_is_feasible_and_reports_the_best_otherwise(model: RobotModel) -> None:
    """CMA-ES refinement (planner.profile_cma): a warm profile already feasible at the true limits (the
    stored step-3 plan's own torques, replayed) ends the search at once, unchanged; from a profile
    that does nothing (zeros, lying in E) a small budget returns its best, evaluated at the true limits,
    not feasible, and the entry names the method; bad settings are refused."""
    import math

    from fivebar_ros.control.plans import params_from_dict
    from fivebar_ros.planning.planner import profile_cma

    entry = yaml.safe_load(default_plans_path().read_text())["sequences"]["A"]["steps"][2]
    st = entry["start"]
    start = StepStart(case=st["case"], q=tuple(st["q"]), qd=tuple(st["qd"]), resting=st["resting"],
                      released=st["released"], t=st["t"])
    _ev, res = evaluate_step(model, start, params_from_dict(entry["params"]), LIMITS, strict=True)
    assert res is not None
    log = res.segments[0].log
    n = int(np.argmax(np.asarray(log.phi_g) > math.pi / 2)) + 1
    replay = TorqueProfile(knots=tuple(float(v) for v in np.asarray(log.t)[:n] - log.t[0]),
                           values=tuple((float(a), float(b)) for a, b in np.asarray(log.torque)[:n]))
    out = profile_cma(model, start, LIMITS, replay, budget=50)
    assert out.feasible and out.evaluations == 1 and out.profile == replay and out.method == "cma"
    lying = _lying_start()
    zeros = TorqueProfile(knots=(0.0, 0.1, 0.2, 0.3), values=((0.0, 0.0),) * 4)
    small = profile_cma(model, lying, LIMITS, zeros, budget=5)
    assert not small.feasible and small.evaluations >= 5
    again, _ = evaluate_step(model, lying, PROFILE_LAW, LIMITS, strict=False, profile=small.profile)
    assert again.margins == pytest.approx(small.evaluation.margins, abs=1e-12)
    assert np.abs(np.asarray(small.profile.values)).max() <= 0.99 * LIMITS.torque_limit
    assert small.as_dict()["method"].startswith("CMA-ES")
    with pytest.raises(ConfigError, match="mu_margin"):
        profile_cma(model, lying, LIMITS, zeros, mu_margin=LIMITS.mu)


def test_a_plan_is_judged_with_the_robots_actuation_when_the_limits_carry_it(model: RobotModel) -> None:
    """Limits with a robot's torque gains and joint friction simulate a candidate with them: the applied
    torque is the gain times the sent one, joint friction takes energy out of the roll, and the limits
    stay equal to the ideal ones (a warm start across robots) while their stored form is unchanged."""
    law = load_plan(None, "A", LIMITS)
    start = StepStart(case="A", q=tuple(float(v) for v in PAPER_Q0), qd=tuple(float(v) for v in PAPER_QD0))
    actuated = replace(LIMITS, torque_gain=(0.9, 1.1),
                       joint_friction=tuple((j, 0.05, 0.02) for j in model.robot.loop_joints)).validate()
    assert actuated == LIMITS and actuated.as_dict() == LIMITS.as_dict()
    ideal = simulate_step(model, start, law, LIMITS, strict=False).segments[0].log
    other = simulate_step(model, start, law, actuated, strict=False).segments[0].log
    n = min(len(ideal.t), len(other.t))
    columns = model.case_model("A").torque_columns
    applied = np.asarray(other.torque)[:n] * [0.9, 1.1]  # the clamped torque sent, times each motor's gain
    assert np.allclose(np.asarray(other.tau_model)[:n], applied @ columns.T, atol=1e-12)
    assert np.abs(np.asarray(other.torque)[:n]).max() > 1.0  # the motors work (the check is not vacuous)
    assert not np.allclose(np.asarray(ideal.phi_g)[:n], np.asarray(other.phi_g)[:n], atol=1e-3)
    # the single roll-overs (fivebar-plan --case X) are judged with it too
    one_ideal = simulate(model.case_model("A"), law, LIMITS, strict=False)
    one_other = simulate(model.case_model("A"), law, actuated, strict=False)
    assert np.allclose(np.asarray(one_other.tau_model)[:50], (np.asarray(one_other.torque)[:50] * [0.9, 1.1]) @ columns.T,
                       atol=1e-12)
    assert max(one_other.phi_g) < max(one_ideal.phi_g)
    with pytest.raises(ConfigError, match="torque_gain"):
        replace(LIMITS, torque_gain=(0.0, 1.0)).validate()
    with pytest.raises(ConfigError, match="joint_friction"):
        replace(LIMITS, joint_friction=(("left_motor_joint", -0.1, 0.0),)).validate()


def test_the_actuators_file_of_the_identification_gives_the_planners_actuation(tmp_path: Path,
                                                                              model: RobotModel) -> None:
    """``fivebar-plan --actuators`` reads fivebar-identify's actuators.yaml: the gains in the actuated
    joints' order, each listed joint's friction; a bad or foreign file is refused naming the entry."""
    robot = model.robot
    doc = {"friction": {j: {"coulomb": 0.01 * (i + 1), "coulomb_std": 1e-4, "viscous": 0.002 * i, "viscous_std": 1e-4}
                        for i, j in enumerate(robot.loop_joints)},
           "torque_gain": {j: {"gain": g, "gain_std": 1e-3} for j, g in zip(robot.actuated_joints, (1.02, 0.97), strict=True)}}
    path = tmp_path / "actuators.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    gains, friction = read_actuators(path, robot.actuated_joints, robot.loop_joints)
    assert gains == (1.02, 0.97)
    assert friction == tuple((j, 0.01 * (i + 1), 0.002 * i) for i, j in enumerate(robot.loop_joints))
    bad = {"torque_gain": {robot.actuated_joints[0]: {"gain": 1.0}}}  # one motor missing
    path.write_text(yaml.safe_dump(bad), encoding="utf-8")
    with pytest.raises(ConfigError, match=f"torque_gain.{robot.actuated_joints[1]}"):
        read_actuators(path, robot.actuated_joints, robot.loop_joints)
    doc["friction"]["elbow_joint"] = {"coulomb": 0.1, "viscous": 0.0}
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    with pytest.raises(ConfigError, match="elbow_joint"):
        read_actuators(path, robot.actuated_joints, robot.loop_joints)
    out = tmp_path / "plans.yaml"
    assert plan_cli.main(["--case", "A", "--actuators", str(path), "--out", str(out)]) == 2
    assert plan_cli.main(["--case", "A", "--actuators", str(tmp_path / "none.yaml"), "--out", str(out)]) == 2
    assert not out.exists()


def test_replay_feedback_starts_the_next_step_where_the_tracked_step_lands(
        model: RobotModel, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--replay-feedback``: the stored step before ``--from-step`` is re-simulated with the feedback
    stored with it. On a robot whose motors are 7 % weak the plan's law alone slips in step 1, so the
    plain replay refuses to start step 2 (exit 2, the file unchanged); with its feedback step 1 lands
    (using more torque than its plan: the outcome counts, as in a run), and step 2 is planned from
    that landing, not from the stored one."""
    out = tmp_path / "plans.yaml"
    out.write_bytes(default_plans_path().read_bytes())
    before = out.read_bytes()
    robot = model.robot
    actuators = tmp_path / "actuators.yaml"
    actuators.write_text(yaml.safe_dump({"torque_gain": {j: {"gain": 0.93} for j in robot.actuated_joints},
                                         "friction": {}}), encoding="utf-8")
    flags = ["--case", "A", "--steps", "2", "--from-step", "2", "--budget", "20", "--maxiter", "1",
             "--actuators", str(actuators), "--out", str(out)]
    assert plan_cli.main(flags) == 2
    assert "step 1 (A): stored plan: slip" in capsys.readouterr().out and out.read_bytes() == before
    stored = load_step_plans(out, "A", LIMITS)[1].start
    plan_cli.main([*flags, "--replay-feedback"])
    assert "step 1 (A): stored plan with its feedback: landed" in capsys.readouterr().out
    tracked = load_step_plans(out, "A", LIMITS, allow_infeasible=True)[1].start
    assert tracked.case == stored.case == "B"
    assert stored.distance(tracked.case, tracked.q, tracked.qd, tracked.resting) > 1e-4
