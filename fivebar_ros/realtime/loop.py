"""The one-thread control loop: each period read, estimate, control, write, on an absolute deadline.

One :class:`ControlLoop` drives a robot through the backend interface
(:class:`fivebar_ros.sim.mock_robot.RobotBackend`: ``read``, ``write``, ``step``), the simulated robot
(:class:`fivebar_ros.sim.mock_robot.MockRobot`) or the CAN driver core
(:class:`fivebar_ros.realtime.backends.CanBackend`), calling the estimator and the controller's
supervisor directly. One period at loop time t (integer ns of the loop's clock):

1. ``backend.read(t)``: every sample of the period (the CAN backend: every frame received);
2. the estimator: the gyro sample first, then the joint sample -> one estimate (none: no new joints);
3. ``Supervisor.cycle(t, input)`` on the newest estimate (the input checks, the law, saturation),
   then the final guard: a non-finite torque is sent as 0 N m and counted (``nonfinite_torques``);
4. ``backend.write(actuated, torque, t, now)``: the command through the backend's gate (only while
   :attr:`ControlLoop.commanding`: the controller active; stopping writes one zero command);
5. ``backend.step(t)``: the period's end (watchdog frames, the simulated robot's integration).

Pacing: the k-th period's deadline is ``start + k * period`` on the clock (:class:`LoopClock`,
monotonic by default, a simulated one in the tests), never "now + period", so the rate does not
drift with the work. A period whose work ends after the next deadline is an overrun: the deadlines
missed are counted (``overruns``) and skipped (the loop re-anchors on the next deadline still ahead,
so it never runs a burst of late periods; with ``catch_up`` the backend steps through them, the
command held, so that a simulated robot keeps the stamps' time). Work staged from other threads (parameter changes, a
reset) runs at a cycle boundary, before the read (:meth:`ControlLoop.at_boundary`). With a
:class:`PhaseLock` the grid follows the sensor samples' arrival (a backend that streams on its own
clock): the deadline a little before the sample, so the law runs on it as it arrives.

Stop: :meth:`ControlLoop.stop_safe` writes a zero command and steps once, so that the actuators hold
zero torque whatever the last cycle sent.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fivebar_ros.control.supervisor import (
    ControllerInput,
    ControllerSettings,
    CycleOutput,
    Supervisor,
    settings_from_values,
    settings_values,
)
from fivebar_ros.errors import ConfigError
from fivebar_ros.estimation.estimator import Estimate, Estimator
from fivebar_ros.estimation.estimator import settings_from_values as estimator_settings
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.mock_robot import MockRobot, MockRobotSettings, RobotBackend, Samples

NANO = 1_000_000_000
#: cycles whose sample-to-command latencies are kept for the percentiles (a ring)
LATENCY_WINDOW = 5000


class LoopClock(Protocol):
    """The loop's time base: integer ns, and a wait until an absolute time of the same clock."""

    def now_ns(self) -> int:
        """The present time (ns)."""
        ...

    def sleep_until(self, deadline_ns: int) -> None:
        """Return at ``deadline_ns`` (ns) or at once if it has passed."""
        ...


class MonotonicClock:
    """``time.monotonic_ns`` and a sleep to an absolute deadline on it (the robot's clock)."""

    def now_ns(self) -> int:
        """The monotonic clock (ns)."""
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        """Sleep until ``deadline_ns`` (ns, monotonic); at once if it has passed."""
        delay = deadline_ns - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay * 1e-9)


class SimulatedClock:
    """A clock that moves only when told: :meth:`sleep_until` jumps to the deadline, :meth:`advance`
    stands for work that takes time (the tests' overruns). Starts at ``t0_ns``."""

    def __init__(self, t0_ns: int = NANO) -> None:
        self.t_ns = int(t0_ns)
        self.sleeps = 0

    def now_ns(self) -> int:
        """The simulated time (ns)."""
        return self.t_ns

    def sleep_until(self, deadline_ns: int) -> None:
        """Jump to ``deadline_ns`` if it is ahead (ns)."""
        self.sleeps += 1
        self.t_ns = max(self.t_ns, int(deadline_ns))

    def advance(self, ns: int) -> None:
        """``ns`` of work pass (ns >= 0)."""
        self.t_ns += int(ns)


