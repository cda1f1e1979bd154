"""Plots and summary of one rolling trial from its rosbag2 bag (ROS-free: rosbags, numpy, matplotlib).

Used by ``fivebar-trial`` (after recording) and ``fivebar-plot BAG`` (any bag of the suite's topics,
including one recorded with ``ros2 bag record`` on the robot: then there is no ground truth and no
trial metadata, and what the estimator and the controller published is used).

Time origin ``t = 0``: the mock driver's release of the plant (``release_stamp`` in its
/diagnostics), else the first controller status in COG or shape mode, else the first message.

Summary (``summary.json`` and ``summary.txt``): whether phi_G passed 90 deg (``switch_phi_g``), the
switch time (first status in shape mode), the landing time (first change of contact case), the
fall-back time (phi back to 0 before landing), peak torques (commanded on ``effort_command`` and
applied, as the driver measured, on ``joint_states``) against the limits, the saturated fraction,
the largest condition number and the smallest margin to ``cond_limit`` over the steps that solved a
mode (COG or shape), the estimator's phi_G error against the ground truth, faults, and, for mock
trials with metadata, the difference to the offline simulator run of the same settings.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from collections.abc import Callable
from typing import Any, TypedDict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fivebar_ros.trial.bag import Bag, TopicData, read_bag  # noqa: E402
from fivebar_ros.topics import (  # noqa: E402
    CONTROLLER_STATUS,
    DIAGNOSTICS,
    EFFORT_COMMAND,
    GROUND_TRUTH,
    JOINT_STATES,
    ROLLING_STATE,
)

DEG = 180.0 / math.pi
ACTIVE_MODES = ("cog", "shape", "profile")


@dataclass
class Series:
    """A time series relative to the trial's t0 (s)."""

    t: np.ndarray
    values: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.t)


def _rows(col: np.ndarray, n: int) -> np.ndarray:
    """A ragged/object column of float lists -> (N, n) float array, NaN where missing."""
    if col.dtype != object and col.ndim == 2 and col.shape[1] == n:
        return col.astype(float)
    out = np.full((len(col), n), np.nan)
    for i, v in enumerate(col):
        v = np.asarray(v, dtype=float).ravel()
        out[i, :min(n, len(v))] = v[:n]
    return out


def release_time(bag: Bag) -> float | None:
    """The mock driver's release stamp (s) from /diagnostics, or None."""
    if DIAGNOSTICS not in bag:
        return None
    for msg in bag[DIAGNOSTICS].messages:
        for st in msg.status:
            if not st.name.endswith(": plant"):
                continue
            for kv in st.values:
                if kv.key == "release_stamp" and kv.value not in ("", "0"):
                    return int(kv.value) * 1e-9
    return None


def time_origin(bag: Bag) -> tuple[float, str]:
    """(t0 in s, what it is)."""
    t0 = release_time(bag)
    if t0 is not None:
        return t0, "plant release (mock driver)"
    if CONTROLLER_STATUS in bag:
        st = bag[CONTROLLER_STATUS]
        active = np.isin(st["mode_name"].astype(str), ACTIVE_MODES)
        if active.any():
            return float(st.stamp[np.argmax(active)]), "first controller step in COG/shape mode"
    firsts = [float(d.stamp[0]) for d in bag.topics.values() if len(d)]
    return (min(firsts) if firsts else 0.0), "first message"


def _state_series(d: TopicData, t0: float) -> Series:
    v = {k: d[k] for k in ("phi", "phi_dot", "phi_g", "phi_g_dot", "valid", "contact_case", "theta")
         if k in d}
    v["contact_case"] = v["contact_case"].astype(str)
    return Series(d.stamp - t0, v)


@dataclass
class TrialData:
    """What the report needs, extracted from a bag."""

    bag: Bag
    t0: float
    t0_source: str
    truth: Series | None
    estimate: Series | None
    status: Series | None
    command: Series | None
    measured: Series | None
    trial: dict[str, Any]

    @classmethod
    def from_bag(cls, bag: Bag) -> TrialData:
        t0, src = time_origin(bag)
        truth = _state_series(bag[GROUND_TRUTH], t0) if GROUND_TRUTH in bag else None
        est = _state_series(bag[ROLLING_STATE], t0) if ROLLING_STATE in bag else None
        status = None
        if CONTROLLER_STATUS in bag:
            s = bag[CONTROLLER_STATUS]
            status = Series(s.stamp - t0, {
                "mode": s["mode_name"].astype(str), "phi_g": s["phi_g"],
                "cond": s["condition_number"], "cond_limit": s["cond_limit"],
                "tau_cmd": _rows(s["torque_commanded"], 2), "tau": _rows(s["torque_saturated"], 2),
                "saturated": s["saturated"].astype(bool), "fault": s["fault_text"].astype(str),
                "kappa": s["kappa"], "compute_time": s["compute_time"], "input_age": s["input_age"]})
        command = None
        if EFFORT_COMMAND in bag:
            c = bag[EFFORT_COMMAND]
            command = Series(c.stamp - t0, {"effort": _rows(c["effort"], 2)})
        measured = None
        if JOINT_STATES in bag:
            j = bag[JOINT_STATES]
            names = list(j["name"][0]) if len(j) else []
            idx = [names.index(n) for n in ("left_motor_joint", "right_motor_joint") if n in names]
            if len(idx) == 2 and "effort" in j:
                eff = _rows(j["effort"], len(names))
                measured = Series(j.stamp - t0, {"effort": eff[:, idx]})
        return cls(bag, t0, src, truth, est, status, command, measured, bag.trial)

    @property
    def phi_g_source(self) -> tuple[str, Series | None]:
        if self.truth is not None and len(self.truth):
            return "ground truth", self.truth
        return "estimate", self.estimate


def _first(t: np.ndarray, mask: np.ndarray) -> float | None:
    return float(t[np.argmax(mask)]) if mask.any() else None


def _case_change(s: Series | None) -> float | None:
    if s is None or not len(s):
        return None
    after = s.t >= 0.0
    cases = s.values["contact_case"]
    if not after.any():
        return None
    first = cases[after][0]
    change = after & (cases != first) & (cases != "")
    return _first(s.t, change)


