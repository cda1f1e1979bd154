"""Multi-step rolling (fivebar_ros.sim.multistep): chaining through ``next``, CSV, per-step figures, CLI.

The chained run: Sec. 4.1 start in case A with kappa 0.8, kappa 0.5 in the later cases, mu 0.6,
500 Hz. It lands twice (A, then B after lying on link 2 for a while) and slips in C: enough to
check every seam (the paper's kappa 0.8 everywhere lands once; see the README).
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fivebar_ros.model import kinematics as kin
from fivebar_ros.cli.sim import main as sim_main
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.impact import LANDING_VERTEX
from fivebar_ros.sim.multistep import (
    END_TOUCHDOWN_SLIP,
    LAUNCH_PHI,
    MULTISTEP_COLUMNS,
    REST_TIMEOUT,
    MultiStepResult,
    StepLaw,
    project_rest,
    rest_accelerations,
    roll,
    touchdown_impulse_ratio,
    write_multistep_csv,
)
from fivebar_ros.sim.simulator import CSV_COLUMNS, PAPER_Q0, PAPER_QD0, TERMINAL_EVENTS, RollingSimulator, SimConfig, write_csv

MU = 0.6
CONFIG = SimConfig(rate_hz=500.0, duration=3.0, mu=MU)


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load()


@pytest.fixture(scope="module")
def chained(model: RobotModel) -> MultiStepResult:
    return roll(model, "A", PAPER_Q0, PAPER_QD0, 4, CONFIG,
                lambda case: ControlParams(kappa=0.8 if case == "A" else 0.5))


def test_steps_chain_through_next_cases(model: RobotModel, chained: MultiStepResult) -> None:
    assert chained.landings >= 2
    assert [s.step for s in chained.steps] == list(range(1, len(chained.steps) + 1))
    for a, b in zip(chained.segments, chained.segments[1:], strict=False):
        assert b.case == model.case(a.case).next_case
        assert b.log.t[0] == a.log.t[-1]  # the next step starts at the contact instant
    for s in chained.steps[:-1]:
        assert s.end == "landed" and s.impact is not None
        assert s.distance == pytest.approx(model.case(s.case).lengths[1], abs=1e-6)  # link 2 lies flat
    last = chained.steps[-1]
    assert last.impact is None and last.end == chained.end and last.end in TERMINAL_EVENTS
    assert chained.distance == pytest.approx(sum(s.distance for s in chained.steps))


def test_landing_is_located_at_the_contact(chained: MultiStepResult) -> None:
    period = 1.0 / CONFIG.rate_hz
    for seg, s in zip(chained.segments, chained.steps, strict=True):
        if s.impact is None:
            continue
        q_c = seg.log.q[-1]
        assert seg.log.event[-1] == "landed"
        assert abs(seg.model.vertices(q_c)[LANDING_VERTEX, 1]) < 1e-9
        assert 0.0 < seg.log.t[-1] - seg.log.t[-2] <= period + 1e-12


def test_after_each_landing_the_new_pivot_is_at_rest_and_the_loop_closes(chained: MultiStepResult) -> None:
    for nxt, s in zip(chained.segments[1:], chained.steps, strict=False):
        imp = s.impact
        assert imp is not None
        assert np.max(np.abs(imp.contact_velocity)) < 1e-10
        assert imp.kinetic_after <= imp.kinetic_before
        q0, qd0 = nxt.log.q[0], nxt.log.qd[0]
        np.testing.assert_allclose(q0[:4], imp.q[:4], atol=1e-9)
        np.testing.assert_allclose(qd0[:4], imp.qd[:4], atol=1e-9)
        # a rest impact leaves the robot lying on link 2 (phi 0) unless the floor lets go at once
        assert q0[4] in ((0.0, LAUNCH_PHI) if imp.mode == "rest" else (LAUNCH_PHI,))
        assert nxt.log.residual[0] < 1e-9
        assert np.max(np.abs(kin.psi(q0[:4], nxt.model.lengths) @ qd0)) < 1e-9
        # the pivot is pinned in the next case's model, so its kinetic energy is the post-impact one
        assert nxt.model.energy(q0, qd0)[0] == pytest.approx(imp.kinetic_after, rel=1e-6)


def test_rest_phase_lies_on_the_floor_link_until_the_floor_stops_pushing(chained: MultiStepResult) -> None:
    rested = 0
    for seg, prev in zip(chained.segments[1:], chained.steps, strict=False):
        assert prev.impact is not None
        if prev.impact.mode != "rest":
            continue
        q, qd = np.asarray(seg.log.q), np.asarray(seg.log.qd)
        lying = np.flatnonzero(q[:, 4] == 0.0)
        rested += len(lying)
        assert np.all(qd[lying, 4] == 0.0)
        assert np.all(np.diff(lying) == 1) and (len(lying) == 0 or lying[0] == 0)  # one phase, first
        sim = RollingSimulator(seg.model, None, CONFIG)
        for i in lying:  # the floor pushes at the old pivot all along, and lets go at the lift
            _, push = rest_accelerations(sim, q[i], qd[i], seg.log.tau_model[i])
            assert push >= 0.0
        if len(lying) and len(q) > lying[-1] + 1:
            assert q[lying[-1] + 1, 4] == LAUNCH_PHI
    assert rested > 0  # the chained run does lie on link 2 after its first landing


def test_per_step_figures_agree_with_the_log(model: RobotModel, chained: MultiStepResult) -> None:
    act = [list(model.robot.encoder_joints).index(j) for j in model.robot.actuated_joints]
    for seg, s in zip(chained.segments, chained.steps, strict=True):
        log = seg.log
        t = np.asarray(log.t)
        torque = np.asarray(log.torque)
        reaction = np.asarray(log.reaction)
        assert s.peak_torque == pytest.approx(np.abs(torque).max())
        assert s.peak_torque <= 6.0 + 1e-12
        assert s.min_normal == pytest.approx(reaction[:, 1].min())
        if len(t) < 5:
            continue
        # energy, independently: joint rates by differentiating the logged physical joint angles
        angles = np.unwrap(np.array([seg.model.case.to_physical(q)[act] for q in log.q]), axis=0)
        rates = np.gradient(angles, t, axis=0)
        power = np.abs(torque * rates).sum(axis=1)
        assert s.energy == pytest.approx(float(np.sum(0.5 * (power[:-1] + power[1:]) * np.diff(t))), rel=0.01)
        # the signed work is the change of mechanical energy (the floor does no work on a fixed pivot)
        assert s.work == pytest.approx(s.energy_change, abs=2e-3 + 2e-3 * abs(s.energy_change))
        if s.distance > 0:
            assert s.cost_of_transport == pytest.approx(s.energy / (seg.model.mass * 9.81 * s.distance), rel=1e-3)


def test_multistep_csv_appends_step_and_case_to_todays_rows(chained: MultiStepResult, tmp_path: Path) -> None:
    path = tmp_path / "steps.csv"
    write_multistep_csv(chained, path)
    lines = path.read_text().splitlines()
    assert lines[0].split(",") == [*CSV_COLUMNS, *MULTISTEP_COLUMNS]
    body = lines[1:]
    assert len(body) == sum(len(seg.log.t) for seg in chained.segments)
    i = 0
    for seg in chained.segments:
        single = tmp_path / f"single{seg.step}.csv"
        write_csv(seg.log, str(single))
        for line in single.read_text().splitlines()[1:]:  # today's columns, byte for byte
            assert body[i] == f"{line},{seg.step},{seg.case}"
            i += 1
    rows = list(csv.DictReader(path.open()))
    assert sum(r["event"] == "landed" for r in rows) == chained.landings
    assert rows[-1]["event"] == chained.end
    times = [float(r["t"]) for r in rows]
    assert all(b >= a for a, b in zip(times, times[1:], strict=False))  # pre- and post-impact rows share a time


def test_roll_validates_its_arguments(model: RobotModel) -> None:
    with pytest.raises(ConfigError, match="steps"):
        roll(model, "A", PAPER_Q0, PAPER_QD0, 0, CONFIG)
    with pytest.raises(ConfigError, match="stop_on_event"):
        roll(model, "A", PAPER_Q0, PAPER_QD0, 2, SimConfig(stop_on_event=False))


def test_cli_steps_writes_csv_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.csv"
    strip, energy = tmp_path / "strip.png", tmp_path / "energy.png"
    code = sim_main(["--steps", "3", "--mu", "0.6", "--duration", "2", "--csv", str(out), "--strip", str(strip),
                     "--energy-plot", str(energy)])
    assert code == 0
    text = capsys.readouterr().out
    assert "landing(s)" in text and "E_act J" in text
    header = out.read_text().splitlines()[0].split(",")
    assert header[-2:] == list(MULTISTEP_COLUMNS)
    for png in (strip, energy):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sim_main(["--steps", "0"]) == 2


def test_cli_without_steps_keeps_the_single_step_csv(model: RobotModel, tmp_path: Path) -> None:
    out = tmp_path / "one.csv"
    assert sim_main(["--duration", "0.2", "--csv", str(out)]) == 0
    cm = model.case_model("A")
    log = RollingSimulator(cm, SwitchingController(cm, ControlParams()), SimConfig(duration=0.2)).run(PAPER_Q0, PAPER_QD0)
    ref = tmp_path / "ref.csv"
    write_csv(log, str(ref))
    assert out.read_bytes() == ref.read_bytes()


def test_cli_help_names_the_new_flags() -> None:
    res = subprocess.run([sys.executable, "-m", "fivebar_ros.cli.sim", "--help"], capture_output=True, text=True,
                         check=True)
    for flag in ("--steps", "--strip", "--energy-plot"):
        assert flag in res.stdout


# -- per-step laws, a start lying on the floor link, and one law clock through the rest phase --------
def test_step_law_resets_once_and_keeps_its_latch_and_clock_through_the_lift(model: RobotModel) -> None:
    cm = model.case_model("A")
    params = ControlParams(switch_phi_g=0.5, switch_delay=0.05)  # below the start's phi_G: crossed at once
    law = StepLaw(cm, params)
    law.reset()
    law.step(0.0, PAPER_Q0, PAPER_QD0)
    assert law._crossed_at == 0.0
    law.reset()  # the roll's simulator resets its controller at the lift: the step's law keeps its state
    assert law._crossed_at == 0.0
    law.time_offset = 0.06  # the roll counts from the lift, the law from the step's start
    assert law.step(0.0, PAPER_Q0, PAPER_QD0).mode == "shape"
    plain = SwitchingController(cm, params)
    plain.step(0.0, PAPER_Q0, PAPER_QD0)
    plain.reset()
    assert plain._crossed_at is None  # what the roll did before: the delay timer started again at the lift


def test_a_step_started_lying_is_the_multistep_runs_step(model: RobotModel, chained: MultiStepResult) -> None:
    """roll(start_resting=True) from the post-impact state of the chained run's first landing rolls
    the chained run's second step: the same rest phase, the same landing."""
    imp = chained.steps[0].impact
    assert imp is not None and imp.mode == "rest"
    q, qd = imp.q.copy(), imp.qd.copy()
    calls: list[tuple[int, str, bool]] = []

    def law(step: int, case: str, qa: np.ndarray, qda: np.ndarray, resting: bool) -> ControlParams:
        calls.append((step, case, resting))
        assert qa[4] == 0.0 and qda[4] == 0.0
        return ControlParams(kappa=0.5)

    t0 = chained.steps[1].t_start
    alone = roll(model, imp.case, q, qd, 1, SimConfig(rate_hz=500.0, duration=3.0 - t0, mu=MU),
                 start_resting=True, params_for_step=law)
    assert calls == [(1, imp.case, True)]
    ref, got = chained.segments[1].log, alone.segments[0].log
    assert alone.steps[0].end == chained.steps[1].end
    assert len(got.t) == len(ref.t)
    np.testing.assert_allclose(np.asarray(got.t) + t0, ref.t, atol=1e-9)
    np.testing.assert_allclose(np.asarray(got.q), np.asarray(ref.q), atol=1e-7)


