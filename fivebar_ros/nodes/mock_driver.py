"""Mock driver: the simulated robot (:class:`fivebar_ros.sim.plant.RollingPlant`) behind the driver's ROS
interface (docs/architecture.md, issue 6).

Topics (relative names, like the real driver):

- publishes ``joint_states`` (sensor_msgs/JointState: left_base_joint, left_motor_joint,
  right_base_joint, right_motor_joint; position wrapped to (-pi, pi] after encoder quantisation,
  velocity, measured effort = the torque the actuators apply, 0 on the passive joints),
  ``imu/data_raw`` (sensor_msgs/Imu, frame base_link: ``angular_velocity.z`` = gyro rate + bias +
  white noise, clipped at ``gyro_range``; orientation and linear acceleration absent: covariance[0]
  = -1), ``/diagnostics`` and ``~/ground_truth`` (fivebar_ros/RollingState from
  ``RollingPlant.ground_truth()``, model labels of the current contact case, stamped like the
  sensor messages of the same tick, but with no latency, quantisation or noise);
- subscribes ``effort_command`` (sensor_msgs/JointState: names among left_motor_joint,
  right_motor_joint, ``effort`` in N m);
- service ``~/release`` (std_srvs/Trigger): ends the start freeze (below).

QoS: publishers RELIABLE / VOLATILE / KEEP_LAST 10 (compatible with reliable and best-effort
subscribers); the command subscription BEST_EFFORT / KEEP_LAST 1 (accepts either publisher kind;
only the newest command matters), RELIABLE / KEEP_LAST 10 in lockstep (every command counts). The
subscription is this node's (``ros2 node info /mock_driver`` lists it), served by the node's
executor; the clock thread reads the command gate under a lock.

Timing. A physics tick at ``physics_rate_hz`` steps the plant by the *wall* time elapsed (whole
physics steps, at most ``MAX_STEPS_PER_TICK`` per tick, so a deficit is caught up over the next
ticks; a deficit above ``MAX_LAG`` is dropped: the plant slows down instead of jumping, and the
real-time factor in /diagnostics shows it). A publish tick at ``publish_rate_hz`` samples the
sensors. With ``clock`` = thread (default) both ticks run in a dedicated thread on absolute
deadlines; with ``clock`` = timers they are two rclpy timers on the node's executor, which costs
more CPU (an executor wake-up is ~0.15 ms of Python here; fivebar_ros/bench/mock_bench.py measures
both). ``realtime_priority`` > 0 gives the clock thread SCHED_FIFO (if permitted; fivebar-trial
instead starts the whole suite under ``chrt -f``). Stamps are the node clock at publication (the real driver
stamps the receive time); with ``sensor_latency`` > 0 the published sample is the newest one
measured at least that long ago, i.e. older than its stamp by the latency (resolution: one publish
period). ``dropout_probability`` drops each joint_states and each imu message independently.
Gyro noise: white, per-sample standard deviation ``gyro_noise_density * sqrt(publish_rate_hz)``, so
that its integral has the angle random walk ``gyro_noise_density * sqrt(t)``.

Start freeze. The estimator integrates phi from a known start and estimates the gyro bias at rest,
while the paper's initial state (Sec. 4.1: phi 20 deg, phi_dot 68 deg/s) is not at rest. So after
activation the plant stays *frozen* at the initial pose with zero rates (the robot held by a hand:
encoders still, the gyro reading only bias and noise, ground truth with zero rates) until it is
released: ``start_delay`` s after activation, or, with ``wait_for_release``, when ``~/release`` is
called (and not before ``start_delay``). At release the initial velocities are applied at once
(``initial_phi_dot``, ``initial_theta_dot``; projected onto the constraint like the offline
simulator does) and the plant's time starts at 0, i.e. from then on the run matches ``fivebar-sim``
started from the same state. The estimator must then be given ``phi0 = initial_phi`` (fivebar-trial
does so). Diagnostics report ``plant_state`` (frozen|running|fault) and ``release_stamp``.

CPU (issue 10): the sensor and ground-truth messages go out as bytes patched into templates and
``effort_command`` is a serialized subscription read by fivebar_ros/nodes/cdr.py (``FIVEBAR_CDR=0``:
rclpy's message conversion); the publishers carry no QoS-event handlers (fivebar_ros/nodes/qos.py).
What remains is mostly Fast DDS' synchronous write (shared-memory transport, per reader) and the plant.

Commands and watchdog: :class:`fivebar_ros.command_gate.CommandGate`, the CAN driver's own
implementation and counter names. A command is rejected whole (and counted by reason) while
inactive, when malformed (name/effort lengths, a joint twice), naming an unknown joint, holding
NaN/inf, or stamped zero (unless ``allow_unstamped_commands``) or more than ``command_timeout`` away
from now; accepted efforts are clamped to ``torque_limit`` (per actuator, left_motor_joint,
right_motor_joint order; counted in ``clamped``). An actuator whose newest accepted command is older
than ``command_timeout`` gets zero torque until commands resume (``watchdog_trips``). Times are the
stamp clock: the node clock (``use_sim_time`` honoured), or simulated time in lockstep.

Lifecycle. configure: validates the parameters, builds the (frozen) plant, creates publishers,
subscription, service and diagnostics; activate: starts the clock (thread or timers) and the
freeze; deactivate: zero torque (commands forgotten), publishing stops, the physics keeps running
with zero torque (the robot does not stop because its driver did); cleanup: everything destroyed.

Parameters: config/parameters/mock_driver.yaml is their one source (types, defaults, ranges,
descriptions; docs/parameters.md lists them); each is declared with a descriptor from it and every
set is checked against it (fivebar_ros/nodes/params.py) and by :meth:`MockConfig.validate`; a
rejected set changes nothing. Structural ones (``initial_*``, ``contact_case``, ``slope``,
``physics_rate_hz``, ``publish_rate_hz``, ``seed``, ``clock``, ``realtime_priority``,
``diagnostics_period``, ``lockstep``, ``plant``) take effect at the next configure; ``start_delay``
and ``wait_for_release`` at the next activate; the sensor and command ones (:data:`LIVE_FIELDS`) at
the next timer tick; ``autostart`` (read-only) once, at start.
"""

