"""The simulated robot (fivebar_ros.sim.plant.RollingPlant): rolling, resting, falling back, landing through
the closed-chain impact map, and the sensor view. ROS-free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar_ros.model import kinematics as kin
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import InputError
from fivebar_ros.model.impact import LANDING_VERTEX, impact_map
from fivebar_ros.sim.multistep import locate_contact, roll
from fivebar_ros.sim.plant import RollingPlant
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig

PERIOD = 0.002  # s, the control period of the trials


def _roll(model: RobotModel, kappa: float, until: float = 1.4) -> tuple[RollingPlant, list[tuple[float, str]]]:
    """The plant under the paper's law in case A (zero torque after the step's case changes)."""
    plant = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    ctrl = SwitchingController(model.case_model("A"), ControlParams(kappa=kappa))
    events: list[tuple[float, str]] = []
    while plant.t < until - 1e-9:
        torque = ctrl.step(plant.t, plant.q, plant.qd).torque if plant.case.name == "A" else np.zeros(2)
        events += [(plant.t, e) for e in plant.step(torque, PERIOD)]  # (t at the end of the period)
    return plant, events


def test_rolling_matches_the_offline_simulator(model: RobotModel) -> None:
    """The plant under the same law and zero-order hold is the simulator's run (same integrator)."""
    log = RollingSimulator(model.case_model("A"), SwitchingController(model.case_model("A"), ControlParams(kappa=0.8)),
                           SimConfig(rate_hz=1.0 / PERIOD, physics_dt=1e-3, duration=1.0)).run()
    plant = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    ctrl = SwitchingController(model.case_model("A"), ControlParams(kappa=0.8))
    for k in range(len(log.t) - 1):
        assert np.allclose(plant.q, log.q[k], atol=1e-10), k
        plant.step(ctrl.step(k * PERIOD, plant.q, plant.qd).torque, PERIOD)


def test_landing_goes_through_the_impact_map(model: RobotModel) -> None:
    plant, events = _roll(model, 0.8, until=1.2)
    landed = [t for t, e in events if e == "landed"]
    assert len(landed) == 1 and abs(landed[0] - 1.100) <= PERIOD + 1e-9  # the offline run lands at 1.100 s
    assert plant.landings == 1 and len(plant.impacts) == 1
    res = plant.impacts[0]
    assert res.from_case == "A" and res.case == "B" == plant.case.name
    # kappa 0.8's landing: the old pivot would have to enter the floor, so link 2 lands flat ("rest")
    assert res.mode == "rest" and 0.0 < res.kinetic_after < res.kinetic_before
    assert abs(res.contact_height) <= 1e-6
    # the plant went on from the impact's post-impact state (lying on link 2: phi 0, shape moving)
    assert any(abs(v) > 1.0 for v in res.qd[:4])


@pytest.mark.parametrize("tolerance", [0.0, 1e-3])
def test_a_landing_while_lying_is_the_fixed_grid_runners(model: RobotModel, tolerance: float) -> None:
    """After kappa 0.8's rest landing the robot lies on link 2 in case B and, with zero torque, its
    shape motion brings the next link down flat beside the floor link: a landing on the next pivot
    while lying (a crawl's landing), taken by the impact map with a pre-impact phi rate of 0. The
    plant's impact is the fixed-grid runner's (the same zero-order hold and integrators), with the
    landing declared at the contact or 1 mm before it (the next law's handover while lying)."""
    plant, events = _roll(model, 0.8)
    landed = [t for t, e in events if e == "landed"]
    assert len(landed) == 2 and plant.landings == 2
    crawl = plant.impacts[1]
    assert crawl.from_case == "B" and crawl.case == "C" and crawl.kinetic_after < crawl.kinetic_before
    # from lying: the floor link's phi rate exactly 0 before the impact, link 2's far end on the floor
    assert crawl.qd7_minus[6] == 0.0 and abs(crawl.contact_height) <= 1e-6
    params = {"A": ControlParams(kappa=0.8)}
    ref = roll(model, "A", PAPER_Q0, PAPER_QD0, 2, SimConfig(rate_hz=1.0 / PERIOD, physics_dt=1e-3, duration=1.4,
                                                             mu=10.0),
               lambda case: params.get(case, ControlParams(strategy="passive")), tick_phase=0.0,
               landing_tolerance=tolerance)
    assert [s.end for s in ref.steps] == ["landed", "landed"]
    other = ref.steps[1].impact
    assert other is not None and other.mode == crawl.mode
    assert np.allclose(other.q, crawl.q, atol=1e-9) and np.allclose(other.qd, crawl.qd, atol=1e-9)


