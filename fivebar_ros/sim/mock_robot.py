"""The simulated robot of the mock driver, without ROS: plant, sensors, command gate, release, lockstep.

:class:`MockRobot` is to the mock driver node (``fivebar_ros.nodes.mock_driver``) what
:class:`fivebar_ros.can.driver_core.DriverCore` is to the CAN driver node: the node turns messages
into calls and return values into messages; everything the robot does is decided here. The sim-clock
replay (:mod:`fivebar_ros.sim.lockstep`) drives the same object, so the suite and its ROS-free
replay cannot drift apart.

What it models (times are integer ns of the caller's stamp clock; wall times, where named, are s of
a monotonic clock; it reads no clock itself, so tests run it on a synthetic one):

- **the plant**: :class:`~fivebar_ros.sim.plant.RollingPlant` (``plant: pinocchio``) or the MuJoCo
  plant, built frozen at the initial pose with zero rates (the robot held by a hand, so that the
  estimator can estimate the gyro bias at rest) and *released* once: re-built from the initial state
  with its initial velocities, plant time 0 at the release;
- **the sensors**: :func:`fivebar_ros.model.sensors.measure` (encoder quantisation and wrap, gyro
  bias, seeded white noise, clip), then the latency (the published sample is the newest one measured
  at least ``sensor_latency`` ago; resolution one read period) and the dropout (each joint and each
  gyro sample dropped with ``dropout_probability``, from the same seeded generator);
- **the actuators**: the command gate and watchdog (:class:`fivebar_ros.command_gate.CommandGate`,
  the CAN driver's own); an actuator without a fresh command gets zero torque; nothing is applied
  while the robot is not enabled;
- **ground truth** (no latency, quantisation or noise; zero rates while frozen), the counters and the
  values of the node's ``plant`` diagnostic status.

The backend interface (:class:`RobotBackend`): one control period is

``read(now_ns)`` -> the sensors' :class:`Samples` at now; an estimator and a controller run on them;
``write(names, efforts, stamp_ns, now_ns)`` -> each effort command through the gate;
``step(now_ns)`` -> the actuators take what the gate allows at now and hold it for one period.

A simulated robot integrates that period inside ``step`` (so the next ``read(now_ns + period)`` sees
its result; the start freeze ends inside it, see :meth:`MockRobot.step`); a CAN backend satisfies the
same interface with the driver core's calls (``read``: the bus's replies through ``on_frame``, then
``complete_sample`` / ``gyro_sample``; ``write``: ``command_frames`` sent; ``step``: ``tick``'s
watchdog frames sent; the physical robot moves by itself). So a one-process loop that calls
read, estimator, controller, write and step each period by direct calls runs on either, and the mock
node is that loop's simulated backend behind the driver's topics.

On the wall clock (the node's ``clock: thread`` or ``timers``) the plant instead follows a monotonic
clock in whole physics steps (:meth:`MockRobot.advance_realtime`, the package's one real-time stepper
:class:`fivebar_ros.sim.realtime.RealtimeStepper`), and the release is due ``start_delay`` s of that
clock after :meth:`MockRobot.enable`.

Thread safety: the gate (commands, the watchdog) and the plant (stepping, measuring, the release)
have a lock each, so that a command from one thread never waits behind a physics step of another.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fivebar_ros.can.driver_core import GyroSample, JointSample
from fivebar_ros.command_gate import GATE_COUNTERS, CommandGate
from fivebar_ros.diagnostics import ERROR, OK, WARN
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.model.plant_description import PlantDescription
from fivebar_ros.model.sensors import measure, white_noise_sigma, white_noise_variance
from fivebar_ros.sim.plant import RollingPlant
from fivebar_ros.sim.simulator import RollingSimulator, SimConfig, plant_config
from fivebar_ros.sim.realtime import RealtimeStepper

NANO = 1_000_000_000
#: at most this many physics steps per real-time advance: a deficit is caught up over several calls,
#: so that one late tick does not delay the next publication by a burst of steps
MAX_STEPS_PER_TICK = 4
#: s, a real-time deficit larger than this is dropped: the plant slows down instead (real-time factor < 1)
MAX_LAG = 0.05
#: values of the ``plant`` setting: the pinned-pivot model, or MuJoCo with floor contact
PLANTS = ("pinocchio", "mujoco")
#: values of the ``effort_feedback`` setting
EFFORT_FEEDBACK = ("joint", "motor")
#: the gyro's frame
GYRO_LINK = "base_link"
#: the Imu covariance of the gyro (row-major 3x3): x and y not measured (1e3), z the noise variance
GYRO_COVARIANCE_XY = 1e3
#: the robot's counters, in the node's diagnostics order
COUNTERS = (*GATE_COUNTERS, "joint_states_published", "imu_published", "joint_states_dropped", "imu_dropped",
            "physics_steps", "physics_overruns", "landings", "fell_back", "unmodelled_contacts",
            "lift_from_rest", "lockstep_timeouts", "lockstep_resends")
#: plant events -> their counter (the others count under their own name)
EVENT_COUNTERS = {"landed": "landings", "unmodelled_contact": "unmodelled_contacts"}

#: ``log(level, text)``, level one of "info", "warning", "error" (the node's logger; default: silent)
Log = Callable[[str, str], None]


def _silent(level: str, text: str) -> None:
    """The default :data:`Log`: nothing."""


@dataclass(frozen=True, slots=True)
class Samples:
    """What one :meth:`RobotBackend.read` gives: the joint and gyro samples (None: none this period,
    dropped or not yet old enough under the latency) and, for a simulated robot, the ground truth
    (None: nothing published this period; a dict of :meth:`RollingPlant.ground_truth` form)."""

    joints: JointSample | None
    gyro: GyroSample | None
    truth: dict[str, Any] | None = None


class RobotBackend(Protocol):
    """One robot as a control loop drives it, period by period (times: integer ns of one clock)."""

    def read(self, now_ns: int) -> Samples:
        """The sensors' newest samples at ``now_ns``."""
        ...

    def write(self, names: Sequence[str], efforts: Sequence[float], stamp_ns: int,
              now_ns: int) -> dict[str, float] | None:
        """One effort command (joint names, N m, its stamp) received at ``now_ns``: the clamped
        efforts by joint, or None if rejected (counted by reason)."""
        ...

    def step(self, now_ns: int) -> list[str]:
        """The period's end: the actuators take what the gate allows at ``now_ns`` (zero where the
        watchdog tripped) until the next step; returns the robot's events of the period."""
        ...