def offline_reference(trial: dict[str, Any], duration: float | None = None):  # noqa: ANN201 - SimLog
    """The offline simulator run of the trial's settings (case, slope, initial state, control
    parameters of the controller or its plan, its rate); None without the metadata."""
    from fivebar_ros.control.law import SwitchingController
    from fivebar_ros.sim.simulator import RollingSimulator, SimConfig

    if not trial or "q0" not in trial:
        return None
    params_for, robot_model, cfg, _step_law = _offline_settings(trial)
    if duration is not None:
        cfg["duration"] = float(duration)
    case = str(trial.get("case", "A"))
    slope = float(trial.get("slope", 0.0))
    model = robot_model.case_model(case, slope)
    plant = offline_plant(trial)
    config = _with_plant_errors(SimConfig(**cfg), plant)
    config = replace(config, start_idle=_start_idle(trial, config))
    plant_cm = plant.robot_model().case_model(case, slope) if plant is not None else model
    sim = RollingSimulator(plant_cm, SwitchingController(model, params_for(case)), config)
    return sim.run(*_plant_start(trial, plant_cm, config))


def _start_rate(trial: dict[str, Any]) -> float:
    """rad/s, the trial's controller start_rate (its default when the metadata has none)."""
    from fivebar_ros.control.supervisor import DEFAULT_START_RATE

    return float(trial.get("controller", {}).get("start_rate", DEFAULT_START_RATE))


def _start_idle(trial: dict[str, Any], config: Any) -> float:  # noqa: ANN401 - SimConfig
    """s, how long the joints get zero torque after the release in the suite: the mock's last sample
    before the release shows the held robot (zero rates), so a controller with a start_rate sends
    zero until its first rolling sample, half a tick after the release, and that command reaches the
    joints one command latency later; 0 without a start_rate. (A start below the start_rate never
    starts the law: zero for the whole run.)"""
    rate = _start_rate(trial)
    if rate <= 0.0:
        return 0.0
    if abs(float(np.asarray(trial["qd0"], dtype=float)[4])) < rate:
        return float(config.duration)
    return 0.5 / float(config.rate_hz) + float(config.command_latency)


def offline_plant(trial: dict[str, Any]):  # noqa: ANN201 - PlantDescription | None
    """The mock driver's own plant (its ``plant_config`` directory) for the offline references, or
    None (the controller's model is the plant). The offline runs take its rigid body, motor torque
    gains and joint friction; not its floor mu (the mock's pinned pivot does not slip: the offline
    runs keep their mu, as for a nominal trial) or other sensor errors: they read the true state,
    delayed by the plant's sensor and command latencies (the jitter its own draw, so not tick for tick
    the mock's: :func:`fivebar_ros.sim.lockstep.replay` is)."""
    from fivebar_ros.model.plant_description import PlantDescription

    path = str(trial.get("mock_driver", {}).get("plant_config", "") or "")
    return PlantDescription.from_dir(path) if path else None


def _with_plant_errors(config: Any, plant: Any) -> Any:  # noqa: ANN401 - SimConfig
    """``config`` with ``plant``'s torque gains, joint friction and latencies (its mu left out, see
    :func:`offline_plant`); ``config`` itself without a plant."""
    from fivebar_ros.sim.simulator import plant_config

    return config if plant is None else replace(plant_config(config, plant, latency=True), mu=config.mu).validate()


def _plant_start(trial: dict[str, Any], plant_cm: Any, config: Any) -> tuple[np.ndarray, np.ndarray]:
    """The trial's initial state on the plant's closed loop, projected as the mock's plant projects
    it (fivebar_ros.sim.plant.RollingPlant): a shape that closes the model's loop does not close a
    plant's of other lengths (rad, rad/s)."""
    from fivebar_ros.sim.simulator import RollingSimulator

    q0, qd0 = np.asarray(trial["q0"], dtype=float), np.asarray(trial["qd0"], dtype=float)
    return RollingSimulator(plant_cm, None, config).project(q0, qd0)


def _offline_settings(trial: dict[str, Any]) -> tuple[Callable[[str], Any], Any, SimConfigArgs,
                                                     Callable[[int, str, Any, Any, bool], Any] | None]:
    """(case -> ControlParams, RobotModel, SimConfig keyword arguments, per-step law or None) of the
    trial's settings.

    The law's settings are the controller's parameters, or, for the cases its ``plan_file`` plans,
    the plan's; with a multi-step sequence from the trial's first case in that file, the per-step law
    (``params_for_step`` of the multi-step runner) chooses as the controller does
    (:func:`fivebar_ros.control.supervisor.law_for`). The control rate is the controller's ``rate_hz``
    on the wall clock, and the sensor rate (one cycle per sample) on the sim clock; the physics step
    the mock driver's."""
    from fivebar_ros.control.law import ControlParams
    from fivebar_ros.model.dynamics import RobotModel

    ctrl = dict(trial.get("controller", {}))
    mock = dict(trial.get("mock_driver", {}))
    names = {f.name for f in fields(ControlParams)}
    kw: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in ctrl.items() if k in names}
    if kw.get("strategy") == "idle":
        kw["strategy"] = "passive"
    params = ControlParams(**kw).validate()
    model = RobotModel.load()
    rate = float(mock.get("publish_rate_hz", 500.0)) if trial.get("clock") == "sim" else float(ctrl.get("rate_hz", 500.0))
    physics_dt = min(1.0 / float(mock.get("physics_rate_hz", 1000.0)), 1.0 / rate)
    plans: dict[str, Any] = {}
    sequence: tuple[tuple[str, Any], ...] = ()
    if ctrl.get("plan_file"):
        from fivebar_ros.control.supervisor import DEFAULT_PLAN_MU, load_plans, load_sequences

        plan_args = (str(ctrl["plan_file"]), model.cases, params, float(ctrl.get("plan_mu", DEFAULT_PLAN_MU)),
                     float(ctrl.get("rate_hz", rate)), bool(ctrl.get("tracking", False)))
        plans = load_plans(*plan_args)
        sequence = load_sequences(*plan_args).get(str(trial.get("case", "A")), ())
    cfg: SimConfigArgs = {"rate_hz": rate, "physics_dt": physics_dt, "duration": float(trial.get("duration", 1.5))}
    step_law = None
    if sequence:
        from fivebar_ros.control.supervisor import law_for

        def step_law(step: int, case: str, _q: Any, _qd: Any, _resting: bool) -> Any:
            return law_for(case, step, sequence, plans, params)

    from fivebar_ros.control.plans import with_floor_guard

    def case_law(case: str) -> Any:
        return with_floor_guard(plans.get(case, params), params.floor_guard_settings())

    return case_law, model, cfg, step_law


