"""Controller node: the switching control law (fivebar_ros.control.law) on ROS topics at a fixed rate.

A lifecycle node (``rclpy.lifecycle``) called ``controller``. Unconfigured or inactive it commands
nothing; active, a timer at ``rate_hz`` runs one control step on the newest ``rolling_state`` and
publishes ``effort_command`` and ``~/status`` every cycle. Deactivate and shutdown publish one
zero-torque command first (shutdown also from the inactive state, as the last word to the driver).

Topics (relative names, so namespaces and remapping work):

- subscribes ``rolling_state`` (fivebar_ros/RollingState): theta1..theta4, phi and their rates in the
  active case's model labels are the whole state the law needs (q, q_dot); ``contact_case`` gives
  the case and the landing. No other input is needed: the law evaluates phi_G and every model term
  from (q, q_dot) itself.
- publishes ``effort_command`` (sensor_msgs/JointState): header stamped at the start of the cycle,
  ``name`` the actuated physical joints (robot.yaml ``actuated_joints``: left_motor_joint,
  right_motor_joint), ``effort`` in N m, ``position`` and ``velocity`` empty.
- publishes ``~/status`` (fivebar_ros/ControllerStatus) every cycle, the same stamp. Scalars that
  were not computed in a cycle (e.g. phi_G in a FAULT cycle, phi_g_ddot_desired in shape mode) are
  NaN; the torque arrays never are.
- publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every second (also while inactive)
  and on each mode or fault change while active: ``controller: control`` (the newest cycle's mode and
  fault, :func:`fivebar_ros.control.supervisor.cycle_status`, and the cycle rate) and
  ``controller: rolling_state`` (the input's rate and stamp age); hardware_id the node's fully
  qualified name.
- service ``~/reset`` (std_srvs/Trigger): ends the HOLD after a landing and restarts the rolling step
  (switch latch cleared, contact case taken again from the next input); applied at the next cycle.

QoS: ``effort_command`` reliable, keep-last 1, volatile: only the newest command matters, and a
reliable writer matches both reliable and best-effort readers (the driver and the mock driver).
``rolling_state`` is subscribed best-effort, keep-last 1, volatile: it matches reliable and
best-effort estimators alike and never queues an old state behind the newest. ``~/status`` reliable,
keep-last 10.

Parameters: config/parameters/controller.yaml is their one source (types, defaults, ranges,
descriptions; docs/parameters.md lists them); each is declared with a descriptor from it, every set
is checked against it (fivebar_ros/nodes/params.py), then by :meth:`ControlParams.validate` and the
supervisor, and a rejected set changes nothing and says why. Accepted sets are staged and swapped
in at the start of the next cycle, never half-way through a step. ``autostart`` (read-only, default false, the convention on the robot) makes
:func:`main` configure and activate the node at start (launch files of tests and trials set it true).

Safety, checked every cycle in this order (the first that applies decides the cycle). These decisions,
the rolling step's bookkeeping and the staged parameter swaps are the ROS-free
:class:`fivebar_ros.control.supervisor.Supervisor` (tested on a synthetic clock in test/test_supervisor.py);
this node converts the input, calls it once per cycle and publishes what it decided:

1. no ``rolling_state`` yet (FAULT_INPUT_MISSING), older than ``input_timeout`` by its header stamp
   (FAULT_INPUT_TIMEOUT), ``valid`` false, a NaN/inf in theta/phi or their rates, a stamp more than
   ``input_timeout`` in the future, an unknown or unexpected contact case (FAULT_INPUT_INVALID):
   zero torque, mode FAULT, ``fault_text`` names the value. Recovery is automatic: the first cycle
   whose newest input is fresh and valid controls again (the rolling step, its case and its switch
   latch are kept across the fault).
2. landing: the input's contact case is the step's ``next`` case (cases.yaml): the rolling step ends,
   mode HOLD with zero torque (the robot rests on its new link; the node stops commanding torque), and
   it stays in HOLD, whatever the inputs, until ``~/reset`` or a deactivate/activate.
3. the law raises (model not evaluable, e.g. the COG on the pivot): zero torque, FAULT_MODEL.
4. singular step (the active mode matrix's condition number above ``cond_limit``): the law's fallback,
   a solve with the spectrum clamped at cond_limit that bounds the torque, then saturation; the mode stays COG/SHAPE and
   ``fault_code`` is FAULT_SINGULAR with the condition number in ``fault_text``.
5. torques are clamped to ``torque_limit`` (per actuator, N m; ``saturated`` and both the commanded
   and the sent torques are in the status), and a final guard replaces any non-finite torque by zero
   (FAULT_MODEL): a NaN is never published.

Trigger (``trigger``). ``timer`` (default, the robot): a timer at ``rate_hz`` on the node clock runs
each cycle on the newest input. ``input`` (simulated time in lockstep): each new ``rolling_state``
runs one cycle at once, its stamp is the cycle's time and the command's stamp (the simulator waits
for exactly that stamp); a repeated stamp (a re-sent sample) publishes the same command again and
changes nothing; inputs are then subscribed reliable, keep-last 10 (every sample counts). A timer
at ``rate_hz`` on the node clock keeps the input-timeout rule: once an input has been received, a
tick that finds it older than ``input_timeout`` publishes a FAULT_INPUT_TIMEOUT zero command (it never
publishes before the first input, so that its commands cannot answer a sample the chain has not
processed). Either way the result of a lockstep run depends on the samples only.

Contact case: ``contact_case`` '' takes it from the estimator; the first valid input after
activation (or ``~/reset``) fixes the rolling step's case, and an input in any case other than that
one or its ``next`` is FAULT_INPUT_INVALID. A non-empty ``contact_case`` fixes it (an input in
another case than it or its ``next`` is FAULT_INPUT_INVALID; an empty one is accepted).

CPU: ``rolling_state`` is a serialized subscription read by fivebar_ros/nodes/cdr.py, and
``effort_command`` and ``~/status`` go out as bytes patched into templates (``FIVEBAR_CDR=0``: rclpy's
message conversion); the publishers carry no QoS-event handlers (fivebar_ros/nodes/qos.py).

Execution: every callback (timer, subscription, parameter and lifecycle services) is short and
non-blocking; one executor thread is enough (``executor`` parameter: events, the default, or single;
fivebar_ros/nodes/run.py). The timer callback measures its own compute
time (``compute_time``: cycle start to just before publishing). Shutdown order in :func:`main`:
SIGINT/SIGTERM set run_node's flag and the spin loop returns; then, in the main thread, the node
takes the lifecycle shutdown transition (timer cancelled, one zero-torque command published,
publishers disabled), then ``destroy_node`` and ``rclpy.try_shutdown``. A second signal is ignored.
(rclpy's own signal handler would shut the context down before a last command could go out, so it
is not installed; fivebar_ros/nodes/run.py.)
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecyclePublisher, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.serialization import deserialize_message
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.diagnostics import FrequencyStatus, TopicStatus, informational, make_status, merge_checks
from fivebar_ros.msg import ControllerStatus, RollingState
from fivebar_ros.nodes import cdr
from fivebar_ros.nodes.convert import rolling_state_bytes_to_input, rolling_state_to_input
from fivebar_ros.nodes import qos as roles
from fivebar_ros.nodes.run import run_node
from fivebar_ros.nodes.driver_interface import diagnostic_array
from fivebar_ros.nodes.params import add_on_set_check, declare
from fivebar_ros import parameters
from fivebar_ros.parameters import ParamSpec
from fivebar_ros.control.supervisor import (
    MODE_CODES,
    NANO,
    TRIGGERS,
    ControllerInput,
    ControllerSettings,
    CycleOutput,
    Supervisor,
    cycle_status,
    settings_from_values,
)

# QoS by role (fivebar_ros/nodes/qos.py); the old names stay as aliases
#: effort_command: reliable keep-last 1 (newest command only; matches reliable and best-effort readers)
COMMAND_QOS = roles.COMMAND_PUBLISHER
#: rolling_state: best-effort keep-last 1 (matches any writer; never an old state behind the newest)
STATE_QOS = roles.STATE_SUBSCRIBER
#: ~/status: reliable keep-last 10
STATUS_QOS = roles.STATUS_PUBLISHER

CS = ControllerStatus
#: s between periodic /diagnostics reports (and on every mode or fault change while active)
DIAGNOSTICS_PERIOD = 1.0

#: rolling_state with trigger ``input``: reliable keep-last 10 (lockstep: one state in flight, none lost)
INPUT_STATE_QOS = roles.LOCKSTEP_SUBSCRIBER


#: s, bounded wait at shutdown for the last zero command to be acknowledged by reliable readers
SHUTDOWN_ACK_TIMEOUT = 0.2


#: the node's parameters, one source for their types, defaults, ranges, descriptions and checks:
#: config/parameters/controller.yaml (docs/parameters.md; fivebar_ros.parameters)
SCHEMA = parameters.load("controller")
#: name -> (default, schema entry) of every parameter
PARAMETERS: dict[str, tuple[Any, ParamSpec]] = {name: (default, SCHEMA.params[name])
                                                for name, default in SCHEMA.defaults().items()}
#: the parameters that make up :class:`ControlParams`
CONTROL_FIELDS = ("strategy", "kappa", "kp", "kd", "theta_ref", "switch_phi_g", "switch_delay", "cog_joint",
                  "cog_kp", "cog_kd", "cog_ref", "torque_limit", "cond_limit")


#: the settings the parameters configure (the supervisor's, fivebar_ros.control.supervisor)
NodeSettings = ControllerSettings


@dataclass
class CycleRecord:
    """Timing of one cycle for benchmarks (:attr:`ControllerNode.cycle_hook`).

    ``start``/``end``: ``time.perf_counter()`` at the callback's entry and after both publishes (s);
    ``stamp_ns``: the cycle's header stamp; ``input_stamp_ns``: the header stamp of the input used
    (0 if none); ``publish_ns``: ``time.time_ns()`` just after the effort command was published;
    ``compute``: the status' compute_time (s).
    """

    start: float
    end: float
    stamp_ns: int
    input_stamp_ns: int
    publish_ns: int
    compute: float


#: the doubles of ~/status patched into its template, in order (the other fields are its key)
STATUS_SLOTS = ("kappa", "phi_g", "phi_g_ddot_desired", "phi_g_ddot_achieved", "phi_grav", "condition_number",
                "cond_limit", "torque_commanded", "torque_saturated", "compute_time", "input_age")
#: at most this many status templates (then they are all dropped and made again as needed)
STATUS_TEMPLATES_MAX = 32


def command_template(joint_names: Sequence[str]) -> cdr.Template:
    """``effort_command`` as bytes: a template patched with the stamp and the efforts (N m, one per
    joint of ``joint_names``); shared by this node and the robot process' controller."""
    names = list(joint_names)

    def fill(msg: JointState) -> None:
        msg.name = names
        msg.effort = [0.0] * len(names)

    return cdr.Template(JointState, fill, ["effort"])