@dataclass(frozen=True)
class MockRobotSettings:
    """The simulated robot's settings: the mock driver's parameters of the same names (SI, rad;
    config/parameters/mock_driver.yaml gives their meaning, defaults and ranges). ``q0``, ``qd0``:
    (theta1..theta4, phi) of ``contact_case`` and their rates (applied at the release)."""

    q0: tuple[float, ...]
    qd0: tuple[float, ...]
    contact_case: str = "A"
    slope: float = 0.0
    encoder_counts: int = 4096
    #: rad, added to each encoder reading (encoder joints' order), as the CAN driver's device table
    #: adds its calibrated offsets
    encoder_offsets: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    #: readings per rad/s, each gyro reading divided by it, as the CAN driver's table divides by its scale
    gyro_scale: float = 1.0
    #: per actuator (actuated joints' order), each command divided by it and each motor's own torque
    #: reading multiplied by it, as the CAN driver's table does with its identified ``torque_gain``
    torque_gains: tuple[float, ...] = (1.0, 1.0)
    gyro_noise_density: float = 0.0
    gyro_bias: float = 0.0
    gyro_range: float = 34.9
    sensor_latency: float = 0.0
    dropout_probability: float = 0.0
    physics_rate_hz: float = 1000.0
    publish_rate_hz: float = 500.0
    command_timeout: float = 0.02
    torque_limit: tuple[float, ...] = (6.0, 6.0)
    allow_unstamped_commands: bool = False
    seed: int = 0
    start_delay: float = 0.0
    wait_for_release: bool = False
    lockstep: bool = False
    plant: str = "pinocchio"
    #: a plant directory (:func:`load_plant_config`); "" = the nominal robot of the model
    plant_config: str = ""
    #: what a motor's measured effort is (:data:`EFFORT_FEEDBACK`): ``joint``, the torque on the joint
    #: (torque gain applied); ``motor``, the motor's own estimate (current times the nominal torque
    #: constant: the commanded torque after the command latency, before the gain), as a real motor
    #: reports it, so that a torque gain stays hidden from the readings
    effort_feedback: str = "joint"

    #: the settings that apply at once (:meth:`MockRobot.update`): the sensors' at the next read, the
    #: gate's at the next command and step
    LIVE = ("encoder_counts", "encoder_offsets", "gyro_scale", "torque_gains", "gyro_noise_density", "gyro_bias",
            "gyro_range", "sensor_latency", "dropout_probability", "command_timeout", "torque_limit",
            "allow_unstamped_commands")
    #: settings read at each release decision (also changeable by :meth:`MockRobot.update`); the
    #: others (plant, initial state, rates, seed) need a new robot
    RELEASE = ("start_delay", "wait_for_release")

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> MockRobotSettings:
        """From the mock driver's parameter values (name -> value; ``initial_theta``,
        ``initial_theta_dot``, ``initial_phi``, ``initial_phi_dot`` give q0 and qd0; names this class
        does not have are ignored, missing ones take the defaults)."""
        q0 = (*(float(v) for v in values["initial_theta"]), float(values["initial_phi"]))
        qd0 = (*(float(v) for v in values["initial_theta_dot"]), float(values["initial_phi_dot"]))
        own = {f.name for f in fields(cls)} - {"q0", "qd0"}
        kw: dict[str, Any] = {k: tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else v
              for k, v in values.items() if k in own}
        return cls(q0=q0, qd0=qd0, **kw).checked()

    def checked(self) -> MockRobotSettings:
        """Self, or :class:`ConfigError` naming the first value the robot cannot run with (the node's
        schema checks more; these are what the core itself relies on)."""
        if len(self.q0) != 5 or len(self.qd0) != 5 or not all(map(math.isfinite, (*self.q0, *self.qd0))):
            raise ConfigError(f"q0={list(self.q0)!r}, qd0={list(self.qd0)!r} must be 5 finite numbers each (rad, rad/s)")
        for name in ("physics_rate_hz", "publish_rate_hz", "command_timeout"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"{name}={v!r} must be a finite number > 0")
        if self.publish_rate_hz > self.physics_rate_hz:
            raise ConfigError(f"publish_rate_hz={self.publish_rate_hz!r} must be at most physics_rate_hz="
                              f"{self.physics_rate_hz!r}")
        if not (math.isfinite(self.sensor_latency) and self.sensor_latency >= 0.0):
            raise ConfigError(f"sensor_latency={self.sensor_latency!r} must be a finite number of seconds >= 0")
        if not (0.0 <= self.dropout_probability <= 1.0):
            raise ConfigError(f"dropout_probability={self.dropout_probability!r} must be in [0, 1]")
        if len(self.encoder_offsets) != 4 or not all(math.isfinite(v) and abs(v) <= 0.5 for v in self.encoder_offsets):
            raise ConfigError(f"encoder_offsets={list(self.encoder_offsets)!r} must be 4 finite numbers in [-0.5, 0.5] rad")
        if not (math.isfinite(self.gyro_scale) and 0.5 <= self.gyro_scale <= 2.0):
            raise ConfigError(f"gyro_scale={self.gyro_scale!r} must be a finite number in [0.5, 2.0] (readings per rad/s)")
        if len(self.torque_gains) != 2 or not all(math.isfinite(v) and 0.5 <= v <= 2.0 for v in self.torque_gains):
            raise ConfigError(f"torque_gains={list(self.torque_gains)!r} must be 2 finite numbers in [0.5, 2.0] "
                              "(joint N m per N m of the motor's reading)")
        if self.plant not in PLANTS:
            raise ConfigError(f"plant={self.plant!r} must be one of {list(PLANTS)}")
        if self.effort_feedback not in EFFORT_FEEDBACK:
            raise ConfigError(f"effort_feedback={self.effort_feedback!r} must be one of {list(EFFORT_FEEDBACK)}")
        return self

    @property
    def physics_dt(self) -> float:
        """s, one physics step."""
        return 1.0 / self.physics_rate_hz

    @property
    def period_ns(self) -> int:
        """ns, one sensor (read) period: the lockstep tick."""
        return int(round(NANO / self.publish_rate_hz))


