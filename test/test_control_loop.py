"""fivebar_ros.realtime: the one-thread control loop on simulated time (ROS-free).

The loop's pacing (absolute deadlines, overruns counted and skipped), its final guard (a NaN never
reaches the backend), the safe stop, the simulated-robot backend against the lockstep replay (the
same components in the same order must give the same torques), and the CAN backend (the driver
core on a virtual bus) against the stepped CAN emulator.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from fivebar_ros.can.bus_io import close_bus, open_bus
from fivebar_ros.can.devices import parse_device_table
from fivebar_ros.can.driver_core import DriverCore, GyroSample, JointSample
from fivebar_ros.control.supervisor import CycleOutput
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.realtime.backends import CanBackend
from fivebar_ros.realtime.loop import ControlLoop, SimulatedClock, sim_loop
from fivebar_ros.sim.emulator import RobotEmulator
from fivebar_ros.sim.lockstep import LOCKSTEP_T0_NS, replay
from fivebar_ros.sim.mock_robot import Samples
from fivebar_ros.sim.plant import PAPER_Q0, RollingPlant
from fivebar_ros.trial.settings import sim_trial_settings

PERIOD = 2_000_000
T0 = 1_000_000_000
ACT = ("left_motor_joint", "right_motor_joint")


class FakeBackend:
    """A robot that records what the loop does; ``work_ns[i]``: the read of cycle i takes that long."""

    def __init__(self, clock: SimulatedClock, joints: JointSample | None = None) -> None:
        self.clock = clock
        self.reads: list[int] = []
        self.writes: list[tuple[tuple[str, ...], tuple[float, ...], int]] = []
        self.steps: list[int] = []
        self.work_ns: dict[int, int] = {}
        self.joints = joints

    def read(self, now_ns: int) -> Samples:
        self.clock.advance(self.work_ns.get(len(self.reads), 0))
        self.reads.append(now_ns)
        joints = None if self.joints is None else JointSample(self.joints.names, self.joints.position,
                                                               self.joints.velocity, self.joints.effort, now_ns)
        return Samples(joints, GyroSample("base_link", 0.0, False, now_ns, (0.0,) * 9))

    def write(self, names: Sequence[str], efforts: Sequence[float], stamp_ns: int, now_ns: int) -> dict[str, float] | None:
        self.writes.append((tuple(names), tuple(float(e) for e in efforts), stamp_ns))
        return dict(zip(names, efforts, strict=True))

    def step(self, now_ns: int) -> list[str]:
        self.steps.append(now_ns)
        return []


class NanSupervisor:
    """A supervisor whose law answers NaN and inf: the loop's own final guard must catch them."""

    def cycle(self, now_ns: int, inp: Any) -> CycleOutput:
        return CycleOutput(mode="control", torque=np.array([math.nan, math.inf]))


def _loop(model: RobotModel, clock: SimulatedClock, backend: Any, supervisor: Any = None) -> ControlLoop:
    trial = sim_trial_settings(0.1, noise=False)
    real, _ = sim_loop(trial, model, clock=SimulatedClock(T0))
    return ControlLoop(backend, real.estimator, supervisor if supervisor is not None else real.supervisor,
                       ACT, model.robot.encoder_joints, PERIOD, clock=clock)