def test_params_for_step_is_asked_per_step_with_the_state_it_starts_from(model: RobotModel) -> None:
    seen: list[tuple[int, str, bool, float]] = []

    def law(step: int, case: str, q: np.ndarray, qd: np.ndarray, resting: bool) -> ControlParams:
        seen.append((step, case, resting, float(q[4])))
        return ControlParams(kappa=0.8 if case == "A" else 0.5)

    res = roll(model, "A", PAPER_Q0, PAPER_QD0, 2, CONFIG, params_for=lambda _c: ControlParams(kappa=-5.0),
               params_for_step=law)
    assert [s[:2] for s in seen] == [(1, "A"), (2, "B")][:len(res.steps)]
    assert seen[0][2] is False and seen[0][3] == pytest.approx(PAPER_Q0[4])
    assert res.steps[0].impact is not None and seen[1][2] is (res.steps[0].impact.mode == "rest")


def test_a_hop_after_a_release_landing_goes_on_lying_on_the_floor_link(model: RobotModel) -> None:
    """A step that starts from a release landing (old pivot lifting slowly) and falls back before the
    roll gets going lands its old pivot plastically and goes on in the rest phase; a step that
    starts from the caller's state falls back as before."""
    q0 = np.array([*PAPER_Q0[:4], LAUNCH_PHI])
    qd0 = np.array([0.0, 0.0, 0.0, 0.0, 0.01])
    passive = lambda _c: ControlParams(strategy="shape")  # noqa: E731  (holds the pentagon, lifts nothing)
    plain = roll(model, "A", q0, qd0, 1, CONFIG, passive)
    assert plain.end == "fell_back" and plain.steps[0].t_end < 0.02
    hop = roll(model, "A", q0, qd0, 1, CONFIG, passive, start_released=True)
    log = hop.segments[0].log
    q, qd = np.asarray(log.q), np.asarray(log.qd)
    lying = np.flatnonzero(q[:, 4] == 0.0)
    assert lying.size and lying[0] > 0 and np.all(np.diff(lying) == 1) and lying[-1] == len(q) - 1
    assert np.all(q[: lying[0], 4] > 0.0)  # the fell-back row (phi < 0) is not in the log
    assert np.all(qd[lying, 4] == 0.0) and max(log.residual) < 1e-9
    assert np.all(np.diff(log.t) > 0)
    # it does not lift again: the law's shape mode (made for one contact) lets the shape sag while lying,
    # until another vertex reaches the floor, or after REST_TIMEOUT it has fallen back
    assert hop.end in ("landed_other_vertex", "fell_back")
    assert 0.2 < log.t[-1] - log.t[lying[0]] <= REST_TIMEOUT + 1e-9
    # one touchdown, its plastic impulse inside the friction cone (the floor pushes, little sideways)
    assert hop.steps[0].touchdowns == 1 and plain.steps[0].touchdowns == 0
    assert 0.0 < hop.steps[0].touchdown_ratio < MU
    with pytest.raises(ConfigError, match="rest or a release"):
        roll(model, "A", q0, qd0, 1, CONFIG, passive, start_resting=True, start_released=True)