@dataclass
class PhaseLock:
    """Keep the loop's deadlines ``lead_ns`` before the sensor samples' arrival (a backend whose
    samples come on their own schedule, the CAN devices streaming at their period): after each
    cycle the deadline grid moves by ``gain`` times its phase error, at most ``max_step_ns`` a cycle,
    so that the read finds the sample just arrived (with the backend's read wait covering ``lead_ns``)
    instead of up to a period old. The backend tells the arrival by ``sample_arrival_ns()`` (ns of
    the loop clock, None: no new sample)."""

    def __init__(self, lead_ns: int, gain: float = 0.2, max_step_ns: int = 100_000) -> None:
        if int(lead_ns) < 0 or not 0.0 < float(gain) <= 1.0 or int(max_step_ns) <= 0:
            raise ConfigError(f"phase lock needs lead_ns >= 0, 0 < gain <= 1, max_step_ns > 0; got "
                              f"{lead_ns!r}, {gain!r}, {max_step_ns!r}")
        self.lead_ns = int(lead_ns)
        self.gain = float(gain)
        self.max_step_ns = int(max_step_ns)
        self.error_ns = 0

    def step(self, next_deadline: int, arrival_ns: int, period_ns: int) -> int:
        """The next deadline moved towards the arrival's phase (``arrival_ns`` of the sample just
        used, ns): its error wrapped into half a period either side, then scaled and bounded."""
        target = arrival_ns + period_ns - self.lead_ns
        err = (target - next_deadline + period_ns // 2) % period_ns - period_ns // 2
        self.error_ns = int(err)
        move = int(max(-self.max_step_ns, min(self.max_step_ns, round(self.gain * err))))
        return next_deadline + move


@dataclass
class LoopStats:
    """The loop's counters and timing. ``cycles``: periods run; ``overruns``: deadlines missed (the
    period's work ended after the next deadline; each skipped deadline counts); ``no_joints``:
    periods without a new joint sample; ``nonfinite_torques``: torques replaced by 0 N m by the
    final guard; ``rejected``: commands the backend's gate rejected; ``latency_ns``: per cycle with
    a new joint sample, its stamp to the command written (ns of the loop clock); ``work_ns``: each
    cycle's work (ns); ``max_lateness_ns``: the latest wake-up after its deadline (ns)."""

    cycles: int = 0
    overruns: int = 0
    no_joints: int = 0
    nonfinite_torques: int = 0
    rejected: int = 0
    max_lateness_ns: int = 0
    latency_ns: deque[int] = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    work_ns: deque[int] = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))

    def percentiles(self, which: str = "latency_ns") -> dict[str, float]:
        """Median, p99 and max (ns) of ``latency_ns`` or ``work_ns``; NaN when empty."""
        values = np.asarray(getattr(self, which), dtype=float)
        if values.size == 0:
            return {"median": math.nan, "p99": math.nan, "max": math.nan}
        return {"median": float(np.median(values)), "p99": float(np.percentile(values, 99)), "max": float(values.max())}

    def counters(self) -> dict[str, int]:
        """The integer counters by name (diagnostics)."""
        return {"cycles": self.cycles, "overruns": self.overruns, "no_joints": self.no_joints,
                "nonfinite_torques": self.nonfinite_torques, "rejected": self.rejected,
                "max_lateness_ns": self.max_lateness_ns}


@dataclass(slots=True)
class CycleRecord:
    """What one period did, for the telemetry (the loop overwrites nothing in it once returned).
    ``now_ns``: the cycle's time; ``samples``: the backend's read; ``estimate``: the new estimate
    (None: no new joint sample); ``output``: the supervisor's decision; ``torque``: what was written
    (N m, actuated joints' order, finite); ``accepted``: the backend gate's clamped efforts or None."""

    now_ns: int
    samples: Samples
    estimate: Estimate | None
    output: CycleOutput
    torque: tuple[float, ...]
    accepted: dict[str, float] | None
    events: list[str]


def stamp_s(stamp_ns: int) -> float:
    """A stamp (ns) in s as the estimator node reads a header (sec + nanosec * 1e-9: the same float)."""
    sec, nsec = divmod(int(stamp_ns), NANO)
    return float(sec) + nsec * 1e-9


