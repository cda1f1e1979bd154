"""The landing guard (control/landing_guard.py): its impact prediction against the impact map, its
time to contact against finite differences, and the law with it keeping both pivots' floor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar_ros.control import floor_guard as fg
from fivebar_ros.control.landing_guard import LandingGuard, time_to_contact
from fivebar_ros.control.law import MAX_LANDING_HORIZON, ControlParams, SwitchingController
from fivebar_ros.control.supervisor import (
    ControllerInput,
    ControllerSettings,
    Supervisor,
    settings_from_values,
    settings_values,
)
from fivebar_ros.errors import ConfigError, ModelError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.model.impact import impact_map, predict_impact
from fivebar_ros.resources import config_file
from fivebar_ros.sim.multistep import floor_reaction
from fivebar_ros.sim.simulator import PAPER_Q0, RollingSimulator, SimConfig

#: rad, rad/s: the prediction at a contact state against the impact map (the same arithmetic)
PREDICTION_TOL = 1e-12
#: s: the time to contact against central differences of the vertex height (step 1e-6 s)
CONTACT_TIME_TOL = 1e-6
#: N: the reactions the law's torque is checked with come from the simulator's forward dynamics,
#: the guard's from the law's Eq. (14) on the same model (both Pinocchio's)
REACTION_TOL = 1e-6
#: friction use: the guard's prediction (Eq. 14, its accelerations carried to the contact) against
#: the simulator's (its forward dynamics, Baumgarte term included) on the same model
USE_TOL = 1e-5
FRICTION = 0.3
HORIZON = 0.01


def _contact_state(cm: CaseModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A state of ``cm`` with link 2's far end on the floor and moving into it (rad, rad/s)."""
    while True:
        t2 = PAPER_Q0[1] + math.radians(rng.uniform(-12, 12))
        t4 = PAPER_Q0[3] + math.radians(rng.uniform(-12, 12))
        theta = kin.solve_closure((t2, t4), (1, 3), cm.lengths, mode=1)
        q = np.array([*theta, math.pi - theta[1]])
        qd = np.zeros(5)
        qd[:4] = kin.project_velocity(theta, rng.normal(0.0, 1.0, 4), cm.lengths)
        qd[4] = rng.uniform(0.5, 3.0)
        if qd[1] + qd[4] > 0.1:
            return q, qd