def test_cycles_run_on_absolute_deadlines(model: RobotModel) -> None:
    clock = SimulatedClock(T0)
    backend = FakeBackend(clock)
    backend.work_ns = dict.fromkeys(range(20), PERIOD // 3)  # work takes a third of a period each cycle
    loop = _loop(model, clock, backend)
    assert loop.run(cycles=20) == 20
    # the k-th cycle at T0 + k * period whatever the work took: no drift
    assert backend.reads == [T0 + k * PERIOD for k in range(20)]
    assert backend.steps[:20] == backend.reads
    assert loop.stats.overruns == 0 and loop.stats.cycles == 20
    assert loop.stats.percentiles("work_ns")["median"] == PERIOD // 3


@pytest.mark.parametrize("work, missed", [(PERIOD + 1, 1), (PERIOD * 3 + PERIOD // 5, 3), (PERIOD, 0)])
def test_an_overrun_counts_the_deadlines_missed_and_skips_them(model: RobotModel, work: int, missed: int) -> None:
    clock = SimulatedClock(T0)
    backend = FakeBackend(clock)
    backend.work_ns = {3: work}  # cycle 3's read takes that long
    loop = _loop(model, clock, backend)
    loop.run(cycles=6)
    assert loop.stats.overruns == missed
    late = T0 + 3 * PERIOD
    # the cycle after the slow one runs at the first deadline on the grid still ahead
    assert backend.reads == [T0, T0 + PERIOD, T0 + 2 * PERIOD, late,
                             late + (missed + 1) * PERIOD, late + (missed + 2) * PERIOD]


def test_a_nan_torque_never_reaches_the_backend(model: RobotModel) -> None:
    clock = SimulatedClock(T0)
    backend = FakeBackend(clock)
    loop = _loop(model, clock, backend, supervisor=NanSupervisor())
    loop.run(cycles=5)
    assert backend.writes and all(all(math.isfinite(e) for e in w[1]) for w in backend.writes)
    assert all(w[1] == (0.0, 0.0) for w in backend.writes)
    assert loop.stats.nonfinite_torques == 10


def test_nan_samples_give_a_fault_and_zero_torque(model: RobotModel) -> None:
    """Non-finite encoder readings: the estimate is invalid, the supervisor faults, zero torque."""
    clock = SimulatedClock(T0)
    nan = JointSample(tuple(model.robot.encoder_joints), (math.nan,) * 4, (0.0,) * 4, (math.nan,) * 4, 0)
    backend = FakeBackend(clock, joints=nan)
    loop = _loop(model, clock, backend)
    loop.run(cycles=5)
    assert all(w[1] == (0.0, 0.0) for w in backend.writes)
    assert loop.latest_input is not None and not loop.latest_input.valid


def test_stop_writes_zero_and_steps_and_boundary_work_runs_between_cycles(model: RobotModel) -> None:
    clock = SimulatedClock(T0)
    trial = sim_trial_settings(0.2, noise=False)
    loop, robot = sim_loop(trial, model, clock=clock)
    seen: list[int] = []
    loop.at_boundary(lambda: seen.append(loop.stats.cycles))
    loop.run(cycles=300)  # 0.6 s: released at start_delay and rolling under the law
    assert seen == [0]  # before the first cycle
    assert loop.stats.cycles == 300
    # the stop's command: zero, and the actuators apply it
    assert np.all(robot.commanded == 0.0)
    assert robot.counters["commands_accepted"] >= 301


def test_period_must_be_positive(model: RobotModel) -> None:
    clock = SimulatedClock(T0)
    with pytest.raises(ConfigError, match="period_ns"):
        ControlLoop(FakeBackend(clock), None, None, ACT, (), 0, clock=clock)  # type: ignore[arg-type]


def test_the_loop_on_the_simulated_robot_is_the_lockstep_replay(model: RobotModel) -> None:
    """The same components in the same order: the loop's applied torques are the replay's, tick by
    tick, with the seeded sensor noise on (bit for bit: every value is the same float)."""
    trial = sim_trial_settings(0.3, noise=True)
    ref = replay(trial, model=model)
    clock = SimulatedClock(LOCKSTEP_T0_NS)
    torques: dict[int, tuple[float, ...]] = {}
    loop, robot = sim_loop(trial, model, clock=clock)
    loop.on_cycle = lambda rec: torques.__setitem__(rec.now_ns, tuple(robot.commanded_torque(rec.now_ns)))
    end = ref.stamp_ns[-1]
    loop.run(cycles=(end - LOCKSTEP_T0_NS) // robot.settings.period_ns + 1)
    got = np.array([torques[t] for t in ref.stamp_ns])
    assert len(ref.stamp_ns) > 100 and np.abs(np.asarray(ref.torque)).max() > 0.01  # it rolled under torque
    np.testing.assert_array_equal(got, np.asarray(ref.torque))


def test_the_can_backend_drives_the_emulator(model: RobotModel, device_data: dict[str, Any],
                                            mit_models: Any) -> None:
    """The driver core on a virtual bus against the stepped emulator: samples reach the estimator,
    the law's commands reach the devices, and the stop leaves them at zero torque."""
    table = parse_device_table(device_data, mit_models)
    channel = f"fivebar-loop-{uuid.uuid4().hex}"
    at_rest = RollingPlant(model, case="A", q0=PAPER_Q0, qd0=np.zeros(5))
    emu = RobotEmulator(channel, table, plant=at_rest, hold=True)
    bus = open_bus("virtual", channel)
    try:
        clock = SimulatedClock(T0)
        emu.open(T0 / 1e9)
        core = DriverCore(table)
        backend = CanBackend(core, bus, clock.now_ns, before_read=lambda t: emu.step(t / 1e9))
        backend.start(T0)
        # the emulator's robot rests (held): start_rate 0 runs the law at rest, whose commands are the
        # plumbing checked here (with the default start_rate the controller would wait for a roll)
        trial = sim_trial_settings(0.1, noise=False, estimator={"contact_case": "A", "phi0": float(PAPER_Q0[4])},
                                   controller={"start_rate": 0.0})
        real, _ = sim_loop(trial, model, clock=SimulatedClock(T0))
        applied: list[dict[str, float]] = []
        loop = ControlLoop(backend, real.estimator, real.supervisor, ACT, model.robot.encoder_joints, PERIOD,
                           clock=clock, on_cycle=lambda rec: applied.append(emu.truth().applied))
        loop.run(cycles=700)  # the estimator's gyro bias window (500 samples), then control
        assert loop.stats.no_joints < 5  # a sample every period once the devices stream
        assert loop.latest_input is not None and loop.latest_input.valid, loop.latest_input.reason
        assert core.counters["commands_accepted"] >= 695
        assert any(abs(v) > 0.0 for a in applied for v in a.values())  # the law's torques reached the devices
        emu.step((clock.now_ns() + PERIOD) / 1e9)  # the stop's zero frames handled by the devices
        assert all(v == 0.0 for v in emu.truth().applied.values())
    finally:
        close_bus(bus)
        emu.stop()


def test_not_commanding_writes_one_zero_then_nothing(model: RobotModel) -> None:
    clock = SimulatedClock(T0)
    backend = FakeBackend(clock)
    loop = _loop(model, clock, backend, supervisor=NanSupervisor())
    loop.run(cycles=3)
    n = len(backend.writes)
    loop.set_commanding(False)
    loop.run(cycles=4, start_ns=clock.now_ns() + PERIOD)
    # one zero at the boundary, then only the stop's zero: the law's cycles write nothing
    assert backend.writes[n:] == [(ACT, (0.0, 0.0), backend.writes[n][2]), (ACT, (0.0, 0.0), backend.writes[-1][2])]
    assert len(backend.reads) == 7  # it still reads and estimates


def test_rt_setup_reports_what_it_did_and_refuses_bad_values() -> None:
    import gc
    import os

    from fivebar_ros.realtime.rt_setup import RtSettings, apply

    assert apply(RtSettings()) == (True, "real-time setup: none asked for (normal scheduling)")
    with pytest.raises(ConfigError, match="priority"):
        apply(RtSettings(priority=100))
    with pytest.raises(ConfigError, match="gc='off'"):
        apply(RtSettings(gc="off"))
    before = os.sched_getaffinity(0)
    threshold = gc.get_threshold()
    try:
        ok, line = apply(RtSettings(cpus=(min(before),), gc="freeze"))
        assert ok and f"on CPUs [{min(before)}]" in line and "gc frozen" in line
        assert os.sched_getaffinity(0) == {min(before)}
        ok, line = apply(RtSettings(cpus=(4096,)))
        assert not ok and "affinity [4096] refused" in line  # one clear line, no exception
    finally:
        os.sched_setaffinity(0, before)
        gc.unfreeze()
        gc.set_threshold(*threshold)


def test_telemetry_keeps_the_latest_never_blocks_and_decimates() -> None:
    import threading

    from fivebar_ros.realtime.telemetry import Telemetry

    got: list[int] = []
    gate = threading.Event()
    first = threading.Event()

    def publish(v: int) -> None:
        got.append(v)
        first.set()
        assert gate.wait(30.0)  # the publisher is slow until the test lets it go

    tel: Telemetry[int] = Telemetry(publish, every=1).start()
    try:
        tel.offer(1)
        assert first.wait(30.0)  # the thread is inside publish(1), the slot is free
        for v in range(2, 10):
            assert tel.offer(v)  # never waits for the slow publisher
        assert tel.dropped == 7  # 2..8 overwritten before the thread took them
        gate.set()
    finally:
        tel.stop()
    assert got == [1, 9]  # the first and the latest
    dec: Telemetry[int] = Telemetry(lambda v: None, every=5)
    kept = [dec.offer(v) for v in range(10)]
    assert kept == [False, False, False, False, True, False, False, False, False, True]


class StreamingBackend(FakeBackend):
    """Samples that arrive on their own schedule: at ``phase`` + k * period (ns)."""

    def __init__(self, clock: SimulatedClock, phase: int) -> None:
        super().__init__(clock)
        self.phase = phase

    def sample_arrival_ns(self) -> int | None:
        now = self.reads[-1]
        return now - (now - self.phase) % PERIOD  # the newest arrival at or before the read


def test_the_phase_lock_puts_the_deadline_its_lead_before_the_samples(model: RobotModel) -> None:
    from fivebar_ros.realtime.loop import PhaseLock

    clock = SimulatedClock(T0)
    phase = T0 + 1_300_000  # the samples arrive 1.3 ms into the loop's first period
    backend = StreamingBackend(clock, phase)
    loop = _loop(model, clock, backend)
    loop.phase_lock = PhaseLock(lead_ns=200_000, gain=0.2, max_step_ns=100_000)
    loop.run(cycles=200)
    offsets = [(t - (phase - 200_000)) % PERIOD for t in backend.reads[-20:]]
    # converged: within the rounding of gain * error (a move rounds to 0 ns below 2.5 ns of error)
    assert all(min(o, PERIOD - o) <= 2 for o in offsets), offsets
    assert loop.stats.overruns == 0
    with pytest.raises(ConfigError, match="phase lock"):
        PhaseLock(lead_ns=-1)


def test_catch_up_steps_the_backend_through_the_deadlines_skipped(model: RobotModel) -> None:
    clock = SimulatedClock(T0)
    backend = FakeBackend(clock)
    backend.work_ns = {2: 2 * PERIOD + 1}  # cycle 2 ends after two more deadlines
    loop = _loop(model, clock, backend)
    loop.catch_up = True
    loop.run(cycles=4)
    assert loop.stats.overruns == 2
    assert backend.reads == [T0, T0 + PERIOD, T0 + 2 * PERIOD, T0 + 5 * PERIOD]
    # every period stepped once, the skipped ones too (then the stop's step)
    assert backend.steps[:-1] == [T0 + k * PERIOD for k in range(6)]
