"""Core benchmark: the control-law step, the simulator, the mock's plant and ``fivebar-sim``.

Prints, from one run, each figure beside its reference measured in the same run:

- the control-law step (all terms, both mode matrices, their condition numbers, the solve,
  saturation, the forward-dynamics check) per call, median and p99, as a fraction of a 1 kHz
  period, beside the bare Pinocchio ``computeAllTerms`` call;
- the offline simulator's real-time factor at 1 kHz and 500 Hz control (RK4 at 1 ms), median of
  repeats, with its cost per control tick beside the step's;
- the mock driver's plant (:class:`fivebar_ros.sim.plant.RollingPlant`) at 1 kHz physics with the
  sensors read at 500 Hz, as the mock runs it, as a fraction of one core, beside the bare Pinocchio
  constrained-dynamics solve (crba, nle, forwardDynamics with the loop's Jacobian) that each of its
  four RK4 stages needs;
- the ``fivebar-sim`` whole process (``--kappa 0.8 --rate 1000 --duration 1.1``) as a subprocess,
  median of repeats, beside a bare ``python -c "import numpy, pinocchio"``.

CPU figures are the thread's CPU time (``time.thread_time``), so that a busy machine inflates them
less than the wall clock; per-call figures are wall-clock ``perf_counter`` samples. Run:
``python -m fivebar_ros.bench.core_bench [--only step|sim|plant|process] [--repeats N] [--json PATH]``
(or ``make bench``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pinocchio as pin

from fivebar_ros.bench import harness
from fivebar_ros.control.law import ControlParams, SwitchingController, singular_values, solve
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.sim.plant import RollingPlant
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig

PERIOD_1KHZ = 1e-3
#: repeats of the whole-run figures (the median is printed)
REPEATS = 5
#: the fivebar-sim run timed as a whole process (the 1.1 s of the Sec. 4.1 trial at 1 kHz)
SIM_ARGS = ("--kappa", "0.8", "--rate", "1000", "--duration", "1.1")


def _us(x: float) -> str:
    return f"{x * 1e6:7.1f} us"


def bench_step(model: RobotModel) -> dict[str, Any]:
    """The step and its reference; returns their :func:`harness.stats` (s) and the mean CPU (s)."""
    cm = model.case_model("A")
    q, qd = PAPER_Q0.copy(), PAPER_QD0.copy()
    qp, vp = cm.to_pin(q), cm.to_pin(qd)
    for _ in range(200):  # warm up
        pin.computeAllTerms(cm.model, cm.data, qp, vp)
    bare = harness.samples(lambda: pin.computeAllTerms(cm.model, cm.data, qp, vp), 5000)
    ctrl = SwitchingController(cm, ControlParams(kappa=0.8))
    # states along a real trajectory, so that both modes and varied shapes are timed
    log = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=0.8)), SimConfig(duration=1.1)).run()
    states = list(zip(log.t, log.q, log.qd, strict=True))
    n = 5000
    steps = np.empty(n)
    c0 = time.thread_time()
    for i in range(n):
        t, qq, vv = states[i % len(states)]
        if i % len(states) == 0:
            ctrl.reset()
        t0 = time.perf_counter()
        ctrl.step(t, qq, vv)
        steps[i] = time.perf_counter() - t0
    cpu = (time.thread_time() - c0) / n
    step, ref = harness.stats(steps), harness.stats(bare)
    med, p99, bmed = step["median"], step["p99"], ref["median"]
    print("control-law step (case A, Sec. 4.1 trajectory, kappa 0.8, terms included)")
    print(f"  reference: pinocchio computeAllTerms  median {_us(bmed)}   p99 {_us(ref['p99'])}")
    print(f"  control-law step                      median {_us(med)}   p99 {_us(p99)}   "
          f"({med / bmed:.0f}x the bare call; CPU mean {_us(cpu)})")
    print(f"    as a fraction of a 1 kHz period: median {med / PERIOD_1KHZ:6.1%}   p99 {p99 / PERIOD_1KHZ:6.1%}"
          "   (target <= 5% / <= 15%)")
    return {"step_s": step, "reference_computeAllTerms_s": ref, "step_cpu_mean_s": cpu,
            "step_median_of_1khz_period": med / PERIOD_1KHZ, "step_p99_of_1khz_period": p99 / PERIOD_1KHZ}


def bench_simulator(model: RobotModel, step_median: float) -> dict[str, Any]:
    """The offline simulator's real-time factor (median of REPEATS runs) at 1 kHz and 500 Hz control."""
    cm = model.case_model("A")
    floor = _tick_floor(cm)
    print(f"offline simulator (RollingSimulator, kappa 0.8, 1.1 s, RK4 1 ms), median of {REPEATS} runs")
    print(f"  reference: the native calls of one 1 kHz tick (computeAllTerms + centerOfMass, the 2x8x8 SVD and "
          f"the 8x8 solve of the law, 4 x (crba + nle + forwardDynamics), impulseDynamics) {_us(floor)} "
          f"= a real-time factor ceiling of {PERIOD_1KHZ / floor:.0f}x")
    out: dict[str, Any] = {"tick_native_calls_s": floor, "rates": []}
    for rate in (1000.0, 500.0):
        sim = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=0.8)),
                               SimConfig(duration=1.1, rate_hz=rate, physics_dt=1e-3))
        walls, cpus = [], []
        for _ in range(REPEATS):
            t0, c0 = time.perf_counter(), time.thread_time()
            run = sim.run()
            walls.append(time.perf_counter() - t0)
            cpus.append(time.thread_time() - c0)
        wall, cpu = harness.stats(walls)["median"], harness.stats(cpus)["median"]
        ticks = len(run.t)
        out["rates"].append({"rate_hz": rate, "simulated_s": float(run.t[-1]), "wall_s": wall, "cpu_s": cpu,
                             "real_time_factor": run.t[-1] / wall, "real_time_factor_cpu": run.t[-1] / cpu,
                             "per_tick_s": wall / ticks})
        print(f"  {rate:6.0f} Hz control: {run.t[-1]:.2f} s simulated in {wall:.3f} s (CPU {cpu:.3f} s), "
              f"real-time factor {run.t[-1] / wall:5.1f}x (CPU {run.t[-1] / cpu:5.1f}x)"
              + ("   (target >= 10x at 1 kHz)" if rate == 1000.0 else ""))
        print(f"    per control tick {_us(wall / ticks)} (of which the control step, median above: {_us(step_median)})"
              + (f"; {wall / ticks / floor:.1f}x the native calls" if rate == 1000.0 else ""))
    return out