class StatusBytes:
    """``~/status`` as bytes from a template per set of its strings and flags (mode, fault, ...: they
    change rarely); shared by this node and the robot process' controller."""

    def __init__(self, joint_names: Sequence[str]) -> None:
        self.joint_names = list(joint_names)
        self.templates = cdr.TemplateCache(CS, STATUS_SLOTS, STATUS_TEMPLATES_MAX)

    def _fill(self, m: ControllerStatus, key: tuple[Any, ...]) -> None:
        """A status template's unpatched fields: the key's strings and flags, the joint names."""
        m.mode, m.mode_name, m.strategy, m.contact_case, m.saturated, m.fault_code, m.fault_text = key
        m.joint_names = list(self.joint_names)
        m.torque_commanded = m.torque_saturated = [0.0] * len(self.joint_names)

    def pack(self, st: ControllerStatus) -> bytes | None:
        """The filled status ``st`` as bytes from the template of its strings and flags, or None:
        publish the message. A template is made for strings and flags that repeat (two cycles in a
        row): a fault text with a number in it changes every cycle and would cost a template (about
        0.1 ms) per cycle."""
        key = (st.mode, st.mode_name, st.strategy, st.contact_case, st.saturated, st.fault_code, st.fault_text)
        stamp = st.header.stamp
        return self.pack_fields(key, stamp.sec, stamp.nanosec, (
            st.kappa, st.phi_g, st.phi_g_ddot_desired, st.phi_g_ddot_achieved, st.phi_grav, st.condition_number,
            st.cond_limit, *st.torque_commanded, *st.torque_saturated, st.compute_time, st.input_age))

    def pack_fields(self, key: tuple[Any, ...], sec: int, nanosec: int, values: Sequence[float]) -> bytes | None:
        """A status as bytes from its fields without a message: ``key`` (mode, mode_name, strategy,
        contact_case, saturated, fault_code, fault_text), the stamp, and the doubles of
        :data:`STATUS_SLOTS` in order, arrays flattened; None: no template (publish the message)."""
        tpl = self.templates.get(key, self._fill)
        return None if tpl is None else tpl.pack(sec, nanosec, values)


