"""The trial report (fivebar_ros.trial.report) on synthetic trial bags. ROS-free.

The bags are what ``fivebar-trial --clock sim`` records, built offline instead of by the node suite:
one RollingSimulator run of the Sec. 4.1 roll (case A, kappa 0.8, 500 Hz; it lands at 1.100 s),
published as the nodes publish it (fivebar_ros/nodes/mock_driver.py ``_truth_msg`` and
``_publish_tick``, controller.py ``_publish``): per control tick a ground truth, an estimate (the
truth plus seeded noise), a controller status, an effort command and a joint_states with the torque
applied over the previous tick, all stamped on the tick; a /diagnostics plant status with the
release stamp. From the landing tick on, the ground truth is the mock's plant (RollingPlant, which
matches the simulator to 1e-10 before it; it lands in case B through the impact map) and the
controller holds. The trial metadata are the params file's node parameters, as
Trial.bring_up/note_settings store them.

The report reruns the offline simulator itself from those metadata (Trial settings -> SimConfig),
so the identical bag must come out REPRODUCED with phi_G errors at round-off, and each perturbation
past one of reproduction()'s criteria NOT REPRODUCED with that criterion, and only it, as the reason.
Tolerances: times to 1e-9 s (stamps are exact ns; t = stamp - t0 in float64), angles to 1e-6 deg.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.plant import RollingPlant
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, SimLog
from fivebar_ros.topics import (
    CONTROLLER_STATUS,
    DIAGNOSTICS,
    EFFORT_COMMAND,
    GROUND_TRUTH,
    JOINT_STATES,
    ROLLING_STATE,
    SUITE_TOPICS,
)
from fivebar_ros.trial import report as rp
from fivebar_ros.trial.bag import TRIAL_KEY, make_typestore, read_bag, write_bag
from fivebar_ros.trial.runner import default_params_file, load_params

SEED = 11
RATE_HZ = 500.0
PERIOD = 1.0 / RATE_HZ
PERIOD_NS = 2_000_000
RELEASE_NS = 7_000_000_000  # simulated ns of the plant's release (t = 0)
N_BEFORE = 5  # frozen ticks recorded before the release
N_AFTER = 25  # ticks recorded after the landing
HOLD_TORQUE = 0.5  # N m the controller holds with after the landing
EST_NOISE_DEG = 0.02  # sigma of the estimate's phi_G noise
TIME_TOL = 1e-9  # s
ANGLE_TOL = 1e-6  # deg
DEG = 180.0 / math.pi
MODE_CODES = {"idle": 0, "cog": 1, "shape": 2, "hold": 3, "fault": 4}


@dataclass(frozen=True)
class Edit:
    """How a synthetic trial differs from the offline run it is built from."""

    phi_g_offset_deg: float = 0.0  # added to the ground truth's phi_G over phi_g_window
    phi_g_window: tuple[float, float] = (0.5, 0.7)  # s
    phi_g_cap_deg: float | None = None  # ground-truth phi_G clipped to this
    switch_shift: int = 0  # control periods the status's switch to shape mode comes late (< 0: early)
    never_switch: bool = False  # the status stays in COG mode
    landing: bool = True  # the ground truth changes case after the landing (else the bag ends there)
    fall_back_at: float | None = None  # s: phi (only phi) on the floor from then on
    drop_commands: tuple[int, ...] = ()  # tick indices whose effort_command is missing
    metadata: bool = True
    kappa_in_metadata: float = 0.8
    after_phi_g_offset_deg: float = 0.0  # added to phi_G of the samples after the landing (case B)


@pytest.fixture(scope="module")
def params() -> dict[str, dict[str, Any]]:
    return load_params(default_params_file())


@pytest.fixture(scope="module")
def log(model: RobotModel, params: dict[str, dict[str, Any]]) -> SimLog:
    """The Sec. 4.1 roll, set up directly (not through the report's own settings code)."""
    assert params["controller"]["rate_hz"] == RATE_HZ and params["mock_driver"]["publish_rate_hz"] == RATE_HZ
    case = model.case_model("A")
    out = RollingSimulator(case, SwitchingController(case, ControlParams(kappa=0.8)),
                           SimConfig(rate_hz=RATE_HZ, physics_dt=1e-3, duration=1.5)).run(PAPER_Q0, PAPER_QD0)
    assert out.events == [(pytest.approx(1.1), "landed")] and out.switch_time == pytest.approx(0.38)
    return out


@dataclass(frozen=True)
class Tick:
    """One published tick of the plant (model labels of its case)."""

    case: str
    q: np.ndarray
    qd: np.ndarray
    phi_g: float
    phi_g_dot: float


@pytest.fixture(scope="module")
def after(model: RobotModel, log: SimLog) -> list[Tick]:
    """The mock's plant from the landing tick on: the log's torques up to it, then HOLD_TORQUE."""
    plant = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    for k in range(len(log.t) - 1):
        assert plant.case.name == "A" and np.allclose(plant.q, log.q[k], atol=1e-9), k
        plant.step(np.asarray(log.torque[k]), PERIOD)
    assert plant.case.name == model.case("A").next_case == "B"  # landed within the last period, as the log
    ticks = []
    for _ in range(N_AFTER):
        g = plant.ground_truth()
        ticks.append(Tick(str(g["case"]), np.asarray(g["q"]), np.asarray(g["qd"]), float(g["phi_g"]),
                          float(g["phi_g_dot"])))
        plant.step(np.full(2, HOLD_TORQUE), PERIOD)
    return ticks


def _trial_meta(params: dict[str, dict[str, Any]], kappa: float) -> dict[str, Any]:
    """What Trial.bring_up + note_settings store for a --clock sim trial of the params file."""
    # start_rate 0: the synthetic run's law acts from the release on, as the controller does without
    # waiting for the roll (the report's offline reference then applies no start idle)
    mock = dict(params["mock_driver"])
    ctrl = {**params["controller"], "kappa": kappa, "trigger": "input", "start_rate": 0.0}
    mock.update(lockstep=True, autostart=True, wait_for_release=True)
    return {"robot": False, "clock": "sim", "domain_id": 0, "controller": ctrl, "mock_driver": mock,
            "estimator": dict(params.get("estimator", {})), "kappa": kappa, "strategy": ctrl["strategy"],
            "duration": 1.5, "case": mock["contact_case"], "slope": mock["slope"], "slope_deg": 0.0,
            "q0": [*mock["initial_theta"], mock["initial_phi"]],
            "qd0": [*mock["initial_theta_dot"], mock["initial_phi_dot"]]}


def build_bag(path: Path, model: RobotModel, log: SimLog, after: list[Tick], params: dict[str, dict[str, Any]],
              edit: Edit = Edit()) -> Path:
    """A trial bag of ``log`` (to its landing tick) and ``after`` (from it) as the nodes publish them,
    with ``edit`` applied; returns its path."""
    ts = make_typestore()
    T = ts.types
    rng = np.random.default_rng(SEED)
    case_a = model.case("A")
    case_models = {name: model.case_model(name) for name in ("A", model.case("A").next_case)}
    actuated, encoders = list(model.robot.actuated_joints), list(model.robot.encoder_joints)
    records: list[tuple[str, int, bytes]] = []

    def put(topic: str, stamp_ns: int, msg: Any, delay_ns: int) -> None:
        records.append((topic, stamp_ns + delay_ns, ts.serialize_cdr(msg, SUITE_TOPICS[topic])))

    def header(stamp_ns: int, frame: str = "") -> Any:
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000), frame_id=frame)

    def rolling_state(stamp_ns: int, case: Any, q: np.ndarray, qd: np.ndarray, phi_g: float, phi_g_dot: float,
                      valid: bool = True) -> Any:
        _, _, com, com_dot = case_models[case.name].phi_g(q, qd)
        return T["fivebar_ros/msg/RollingState"](
            header=header(stamp_ns, "floor"), valid=valid, reason="" if valid else "bias estimation at rest",
            contact_case=case.name, floor_link=case.floor_link, pivot_joint=case.pivot_joint,
            phi=float(q[4]), phi_dot=float(qd[4]), phi_g=float(phi_g), phi_g_dot=float(phi_g_dot),
            cog_x=float(com[0]), cog_y=float(com[1]), cog_x_dot=float(com_dot[0]), cog_y_dot=float(com_dot[1]),
            theta=np.asarray(q[:4], dtype=float), theta_dot=np.asarray(qd[:4], dtype=float), closure_residual=0.0)

    def status(stamp_ns: int, mode: str, case: str, phi_g: float, cond: float, cmd: np.ndarray,
               sat: np.ndarray) -> Any:
        return T["fivebar_ros/msg/ControllerStatus"](
            header=header(stamp_ns), mode=MODE_CODES[mode], mode_name=mode, strategy="switching",
            contact_case=case, kappa=edit.kappa_in_metadata, phi_g=float(phi_g), phi_g_ddot_desired=0.0,
            phi_g_ddot_achieved=0.0, phi_grav=0.0, condition_number=float(cond), cond_limit=200.0,
            joint_names=list(actuated), torque_commanded=np.asarray(cmd, dtype=float),
            torque_saturated=np.asarray(sat, dtype=float), saturated=bool(not np.array_equal(cmd, sat)),
            compute_time=1e-4, input_age=0.0, fault_code=0, fault_text="")

    def command(stamp_ns: int, torque: np.ndarray) -> Any:
        return T["sensor_msgs/msg/JointState"](header=header(stamp_ns), name=list(actuated), position=np.zeros(0),
                                               velocity=np.zeros(0), effort=np.asarray(torque, dtype=float))

    def joints(stamp_ns: int, q: np.ndarray, applied: np.ndarray) -> Any:
        eff = np.array([applied[actuated.index(j)] if j in actuated else 0.0 for j in encoders])
        return T["sensor_msgs/msg/JointState"](header=header(stamp_ns), name=list(encoders),
                                               position=np.asarray(q[:4], dtype=float), velocity=np.zeros(4),
                                               effort=eff)

    def diagnostics(stamp_ns: int, release_ns: int) -> Any:
        KV = T["diagnostic_msgs/msg/KeyValue"]
        st = T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=0, name="mock_driver: plant", message="running",
            hardware_id="simulated",
            values=[KV(key="plant_state", value="running"), KV(key="release_stamp", value=str(release_ns))])
        return T["diagnostic_msgs/msg/DiagnosticArray"](header=header(stamp_ns), status=[st])

    # frozen before the release: the initial state at rest, the estimate not valid yet, the law idle
    q0 = np.asarray(log.q[0])
    for k in range(-N_BEFORE, 0):
        s = RELEASE_NS + k * PERIOD_NS
        put(GROUND_TRUTH, s, rolling_state(s, case_a, q0, np.zeros(5), log.phi_g[0], 0.0), 200_000)
        put(ROLLING_STATE, s, rolling_state(s, case_a, q0, np.zeros(5), log.phi_g[0], 0.0, valid=False), 300_000)
        put(CONTROLLER_STATUS, s, status(s, "idle", "A", log.phi_g[0], math.nan, np.zeros(2), np.zeros(2)), 400_000)
        put(EFFORT_COMMAND, s, command(s, np.zeros(2)), 400_000)
        put(JOINT_STATES, s, joints(s, q0, np.zeros(2)), 100_000)
    put(DIAGNOSTICS, RELEASE_NS - 3 * PERIOD_NS, diagnostics(RELEASE_NS - 3 * PERIOD_NS, 0), 50_000)
    put(DIAGNOSTICS, RELEASE_NS, diagnostics(RELEASE_NS, RELEASE_NS), 50_000)

    n = len(log.t) - 1  # the landing tick: the plant is in case B there
    t = np.asarray(log.t)[:n]
    modes = list(log.mode)[:n]
    k_sw = modes.index("shape")
    if edit.never_switch:
        modes = ["cog" if m == "shape" else m for m in modes]
    elif edit.switch_shift > 0:
        modes[k_sw:k_sw + edit.switch_shift] = ["cog"] * edit.switch_shift
    elif edit.switch_shift < 0:
        modes[k_sw + edit.switch_shift:k_sw] = ["shape"] * -edit.switch_shift
    phi_g = np.asarray(log.phi_g)[:n].copy()
    lo, hi = edit.phi_g_window
    phi_g[(t >= lo) & (t <= hi)] += math.radians(edit.phi_g_offset_deg)
    if edit.phi_g_cap_deg is not None:
        phi_g = np.minimum(phi_g, math.radians(edit.phi_g_cap_deg))
    noise = rng.normal(scale=math.radians(EST_NOISE_DEG), size=n + N_AFTER)
    for k, tk in enumerate(t):
        s = RELEASE_NS + k * PERIOD_NS
        q, qd = np.asarray(log.q[k]).copy(), np.asarray(log.qd[k])
        if edit.fall_back_at is not None and tk >= edit.fall_back_at:
            q[4] = 0.0
        put(GROUND_TRUTH, s, rolling_state(s, case_a, q, qd, phi_g[k], log.phi_g_dot[k]), 200_000)
        put(ROLLING_STATE, s, rolling_state(s, case_a, q, qd, phi_g[k] + noise[k], log.phi_g_dot[k]), 300_000)
        put(CONTROLLER_STATUS, s, status(s, modes[k], "A", log.phi_g[k], log.cond[k], log.torque_commanded[k],
                                         log.torque[k]), 400_000)
        if k not in edit.drop_commands:
            put(EFFORT_COMMAND, s, command(s, log.torque[k]), 400_000)
        put(JOINT_STATES, s, joints(s, q, log.torque[k - 1] if k else np.zeros(2)), 100_000)
    if edit.landing:  # the plant goes on in the next case; the controller holds (steps: 1)
        hold = np.full(2, HOLD_TORQUE)
        for j, tick in enumerate(after):
            k, s = n + j, RELEASE_NS + (n + j) * PERIOD_NS
            case = model.case(tick.case)
            pg = tick.phi_g + math.radians(edit.after_phi_g_offset_deg)
            put(GROUND_TRUTH, s, rolling_state(s, case, tick.q, tick.qd, pg, tick.phi_g_dot), 200_000)
            put(ROLLING_STATE, s, rolling_state(s, case, tick.q, tick.qd, pg + noise[k], tick.phi_g_dot),
                300_000)
            put(CONTROLLER_STATUS, s, status(s, "hold", tick.case, tick.phi_g, math.nan, hold, hold), 400_000)
            put(EFFORT_COMMAND, s, command(s, hold), 400_000)
            put(JOINT_STATES, s, joints(s, tick.q, hold if j else log.torque[n - 1]), 100_000)
    custom = {TRIAL_KEY: json.dumps(_trial_meta(params, edit.kappa_in_metadata))} if edit.metadata else None
    topics = {t_: SUITE_TOPICS[t_] for t_ in (GROUND_TRUTH, ROLLING_STATE, CONTROLLER_STATUS, EFFORT_COMMAND,
                                               JOINT_STATES, DIAGNOSTICS)}
    return write_bag(path, topics, records, custom_data=custom)


