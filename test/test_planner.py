"""Planner (issue 12): stored plans checked by an independent evaluation, plan loading, strategy auto.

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
from pathlib import Path

import numpy as np
import pytest
import yaml

from fivebar_ros.cli import plan as plan_cli
from fivebar_ros.cli import sim as sim_cli
from fivebar_ros.control.law import (AUTO_SAFETY_FACTOR, SHAPE_JOINTS, ControlParams, SwitchingController,
                                 condition_numbers)
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import ConfigError
from fivebar_ros.planning.planner import (CREST_RATE_MIN, NORMAL_FORCE_MARGIN, PLANS_VERSION, Limits, default_plans_path, evaluate,
                                 load_plan, params_for, params_from_vector, read_plans, simulate, warm_start)
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0

LIMITS = Limits()  # the issue's: mu 0.6, 6 N m, cond 200, 1000 Hz, 3 s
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