def _tick_floor(cm: CaseModel) -> float:
    """Median wall time (s) of the native calls one 1 kHz tick of the simulator makes, back to back
    with prepared arguments: what is left when every Python cost of the tick is gone."""
    model, data = cm.model, cm.model.createData()
    qp, vp = cm.to_pin(PAPER_Q0), cm.to_pin(PAPER_QD0)
    J, gamma, tau, zero = np.ones((2, 5)), np.zeros(2), np.zeros(5), np.zeros(5)
    J[:, 0] = 0.0
    both, rhs = np.random.default_rng(0).standard_normal((2, 8, 8)), np.ones(8)

    def tick() -> None:
        pin.computeAllTerms(model, data, qp, vp)
        pin.centerOfMass(model, data, qp, vp, zero)
        singular_values(both)  # the law's LAPACK calls (numpy's gufuncs)
        solve(both[0], rhs)
        for _ in range(4):
            pin.crba(model, data, qp)
            pin.nonLinearEffects(model, data, qp, vp)
            pin.forwardDynamics(model, data, tau, J, gamma, 0.0)
        pin.impulseDynamics(model, data, qp, vp, J, 0.0, 0.0)

    for _ in range(100):
        tick()
    return harness.stats(harness.samples(tick, 2000))["median"]


def bench_plant(model: RobotModel) -> dict[str, Any]:
    """The mock driver's plant: 1 kHz physics, sensors + ground truth at 500 Hz, kappa 0.8 torques.

    The torques come from the control law on the plant's own state at 500 Hz (not timed): the
    rolling step, the landing (contact location and impact map) and what follows in the next case.
    """
    cm = model.case_model("A")
    # reference: one constrained-dynamics solve in Pinocchio (each RK4 stage needs one)
    data = cm.model.createData()
    qp, vp = cm.to_pin(PAPER_Q0), cm.to_pin(PAPER_QD0)
    J, gamma, tau = np.ones((2, 5)), np.zeros(2), np.zeros(5)

    def solve_once() -> None:
        pin.crba(cm.model, data, qp)
        pin.nonLinearEffects(cm.model, data, qp, vp)
        pin.forwardDynamics(cm.model, data, tau, J, gamma, 0.0)

    bare = harness.stats(harness.samples(solve_once, 5000, warmup=200))["median"]
    fractions, medians = [], []
    for _ in range(REPEATS):
        plant = RollingPlant(model, "A")
        ctrl = SwitchingController(plant.case_model, ControlParams(kappa=0.8))
        torque = np.zeros(2)
        n = 1500
        ticks = np.empty(n)
        busy = 0.0
        for i in range(n):
            if i % 2 == 0:
                if plant.case.name == "A" and not plant.resting:
                    torque = ctrl.step(plant.t, plant.q, plant.qd).torque
                else:
                    torque = np.zeros(2)
            c0 = time.thread_time()
            plant.step(torque, 1e-3)
            if i % 2 == 0:  # the mock publishes joint_states, imu and ground_truth at 500 Hz
                plant.sensors()
                plant.ground_truth()
            dt = time.thread_time() - c0
            ticks[i] = dt
            busy += dt
        fractions.append(busy / (n * 1e-3))
        medians.append(harness.stats(ticks)["median"])
    print(f"simulated robot (RollingPlant: 1 kHz physics + sensors and ground truth at 500 Hz, 1.5 s through "
          f"the landing), median of {REPEATS} runs")
    print(f"  reference: one Pinocchio constrained-dynamics solve (crba + nle + forwardDynamics) {_us(bare)}")
    core, tick = harness.stats(fractions), harness.stats(medians)["median"]
    print(f"  plant: {core['median']:.3f} of a core (runs {core['min']:.3f}-{core['max']:.3f}); "
          f"per 1 ms tick median CPU {_us(tick)} = "
          f"{tick / PERIOD_1KHZ:.1%} of the period   (target <= 0.3 of a core)")
    return {"reference_constrained_solve_s": bare, "plant_cores": core, "tick_cpu_median_s": tick}