# -- the fixed control grid (the robot's model) --------------------------------------------

#: deg: the fixed-grid runner against the mock's plant driven by the controller's supervisor on that
#: grid. Both integrate the same arithmetic (measured: 5e-6 deg over 3 s of the stored sequence)
GRID_PHI_G_TOL_DEG = 1e-3


def _plant_on_the_grid(model: RobotModel, settings: object, q0: np.ndarray, qd0: np.ndarray, period: float,
                       phase: float, tolerance: float, duration: float) -> list[tuple[float, str, float]]:
    """What the sim-clock suite does, without ROS and without sensor noise: the mock's plant
    (RollingPlant, physics step = control period), the controller's Supervisor ticking at ``phase + k
    period`` s on the true state, the case by the estimator's landing rule (the landing vertex within
    ``tolerance`` m of the floor: the next case's labels), the first command its answer to the robot
    held still (zero rates) half a tick before the release. Rows (t s, plant case, plant phi_G rad)."""
    from fivebar_ros.control.supervisor import ControllerInput, Supervisor
    from fivebar_ros.model.contact import NEXT_PIVOT_VERTEX, landing_vertex
    from fivebar_ros.sim.plant import RollingPlant

    plant = RollingPlant(model, "A", q0=q0, qd0=qd0, physics_dt=period)
    sup = Supervisor(model, settings)  # type: ignore[arg-type]
    told = ["A"]  # the case the estimate reports

    def sample(t: float, still: bool = False) -> ControllerInput:
        x, xd = plant.physical()
        xd = np.zeros(5) if still else xd
        told[0] = plant.case.name if plant.case.name != told[0] else told[0]
        for _ in range(2):
            case = model.case(told[0])
            q, qd = case.to_model(x), case.to_model_rate(xd)
            q[4] = kin.wrap(float(q[4]))
            if landing_vertex(model.case_model(told[0]).vertices(q), tolerance) != NEXT_PIVOT_VERTEX:
                break
            told[0] = case.next_case
        return ControllerInput(int(round((t + 1.0) * 1e9)), True, "", told[0], q, qd)

    inp = sample(phase - period, still=True)
    plant.step(sup.cycle(inp.stamp_ns, inp).torque, phase)
    rows = []
    while plant.t < duration - 1e-9:
        t = plant.t
        truth = plant.ground_truth()
        rows.append((t, str(truth["case"]), float(truth["phi_g"])))
        inp = sample(t)
        plant.step(sup.cycle(inp.stamp_ns, inp).torque, period)
    return rows