class _FrictionPlant(RollingPlant):
    """The pinned plant with joint friction: its simulator (every contact case's) is the rolling
    simulator of the plant's joint friction (:class:`~fivebar_ros.sim.simulator.SimConfig`
    ``joint_friction``: in the rolling dynamics' RK4 stages and in the resting dynamics), the rest is
    :class:`RollingPlant`'s. (The torque gains stay the robot's: it applies them before the plant.)"""

    def __init__(self, friction: tuple[tuple[str, float, float], ...], *args: Any) -> None:
        self._friction_config = friction
        super().__init__(*args)

    def _set_case(self, name: str) -> None:
        super()._set_case(name)
        cfg = SimConfig(physics_dt=self.physics_dt, rate_hz=1.0 / self.physics_dt, joint_friction=self._friction_config)
        self._sim = RollingSimulator(self.case_model, None, cfg)


def load_plant_config(path: str, model: RobotModel) -> PlantDescription | None:
    """The plant directory ``path`` (robot.yaml and plant.yaml,
    :meth:`~fivebar_ros.model.plant_description.PlantDescription.from_dir`; either file may be absent:
    nominal, the nominal robot being ``model``'s), or None for ``""`` (the nominal robot).
    :class:`ConfigError` names the directory and the wrong value."""
    if not path:
        return None
    return PlantDescription.from_dir(Path(path).expanduser(), nominal_robot=model.robot)


class PlantErrors:
    """What a plant description changes in the simulated robot's sensors and actuators (physical joint
    names; SI, rad), from :class:`PlantDescription` (None: none). A field is None, 0 or 1 when
    nominal, and the robot then skips it, so a nominal robot computes bit for bit what it computes
    without a plant description.

    - ``encoder_offset`` (encoder joints' order, rad): reading = true angle + offset, then quantised;
    - ``gyro_scale``, ``gyro_bias`` (rad/s): reading = scale * true rate + the setting's bias + this bias;
    - ``gyro_noise_density``, ``encoder_counts``: replace the settings' when given;
    - ``sensor_latency`` (s): added to the setting's; ``command_latency`` (s): from the gate to the
      joint; ``latency_jitter`` (s): each delay lengthened by a uniform draw in [0, jitter];
    - ``torque_gain`` (actuated joints' order): joint torque = gain * commanded torque;
    - ``friction``: per loop joint (coulomb N m, viscous N m s/rad), in the plant's dynamics
      (:meth:`MockRobot._make_plant`);
    - ``mu``: the MuJoCo floor's friction coefficient (the pinned plant cannot slip).
    """

    def __init__(self, desc: PlantDescription | None, encoders: Sequence[str], actuated: Sequence[str]) -> None:
        self.description = desc
        offsets = np.array([desc.offset(j) for j in encoders]) if desc is not None else np.zeros(len(encoders))
        gains = np.array([desc.gain(j) for j in actuated]) if desc is not None else np.ones(len(actuated))
        self.encoder_offset: np.ndarray | None = offsets if np.any(offsets != 0.0) else None
        self.torque_gain: np.ndarray | None = gains if np.any(gains != 1.0) else None
        self.gyro_scale = float(desc.gyro_scale) if desc is not None else 1.0
        self.gyro_bias = float(desc.gyro_bias) if desc is not None else 0.0
        self.gyro_noise_density = desc.gyro_noise_density if desc is not None else None
        self.encoder_counts = desc.encoder_counts if desc is not None else None
        self.sensor_latency = float(desc.sensor_latency) if desc is not None else 0.0
        self.command_latency = float(desc.command_latency) if desc is not None else 0.0
        self.latency_jitter = float(desc.latency_jitter) if desc is not None else 0.0
        self.mu = desc.mu if desc is not None else None