class ControllerNode(LifecycleNode):
    """The switching controller as a lifecycle node (module docstring). ``kwargs`` go to LifecycleNode.

    ``model``: a loaded :class:`RobotModel` (default: the package's config). ``cycle_hook``: called
    with a :class:`CycleRecord` after every cycle (benchmarks; None: no cost).
    """

    def __init__(self, model: RobotModel | None = None, node_name: str = "controller", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self.model = model if model is not None else RobotModel.load()
            self.joint_names = list(self.model.robot.actuated_joints)
            context = {"cases": self.model.cases}
            values = declare(self, SCHEMA, context)  # descriptors from the schema; the values checked by it
            # every decision of a cycle (checks, landing, law, staged swaps): the ROS-free supervisor;
            # the law's time origin is the node clock now, and again at each activation
            self.supervisor = Supervisor(self.model, settings_from_values(values, self.model.cases),
                                         epoch_ns=self.get_clock().now().nanoseconds,
                                         log=self.get_logger().info)
            self.supervisor.warm_up()  # the first law's set-up here, not in the first rolling cycle
        except BaseException:
            self.destroy_node()  # a bad parameter or config: leave no half-built node behind
            raise
        add_on_set_check(self, SCHEMA, self._stage_parameters, context)
        self.cycle_hook: Callable[[CycleRecord], None] | None = None
        self._effort_pub: LifecyclePublisher | None = None
        self._status_pub: LifecyclePublisher | None = None
        self._timer: Any = None
        self._sub: Any = None
        self._reset_srv: Any = None
        self._signal_gc: Any = None
        self._latest: ControllerInput | None = None
        self._last_input_ns: int | None = None  # trigger input: the newest input stamp cycled on
        self._active = False
        self._cmd_msg = JointState()
        self._cmd_msg.name = self.joint_names
        self._status_msg = CS()
        self._status_msg.joint_names = self.joint_names
        # serialized output (fivebar_ros/nodes/cdr.py): effort_command and ~/status as bytes patched into
        # templates that rclpy serialized (about 4 us against 11-15 us per message); one status
        # template per set of its strings and flags (mode, fault, ...: they change rarely)
        self._cdr = cdr.ENABLED
        self._cmd_tpl = command_template(self.joint_names) if self._cdr else None
        self._cmd_last: JointState | bytes = self._cmd_msg  # what a re-sent input is answered with
        self._status_bytes = StatusBytes(self.joint_names).pack
        self._last_report: tuple[int, str] = (-1, "")
        # /diagnostics from construction on (inactive too): ``controller: control`` (the newest cycle's
        # mode and fault, the cycle rate) and ``controller: rolling_state`` (the input's rate and age)
        self._last_out: CycleOutput | None = None
        self._input_topic = TopicStatus.within(self.settings.input_timeout, "rolling_state ")
        self._cycle_rate = FrequencyStatus(self.settings.rate_hz, self.settings.rate_hz)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", roles.DIAGNOSTICS,
                                               event_callbacks=roles.publisher_events())
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD, self._periodic_diagnostics)
        self._cycle_check: tuple[int, str, dict[str, str]] = (0, "", {})

    # -- parameters --------------------------------------------------------------------------------
    @property
    def settings(self) -> NodeSettings:
        """The settings in force (the supervisor's; accepted parameter sets apply at a cycle boundary)."""
        return self.supervisor.settings

    def _stage_parameters(self, values: dict[str, Any], changes: dict[str, Any]) -> None:
        """An accepted set (the schema passed): validated by the supervisor (the law's invariants, the
        contact case, plan_file; raises to refuse it) and staged for the next cycle boundary."""
        self.supervisor.stage_values(values)

    def _swap_staged(self) -> None:
        """Cycle boundary: apply the staged parameters (called at the start of a cycle) and the rate."""
        old = self.supervisor.settings
        if not self.supervisor.swap_staged():
            return
        new = self.supervisor.settings
        if self._timer is not None and new.rate_hz != old.rate_hz:
            self._timer.timer_period_ns = int(round(NANO / new.rate_hz))

    # -- lifecycle ---------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Create the publishers (disabled until activation), the subscription and ``~/reset``."""
        self._effort_pub = self.create_lifecycle_publisher(JointState, "effort_command", COMMAND_QOS,
                                                            event_callbacks=roles.publisher_events())
        self._status_pub = self.create_lifecycle_publisher(ControllerStatus, "~/status", STATUS_QOS,
                                                            event_callbacks=roles.publisher_events())
        qos = INPUT_STATE_QOS if self.settings.trigger == "input" else STATE_QOS
        # serialized: the input read from its bytes (fivebar_ros/nodes/cdr.py), not rclpy's conversion
        self._sub = self.create_subscription(RollingState, "rolling_state",
                                             self._on_rolling_state_bytes if self._cdr else self._on_rolling_state,
                                             qos, raw=self._cdr)
        self._reset_srv = self.create_service(Trigger, "~/reset", self._on_reset)
        s = self.settings
        self.get_logger().info(f"configured: {len(self.model.cases)} contact cases, actuated {self.joint_names}"
                               + (f"; feedback along the plans of {s.plan_file} (tracking)" if s.tracking else ""))
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enable the publishers and start the control timer (a fresh rolling step)."""
        self._swap_staged()
        self.supervisor.restart(self.get_clock().now().nanoseconds)  # a fresh rolling step
        self._last_report = (-1, "")
        ret = super().on_activate(state)
        on_tick = self._on_cycle if self.settings.trigger == "timer" else self._on_input_watchdog
        self._timer = self.create_timer(self.settings.period, on_tick)
        self._last_input_ns = None
        self._active = True
        self._cycle_rate.clear(self.get_clock().now().nanoseconds)  # the cycle-rate window starts now
        self._cycle_check = (0, "", {})  # (the inactive period's report does not apply)
        s = self.settings
        self.get_logger().info(f"active: {s.rate_hz:g} Hz, strategy {s.control.strategy}, contact case "
                               f"{s.contact_case or 'from rolling_state'}")
        return ret

    def _stop_timer(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        self._active = False

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the timer, publish one zero-torque command, then disable the publishers."""
        self._stop_timer()
        self.publish_zero("deactivated")
        self.get_logger().info("inactive: zero torque sent, commanding nothing")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Destroy what on_configure created."""
        self._destroy_interfaces()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the timer and publish one zero-torque command (also from inactive), then clean up."""
        self._stop_timer()
        if self._effort_pub is not None:
            self.publish_zero("shutdown", force=True)
            # the process usually exits right after this: give reliable readers (bounded) time to
            # acknowledge the zero command, or it can die with the writer (the drivers' own command
            # watchdogs zero the motors anyway, 20 ms later)
            self._effort_pub.wait_for_all_acked(Duration(seconds=SHUTDOWN_ACK_TIMEOUT))
        ret = super().on_shutdown(state)
        self._destroy_interfaces()
        return ret

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Best effort: stop and send zero torque; back to unconfigured."""
        self._stop_timer()
        if self._effort_pub is not None:
            try:
                self.publish_zero("error", force=True)
            except Exception:  # noqa: BLE001 - nothing more to do in the error state
                pass
        self._destroy_interfaces()
        return TransitionCallbackReturn.SUCCESS

    def _destroy_interfaces(self) -> None:
        for pub in (self._effort_pub, self._status_pub):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        if self._sub is not None:
            self.destroy_subscription(self._sub)
        if self._reset_srv is not None:
            self.destroy_service(self._reset_srv)
        self._effort_pub = self._status_pub = self._sub = self._reset_srv = None
        self._latest = None

    @property
    def last_input_stamp_ns(self) -> int | None:
        """Header stamp (ns) of the newest rolling_state received, or None (introspection, tests)."""
        latest = self._latest
        return None if latest is None else latest.stamp_ns

    @property
    def is_active(self) -> bool:
        """True while the control timer runs (lifecycle state active)."""
        return self._active

    # -- inputs ------------------------------------------------------------------------------------
    def _on_rolling_state_bytes(self, data: bytes) -> None:
        try:
            latest = rolling_state_bytes_to_input(data)
        except (ValueError, IndexError, UnicodeDecodeError, struct.error):
            latest = None
        if latest is None:  # another encapsulation (or bytes the reader cannot parse): rclpy's conversion
            latest = rolling_state_to_input(deserialize_message(data, RollingState))
        self._on_input(latest)

    def _on_rolling_state(self, msg: RollingState) -> None:
        self._on_input(rolling_state_to_input(msg))

    def _on_input(self, latest: ControllerInput) -> None:
        self._input_topic.tick(latest.stamp_ns, self.get_clock().now().nanoseconds)
        if self.settings.trigger != "input":
            self._latest = latest
            return
        if not self._active:
            self._latest = latest
            return
        last = self._last_input_ns
        if last is not None and latest.stamp_ns <= last:
            if latest.stamp_ns == last and self._effort_pub is not None:
                self._effort_pub.publish(self._cmd_last)  # the same answer to a re-sent sample
            return
        self._latest = latest
        self._last_input_ns = latest.stamp_ns
        # the cycle's time is the input's stamp; the node clock only if it is ahead (a late input) or
        # far behind (a stamp in the future: decide() faults on it); 0 = no clock yet (sim time)
        clock_ns = self.get_clock().now().nanoseconds
        future = clock_ns > 0 and self.supervisor.is_future(clock_ns - latest.stamp_ns)
        self._on_cycle(clock_ns if future else max(latest.stamp_ns, clock_ns))

    def _on_input_watchdog(self) -> None:
        """trigger ``input``: a FAULT zero command when the newest input has gone stale (never before
        the first input)."""
        latest = self._latest
        if latest is None or self._last_input_ns is None:
            return
        now_ns = self.get_clock().now().nanoseconds
        if self.supervisor.is_stale(now_ns - latest.stamp_ns):
            self._on_cycle(now_ns)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.supervisor.reset()
        response.success = True
        response.message = ("rolling step restarts at the next cycle" if self._active
                            else "not active: the next activation starts a fresh rolling step")
        return response

    # -- the cycle ---------------------------------------------------------------------------------
    def _on_cycle(self, now_ns: int | None = None) -> None:
        """One control cycle at ``now_ns`` (default: the node clock now)."""
        t_start = time.perf_counter()
        if now_ns is None:
            now_ns = self.get_clock().now().nanoseconds
        self._swap_staged()
        out = self.decide(now_ns)
        self._last_out = out
        self._cycle_rate.tick()
        compute = time.perf_counter() - t_start
        publish_ns = self._publish(now_ns, out, compute)
        if self.cycle_hook is not None:
            latest = self._latest
            self.cycle_hook(CycleRecord(t_start, time.perf_counter(), now_ns,
                                        latest.stamp_ns if latest is not None else 0, publish_ns, compute))

    def decide(self, now_ns: int) -> CycleOutput:
        """One cycle's decision at ``now_ns`` (node clock, ns) from the newest input: the supervisor's
        cycle (staged swap, requested reset, checks, law, saturation, guard)."""
        return self.supervisor.cycle(now_ns, self._latest)

    # -- output ------------------------------------------------------------------------------------
    def _publish(self, now_ns: int, out: CycleOutput, compute: float, force: bool = False) -> int:
        """Publish the command and the status of one cycle; returns time.time_ns() after the command.

        The two messages are allocated once and refilled (publish serialises at once).
        """
        sec, nsec = divmod(now_ns, NANO)
        t0, t1 = float(out.torque[0]), float(out.torque[1])
        # final guard: a NaN or inf is never published
        t0 = t0 if math.isfinite(t0) else 0.0
        t1 = t1 if math.isfinite(t1) else 0.0
        cmd: JointState | bytes
        if self._cmd_tpl is not None:
            cmd = self._cmd_tpl.pack(sec, nsec, (t0, t1))  # (t0, t1 finite: checked above)
        else:
            cmd = self._cmd_msg
            cmd.header.stamp.sec, cmd.header.stamp.nanosec = sec, nsec
            cmd.effort = [t0, t1]
        self._cmd_last = cmd
        if self._effort_pub is not None:
            if force:
                Publisher.publish(self._effort_pub, cmd)  # bypass the lifecycle gate (shutdown)
            else:
                self._effort_pub.publish(cmd)
        publish_ns = time.time_ns()
        s = self.settings
        res = out.result
        st = self._status_msg
        st.header.stamp.sec, st.header.stamp.nanosec = sec, nsec
        st.mode = int(MODE_CODES[out.mode])
        st.mode_name = "idle" if out.mode == "passive" else out.mode
        st.strategy = s.control.strategy
        st.contact_case = out.contact_case
        st.kappa = float(s.control.kappa)
        st.phi_g = float(out.phi_g)
        st.cond_limit = float(s.control.cond_limit)
        st.torque_saturated = [t0, t1]
        if res is not None:
            st.phi_g_ddot_desired = float(res.phi_g_ddot_desired)
            st.phi_g_ddot_achieved = float(res.phi_g_ddot_achieved)
            st.phi_grav = float(res.phi_grav)
            st.condition_number = float(res.cond)
        else:
            nan = math.nan
            st.phi_g_ddot_desired = st.phi_g_ddot_achieved = st.phi_grav = st.condition_number = nan
        c0, c1 = float(out.torque_commanded[0]), float(out.torque_commanded[1])
        st.torque_commanded = [c0 if math.isfinite(c0) else 0.0, c1 if math.isfinite(c1) else 0.0]
        st.saturated = bool(out.saturated)
        st.compute_time = float(compute)
        st.input_age = float(out.input_age)
        st.fault_code = int(out.fault_code)
        st.fault_text = out.fault_text
        if self._status_pub is not None:
            data = self._status_bytes(st) if self._cdr else None
            if force:
                Publisher.publish(self._status_pub, data or st)
            else:
                self._status_pub.publish(data or st)
        self._report(out)
        return publish_ns

    def _report(self, out: CycleOutput) -> None:
        """Log fault and mode changes once each (never per cycle)."""
        key = (out.fault_code, out.mode)
        if key == self._last_report:
            return
        self._last_report = key
        if out.fault_code == CS.FAULT_NONE:
            self.get_logger().info(f"mode {out.mode}")
        else:
            self.get_logger().warn(f"mode {out.mode}: {out.fault_text}")
        if self._active:  # on change (not from publish_zero at deactivate/shutdown: the timer reports those)
            self.publish_diagnostics()

    # -- diagnostics -------------------------------------------------------------------------------
    def diagnostics(self) -> list[dict[str, Any]]:
        """``<node>: control`` and ``<node>: rolling_state`` as plain-dict statuses (hardware_id: the
        node); the rate checks are the newest periodic report's, and count only while active."""
        node, hwid, active = self.get_name(), self.get_fully_qualified_name(), self._active

        def applies(check: Any) -> Any:
            return check if active else informational(check)

        s = self.settings
        control = merge_checks(cycle_status(self._last_out, active), applies(self._cycle_check),
                               (0, "", {"trigger": s.trigger, "rate_hz": f"{s.rate_hz:g}",
                                        "strategy": s.control.strategy, "steps_done": str(self.supervisor.steps_done),
                                        "friction_limit": f"{s.control.friction_limit:g}",
                                        "floor_limited_cycles": str(self.supervisor.floor_limited_cycles),
                                        "floor_infeasible_cycles": str(self.supervisor.floor_infeasible_cycles)}))
        latest = self._latest
        inputs = merge_checks((0, "", {"last_input_stamp_ns": str(latest.stamp_ns) if latest is not None else "none",
                                       "input_timeout_s": f"{s.input_timeout:g}"}), applies(self._input_topic.last))
        level, message, values = inputs
        return [make_status(node, "control", hwid, *control),
                make_status(node, "rolling_state", hwid, level, message or ("ok" if active else "inactive"), values)]

    def publish_diagnostics(self) -> None:
        """Publish :meth:`diagnostics` on ``/diagnostics``."""
        self._diag_pub.publish(diagnostic_array(self.diagnostics(), self.get_clock().now().nanoseconds))

    def _periodic_diagnostics(self) -> None:
        """The timer's report: advance the rate windows (bounds from the settings in force), publish."""
        now_ns = self.get_clock().now().nanoseconds
        s = self.settings
        self._input_topic.set_max_gap(s.input_timeout)
        self._input_topic.update(now_ns)
        if s.trigger == "timer":
            self._cycle_rate.set_bounds(s.rate_hz, s.rate_hz)
        else:  # a cycle per input: at least one per input_timeout
            self._cycle_rate.set_bounds(1.0 / s.input_timeout)
        check = self._cycle_rate.run(now_ns)
        self._cycle_check = (check[0], f"cycle: {check[1]}", {f"cycle {k}": v for k, v in check[2].items()})
        self.publish_diagnostics()

    def publish_zero(self, reason: str, force: bool = False) -> None:
        """Publish one zero-torque command and an idle status now (``force``: even when not active)."""
        out = CycleOutput(mode="idle", torque=np.zeros(2), contact_case=self.settings.contact_case)
        self._last_report = (-1, reason)
        self._publish(self.get_clock().now().nanoseconds, out, 0.0, force=force)

    # -- signals -----------------------------------------------------------------------------------
    def shutdown_on_signal(self, post: Callable[[Callable[[], None]], Any] | None = None) -> Callable[[], None]:
        """A thread-safe trigger that takes the lifecycle shutdown (zero torque) and stops spinning.

        ``post``: hands a callable to the executor thread (``executor.create_task``, what :func:`main`
        passes: EventsExecutor has no guard conditions); None: a guard condition of this node.
        Returns the trigger; :func:`main` has it called on SIGINT/SIGTERM.
        """

        def on_signal() -> None:
            self.get_logger().info("signal: shutting down (zero torque first)")
            if self._effort_pub is not None or self._active:
                try:
                    self.trigger_shutdown()
                except Exception as exc:  # noqa: BLE001 - already finalized: nothing to send
                    self.get_logger().warn(f"lifecycle shutdown failed: {exc}")
            raise KeyboardInterrupt

        if post is not None:
            return lambda: post(on_signal)
        self._signal_gc = self.create_guard_condition(on_signal)
        return self._signal_gc.trigger


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/controller`` (``ros2 run fivebar_ros controller``).

    ``autostart`` true configures and activates the node at once; otherwise it waits, unconfigured,
    for the lifecycle services. Exit status 1 on bad parameters or configuration (also a failed
    autostart). :func:`fivebar_ros.nodes.run.run_node`: SIGINT/SIGTERM end its spin loop, then the
    lifecycle shutdown (one zero-torque command) runs in the main thread before the node goes.
    """
    run_node(ControllerNode, "controller", args, on_signal=_zero_on_signal, autostart_required=True)


def _zero_on_signal(node: Any) -> None:
    """run_node's ``on_signal``: the lifecycle shutdown (zero torque first), in the calling thread."""
    node.shutdown_on_signal(lambda stop: stop())()


__all__ = ["ControllerNode", "CycleOutput", "CycleRecord", "NodeSettings", "PARAMETERS", "TRIGGERS", "main",
           "settings_from_values"]


if __name__ == "__main__":
    main()