def _before(cm: CaseModel, q: np.ndarray, qd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The state ``dt`` s before (q, qd) along its rates, back on the loop (rad, rad/s)."""
    qb = q - dt * qd
    qb[:4] = kin.project_to_closure(qb[:4], cm.lengths, tol=1e-12)
    return qb, np.array([*kin.project_velocity(qb[:4], qd[:4], cm.lengths), qd[4]])


@pytest.mark.parametrize("case", ["A", "B", "C", "D", "E"])
def test_at_the_contact_the_prediction_is_the_impact_map(model: RobotModel, case: str) -> None:
    """On the floor, the predicted post-impact state is the impact map's (phi set to 0, which the
    map gives to its contact tolerance) and so is the mode."""
    cm = model.case_model(case)
    nm = model.case_model(cm.case.next_case)
    rng = np.random.default_rng(11)
    modes = set()
    for _ in range(10):
        q, qd = _contact_state(cm, rng)
        res = impact_map(model, case, q, qd)
        mode, qn, qdn = predict_impact(cm, nm, q, qd)
        modes.add(mode)
        assert mode == res.mode
        assert np.allclose(qn[:4], res.q[:4], atol=PREDICTION_TOL) and qn[4] == 0.0
        assert abs(res.q[4]) < 1e-9
        assert np.allclose(qdn, res.qd, atol=PREDICTION_TOL)
    assert modes  # (which modes occur depends on the draws; both are covered by test_impact)


def test_the_time_to_contact_is_the_height_over_its_rate(model: RobotModel) -> None:
    """Against central differences of the landing vertex's height along the state's rates."""
    cm = model.case_model("A")
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(20):
        q, qd = _contact_state(cm, rng)
        qb, qdb = _before(cm, q, qd, rng.uniform(0.001, 0.02))
        h = cm.vertex_heights(qb)[1]
        eps = 1e-6
        rate = (cm.vertex_heights(qb + eps * qdb)[1] - cm.vertex_heights(qb - eps * qdb)[1]) / (2 * eps)
        tc = time_to_contact(cm, qb, qdb)
        if rate < 0.0:
            assert tc == pytest.approx(h / -rate, abs=CONTACT_TIME_TOL)
            checked += 1
        else:
            assert tc == math.inf
    assert checked >= 15
    q, qd = _contact_state(cm, rng)
    assert time_to_contact(cm, q, -qd) == -math.inf or time_to_contact(cm, q, -qd) == math.inf


def _use(F: np.ndarray) -> float:
    return abs(float(F[0])) / float(F[1]) if F[1] > 0 else math.inf


def _uses(sim_now: RollingSimulator, sim_next: RollingSimulator, lg: LandingGuard, q: np.ndarray,
          qd: np.ndarray, torque: np.ndarray, law_torque: np.ndarray) -> list[float]:
    """Friction use under ``torque`` (the simulator's reaction) on the current pivot now and at the
    contact predicted under the law's (saturated) torque ``law_torque``, and on the next pivot after
    the impact predicted there."""
    tau_now = sim_now.generalized(torque)
    qdd = sim_now.accelerations(q, qd, sim_now.generalized(law_torque))[0]
    qc, qdc = lg.at_contact(q, qd, qdd, False)
    _mode, qn, qdn = predict_impact(lg.model, lg.next_model, qc, qdc)
    tau_next = sim_next.generalized(torque)
    # after a landing the floor link may lie: the contact is the one the torque makes (phi held unless
    # the pinned chain's phi accelerates upward), as the floor guard judges it
    lying = fg.near_floor(float(qn[4]), float(qdn[4])) and not sim_next.accelerations(qn, qdn, tau_next)[0][4] > 0.0
    return [_use(floor_reaction(sim_now, q, qd, tau_now, False)),
            _use(floor_reaction(sim_now, qc, qdc, sim_now.generalized(torque), False)),
            _use(floor_reaction(sim_next, qn, qdn, tau_next, lying))]


def test_near_a_landing_the_torque_keeps_both_pivots(model: RobotModel) -> None:
    """Within the horizon the torque sent keeps the friction limit on the current pivot (now and at
    the predicted contact) and on the next one after the predicted impact, each checked with the
    simulator's own reaction; outside it the law is bit for bit the floor guard's alone, as it is
    with the horizon 0 everywhere."""
    cm = model.case_model("C")
    nm = model.case_model(cm.case.next_case)
    sim_now = RollingSimulator(cm, None, SimConfig())
    sim_next = RollingSimulator(nm, None, SimConfig())
    base = ControlParams(strategy="shape", kp=400.0, kd=40.0, friction_limit=FRICTION)
    floor_only = SwitchingController(cm, base, nm)
    off = SwitchingController(cm, base.with_(landing_horizon=0.0), nm)
    on = SwitchingController(cm, base.with_(landing_horizon=HORIZON), nm)
    assert on.landing_guard is not None
    rng = np.random.default_rng(7)
    changed = both_kept = 0
    for _ in range(40):
        q, qd = _contact_state(cm, rng)
        qb, qdb = _before(cm, q, qd, rng.uniform(0.0005, 0.03))
        r_floor, r_off, r_on = floor_only.step(0.0, qb, qdb), off.step(0.0, qb, qdb), on.step(0.0, qb, qdb)
        assert np.array_equal(r_off.torque, r_floor.torque)
        assert np.all(np.abs(r_on.torque) <= 6.0)
        if time_to_contact(cm, qb, qdb) > HORIZON:
            assert np.array_equal(r_on.torque, r_floor.torque)
            continue
        if fg.near_floor(float(qb[4]), float(qdb[4])):
            continue  # judged in the contact the torque makes (test_floor_guard covers that rule)
        law_torque = np.clip(r_on.torque_commanded, -6.0, 6.0)
        uses = _uses(sim_now, sim_next, on.landing_guard, qb, qdb, r_on.torque, law_torque)
        if max(uses) <= FRICTION + USE_TOL:
            both_kept += 1
        else:
            # no torque keeps all three: the floor guard's for the current pivot stands
            assert np.array_equal(r_on.torque, r_floor.torque)
        if not np.array_equal(r_on.torque, r_floor.torque):
            changed += 1
            # it changed only a torque that one of the three refused
            assert max(_uses(sim_now, sim_next, on.landing_guard, qb, qdb, r_floor.torque, law_torque)) \
                > FRICTION - USE_TOL
    assert changed >= 3 and both_kept >= 3


def test_the_guard_needs_the_case_it_lands_in(model: RobotModel) -> None:
    cm = model.case_model("A")
    with pytest.raises(ModelError, match="next_model is case 'C'"):
        LandingGuard(cm, model.case_model("C"), lambda terms, cols: (np.zeros((8, 10)), np.zeros(8)))


@pytest.mark.parametrize("bad", [-1e-3, MAX_LANDING_HORIZON * 2, math.nan, math.inf])
def test_a_bad_horizon_is_refused_by_name(bad: float) -> None:
    with pytest.raises(ConfigError, match="landing_horizon"):
        ControlParams(landing_horizon=bad).validate()


def test_the_horizon_is_a_controller_parameter_and_the_supervisor_gives_the_next_case(model: RobotModel) -> None:
    """settings round-trip; the supervisor's law of each step carries the case it lands in; a
    rejected value leaves the old settings."""
    values = settings_values(ControllerSettings())
    assert values["landing_horizon"] == 0.0
    s = settings_from_values({**values, "landing_horizon": 0.008, "friction_limit": 0.4}, model.cases)
    assert s.control.landing_horizon == 0.008
    assert settings_values(s)["landing_horizon"] == 0.008
    sup = Supervisor(model, s, epoch_ns=0)
    q = np.array([*PAPER_Q0[:4], 0.3])
    qd = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    sup.cycle(0, ControllerInput(stamp_ns=0, valid=True, reason="", contact_case="A", q=q, qd=qd, phi_g=1.0))
    assert sup.law is not None and sup.law.landing_guard is not None
    assert sup.law.landing_guard.next_model.case.name == model.cases["A"].next_case
    with pytest.raises(ConfigError, match="landing_horizon"):
        sup.stage_values({**settings_values(s), "landing_horizon": -0.1})
    assert sup.staged is None and sup.settings.control.landing_horizon == 0.008


def test_the_commands_in_flight_cross_a_landing() -> None:
    """Delays.carry_over at a contact: the command on the joints then, the commands sent up to it
    and due after it (shifted to the next run's clock), and the old law's commands on the ticks
    whose delayed state is still from before the contact; the next run's Delays applies them in
    order and drops its own law's commands until then."""
    from fivebar_ros.sim.simulator import Delays

    period, sensor, command = 1e-3, 2e-3, 3e-3
    delays = Delays(SimConfig(rate_hz=1000.0, sensor_latency=sensor, command_latency=command))
    for k in range(10):  # ticks 0..9 ms: state k, command 10 k
        t = k * period
        delays.observe(t, np.full(5, float(k)), np.zeros(5))
        delays.send(t, np.array([10.0 * k, 0.0]))
    t_c = 8.5e-3  # the contact, between ticks 8 and 9 (the old run's last tick is 9, past it)
    seen: list[tuple[float, float]] = []

    def law(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        seen.append((t, float(q[0])))
        return np.array([-1.0 - len(seen), 0.0])

    carry = delays.carry_over(t_c, period, law)
    # on the joints at 8.5 ms: the command of tick 5 (due 8 ms)
    assert carry.on_joints[0] == 50.0
    pending = [(round(due, 9), float(tau[0])) for due, tau in carry.pending]
    # sent at ticks 6-8 (due 9-11 ms, 0.5-2.5 ms after the contact); tick 9's is the next run's grid's
    assert (round(0.5e-3, 9), 60.0) in pending and (round(2.5e-3, 9), 80.0) in pending
    assert all(v != 90.0 for _, v in pending)
    # the old law at the next run's ticks 0 and 1 (8.5, 9.5 ms) on the states a sensor latency older
    # (6.5, 7.5 ms): tick 7's both times, the oldest the old run still held after its last tick (9 ms)
    assert seen == [(pytest.approx(t_c), 7.0), (pytest.approx(t_c + period), 7.0)]
    assert (round(command, 9), -2.0) in pending and (round(period + command, 9), -3.0) in pending
    assert carry.mute_until == pytest.approx(2 * period)
    after = Delays(SimConfig(rate_hz=1000.0, sensor_latency=sensor, command_latency=command))
    after.take(carry)
    assert after.applied(0.0)[0] == 50.0
    assert after.applied(0.6e-3)[0] == 60.0
    after.observe(0.0, np.zeros(5), np.zeros(5))
    after.send(0.0, np.array([123.0, 0.0]))  # muted: the old law's command of this tick stands
    after.observe(2e-3, np.zeros(5), np.zeros(5))
    after.send(2e-3, np.array([456.0, 0.0]))  # the new law's first command, due at 5 ms
    assert after.applied(3.1e-3)[0] == -2.0 and after.applied(4.1e-3)[0] == -3.0
    assert after.applied(5.0e-3)[0] == 456.0


def test_offline_the_third_landing_slips_without_the_landing_guard_and_holds_with_it() -> None:
    """Realistic sample 0 offline with its latencies, the commands in flight carried across each
    landing: as through the suite, step 3's last commands slip the new pivot after the third landing
    without the landing guard, and the turn completes with it."""
    from fivebar_ros.planning import robustness as rb

    outcomes = {}
    for horizon in (0.0, HORIZON):
        run = rb.SampleRun(str(config_file("uncertainty.yaml")), "realistic", 0, 0, "plans_feedback", "turn",
                           "pinocchio", "", True, 0.4, 0.005, horizon)
        outcomes[horizon] = rb.run_sample(run)
    assert outcomes[0.0].outcome == "slip" and outcomes[0.0].landings == 3
    assert outcomes[HORIZON].outcome == "success" and outcomes[HORIZON].landings == 5