@pytest.fixture(scope="module")
def make(tmp_path_factory: pytest.TempPathFactory, model: RobotModel, log: SimLog, after: list[Tick],
         params: dict[str, dict[str, Any]]) -> Callable[..., dict[str, Any]]:
    """edit -> the summary of its trial bag (the offline comparison on)."""
    root = tmp_path_factory.mktemp("trials")
    count = iter(range(1000))

    def run(**kw: Any) -> dict[str, Any]:
        path = build_bag(root / f"bag{next(count)}", model, log, after, params, Edit(**kw))
        return rp.summarize(rp.TrialData.from_bag(read_bag(path)))

    return run


@pytest.fixture(scope="module")
def identical(make: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    return make()


# -- the identical run ------------------------------------------------------------------------------
def test_identical_run_is_reproduced(identical: dict[str, Any], log: SimLog) -> None:
    s = identical
    assert s["reproduced"] is True and s["reproduced_reason"] == "matches the offline run"
    o = s["offline"]
    assert o["source"] == "ground truth" and o["max_abs_deg"] <= ANGLE_TOL and o["rms_deg"] <= ANGLE_TOL
    assert o["offline_end"] == "landed" and o["offline_end_time"] == pytest.approx(1.1, abs=TIME_TOL)
    assert o["offline_switch_time"] == pytest.approx(log.switch_time, abs=TIME_TOL)
    assert o["offline_passed_90"] is True
    assert o["offline_max_phi_g_deg"] == pytest.approx(max(log.phi_g) * DEG, abs=ANGLE_TOL)
    # the comparison window: from t0 to END_MARGIN before the last tick before the landing
    assert o["window_s"] == pytest.approx([0.0, 1.1 - PERIOD - rp.END_MARGIN], abs=TIME_TOL)
    assert "REPRODUCED: matches the offline run" in rp.summary_text(s)


def test_summary_events_and_times(identical: dict[str, Any], log: SimLog, after: list[Tick]) -> None:
    s = identical
    t = np.asarray(log.t)
    assert s["t0_source"] == "plant release (mock driver)"
    assert s["phi_g_source"] == "ground truth" and s["passed_90"] is True
    # the largest phi_G published after t0: case A's before the landing tick (case B's after it are below)
    assert max(tick.phi_g for tick in after) < math.pi / 2
    assert s["max_phi_g_deg"] == pytest.approx(max(log.phi_g[:-1]) * DEG, abs=ANGLE_TOL)
    assert s["t_passed_90"] == pytest.approx(t[np.argmax(np.asarray(log.phi_g) > math.pi / 2)], abs=TIME_TOL)
    assert s["switch_time"] == pytest.approx(log.switch_time, abs=TIME_TOL)
    # the landing: the first ground truth of the next case, at the offline run's landing tick
    assert s["landing_time"] == pytest.approx(t[-1], abs=TIME_TOL) == log.first("landed")
    assert s["fell_back_time"] is None and s["end_event"] == "landed"
    assert s["rolling_step_end"] == pytest.approx(t[-1], abs=TIME_TOL)
    assert s["modes"] == ["cog", "hold", "shape"] and s["faults"] == [] and s["fault_steps"] == 0
    assert s["settings"] == {"kappa": 0.8, "strategy": "switching", "case": "A", "slope_deg": 0.0, "duration": 1.5,
                             "robot": False}


def test_summary_torques_conditioning_and_estimate(identical: dict[str, Any], log: SimLog) -> None:
    s = identical
    n = len(log.t) - 1  # law ticks before the landing tick (which holds)
    torque = np.abs(np.asarray(log.torque[:n]))
    assert torque.max() > 5.0  # (the roll's peak: 5.42 N m, well above the hold torque)
    # commanded over the rolling step (t0 .. the landing, whose tick holds), and after it
    assert s["peak_torque_commanded"] == pytest.approx(np.maximum(torque.max(axis=0), HOLD_TORQUE).tolist(), abs=1e-12)
    assert s["peak_torque_commanded_after_step"] == pytest.approx(HOLD_TORQUE)
    # applied (joint_states effort): the previous tick's command
    assert s["peak_torque_applied"] == pytest.approx(torque.max(axis=0).tolist(), abs=1e-12)
    assert s["peak_torque"] == pytest.approx(float(torque.max()), abs=1e-12)
    assert s["torque_limit"] == {"controller": [6.0, 6.0], "driver": [6.0, 6.0]}
    cond = np.asarray(log.cond[:n])
    assert s["max_condition_number"] == pytest.approx(float(np.max(cond)), rel=1e-12)
    assert s["cond_limit"] == 200.0
    assert s["min_cond_margin"] == pytest.approx(200.0 - float(np.max(cond)), rel=1e-12)
    assert s["min_cond_margin_time"] == pytest.approx(float(np.asarray(log.t)[np.argmax(cond)]), abs=TIME_TOL)
    sat = [not np.array_equal(c, u) for c, u in zip(log.torque_commanded[:n], log.torque[:n], strict=True)]
    assert s["saturated_fraction"] == pytest.approx(float(np.mean(sat)))
    # the estimate's error is the injected noise (the same seeded draws), over t0 .. the landing tick
    noise = np.random.default_rng(SEED).normal(scale=EST_NOISE_DEG, size=len(log.t))
    assert s["estimate_phi_g_error_deg"]["max_abs"] == pytest.approx(float(np.max(np.abs(noise))), abs=ANGLE_TOL)
    assert s["estimate_phi_g_error_deg"]["rms"] == pytest.approx(float(np.sqrt(np.mean(noise ** 2))), abs=ANGLE_TOL)
    assert s["loop"]["command_gap_max_s"] == pytest.approx(PERIOD, abs=TIME_TOL)
    assert s["loop"]["missed_cycles"] == 0 and s["loop"]["input_age_max_s"] == 0.0


# -- perturbed runs: each criterion of reproduction(), alone ----------------------------------------
def test_phi_g_beyond_the_criterion_is_not_reproduced(make: Callable[..., dict[str, Any]]) -> None:
    s = make(phi_g_offset_deg=0.5)
    assert s["offline"]["max_abs_deg"] == pytest.approx(0.5, abs=ANGLE_TOL)
    assert s["reproduced"] is False
    assert s["reproduced_reason"] == f"phi_G differs by up to 0.500 deg (> {rp.REPRODUCED_PHI_G_TOL_DEG} deg)"
    assert "NOT REPRODUCED: phi_G differs" in rp.summary_text(s)


def test_phi_g_within_the_criterion_is_reproduced(make: Callable[..., dict[str, Any]]) -> None:
    s = make(phi_g_offset_deg=-0.25)
    assert s["offline"]["max_abs_deg"] == pytest.approx(0.25, abs=ANGLE_TOL)
    assert s["reproduced"] is True, s["reproduced_reason"]


def test_phi_g_error_after_the_window_is_not_compared(make: Callable[..., dict[str, Any]]) -> None:
    """Within END_MARGIN of the landing phi_G is not compared (the event times are, through the end)."""
    s = make(phi_g_offset_deg=2.0, phi_g_window=(1.1 - rp.END_MARGIN + 0.004, 1.2))
    assert s["offline"]["max_abs_deg"] <= ANGLE_TOL and s["reproduced"] is True


def test_no_landing_is_not_reproduced(make: Callable[..., dict[str, Any]]) -> None:
    s = make(landing=False)
    assert s["landing_time"] is None and s["end_event"] == "duration"
    assert s["reproduced"] is False and s["reproduced_reason"] == "end: trial duration, offline landed"


def test_fall_back_is_not_reproduced(make: Callable[..., dict[str, Any]]) -> None:
    s = make(fall_back_at=1.0)
    assert s["fell_back_time"] == pytest.approx(1.0, abs=TIME_TOL) and s["end_event"] == "fell_back"
    assert s["rolling_step_end"] == pytest.approx(1.0, abs=TIME_TOL)
    assert s["offline"]["window_s"][1] == pytest.approx(1.0 - rp.END_MARGIN, abs=TIME_TOL)
    assert s["reproduced"] is False and s["reproduced_reason"] == "end: trial fell_back, offline landed"


@pytest.mark.parametrize("shift", [2, -2])
def test_switch_more_than_one_period_off_is_not_reproduced(make: Callable[..., dict[str, Any]], log: SimLog,
                                                           shift: int) -> None:
    s = make(switch_shift=shift)
    ts = log.switch_time + shift * PERIOD
    assert s["switch_time"] == pytest.approx(ts, abs=TIME_TOL)
    assert s["reproduced"] is False
    assert s["reproduced_reason"] == (f"switch at {ts:.4f} s, offline {log.switch_time:.4f} s "
                                      f"(more than one period {PERIOD:g} s apart)")


def test_switch_one_period_late_is_reproduced(make: Callable[..., dict[str, Any]], log: SimLog) -> None:
    s = make(switch_shift=1)
    assert s["switch_time"] == pytest.approx(log.switch_time + PERIOD, abs=TIME_TOL)
    assert s["reproduced"] is True, s["reproduced_reason"]


def test_no_switch_is_not_reproduced(make: Callable[..., dict[str, Any]], log: SimLog) -> None:
    s = make(never_switch=True)
    assert s["switch_time"] is None and s["reproduced"] is False
    assert s["reproduced_reason"] == f"switch: trial None, offline {log.switch_time}"


def test_not_passing_90_is_not_reproduced(make: Callable[..., dict[str, Any]]) -> None:
    s = make(phi_g_cap_deg=89.0)
    assert s["passed_90"] is False and s["t_passed_90"] is None
    reasons = s["reproduced_reason"].split("; ")
    assert s["reproduced"] is False and reasons[0] == "passed 90 deg: trial no, offline yes"
    assert reasons[1].startswith("phi_G differs by up to") and len(reasons) == 2


def test_settings_other_than_the_run_are_not_reproduced(make: Callable[..., dict[str, Any]]) -> None:
    """The metadata say kappa 1.0 (which does not pass 90 deg offline): the report's offline run must
    use the trial's settings, so the kappa 0.8 bag no longer matches it."""
    s = make(kappa_in_metadata=1.0)
    o = s["offline"]
    assert o["offline_passed_90"] is False and o["offline_switch_time"] is None
    assert s["reproduced"] is False
    assert s["reproduced_reason"].startswith("passed 90 deg: trial yes, offline no; end: trial landed, offline ")


def test_missed_commands_are_counted(make: Callable[..., dict[str, Any]]) -> None:
    s = make(drop_commands=(100, 101, 102))
    assert s["loop"]["missed_cycles"] == 3
    assert s["loop"]["command_gap_max_s"] == pytest.approx(4 * PERIOD, abs=TIME_TOL)
    assert s["reproduced"] is True  # the loop's health is reported, not a reproduction criterion


def test_robot_bag_without_metadata(make: Callable[..., dict[str, Any]], log: SimLog) -> None:
    """A bag of ``ros2 bag record`` on the robot: the events from what was published, no verdict."""
    s = make(metadata=False)
    assert "reproduced" not in s and "offline" not in s and "end_event" not in s and s["settings"] == {}
    assert s["switch_time"] == pytest.approx(log.switch_time, abs=TIME_TOL)
    assert s["landing_time"] == pytest.approx(log.t[-1], abs=TIME_TOL)
    assert s["torque_limit"] == {"controller": None, "driver": None}


# -- the pieces, on hand-made summaries --------------------------------------------------------------
def _offline(**kw: Any) -> dict[str, Any]:
    return {"offline_passed_90": True, "offline_end": "landed", "offline_switch_time": 0.38, "max_abs_deg": 0.0,
            **kw}


@pytest.mark.parametrize("summary, end", [
    ({"landing_time": 1.1, "fell_back_time": None}, "landed"),
    ({"landing_time": 1.1, "fell_back_time": 1.1}, "landed"),  # the same tick: it landed
    ({"landing_time": 1.2, "fell_back_time": 1.0}, "fell_back"),
    ({"landing_time": None, "fell_back_time": 0.4}, "fell_back"),
    ({}, "duration"),
])
def test_trial_end(summary: dict[str, Any], end: str) -> None:
    assert rp.trial_end(summary) == end


def test_reproduction_boundaries() -> None:
    base = {"passed_90": True, "landing_time": 1.1, "switch_time": 0.38 + PERIOD}
    assert rp.reproduction({**base, "offline": _offline()}, PERIOD) == (True, "matches the offline run")
    ok, why = rp.reproduction({**base, "switch_time": 0.38 + 1.01 * PERIOD, "offline": _offline()}, PERIOD)
    assert not ok and why.startswith("switch at 0.3820 s")
    tol = rp.REPRODUCED_PHI_G_TOL_DEG
    assert rp.reproduction({**base, "offline": _offline(max_abs_deg=tol)}, PERIOD)[0] is True
    assert rp.reproduction({**base, "offline": _offline(max_abs_deg=tol + 1e-9)}, PERIOD)[0] is False
    ok, why = rp.reproduction({**base, "offline": {"error": "no such case 'Z'"}}, PERIOD)
    assert not ok and why == "no offline comparison (no such case 'Z')"
    ok, why = rp.reproduction({**base, "offline": {}}, PERIOD)
    assert not ok and "no offline comparison" in why


def test_compare_offline_without_samples_is_empty(tmp_path: Path, model: RobotModel, log: SimLog,
                                                  after: list[Tick], params: dict[str, dict[str, Any]]) -> None:
    data = rp.TrialData.from_bag(read_bag(build_bag(tmp_path / "bag", model, log, after, params)))
    assert rp.compare_offline(data, None) == {}
    assert rp.compare_offline(data, log)["max_abs_deg"] <= ANGLE_TOL  # the log given directly: the same
    assert rp.offline_reference({}) is None and rp.offline_reference({"case": "A"}) is None


def test_report_writes_plots_and_json(tmp_path: Path, model: RobotModel, log: SimLog, after: list[Tick],
                                      params: dict[str, dict[str, Any]]) -> None:
    bag = build_bag(tmp_path / "bag", model, log, after, params)
    summary = rp.report(bag, tmp_path / "out", extra={"processes": {"controller": 0}})
    for name in ("phi_g.png", "torques.png", "shapes.png"):
        assert (tmp_path / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    stored = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert stored["reproduced"] is True and stored["processes"] == {"controller": 0}
    assert stored["switch_time"] == pytest.approx(summary["switch_time"])
    text = (tmp_path / "out" / "summary.txt").read_text()
    assert text == rp.summary_text(summary) and "processes: controller exit 0" in text


def test_max_phi_g_is_the_first_roll_over_s(make: Callable[..., dict[str, Any]], log: SimLog) -> None:
    """After the landing phi_G is the next case's, about another pivot: a large value there (here the
    post-landing samples raised by 100 deg) is not the roll-over's maximum."""
    s = make(after_phi_g_offset_deg=100.0)
    assert s["landing_time"] is not None and s["landing_time"] < 1.11
    # the last sample before the landing (the bag's samples at the landing tick are in case B already)
    assert s["max_phi_g_deg"] == pytest.approx(max(log.phi_g[:-1]) * DEG, abs=ANGLE_TOL)


def test_floor_summary_finds_the_first_lift_off_and_slip_in_the_rolling_step() -> None:
    """floor_summary on a synthetic replay log (1 kHz from 0.5 ms): a normal force that crosses zero
    is a lift-off at that tick, a friction use above the plant's mu a slip; ticks after the rolling
    step's end and before the release do not count; without a plant mu only lift-off is judged."""
    from fivebar_ros.sim.lockstep import LockstepLog

    log = LockstepLog()
    for k in range(-2, 20):
        t = 0.0005 + k * 0.001
        normal = -5.0 if k == 7 else (-50.0 if k in (-1, 15) else 20.0)  # 15: after the step's end
        tangential = 12.0 if k == 4 else 4.0  # friction use 0.6 at k = 4, 0.2 elsewhere
        log.t.append(t)
        log.reaction.append((tangential, normal))
    fl = rp.floor_summary(log, t_end=0.0125, mu=0.5)
    assert fl["ticks"] == 13 and fl["until_s"] == pytest.approx(0.0125)
    assert fl["lift_off_at"] == pytest.approx(0.0075) and fl["slip_at"] == pytest.approx(0.0045)
    assert fl["min_normal_N"] == -5.0 and fl["max_friction_use"] == pytest.approx(0.6) and not fl["held"]
    only_lift = rp.floor_summary(log, t_end=0.0065, mu=None)
    assert only_lift["held"] and only_lift["slip_at"] is None and only_lift["mu"] is None
    assert not rp.floor_summary(log, t_end=0.0125, mu=None)["held"]  # the lift-off at 7.5 ms
