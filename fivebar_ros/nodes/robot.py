"""The robot in one process (``ros2 run fivebar_ros robot``): driver, estimator and controller on one
real-time loop, with the nodes' ROS interface kept as observation and control.

The loop (:class:`fivebar_ros.realtime.loop.ControlLoop`) runs in a thread of its own and calls the
cores directly each period: the backend's read (the simulated robot, or the CAN driver core on a bus),
the estimator, the controller's supervisor, the backend's write. No message passes between the three
parts. The nodes stay, with their names, parameters and services:

- ``mock_driver`` (``backend: sim``, the simulated robot) or ``driver`` (``backend: can``): the
  schema of the separate node, its lifecycle (configure builds the backend and the loop, activate
  enables the robot and starts the loop, deactivate stops it with a zero command, cleanup drops it),
  ``~/release`` (sim) or ``~/clear_faults`` and ``~/recover`` (can); publishes ``joint_states``,
  ``imu/data_raw`` and, sim, ``~/ground_truth``;
- ``estimator``: its schema; publishes ``rolling_state``;
- ``controller``: its schema and lifecycle (active: the loop writes the law's torques; inactive: one
  zero command, then nothing), ``~/reset``; publishes ``effort_command`` and ``~/status``;
- ``robot``: the loop's own parameters (below) and ``/diagnostics`` (``robot: loop``: cycles,
  overruns, sample-to-command latency, telemetry counters, the real-time setup; with the
  controller's, the estimator's and the backend's statuses).

Parameters are checked on set exactly as in the separate nodes (the same schemas and the same
settings constructors) and applied on the loop's thread at a cycle boundary; a refused set changes
nothing. The mock driver's ``clock``, ``lockstep`` and ``realtime_priority`` are the separate node's
and are not used here: the ``robot`` node's ``clock`` and real-time parameters decide.

Every topic leaves the loop through :class:`fivebar_ros.realtime.telemetry.Telemetry`: the loop thread
offers each cycle's record without blocking, a thread of its own converts and publishes it at
``telemetry_rate_hz`` (0: every cycle); effort_command, ``~/status`` and rolling_state go out as
bytes patched into the separate nodes' CDR templates (fivebar_ros/nodes/cdr.py; ``FIVEBAR_CDR=0``:
the messages). ``clock: sim`` runs the loop on simulated time as fast as the
machine allows, publishes ``/clock`` per cycle, and makes the telemetry lossless (every cycle's
messages go out, in order, before the next cycle), so that topic-level tests run in simulated time.

``robot`` parameters: ``backend`` (sim|can), ``clock`` (wall|sim), ``telemetry_rate_hz`` (Hz, 0 = full
rate), ``diagnostics_period`` (s of loop time), ``realtime_priority`` (0 or 1-99, SCHED_FIFO),
``cpu_affinity`` (CPU numbers), ``lock_memory`` (mlockall), ``gc`` (auto|freeze), ``read_wait`` (s,
CAN: how long a read may wait for the period's missing replies), ``phase_lead`` (s, CAN: the
deadlines kept this long before the sensor frames' arrival, :class:`~fivebar_ros.realtime.loop.PhaseLock`),
``switch_interval`` (s, the process' GIL switch interval). All read once, at start.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import can
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from fivebar_ros.can import bus_io
from fivebar_ros.can.devices import BusConfig, load_device_table
from fivebar_ros.can.driver_core import DriverCore
from fivebar_ros.control.supervisor import MODE_CODES, CycleOutput, Supervisor, cycle_status
from fivebar_ros.control.supervisor import settings_from_values as controller_settings
from fivebar_ros.diagnostics import SIMULATED_HARDWARE_ID, status_name
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.estimation.estimator import Estimator
from fivebar_ros.estimation.estimator import settings_from_values as estimator_settings
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.msg import ControllerStatus, RollingState
from fivebar_ros.nodes import cdr
from fivebar_ros.nodes import controller as controller_node
from fivebar_ros.nodes import driver as driver_node
from fivebar_ros.nodes import estimator as estimator_node
from fivebar_ros.nodes import mock_driver as mock_node
from fivebar_ros.nodes import qos as roles
from fivebar_ros.nodes.convert import estimate_to_rolling_state
from fivebar_ros.nodes.driver_interface import SensorMessages, diagnostic_status, stamp_msg
from fivebar_ros.nodes.mock_messages import SimulatedRobotMessages
from fivebar_ros.nodes.params import add_on_set_check, declare
from fivebar_ros.nodes.run import run_node
from fivebar_ros.realtime.backends import CanBackend
from fivebar_ros.realtime.loop import ControlLoop, CycleRecord, LoopClock, MonotonicClock, PhaseLock, SimulatedClock
from fivebar_ros.realtime.rt_setup import GC_MODES, RtSettings, apply
from fivebar_ros.realtime.telemetry import Telemetry
from fivebar_ros.sim.lockstep import LOCKSTEP_T0_NS
from fivebar_ros.sim.mock_robot import MockRobot, MockRobotSettings, RobotBackend

NANO = 1_000_000_000
BACKENDS = ("sim", "can")
CLOCKS = ("wall", "sim")
#: the robot node's own parameters: name -> (default, description)
ROBOT_PARAMETERS: dict[str, tuple[Any, str]] = {
    "backend": ("sim", f"one of {list(BACKENDS)}: the simulated robot (node mock_driver) or the CAN driver (node driver)"),
    "clock": ("wall", f"one of {list(CLOCKS)}: the monotonic clock, or simulated time as fast as possible (/clock)"),
    "telemetry_rate_hz": (0.0, "Hz, rate of the published topics (0: every cycle)"),
    "diagnostics_period": (1.0, "s of loop time between two /diagnostics"),
    "realtime_priority": (0, "SCHED_FIFO priority of the loop thread (0: none; 1-99)"),
    "cpu_affinity": ([-1], "CPUs of the loop thread ([-1]: no affinity)"),
    "lock_memory": (False, "mlockall the process' memory"),
    "gc": ("auto", f"one of {list(GC_MODES)}: Python's collector as is, or frozen after start-up"),
    "read_wait": (0.0, "s, CAN: how long a read may wait for the period's missing replies"),
    "phase_lead": (0.0, "s, CAN: keep each deadline this long before the sensor frames' arrival (0: off; "
                        "with read_wait above it)"),
    "switch_interval": (0.0005, "s, sys.setswitchinterval of the process: how long a thread waiting for "
                                "the GIL (the loop woken at its deadline) may wait (CPython's default 0.005)"),
}


class LockstepClock(SimulatedClock):
    """Simulated time that waits for the controller as the lockstep suite's mock driver does: no
    period passes before the controller's first command; while it is inactive afterwards each
    period waits ``timeout`` s of wall time (the mock's ``lockstep_timeout``: a tick the chain does
    not answer). So a composed trial's simulated time after the controller's deactivation is the
    separate suite's, not a fast run on zero torque."""

    def __init__(self, commanding: threading.Event, stopping: threading.Event, t0_ns: int = LOCKSTEP_T0_NS) -> None:
        super().__init__(t0_ns)
        self.commanding = commanding
        self.stopping = stopping
        self.timeout = 0.1
        self.answered = False

    def sleep_until(self, deadline_ns: int) -> None:
        """Wait for the controller (above), then jump to ``deadline_ns``."""
        if self.commanding.is_set():
            self.answered = True
        elif not self.answered:
            while not self.commanding.wait(0.05):
                if self.stopping.is_set():
                    return
            self.answered = True
        else:
            self.stopping.wait(self.timeout)
        super().sleep_until(deadline_ns)


