"""Mock driver: the simulated robot (:class:`fivebar_ros.sim.mock_robot.MockRobot`) behind the driver's
ROS interface (docs/architecture.md): a hardware-free stand-in for ``driver`` on every topic.

This module is the robot's ROS shell: parameters, lifecycle, the clock (thread, timers or lockstep),
messages <-> core calls. What the robot does (the plant and its start freeze and release, the
sensors' quantisation, bias, noise, latency and dropout, the command gate and watchdog, ground truth,
the diagnostics' values, the lockstep tick) is the core's, ROS-free, and its docstring is the reference.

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
executor; the robot's gate has its own lock against the clock thread.

Timing. A physics tick at ``physics_rate_hz`` steps the plant by the *wall* time elapsed
(:meth:`MockRobot.advance_realtime`: whole physics steps, at most ``MAX_STEPS_PER_TICK`` per tick, a
deficit above ``MAX_LAG`` dropped: the plant slows down instead of jumping, and the real-time factor
in /diagnostics shows it). A publish tick at ``publish_rate_hz`` samples the sensors. With ``clock``
= thread (default) both ticks run in a dedicated thread on absolute deadlines; with ``clock`` =
timers they are two rclpy timers on the node's executor, which costs more CPU (an executor wake-up
is ~0.15 ms of Python here; fivebar_ros/bench/mock_bench.py measures both). ``realtime_priority`` > 0
gives the clock thread SCHED_FIFO (if permitted; fivebar-trial instead starts the whole suite under
``chrt -f``). Stamps are the node clock at publication (the real driver stamps the receive time);
with ``sensor_latency`` > 0 the published sample is older than its stamp by the latency.
In lockstep (``lockstep: true``, simulated time) the clock thread runs the lockstep protocol of
docs/architecture.md: one tick per publish period, the robot's read, the wait for the command
stamped with the sample's stamp, the robot's step.

Start freeze. The plant stays frozen at the initial pose with zero rates until it is released:
``start_delay`` s after activation (in lockstep: of simulated time after the first answered tick),
or, with ``wait_for_release``, when ``~/release`` is called (and not before ``start_delay``). From
the release on the run matches ``fivebar-sim`` started from the same state; the estimator must be
given ``phi0 = initial_phi`` (fivebar-trial does so). Diagnostics report ``plant_state``
(frozen|running|fault) and ``release_stamp``.

CPU: the sensor and ground-truth messages go out as bytes patched into templates and
``effort_command`` is a serialized subscription read by fivebar_ros/nodes/cdr.py (``FIVEBAR_CDR=0``:
rclpy's message conversion); the publishers carry no QoS-event handlers (fivebar_ros/nodes/qos.py).
What remains is mostly Fast DDS' synchronous write (shared-memory transport, per reader) and the plant.

Commands and watchdog: :class:`fivebar_ros.command_gate.CommandGate`, the CAN driver's own
implementation and counter names (the rules are its docstring's); times are the stamp clock: the
node clock (``use_sim_time`` honoured), or simulated time in lockstep.

Lifecycle. configure: validates the parameters, builds the (frozen) robot, creates publishers,
subscription, service and diagnostics; activate: starts the clock (thread or timers) and the
freeze; deactivate: zero torque (commands forgotten), publishing stops, the physics keeps running
with zero torque (the robot does not stop because its driver did); cleanup: everything destroyed.

Parameters: config/parameters/mock_driver.yaml is their one source (types, defaults, ranges,
descriptions; docs/parameters.md lists them); each is declared with a descriptor from it and every
set is checked against it (fivebar_ros/nodes/params.py) and by :meth:`MockConfig.validate`; a
rejected set changes nothing. Structural ones (``initial_*``, ``contact_case``, ``slope``,
``physics_rate_hz``, ``publish_rate_hz``, ``seed``, ``clock``, ``realtime_priority``,
``diagnostics_period``, ``lockstep``, ``plant``, ``plant_config``, ``effort_feedback``) take effect at the next configure; ``start_delay``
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
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from fivebar_ros.diagnostics import SIMULATED_HARDWARE_ID, TopicStatus, informational, merge_checks, status_name
from fivebar_ros.nodes.driver_interface import (
    COMMAND_QOS,
    LOCKSTEP_COMMAND_QOS,
    SENSOR_QOS,
    diagnostic_status,
)
from fivebar_ros.nodes import cdr
from fivebar_ros.nodes import qos as roles
from fivebar_ros.nodes.mock_messages import SimulatedRobotMessages
from fivebar_ros.nodes.run import run_node
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros import parameters
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.nodes.params import add_on_set_check, declare
from fivebar_ros.msg import RollingState
from fivebar_ros.sim.lockstep import LOCKSTEP_T0_NS
from fivebar_ros.sim.mock_robot import (  # noqa: F401  (MAX_LAG, MAX_STEPS_PER_TICK, PLANTS re-exported)
    MAX_LAG,
    MAX_STEPS_PER_TICK,
    PLANTS,
    MockRobot,
    MockRobotSettings,
    Samples,
    load_plant_config,
)

#: s, sys.setswitchinterval with the clock thread (CPython's default is 0.005)
GIL_SWITCH_INTERVAL = 2e-4
#: values of the ``clock`` parameter
CLOCKS = ("thread", "timers")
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
    encoder_offsets: tuple[float, ...] = tuple(_DEFAULT["encoder_offsets"])
    gyro_scale: float = _DEFAULT["gyro_scale"]
    torque_gains: tuple[float, ...] = tuple(_DEFAULT["torque_gains"])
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
    plant_config: str = _DEFAULT["plant_config"]
    effort_feedback: str = _DEFAULT["effort_feedback"]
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
        (types, finite, ranges, contact case, cross-field rules), that ``plant_config`` is empty or a
        plant directory that loads, then that ``initial_theta`` closes the loop of ``contact_case``
        (of the controller's model: a plant of other lengths starts from it projected onto its own loop)."""
        SCHEMA.check(self.values(), {"cases": model.cases})
        load_plant_config(self.plant_config, model)  # a ConfigError names the directory and the wrong value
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
LIVE_FIELDS = ("encoder_counts", "encoder_offsets", "gyro_scale", "torque_gains", "gyro_noise_density", "gyro_bias",
               "gyro_range", "sensor_latency", "lockstep_timeout", "dropout_probability", "command_timeout", "torque_limit",
               "allow_unstamped_commands")


