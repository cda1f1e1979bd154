"""Core benchmark: the control-law step and the simulator's real-time factor (issue 2).

Prints, from one run: the bare Pinocchio ``computeAllTerms`` time; the full control-law step (all
terms, both mode matrices, their condition numbers, the solve, saturation, the forward-dynamics
check) as a fraction of a 1 kHz period, median and p99; the simulator's real-time factor at a 1 kHz
and a 500 Hz control rate. Run: ``python -m fivebar_ros.bench.core_bench`` (or ``make bench``).
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig

PERIOD_1KHZ = 1e-3


def _samples(fn, n: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def main() -> None:
    """Print the figures."""
    model = RobotModel.load()
    cm = model.case_model("A")
    q, qd = PAPER_Q0.copy(), PAPER_QD0.copy()
    qp, vp = cm.to_pin(q), cm.to_pin(qd)
    for _ in range(200):  # warm up
        pin.computeAllTerms(cm.model, cm.data, qp, vp)
    bare = _samples(lambda: pin.computeAllTerms(cm.model, cm.data, qp, vp), 5000)
    ctrl = SwitchingController(cm, ControlParams(kappa=0.8))
    # states along a real trajectory, so that both modes and varied shapes are timed
    log = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=0.8)), SimConfig(duration=1.1)).run()
    states = list(zip(log.t, log.q, log.qd, strict=True))
    n = 5000
    steps = np.empty(n)
    for i in range(n):
        t, qq, vv = states[i % len(states)]
        if i % len(states) == 0:
            ctrl.reset()
        t0 = time.perf_counter()
        ctrl.step(t, qq, vv)
        steps[i] = time.perf_counter() - t0
    print("core benchmark (case A, Sec. 4.1 trajectory, kappa 0.8)")
    print(f"  pinocchio computeAllTerms       median {np.median(bare) * 1e6:7.1f} us   p99 {np.percentile(bare, 99) * 1e6:7.1f} us")
    print(f"  control-law step                median {np.median(steps) * 1e6:7.1f} us   p99 {np.percentile(steps, 99) * 1e6:7.1f} us")
    print(f"    as a fraction of a 1 kHz period: median {np.median(steps) / PERIOD_1KHZ:6.1%}   p99 "
          f"{np.percentile(steps, 99) / PERIOD_1KHZ:6.1%}   (target median <= 5%)")
    for rate in (1000.0, 500.0):
        sim = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=0.8)),
                               SimConfig(duration=1.1, rate_hz=rate, physics_dt=1e-3))
        t0 = time.perf_counter()
        run = sim.run()
        wall = time.perf_counter() - t0
        print(f"  simulator at {rate:6.0f} Hz control, RK4 1 ms: {run.t[-1]:.2f} s simulated in {wall:.2f} s, "
              f"real-time factor {run.t[-1] / wall:5.1f}x (target >= 5x at 1 kHz)")


if __name__ == "__main__":
    main()