@pytest.mark.parametrize("tolerance", [0.001, 0.0])
def test_fixed_grid_is_the_suites_plant_and_controller(model: RobotModel, tolerance: float) -> None:
    """roll(tick_phase=...) (the trial report's offline reference) against the plant the mock driver
    runs, stepped by the controller's supervisor on the same grid: every step of config/plans.yaml's
    sequence A (its per-step plans are sensitive: 1 ms of grid at a landing moves a later step by
    degrees, so only a faithful model of the grid and of the handover agrees). ``tolerance`` 0.001 m
    (the estimator's default) hands over at the tick before the contact, 0 at the tick after it."""
    from fivebar_ros.control.plans import default_plans_path
    from fivebar_ros.control.supervisor import ControllerSettings, law_for, settings_from_values, settings_values

    period, phase, duration = 1e-3, 0.5e-3, 2.4
    settings = settings_from_values({**settings_values(ControllerSettings()), "rate_hz": 1000.0,
                                     "plan_file": str(default_plans_path()), "steps": 5}, model.cases)
    sequence = settings.sequences["A"]
    res = roll(model, "A", PAPER_Q0, PAPER_QD0, 5, SimConfig(rate_hz=1000.0, physics_dt=period, duration=duration, mu=MU),
               params_for=lambda c: settings.plans.get(c, settings.control),
               params_for_step=lambda k, c, _q, _qd, _r: law_for(c, k, sequence, settings.plans, settings.control),
               tick_phase=phase, landing_tolerance=tolerance, first_sample_qd=np.zeros(5),
               start_rate=settings.start_rate)  # the supervisor's wait for the roll, modelled
    assert res.landings >= 2, res.table()
    rows = _plant_on_the_grid(model, settings, PAPER_Q0, PAPER_QD0, period, phase, tolerance, duration)
    t = np.array([r[0] for r in rows])
    cases = np.array([r[1] for r in rows])
    phi_g = np.array([r[2] for r in rows])
    plant_cases = [c for i, c in enumerate(cases) if i == 0 or c != cases[i - 1]]
    assert plant_cases == [s.case for s in res.segments], (plant_cases, res.table())
    for seg in res.segments:
        ts, pg = np.asarray(seg.log.t), np.asarray(seg.log.phi_g)
        # the controller's ticks (the grid), not the contact rows: where the plant was sampled too
        on = np.abs((ts - phase) / period - np.round((ts - phase) / period)) < 1e-6
        ok = cases == seg.case
        m = on & (ts >= t[ok][0] - 1e-9) & (ts <= t[ok][-1] + 1e-9)
        assert m.sum() > 100
        idx = np.searchsorted(t, ts[m] - 1e-9)
        assert np.allclose(t[idx], ts[m], atol=1e-9)
        err = np.degrees(np.abs(phi_g[idx] - pg[m]))
        assert err.max() < GRID_PHI_G_TOL_DEG, (seg.step, seg.case, err.max())
    # the grid is one for the whole run: every controller row after the start lies on it
    for seg, rep in zip(res.segments[1:], res.steps[1:], strict=True):
        # (the first row is the post-impact state at the contact, a landed step's last the contact row)
        ts = np.asarray(seg.log.t)[1:-1 if rep.impact is not None else None]
        assert np.all(np.abs((ts - phase) / period - np.round((ts - phase) / period)) < 1e-6), seg.step