class RobotHost(Node):
    """The ``robot`` node: the loop's thread and parameters, the telemetry, ``/diagnostics``, ``/clock``."""

    def __init__(self, model: RobotModel, **kwargs: Any) -> None:
        super().__init__("robot", **kwargs)
        self.model = model
        for name, (default, text) in ROBOT_PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=text, read_only=True))
        p = {name: self.get_parameter(name).value for name in ROBOT_PARAMETERS}
        if p["backend"] not in BACKENDS:
            raise ConfigError(f"backend={p['backend']!r} is not one of {list(BACKENDS)}")
        if p["clock"] not in CLOCKS:
            raise ConfigError(f"clock={p['clock']!r} is not one of {list(CLOCKS)}")
        for name in ("telemetry_rate_hz", "diagnostics_period", "read_wait", "phase_lead", "switch_interval"):
            if not (math.isfinite(float(p[name])) and float(p[name]) >= 0.0):
                raise ConfigError(f"{name}={p[name]!r} must be a finite number >= 0")
        self.backend_kind = str(p["backend"])
        self.sim_clock = p["clock"] == "sim"
        self.telemetry_rate_hz = float(p["telemetry_rate_hz"])
        self.diagnostics_period = float(p["diagnostics_period"]) or 1.0
        self.read_wait = float(p["read_wait"])
        self.phase_lead = float(p["phase_lead"])
        if float(p["switch_interval"]) > 0.0:
            sys.setswitchinterval(float(p["switch_interval"]))
        cpus = tuple(int(c) for c in p["cpu_affinity"] if int(c) >= 0)
        self.rt = RtSettings(int(p["realtime_priority"]), cpus, bool(p["lock_memory"]), str(p["gc"])).checked()
        self.rt_line = ""
        self._commanding_event = threading.Event()
        self._stopping = threading.Event()
        self.lockstep: LockstepClock | None = (LockstepClock(self._commanding_event, self._stopping)
                                               if self.sim_clock else None)
        self.clock: LoopClock = self.lockstep if self.lockstep is not None else MonotonicClock()
        #: ns added to a loop time to stamp a message: the loop runs on the monotonic clock, the
        #: topics carry ROS time as the separate nodes stamp them (0 on simulated time: /clock is the loop's)
        self.stamp_offset_ns = 0 if self.sim_clock else self.get_clock().now().nanoseconds - self.clock.now_ns()
        #: whether the controller is active (the loop writes the law's torques)
        self.commanding = False
        self.loop: ControlLoop | None = None
        self.telemetry: Telemetry[CycleRecord] | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._sinks: list[Callable[[CycleRecord], None]] = []
        self._status_sources: list[Callable[[int], list[dict[str, Any]]]] = []
        self._next_diag_ns = 0
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", roles.DIAGNOSTICS)
        self.pub_clock = self.create_publisher(Clock, "/clock", roles.CLOCK_PUBLISHER) if self.sim_clock else None
        self._clock_msg = Clock()
        # the parts, set by their nodes
        self.estimator: Estimator | None = None
        self.supervisor: Supervisor | None = None

    # -- the parts' hooks ----------------------------------------------------------------------------
    def add_publisher(self, publish: Callable[[CycleRecord], None]) -> None:
        """A node's per-cycle publication (called on the telemetry thread)."""
        self._sinks.append(publish)

    def add_status(self, source: Callable[[int], list[dict[str, Any]]]) -> None:
        """A node's diagnostic statuses at a loop time (called on the telemetry thread)."""
        self._status_sources.append(source)

    def at_boundary(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the loop thread at the next cycle boundary, or now if the loop is not running."""
        with self._lock:
            loop, running = self.loop, self._thread is not None
            if loop is not None and running:
                loop.at_boundary(fn)
                return
        fn()

    def now_ns(self) -> int:
        """The loop clock's time (ns)."""
        return self.clock.now_ns()

    def stamp(self, loop_ns: int) -> tuple[int, int]:
        """A loop time as a message stamp (sec, nanosec) of ROS time."""
        return divmod(loop_ns + self.stamp_offset_ns, NANO)

    def set_commanding(self, on: bool) -> None:
        """The controller's activation: the loop writes the law's torques (or, off, one zero and then nothing)."""
        with self._lock:
            self.commanding = bool(on)
            loop, running = self.loop, self._thread is not None
        if on:
            self._commanding_event.set()
        else:
            self._commanding_event.clear()
        if loop is not None:
            if running:
                loop.set_commanding(on)
            else:
                loop.commanding = bool(on)

    # -- the loop ------------------------------------------------------------------------------------
    def build(self, backend: RobotBackend, period_ns: int) -> ControlLoop:
        """The loop over ``backend`` (the driver node's configure), not commanding until the controller is active."""
        assert self.estimator is not None and self.supervisor is not None
        lock = PhaseLock(int(self.phase_lead * NANO)) if self.phase_lead > 0.0 and not self.sim_clock else None
        loop = ControlLoop(backend, self.estimator, self.supervisor, self.model.robot.actuated_joints,
                           self.model.robot.encoder_joints, period_ns, clock=self.clock, on_cycle=self._on_cycle,
                           phase_lock=lock)
        loop.commanding = self.commanding
        every = 1 if self.telemetry_rate_hz <= 0.0 else max(1, round(NANO / period_ns / self.telemetry_rate_hz))
        with self._lock:
            self.loop = loop
            self.telemetry = Telemetry(self._publish, every=every, lossless=self.sim_clock, name="robot-telemetry")
        return loop

    def _on_cycle(self, rec: CycleRecord) -> None:
        tel = self.telemetry
        if tel is not None:
            tel.offer(rec)

    def start(self) -> None:
        """Start the telemetry and the loop thread (the driver node's activate)."""
        loop, tel = self.loop, self.telemetry
        if loop is None or tel is None or self._thread is not None:
            return
        tel.start()
        self._stopping.clear()
        loop.restart()
        self._next_diag_ns = 0
        thread = threading.Thread(target=self._run, name="robot-loop", daemon=True)
        with self._lock:
            self._thread = thread
        thread.start()

    def _run(self) -> None:
        ok, self.rt_line = apply(self.rt)
        log = self.get_logger()
        (log.info if ok else log.warning)(self.rt_line)
        loop = self.loop
        assert loop is not None
        try:
            loop.run(start_ns=self.clock.now_ns())
        except Exception as exc:  # noqa: BLE001 - log it; stop_safe has run in run()'s finally
            log.error(f"control loop stopped: {exc!r}")

    def stop(self) -> None:
        """Stop the loop (its stop writes a zero command) and the telemetry (the driver's deactivate)."""
        with self._lock:
            thread, self._thread = self._thread, None
        loop, tel = self.loop, self.telemetry
        self._stopping.set()
        if loop is not None:
            loop.stop()
        if tel is not None:
            tel.lossless = False  # a loop waiting on the hand-off must not wait for a stopping thread
        if thread is not None:
            thread.join(timeout=2.0)
        if tel is not None:
            tel.stop()
            tel.lossless = self.sim_clock

    def drop(self) -> None:
        """Forget the loop (the driver's cleanup)."""
        self.stop()
        with self._lock:
            self.loop = None
            self.telemetry = None

    # -- telemetry (its own thread) --------------------------------------------------------------------
    def _publish(self, rec: CycleRecord) -> None:
        if self.pub_clock is not None:
            sec, nsec = self.stamp(rec.now_ns)
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nsec
            self.pub_clock.publish(self._clock_msg)
        for publish in self._sinks:
            publish(rec)
        if rec.now_ns >= self._next_diag_ns:
            self._next_diag_ns = rec.now_ns + int(self.diagnostics_period * NANO)
            self.publish_diagnostics(rec.now_ns)

    def loop_status(self) -> dict[str, Any]:
        """``robot: loop``: cycles, overruns, latency, the telemetry's counters, the real-time setup."""
        loop, tel = self.loop, self.telemetry
        values: dict[str, Any] = {"backend": self.backend_kind, "clock": "sim" if self.sim_clock else "wall",
                                  "realtime": self.rt_line or "not started"}
        level, message = 0, "not running"
        if loop is not None:
            st = loop.stats
            values.update({k: str(v) for k, v in st.counters().items()})
            lat = st.percentiles("latency_ns")
            work = st.percentiles("work_ns")
            values.update({"latency_median_s": f"{lat['median'] * 1e-9:.6f}", "latency_p99_s": f"{lat['p99'] * 1e-9:.6f}",
                           "work_p99_s": f"{work['p99'] * 1e-9:.6f}", "period_s": f"{loop.period_ns * 1e-9:.6f}",
                           "commanding": str(loop.commanding).lower()})
            ratio = st.overruns / max(1, st.cycles + st.overruns)
            level = 1 if ratio > 0.01 else 0
            message = f"{st.cycles} cycles, {st.overruns} overruns" if self._thread is not None else "stopped"
        if tel is not None:
            values.update({k: str(v) for k, v in tel.counters().items()})
        return {"name": status_name("robot", "loop"), "hardware_id": "fivebar_ros", "level": level,
                "message": message, "values": values}

    def publish_diagnostics(self, now_ns: int) -> None:
        """``/diagnostics``: the loop's status and every part's."""
        statuses = [self.loop_status()]
        for source in self._status_sources:
            statuses += source(now_ns)
        arr = DiagnosticArray()
        arr.header.stamp = stamp_msg(now_ns + self.stamp_offset_ns)
        arr.status = [diagnostic_status(d) for d in statuses]
        self.pub_diag.publish(arr)


class EstimatorPart(Node):
    """The ``estimator`` node of the robot process: its schema, ``rolling_state``."""

    def __init__(self, host: RobotHost, **kwargs: Any) -> None:
        super().__init__("estimator", **kwargs)
        self.host = host
        self.model = host.model
        context = {"cases": self.model.cases}
        values = declare(self, estimator_node.SCHEMA, context)
        self.estimator = Estimator(self.model, estimator_settings(values, self.model))
        host.estimator = self.estimator
        add_on_set_check(self, estimator_node.SCHEMA, self._apply, context)
        self.pub = self.create_publisher(RollingState, "rolling_state", estimator_node.STATE_QOS)
        self._msg = RollingState()
        # the separate node's serialized output (bytes patched into templates, fivebar_ros/nodes/cdr.py)
        self._bytes = estimator_node.RollingStateBytes().pack if cdr.ENABLED else None
        host.add_publisher(self._publish)
        host.add_status(self._status)

    def _apply(self, values: dict[str, Any], changes: dict[str, Any]) -> None:
        if all(name in estimator_node.NODE_PARAMETERS for name in changes):
            return
        settings = estimator_settings(values, self.model)  # raises: refused, nothing changes
        reinit = any(name in changes for name in estimator_node.REINIT_PARAMETERS)

        def swap() -> None:
            self.estimator.update_settings(settings)
            if reinit:
                self.estimator.reset(settings.initial_case, settings.phi0)

        self.host.at_boundary(swap)

    def _publish(self, rec: CycleRecord) -> None:
        est = rec.estimate
        if est is None or rec.samples.joints is None:
            return
        stamp_ns = rec.samples.joints.stamp_ns + self.host.stamp_offset_ns
        data = self._bytes(est, *divmod(stamp_ns, NANO)) if self._bytes is not None else None
        self.pub.publish(data if data is not None else estimate_to_rolling_state(est, stamp_msg(stamp_ns), into=self._msg))

    def _status(self, now_ns: int) -> list[dict[str, Any]]:
        st = self.estimator.status()
        level = 0 if st.phase == "tracking" else 1
        return [{"name": status_name("estimator", "state"), "hardware_id": "fivebar_ros", "level": level,
                 "message": f"{st.phase} in case {st.contact_case}",
                 "values": {"phase": st.phase, "contact_case": st.contact_case, "bias_rad_s": f"{st.bias:.6g}"}}]


class ControllerPart(LifecycleNode):
    """The ``controller`` node of the robot process: schema, lifecycle, ``~/reset``, ``effort_command``, ``~/status``."""

    def __init__(self, host: RobotHost, **kwargs: Any) -> None:
        super().__init__("controller", **kwargs)
        self.host = host
        self.model = host.model
        self.joint_names = list(self.model.robot.actuated_joints)
        context = {"cases": self.model.cases}
        values = declare(self, controller_node.SCHEMA, context)
        self.supervisor = Supervisor(self.model, controller_settings(values, self.model.cases),
                                     epoch_ns=host.now_ns(), log=self.get_logger().info)
        self.supervisor.warm_up()  # the first law's set-up here, not in the first rolling cycle
        host.supervisor = self.supervisor
        add_on_set_check(self, controller_node.SCHEMA, self._apply, context)
        self.active = False
        self.pub_cmd: Any = None
        self.pub_status: Any = None
        self._srv: Any = None
        self._cmd = JointState()
        self._cmd.name = self.joint_names
        self._st = ControllerStatus()
        self._st.joint_names = self.joint_names
        # the separate node's serialized output (bytes patched into templates, fivebar_ros/nodes/cdr.py)
        self._cmd_tpl = controller_node.command_template(self.joint_names) if cdr.ENABLED else None
        self._status_bytes = controller_node.StatusBytes(self.joint_names) if cdr.ENABLED else None
        self.last_output: CycleOutput | None = None
        host.add_publisher(self._publish)
        host.add_status(self._status)

    def _apply(self, values: dict[str, Any], changes: dict[str, Any]) -> None:
        settings = controller_settings(values, self.model.cases)  # raises: refused, nothing changes
        # a new slope's case models are built here, so that one that cannot be built refuses the set
        # (as the separate node's stage_values does) and the loop's boundary only swaps
        models = (self.supervisor.build_models(settings.slope) if settings.slope != self.supervisor.settings.slope
                  else None)
        self.host.at_boundary(lambda: self.supervisor.stage(settings, models))

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.pub_cmd = self.create_lifecycle_publisher(JointState, "effort_command", controller_node.COMMAND_QOS)
        self.pub_status = self.create_lifecycle_publisher(ControllerStatus, "~/status", controller_node.STATUS_QOS)
        self._srv = self.create_service(Trigger, "~/reset", self._on_reset)
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)
        host = self.host

        def start() -> None:
            self.supervisor.swap_staged()
            self.supervisor.restart(host.now_ns())  # a fresh rolling step

        host.at_boundary(start)
        host.set_commanding(True)
        self.active = True
        self.get_logger().info("active: the loop writes the law's torques")
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.host.set_commanding(False)
        self.active = False
        self.get_logger().info("inactive: zero torque written, commanding nothing")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.host.set_commanding(False)
        self.active = False
        self._destroy()
        return TransitionCallbackReturn.SUCCESS

    def _destroy(self) -> None:
        for pub in (self.pub_cmd, self.pub_status):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        if self._srv is not None:
            self.destroy_service(self._srv)
        self.pub_cmd = self.pub_status = self._srv = None

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.host.at_boundary(self.supervisor.reset)
        response.success = True
        response.message = ("rolling step restarts at the next cycle" if self.active
                            else "not active: the next activation starts a fresh rolling step")
        return response

    def _publish(self, rec: CycleRecord) -> None:
        if not self.active or self.pub_cmd is None or self.pub_status is None:
            return
        self.last_output = rec.output
        sec, nsec = self.host.stamp(rec.now_ns)
        self.pub_cmd.publish(self._command(rec, sec, nsec))
        data = self._status_data(rec, sec, nsec) if self._status_bytes is not None else None
        self.pub_status.publish(data if data is not None else self._status_msg(rec, sec, nsec))

    def _command(self, rec: CycleRecord, sec: int, nsec: int) -> JointState | bytes:
        """The cycle's effort_command: bytes from the template, or the refilled message."""
        if self._cmd_tpl is not None and len(rec.torque) == len(self.joint_names):
            return self._cmd_tpl.pack(sec, nsec, [float(v) for v in rec.torque])
        cmd = self._cmd
        cmd.header.stamp.sec, cmd.header.stamp.nanosec = sec, nsec
        cmd.effort = list(rec.torque)
        return cmd

    def _status_data(self, rec: CycleRecord, sec: int, nsec: int) -> bytes | None:
        """The cycle's ``~/status`` as bytes from its template, the fields :meth:`_status_msg` fills
        taken from the record directly (no message filled); None: publish the message."""
        assert self._status_bytes is not None
        out, c = rec.output, self.supervisor.settings.control
        res, nan = out.result, math.nan
        key = (int(MODE_CODES[out.mode]), "idle" if out.mode == "passive" else out.mode, c.strategy, out.contact_case,
               bool(out.saturated), int(out.fault_code), out.fault_text)
        commanded = [float(v) if math.isfinite(float(v)) else 0.0 for v in out.torque_commanded]
        if len(commanded) != len(self.joint_names) or len(rec.torque) != len(self.joint_names):
            return None
        values = (float(c.kappa), float(out.phi_g), float(res.phi_g_ddot_desired) if res is not None else nan,
                  float(res.phi_g_ddot_achieved) if res is not None else nan,
                  float(res.phi_grav) if res is not None else nan, float(res.cond) if res is not None else nan,
                  float(c.cond_limit), *commanded, *map(float, rec.torque), nan, float(out.input_age))
        return self._status_bytes.pack_fields(key, sec, nsec, values)

    def _status_msg(self, rec: CycleRecord, sec: int, nsec: int) -> ControllerStatus:
        out, s, st = rec.output, self.supervisor.settings, self._st
        st.header.stamp.sec, st.header.stamp.nanosec = sec, nsec
        st.mode = int(MODE_CODES[out.mode])
        st.mode_name = "idle" if out.mode == "passive" else out.mode
        st.strategy = s.control.strategy
        st.contact_case = out.contact_case
        st.kappa = float(s.control.kappa)
        st.phi_g = float(out.phi_g)
        st.cond_limit = float(s.control.cond_limit)
        st.torque_saturated = list(rec.torque)
        res, nan = out.result, math.nan
        st.phi_g_ddot_desired = float(res.phi_g_ddot_desired) if res is not None else nan
        st.phi_g_ddot_achieved = float(res.phi_g_ddot_achieved) if res is not None else nan
        st.phi_grav = float(res.phi_grav) if res is not None else nan
        st.condition_number = float(res.cond) if res is not None else nan
        st.torque_commanded = [float(v) if math.isfinite(float(v)) else 0.0 for v in out.torque_commanded]
        st.saturated = bool(out.saturated)
        st.compute_time = math.nan  # the loop's work per cycle is on /diagnostics (robot: loop)
        st.input_age = float(out.input_age)
        st.fault_code = int(out.fault_code)
        st.fault_text = out.fault_text
        return st

    def _status(self, now_ns: int) -> list[dict[str, Any]]:
        level, message, values = cycle_status(self.last_output if self.active else None, self.active)
        return [{"name": status_name("controller", "control"), "hardware_id": "fivebar_ros", "level": level,
                 "message": message, "values": values}]