def test_the_impact_state_is_the_located_contacts(model: RobotModel) -> None:
    """Re-locate the contact from the step before the landing and map it independently."""
    plant = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    ctrl = SwitchingController(model.case_model("A"), ControlParams(kappa=0.8))
    while True:
        q0, qd0 = plant.q.copy(), plant.qd.copy()
        torque = ctrl.step(plant.t, plant.q, plant.qd).torque
        probe = RollingPlant(model, "A", 0.0, q0, qd0, 1e-3)
        if "landed" in probe.step(torque, 1e-3):
            break
        plant.step(torque, 1e-3)
    cm = model.case_model("A")
    sim = RollingSimulator(cm, None, SimConfig(physics_dt=1e-3, rate_hz=1e3))
    q0, qd0 = sim.project(q0, qd0)
    tc, qc, qdc = locate_contact(sim, q0, qd0, cm.torque_columns @ torque, 1e-3)
    assert 0.0 <= tc <= 1e-3 and abs(cm.vertices(qc)[LANDING_VERTEX, 1]) <= 1e-9
    ref = impact_map(model, "A", qc, qdc)
    got = probe.impacts[0]
    assert np.allclose(got.qd, ref.qd, atol=1e-9) and got.mode == ref.mode


def test_falls_back_and_rests(model: RobotModel) -> None:
    plant, events = _roll(model, 1.0, until=1.2)
    fell = [t for t, e in events if e == "fell_back"]
    assert fell and abs(fell[0] - 1.000) <= PERIOD + 1e-9  # the offline run falls back at 1.000 s
    assert plant.resting and plant.q[4] == 0.0 and plant.qd[4] == 0.0 and plant.case.name == "A"
    assert float(np.hypot(*kin.closure_residual(plant.q[:4], plant.case_model.lengths))) < 1e-9


def test_sensors_are_the_physical_view(model: RobotModel) -> None:
    plant = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    s = plant.sensors()
    x, xd = plant.physical()
    assert s.joint_names == tuple(model.robot.encoder_joints)
    assert np.allclose(s.position, x[:4]) and s.gyro_rate == pytest.approx(xd[4]) and s.base_angle == x[4]
    assert s.gyro_rate == pytest.approx(math.radians(68.0))  # case A: base_link is the floor link
    truth = plant.ground_truth()
    assert truth["case"] == "A" and truth["residual"] < 1e-9


def test_bad_torque_is_rejected(model: RobotModel) -> None:
    plant = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    for bad in ([1.0], [math.nan, 0.0], [0.0, math.inf]):
        with pytest.raises(InputError):
            plant.step(np.asarray(bad), PERIOD)
    assert plant.t == 0.0


@pytest.mark.parametrize("torque", [(6.0, 6.0), (-6.0, -6.0), (6.0, -6.0), (-6.0, 6.0)])
def test_no_vertex_passes_through_the_floor(model: RobotModel, torque: tuple[float, float]) -> None:
    """Saturated torques from rest fold the chain onto the floor: where the plant has no contact model
    (the coupling or theta4 joint, rolling or lying on the floor link) it stops,
    says which vertex, and holds; no vertex ever goes below the floor (before the fix: down to -0.45 m)."""
    from fivebar_ros.sim.plant import UNMODELLED_CONTACT

    q0 = PAPER_Q0.copy()
    q0[4] = 0.0
    plant = RollingPlant(model, "A", q0=q0, qd0=np.zeros(5))
    seen: list[str] = []
    lowest = np.inf
    for _ in range(1500):
        seen += plant.step(np.array(torque), 1e-3)
        lowest = min(lowest, float(plant.case_model.vertices(plant.q)[1:4, 1].min()))
    assert lowest >= 0.0
    assert seen.count(UNMODELLED_CONTACT) == 1
    assert "reached the floor" in plant.blocked and "plant stopped" in plant.blocked
    held = plant.q.copy()
    assert plant.step(np.array(torque), 0.01) == []
    assert np.array_equal(plant.q, held) and not np.any(plant.qd)