def test_tick_phase_and_landing_tolerance_are_validated(model: RobotModel) -> None:
    for bad in (-1e-4, 2e-3, float("nan")):
        with pytest.raises(ConfigError, match="tick_phase"):
            roll(model, "A", PAPER_Q0, PAPER_QD0, 2, CONFIG, tick_phase=bad)
    with pytest.raises(ConfigError, match="landing_tolerance"):
        roll(model, "A", PAPER_Q0, PAPER_QD0, 2, CONFIG, tick_phase=0.0, landing_tolerance=-1.0)


def test_a_touchdown_outside_the_friction_cone_ends_the_step(model: RobotModel) -> None:
    """A hop that slams the floor link down (phi_dot -4 rad/s) on a floor that holds the short roll
    before it (friction use < 0.1) but not the touchdown's impulse (|P_t| / P_n 0.23): the step ends
    there, ``touchdown_slip`` on the touchdown's row, instead of going on lying."""
    q0 = np.array([*PAPER_Q0[:4], 0.05])
    qd0 = np.array([0.0, 0.0, 0.0, 0.0, -4.0])
    passive = lambda _c: ControlParams(strategy="shape")  # noqa: E731
    ok = roll(model, "A", q0, qd0, 1, CONFIG, passive, start_released=True)
    ratio = ok.steps[0].touchdown_ratio
    assert ok.steps[0].touchdowns == 1 and 0.15 < ratio < MU
    slippery = SimConfig(rate_hz=CONFIG.rate_hz, duration=CONFIG.duration, mu=0.15)
    res = roll(model, "A", q0, qd0, 1, slippery, passive, start_released=True)
    assert res.end == END_TOUCHDOWN_SLIP and res.steps[0].end == END_TOUCHDOWN_SLIP
    assert res.steps[0].touchdowns == 1 and res.steps[0].touchdown_ratio == pytest.approx(ratio, rel=1e-9)
    log = res.segments[0].log
    assert log.event[-1] == END_TOUCHDOWN_SLIP and log.q[-1][4] <= 0.0  # the touchdown's row, not lying