def controller_input(est: Estimate, stamp_ns: int) -> ControllerInput:
    """An estimate as the controller reads it from a RollingState (every field float64)."""
    return ControllerInput(stamp_ns=stamp_ns, valid=bool(est.valid), reason=est.reason,
                           contact_case=est.contact_case, q=np.array([*est.theta, est.phi], dtype=float),
                           qd=np.array([*est.theta_dot, est.phi_dot], dtype=float), phi_g=float(est.phi_g))


class ControlLoop:
    """Read, estimate, control, write each period on one thread (module docstring).

    Args:
        backend: the robot (:class:`RobotBackend`).
        estimator: the estimator core; fed in the loop only.
        supervisor: the controller's supervisor; cycled in the loop only.
        actuated: the actuated joints, the order of the supervisor's torques.
        encoders: the encoder joints, the order of the backend's joint samples.
        period_ns: the control period (ns, > 0).
        clock: the time base (default :class:`MonotonicClock`).
        on_cycle: called with each :class:`CycleRecord` on the loop thread (must not block: the
            telemetry's latest-value hand-off).
    """

    def __init__(self, backend: RobotBackend, estimator: Estimator, supervisor: Supervisor,
                 actuated: Sequence[str], encoders: Sequence[str], period_ns: int, *,
                 clock: LoopClock | None = None,
                 on_cycle: Callable[[CycleRecord], None] | None = None,
                 phase_lock: PhaseLock | None = None) -> None:
        if int(period_ns) <= 0:
            raise ConfigError(f"period_ns must be > 0, got {period_ns!r}")
        self.backend = backend
        self.estimator = estimator
        self.supervisor = supervisor
        self.actuated = tuple(actuated)
        self.encoders = tuple(encoders)
        self.period_ns = int(period_ns)
        self.clock: LoopClock = clock if clock is not None else MonotonicClock()
        self.on_cycle = on_cycle
        self.phase_lock = phase_lock
        #: after an overrun, step the backend through the deadlines skipped (each with the command held):
        #: a simulated robot then keeps the time of the stamps (its plant does not fall behind)
        self.catch_up = False
        self.stats = LoopStats()
        self.latest_input: ControllerInput | None = None
        self._boundary: deque[Callable[[], None]] = deque()
        self._stop = threading.Event()
        self._zero = (0.0,) * len(self.actuated)
        #: whether the law's torques are written (the controller active); while False the cycle still
        #: reads, estimates and decides, and writes nothing (the backend's watchdog holds zero)
        self.commanding = True

    def set_commanding(self, on: bool) -> None:
        """Start or stop writing the law's torques at the next cycle boundary; stopping writes one
        zero command at once there (thread-safe)."""

        def apply() -> None:
            if self.commanding and not on:
                now = self.clock.now_ns()
                self.backend.write(self.actuated, self._zero, now, now)
            self.commanding = bool(on)

        self.at_boundary(apply)

    def at_boundary(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the loop thread before the next cycle's read (thread-safe; parameter
        changes, resets: nothing changes in the middle of a cycle)."""
        self._boundary.append(fn)

    def _run_boundary(self) -> None:
        while self._boundary:
            self._boundary.popleft()()

    def _estimate(self, smp: Samples) -> Estimate | None:
        gyro, joints = smp.gyro, smp.joints
        if gyro is not None:
            g_s = stamp_s(gyro.stamp_ns)
            self.estimator.on_gyro(g_s, gyro.rate, None, now=g_s)
        if joints is None:
            self.stats.no_joints += 1
            return None
        j_s = stamp_s(joints.stamp_ns)
        est = self.estimator.on_joints(j_s, joints.names, np.asarray(joints.position),
                                       np.asarray(joints.velocity), now=j_s)
        self.latest_input = controller_input(est, joints.stamp_ns)
        return est

    def cycle(self, now_ns: int) -> CycleRecord:
        """One period at ``now_ns`` (ns of the loop clock): boundary work, read, estimate, control,
        guard, write, step."""
        self._run_boundary()
        smp = self.backend.read(now_ns)
        est = self._estimate(smp)
        out = self.supervisor.cycle(now_ns, self.latest_input)
        torque = []
        for v in out.torque:
            f = float(v)
            if not math.isfinite(f):
                self.stats.nonfinite_torques += 1
                f = 0.0
            torque.append(f)
        accepted: dict[str, float] | None = None
        if self.commanding:
            accepted = self.backend.write(self.actuated, torque, now_ns, self.clock.now_ns())
            written_ns = self.clock.now_ns()
            if accepted is None:
                self.stats.rejected += 1
            if smp.joints is not None:
                self.stats.latency_ns.append(written_ns - smp.joints.stamp_ns)
        events = self.backend.step(now_ns)
        self.stats.cycles += 1
        rec = CycleRecord(now_ns, smp, est, out, tuple(torque), accepted, events)
        if self.on_cycle is not None:
            self.on_cycle(rec)
        return rec

    def stop(self) -> None:
        """Ask :meth:`run` to return after the cycle in progress (thread-safe)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        """Whether :meth:`stop` was called."""
        return self._stop.is_set()

    def restart(self) -> None:
        """Let :meth:`run` run again after a :meth:`stop`."""
        self._stop.clear()

    def run(self, cycles: int | None = None, start_ns: int | None = None) -> int:
        """Run periods on absolute deadlines until :meth:`stop` (or ``cycles`` of them), then
        :meth:`stop_safe`. Returns the number of cycles run. ``start_ns``: the first deadline
        (default: the clock's now)."""
        clock = self.clock
        deadline = clock.now_ns() if start_ns is None else int(start_ns)
        done = 0
        try:
            while not self._stop.is_set() and (cycles is None or done < cycles):
                clock.sleep_until(deadline)
                woke = clock.now_ns()
                self.stats.max_lateness_ns = max(self.stats.max_lateness_ns, woke - deadline)
                self.cycle(deadline)
                done += 1
                end = clock.now_ns()
                self.stats.work_ns.append(end - woke)
                previous = deadline
                deadline = self._next_deadline(deadline, end)
                if self.catch_up:
                    for t in range(previous + self.period_ns, deadline, self.period_ns):
                        self.backend.step(t)
                lock, arrival = self.phase_lock, getattr(self.backend, "sample_arrival_ns", None)
                if lock is not None and arrival is not None:
                    t = arrival()
                    if t is not None:
                        deadline = max(lock.step(deadline, t, self.period_ns), end)
        finally:
            self.stop_safe(clock.now_ns())
        return done

    def _next_deadline(self, deadline: int, end_ns: int) -> int:
        """The next deadline after a period due at ``deadline`` whose work ended at ``end_ns``:
        the next one on the grid, or, past it, the first one still ahead (the ones passed counted
        as overruns)."""
        nxt = deadline + self.period_ns
        if end_ns <= nxt:
            return nxt
        missed = (end_ns - nxt) // self.period_ns + 1
        self.stats.overruns += int(missed)
        return nxt + int(missed) * self.period_ns

    def stop_safe(self, now_ns: int) -> None:
        """Zero torque on every actuator: a zero command written and one step (the actuators hold it)."""
        self.backend.write(self.actuated, self._zero, now_ns, now_ns)
        self.backend.step(now_ns)