class RealtimeStats:
    """The wall-clock figures of a robot that follows a monotonic clock: real-time factor, the read
    periods' jitter, the physics step's compute time (the node's ``plant`` diagnostics)."""

    def __init__(self, now: float) -> None:
        self.rtf_window = math.nan
        self.rtf_total = math.nan
        self.publish_missed = 0
        self._win = (now, 0.0)
        self._reads: list[float] = []
        self._steps: list[float] = []

    def restart(self, now: float) -> None:
        """Plant time 0 at wall time ``now`` (the release)."""
        self._win = (now, 0.0)

    def read_at(self, now: float) -> None:
        """A read (publication) at wall time ``now``."""
        self._reads.append(now)

    def step_took(self, seconds: float) -> None:
        """One physics step's compute time."""
        self._steps.append(seconds)

    def window(self, now: float, sim_t: float, running: bool, since_release: float | None,
               nominal_period: float, lag: float) -> dict[str, float]:
        """The figures since the previous call (then a new window): ``sim_t`` plant time now,
        ``since_release`` wall time of the release (None: not released), ``lag`` the pacer's."""
        wall0, sim0 = self._win
        if running and now - wall0 > 0:
            self.rtf_window = (sim_t - sim0) / (now - wall0)
            if since_release is not None and now > since_release:
                self.rtf_total = sim_t / (now - since_release)
        self._win = (now, sim_t)
        periods = np.abs(np.diff(self._reads) - nominal_period) if len(self._reads) > 2 else np.array([])
        mean = float(np.mean(np.diff(self._reads))) if len(periods) else math.nan
        out = {"rtf_window": self.rtf_window, "rtf_total": self.rtf_total, "sim_lag": lag if running else 0.0,
               "publish_period_mean": mean,
               "publish_jitter_p99": _percentile(periods, 99), "publish_jitter_max": float(np.max(periods)) if len(periods) else math.nan,
               "publish_missed": float(self.publish_missed),
               "physics_step_time_median": _percentile(self._steps, 50),
               "physics_step_time_p99": _percentile(self._steps, 99)}
        self._reads = self._reads[-1:]
        self._steps = []
        return out


def _percentile(values: Sequence[float] | np.ndarray, p: float) -> float:
    return float(np.percentile(values, p)) if len(values) else math.nan