class SimDriverPart(LifecycleNode):
    """The ``mock_driver`` node of the robot process: the simulated robot as the loop's backend."""

    def __init__(self, host: RobotHost, **kwargs: Any) -> None:
        super().__init__("mock_driver", **kwargs)
        self.host = host
        self.model = host.model
        context = {"cases": self.model.cases}
        values = declare(self, mock_node.SCHEMA, context)
        self.cfg = mock_node.MockConfig.from_values(values).validate(self.model)
        add_on_set_check(self, mock_node.SCHEMA, self._apply, context)
        self.robot: MockRobot | None = None
        self._msgs = SimulatedRobotMessages(tuple(self.model.robot.encoder_joints), cdr.ENABLED)
        self._pubs: list[Any] = []
        self._srv: Any = None
        self.pub_joints: Any = None
        self.pub_imu: Any = None
        self.pub_truth: Any = None
        self._publishing = False
        host.add_publisher(self._publish)
        host.add_status(self._status)

    def _apply(self, values: dict[str, Any], changes: dict[str, Any]) -> None:
        cfg = mock_node.MockConfig.from_values(values).validate(self.model)  # raises: refused
        live = {name: getattr(cfg, name) for name in mock_node.LIVE_FIELDS if name in MockRobotSettings.LIVE}
        robot = self.robot
        if robot is not None:
            replace(robot.settings, **live).checked()  # the robot's own check, before the loop applies it
            self.host.at_boundary(lambda: robot.update(**live))
        self.cfg = cfg

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.robot = MockRobot(self.model, MockRobotSettings.from_values(self.cfg.values()))
        except FivebarError as err:
            self.get_logger().error(f"configure failed: {err}")
            return TransitionCallbackReturn.FAILURE
        qos = roles.SENSOR_PUBLISHER
        self.pub_joints = self.create_lifecycle_publisher(JointState, "joint_states", qos)
        self.pub_imu = self.create_lifecycle_publisher(Imu, "imu/data_raw", qos)
        self.pub_truth = self.create_lifecycle_publisher(RollingState, "~/ground_truth", qos)
        self._pubs = [self.pub_joints, self.pub_imu, self.pub_truth]
        self._srv = self.create_service(Trigger, "~/release", self._on_release)
        if self.host.lockstep is not None:
            self.host.lockstep.timeout = float(self.cfg.lockstep_timeout)
        loop = self.host.build(self.robot, self.robot.settings.period_ns)
        loop.catch_up = True  # the plant keeps the stamps' time through an overrun
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)
        robot = self.robot
        assert robot is not None
        robot.enable()
        robot.start(self.host.now_ns())
        self._publishing = True
        self.host.start()
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.host.stop()
        self._publishing = False
        if self.robot is not None:
            self.robot.disable()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy()
        return TransitionCallbackReturn.SUCCESS

    def _destroy(self) -> None:
        self.host.drop()
        self._publishing = False
        for pub in self._pubs:
            self.destroy_lifecycle_publisher(pub)
        self._pubs = []
        if self._srv is not None:
            self.destroy_service(self._srv)
            self._srv = None
        self.robot = None

    def _on_release(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        robot = self.robot
        if robot is None or not robot.frozen:
            response.success = False
            response.message = "not configured" if robot is None else "already released"
            return response
        self.host.at_boundary(robot.request_release)
        response.success = True
        response.message = "released at the next cycle (half a tick after its sample)"
        return response

    def _publish(self, rec: CycleRecord) -> None:
        robot = self.robot
        if not self._publishing or robot is None:
            return
        sec, nsec = self.host.stamp(rec.now_ns)
        smp = rec.samples
        if smp.joints is not None:
            self.pub_joints.publish(self._msgs.joint_state(smp.joints, sec, nsec))
            robot.counters["joint_states_published"] += 1
        if smp.gyro is not None:
            self.pub_imu.publish(self._msgs.imu(smp.gyro, sec, nsec))
            robot.counters["imu_published"] += 1
        if smp.truth is not None:
            # the case of the sample's tick (the plant may have moved on since: this is another thread)
            case = robot.plant_model.case(str(smp.truth["case"]))
            self.pub_truth.publish(self._msgs.ground_truth(smp.truth, case, sec, nsec))

    def _status(self, now_ns: int) -> list[dict[str, Any]]:
        robot = self.robot
        if robot is None:
            return []
        gate = robot.command_status(now_ns)
        level, message, values = robot.plant_status(time.perf_counter(), now_ns if self.host.sim_clock else None)
        if robot.release_stamp_ns:  # on the topics' clock, as the messages are stamped
            values["release_stamp"] = str(robot.release_stamp_ns + self.host.stamp_offset_ns)
        return [{"name": status_name("mock_driver", "plant"), "hardware_id": SIMULATED_HARDWARE_ID,
                 "level": level, "message": message, "values": values},
                {"name": status_name("mock_driver", "commands"), "hardware_id": SIMULATED_HARDWARE_ID,
                 "level": gate[0], "message": gate[1], "values": {k: str(v) for k, v in gate[2].items()}}]


class CanDriverPart(LifecycleNode):
    """The ``driver`` node of the robot process: the CAN driver core on a bus as the loop's backend."""

    def __init__(self, host: RobotHost, **kwargs: Any) -> None:
        super().__init__("driver", **kwargs)
        self.host = host
        self.params = driver_node.DriverParams(**declare(self, driver_node.SCHEMA)).validate()
        add_on_set_check(self, driver_node.SCHEMA, self._apply)
        self.core: DriverCore | None = None
        self.backend: CanBackend | None = None
        self._bus: can.BusABC | None = None
        self._pubs: list[Any] = []
        self._srvs: list[Any] = []
        self._msgs = SensorMessages()
        self._publishing = False
        self._faults: tuple[str, ...] = ()
        host.add_publisher(self._publish)
        host.add_status(self._status)

    def _apply(self, values: dict[str, Any], changes: dict[str, Any]) -> None:
        self.params = driver_node.DriverParams(**values).validate()  # raises: refused; used at the next configure

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.params
        try:
            table = load_device_table(p.device_table or None)
            table = replace(table, bus=BusConfig(interface=p.can_interface, channel=p.can_channel, bitrate=p.bitrate),
                            driver=replace(table.driver, control_rate=p.control_rate_hz, command_timeout=p.command_timeout,
                                           device_timeout=p.device_timeout, auto_recover=p.auto_recover))
            core = DriverCore(table, command_timeout=p.command_timeout, device_timeout=p.device_timeout,
                              auto_recover=p.auto_recover, allow_zero_stamp=p.allow_unstamped_commands)
            bus = bus_io.open_bus(p.can_interface, p.can_channel, p.bitrate, error_frames=True)
        except Exception as err:  # noqa: BLE001 - a bad table or a missing bus: configure fails
            self.get_logger().error(f"configure failed: {err}")
            return TransitionCallbackReturn.FAILURE
        self.core, self._bus = core, bus
        self.backend = CanBackend(core, bus, self.host.now_ns, wait_ns=int(self.host.read_wait * NANO))
        qos = roles.SENSOR_PUBLISHER
        self._pubs = [self.create_lifecycle_publisher(JointState, "joint_states", qos),
                      self.create_lifecycle_publisher(Imu, "imu/data_raw", qos)]
        self._srvs = [self.create_service(Trigger, "~/clear_faults", self._on_clear_faults),
                      self.create_service(Trigger, "~/recover", self._on_recover)]
        self.host.build(self.backend, int(round(NANO / p.control_rate_hz)))
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)
        assert self.backend is not None
        self.backend.start(self.host.now_ns())
        self._publishing = True
        self.host.start()
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.host.stop()
        self._publishing = False
        if self.backend is not None:
            self.backend.close(self.host.now_ns())
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        self._destroy()
        super().destroy_node()

    def _destroy(self) -> None:
        self.host.drop()
        self._publishing = False
        if self.backend is not None:
            self.backend.close(self.host.now_ns())  # zero torque + disable before the bus goes
        bus_io.close_bus(self._bus)
        self._bus, self.backend, self.core = None, None, None
        for pub in self._pubs:
            self.destroy_lifecycle_publisher(pub)
        for srv in self._srvs:
            self.destroy_service(srv)
        self._pubs, self._srvs = [], []

    def _on_clear_faults(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        backend = self.backend
        if backend is None:
            response.success, response.message = False, "not configured"
            return response

        def clear() -> None:
            now = self.host.now_ns()
            backend._send(backend.core.clear_faults(now), now)

        self.host.at_boundary(clear)
        response.success, response.message = True, "faults cleared at the next cycle"
        return response

    def _on_recover(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        backend = self.backend
        if backend is None:
            response.success, response.message = False, "not configured"
            return response
        rec = backend.core.recover(self.host.now_ns(), manual=True)
        response.success, response.message = True, rec.message
        return response

    def _publish(self, rec: CycleRecord) -> None:
        if not self._publishing or not self._pubs:
            return
        smp = rec.samples
        off = self.host.stamp_offset_ns
        if smp.joints is not None:
            self._pubs[0].publish(self._msgs.joint_state(replace(smp.joints, stamp_ns=smp.joints.stamp_ns + off)))
        if smp.gyro is not None:
            self._pubs[1].publish(self._msgs.imu(replace(smp.gyro, stamp_ns=smp.gyro.stamp_ns + off)))

    def _status(self, now_ns: int) -> list[dict[str, Any]]:
        core = self.core
        if core is None:
            return []
        faults = tuple(core.fault_reasons())
        if faults != self._faults:  # a latched fault zeroes the torque: say so, not only on /diagnostics
            self._faults = faults
            if faults:
                self.get_logger().error(f"fault latched, zero torque until ~/clear_faults: {'; '.join(faults)}")
        return core.diagnostics(now_ns)


def parts(args: list[str] | None = None) -> list[Callable[[], Node]]:
    """The robot process' node factories, in order: robot, the driver part of its backend,
    estimator, controller (each shares the ``robot`` node's loop)."""
    model = RobotModel.load()
    box: dict[str, RobotHost] = {}

    def host() -> Node:
        box["host"] = RobotHost(model)
        return box["host"]

    def drv() -> Node:
        h = box["host"]
        return SimDriverPart(h) if h.backend_kind == "sim" else CanDriverPart(h)

    return [host, lambda: EstimatorPart(box["host"]), lambda: ControllerPart(box["host"]), drv]


def _stop_on_signal(node: Any) -> None:
    """run_node's ``on_signal``: the controller stops commanding (one zero), the loop stops (one zero)."""
    if isinstance(node, ControllerPart):
        node.on_shutdown(None)  # type: ignore[arg-type]
    elif isinstance(node, RobotHost):
        node.stop()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/robot``: the four nodes, one executor, the loop thread
    (module docstring); exit status 1 on bad parameters or configuration."""
    run_node(parts(args), "robot", args, on_signal=_stop_on_signal, autostart_required=True)


__all__ = ["BACKENDS", "CLOCKS", "ControllerPart", "EstimatorPart", "RobotHost", "SimDriverPart", "CanDriverPart",
           "main", "parts"]


if __name__ == "__main__":
    main()