def sim_loop(trial: Mapping[str, Any], model: RobotModel, clock: LoopClock | None = None,
             on_cycle: Callable[[CycleRecord], None] | None = None) -> tuple[ControlLoop, MockRobot]:
    """The loop on the simulated robot from a suite's settings (``mock_driver``, ``estimator``,
    ``controller`` parameter values, as :func:`fivebar_ros.trial.settings.sim_trial_settings`
    gives or a trial records). The robot is enabled and its release clock starts at the clock's
    now (``start_delay`` later it is released, half a tick after a sample). Returns the loop and the robot."""
    robot = MockRobot(model, MockRobotSettings.from_values(dict(trial["mock_driver"])))
    estimator = Estimator(model, estimator_settings(dict(trial["estimator"]), model))
    known = settings_values(ControllerSettings())
    values = {**known, **{k: v for k, v in dict(trial["controller"]).items() if k in known}}
    supervisor = Supervisor(model, settings_from_values(values, model.cases))
    clk: LoopClock = clock if clock is not None else MonotonicClock()
    loop = ControlLoop(robot, estimator, supervisor, robot.actuated, robot.encoders, robot.settings.period_ns,
                       clock=clk, on_cycle=on_cycle)
    robot.enable()
    robot.start(clk.now_ns())
    return loop, robot