def _launcher() -> list[str]:
    """How to start fivebar-sim: the launcher on PATH (the installed script), else ``python -m``."""
    exe = shutil.which("fivebar-sim")
    return [exe] if exe else [sys.executable, "-m", "fivebar_ros.cli.sim"]


def _process_seconds(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=os.environ.copy())
    return time.perf_counter() - t0, out.stdout.strip()


def bench_process() -> dict[str, Any]:
    """``fivebar-sim`` as a whole process (median of REPEATS), beside a bare numpy + pinocchio import."""
    cmd = [*_launcher(), *SIM_ARGS]
    bare_cmd = [sys.executable, "-c", "import numpy, pinocchio"]
    sims, bares, line = [], [], ""
    for _ in range(REPEATS):
        wall, line = _process_seconds(cmd)
        sims.append(wall)
        bares.append(_process_seconds(bare_cmd)[0])
    print(f"fivebar-sim whole process ({' '.join(SIM_ARGS)}), median of {REPEATS}")
    sim, bare = harness.stats(sims), harness.stats(bares)
    print(f"  reference: python -c 'import numpy, pinocchio'  {bare['median']:.3f} s")
    print(f"  fivebar-sim                                     {sim['median']:.3f} s "
          f"(runs {sim['min']:.3f}-{sim['max']:.3f})   (target <= 0.4 s)")
    print(f"    it printed: {line}")
    return {"args": list(SIM_ARGS), "fivebar_sim_s": sim, "reference_import_s": bare}