from __future__ import annotations

import gc
import math
import os
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from fivebar_ros.command_gate import GATE_COUNTERS, CommandGate
from fivebar_ros.diagnostics import SIMULATED_HARDWARE_ID, TopicStatus, informational, merge_checks, status_name
from fivebar_ros.can.driver_core import GyroSample, JointSample
from fivebar_ros.nodes.driver_interface import (
    COMMAND_QOS,
    LOCKSTEP_COMMAND_QOS,
    SENSOR_QOS,
    diagnostic_status,
    SensorMessages,
)
from fivebar_ros.nodes import cdr
from fivebar_ros.nodes import qos as roles
from fivebar_ros.nodes.run import run_node
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.sensors import measure, white_noise_sigma, white_noise_variance
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros import parameters
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.nodes.params import add_on_set_check, declare
from fivebar_ros.msg import RollingState
from fivebar_ros.sim.realtime import RealtimeStepper
from fivebar_ros.sim.lockstep import LOCKSTEP_T0_NS
from fivebar_ros.sim.plant import RollingPlant

#: at most this many physics steps per physics tick: a deficit is caught up over several ticks, so
#: that one late tick does not delay the next publication by a burst of steps
MAX_STEPS_PER_TICK = 4
#: a deficit larger than this (s) is dropped: the plant slows down instead (real-time factor < 1)
MAX_LAG = 0.05
#: s, sys.setswitchinterval with the clock thread (CPython's default is 0.005)
GIL_SWITCH_INTERVAL = 2e-4
#: values of the ``clock`` parameter
CLOCKS = ("thread", "timers")
#: values of the ``plant`` parameter: the pinned-pivot model, or MuJoCo with floor contact
PLANTS = ("pinocchio", "mujoco")
NANO = 1_000_000_000
#: s, a lockstep wait polls the stop flag at least this often
LOCKSTEP_POLL = 0.05

#: /clock: reliable keep-last 10 (matches rclpy's best-effort time-source subscription and recorders)
CLOCK_QOS = roles.CLOCK_PUBLISHER  # (fivebar_ros/nodes/qos.py)


#: the node's parameters, one source for their types, defaults, ranges, descriptions and checks:
#: config/parameters/mock_driver.yaml (docs/parameters.md; fivebar_ros.parameters)
SCHEMA = parameters.load("mock_driver")
_DEFAULT = SCHEMA.defaults()


@dataclass(frozen=True)
class MockConfig:
    """The mock driver's parameters (SI, rad; config/parameters/mock_driver.yaml: defaults, ranges,
    meaning). Defaults: Sec. 4.1's initial state and a MEMS gyro (BMI088-class noise density, a
    0.005 rad/s bias for the estimator to estimate at rest)."""

    initial_theta: tuple[float, ...] = tuple(_DEFAULT["initial_theta"])
    initial_theta_dot: tuple[float, ...] = tuple(_DEFAULT["initial_theta_dot"])
    initial_phi: float = _DEFAULT["initial_phi"]
    initial_phi_dot: float = _DEFAULT["initial_phi_dot"]
    contact_case: str = _DEFAULT["contact_case"]
    slope: float = _DEFAULT["slope"]
    encoder_counts: int = _DEFAULT["encoder_counts"]
    gyro_noise_density: float = _DEFAULT["gyro_noise_density"]
    gyro_bias: float = _DEFAULT["gyro_bias"]
    gyro_range: float = _DEFAULT["gyro_range"]
    sensor_latency: float = _DEFAULT["sensor_latency"]
    dropout_probability: float = _DEFAULT["dropout_probability"]
    physics_rate_hz: float = _DEFAULT["physics_rate_hz"]
    publish_rate_hz: float = _DEFAULT["publish_rate_hz"]
    command_timeout: float = _DEFAULT["command_timeout"]
    torque_limit: tuple[float, ...] = tuple(_DEFAULT["torque_limit"])
    seed: int = _DEFAULT["seed"]
    autostart: bool = _DEFAULT["autostart"]
    start_delay: float = _DEFAULT["start_delay"]
    wait_for_release: bool = _DEFAULT["wait_for_release"]
    diagnostics_period: float = _DEFAULT["diagnostics_period"]
    clock: str = _DEFAULT["clock"]
    realtime_priority: int = _DEFAULT["realtime_priority"]
    lockstep: bool = _DEFAULT["lockstep"]
    lockstep_timeout: float = _DEFAULT["lockstep_timeout"]
    allow_unstamped_commands: bool = _DEFAULT["allow_unstamped_commands"]
    plant: str = _DEFAULT["plant"]
    executor: str = _DEFAULT["executor"]  # read by run_node (fivebar_ros/nodes/run.py)

    @classmethod
    def from_values(cls, values: dict[str, object]) -> MockConfig:
        """Checked parameter values (name -> value, arrays as lists) -> a config (arrays as tuples)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})  # type: ignore[arg-type]

    def values(self) -> dict[str, object]:
        """name -> value (arrays as lists), the parameters' form."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    def validate(self, model: RobotModel) -> MockConfig:
        """Return self or raise :class:`ConfigError` naming the first bad value: the schema's checks
        (types, finite, ranges, contact case, cross-field rules), then that ``initial_theta`` closes
        the loop of ``contact_case``."""
        SCHEMA.check(self.values(), {"cases": model.cases})
        lengths = model.case(self.contact_case).lengths
        res = float(np.hypot(*kin.closure_residual(np.asarray(self.initial_theta, dtype=float), lengths)))
        if res > 1e-4:
            raise ConfigError(f"initial_theta={np.degrees(self.initial_theta).round(3).tolist()} deg does not "
                              f"close the loop of case {self.contact_case} (residual {res:.3g} m > 1e-4 m)")
        return self

    @property
    def q0(self) -> np.ndarray:
        return np.array([*self.initial_theta, self.initial_phi], dtype=float)

    @property
    def qd0(self) -> np.ndarray:
        return np.array([*self.initial_theta_dot, self.initial_phi_dot], dtype=float)