#: deg: a multi-step trial matches its offline multi-step run when phi_G stays within this of it in
#: every step it is compared in
STEPS_PHI_G_TOL_DEG = 0.5


def tick_phase(trial: dict[str, Any], data: TrialData | None = None) -> float:
    """The control grid of a mock trial: the time of the first control tick after the plant's
    release (s, in [0, period)). From the trial's commands (the first ``effort_command`` stamped at or
    after t = 0, modulo the period) when there are any, else, on the sim clock, the mock's lockstep
    rule: the release lies half a tick after a sample (``period - period // 2`` in ns)."""
    cfg = _offline_settings_rate(trial)
    period_ns = int(round(1e9 / cfg))
    if data is not None and data.command is not None and len(data.command):
        after = data.command.t[data.command.t >= -1e-9]
        if len(after):
            ns = int(round(float(after[0]) * 1e9)) % period_ns
            return ns * 1e-9
    return (period_ns - period_ns // 2) * 1e-9 if trial.get("clock") == "sim" else 0.0


def _offline_settings_rate(trial: dict[str, Any]) -> float:
    """The control rate (Hz) of the offline reference: as :func:`_offline_settings` chooses it."""
    ctrl, mock = dict(trial.get("controller", {})), dict(trial.get("mock_driver", {}))
    return float(mock.get("publish_rate_hz", 500.0)) if trial.get("clock") == "sim" else float(ctrl.get("rate_hz", 500.0))


def offline_steps(trial: dict[str, Any], data: TrialData | None = None):  # noqa: ANN201 - MultiStepResult
    """The offline multi-step run (fivebar_ros.sim.multistep.roll) of a trial with ``steps`` > 1, or None.

    It models what the suite does: one fixed control grid for the whole run
    (:func:`tick_phase`), the first command the controller's answer to the sample before the release
    (the mock holds the robot still until then: zero rates), and each landing learnt from the
    estimate (the estimator's ``landing_tolerance``: the next step's law takes over at the first tick
    where the landing vertex is that close to the floor, before the contact if it is)."""
    from fivebar_ros.sim.multistep import roll
    from fivebar_ros.sim.simulator import SimConfig

    steps = int(trial.get("controller", {}).get("steps", 1) or 1)
    if steps <= 1 or "q0" not in trial:
        return None
    params_for, model, cfg, step_law = _offline_settings(trial)
    tolerance = float(trial.get("estimator", {}).get("landing_tolerance", 0.0))
    case, slope = str(trial.get("case", "A")), float(trial.get("slope", 0.0))
    plant = offline_plant(trial)
    config = _with_plant_errors(SimConfig(**cfg), plant)
    plant_model = plant.robot_model() if plant is not None else None
    q0, qd0 = (_plant_start(trial, plant_model.case_model(case, slope), config) if plant_model is not None
               else (np.asarray(trial["q0"], dtype=float), np.asarray(trial["qd0"], dtype=float)))
    return roll(model, case, q0, qd0, steps, config, params_for=params_for, slope=slope,
                params_for_step=step_law, tick_phase=tick_phase(trial, data), landing_tolerance=tolerance,
                first_sample_qd=np.zeros(5), plant_model=plant_model, start_rate=_start_rate(trial))


def compare_steps(data: TrialData, result: Any) -> list[dict[str, Any]]:
    """Per step of the offline multi-step run: its case, how it ended, and the trial's ground-truth
    phi_G against it in that case up to END_MARGIN s before the step's end (deg); a step no longer
    than END_MARGIN that the trial reached is ``shorter_than_margin`` (nothing to compare)."""
    rows: list[dict[str, Any]] = []
    truth = data.truth
    for seg, rep in zip(result.segments, result.steps, strict=True):
        row: dict[str, Any] = {"step": rep.step, "case": seg.case, "offline_end": rep.end,
                               "offline_t_start": rep.t_start, "offline_t_end": rep.t_end}
        t_off = np.asarray(seg.log.t)
        pg_off = np.asarray(seg.log.phi_g)
        if truth is None or not len(truth):
            rows.append(row)
            continue
        ok = (truth.values["contact_case"] == seg.case) & np.isfinite(truth.values["phi_g"])
        ok &= (truth.t >= rep.t_start - 1e-9) & (truth.t <= rep.t_end)
        t_end = rep.t_end - END_MARGIN if rep.end != "duration" else rep.t_end
        if t_end <= rep.t_start and ok.any():
            # a step that ends within the margin of its start (a landing on another vertex right after
            # the impact) has nothing to compare by construction; the trial reached its case
            row["shorter_than_margin"] = True
        elif ok.sum() >= 2:
            t_end = min(t_end, float(truth.t[ok][-1]))
            m = (t_off >= max(float(truth.t[ok][0]), rep.t_start)) & (t_off <= t_end)
            if m.sum() >= 2:
                err = (np.interp(t_off[m], truth.t[ok], truth.values["phi_g"][ok]) - pg_off[m]) * DEG
                row.update({"max_abs_deg": float(np.max(np.abs(err))), "window_s": [float(t_off[m][0]), t_end]})
        rows.append(row)
    return rows


#: deg: a sim-clock trial is its replay (fivebar_ros.sim.lockstep: the same components without ROS)
#: when phi_G agrees within this at every tick; observed: 0 (bit for bit, with seeded sensor noise
#: too), so anything above floating-point noise is something the suite lost or changed
REPLAY_TOL_DEG = 1e-6


def replay_trial(trial: dict[str, Any], data: TrialData) -> Any:  # noqa: ANN401 - LockstepLog
    """The replay of a sim-clock mock trial (:func:`fivebar_ros.sim.lockstep.replay`) up to its last
    ground-truth sample, or None when it is not one (robot, wall clock, a multi-step trial only)."""
    from fivebar_ros.sim.lockstep import replay

    if trial.get("clock") != "sim" or trial.get("robot") or data.truth is None or not len(data.truth):
        return None
    return replay(trial, duration=float(data.truth.t[-1]) + 1e-9)


def compare_replay(data: TrialData, log: Any) -> dict[str, Any]:
    """The trial's ground truth against its replay, tick by tick (matched on the stamp): the ticks
    compared, the ticks where the contact case differs, and per contact-case segment of the replay
    (its steps, a rocking touchdown included) the largest |d phi_G| (deg). ``matched``: the same case
    at every tick and phi_G within :data:`STEPS_PHI_G_TOL_DEG`; ``exact``: within :data:`REPLAY_TOL_DEG`."""
    truth = data.truth
    a = log.arrays()
    if truth is None or not len(truth) or not len(a["t"]):
        return {}
    us = np.round(np.asarray(truth.t) * 1e6).astype(np.int64)
    index = {int(k): i for i, k in enumerate(us)}
    pairs = [(j, index[int(k)]) for j, k in enumerate(np.round(a["t"] * 1e6).astype(np.int64)) if int(k) in index]
    if not pairs:
        return {"ticks": 0}
    j = np.array([p[0] for p in pairs])
    i = np.array([p[1] for p in pairs])
    err = np.abs(np.asarray(truth.values["phi_g"])[i] - a["phi_g"][j]) * DEG
    case_diff = int(np.sum(np.asarray(truth.values["contact_case"])[i] != a["case"][j]))
    rows: list[dict[str, Any]] = []
    cases = a["case"][j]
    start = 0
    for k in range(1, len(j) + 1):
        if k == len(j) or cases[k] != cases[start]:
            rows.append({"segment": len(rows) + 1, "case": str(cases[start]), "t_start": float(a["t"][j[start]]),
                         "t_end": float(a["t"][j[k - 1]]), "max_abs_deg": float(np.max(err[start:k]))})
            start = k
    worst = float(np.max(err))
    # replayed ticks the bag has no ground truth for (the recorder's loss; after the trial's end the
    # nodes stop one by one): how many, and the first
    have = np.zeros(len(a["t"]), dtype=bool)
    have[j] = True
    first_missing = float(a["t"][~have][0]) if (~have).any() else None
    return {"ticks": len(j), "ticks_replayed": len(a["t"]), "ticks_missing": int((~have).sum()),
            "first_missing_t": first_missing, "case_differs": case_diff, "max_abs_deg": worst,
            "rows": rows, "matched": case_diff == 0 and worst <= STEPS_PHI_G_TOL_DEG,
            "exact": case_diff == 0 and worst <= REPLAY_TOL_DEG}


#: s before the first end event (landing, fall-back) of either run where the phi_G comparison stops:
#: near an impact phi_G moves fast and a few ms of event timing dominate; the event times are
#: compared instead (``offline_end_time``)
END_MARGIN = 0.05


def compare_offline(data: TrialData, log: Any) -> dict[str, Any]:
    """phi_G of the trial (ground truth, else estimate) against the offline run, on the offline
    run's grid up to :data:`END_MARGIN` s before the first end event of either (deg)."""
    name, s = data.phi_g_source
    if s is None or not len(s) or log is None:
        return {}
    t_sim = np.asarray(log.t)
    pg_sim = np.asarray(log.phi_g)
    ends = [t for t, e in log.events if e in ("landed", "fell_back", "lift_off", "slip")]
    t_end = min([t_sim[-1], *ends])
    # the trial's samples in its first contact case only (phi_G jumps at a landing: no interpolation
    # across it), up to its last such sample
    after = s.t >= 0.0
    if not after.any():
        return {}
    cases = s.values["contact_case"]
    ok = (cases == cases[after][0]) & np.isfinite(s.values["phi_g"])
    if "valid" in s.values:
        ok &= s.values["valid"].astype(bool)
    trial_end = _case_change(s)
    if trial_end is not None:
        ok &= s.t < trial_end
    if ok.sum() < 2:
        return {}
    t_end = min(t_end, float(s.t[ok][-1]))
    fell = s.t[ok & (s.values["phi"] <= math.radians(0.05))] if "phi" in s.values else np.array([])
    fell = fell[fell > 0.05]
    if ends or trial_end is not None or len(fell):
        t_end = min(t_end, *(ends or [math.inf]), trial_end or math.inf, *(fell[:1] if len(fell) else [math.inf]))
        t_end -= END_MARGIN
    m = (t_sim >= 0.0) & (t_sim <= t_end)
    if m.sum() < 2 or ok.sum() < 2:
        return {}
    pg_trial = np.interp(t_sim[m], s.t[ok], s.values["phi_g"][ok])
    err = (pg_trial - pg_sim[m]) * DEG
    return {"source": name, "window_s": [0.0, float(t_end)], "max_abs_deg": float(np.max(np.abs(err))),
            "rms_deg": float(np.sqrt(np.mean(err * err))),
            "offline_max_phi_g_deg": float(np.max(pg_sim) * DEG),
            "offline_passed_90": bool(np.max(pg_sim) > math.pi / 2),
            "offline_end": next((e for _, e in log.events if e != "singular"), "duration"),
            "offline_end_time": float(next((t for t, e in log.events if e != "singular"), t_sim[-1])),
            "offline_switch_time": next((float(t) for t, mo in zip(log.t, log.mode, strict=True) if mo == "shape"),
                                        None)}


class SimConfigArgs(TypedDict):
    """Keyword arguments of fivebar_ros.sim.simulator.SimConfig the trial report sets."""

    rate_hz: float
    physics_dt: float
    duration: float


#: a reproduced trial's phi_G stays within this of the offline run up to its end event (deg)
REPRODUCED_PHI_G_TOL_DEG = 0.3
#: a reproduced trial's end event (landing or fall-back) is within this many control periods of the
#: offline one: the estimator declares a landing within its landing_tolerance (1 mm) of the floor,
#: up to a period before the plant's contact, and each side samples on its own period grid
REPRODUCED_END_TIME_PERIODS = 2.0


def trial_end(summary: dict[str, Any]) -> str:
    """How the trial's rolling step ended: ``landed``, ``fell_back`` or ``duration``."""
    land, fell = summary.get("landing_time"), summary.get("fell_back_time")
    if land is not None and (fell is None or land <= fell):
        return "landed"
    return "fell_back" if fell is not None else "duration"


def reproduction(summary: dict[str, Any], period: float) -> tuple[bool, str]:
    """Whether the trial reproduces the offline run of its settings, and why not.

    Reproduced: the same pass of phi_G = 90 deg, the same end event, the switch to shape mode within
    one control ``period`` (s) of the offline one (or neither switches), the end event within
    :data:`REPRODUCED_END_TIME_PERIODS` periods of the offline one, and phi_G within
    :data:`REPRODUCED_PHI_G_TOL_DEG` of it up to the end (the window of :func:`compare_offline`).
    """
    o = summary.get("offline") or {}
    if not o or "error" in o:
        return False, f"no offline comparison ({o.get('error', 'no metadata or samples')})"
    why = []
    if bool(summary.get("passed_90")) != bool(o["offline_passed_90"]):
        why.append(f"passed 90 deg: trial {'yes' if summary.get('passed_90') else 'no'}, offline "
                   f"{'yes' if o['offline_passed_90'] else 'no'}")
    end = trial_end(summary)
    if end != o["offline_end"]:
        why.append(f"end: trial {end}, offline {o['offline_end']}")
    elif end != "duration" and o.get("offline_end_time") is not None:
        t_end = summary.get("landing_time") if end == "landed" else summary.get("fell_back_time")
        tol = REPRODUCED_END_TIME_PERIODS * period
        if t_end is not None and abs(float(t_end) - float(o["offline_end_time"])) > tol + 1e-6:
            why.append(f"{end} at {float(t_end):.4f} s, offline {float(o['offline_end_time']):.4f} s "
                       f"(more than {REPRODUCED_END_TIME_PERIODS:g} periods apart)")
    ts, to = summary.get("switch_time"), o.get("offline_switch_time")
    if (ts is None) != (to is None):
        why.append(f"switch: trial {ts}, offline {to}")
    elif ts is not None and to is not None and abs(ts - to) > period + 1e-6:
        why.append(f"switch at {ts:.4f} s, offline {to:.4f} s (more than one period {period:g} s apart)")
    if o["max_abs_deg"] > REPRODUCED_PHI_G_TOL_DEG:
        why.append(f"phi_G differs by up to {o['max_abs_deg']:.3f} deg (> {REPRODUCED_PHI_G_TOL_DEG} deg)")
    return (not why), ("; ".join(why) if why else "matches the offline run")


def summarize(data: TrialData, offline: bool = True) -> dict[str, Any]:
    """The trial's summary (JSON-able; angles in deg, times in s from t0, torques in N m)."""
    trial = data.trial
    ctrl = trial.get("controller", {})
    out: dict[str, Any] = {"bag": str(data.bag.path), "t0_source": data.t0_source,
                           "settings": {k: trial[k] for k in ("kappa", "strategy", "case", "slope_deg", "duration",
                                                              "robot") if k in trial}}
    _roll_over_summary(out, data, float(ctrl.get("switch_phi_g", math.pi / 2)))
    _estimate_error_summary(out, data)
    # the rolling step: from t0 to the landing or the fall-back (the robot rests after either)
    ends = [v for v in (out.get("landing_time"), out.get("fell_back_time")) if v is not None]
    t_end = min(ends) if ends else math.inf
    out["rolling_step_end"] = t_end if ends else None
    if data.status is not None and len(data.status):
        _status_summary(out, data.status, t_end)
    out["torque_limit"] = {"controller": ctrl.get("torque_limit"),
                           "driver": trial.get("mock_driver", {}).get("torque_limit")}
    _torque_summary(out, data, t_end)
    loop = loop_health(data, t_end, 1.0 / float(ctrl.get("rate_hz", 500.0)))
    if loop:
        out["loop"] = loop
    if offline and trial and not trial.get("robot", False):
        _extra(out, "offline", lambda: compare_offline(data, offline_reference(trial)))
        out["end_event"] = trial_end(out)
        out["reproduced"], out["reproduced_reason"] = reproduction(out, 1.0 / float(ctrl.get("rate_hz", 500.0)))
        _extra(out, "steps", lambda: _steps_summary(data, offline_steps(trial, data)))
        replayed = _attempt(out, "replay", lambda: replay_trial(trial, data))
        if replayed is not None:
            _extra(out, "replay", lambda: _replay_summary(data, replayed))
            _extra(out, "floor", lambda: floor_summary(replayed, t_end, _plant_mu(trial)))
    return out


def _plant_mu(trial: dict[str, Any]) -> float | None:
    """The floor friction coefficient of the mock's plant description, None without one."""
    plant = offline_plant(trial)
    return None if plant is None or plant.mu is None else float(plant.mu)


def floor_summary(log: Any, t_end: float, mu: float | None) -> dict[str, Any]:  # noqa: ANN401 - LockstepLog
    """Whether the floor would have held the pinned pivot in the rolling step (t = 0 to ``t_end``),
    from the replay's floor reaction under the torque the joints got (the mock's pinned plant does
    not lift off or slip, so a trial through it lands whatever the floor would have to give): the
    least normal force (N), the largest friction use |R_x| / R_y, and the first tick (s) of a lift-off
    (normal force <= 0) and, with the plant's ``mu``, of a slip (use > mu). ``held``: neither."""
    a = log.arrays()
    m = (a["t"] >= 0.0) & (a["t"] <= t_end) & np.isfinite(a["reaction"][:, 1])
    t, r = a["t"][m], a["reaction"][m]
    if not len(t):
        return {"ticks": 0}
    normal = r[:, 1]
    use = np.where(normal > 0.0, np.abs(r[:, 0]) / np.where(normal > 0.0, normal, 1.0), math.inf)
    lift = normal <= 0.0
    slip = ~lift & (use > mu) if mu is not None else np.zeros(len(t), dtype=bool)
    first = {name: (float(t[np.argmax(flags)]) if flags.any() else None) for name, flags in
             (("lift_off_at", lift), ("slip_at", slip))}
    finite = use[np.isfinite(use)]
    return {"ticks": int(len(t)), "until_s": float(t[-1]), "min_normal_N": float(np.min(normal)),
            "max_friction_use": float(np.max(finite)) if len(finite) else None, "mu": mu,
            **first, "held": first["lift_off_at"] is None and first["slip_at"] is None}


def _roll_over_summary(out: dict[str, Any], data: TrialData, switch_phi_g: float) -> None:
    """Into ``out``: the landing and fall-back times and the first roll-over's COG angle (deg)."""
    name, s = data.phi_g_source
    if s is None or not len(s):
        return
    after = s.t >= 0.0
    out["landing_time"] = _case_change(s)
    # the first roll-over's COG angle: up to the first landing (after it, phi_G is the next case's,
    # measured from another pivot; the offline single-step reference ends there too)
    first = after & (s.t < out["landing_time"]) if out["landing_time"] is not None else after
    pg = np.where(first, s.values["phi_g"], np.nan)
    if "valid" in s.values:
        pg = np.where(s.values["valid"].astype(bool), pg, np.nan)
    mx = float(np.nanmax(pg)) if np.isfinite(pg).any() else float("nan")
    out["phi_g_source"] = name
    out["max_phi_g_deg"] = mx * DEG
    out["passed_90"] = bool(mx > switch_phi_g)
    out["t_passed_90"] = _first(s.t, np.nan_to_num(pg, nan=-1.0) > switch_phi_g)
    if "phi" in s.values:
        phi = s.values["phi"]
        end = out["landing_time"] if out["landing_time"] is not None else np.inf
        fell = after & (s.t < end) & (phi <= math.radians(0.05)) & np.isfinite(phi)
        out["fell_back_time"] = _first(s.t, fell)


def _estimate_error_summary(out: dict[str, Any], data: TrialData) -> None:
    """Into ``out``: the estimate's phi_G error against the ground truth over the rolling step (deg),
    on the samples where both are in the same contact case."""
    if data.truth is None or data.estimate is None or not len(data.estimate) or not len(data.truth):
        return
    e, g = data.estimate, data.truth
    ends_g = [v for v in (_case_change(g), out.get("fell_back_time")) if v is not None]
    end = min(ends_g) if ends_g else None  # the rolling step (see rolling_step_end)
    ok = e.values["valid"].astype(bool) & (e.t >= 0.0) & (e.t <= (end if end is not None else np.inf))
    ok &= (e.t >= g.t[0]) & (e.t <= g.t[-1])
    if ok.sum() <= 1:
        return
    same = e.values["contact_case"][ok] == np.asarray(g.values["contact_case"])[
        np.clip(np.searchsorted(g.t, e.t[ok]), 0, len(g.t) - 1)]
    err = (e.values["phi_g"][ok] - np.interp(e.t[ok], g.t, g.values["phi_g"])) * DEG
    err = err[same]
    if len(err):
        out["estimate_phi_g_error_deg"] = {"max_abs": float(np.max(np.abs(err))),
                                           "rms": float(np.sqrt(np.mean(err * err)))}


def _status_summary(out: dict[str, Any], st: Series, t_end: float) -> None:
    """Into ``out``: from the controller's status up to ``t_end``: the switch, the condition number and
    its margin, saturation, modes and faults."""
    mode = st.values["mode"]
    out["switch_time"] = _first(st.t, (mode == "shape") & (st.t >= 0.0))
    active = np.isin(mode, ACTIVE_MODES) & (st.t >= 0.0) & (st.t <= t_end)
    cond, lim = st.values["cond"], st.values["cond_limit"]
    okc = active & np.isfinite(cond)
    if okc.any():
        out["max_condition_number"] = float(np.max(cond[okc]))
        out["cond_limit"] = float(np.max(lim[okc]))
        margin = lim[okc] - cond[okc]
        k = int(np.argmin(margin))
        out["min_cond_margin"] = float(margin[k])
        out["min_cond_margin_time"] = float(st.t[okc][k])
    out["saturated_fraction"] = float(np.mean(st.values["saturated"][active])) if active.any() else 0.0
    out["modes"] = sorted(set(mode[st.t >= 0.0].tolist()))
    faults = sorted({f for f in st.values["fault"][st.t >= 0.0] if f})
    out["faults"] = faults[:10]
    out["fault_steps"] = int(np.sum((mode == "fault") & (st.t >= 0.0)))


def _torque_summary(out: dict[str, Any], data: TrialData, t_end: float) -> None:
    """Into ``out``: the peak commanded and applied motor torques (N m) during the rolling step and
    after it."""
    for key, series in (("commanded", data.command), ("applied", data.measured)):
        if series is None or not len(series):
            continue
        during = (series.t >= 0.0) & (series.t <= t_end)
        eff = series.values["effort"]
        if during.any():
            out[f"peak_torque_{key}"] = [float(np.nanmax(np.abs(eff[during, i]))) for i in range(2)]
        after = series.t > t_end
        if after.any():
            out[f"peak_torque_{key}_after_step"] = float(np.nanmax(np.abs(eff[after])))
    peaks = out.get("peak_torque_commanded") or out.get("peak_torque_applied")
    out["peak_torque"] = max(peaks) if peaks else None


def _attempt(out: dict[str, Any], key: str, make: Callable[[], Any]) -> Any:  # noqa: ANN401 - make's value
    """``make()``, or None with ``out[key] = {"error": ...}`` when it raises: the summary's extra
    comparisons report an error, they do not fail the report."""
    try:
        return make()
    except Exception as err:  # noqa: BLE001 - see the docstring
        out[key] = {"error": str(err)}
        return None


def _extra(out: dict[str, Any], key: str, make: Callable[[], dict[str, Any] | None]) -> None:
    """``out[key] = make()`` for one of the summary's extra comparisons (:func:`_attempt`: an error is
    reported as ``{"error": ...}``); None leaves no key."""
    value = _attempt(out, key, make)
    if value is not None:
        out[key] = value


def _steps_summary(data: TrialData, result: Any) -> dict[str, Any] | None:
    """The multi-step comparison's summary entry (``steps``), None without a multi-step run."""
    if result is None:
        return None
    rows = compare_steps(data, result)
    bad = [r for r in rows if r.get("max_abs_deg", math.inf) > STEPS_PHI_G_TOL_DEG and not r.get("shorter_than_margin")]
    return {"offline_end": result.end, "offline_landings": result.landings, "rows": rows, "matched": not bad,
            "why": "; ".join(f"step {r['step']} ({r['case']}): "
                             + (f"phi_G differs by up to {r['max_abs_deg']:.3f} deg"
                                if "max_abs_deg" in r else "no trial samples to compare")
                             for r in bad)}


def _replay_summary(data: TrialData, log: Any) -> dict[str, Any] | None:
    """The replay comparison's summary entry (``replay``), None when the trial has no replay."""
    return compare_replay(data, log) if log is not None else None


def loop_health(data: TrialData, t_end: float, period: float) -> dict[str, Any]:
    """The control loop over the rolling step (t = 0 to ``t_end``): the largest gap between commands
    (their header stamps), the control cycles without a command (a gap of n periods misses n - 1), and
    the input ages the controller reported (s). What breaks a wall-clock trial on a busy machine."""
    out: dict[str, Any] = {}
    c = data.command
    if c is not None and len(c):
        t = c.t[(c.t >= 0.0) & (c.t <= t_end)]
        if len(t) > 1:
            gaps = np.diff(t)
            out["command_gap_max_s"] = float(gaps.max())
            out["missed_cycles"] = int(np.sum(np.maximum(np.round(gaps / period) - 1, 0)))
    st = data.status
    if st is not None and len(st):
        m = (st.t >= 0.0) & (st.t <= t_end) & np.isfinite(st.values["input_age"])
        if m.any():
            ages = st.values["input_age"][m]
            out["input_age_median_s"] = float(np.median(ages))
            out["input_age_max_s"] = float(np.max(ages))
    return out


def summary_text(summary: dict[str, Any]) -> str:
    """A human-readable version of :func:`summarize`'s output."""
    def f(v: Any, fmt: str = "{:.3f}", unit: str = "") -> str:
        return "-" if v is None else (fmt.format(v) + unit)

    s = summary
    st = s.get("settings", {})
    lines = [f"trial {s['bag']}",
             "settings: " + ", ".join(f"{k} {v}" for k, v in st.items()),
             f"t = 0 at {s['t0_source']}",
             f"phi_G ({s.get('phi_g_source', '-')}): max {f(s.get('max_phi_g_deg'), '{:.2f}', ' deg')}, "
             f"passed 90 deg: {'yes' if s.get('passed_90') else 'no'} (at {f(s.get('t_passed_90'), unit=' s')})",
             f"switch to shape mode: {f(s.get('switch_time'), unit=' s')}; landing: "
             f"{f(s.get('landing_time'), unit=' s')}; fell back: {f(s.get('fell_back_time'), unit=' s')} "
             "(figures below: the rolling step, t = 0 to the landing or the fall-back)",
             f"peak torque: {f(s.get('peak_torque'), unit=' N m')} (commanded "
             f"{s.get('peak_torque_commanded', '-')}, applied {s.get('peak_torque_applied', '-')}; limits "
             f"controller {s['torque_limit']['controller']}, driver {s['torque_limit']['driver']}); saturated "
             f"{f(s.get('saturated_fraction'), '{:.1%}')} of active steps",
             f"condition number: max {f(s.get('max_condition_number'), '{:.1f}')} / limit "
             f"{f(s.get('cond_limit'), '{:.0f}')}, smallest margin {f(s.get('min_cond_margin'), '{:.1f}')} at "
             f"{f(s.get('min_cond_margin_time'), unit=' s')}"]
    if "estimate_phi_g_error_deg" in s:
        e = s["estimate_phi_g_error_deg"]
        lines.append(f"estimate vs ground truth phi_G: max {e['max_abs']:.3f} deg, rms {e['rms']:.3f} deg")
    if s.get("offline"):
        o = s["offline"]
        if "error" in o:
            lines.append(f"offline comparison failed: {o['error']}")
        else:
            lines.append(f"vs offline simulator ({o['source']}, {o['window_s'][0]:.2f}-{o['window_s'][1]:.2f} s): "
                         f"max |d phi_G| {o['max_abs_deg']:.2f} deg, rms {o['rms_deg']:.2f} deg; offline max "
                         f"{o['offline_max_phi_g_deg']:.2f} deg, ends {o['offline_end']}")
    if s.get("loop"):
        lp = s["loop"]
        lines.append(f"loop: largest command gap {f(lp.get('command_gap_max_s'), '{:.4f}', ' s')}, cycles without a "
                     f"command {lp.get('missed_cycles', '-')}, input age median "
                     f"{f(lp.get('input_age_median_s'), '{:.4f}', ' s')}, max {f(lp.get('input_age_max_s'), '{:.4f}', ' s')}")
    if isinstance(s.get("steps"), dict) and "rows" in s["steps"]:
        st = s["steps"]
        lines.append(f"multi-step vs offline on the true state (fivebar-sim --steps): offline {st['offline_landings']} landing(s), "
                     f"ends {st['offline_end']}; " + ("MATCHED" if st["matched"] else
                                                     f"NOT MATCHED: {st['why']} (the trial's law runs on the estimate, the offline one on the true state; "
                                                     "the replay line below is the suite's own check)"))
        for r in st["rows"]:
            lines.append(f"  step {r['step']} case {r['case']}: offline {r['offline_t_start']:.3f}-"
                         f"{r['offline_t_end']:.3f} s, ends {r['offline_end']}; max |d phi_G| "
                         + ("- (the step is shorter than the comparison's end margin)" if r.get("shorter_than_margin")
                            else f"{f(r.get('max_abs_deg'), '{:.3f}', ' deg')}"))
    if isinstance(s.get("replay"), dict) and s["replay"].get("ticks"):
        rp = s["replay"]
        lines.append(f"replay (fivebar_ros.sim.lockstep: the same plant, sensors, estimator and supervisor without ROS): "
                     f"{rp['ticks']} of {rp['ticks_replayed']} ticks (first missing: {f(rp.get('first_missing_t'), '{:.4f}', ' s')}), "
                     f"contact case differs at {rp['case_differs']}, max |d phi_G| "
                     f"{rp['max_abs_deg']:.3g} deg; " + ("EXACT" if rp["exact"] else "MATCHED" if rp["matched"] else "NOT MATCHED"))
        for r in rp["rows"]:
            lines.append(f"  segment {r['segment']} case {r['case']}: {r['t_start']:.3f}-{r['t_end']:.3f} s; max |d phi_G| "
                         f"{r['max_abs_deg']:.3g} deg")
    elif isinstance(s.get("replay"), dict) and s["replay"].get("error"):
        lines.append(f"replay: not run ({s['replay']['error']})")
    if isinstance(s.get("floor"), dict) and s["floor"].get("ticks"):
        fl = s["floor"]
        verdict = ("held" if fl["held"] else "would NOT have held: " + ", ".join(
            f"{what} at {fl[key]:.4f} s" for what, key in (("lift-off", "lift_off_at"), ("slip", "slip_at"))
            if fl.get(key) is not None))
        lines.append(f"floor under the pinned pivot (the replay's reaction, rolling step): min normal "
                     f"{fl['min_normal_N']:.1f} N, friction use max {f(fl.get('max_friction_use'))}"
                     + (f" of mu {fl['mu']:.3f}" if fl.get("mu") is not None else " (no plant mu: lift-off only)")
                     + f"; {verdict}")
    if "reproduced" in s:
        lines.append(("REPRODUCED" if s["reproduced"] else "NOT REPRODUCED") + f": {s['reproduced_reason']}")
    if s.get("faults"):
        lines.append(f"faults ({s.get('fault_steps', 0)} steps): " + "; ".join(s["faults"]))
    if s.get("cpu") and s["cpu"].get("cpu_s"):
        c = s["cpu"]
        per = c["sim_s"] if c.get("sim_s") else c["wall_s"]
        what = "per simulated s" if c.get("sim_s") else "of a core (wall clock)"
        parts = [f"{n} {v / per:.2f}" for n, v in c["cpu_s"].items() if v is not None and per]
        total = sum(v for n, v in c["cpu_s"].items() if v is not None and n != "recorder")
        lines.append(f"cpu {what}: " + ", ".join(parts) + (f"; nodes total {total / per:.2f}" if per else "")
                     + (f" ({c['wall_s']:.1f} s wall for {c['sim_s']:.2f} s simulated)" if c.get("sim_s") else ""))
    if s.get("processes"):
        lines.append("processes: " + ", ".join(f"{k} exit {v}" for k, v in s["processes"].items()))
    return "\n".join(lines) + "\n"


# -- plots ---------------------------------------------------------------------------------------
def plot_phi_g(data: TrialData, path: Path, summary: dict[str, Any]) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for label, s, style in (("ground truth", data.truth, "-"), ("estimate", data.estimate, "--")):
        if s is None or not len(s):
            continue
        pg = s.values["phi_g"] * DEG
        if "valid" in s.values:
            pg = np.where(s.values["valid"].astype(bool), pg, np.nan)
        ax.plot(s.t, pg, style, label=f"phi_G {label}")
    off = summary.get("offline")
    if off and "error" not in off and data.trial:
        log = offline_reference(data.trial)
        if log is not None:
            ax.plot(log.t, np.degrees(log.phi_g), ":", color="k", label="offline simulator")
    ax.axhline(90.0, color="k", lw=0.8, ls="--", label="90 deg")
    for key, color, label in (("switch_time", "tab:red", "switch to shape mode"),
                              ("landing_time", "tab:green", "landing"),
                              ("fell_back_time", "tab:purple", "fell back")):
        if summary.get(key) is not None:
            ax.axvline(summary[key], color=color, lw=1.0, label=f"{label} {summary[key]:.3f} s")
    ax.set_xlabel("t [s] (0: " + data.t0_source + ")")
    ax.set_ylabel("phi_G [deg]")
    st = summary.get("settings", {})
    ax.set_title(f"phi_G: kappa {st.get('kappa', '?')}, strategy {st.get('strategy', '?')}, case {st.get('case', '?')}")
    ax.set_xlim(left=-0.1)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_torques(data: TrialData, path: Path, summary: dict[str, Any]) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    names = ("left_motor_joint", "right_motor_joint")
    for i, ax in enumerate(axes[:2]):
        if data.status is not None and len(data.status):
            ax.plot(data.status.t, data.status.values["tau_cmd"][:, i], lw=0.8, label="law (before saturation)")
        if data.command is not None and len(data.command):
            ax.plot(data.command.t, data.command.values["effort"][:, i], lw=1.0, label="effort_command")
        if data.measured is not None and len(data.measured):
            ax.plot(data.measured.t, data.measured.values["effort"][:, i], lw=0.8, ls="--",
                    label="applied (joint_states effort)")
        for key, ls in (("controller", ":"), ("driver", "-.")):
            lim = summary.get("torque_limit", {}).get(key)
            if lim:
                ax.axhline(lim[i], color="k", ls=ls, lw=0.8, label=f"{key} limit")
                ax.axhline(-lim[i], color="k", ls=ls, lw=0.8)
        ax.set_ylabel(f"{names[i]} [N m]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    ax = axes[2]
    if data.status is not None and len(data.status):
        st = data.status
        active = np.isin(st.values["mode"], ACTIVE_MODES)
        ax.semilogy(st.t, np.where(active, st.values["cond"], np.nan), label="condition number (active mode)")
        ax.semilogy(st.t, st.values["cond_limit"], "k--", lw=0.8, label="cond_limit")
        ax.legend(fontsize=7)
    ax.set_ylabel("cond")
    ax.set_xlabel("t [s]")
    ax.set_xlim(left=-0.1)
    ax.grid(True, alpha=0.3)
    fig.suptitle("torques against their limits; condition number against cond_limit")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_shapes(data: TrialData, path: Path, summary: dict[str, Any], n: int = 7) -> None:
    from fivebar_ros.model.dynamics import RobotModel
    from fivebar_ros.trial.plotting import draw_shape

    name, s = data.phi_g_source
    fig, ax = plt.subplots(figsize=(6, 5))
    if s is not None and len(s) and "theta" in s.values:
        first_case = s.values["contact_case"][s.t >= 0.0][0] if (s.t >= 0.0).any() else s.values["contact_case"][0]
        ok = (s.t >= 0.0) & (s.values["contact_case"] == first_case)
        if "valid" in s.values:
            ok &= s.values["valid"].astype(bool)
        idx = np.flatnonzero(ok)
        if len(idx):
            model = RobotModel.load().case_model(str(first_case), float(data.trial.get("slope", 0.0)))
            pick = idx[np.linspace(0, len(idx) - 1, n).astype(int)]
            sw = summary.get("switch_time")
            for rank, k in enumerate(pick):
                q = np.array([*s.values["theta"][k], s.values["phi"][k]])
                shade = 0.25 + 0.75 * rank / max(1, n - 1)
                shape_mode = sw is not None and s.t[k] >= sw
                draw_shape(ax, model, q, color=(0.1, 0.2, 0.6, shade), ls="--" if shape_mode else "-",
                           label=f"t {s.t[k]:.2f} s" if rank in (0, n - 1) else None)
    ax.axhline(0.0, color="k", lw=1.0)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (floor, pivot at 0)")
    ax.set_ylabel("y [m]")
    ax.set_title(f"shape snapshots ({name}; dashed: shape mode)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(bag_path: str | Path, out_dir: str | Path, extra: dict[str, Any] | None = None,
           plots: bool = True, offline: bool = True) -> dict[str, Any]:
    """Read the bag, write phi_g.png, torques.png, shapes.png, summary.json, summary.txt into
    ``out_dir``; returns the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = TrialData.from_bag(read_bag(bag_path))
    summary = summarize(data, offline=offline)
    if extra:
        summary.update(extra)
    if plots:
        plot_phi_g(data, out / "phi_g.png", summary)
        plot_torques(data, out / "torques.png", summary)
        plot_shapes(data, out / "shapes.png", summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n", encoding="utf-8")
    (out / "summary.txt").write_text(summary_text(summary), encoding="utf-8")
    return summary