def test_the_touchdown_impulse_is_the_change_of_momentum_of_the_projection(model: RobotModel) -> None:
    """touchdown_impulse_ratio against an independent evaluation: the COM velocity before and after
    the plastic projection from finite differences of the COM position along each velocity."""
    sim = RollingSimulator(model.case_model("A"), SwitchingController(model.case_model("A")), CONFIG)
    rng = np.random.default_rng(5)
    q = np.array([*kin.project_to_closure(np.array(PAPER_Q0[:4]), sim.lengths), -1e-6])
    for _ in range(5):
        qd = sim.project(q, np.concatenate([rng.normal(0.0, 0.5, 4), [-abs(rng.normal(1.0, 0.3))]]))[1]
        qp, qdp = project_rest(sim, q, qd)

        def vcom(qa: np.ndarray, v: np.ndarray, h: float = 1e-6) -> np.ndarray:
            # the COM (floor frame) moved along v: central differences, no Jacobian involved
            return (sim.model.terms(qa + h * v, v).com - sim.model.terms(qa - h * v, v).com) / (2 * h)

        impulse = sim.model.mass * (vcom(qp, qdp) - vcom(q, qd))
        expected = abs(impulse[0]) / impulse[1] if impulse[1] > 0 else np.inf
        assert touchdown_impulse_ratio(sim, q, qd) == pytest.approx(expected, rel=1e-6, abs=1e-9)
        assert impulse[1] > 0.0  # falling onto the floor link: the floor pushes