def bench_tracking(model: RobotModel) -> dict[str, Any]:
    """The law plus the feedback along the plan: each step of the stored full turn with its stored
    gains (config/plans.yaml), over the states of its own nominal run, per call against a 500 Hz
    period (the controller's default rate; the plans run at 1 kHz, where the budget is half)."""
    from fivebar_ros.control.plans import Limits, load_step_plans
    from fivebar_ros.sim.multistep import roll

    limits = Limits()
    seq = load_step_plans(None, "A", limits, tracking=True)
    if not seq or any(sp.params.tracking_gains is None for sp in seq):
        print("law + feedback: config/plans.yaml has no stored feedback for sequence A (skipped)")
        return {}
    start = seq[0].start
    res = roll(model, start.case, np.array(start.q), np.array(start.qd), len(seq),
               SimConfig(rate_hz=limits.rate_hz, duration=10.0, mu=limits.mu),
               params_for_step=lambda k, *_a: seq[k - 1].params, start_resting=start.resting)
    rows = []
    variants = {"law alone           ": lambda p: p.with_(tracking_gains=None),
                "law + feedback      ": lambda p: p,
                "feedback + guard 0.4": lambda p: p.with_(friction_limit=GUARD_FRICTION),
                "+ landing guard     ": lambda p: p.with_(friction_limit=GUARD_FRICTION,
                                                          landing_horizon=LANDING_HORIZON)}
    for seg, sp in zip(res.segments, seq, strict=False):
        next_model = model.case_model(seg.model.case.next_case)  # the landing guard's
        for with_fb, variant in variants.items():
            law = SwitchingController(seg.model, variant(sp.params), next_model)
            samples = []
            for _ in range(max(1, 2000 // len(seg.log.t))):
                law.reset()
                for t, qq, vv in zip(seg.log.t, seg.log.q, seg.log.qd, strict=True):
                    t0 = time.perf_counter()
                    law.step(t - seg.log.t[0], qq, vv)
                    samples.append(time.perf_counter() - t0)
            rows.append((seg.step, seg.case, with_fb, float(np.median(samples)), float(np.percentile(samples, 99))))
    print("law + feedback along the plan (stored full turn, each step's own nominal states, terms included), "
          f"and with the floor guard at friction_limit {GUARD_FRICTION:g}, then with the landing guard at "
          f"landing_horizon {LANDING_HORIZON:g} s as well (it works on the ticks within that of a landing)")
    for step, case, with_fb, med, p99 in rows:
        print(f"  step {step} ({case}) {with_fb}  median {_us(med)}   "
              f"p99 {_us(p99)}   median {med / (2 * PERIOD_1KHZ):5.1%} of a 500 Hz period (target <= 10%)")
    return {"steps": [{"step": step, "case": case, "variant": with_fb.strip(), "median_s": med, "p99_s": p99}
                      for step, case, with_fb, med, p99 in rows]}


#: the floor guard's friction limit the tracking bench runs with (the uncertainty set's 0.4)
GUARD_FRICTION = 0.4
#: s, the landing guard's horizon the tracking bench runs with (the uncertainty set's robots' best)
LANDING_HORIZON = 0.03


PARTS = ("step", "sim", "plant", "process", "tracking")
NAME = "core_bench"


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's flags."""
    p = harness.parser(NAME, __doc__)
    p.add_argument("--only", action="append", choices=PARTS, default=None,
                   help="run only this part (repeatable; default: all of " + ", ".join(PARTS) + ")")
    p.add_argument("--repeats", type=harness.positive(int), default=REPEATS,
                   help="repeats of the whole-run figures, the median printed (default %(default)s)")
    return p


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Print the figures; return them."""
    global REPEATS
    REPEATS = args.repeats
    parts = set(args.only or PARTS)
    model = RobotModel.load()
    out: dict[str, Any] = {}
    if "step" in parts or "sim" in parts:
        out["step"] = bench_step(model)
    if "sim" in parts:
        out["sim"] = bench_simulator(model, out["step"]["step_s"]["median"])
    if "plant" in parts:
        out["plant"] = bench_plant(model)
    if "process" in parts:
        out["process"] = bench_process()
    if "tracking" in parts:
        out["tracking"] = bench_tracking(model)
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the figures (and with ``--json PATH`` write them)."""
    return harness.run(NAME, build_parser(), measure, argv)


if __name__ == "__main__":
    raise SystemExit(main())