class MockDriverNode(LifecycleNode):
    """The simulated robot behind the driver's interface (see the module docstring)."""

    def __init__(self, node_name: str = "mock_driver", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)  # type: ignore[arg-type]
        self.model = RobotModel.load()
        self.encoders = tuple(self.model.robot.encoder_joints)
        context = {"cases": self.model.cases}
        try:  # descriptors from the schema; the values checked by it
            self.cfg = MockConfig.from_values(declare(self, SCHEMA, context)).validate(self.model)
        except ConfigError as err:
            raise ConfigError(f"mock_driver: invalid parameter: {err}") from None
        add_on_set_check(self, SCHEMA, self._apply_parameters, context)
        self._cmd_lock = threading.Lock()  # the command topic's status: the executor's callback vs the clock thread
        self._answered = threading.Condition(self._cmd_lock)  # lockstep: the tick's command has arrived
        self.pub_clock: Publisher | None = None
        self.sub_cmd: Subscription | None = None
        self._pending: MockConfig | None = None  # a parameter set for the next configure / activate
        # serialized I/O (fivebar_ros/nodes/cdr.py): the sensor and ground-truth messages as bytes
        # patched into templates (fivebar_ros/nodes/mock_messages.py), the commands read from their
        # bytes (8 us against 22 us); FIVEBAR_CDR=0: rclpy's messages
        self._cdr = cdr.ENABLED
        self._msgs = SimulatedRobotMessages(self.encoders, self._cdr)
        self._reset_state()

    # -- parameters ---------------------------------------------------------------------------
    def _apply_parameters(self, values: dict[str, object], changes: dict[str, object]) -> None:
        """An accepted set (the schema passed; the loop-closure check may still refuse it): the live
        parameters apply at the next tick, the rest at the next configure / activate."""
        cfg = MockConfig.from_values(values).validate(self.model)
        live = {name: getattr(cfg, name) for name in LIVE_FIELDS}
        if self.robot is not None:  # the sensors' at the next read, the gate's at the next command and tick
            self.robot.update(**{k: v for k, v in live.items() if k in MockRobotSettings.LIVE})
        self.cfg = replace(self.cfg, **live)
        self._pending = cfg  # the rest at the next configure / activate

    # -- state --------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self._pending = None
        self.robot: MockRobot | None = None
        self.plant_cfg = self.cfg
        self._started = False
        self._timers: list = []
        self._clock_thread: threading.Thread | None = None
        self._clock_stop = threading.Event()
        # lockstep (simulated time): the tick's time, the newest command's stamp, the tick's sensor
        # messages (re-sent until the chain first answers), the newest lockstep warning
        self._sim_ns = LOCKSTEP_T0_NS
        self._answered_ns = -1
        self._tick_msgs: tuple[JointState | bytes | None, Imu | bytes | None] = (None, None)
        self._lockstep_warn = ""
        # effort_command's rate and stamp age (diagnostic_updater style): at least one per command_timeout
        self._cmd_topic = TopicStatus.within(self.cfg.command_timeout, prefix="effort_command ")

    def _log(self, level: str, text: str) -> None:
        """The robot's log lines (:data:`fivebar_ros.sim.mock_robot.Log`) on the node's logger (one call
        site per severity: rclpy refuses a call site whose severity changes)."""
        logger = self.get_logger()
        if level == "error":
            logger.error(text)
        elif level == "warning":
            logger.warning(text)
        else:
            logger.info(text)

    # -- lifecycle ----------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._pending is not None:
            self.cfg = self._pending
        self._reset_state()
        cfg = self.plant_cfg = self.cfg
        try:
            self.robot = MockRobot(self.model, MockRobotSettings.from_values(cfg.values()), log=self._log)
        except FivebarError as err:
            self.get_logger().error(f"configure failed: {err}")
            return TransitionCallbackReturn.FAILURE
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
        robot = self.robot
        assert robot is not None  # (configured)
        if self._pending is not None:  # start_delay / wait_for_release are read here
            self.plant_cfg = replace(self.plant_cfg, start_delay=self._pending.start_delay,
                                     wait_for_release=self._pending.wait_for_release)
            robot.update(start_delay=self._pending.start_delay, wait_for_release=self._pending.wait_for_release)
        robot.enable(time.perf_counter())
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
        if robot.frozen:
            self.get_logger().info(f"activated: plant frozen at its initial pose {how}")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.robot is not None:
            self.robot.disable()
        self.get_logger().info("deactivated: zero torque; the plant keeps running unactuated")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_entities()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.robot is not None:
            self.robot.disable()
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
        self.robot = None

    # -- the wall clock -------------------------------------------------------------------------
    def _clock_loop(self) -> None:
        """The physics and publish ticks on absolute deadlines (``clock`` = thread).

        Sleeps to the next deadline (time.sleep: clock_nanosleep); a publish deadline missed by
        more than a period is skipped (counted in ``publish_missed``), the physics catches up by
        wall time in :meth:`MockRobot.advance_realtime`.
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
                        if self.robot is not None:
                            self.robot.timing.publish_missed += skipped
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
        text = f"{where}: {type(err).__name__}: {err}"
        if self.robot is not None:
            self.robot.fault = text
        self.get_logger().error(text)

    def _physics_tick(self) -> None:
        robot = self.robot
        if robot is None:
            return
        frozen = robot.frozen
        robot.advance_realtime(time.perf_counter(), self._now_ns())
        if frozen and not robot.frozen:
            self._publish_diagnostics()  # release_stamp on /diagnostics at once

    # -- lockstep (simulated time) ------------------------------------------------------------
    def _lockstep_loop(self) -> None:
        """Ticks of simulated time, one publish period each, in lockstep with the command chain.

        A tick at simulated time t: publish ``/clock`` = t and the sensors stamped t, then wait for
        the ``effort_command`` stamped t (the controller's answer to this sample through the
        estimator). Until the first tick is answered the tick's sample is re-sent (the same messages:
        re-measuring would draw new noise) every ``lockstep_timeout`` and time does not advance (a
        tick with a message missing, which nobody can answer, is passed at once);
        afterwards a tick unanswered for ``lockstep_timeout`` of wall time advances with what the
        watchdog allows (counted, WARN). Then the robot steps one period (:meth:`MockRobot.step`: the
        applied torques, a due release half a tick after the sample), and t advances. Everything the
        plant sees is a function of simulated time only: a slow or stalled machine slows the trial
        down and does not change its result.
        """
        period_ns = int(round(NANO / self.plant_cfg.publish_rate_hz))
        while not self._clock_stop.is_set():
            try:
                self._lockstep_tick(period_ns)
            except Exception as err:  # noqa: BLE001 - the context goes away on shutdown
                self._loop_failed("lockstep loop", err)
                return

    def _lockstep_tick(self, period_ns: int) -> None:
        robot = self.robot
        if robot is None:
            self._clock_stop.wait(LOCKSTEP_POLL)
            return
        now_ns = self._sim_ns
        self._publish_clock(now_ns)
        self._tick_msgs = (None, None)
        self._publish_tick()
        if robot.start_ns is None and robot.active and None in self._tick_msgs:
            # before the first answer, a tick missing a message (not old enough yet under a sensor
            # latency, or dropped) cannot be answered (the estimator pairs the two): waiting for it
            # would stall the start for good, so the next tick follows at once (the robot is frozen)
            robot.step(now_ns)
            self._sim_ns = now_ns + period_ns
            return
        answered = self._await_command(now_ns)
        while not answered and robot.start_ns is None and not self._clock_stop.is_set():
            # nobody has answered yet (the chain is still coming up): the same sample again
            js, imu = self._tick_msgs
            self._publish_clock(now_ns)
            if imu is not None and robot.active:
                self.pub_imu.publish(imu)
            if js is not None and robot.active:
                self.pub_joints.publish(js)
            robot.counters["lockstep_resends"] += 1
            answered = self._await_command(now_ns)
        if self._clock_stop.is_set():
            return
        if robot.start_ns is None:
            robot.start(now_ns)
            self.get_logger().info(f"lockstep: first command at t={now_ns * 1e-9:.3f} s (simulated); running")
        elif not answered:
            robot.counters["lockstep_timeouts"] += 1
            self._lockstep_warn = (f"lockstep: no effort_command for the sample at t={now_ns * 1e-9:.3f} s within "
                                   f"{self.cfg.lockstep_timeout:g} s of wall time: advanced with the watchdog's torque")
            self.get_logger().warning(self._lockstep_warn, throttle_duration_sec=1.0)
        frozen = robot.frozen
        robot.step(now_ns)
        if frozen and not robot.frozen:
            self._publish_diagnostics()  # release_stamp on /diagnostics at once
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

    def _now_ns(self) -> int:
        """The stamp time (ns): simulated in lockstep, else the node clock."""
        return self._sim_ns if self.plant_cfg.lockstep else self.get_clock().now().nanoseconds

    def _stamp(self) -> Time:
        sec, nsec = divmod(self._now_ns(), NANO)
        return Time(sec=sec, nanosec=nsec)

    # -- release --------------------------------------------------------------------------------
    def release(self, stamp_ns: int | None = None) -> bool:
        """End the freeze now (:meth:`MockRobot.release`); ``stamp_ns``: the release time on the stamp
        clock (default: now)."""
        robot = self.robot
        if robot is None or not robot.release(self._now_ns() if stamp_ns is None else stamp_ns, time.perf_counter()):
            return False
        self._publish_diagnostics()  # release_stamp on /diagnostics at once
        return True

    def _on_release(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        robot = self.robot
        if robot is None or not robot.active:
            response.success, response.message = False, "not active"
        elif not robot.frozen:
            response.success, response.message = False, "already released"
        elif self.plant_cfg.lockstep:
            # released by the clock thread at the next tick boundary (simulated time)
            robot.request_release()
            response.success, response.message = True, "release at the next lockstep tick"
        elif refusal := robot.release_refusal(time.perf_counter()):
            response.success, response.message = False, refusal
        else:
            response.success = self.release()
            response.message = "released" if response.success else f"cannot release: {robot.fault or 'no plant'}"
        return response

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
        """effort_command: through the robot's command gate (checks, clamp, counters: the CAN driver's)."""
        self._command(msg.header.stamp.sec * NANO + msg.header.stamp.nanosec, msg.name, msg.effort)

    def _command(self, stamp_ns: int, names: Any, effort: Any) -> None:
        robot = self.robot
        if robot is None:
            return
        with self._answered:
            now_ns = self._now_ns()
            self._cmd_topic.tick(stamp_ns, now_ns)
            accepted = robot.write(names, effort, stamp_ns, now_ns)
            if robot.active:
                self._answered_ns = stamp_ns  # lockstep: this tick has its answer (accepted or not)
                self._answered.notify_all()
        if accepted is None and robot.active:
            self.get_logger().warning(f"effort_command rejected: {robot.gate.last_rejection}",
                                      throttle_duration_sec=1.0)

    # -- sensors ------------------------------------------------------------------------------
    def _publish_tick(self) -> None:
        robot = self.robot
        if robot is None or not robot.active:
            return
        robot.timing.read_at(time.perf_counter())
        stamp_ns = self._now_ns()
        samples = robot.read(stamp_ns)
        if samples.truth is not None:
            self._publish_samples(robot, samples, *divmod(stamp_ns, NANO))

    def _publish_samples(self, robot: MockRobot, samples: Samples, sec: int, nsec: int) -> None:
        """The tick's joint_states and imu/data_raw (those not dropped) and ~/ground_truth."""
        msgs = self._msgs
        # the gyro first: an estimator that takes each input as it arrives (not pairing by stamp)
        # then estimates the tick's joints with the tick's gyro rate, not the one before
        if samples.gyro is not None:
            imu = msgs.imu(samples.gyro, sec, nsec)
            self.pub_imu.publish(imu)
            self._tick_msgs = (self._tick_msgs[0], imu)
            robot.counters["imu_published"] += 1
        if samples.joints is not None:
            js = msgs.joint_state(samples.joints, sec, nsec)
            self.pub_joints.publish(js)
            self._tick_msgs = (js, self._tick_msgs[1])
            robot.counters["joint_states_published"] += 1
        assert samples.truth is not None
        self.pub_truth.publish(msgs.ground_truth(samples.truth, robot.plant.case, sec, nsec))

    # -- diagnostics --------------------------------------------------------------------------
    def _publish_diagnostics(self, periodic: bool = False) -> None:
        """``<node>: plant`` and ``<node>: commands``; ``periodic`` (the timer's) also advances the
        effort_command rate window (on-change reports would shorten it)."""
        robot = self.robot
        if self.pub_diag is None or robot is None:
            return
        lockstep_ns = self._sim_ns if self.plant_cfg.lockstep else None
        warning = self._lockstep_warn
        level, message, values = robot.plant_status(time.perf_counter(), lockstep_ns, warning)
        if warning and message == warning:
            self._lockstep_warn = ""  # reported once
        st = diagnostic_status({"name": status_name(self.get_name(), "plant"), "level": level, "message": message,
                                "hardware_id": SIMULATED_HARDWARE_ID, "values": values})
        now_ns = self._now_ns()
        gate = robot.command_status(now_ns)  # the command path: the same status as the CAN driver's
        with self._cmd_lock:
            if periodic:
                self._cmd_topic.set_max_gap(robot.gate.command_timeout)
                self._cmd_topic.update(now_ns)
        # the command rate counts only while the plant runs and the controller has commanded
        rate = self._cmd_topic.last if robot.active and robot.ever_commanded else informational(self._cmd_topic.last)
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