class MockRobot:
    """The simulated robot (see the module docstring); implements :class:`RobotBackend`.

    Args:
        model: the controller's model (the joint names; the plant's too unless ``plant_config``
            gives the plant a rigid body of its own: :attr:`plant_model`).
        settings: :class:`MockRobotSettings`.
        log: ``log(level, text)`` for what the node logs (events, the watchdog, the release).
        perf: the clock that times a physics step's computation (diagnostics only; never decides).

    Raises :class:`ConfigError` for settings the plant cannot be built from (MuJoCo missing, a plant
    directory that does not load).
    """

    def __init__(self, model: RobotModel, settings: MockRobotSettings, *, log: Log = _silent,
                 perf: Callable[[], float] = time.perf_counter) -> None:
        self.model = model
        self.settings = settings.checked()
        self.log = log
        self._perf = perf
        self.actuated = tuple(model.robot.actuated_joints)
        self.encoders = tuple(model.robot.encoder_joints)
        self._effort_index = [self.actuated.index(j) if j in self.actuated else -1 for j in self.encoders]
        self.counters: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self._gate_lock = threading.Lock()
        self._plant_lock = threading.Lock()
        s = self.settings
        self.gate = CommandGate(self.actuated, s.command_timeout, limits=s.torque_limit,
                                allow_zero_stamp=s.allow_unstamped_commands, counters=self.counters)
        self.rng = np.random.default_rng(s.seed)
        # the plant's own description (plant_config): its rigid body for the dynamics, its errors for the
        # sensors and actuators; the controller keeps its model (another node, or the caller's)
        desc = load_plant_config(s.plant_config, model)
        self.errors = PlantErrors(desc, self.encoders, self.actuated)
        self.plant_model = model if desc is None or desc.robot == model.robot else desc.robot_model()
        # the latency jitter's own generator: the sensor noise and dropouts draw what they draw without it
        self._delay_rng = np.random.default_rng([s.seed, 1])
        self._commands: deque[tuple[int, np.ndarray]] = deque()  # (time, commanded) under command latency
        #: the command on the joints under a command latency (None: none has arrived yet), and whether a
        #: sample has been published under a sensor latency: with a jitter, a draw longer than the last
        #: one finds the newest arrived command (sample) younger than itself; it has still arrived
        self._delayed_torque: np.ndarray | None = None
        self._sample_arrived = False
        self._plant_applies_gain = s.plant == "mujoco" and desc is not None
        self.plant: RollingPlant = self._make_plant(np.zeros(5))
        self.frozen = True
        self.fault = ""
        self.active = False
        #: N m, the gate's torques now (actuated joints' order): what the actuators are told
        self.commanded = np.zeros(len(self.actuated))
        #: N m, the torques the actuators apply to the joints now (the commanded ones after the
        #: command latency and the torque gains); the measured effort and what the plant integrates
        self.applied = np.zeros(len(self.actuated))
        #: N m, the motors' own torque estimates now (the applied torques before the torque gains)
        self.motor_torque = self.applied
        self._plant_torque = self.applied  # N m, what the plant's step is given (see _actuate)
        self.watchdog_active = True
        self.ever_commanded = False
        self.release_stamp_ns = 0
        self.release_wall: float | None = None
        #: stamp time at which the release clock started (lockstep: the first answered tick)
        self.start_ns: int | None = None
        self._release_requested = False
        self._samples: deque[tuple[float, np.ndarray, np.ndarray, tuple[float, ...], float]] = deque()
        self._enable_wall = 0.0
        self.pacer = RealtimeStepper(s.physics_dt, MAX_LAG, MAX_STEPS_PER_TICK)
        self.timing = RealtimeStats(perf())

    # -- settings, enabling ---------------------------------------------------------------------
    def update(self, **live: Any) -> None:
        """Change settings of :attr:`MockRobotSettings.LIVE` and :attr:`MockRobotSettings.RELEASE`;
        :class:`ConfigError` naming one that is neither, or a bad value, and nothing changes."""
        allowed = (*MockRobotSettings.LIVE, *MockRobotSettings.RELEASE)
        other = sorted(set(live) - set(allowed))
        if other:
            raise ConfigError(f"settings {other} do not apply to a running robot (these do: {list(allowed)})")
        new = replace(self.settings, **live).checked()
        CommandGate(self.actuated, new.command_timeout, limits=new.torque_limit)  # checks the gate's values first
        with self._gate_lock:
            self.gate.set_limits(new.torque_limit)
            self.gate.set_timeout(new.command_timeout)
            self.gate.allow_zero_stamp = new.allow_unstamped_commands
            self.settings = new

    def enable(self, wall: float = 0.0) -> None:
        """The actuators follow commands from now on (``wall``: the real-time release clock starts)."""
        self.active = True
        self._enable_wall = float(wall)

    def disable(self) -> None:
        """Zero torque and every command forgotten; the plant keeps running unactuated."""
        self.active = False
        with self._gate_lock:
            self.gate.forget()
        self.commanded = np.zeros(len(self.actuated))
        self.applied = np.zeros(len(self.actuated))
        self.motor_torque = self.applied
        self._plant_torque = self.applied
        self._commands.clear()
        self._delayed_torque = None

    def start(self, now_ns: int) -> None:
        """The release clock starts at ``now_ns`` (``start_delay`` counts from here in :meth:`step`)."""
        self.start_ns = int(now_ns)

    # -- commands and the watchdog ----------------------------------------------------------------
    def write(self, names: Sequence[str], efforts: Sequence[float], stamp_ns: int,
              now_ns: int) -> dict[str, float] | None:
        """One effort command through the gate (checks, clamp, counters); None if rejected (the
        reason in ``gate.last_rejection``)."""
        with self._gate_lock:
            accepted = self.gate.offer(names, efforts, stamp_ns, now_ns, enabled=self.active)
        if accepted is not None:
            self.ever_commanded = True
        return accepted

    def commanded_torque(self, now_ns: int) -> np.ndarray:
        """The torques the actuators are told at ``now_ns`` (N m): the gate's newest accepted commands,
        zero where stale (the watchdog) and everywhere while not enabled. Logs the watchdog's turns.
        (On the joints: :attr:`applied`, after the plant's command latency and torque gains.)"""
        with self._gate_lock:
            applied = np.array(self.gate.applied(now_ns))
            stale_joints = [j for j in self.actuated if self.gate.is_stale(j, now_ns)]
        stale = bool(stale_joints)
        if stale and not self.watchdog_active and self.active:
            self.log("warning", f"watchdog: no fresh effort_command for {self.settings.command_timeout:g} s "
                                f"on {stale_joints}: zero torque")
        elif not stale and self.watchdog_active and self.ever_commanded:
            self.log("info", "watchdog: commands resumed")
        self.watchdog_active = stale
        return applied if self.active else np.zeros(len(self.actuated))

    def _actuate(self, now_ns: int, commanded: np.ndarray) -> np.ndarray:
        """The joints' torques at ``now_ns`` from the gate's ``commanded`` ones: the newest commanded
        at least the plant's command latency ago (zero before any; resolution one call), times the
        torque gains. Nominal: ``commanded`` itself. Sets what the plant is given (:attr:`_plant_torque`:
        the MuJoCo plant of a description applies the gains itself, as its motors' gear)."""
        e = self.errors
        gains = self.settings.torque_gains
        # the driver's calibrated gains: the motor is told the torque asked for divided by its gain
        torque = commanded if gains == (1.0, 1.0) else commanded / np.asarray(gains, dtype=float)
        if e.command_latency > 0.0 or e.latency_jitter > 0.0:
            # the motor's torque travels (what the driver sent it, after the calibrated division)
            queue = self._commands
            queue.append((now_ns, torque))
            due = now_ns - int(round(self._delay(e.command_latency) * NANO))
            while len(queue) > 1 and queue[1][0] <= due:
                queue.popleft()
            if queue[0][0] <= due:
                self._delayed_torque = queue[0][1]
            # the newest command that has arrived stays on (zero before the first)
            torque = self._delayed_torque if self._delayed_torque is not None else np.zeros(len(self.actuated))
        on_joints = torque if e.torque_gain is None else torque * e.torque_gain
        self.motor_torque = torque
        self._plant_torque = torque if self._plant_applies_gain else on_joints
        return on_joints

    def command_status(self, now_ns: int) -> tuple[int, str, dict[str, object]]:
        """The command path's diagnostic status (the CAN driver's, :meth:`CommandGate.status`)."""
        with self._gate_lock:
            return self.gate.status(now_ns, self.active, self.fault)

    # -- sensors ----------------------------------------------------------------------------------
    def _measure(self) -> tuple[np.ndarray, np.ndarray, float, dict[str, Any]]:
        """(encoder positions, rates, gyro reading, truth) now, with noise, bias and quantisation."""
        s, e = self.settings, self.errors
        with self._plant_lock:
            view = self.plant.sensors()
            truth = self.plant.ground_truth()
            frozen = self.frozen
        if frozen:
            truth["qd"] = np.zeros(5)
            truth["phi_g_dot"] = 0.0
            truth["com_dot"] = np.zeros(2)
        position = view.position if e.encoder_offset is None else view.position + e.encoder_offset
        rate = view.gyro_rate if e.gyro_scale == 1.0 else e.gyro_scale * view.gyro_rate
        counts = s.encoder_counts if e.encoder_counts is None else e.encoder_counts
        pos, vel, gyro = measure(position, view.velocity, rate, frozen=frozen, encoder_counts=counts,
                                 gyro_bias=s.gyro_bias + e.gyro_bias, gyro_range=s.gyro_range, rng=self.rng,
                                 gyro_sigma=white_noise_sigma(self._gyro_density(), s.publish_rate_hz))
        if any(s.encoder_offsets):  # the calibrated offsets, added to the device's reading as the driver does
            pos = pos + np.asarray(s.encoder_offsets, dtype=float)
        if s.gyro_scale != 1.0:  # the calibrated scale, as the driver divides by its table's
            gyro = gyro / s.gyro_scale
        return pos, vel, gyro, truth

    def _gyro_density(self) -> float:
        """rad/s/sqrt(Hz), the gyro's noise density: the plant's if it gives one, else the setting's."""
        d = self.errors.gyro_noise_density
        return self.settings.gyro_noise_density if d is None else float(d)

    def _delay(self, base: float) -> float:
        """s, a delay of ``base`` lengthened by the plant's latency jitter (one draw; none if zero)."""
        jitter = self.errors.latency_jitter
        return base + float(self._delay_rng.uniform(0.0, jitter)) if jitter > 0.0 else base

    def read(self, now_ns: int) -> Samples:
        """The sensors at ``now_ns``: measured now, published after ``sensor_latency``, each sample
        dropped with ``dropout_probability``; stamped ``now_ns``. Every call draws from the seeded
        generator in one order (the gyro noise, then the joint and the gyro dropout)."""
        s = self.settings
        pos, vel, gyro, truth = self._measure()
        motor = self.motor_torque if s.torque_gains == (1.0, 1.0) else self.motor_torque * np.asarray(s.torque_gains)
        applied = (motor if s.effort_feedback == "motor" else self.applied).tolist()
        effort = tuple(applied[i] if i >= 0 else 0.0 for i in self._effort_index)
        now = now_ns * 1e-9
        latency = self._delay(s.sensor_latency + self.errors.sensor_latency)
        queue = self._samples
        queue.append((now, pos, vel, effort, gyro))
        while len(queue) > 1 and now - queue[1][0] >= latency - 1e-6:
            queue.popleft()
        t_meas, pos, vel, effort, gyro = queue[0]
        if now - t_meas < latency - 1e-6 and not self._sample_arrived:
            return Samples(None, None, None)  # nothing old enough yet (start-up with latency)
        self._sample_arrived = True  # (then the newest arrived sample, whatever this read's jitter draw)
        p_drop = s.dropout_probability
        joints: JointSample | None = None
        if p_drop > 0 and self.rng.random() < p_drop:
            self.counters["joint_states_dropped"] += 1
        else:
            joints = JointSample(self.encoders, tuple(pos.tolist()), tuple(vel.tolist()), effort, now_ns)
        rate: GyroSample | None = None
        if p_drop > 0 and self.rng.random() < p_drop:
            self.counters["imu_dropped"] += 1
        else:
            xy = GYRO_COVARIANCE_XY
            var = white_noise_variance(self._gyro_density(), s.publish_rate_hz)
            rate = GyroSample(GYRO_LINK, float(gyro), abs(gyro) >= s.gyro_range, now_ns,
                              (xy, 0.0, 0.0, 0.0, xy, 0.0, 0.0, 0.0, var))
        return Samples(joints, rate, truth)

    # -- the plant --------------------------------------------------------------------------------
    def _make_plant(self, qd0: np.ndarray) -> RollingPlant:
        """The plant at the initial pose with rates ``qd0``: of the plant's own description when there
        is one (its rigid body, joint friction; MuJoCo: its torque gains and floor mu too), else of
        the model."""
        s, desc = self.settings, self.errors.description
        q0 = np.asarray(s.q0, dtype=float)
        if s.plant == "mujoco":
            try:
                from fivebar_ros.sim.mujoco_plant import MujocoPlant
            except ImportError as exc:
                raise ConfigError(f"plant='mujoco' needs the mujoco package: {exc}") from None
            if desc is not None:
                # a shape that closes the model's loop does not close a plant's of other lengths: put
                # it on the plant's loop as the pinned plant does (RollingPlant projects its start)
                start = RollingSimulator(self.plant_model.case_model(s.contact_case, s.slope), None, SimConfig())
                q0, qd0 = start.project(q0, np.asarray(qd0, dtype=float))
                return MujocoPlant.from_description(desc, s.contact_case, s.slope, q0, qd0,  # type: ignore[return-value]
                                                    s.physics_dt)
            return MujocoPlant(self.model, s.contact_case, s.slope, q0, qd0, s.physics_dt)  # type: ignore[return-value]
        if desc is not None and desc.has_friction:
            friction = plant_config(SimConfig(), desc).joint_friction
            return _FrictionPlant(friction, self.plant_model, s.contact_case, s.slope, q0, qd0, s.physics_dt)
        return RollingPlant(self.plant_model, s.contact_case, s.slope, q0, qd0, s.physics_dt)

    def request_release(self) -> None:
        """Release at the next :meth:`step` (half a period after its time), whatever ``start_delay``."""
        self._release_requested = True

    def release(self, stamp_ns: int, wall: float = 0.0) -> bool:
        """End the freeze now: the plant re-built from the initial state with its initial velocities,
        plant time 0. ``stamp_ns``: the release on the stamp clock (diagnostics' ``release_stamp``);
        ``wall``: on the real-time clock. False (nothing changes) if not frozen or faulted."""
        if not self.frozen or self.fault:
            return False
        plant = self._make_plant(np.asarray(self.settings.qd0, dtype=float))
        with self._plant_lock:
            self.plant = plant
            self.frozen = False
            self.release_wall = float(wall)
            self.pacer = RealtimeStepper(self.settings.physics_dt, MAX_LAG, MAX_STEPS_PER_TICK)
            self.pacer.start(wall)
            self.timing.restart(wall)
            self.release_stamp_ns = int(stamp_ns)
        self._roll_in_latency_window()
        self.log("info", "plant released: rolling from the initial state")
        return True

    def _roll_in_latency_window(self) -> None:
        """Under a sensor latency, the samples still in flight at the release were measured on the
        held robot (zero rates): published after the release they would tell the chain, for a latency
        after t = 0, that a robot which starts *rolling* (the initial state is a state of a roll, with
        its rates) stands still, a velocity step no physical start has. They are given the initial
        rates instead (one measurement of the released plant: the gyro with its noise and bias), their
        positions kept: the robot was in its initial state when they were measured, already rolling."""
        delayed = self.settings.sensor_latency + self.errors.sensor_latency + self.errors.latency_jitter > 0.0
        if not delayed or not self._samples or not np.any(np.asarray(self.settings.qd0, dtype=float)):
            return
        _pos, vel, gyro, _truth = self._measure()
        self._samples = deque((t, p, vel, e, gyro) for t, p, _v, e, _g in self._samples)

    def _release_due(self, now_ns: int) -> bool:
        if not (self.frozen and self.active and self.start_ns is not None and not self.fault):
            return False
        if self._release_requested:
            return True
        s = self.settings
        return not s.wait_for_release and (now_ns - self.start_ns) * 1e-9 >= s.start_delay - 1e-12

    def step(self, now_ns: int) -> list[str]:
        """One read period from ``now_ns``: the actuators take the gate's torque at ``now_ns``
        (:attr:`applied`) and the plant integrates the period with it. A release due at this step
        (``start_delay`` after :meth:`start`, or :meth:`request_release`) happens half a period after
        ``now_ns``: the velocity step then lies mid-way between two gyro samples, where the
        estimator's trapezoid rule integrates it exactly (released at a sample, phi would be off by
        rate * period / 2 for good); the plant integrates the rest of the period. Returns the plant's
        events; a failed plant step is a :attr:`fault` (the plant stops)."""
        self.actuate(now_ns)
        return self.advance(now_ns)

    def actuate(self, now_ns: int) -> np.ndarray:
        """The first half of :meth:`step`: the actuators take the gate's torque at ``now_ns`` through
        the command latency and the torque gains; returns :attr:`applied` (N m on the joints), the
        torque the period's integration is given (a replay judges the floor's reaction under it)."""
        self.commanded = self.commanded_torque(now_ns)
        self.applied = self._actuate(now_ns, self.commanded)
        return self.applied

    def advance(self, now_ns: int) -> list[str]:
        """The second half of :meth:`step`, after :meth:`actuate` at the same ``now_ns``: the release
        if due, then the plant integrates the period under :attr:`applied`; returns its events."""
        period_ns = self.settings.period_ns
        step_ns = period_ns
        if self._release_due(now_ns):
            self._release_requested = False
            step_ns = period_ns - period_ns // 2
            self.release(stamp_ns=now_ns + period_ns // 2)
        if self.fault or self.frozen:
            return []
        events = self._integrate(step_ns * 1e-9)
        self.counters["physics_steps"] += int(round(step_ns * 1e-9 * self.settings.physics_rate_hz))
        return events

    def _integrate(self, dt: float) -> list[str]:
        """The plant ``dt`` s under :attr:`applied` (under the plant lock); events counted and logged."""
        with self._plant_lock:
            plant = self.plant
            try:
                events = plant.step(self._plant_torque, dt)
            except (FivebarError, np.linalg.LinAlgError) as err:
                self.fault = f"plant step failed at t={plant.t:.4f} s: {err}"
                self.log("error", self.fault)
                return []
        for ev in events:
            key = EVENT_COUNTERS.get(ev, ev)
            if key in self.counters:
                self.counters[key] += 1
            self.log("info", f"plant event {ev} at t={plant.t:.4f} s (case {plant.case.name})")
        return events

    def advance_realtime(self, wall: float, now_ns: int) -> list[str]:
        """Follow the monotonic clock at ``wall`` s: the gate's torque at ``now_ns`` (the stamp
        clock), then the plant's whole physics steps owed to the clock (at most
        :data:`MAX_STEPS_PER_TICK`; a deficit beyond :data:`MAX_LAG` dropped and counted in
        ``physics_overruns``). Frozen: the release once ``start_delay`` of wall time has passed since
        :meth:`enable` (unless ``wait_for_release``)."""
        self.commanded = self.commanded_torque(now_ns)
        self.applied = self._actuate(now_ns, self.commanded)
        if self.fault:
            return []
        s = self.settings
        if self.frozen:
            if self.active and not s.wait_for_release and wall - self._enable_wall >= s.start_delay:
                self.release(now_ns, wall)
            return []
        overruns = self.pacer.overruns
        n = self.pacer.due(wall, self.plant.t)
        self.counters["physics_overruns"] += self.pacer.overruns - overruns
        if n <= 0:
            return []
        t0 = self._perf()
        events = self._integrate(n * s.physics_dt)
        self.timing.step_took((self._perf() - t0) / n)
        self.counters["physics_steps"] += n
        return events

    def release_refusal(self, wall: float) -> str:
        """Why a release asked for on the real-time clock at ``wall`` cannot happen now ('' if it can)."""
        if not self.active:
            return "not active"
        if not self.frozen:
            return "already released"
        if wall - self._enable_wall < self.settings.start_delay:
            return f"start_delay {self.settings.start_delay:g} s not over"
        return ""

    # -- diagnostics ------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``fault``, ``frozen`` or ``running``."""
        return "fault" if self.fault else ("frozen" if self.frozen else "running")

    def timing_stats(self, wall: float) -> dict[str, float]:
        """The real-time figures since the previous call (:class:`RealtimeStats`)."""
        running = not self.frozen
        sim_t = self.plant.t if running else 0.0
        return self.timing.window(wall, sim_t, running, self.release_wall, 1.0 / self.settings.publish_rate_hz,
                                  self.pacer.lag(wall, sim_t))

    def plant_status(self, wall: float, lockstep_ns: int | None = None,
                     lockstep_warning: str = "") -> tuple[int, str, dict[str, str]]:
        """The ``plant`` diagnostic status: (level, message, values). ``lockstep_ns``: the lockstep
        tick's time (None: not in lockstep); ``lockstep_warning``: the lockstep's newest warning."""
        stats = self.timing_stats(wall)
        lockstep = lockstep_ns is not None
        blocked = str(getattr(self.plant, "blocked", ""))  # RollingPlant.blocked
        if self.fault:
            level, message = ERROR, self.fault
        elif blocked:
            level, message = ERROR, blocked
        elif self.active and self.watchdog_active and self.ever_commanded:
            level, message = WARN, "command watchdog: zero torque"
        elif lockstep and self.start_ns is None and self.active:
            level, message = WARN, "lockstep: waiting for the first effort_command"
        elif lockstep and lockstep_warning:
            level, message = WARN, lockstep_warning
        elif not lockstep and not self.frozen and math.isfinite(stats["rtf_window"]) and stats["rtf_window"] < 0.95:
            level, message = WARN, f"plant slower than real time (RTF {stats['rtf_window']:.3f})"
        else:
            level, message = OK, self.state
        values = {"plant_state": self.state, "active": str(self.active).lower(),
                  "release_stamp": str(self.release_stamp_ns), "sim_time": f"{self.plant.t:.6f}",
                  "contact_case": self.plant.case.name, "watchdog_active": str(self.watchdog_active).lower(),
                  "lockstep": str(lockstep).lower(),
                  "lockstep_time": f"{lockstep_ns * 1e-9:.6f}" if lockstep_ns is not None else "",
                  "applied_torque": " ".join(f"{v:.6g}" for v in self.applied),
                  "plant_config": self.settings.plant_config}
        values.update({k: f"{v:.6g}" for k, v in stats.items()})
        values.update({k: str(v) for k, v in self.counters.items()})
        return level, message, values
