"""The sim-clock suite without ROS: the mock driver's robot, the estimator and the controller's
supervisor, called in the order the lockstep suite calls them, so that a trial can be checked tick by
tick against what its components compute.

In a sim-clock trial (``fivebar-trial --clock sim``) every tick is deterministic: the mock driver's
robot (:class:`fivebar_ros.sim.mock_robot.MockRobot`, the very object the node drives) is read at
simulated time t (the same quantisation, bias, seeded noise and clip), the estimator pairs the tick's
gyro and joint samples (gyro first) into one estimate, the controller's supervisor cycles on it at t,
the robot's command gate takes the command (checks, clamp, watchdog) and the robot steps one period
with the applied torque; the release comes half a tick after the sample of the release tick. The loop
is the backend interface's (:class:`fivebar_ros.sim.mock_robot.RobotBackend`: read, write, step). Every value crosses the topics as
float64 and every stamp as integer ns, so this replay of the same components gives what the suite
gives, up to floating-point noise, and any difference is the suite's (a lost or late message, a
message conversion, a node's state).

:func:`fivebar_ros.sim.multistep.roll` is the other offline reference: it runs the law on the true
state. The difference between the two is the estimator's: the estimate's phi comes from integrating
the gyro (about 2e-4 deg noise-free), and the stored multi-step plans pass their crests slowly, where
that grows by orders of magnitude over a step (docs/planner.md).

A plant of its own (the mock's ``plant_config``: the plant's rigid body, encoder offsets, gyro scale
and bias, torque gains, friction, sensor and command latencies with their jitter) and the mock's own
``sensor_latency`` are replayed: the delays are the mock's (:class:`MockRobot`'s), and a tick with no
sample old enough yet (before the release) is passed as the lockstep mock passes it. Refused
(:data:`UNMODELLED`): dropouts (the lockstep hand-off then depends on which messages arrive) and the
MuJoCo plant. Not replayed exactly: ticks advanced by the lockstep timeout
(the trial's ``lockstep_timeouts`` counter) and a parameter changed during the trial.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fivebar_ros.control.supervisor import ControllerInput, ControllerSettings, Supervisor, settings_from_values, settings_values
from fivebar_ros.errors import ConfigError
from fivebar_ros.estimation.estimator import Estimator
from fivebar_ros.estimation.estimator import settings_from_values as estimator_settings
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.mock_robot import MockRobot, MockRobotSettings

NANO = 1_000_000_000
#: ns, simulated time of the mock driver's first lockstep tick (fivebar_ros.nodes.mock_driver's; not 0:
#: a zero stamp means "unstamped" to the drivers)
LOCKSTEP_T0_NS = 1_000_000_000
#: mock driver settings the replay does not model: a trial with other values is refused
UNMODELLED = {"dropout_probability": 0.0, "plant": "pinocchio"}


@dataclass
class LockstepLog:
    """One row per tick after the release: ``t`` (s from the release), the plant's ``case`` and
    ``phi_g`` (rad, the ground truth the mock publishes at that tick, before the step), the estimate's
    ``case_est`` and ``phi_g_est`` (rad, NaN when invalid), the controller's ``mode`` and the ``command`` it
    writes (N m, actuated joints' order), the ``torque`` the joints get in the tick's period (N m: the
    gate's command through the plant's command latency, times its torque gains) and the floor's
    ``reaction`` under it at the tick (N, floor frame: x along the floor, y up;
    :meth:`RollingPlant.reaction`, NaN once the plant is blocked). ``events``: the plant's contact
    events (s after the release, name)."""

    t: list[float] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    case: list[str] = field(default_factory=list)
    phi_g: list[float] = field(default_factory=list)
    case_est: list[str] = field(default_factory=list)
    phi_g_est: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    command: list[tuple[float, float]] = field(default_factory=list)
    torque: list[tuple[float, float]] = field(default_factory=list)
    reaction: list[tuple[float, float]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """The columns as numpy arrays."""
        return {"t": np.asarray(self.t), "stamp_ns": np.asarray(self.stamp_ns, dtype=np.int64),
                "case": np.asarray(self.case), "phi_g": np.asarray(self.phi_g), "case_est": np.asarray(self.case_est),
                "phi_g_est": np.asarray(self.phi_g_est),
                "mode": np.asarray(self.mode), "command": np.asarray(self.command, dtype=float).reshape(-1, 2),
                "torque": np.asarray(self.torque, dtype=float).reshape(-1, 2),
                "reaction": np.asarray(self.reaction, dtype=float).reshape(-1, 2)}


def _controller_settings(values: Mapping[str, Any], model: RobotModel) -> ControllerSettings:
    known = settings_values(ControllerSettings())
    return settings_from_values({**known, **{k: v for k, v in values.items() if k in known}}, model.cases)


def replay(trial: Mapping[str, Any], duration: float | None = None, model: RobotModel | None = None) -> LockstepLog:
    """Replay a sim-clock mock trial from its recorded settings (the bag's trial metadata: the
    ``mock_driver``, ``estimator`` and ``controller`` parameter values, ``release_stamp_ns``) up to
    ``duration`` s after the release (default: the trial's ``duration``). Raises :class:`ConfigError`
    for a trial it cannot replay (not sim clock, not lockstep, a setting of :data:`UNMODELLED`)."""
    if trial.get("clock") != "sim" or trial.get("robot"):
        raise ConfigError(f"replay needs a sim-clock mock trial, got clock={trial.get('clock')!r} robot={trial.get('robot')!r}")
    mock = dict(trial.get("mock_driver", {}))
    if not mock.get("lockstep", True):
        raise ConfigError("replay needs the mock driver's lockstep (lockstep=False)")
    for key, value in UNMODELLED.items():
        if mock.get(key, value) != value:
            raise ConfigError(f"replay does not model mock_driver {key}={mock[key]!r} (only {value!r})")
    model = model if model is not None else RobotModel.load()
    duration = float(trial.get("duration", 1.5) if duration is None else duration)
    # the mock's own robot; the release is requested at its tick (below), so the core's start_delay rule
    # is off here and the recorded stamp decides
    robot = MockRobot(model, MockRobotSettings.from_values({**mock, "wait_for_release": True}))
    period_ns = robot.settings.period_ns
    actuated, encoders = robot.actuated, robot.encoders
    estimator = Estimator(model, estimator_settings(dict(trial["estimator"]), model))
    supervisor = Supervisor(model, _controller_settings(dict(trial["controller"]), model))
    release_ns = _release_stamp(trial, mock, period_ns)
    release_tick = release_ns - period_ns // 2
    robot.enable()
    robot.start(LOCKSTEP_T0_NS)  # the first tick is answered at once here
    log = LockstepLog()
    now_ns = LOCKSTEP_T0_NS
    end_ns = release_ns + int(round(duration * NANO))
    while now_ns <= end_ns:
        smp = robot.read(now_ns)
        if smp.joints is None or smp.gyro is None or smp.truth is None:
            # under a sensor latency, nothing old enough yet (the robot frozen before its release): the
            # suite's chain has no sample to answer, and the lockstep mock passes the tick at once
            if robot.frozen and now_ns == release_tick:
                robot.request_release()
            robot.step(now_ns)
            now_ns += period_ns
            continue
        truth = smp.truth
        sec, nsec = divmod(now_ns, NANO)
        stamp = float(sec) + nsec * 1e-9  # the estimator node's epoch: 0 on the sim clock
        estimator.on_gyro(stamp, smp.gyro.rate, None, now=stamp)
        est = estimator.on_joints(stamp, encoders, np.asarray(smp.joints.position), np.asarray(smp.joints.velocity),
                                  now=stamp)
        inp = ControllerInput(stamp_ns=now_ns, valid=bool(est.valid), reason=est.reason, contact_case=est.contact_case,
                              q=np.array([*est.theta, est.phi], dtype=float),
                              qd=np.array([*est.theta_dot, est.phi_dot], dtype=float), phi_g=float(est.phi_g))
        out = supervisor.cycle(now_ns, inp)
        cmd = [float(v) if math.isfinite(float(v)) else 0.0 for v in out.torque]  # the node's final guard
        robot.write(actuated, cmd, now_ns, now_ns)
        # what the period's integration is given: the gate's torque through the command latency and
        # the torque gains (the command just written reaches the joints only after the latency)
        applied = robot.actuate(now_ns)
        if not robot.frozen:
            log.t.append((now_ns - release_ns) * 1e-9)
            log.stamp_ns.append(now_ns)
            log.case.append(str(truth["case"]))
            log.phi_g.append(float(truth["phi_g"]))
            log.case_est.append(est.contact_case)
            log.phi_g_est.append(float(est.phi_g) if est.valid else math.nan)
            log.mode.append(out.mode)
            log.command.append((cmd[0], cmd[1]))
            log.torque.append((float(applied[0]), float(applied[1])))
            plant = robot.plant
            r = plant.reaction(applied) if not plant.blocked else (math.nan, math.nan)
            log.reaction.append((float(r[0]), float(r[1])))
        if robot.frozen and now_ns == release_tick:
            robot.request_release()  # half a tick after this tick's sample (MockRobot.step)
        for ev in robot.advance(now_ns):
            # at the tick whose step it happened in (its ``t``: the same float as the log's row)
            log.events.append(((now_ns - release_ns) * 1e-9, ev))
        now_ns += period_ns
    return log


def _release_stamp(trial: Mapping[str, Any], mock: Mapping[str, Any], period_ns: int) -> int:
    """The release, half a tick after the sample of the tick it is due at: the recorded stamp when the
    trial has one (a ~/release request lands at a tick the wall clock chose), else the mock's
    start_delay rule from the first tick. :class:`ConfigError` if it is not half a tick after a tick."""
    release_ns = trial.get("release_stamp_ns")
    if release_ns is None:
        if mock.get("wait_for_release", False):
            raise ConfigError("the trial waited for ~/release and has no release_stamp_ns")
        first = LOCKSTEP_T0_NS + int(math.ceil(float(mock["start_delay"]) * NANO / period_ns - 1e-9)) * period_ns
        release_ns = first + period_ns // 2
    release_ns = int(release_ns)
    if (release_ns - period_ns // 2 - LOCKSTEP_T0_NS) % period_ns:
        raise ConfigError(f"release_stamp_ns={release_ns} is not half a tick after a tick of {period_ns} ns")
    return release_ns
