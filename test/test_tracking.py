"""The feedback along the plans (fivebar_ros.control.tracking, fivebar_ros.planning.tracking_design).

- the linearisation of the simulator's control period (finite differences of its RK4 and projection)
  against a second method (the law's forward dynamics, Eq. 14, linearised and discretised exactly);
- the finite-horizon Riccati recursion against scipy's algebraic Riccati solution (a long horizon of
  a constant system converges to it);
- the stored gains reload bit for bit (a file written and read back; the package's own plans file);
- the feedback reduces a seeded start deviation (closed vs open loop on the same perturbation), and
  its growth from landing to landing over the full turn stays below 1;
- saturation stays a separate, visible step; a NaN never reaches the output; bad data is refused
  naming the value.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import yaml

from fivebar_ros.control import plans as plan_io
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.control.tracking import NU, NX, Tracking, TrackingLaw, minimal_state
from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.planning import tracking_design as td
from fivebar_ros.planning import tracking_eval as te
from fivebar_ros.sim.simulator import RollingSimulator


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load()


@pytest.fixture(scope="module")
def limits() -> plan_io.Limits:
    return plan_io.Limits()


@pytest.fixture(scope="module")
def config(limits: plan_io.Limits):  # type: ignore[no-untyped-def]
    return td.sequence_config(limits)


@pytest.fixture(scope="module")
def first_step(model: RobotModel, config):  # type: ignore[no-untyped-def]
    """Step 1 of the stored full turn, rolled on the nominal model: its reference."""
    seq = plan_io.load_step_plans(None, "A", plan_io.Limits())[:1]
    return td.references(td.nominal_run(model, seq, config))[0]


def _toy_tracking(n: int = 4, gain: float = 0.0) -> Tracking:
    return Tracking(joints=(0, 3), phase=tuple(1.0 + 0.1 * k for k in range(n)),
                    x_ref=tuple((5.0, 1.25, 0.3, 0.0, 0.0, 1.0) for _ in range(n)),
                    u_ref=tuple((0.5 * k, -0.25 * k) for k in range(n)),
                    gain=tuple(tuple([gain] * (NX * NU)) for _ in range(n)), rate_hz=1000.0).validate()


def test_two_linearisations_agree_along_a_planned_step(first_step, config) -> None:  # type: ignore[no-untyped-def]
    """A, B of one control period: the simulator's own step differentiated (Pinocchio's constrained
    forwardDynamics with the Baumgarte terms, RK4, the loop's projection), against the law's forward
    dynamics (the 8x8 system of Eq. 14) linearised in continuous time at the period's start and held
    over it by the matrix exponential. The second freezes the linearisation over the period, so they
    differ by O(T^2) in A (O(T) relative to A - I, the period's increment): at 1 ms by < 0.5 % of the
    increment, and halving the period halves that; B agrees to 1e-4."""
    ref = first_step
    for k in (0, len(ref.q) // 3, 2 * len(ref.q) // 3, len(ref.q) - 3):
        assert not ref.lying[k]
        errs = []
        for period in (1e-3, 5e-4):
            sim = RollingSimulator(ref.model, None, replace(config, physics_dt=period, rate_hz=1.0 / period))
            A1, B1 = td.discrete_linearisation(sim, ref.q[k], ref.qd[k], ref.torque[k], False, period, ref.joints)
            A2, B2 = td.continuous_linearisation(ref.model, ref.q[k], ref.qd[k], ref.torque[k], period, ref.joints)
            errs.append(np.linalg.norm(A1 - A2) / np.linalg.norm(A1 - np.eye(NX)))
            assert np.linalg.norm(B1 - B2) <= 1e-4 * np.linalg.norm(B1), (k, period)
            # and it is a dynamics, not the identity: the period moves the angles by the rates
            assert np.allclose(A1[:3, 3:], period * np.eye(3), rtol=0.05, atol=1e-5)
            assert np.abs(B1[3:]).max() > 1e-4
        assert errs[0] < 5e-3, (k, errs)
        assert 1.7 < errs[0] / errs[1] < 2.3, (k, errs)


def test_full_state_inverts_the_minimal_coordinates(first_step) -> None:  # type: ignore[no-untyped-def]
    """The closure's dependent joints and rates from (theta_a, theta_b, phi, rates) give back the state."""
    ref = first_step
    for k in (0, len(ref.q) // 2):
        x = np.array(minimal_state(ref.q[k], ref.qd[k], ref.joints))
        q, qd = td.full_state(ref.model, x, ref.joints, ref.q[k])
        assert np.allclose(q, ref.q[k], atol=1e-9) and np.allclose(qd, ref.qd[k], atol=1e-8)


def test_riccati_converges_to_the_algebraic_solution() -> None:
    """A long horizon of a constant, controllable system: the backward recursion's first gain equals
    the infinite-horizon gain from scipy's discrete algebraic Riccati solver (another method)."""
    rng = np.random.default_rng(3)
    A = np.eye(NX) + 0.01 * rng.standard_normal((NX, NX))
    B = 0.01 * rng.standard_normal((NX, NU))
    Q, R = np.diag(rng.uniform(1, 10, NX)), np.diag(rng.uniform(0.5, 2, NU))
    gains, P0 = td.riccati([A] * 6000, [B] * 6000, Q, R, Q)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    assert np.allclose(gains[0], K, rtol=1e-6, atol=1e-9)
    assert np.allclose(P0, P, rtol=1e-6)
    # a cross term: the same as the recursion on the transformed system (u = v - R^-1 N' x)
    N = 0.1 * rng.standard_normal((NX, NU))
    g_n, _ = td.riccati([A] * 6000, [B] * 6000, Q, R, Q, Ns=[N] * 6000)
    Ri = np.linalg.inv(R)
    g_t, _ = td.riccati([A - B @ Ri @ N.T] * 6000, [B] * 6000, Q - N @ Ri @ N.T, R, Q)
    assert np.allclose(g_n[0], g_t[0] + Ri @ N.T, rtol=1e-6, atol=1e-9)


def test_stored_gains_reload_bit_for_bit(tmp_path: Path) -> None:
    """A tracking written into a plans file by the design's writer and read by the loader is the same
    object, every float bit for bit (tuples compare exactly), through the flow-style rows."""
    rng = np.random.default_rng(7)
    n = 6
    tr = Tracking(joints=(1, 3), phase=tuple(np.cumsum(rng.uniform(1e-4, 0.1, n)).tolist()),
                  x_ref=tuple(tuple(rng.standard_normal(NX).tolist()) for _ in range(n)),
                  u_ref=tuple(tuple((rng.standard_normal(NU) * 3).tolist()) for _ in range(n)),
                  gain=tuple(tuple((rng.standard_normal(NX * NU) * 1e3).tolist()) for _ in range(n)),
                  rate_hz=1000.0).validate()
    path = tmp_path / "plans.yaml"
    path.write_text(plan_io.default_plans_path().read_text(encoding="utf-8"), encoding="utf-8")
    td.store(path, "A", [tr])
    seq = plan_io.load_step_plans(path, "A", plan_io.Limits(), tracking=True)
    assert seq[0].params.tracking_gains == tr
    back = seq[0].params.tracking_gains
    assert back is not None
    assert all(a.hex() == b.hex() for ra, rb in zip(back.gain, tr.gain, strict=True)
               for a, b in zip(ra, rb, strict=True))
    # without asking for it the law is the plan's alone
    assert plan_io.load_step_plans(path, "A", plan_io.Limits())[0].params.tracking_gains is None


def test_the_package_plans_carry_feedback_that_reloads_identically() -> None:
    """config/plans.yaml: every step of the full turn and plans A-D have stored gains; two loads give
    equal objects, and the stored knots are the phases of the plan's own run (strictly increasing)."""
    a = plan_io.load_step_plans(None, "A", plan_io.Limits(), tracking=True)
    b = plan_io.load_step_plans(None, "A", plan_io.Limits(), tracking=True)
    assert len(a) == 5 and all(sp.params.tracking_gains is not None for sp in a)
    assert [sp.params.tracking_gains for sp in a] == [sp.params.tracking_gains for sp in b]
    for case in te.SINGLE_CASES:
        assert plan_io.load_plan(None, case, plan_io.Limits(), tracking=True).tracking_gains is not None
    raw = yaml.safe_load(plan_io.default_plans_path().read_text(encoding="utf-8"))
    stored = raw["sequences"]["A"]["steps"][0]["tracking"]
    assert tuple(stored["phase"]) == a[0].params.tracking_gains.phase  # type: ignore[union-attr]


def test_feedback_reduces_a_seeded_deviation(model: RobotModel, config) -> None:  # type: ignore[no-untyped-def]
    """The same seeded start deviation (minimal coordinates, 1e-3 rad and 1e-2 rad/s at most), step 1
    of the full turn with and without its stored feedback: with it the state after the landing is at
    least 10x closer to the nominal run's."""
    rng = np.random.default_rng(11)
    d = rng.standard_normal(NX)
    dx0 = 1e-3 * d / np.abs(d).max() * np.array([1, 1, 1, 10, 10, 10])
    out = {}
    for tracking in (False, True):
        seq = te.load_sequence(tracking)[:1]
        out[tracking] = te.deviation_growth(model, seq, config, dx0)
    assert out[False].start == out[True].start > 0
    assert len(out[False].landings) == len(out[True].landings) == 1
    assert out[True].landings[0] < 0.1 * out[False].landings[0], (out[True].landings, out[False].landings)


def test_growth_from_landing_to_landing_is_below_one_with_feedback(model: RobotModel, config) -> None:  # type: ignore[no-untyped-def]
    """Over the full turn, a seeded start deviation shrinks at every landing with the feedback (the
    deviation after each landing below the one before, until it reaches round-off)."""
    rng = np.random.default_rng(5)
    d = rng.standard_normal(NX)
    dx0 = 1e-3 * d / np.abs(d).max() * np.array([1, 1, 1, 10, 10, 10])
    g = te.deviation_growth(model, te.load_sequence(True), config, dx0)
    assert len(g.landings) == 5
    devs = [g.start, *g.landings]
    for before, after in zip(devs, devs[1:], strict=False):
        assert after < before or after < 1e-12, devs
    assert g.per_step < 1.0


def test_saturation_is_a_separate_visible_step(model: RobotModel) -> None:
    """A large deviation asks the feedback for more than the limit: the commanded torque (before
    saturation) is the reference plus the correction, the sent one is clamped and flagged."""
    cm = model.case_model("A")
    tr = _toy_tracking(gain=50.0)
    law = SwitchingController(cm, ControlParams(tracking_gains=tr))
    q = np.array([5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172, 0.35])
    qd = np.array([0.0, 0.0, 0.0, 0.0, 1.19])
    res = law.step(0.0, q, qd)
    assert res.feedback is not None
    assert np.all(np.abs(res.torque_commanded) > 6.0)
    assert res.saturated and np.all(np.abs(res.torque) == 6.0)
    assert np.array_equal(np.sign(res.torque), np.sign(res.torque_commanded))
    x_ref, u_ref, _ = TrackingLaw(tr).reference(res.phase)
    assert np.allclose(res.torque_commanded, u_ref + res.feedback, rtol=0, atol=1e-12)
    # the prediction the simulator takes the floor reaction from is under the clamped torque
    assert np.isfinite(res.qdd).all()


def test_phase_latch_and_interpolation() -> None:
    """The phase only grows; between knots the reference is linear in it; outside it is held."""
    law = TrackingLaw(_toy_tracking())
    x, u, _ = law.reference(1.15)
    assert np.allclose(u, (0.75, -0.375))
    assert np.allclose(law.reference(0.0)[1], (0.0, 0.0)) and np.allclose(law.reference(9.0)[1], (1.5, -0.75))
    q = np.array([5.0, 0.0, 0.0, 1.25, 0.3])
    qd = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    law.feedback(1.2, q, qd)
    assert law.phase == 1.2
    tau, corr = law.feedback(1.05, q, qd)  # phi_G fell back: the reference stays at 1.2
    assert law.phase == 1.2 and np.allclose(tau, (1.0, -0.5)) and np.allclose(corr, 0.0)
    law.reset()
    assert law.phase == -math.inf


def test_nan_never_reaches_the_output(model: RobotModel) -> None:
    """A non-finite state is refused before the feedback; a feedback that overflows leaves the law's own
    torque (finite), never a NaN or inf on the output."""
    cm = model.case_model("A")
    q = np.array([5.026548245743669, 1.8849555921538759, 1.2566370614359172, 1.2566370614359172, 0.35])
    qd = np.array([0.0, 0.0, 0.0, 0.0, 1.19])
    law = SwitchingController(cm, ControlParams(tracking_gains=_toy_tracking(gain=1e308)))
    plain = SwitchingController(cm, ControlParams())
    res = law.step(0.0, q, qd + 1.0)
    assert res.feedback is None and np.isfinite(res.torque).all()
    assert np.array_equal(res.torque, plain.step(0.0, q, qd + 1.0).torque)
    bad = qd.copy()
    bad[4] = math.nan
    with pytest.raises(InputError, match="finite"):
        law.step(0.0, q, bad)


def test_bad_tracking_data_is_refused_naming_the_value() -> None:
    good = _toy_tracking().as_dict()
    for change, match in (({"phase": [1.0, 1.1, 1.1, 1.3]}, "strictly increasing; knot 2 .* follows knot 1"),
                          ({"joints": [0, 0]}, "joints"), ({"rate_hz": -1.0}, "rate_hz"),
                          ({"gain": good["gain"][:3]}, "gain has 3 rows"), ({"extra": 1}, "unknown tracking keys")):
        with pytest.raises(ConfigError, match=match):
            Tracking.from_dict({**good, **change}, "plan")
    bad_x = [list(r) for r in good["x_ref"]]
    bad_x[1][2] = float("nan")
    with pytest.raises(ConfigError, match="x_ref row 1"):
        Tracking.from_dict({**good, "x_ref": bad_x}, "plan")
    with pytest.raises(ConfigError, match="tracking_gains="):
        ControlParams(tracking_gains="on").validate()  # type: ignore[arg-type]


def test_without_tracking_the_law_is_unchanged(model: RobotModel) -> None:
    """``tracking`` None (the default) is today's law, bit for bit, along a real trajectory."""
    cm = model.case_model("A")
    sim = RollingSimulator(cm, SwitchingController(cm, ControlParams()))
    log = sim.run()
    a, b = SwitchingController(cm, ControlParams()), SwitchingController(cm, ControlParams(tracking_gains=None))
    for t, q, qd in list(zip(log.t, log.q, log.qd, strict=True))[::50]:
        ra, rb = a.step(t, q, qd), b.step(t, q, qd)
        assert np.array_equal(ra.torque, rb.torque) and ra.mode == rb.mode and rb.feedback is None


def test_a_stored_start_is_kept_on_its_robot_and_moved_onto_another_robots_loop() -> None:
    """The feedback of another robot (an identified one) is designed from the stored starts: on the
    robot they were stored for they are used bit for bit; on a robot of other link lengths the shape is
    moved onto its loop (closing it to 1e-9 m) and the rates onto its tangent, a small move."""
    from fivebar_ros.model import kinematics as kin
    from fivebar_ros.model.plant_description import UncertaintySet

    start = plan_io.load_step_plans(None, "A")[0].start
    q0, qd0 = np.array(start.q), np.array(start.qd)
    nominal = RobotModel.load().case_model("A")
    q, qd = td.on_loop(nominal, q0, qd0)
    assert q is q0 and qd is qd0
    other = UncertaintySet.from_yaml().sample(5, 0).robot_model().case_model("A")
    assert float(np.hypot(*kin.closure_residual(q0[:4], other.lengths))) > 1e-5  # the stored shape does not close it
    q, qd = td.on_loop(other, q0, qd0)
    assert float(np.hypot(*kin.closure_residual(q[:4], other.lengths))) < 1e-9
    assert np.max(np.abs(q - q0)) < 0.01 and np.max(np.abs(qd - qd0)) < 0.05
    assert q[4] == q0[4] and qd[4] == qd0[4]  # phi and its rate as stored


def test_design_for_a_robot_its_plan_fails_on_is_refused_and_writes_nothing(tmp_path: Path,
                                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """Gains track a plan; on a robot whose joints' friction stops the stored step 1 short of the
    crest the design is refused (exit 2, the step and how it ended named) and the plans file is left
    byte for byte."""
    robot = RobotModel.load().robot
    heavy = {"friction": {j: {"coulomb": 0.4, "viscous": 0.05} for j in robot.loop_joints},
             "torque_gain": {j: {"gain": 1.0} for j in robot.actuated_joints}}
    actuators = tmp_path / "actuators.yaml"
    actuators.write_text(yaml.safe_dump(heavy), encoding="utf-8")
    plans = tmp_path / "plans.yaml"
    plans.write_bytes(plan_io.default_plans_path().read_bytes())
    before = plans.read_bytes()
    assert te.main(["design", "--plans-file", str(plans), "--actuators", str(actuators), "--cases"]) == 2
    assert plans.read_bytes() == before
    assert "step 1 (A) of the plan ends" in capsys.readouterr().err


def test_design_weights_are_read_stored_and_refused_naming_the_value(tmp_path: Path) -> None:
    """A step's ``tracking_weights`` hold only what differs from the defaults, read back equal, and a
    bad value is refused naming it; the package's full turn weighs the phase rate in step 4 only."""
    w = td.Weights(phase_rate=0.05)
    assert w.changed() == {"phase_rate": 0.05} and td.Weights().changed() == {}
    assert td.Weights.from_dict(w.changed()) == w
    for bad, word in (({"phase_rate": -1.0}, "phase_rate=-1.0"), ({"phase_rate": True}, "phase_rate=True"),
                      ({"speed": 1.0}, "speed"), ([0.05], "[0.05]")):
        with pytest.raises(ConfigError, match=re.escape(word)):
            td.Weights.from_dict(bad)
    stored = td.stored_weights(None, "A")
    assert [s.changed() for s in stored] == [{}, {}, {}, {"phase_rate": 0.05}, {}]
    path = tmp_path / "plans.yaml"
    path.write_bytes(plan_io.default_plans_path().read_bytes())
    trs = [sp.params.tracking_gains for sp in plan_io.load_step_plans(path, "A", plan_io.Limits(), tracking=True)]
    td.store(path, "A", trs, [td.Weights()] * 5)  # type: ignore[arg-type]
    assert td.stored_weights(path, "A") == [td.Weights()] * 5
    assert "tracking_weights" not in path.read_text(encoding="utf-8")


def test_a_bad_phase_rate_flag_is_refused_and_writes_nothing(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    """``design --phase-rate`` takes STEP=RATE with a step of the sequence and a positive rate; anything
    else exits 2 naming it, before any design, and leaves the plans file byte for byte."""
    plans = tmp_path / "plans.yaml"
    plans.write_bytes(plan_io.default_plans_path().read_bytes())
    before = plans.read_bytes()
    for flag in ("6=0.05", "4=-0.1", "4", "x=0.1"):
        assert te.main(["design", "--plans-file", str(plans), "--cases", "--phase-rate", flag]) == 2
        assert f"--phase-rate {flag!r}" in capsys.readouterr().err
    assert plans.read_bytes() == before


def test_weighing_step_4s_phase_rate_carries_a_slower_robot_over_its_crest(tmp_path: Path) -> None:
    """Sample 2 of the realistic set (gains identified, latencies carried, both guards): with the
    package's gains (step 4's phase rate weighed at 0.05 rad/s) the full turn lands five times; with
    the gains designed again without that weight (``--phase-rate 4=inf``) step 4 stalls short of its
    crest and falls back after the third landing. The redesign writes no weights for step 4."""
    from fivebar_ros.planning import robustness as rb
    from fivebar_ros.resources import config_file

    plans = tmp_path / "plans.yaml"
    plans.write_bytes(plan_io.default_plans_path().read_bytes())
    assert te.main(["design", "--plans-file", str(plans), "--cases", "--phase-rate", "4=inf"]) == 0
    assert td.stored_weights(plans, "A") == [td.Weights()] * 5
    outcomes = {}
    for name, path in (("weighed", ""), ("unweighed", str(plans))):
        run = rb.SampleRun(str(config_file("uncertainty.yaml")), "realistic", 0, 2, "plans_feedback", "turn", latency=True,
                           friction_limit=0.4, identified_gain_error=0.005, landing_horizon=0.03, plans_file=path)
        r = rb.run_sample(run)
        outcomes[name] = (r.outcome, r.landings)
    assert outcomes == {"weighed": ("success", 5), "unweighed": ("fell_back", 3)}, outcomes