#: parameters applied at the next tick (the others at the next configure, or activate)
LIVE_FIELDS = ("encoder_counts", "gyro_noise_density", "gyro_bias", "gyro_range", "sensor_latency", "lockstep_timeout",
               "dropout_probability", "command_timeout", "torque_limit", "allow_unstamped_commands")


def _percentile(values: list[float] | np.ndarray, p: float) -> float:
    return float(np.percentile(values, p)) if len(values) else float("nan")


class MockDriverNode(LifecycleNode):
    """The simulated robot behind the driver's interface (see the module docstring)."""

    def __init__(self, node_name: str = "mock_driver", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)  # type: ignore[arg-type]
        self.model = RobotModel.load()
        self.actuated = tuple(self.model.robot.actuated_joints)
        self.encoders = tuple(self.model.robot.encoder_joints)
        self._effort_index = [self.actuated.index(j) if j in self.actuated else -1 for j in self.encoders]
        context = {"cases": self.model.cases}
        try:  # descriptors from the schema; the values checked by it
            self.cfg = MockConfig.from_values(declare(self, SCHEMA, context)).validate(self.model)
        except ConfigError as err:
            raise ConfigError(f"mock_driver: invalid parameter: {err}") from None
        add_on_set_check(self, SCHEMA, self._apply_parameters, context)
        self._lock = threading.Lock()  # plant swaps (release) vs. the clock's ticks
        self._cmd_lock = threading.Lock()  # the command gate: the executor's command callback vs the clock thread
        self._answered = threading.Condition(self._cmd_lock)  # lockstep: the tick's command has arrived
        self.pub_clock: Publisher | None = None
        self.sub_cmd: Subscription | None = None
        self.gate: CommandGate  # made by _reset_state (below)
        self._pending: MockConfig | None = None  # a parameter set for the next configure / activate
        # one message per sensor topic, refilled each tick by the clock thread (publish serialises at once)
        self._sensor_msgs = SensorMessages()
        self._truth = RollingState()
        # serialized I/O (fivebar_ros/nodes/cdr.py): the sensor and ground-truth messages as bytes
        # patched into templates rclpy serialized (a few us against 13-19 us per message), the
        # commands read from their bytes (8 us against 22 us); FIVEBAR_CDR=0: rclpy's messages
        self._cdr = cdr.ENABLED
        self._tpl: dict[Any, cdr.Template] = {}
        self._reset_state()

    # -- parameters ---------------------------------------------------------------------------
    def _apply_parameters(self, values: dict[str, object], changes: dict[str, object]) -> None:
        """An accepted set (the schema passed; the loop-closure check may still refuse it): the live
        parameters apply at the next tick, the rest at the next configure / activate."""
        cfg = MockConfig.from_values(values).validate(self.model)
        live = {name: getattr(cfg, name) for name in LIVE_FIELDS}
        self.cfg = replace(self.cfg, **live)
        with self._cmd_lock:  # the gate's settings apply from the next command (limits) and tick (timeout)
            self.gate.set_limits(cfg.torque_limit)
            self.gate.set_timeout(cfg.command_timeout)
            self.gate.allow_zero_stamp = cfg.allow_unstamped_commands
        self._pending = cfg  # the rest at the next configure / activate

    # -- state --------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self._pending = None
        self.plant: RollingPlant | None = None
        self.plant_cfg = self.cfg
        self.frozen = True
        self.fault = ""
        self.active = False
        self._started = False
        self._timers: list = []
        self._clock_thread: threading.Thread | None = None
        self._clock_stop = threading.Event()
        self.publish_missed = 0
        self._pubs: list = []
        self._watchdog_active = True
        self._ever_commanded = False
        self.applied = np.zeros(2)
        self.counters = {k: 0 for k in (*GATE_COUNTERS, "joint_states_published",
                                        "imu_published", "joint_states_dropped", "imu_dropped",
                                        "physics_steps", "physics_overruns", "landings", "fell_back", "unmodelled_contacts",
                                        "lift_from_rest", "lockstep_timeouts", "lockstep_resends")}
        # lockstep (simulated time): the tick's time, when the chain first answered, the newest
        # command's stamp, a pending ~/release, the tick's sensor messages (re-sent until answered)
        self._sim_ns = LOCKSTEP_T0_NS
        self._connected_ns: int | None = None
        self._answered_ns = -1
        self._release_requested = False
        self._tick_msgs: tuple[JointState | bytes | None, Imu | bytes | None] = (None, None)
        self._lockstep_warn = ""
        # the command gate and watchdog: the same implementation as the CAN driver's (one vocabulary)
        self.gate = CommandGate(self.actuated, self.cfg.command_timeout, limits=self.cfg.torque_limit,
                                allow_zero_stamp=self.cfg.allow_unstamped_commands, counters=self.counters)
        # effort_command's rate and stamp age (diagnostic_updater style): at least one per command_timeout
        self._cmd_topic = TopicStatus.within(self.cfg.command_timeout, prefix="effort_command ")
        self._samples: deque = deque()
        self._release_wall: float | None = None
        self._release_stamp_ns = 0
        self._activate_wall = 0.0
        # the plant follows the wall clock (perf_counter) in whole physics steps (fivebar_ros/sim/realtime.py)
        self._pacer = RealtimeStepper(1.0 / self.cfg.physics_rate_hz, MAX_LAG, MAX_STEPS_PER_TICK)
        self._win = {"wall": time.perf_counter(), "sim": 0.0}
        self._pub_times: list[float] = []
        self._step_times: list[float] = []
        self.rtf_window = float("nan")
        self.rtf_total = float("nan")

    # -- lifecycle ----------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._pending is not None:
            self.cfg = self._pending
        self._reset_state()
        cfg = self.plant_cfg = self.cfg
        try:
            self.plant = self._make_plant(np.zeros(5))
        except FivebarError as err:
            self.get_logger().error(f"configure failed: {err}")
            return TransitionCallbackReturn.FAILURE
        self.rng = np.random.default_rng(cfg.seed)
        quiet = roles.publisher_events  # the publishers' QoS-event handlers (fivebar_ros/nodes/qos.py)
        self.pub_joints = self.create_lifecycle_publisher(JointState, "joint_states", SENSOR_QOS, event_callbacks=quiet())
        self.pub_imu = self.create_lifecycle_publisher(Imu, "imu/data_raw", SENSOR_QOS, event_callbacks=quiet())
        self.pub_truth = self.create_lifecycle_publisher(RollingState, "~/ground_truth", SENSOR_QOS,
                                                         event_callbacks=quiet())
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", roles.DIAGNOSTICS, event_callbacks=quiet())
        self.pub_clock = self.create_publisher(Clock, "/clock", CLOCK_QOS, event_callbacks=quiet()) if cfg.lockstep else None
        # on this node (ros2 node info lists it); in lockstep every command counts: reliable
        self.sub_cmd = self.create_subscription(JointState, "effort_command",
                                                self._on_command_bytes if self._cdr else self._on_command,
                                                LOCKSTEP_COMMAND_QOS if cfg.lockstep else COMMAND_QOS, raw=self._cdr)
        self.srv_release = self.create_service(Trigger, "~/release", self._on_release)
        self._timers.append(self.create_timer(cfg.diagnostics_period, lambda: self._publish_diagnostics(periodic=True)))
        gc.collect()
        gc.freeze()  # the model and plant are long-lived: keep them out of later GC passes (shorter pauses)
        self.get_logger().info(
            f"configured: case {cfg.contact_case}, slope {cfg.slope:.4g} rad, theta0 "
            f"{np.degrees(cfg.initial_theta).round(2).tolist()} deg, phi0 {math.degrees(cfg.initial_phi):.2f} deg, "
            f"phi_dot0 {math.degrees(cfg.initial_phi_dot):.2f} deg/s, physics {cfg.physics_rate_hz:g} Hz, "
            f"publish {cfg.publish_rate_hz:g} Hz")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._pending is not None:  # start_delay / wait_for_release are read here
            self.plant_cfg = replace(self.plant_cfg, start_delay=self._pending.start_delay,
                                     wait_for_release=self._pending.wait_for_release)
        self.active = True
        self._activate_wall = time.perf_counter()
        if not self._started:  # the physics keeps running after a deactivate: started once
            if self.plant_cfg.clock == "timers":
                self._timers.append(self.create_timer(1.0 / self.plant_cfg.physics_rate_hz, self._physics_tick))
                self._timers.append(self.create_timer(1.0 / self.plant_cfg.publish_rate_hz, self._publish_tick))
            else:
                self._clock_stop.clear()
                # a thread waiting for the GIL gets it after this long (default 5 ms): the command
                # callbacks on the executor thread must not wait behind a catching-up clock
                sys.setswitchinterval(GIL_SWITCH_INTERVAL)
                loop = self._lockstep_loop if self.plant_cfg.lockstep else self._clock_loop
                self._clock_thread = threading.Thread(target=loop, name="mock_driver_clock", daemon=True)
                self._clock_thread.start()
            self._started = True
        how = "until ~/release" if self.plant_cfg.wait_for_release else f"for {self.plant_cfg.start_delay:g} s"
        if self.plant_cfg.lockstep:
            how += " of simulated time after the first answered tick (lockstep)"
        if self.frozen:
            self.get_logger().info(f"activated: plant frozen at its initial pose {how}")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._zero_commands()
        self.get_logger().info("deactivated: zero torque; the plant keeps running unactuated")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_entities()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._zero_commands()
        self._destroy_entities()
        return TransitionCallbackReturn.SUCCESS

    def _stop_clock(self) -> None:
        self._clock_stop.set()
        th, self._clock_thread = self._clock_thread, None
        if th is not None and th is not threading.current_thread():
            th.join(timeout=2.0)

    def destroy_node(self) -> None:
        self._stop_clock()
        super().destroy_node()

    def _clock_loop(self) -> None:
        """The physics and publish ticks on absolute deadlines (``clock`` = thread).

        Sleeps to the next deadline (time.sleep: clock_nanosleep); a publish deadline missed by
        more than a period is skipped (counted in ``publish_missed``), the physics catches up by
        wall time in :meth:`_physics_tick`.
        """
        c = self.plant_cfg
        if c.realtime_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(c.realtime_priority))
            except (OSError, AttributeError) as err:
                self.get_logger().warning(f"realtime_priority {c.realtime_priority}: {err}; normal scheduling")
        dt_p, dt_o = 1.0 / c.physics_rate_hz, 1.0 / c.publish_rate_hz
        next_p = next_o = time.perf_counter()
        while not self._clock_stop.is_set():
            try:
                now = time.perf_counter()
                if now >= next_p:
                    self._physics_tick()
                    next_p += dt_p
                    if next_p < now:
                        next_p += dt_p * math.ceil((now - next_p) / dt_p)
                if now >= next_o:
                    self._publish_tick()
                    next_o += dt_o
                    if next_o < now:
                        skipped = math.ceil((now - next_o) / dt_o)
                        self.publish_missed += skipped
                        next_o += dt_o * skipped
                # always give up the GIL (the executor thread takes the commands); never busy-run
                time.sleep(max(0.0, min(next_p, next_o) - time.perf_counter()))
            except Exception as err:  # noqa: BLE001 - the context goes away on shutdown
                self._loop_failed("clock loop", err)
                return

    def _loop_failed(self, where: str, err: Exception) -> None:
        """A clock thread's loop ended on ``err``: a fault, unless the node is shutting down."""
        if not rclpy.ok() or self._clock_stop.is_set():
            return
        self.fault = f"{where}: {type(err).__name__}: {err}"
        self.get_logger().error(self.fault)

    # -- lockstep (simulated time) ------------------------------------------------------------
    def _lockstep_loop(self) -> None:
        """Ticks of simulated time, one publish period each, in lockstep with the command chain.

        A tick at simulated time t: publish ``/clock`` = t and the sensors stamped t, then wait for
        the ``effort_command`` stamped t (the controller's answer to this sample through the
        estimator); a due release happens half a tick later (see :meth:`_lockstep_tick`). Until the first tick is answered the tick's sample is
        re-sent (the same messages: re-measuring would draw new noise) every ``lockstep_timeout``
        and time does not advance; afterwards a tick unanswered for ``lockstep_timeout`` of wall time
        advances with what the watchdog allows (counted, WARN). Then the plant steps one period with
        the applied torques, and t advances. Everything the plant sees is a function of simulated
        time only: a slow or stalled machine slows the trial down and does not change its result.
        """
        c = self.plant_cfg
        period_ns = int(round(NANO / c.publish_rate_hz))
        while not self._clock_stop.is_set():
            try:
                self._lockstep_tick(period_ns)
            except Exception as err:  # noqa: BLE001 - the context goes away on shutdown
                self._loop_failed("lockstep loop", err)
                return

    def _lockstep_tick(self, period_ns: int) -> None:
        c = self.plant_cfg
        now_ns = self._sim_ns
        self._publish_clock(now_ns)
        self._tick_msgs = (None, None)
        self._publish_tick()
        answered = self._await_command(now_ns)
        while not answered and self._connected_ns is None and not self._clock_stop.is_set():
            # nobody has answered yet (the chain is still coming up): the same sample again
            js, imu = self._tick_msgs
            self._publish_clock(now_ns)
            if js is not None and self.active:
                self.pub_joints.publish(js)
            if imu is not None and self.active:
                self.pub_imu.publish(imu)
            self.counters["lockstep_resends"] += 1
            answered = self._await_command(now_ns)
        if self._clock_stop.is_set():
            return
        if self._connected_ns is None:
            self._connected_ns = now_ns
            self.get_logger().info(f"lockstep: first command at t={now_ns * 1e-9:.3f} s (simulated); running")
        elif not answered:
            self.counters["lockstep_timeouts"] += 1
            self._lockstep_warn = (f"lockstep: no effort_command for the sample at t={now_ns * 1e-9:.3f} s within "
                                   f"{self.cfg.lockstep_timeout:g} s of wall time: advanced with the watchdog's torque")
            self.get_logger().warning(self._lockstep_warn, throttle_duration_sec=1.0)
        self.applied = self.applied_torque(now_ns)
        step_ns = period_ns
        if (self.frozen and self.active and self._connected_ns is not None and self.plant is not None
                and not self.fault):
            due = not c.wait_for_release and (now_ns - self._connected_ns) * 1e-9 >= c.start_delay - 1e-12
            if due or self._release_requested:
                # half a tick after the sample: the velocity step of the release then lies mid-way
                # between two gyro samples, where the estimator's trapezoid rule integrates it exactly
                # (released at a sample, phi would be off by rate * period / 2 for good)
                self._release_requested = False
                step_ns = period_ns - period_ns // 2
                self.release(stamp_ns=now_ns + period_ns // 2)
        if self.plant is not None and not self.fault and not self.frozen:
            with self._lock:
                try:
                    events = self.plant.step(self.applied, step_ns * 1e-9)
                except (FivebarError, np.linalg.LinAlgError) as err:
                    self.fault = f"plant step failed at t={self.plant.t:.4f} s: {err}"
                    self.get_logger().error(self.fault)
                    events = []
            self.counters["physics_steps"] += int(round(step_ns * 1e-9 * c.physics_rate_hz))
            self._count_events(events)
        self._sim_ns = now_ns + period_ns

    def _await_command(self, stamp_ns: int) -> bool:
        """Wait until a command stamped ``stamp_ns`` has arrived (True; the executor's command callback
        notifies) or ``lockstep_timeout`` of wall time has passed (False)."""
        deadline = time.monotonic() + self.cfg.lockstep_timeout
        with self._answered:
            while self._answered_ns != stamp_ns:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._clock_stop.is_set():
                    return False
                self._answered.wait(min(remaining, LOCKSTEP_POLL))
        return True

    def _publish_clock(self, now_ns: int) -> None:
        if self.pub_clock is not None:
            sec, nsec = divmod(now_ns, NANO)
            self.pub_clock.publish(Clock(clock=Time(sec=sec, nanosec=nsec)))

    def _now(self) -> float:
        """The stamp clock in s (the sensor-latency queue's time base)."""
        return self._now_ns() * 1e-9

    def _now_ns(self) -> int:
        """The stamp time (ns): simulated in lockstep, else the node clock."""
        return self._sim_ns if self.plant_cfg.lockstep else self.get_clock().now().nanoseconds

    def _stamp(self) -> Time:
        sec, nsec = divmod(self._now_ns(), NANO)
        return Time(sec=sec, nanosec=nsec)

    def _count_events(self, events: list[str]) -> None:
        assert self.plant is not None
        for ev in events:
            key = {"landed": "landings", "unmodelled_contact": "unmodelled_contacts"}.get(ev, ev)
            if key in self.counters:
                self.counters[key] += 1
            self.get_logger().info(f"plant event {ev} at t={self.plant.t:.4f} s (case {self.plant.case.name})")

    def _destroy_entities(self) -> None:
        self._stop_clock()
        if self.pub_clock is not None:
            self.destroy_publisher(self.pub_clock)
            self.pub_clock = None
        for t in self._timers:
            self.destroy_timer(t)
        self._timers = []
        for name in ("pub_joints", "pub_imu", "pub_truth"):
            pub = getattr(self, name, None)
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
                setattr(self, name, None)
        for name, destroy in (("pub_diag", self.destroy_publisher), ("sub_cmd", self.destroy_subscription),
                              ("srv_release", self.destroy_service)):
            ent = getattr(self, name, None)
            if ent is not None:
                destroy(ent)
                setattr(self, name, None)
        self.plant = None

    # -- plant --------------------------------------------------------------------------------
    def _make_plant(self, qd0: np.ndarray) -> RollingPlant:
        c = self.plant_cfg
        if c.plant == "mujoco":
            try:
                from fivebar_ros.sim.mujoco_plant import MujocoPlant
            except ImportError as exc:
                raise ConfigError(f"plant='mujoco' needs the mujoco package: {exc}") from None
            return MujocoPlant(self.model, c.contact_case, c.slope, c.q0, qd0,  # type: ignore[return-value]
                               1.0 / c.physics_rate_hz)
        return RollingPlant(self.model, c.contact_case, c.slope, c.q0, qd0, 1.0 / c.physics_rate_hz)

    def release(self, stamp_ns: int | None = None) -> bool:
        """End the freeze: the plant starts from the initial state with its initial velocities.

        ``stamp_ns``: the release time on the stamp clock (default: now)."""
        if not self.frozen or self.plant is None or self.fault:
            return False
        plant = self._make_plant(self.plant_cfg.qd0)
        with self._lock:
            self.plant = plant
            self.frozen = False
            now = time.perf_counter()
            self._release_wall = now
            self._pacer = RealtimeStepper(1.0 / self.plant_cfg.physics_rate_hz, MAX_LAG, MAX_STEPS_PER_TICK)
            self._pacer.start(now)
            self._win = {"wall": now, "sim": 0.0}
            self._release_stamp_ns = self._now_ns() if stamp_ns is None else stamp_ns
        self.get_logger().info("plant released: rolling from the initial state")
        self._publish_diagnostics()  # release_stamp on /diagnostics at once
        return True

    def _on_release(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self.active:
            response.success, response.message = False, "not active"
        elif not self.frozen:
            response.success, response.message = False, "already released"
        elif self.plant_cfg.lockstep:
            # released by the clock thread at the next tick boundary (simulated time)
            self._release_requested = True
            response.success, response.message = True, "release at the next lockstep tick"
        elif time.perf_counter() - self._activate_wall < self.plant_cfg.start_delay:
            response.success, response.message = False, f"start_delay {self.plant_cfg.start_delay:g} s not over"
        else:
            response.success = self.release()
            response.message = "released" if response.success else f"cannot release: {self.fault or 'no plant'}"
        return response

    def _zero_commands(self) -> None:
        with self._cmd_lock:
            self.gate.forget()
        self.applied = np.zeros(2)

    def applied_torque(self, now_ns: int) -> np.ndarray:
        """The torques the actuators apply at ``now_ns`` (the stamp clock): the gate's newest accepted
        commands (clamped at acceptance), zero where stale (watchdog)."""
        with self._cmd_lock:
            applied = np.array(self.gate.applied(now_ns))
            stale_joints = [j for j in self.actuated if self.gate.is_stale(j, now_ns)]
        stale = bool(stale_joints)
        if stale and not self._watchdog_active and self.active:
            self.get_logger().warning(f"watchdog: no fresh effort_command for {self.cfg.command_timeout:g} s "
                                      f"on {stale_joints}: zero torque")
        elif not stale and self._watchdog_active and self._ever_commanded:
            self.get_logger().info("watchdog: commands resumed")
        self._watchdog_active = stale
        return applied if self.active else np.zeros(2)

    def _physics_tick(self) -> None:
        now = time.perf_counter()
        self.applied = self.applied_torque(self._now_ns())
        if self.plant is None or self.fault:
            return
        c = self.plant_cfg
        if self.frozen:
            if (self.active and not c.wait_for_release and now - self._activate_wall >= c.start_delay):
                self.release()
            return
        dt = 1.0 / c.physics_rate_hz
        with self._lock:
            plant = self.plant
            overruns = self._pacer.overruns
            n = self._pacer.due(now, plant.t)  # a deficit above MAX_LAG is dropped: the plant slows down
            self.counters["physics_overruns"] += self._pacer.overruns - overruns
            if n <= 0:
                return
            t0 = time.perf_counter()
            try:
                events = plant.step(self.applied, n * dt)
            except (FivebarError, np.linalg.LinAlgError) as err:
                self.fault = f"plant step failed at t={plant.t:.4f} s: {err}"
                self.get_logger().error(self.fault)
                return
            self._step_times.append((time.perf_counter() - t0) / n)
        self.counters["physics_steps"] += n
        self._count_events(events)

    # -- commands -----------------------------------------------------------------------------
    def _on_command_bytes(self, data: bytes) -> None:
        """effort_command, serialized: read from the bytes (rclpy's conversion if they are not CDR_LE)."""
        try:
            r = cdr.read_joint_state(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            r = None
        if r is None:
            self._on_command(deserialize_message(data, JointState))
            return
        sec, nsec, names, _pos, _vel, effort = r
        self._command(sec * NANO + nsec, names, effort)

    def _on_command(self, msg: JointState) -> None:
        """effort_command: through the command gate (checks, clamp, counters: the CAN driver's)."""
        self._command(msg.header.stamp.sec * NANO + msg.header.stamp.nanosec, msg.name, msg.effort)

    def _command(self, stamp_ns: int, names: Any, effort: Any) -> None:
        with self._answered:
            now_ns = self._now_ns()
            self._cmd_topic.tick(stamp_ns, now_ns)
            accepted = self.gate.offer(names, effort, stamp_ns, now_ns, enabled=self.active)
            if self.active:
                self._answered_ns = stamp_ns  # lockstep: this tick has its answer (accepted or not)
                self._answered.notify_all()
        if accepted is None:
            if self.active:
                self.get_logger().warning(f"effort_command rejected: {self.gate.last_rejection}",
                                          throttle_duration_sec=1.0)
            return
        self._ever_commanded = True

    # -- sensors ------------------------------------------------------------------------------
    def _measure(self) -> tuple[np.ndarray, np.ndarray, float, dict]:
        """(encoder positions, rates, gyro reading, truth) now, with noise, bias and quantisation."""
        assert self.plant is not None
        s = self.plant.sensors()
        truth = self.plant.ground_truth()
        if self.frozen:
            truth["qd"] = np.zeros(5)
            truth["phi_g_dot"] = 0.0
            truth["com_dot"] = np.zeros(2)
        c = self.cfg
        pos, vel, gyro = measure(s.position, s.velocity, s.gyro_rate, frozen=self.frozen, encoder_counts=c.encoder_counts,
                                 gyro_bias=c.gyro_bias, gyro_range=c.gyro_range, rng=self.rng,
                                 gyro_sigma=white_noise_sigma(c.gyro_noise_density, self.plant_cfg.publish_rate_hz))
        return pos, vel, gyro, truth

    def _publish_tick(self) -> None:
        if self.plant is None or not self.active:
            return
        wall = time.perf_counter()
        self._pub_times.append(wall)
        now = self._now()  # the time base of the latency queue: simulated in lockstep
        with self._lock:
            stamp_ns = self._now_ns()
            pos, vel, gyro, truth = self._measure()
        stamp = Time(sec=stamp_ns // NANO, nanosec=stamp_ns % NANO)
        effort = np.array([self.applied[i] if i >= 0 else 0.0 for i in self._effort_index])
        self._samples.append((now, pos, vel, effort, gyro))
        while len(self._samples) > 1 and now - self._samples[1][0] >= self.cfg.sensor_latency - 1e-6:
            self._samples.popleft()
        _, pos, vel, effort, gyro = self._samples[0]
        if now - self._samples[0][0] < self.cfg.sensor_latency - 1e-6:
            return  # nothing old enough yet (start-up with latency)
        p_drop = self.cfg.dropout_probability
        if p_drop > 0 and self.rng.random() < p_drop:
            self.counters["joint_states_dropped"] += 1
        else:
            js: JointState | bytes
            if self._cdr:
                js = self._joint_template(len(pos), len(vel), len(effort)).pack(
                    stamp.sec, stamp.nanosec, (*pos.tolist(), *vel.tolist(), *effort.tolist()))
            else:
                js = self._sensor_msgs.joint_state(JointSample(self.encoders, tuple(pos.tolist()), tuple(vel.tolist()),
                                                               tuple(effort.tolist()), stamp_ns))
            self.pub_joints.publish(js)
            self._tick_msgs = (js, self._tick_msgs[1])
            self.counters["joint_states_published"] += 1
        if p_drop > 0 and self.rng.random() < p_drop:
            self.counters["imu_dropped"] += 1
        else:
            var = white_noise_variance(self.cfg.gyro_noise_density, self.plant_cfg.publish_rate_hz)
            imu: Imu | bytes
            if self._cdr:
                imu = self._imu_template().pack(stamp.sec, stamp.nanosec, (float(gyro), var))
            else:
                imu = self._sensor_msgs.imu(GyroSample("base_link", float(gyro), abs(gyro) >= self.cfg.gyro_range,
                                                       stamp_ns, (1e3, 0.0, 0.0, 0.0, 1e3, 0.0, 0.0, 0.0, var)))
            self.pub_imu.publish(imu)
            self._tick_msgs = (self._tick_msgs[0], imu)
            self.counters["imu_published"] += 1
        self.pub_truth.publish(self._truth_bytes(truth, stamp) if self._cdr else self._truth_msg(truth, stamp))

    def _joint_template(self, n_pos: int, n_vel: int, n_eff: int) -> cdr.Template:
        """The joint_states template: the encoder names, ``n_*`` positions, velocities, efforts."""
        key = ("joint_states", n_pos, n_vel, n_eff)
        tpl = self._tpl.get(key)
        if tpl is None:
            def fill(m: JointState) -> None:
                m.name = list(self.encoders)
                m.position, m.velocity, m.effort = [0.0] * n_pos, [0.0] * n_vel, [0.0] * n_eff

            tpl = self._tpl[key] = cdr.Template(JointState, fill, [f for f, n in (
                ("position", n_pos), ("velocity", n_vel), ("effort", n_eff)) if n])
        return tpl

    def _imu_template(self) -> cdr.Template:
        """The imu/data_raw template: base_link, orientation and acceleration absent (covariance[0] -1),
        angular_velocity.z and its variance patched."""
        tpl = self._tpl.get("imu")
        if tpl is None:
            def fill(m: Imu) -> None:
                m.header.frame_id = "base_link"
                m.orientation_covariance[0] = m.linear_acceleration_covariance[0] = -1.0
                m.angular_velocity_covariance = [1e3, 0.0, 0.0, 0.0, 1e3, 0.0, 0.0, 0.0, 1.0]

            tpl = self._tpl["imu"] = cdr.Template(Imu, fill, ["angular_velocity.z", "angular_velocity_covariance[8]"])
        return tpl

    def _truth_bytes(self, truth: dict, stamp: Time) -> bytes:
        """~/ground_truth as bytes: what :meth:`_truth_msg` gives, from the template of the case."""
        assert self.plant is not None
        case = self.plant.case
        key = ("truth", case.name, case.floor_link, case.pivot_joint)
        tpl = self._tpl.get(key)
        if tpl is None:
            def fill(m: RollingState) -> None:
                m.header.frame_id, m.valid = "floor", True
                m.contact_case, m.floor_link, m.pivot_joint = key[1:]

            tpl = self._tpl[key] = cdr.Template(RollingState, fill, cdr.ROLLING_STATE_SLOTS)
        q, qd, com, com_dot = truth["q"], truth["qd"], truth["com"], truth["com_dot"]
        return tpl.pack(stamp.sec, stamp.nanosec, (
            float(q[4]), float(qd[4]), float(truth["phi_g"]), float(truth["phi_g_dot"]), float(com[0]), float(com[1]),
            float(com_dot[0]), float(com_dot[1]), *q[:4].tolist(), *qd[:4].tolist(), float(truth["residual"])))

    def _truth_msg(self, truth: dict, stamp: object) -> RollingState:
        assert self.plant is not None
        case = self.plant.case
        q, qd = truth["q"], truth["qd"]
        m = self._truth  # preallocated: refilled every tick
        m.header.stamp = stamp
        m.header.frame_id = "floor"
        m.valid = True
        m.contact_case = case.name
        m.floor_link = case.floor_link
        m.pivot_joint = case.pivot_joint
        m.phi, m.phi_dot = float(q[4]), float(qd[4])
        m.phi_g, m.phi_g_dot = float(truth["phi_g"]), float(truth["phi_g_dot"])
        m.cog_x, m.cog_y = (float(v) for v in truth["com"])
        m.cog_x_dot, m.cog_y_dot = (float(v) for v in truth["com_dot"])
        m.theta = [float(v) for v in q[:4]]
        m.theta_dot = [float(v) for v in qd[:4]]
        m.closure_residual = float(truth["residual"])
        return m

    # -- diagnostics --------------------------------------------------------------------------
    def timing_stats(self) -> dict[str, float]:
        """Real-time factor and publish-period jitter since the last call (then reset the window)."""
        now = time.perf_counter()
        sim = self.plant.t if (self.plant is not None and not self.frozen) else 0.0
        wall_d = now - self._win["wall"]
        if not self.frozen and wall_d > 0:
            self.rtf_window = (sim - self._win["sim"]) / wall_d
            if self._release_wall is not None and now > self._release_wall:
                self.rtf_total = sim / (now - self._release_wall)
        self._win = {"wall": now, "sim": sim}
        nominal = 1.0 / self.plant_cfg.publish_rate_hz
        periods = np.diff(self._pub_times) if len(self._pub_times) > 2 else np.array([])
        steps = self._step_times
        out = {"rtf_window": self.rtf_window, "rtf_total": self.rtf_total,
               "sim_lag": self._pacer.lag(now, sim) if not self.frozen else 0.0,
               "publish_period_mean": float(np.mean(periods)) if len(periods) else float("nan"),
               "publish_jitter_p99": _percentile(np.abs(periods - nominal), 99) if len(periods) else float("nan"),
               "publish_jitter_max": float(np.max(np.abs(periods - nominal))) if len(periods) else float("nan"),
               "publish_missed": float(self.publish_missed),
               "physics_step_time_median": _percentile(steps, 50),
               "physics_step_time_p99": _percentile(steps, 99)}
        self._pub_times = self._pub_times[-1:]
        self._step_times = []
        return out

    def _publish_diagnostics(self, periodic: bool = False) -> None:
        """``<node>: plant`` and ``<node>: commands``; ``periodic`` (the timer's) also advances the
        effort_command rate window (on-change reports would shorten it)."""
        if self.pub_diag is None:
            return
        stats = self.timing_stats()
        st = DiagnosticStatus()
        st.name = status_name(self.get_name(), "plant")
        st.hardware_id = SIMULATED_HARDWARE_ID
        state = "fault" if self.fault else ("frozen" if self.frozen else "running")
        if self.fault:
            st.level, st.message = DiagnosticStatus.ERROR, self.fault
        elif self.plant is not None and str(getattr(self.plant, "blocked", "")):
            st.level, st.message = DiagnosticStatus.ERROR, self.plant.blocked  # RollingPlant.blocked
        elif self.active and self._watchdog_active and self._ever_commanded:
            st.level, st.message = DiagnosticStatus.WARN, "command watchdog: zero torque"
        elif self.plant_cfg.lockstep and self._connected_ns is None and self.active:
            st.level, st.message = DiagnosticStatus.WARN, "lockstep: waiting for the first effort_command"
        elif self.plant_cfg.lockstep and self._lockstep_warn:
            st.level, st.message = DiagnosticStatus.WARN, self._lockstep_warn
            self._lockstep_warn = ""
        elif not self.plant_cfg.lockstep and not self.frozen and math.isfinite(self.rtf_window) and self.rtf_window < 0.95:
            st.level, st.message = DiagnosticStatus.WARN, f"plant slower than real time (RTF {self.rtf_window:.3f})"
        else:
            st.level, st.message = DiagnosticStatus.OK, state
        values = {"plant_state": state, "active": str(self.active).lower(),
                  "release_stamp": str(self._release_stamp_ns),
                  "sim_time": f"{self.plant.t:.6f}" if self.plant is not None else "nan",
                  "contact_case": self.plant.case.name if self.plant is not None else "",
                  "watchdog_active": str(self._watchdog_active).lower(),
                  "lockstep": str(self.plant_cfg.lockstep).lower(),
                  "lockstep_time": f"{self._sim_ns * 1e-9:.6f}" if self.plant_cfg.lockstep else "",
                  "applied_torque": " ".join(f"{v:.6g}" for v in self.applied)}
        values.update({k: f"{v:.6g}" for k, v in stats.items()})
        values.update({k: str(v) for k, v in self.counters.items()})
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        now_ns = self._now_ns()
        with self._cmd_lock:  # the command path: the same status as the CAN driver's
            gate = self.gate.status(now_ns, self.active, self.fault)
            if periodic:
                self._cmd_topic.set_max_gap(self.gate.command_timeout)
                self._cmd_topic.update(now_ns)
        # the command rate counts only while the plant runs and the controller has commanded
        rate = self._cmd_topic.last if self.active and self._ever_commanded else informational(self._cmd_topic.last)
        level, message, values = merge_checks((gate[0], gate[1], {k: str(v) for k, v in gate[2].items()}), rate)
        commands = diagnostic_status({"name": status_name(self.get_name(), "commands"), "level": level,
                                      "message": message, "hardware_id": SIMULATED_HARDWARE_ID, "values": values})
        arr = DiagnosticArray()
        arr.header.stamp = self._stamp()
        arr.status = [st, commands]
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/mock_driver`` (``ros2 run fivebar_ros mock_driver``):
    :func:`fivebar_ros.nodes.run.run_node`; ``autostart`` configures and activates it (a failed
    transition is logged, the node stays up for the lifecycle services).

    Shutdown order: the spin loop ends (signal or external shutdown); ``destroy_node`` stops the
    clock thread (thread or lockstep loop: a stop flag, then a join of at most 2 s; a lockstep wait
    polls the flag every ``LOCKSTEP_POLL`` s) *before* the ROS entities are destroyed, so that no
    tick publishes on a destroyed publisher; then ``rclpy.try_shutdown``. The clock thread's loop
    treats an exception after the context went down as the end, not a fault."""
    run_node(MockDriverNode, "mock_driver", args)


if __name__ == "__main__":
    main()
