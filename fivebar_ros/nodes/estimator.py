"""Estimator node: ``joint_states`` + ``imu/data_raw`` -> ``rolling_state`` and ``/diagnostics``.

The maths is :class:`fivebar_ros.estimation.estimator.Estimator` (see its module docstring for the filter,
the gyro-bias rule and every input check); this node converts messages and owns the parameters.

Topics (relative names, so namespaces and remapping work):

- subscribes ``joint_states`` (sensor_msgs/JointState, physical joint names: the four encoder
  joints; velocities used when present) and ``imu/data_raw`` (sensor_msgs/Imu: ``angular_velocity.z``
  about base_link z, counter-clockwise positive in the front view; ``linear_acceleration`` x, y in
  base_link axes used unless ``linear_acceleration_covariance[0] == -1``);
- publishes ``rolling_state`` (fivebar_ros/RollingState) once per joint sample, its header stamp the
  JointState's stamp copied unchanged (the measurement time), ``frame_id`` ``floor``;
- publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every second and whenever the
  estimate's state changes (valid, failing input, phase or contact case): one status per input
  (``estimator: joint_states``, ``estimator: imu``, each with its rate and stamp-age checks,
  fivebar_ros.diagnostics) and one for the estimate; hardware_id the node's fully qualified name;
- publishes ``/tf`` (tf2_msgs/TFMessage, where tf2_msgs is importable): ``floor -> base_link`` of
  every valid estimate, stamped as its joint sample (REP 103, z up: fivebar_ros/model/frames.py,
  docs/visualisation.md); robot_state_publisher adds the links from ``joint_states``.

QoS: the sensor subscriptions are best-effort, keep-last 10, volatile: a best-effort reader matches
both reliable and best-effort writers, and a late sample is worth less than the next one. With
``pair_by_stamp`` (simulated time in lockstep) they are reliable, keep-last 10: every sample counts.

Pairing (``pair_by_stamp`` true, what sim-time trials use): a joint_states and the imu sample with
the same header stamp are processed together, the gyro first, so that each estimate depends on the
samples alone and not on their arrival order. A pair whose stamp was already processed (a sample
re-sent by a lockstep simulator that is waiting for its answer) publishes the same rolling_state
again and changes nothing; unmatched samples older than the newest pair are dropped (counted).
Without it (the robot) each input is processed as it arrives and an estimate is published per joint
sample.

Time: stamps are checked against the node clock (``use_sim_time`` honoured); before the node clock
has a value (simulated time, no /clock received yet) the future-stamp check is skipped.
``rolling_state`` is reliable, keep-last 10, volatile, the profile every publisher of the suite
uses, so that the controller's reliable subscription matches. ``/diagnostics``: reliable, depth 10.

CPU: the inputs are serialized subscriptions read by fivebar_ros/nodes/cdr.py and
``rolling_state`` goes out as bytes patched into a template (rclpy's message conversion cost more
than the estimator's maths; ``FIVEBAR_CDR=0`` switches back to it); without a /tf publisher the transform is
computed only when :attr:`EstimatorNode.last_transform` is read.

Parameters: config/parameters/estimator.yaml is their one source (types, defaults, ranges,
descriptions; docs/parameters.md lists them); each is declared with a descriptor from it and every
set is checked against it (fivebar_ros/nodes/params.py) and by :meth:`EstimatorSettings.validate`; a
rejected set changes nothing. ``contact_case``, ``phi0``, ``bias_samples`` and ``gyro_bias``
re-initialise the estimator when set (the robot must then rest at ``phi0`` for ``bias_samples`` gyro
samples); the others apply from the next sample.
"""

from __future__ import annotations

import struct
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, JointState

from fivebar_ros.nodes import cdr
from fivebar_ros.nodes import qos as roles
from fivebar_ros.nodes.run import run_node
from fivebar_ros.diagnostics import TopicStatus, merge_checks, status_name
from fivebar_ros.model.frames import PivotTracker, Transform

from geometry_msgs.msg import TransformStamped

try:  # /tf where tf2_msgs is installed (a full Jazzy install); the PyPI wheels here have none
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the install
    TFMessage = None
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros import parameters
from fivebar_ros.estimation.estimator import Estimate, Estimator, settings_from_values
from fivebar_ros.msg import RollingState
from fivebar_ros.nodes.params import add_on_set_check, declare
from fivebar_ros.nodes.convert import (
    estimate_to_rolling_state,
    imu_to_sample,
    joint_state_to_arrays,
    NANO,
    ns_to_sec,
    stamp_ns,
)

#: reliable keep-last 10: the profile of every publisher of the suite
STATE_QOS = roles.STATE_PUBLISHER  # (QoS by role: fivebar_ros/nodes/qos.py; these names are aliases)
#: sensor inputs: best-effort keep-last 10 (matches reliable and best-effort writers)
SENSOR_QOS = roles.SENSOR_SUBSCRIBER
#: sensor inputs with pair_by_stamp: reliable keep-last 10 (lockstep: one sample in flight, none lost)
PAIRED_SENSOR_QOS = roles.LOCKSTEP_SUBSCRIBER
DIAGNOSTICS_PERIOD = 1.0  # s
#: /tf: reliable keep-last 100, volatile (tf2_ros' TransformBroadcaster profile)
TF_QOS = roles.TF_PUBLISHER
#: parameters whose change re-initialises the estimator (bias window at rest)
REINIT_PARAMETERS = ("contact_case", "phi0", "bias_samples", "gyro_bias")

#: the node's parameters, one source for their types, defaults, ranges, descriptions and checks:
#: config/parameters/estimator.yaml (docs/parameters.md; fivebar_ros.parameters)
SCHEMA = parameters.load("estimator")
#: parameters of the node itself, not of the estimator's maths
NODE_PARAMETERS = ("pair_by_stamp",)
#: unmatched samples kept per input while waiting for the other input of the same stamp
PAIR_PENDING_MAX = 50


def transform_stamped(tf: Transform, stamp: Any) -> TransformStamped:
    """geometry_msgs/TransformStamped of a :class:`~fivebar_ros.model.frames.Transform` at ``stamp``."""
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id, msg.child_frame_id = tf.parent, tf.child
    t, r = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = tf.translation
    r.x, r.y, r.z, r.w = tf.rotation
    return msg


def _fill_state(m: RollingState, key: tuple[Any, ...]) -> None:
    """A rolling_state template's unpatched fields: frame ``floor``, validity and the case's strings."""
    m.header.frame_id = "floor"
    m.valid, m.reason, m.contact_case, m.floor_link, m.pivot_joint = key


#: at most this many rolling_state templates (then they are all dropped and made again as needed)
STATE_TEMPLATES_MAX = 32


class RollingStateBytes:
    """``rolling_state`` as bytes from a template per set of its strings and validity; shared by this
    node and the robot process' estimator."""

    def __init__(self) -> None:
        self.templates = cdr.TemplateCache(RollingState, cdr.ROLLING_STATE_SLOTS, STATE_TEMPLATES_MAX)

    def pack(self, est: Estimate, sec: int, nsec: int) -> bytes | None:
        """The estimate's rolling_state as bytes (what :func:`estimate_to_rolling_state` fills, frame
        ``floor``), or None: use the message. A template is made for strings that repeat (two
        estimates in a row): a reason that changes every sample (the bias window's count) would
        cost a template (about 0.1 ms) per message."""
        key = (bool(est.valid), est.reason, est.contact_case, est.floor_link, est.pivot_joint)
        tpl = self.templates.get(key, _fill_state)
        if tpl is None:
            return None
        cog, cog_dot = est.cog, est.cog_dot
        try:
            return tpl.pack(sec, nsec, (float(est.phi), float(est.phi_dot), float(est.phi_g), float(est.phi_g_dot),
                                        float(cog[0]), float(cog[1]), float(cog_dot[0]), float(cog_dot[1]),
                                        *map(float, est.theta), *map(float, est.theta_dot),
                                        float(est.closure_residual)))
        except (ValueError, struct.error):  # not 4 + 4 angles: the message path says what is wrong
            return None


class EstimatorNode(Node):
    """The estimator as a ROS 2 node (module docstring). ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, model: RobotModel | None = None, **kwargs: Any) -> None:
        super().__init__("estimator", **kwargs)
        self.model = model if model is not None else RobotModel.load()
        context = {"cases": self.model.cases}
        values = declare(self, SCHEMA, context)  # descriptors from the schema; the values checked by it
        self.estimator = Estimator(self.model, settings_from_values(values, self.model))
        add_on_set_check(self, SCHEMA, self._apply_parameters, context)
        self._epoch = self.get_clock().now().nanoseconds // 1_000_000_000
        self.pair_by_stamp = bool(values["pair_by_stamp"])
        self._pending: dict[str, dict[int, Any]] = {"joint_states": {}, "imu": {}}
        self._last_pair_ns: int | None = None
        self._last_msg: RollingState | bytes | None = None  # the newest rolling_state as published
        self._state_msg = RollingState()
        # rolling_state as bytes patched into a template rclpy serialized, one per set of its strings
        # and validity (fivebar_ros/nodes/cdr.py: about 5 us against 25 us to fill and convert the message)
        self._state_bytes = RollingStateBytes().pack
        self.pair_counts = {"pairs": 0, "repeated": 0, "unmatched_dropped": 0}
        qos = PAIRED_SENSOR_QOS if self.pair_by_stamp else SENSOR_QOS
        self._pub = self.create_publisher(RollingState, "rolling_state", STATE_QOS,
                                          event_callbacks=roles.publisher_events())
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", roles.DIAGNOSTICS,
                                               event_callbacks=roles.publisher_events())
        # inputs' rate and stamp age (diagnostic_updater style): a sample at least every max_sample_gap
        self._inputs = {label: TopicStatus.within(self.estimator.settings.max_sample_gap, f"{label} ",
                                                  future=self.estimator.settings.future_tolerance)
                        for label in ("joint_states", "imu")}
        # floor -> base_link (REP 103, fivebar_ros.model.frames) per valid estimate, on /tf if available
        self.frames = PivotTracker(self.model.robot, self.model.cases)
        self._last_tf: Transform | None = None
        # without a /tf publisher the transform is computed when read (last_transform), and the
        # tracker is told only of case changes: (case, q) of the newest valid estimate, not applied yet
        self._tf_pending: tuple[str, list[float]] | None = None
        self._tf_pub = self.create_publisher(TFMessage, "/tf", TF_QOS, event_callbacks=roles.publisher_events()) if TFMessage is not None else None
        # serialized subscriptions, the few fields needed read from the bytes (fivebar_ros/nodes/cdr.py:
        # 2-8 us against rclpy's 22-47 us per message); _on_imu/_on_joint_state take messages (tests, tools)
        raw = cdr.ENABLED
        if self.pair_by_stamp:
            self.create_subscription(JointState, "joint_states",
                                     (lambda d: self._pair("joint_states", self._joint_bytes(d))) if raw
                                     else (lambda m: self._on_paired("joint_states", m)), qos, raw=raw)
            self.create_subscription(Imu, "imu/data_raw", (lambda d: self._pair("imu", self._imu_bytes(d))) if raw
                                     else (lambda m: self._on_paired("imu", m)), qos, raw=raw)
        else:
            self.create_subscription(JointState, "joint_states",
                                     (lambda d: self._joints(*self._joint_bytes(d))) if raw else self._on_joint_state,
                                     qos, raw=raw)
            self.create_subscription(Imu, "imu/data_raw", (lambda d: self._imu(*self._imu_bytes(d))) if raw
                                     else self._on_imu, qos, raw=raw)
        self.create_timer(DIAGNOSTICS_PERIOD, self._periodic_diagnostics)
        self.last_estimate: Estimate | None = None
        self._diag_key: tuple[Any, ...] | None = None
        self._reported = {"joint_rejected": 0, "imu_rejected": 0}
        self.get_logger().info(f"estimating in case {self.estimator.case.name}, phi0 "
                               f"{self.estimator.settings.phi0:.4g} rad; rest for "
                               f"{self.estimator.settings.bias.samples} gyro samples")

    # -- parameters --------------------------------------------------------------------------------
    def _apply_parameters(self, values: dict[str, Any], changes: dict[str, Any]) -> None:
        """An accepted set (the schema passed; :func:`settings_from_values` may still refuse it by
        raising): the new settings apply from the next sample, re-initialising if needed."""
        if all(name in NODE_PARAMETERS for name in changes):
            return
        settings = settings_from_values(values, self.model)
        self.estimator.update_settings(settings)
        for topic in self._inputs.values():
            topic.set_max_gap(settings.max_sample_gap, future=settings.future_tolerance)
        if any(name in changes for name in REINIT_PARAMETERS):
            self.estimator.reset(settings.initial_case, settings.phi0)
            self.frames.reset()  # the robot may have been moved: the floor's origin at the new pivot
            self._tf_pending = None
            self.get_logger().info(f"re-initialising in case {settings.initial_case} at phi0 {settings.phi0:.4g} rad "
                                   f"(robot must rest for {settings.bias.samples} gyro samples)")

    # -- inputs ------------------------------------------------------------------------------------
    def _now(self) -> float | None:
        """The node clock (s since the epoch), or None while it has no value (sim time before /clock)."""
        now_ns = self.get_clock().now().nanoseconds
        return None if now_ns == 0 else ns_to_sec(now_ns, self._epoch)

    # A sample is a plain tuple from here on: (stamp_ns, sec, nanosec, rate, accel) for the gyro,
    # (stamp_ns, sec, nanosec, names, positions, velocities) for the joints, from a message or its bytes.
    @staticmethod
    def _imu_sample(msg: Imu) -> tuple[Any, ...]:
        rate, acc = imu_to_sample(msg)
        st = msg.header.stamp
        return stamp_ns(st), st.sec, st.nanosec, rate, acc

    @staticmethod
    def _joint_sample(msg: JointState) -> tuple[Any, ...]:
        names, pos, vel, _eff = joint_state_to_arrays(msg)
        st = msg.header.stamp
        return stamp_ns(st), st.sec, st.nanosec, names, pos, vel

    def _imu_bytes(self, data: Any) -> tuple[Any, ...]:
        try:
            r = cdr.read_imu(data)
        except (ValueError, IndexError, TypeError, struct.error):
            r = None
        if r is None:  # another encapsulation (or bytes the reader cannot parse): rclpy's conversion
            return self._imu_sample(deserialize_message(data, Imu))
        sec, nsec, rate, acc = r
        return sec * NANO + nsec, sec, nsec, rate, acc

    def _joint_bytes(self, data: Any) -> tuple[Any, ...]:
        try:
            r = cdr.read_joint_state(data)
        except (ValueError, IndexError, TypeError, UnicodeDecodeError, struct.error):
            r = None
        if r is None:
            return self._joint_sample(deserialize_message(data, JointState))
        sec, nsec, names, pos, vel, _eff = r
        return sec * NANO + nsec, sec, nsec, names, pos, vel

    def _on_paired(self, which: str, msg: Any) -> None:
        """pair_by_stamp: keep the sample until the other input's sample of the same stamp is here."""
        self._pair(which, self._joint_sample(msg) if which == "joint_states" else self._imu_sample(msg))

    def _pair(self, which: str, sample: tuple[Any, ...]) -> None:
        key = sample[0]
        pending = self._pending[which]
        pending[key] = sample
        if len(pending) > PAIR_PENDING_MAX:
            del pending[min(pending)]
            self.pair_counts["unmatched_dropped"] += 1
        js, imu = self._pending["joint_states"].get(key), self._pending["imu"].get(key)
        if js is None or imu is None:
            return
        del self._pending["joint_states"][key], self._pending["imu"][key]
        last = self._last_pair_ns
        if last is not None and key <= last:
            if key == last and self._last_msg is not None:
                self.pair_counts["repeated"] += 1
                self._pub.publish(self._last_msg)  # the same answer to a re-sent sample
            return
        for d in self._pending.values():  # older unmatched samples can never pair now
            for k in [k for k in d if k < key]:
                del d[k]
                self.pair_counts["unmatched_dropped"] += 1
        self._last_pair_ns = key
        self.pair_counts["pairs"] += 1
        self._imu(*imu)
        self._joints(*js)

    def _on_imu(self, msg: Imu) -> None:
        self._imu(*self._imu_sample(msg))

    def _on_joint_state(self, msg: JointState) -> None:
        self._joints(*self._joint_sample(msg))

    def _imu(self, t_ns: int, sec: int, nsec: int, rate: float, acc: Any) -> None:
        now_ns = self.get_clock().now().nanoseconds  # one clock read per sample (the rate check and now)
        self._inputs["imu"].tick(t_ns, now_ns)
        self.estimator.on_gyro(float(sec - self._epoch) + nsec * 1e-9, rate, acc,
                               now=None if now_ns == 0 else ns_to_sec(now_ns, self._epoch))

    def _joints(self, t_ns: int, sec: int, nsec: int, names: Any, pos: Any, vel: Any) -> None:
        now_ns = self.get_clock().now().nanoseconds
        est = self.estimator.on_joints(float(sec - self._epoch) + nsec * 1e-9, names, pos, vel if vel is not None and len(vel) else None,
                                       now=None if now_ns == 0 else ns_to_sec(now_ns, self._epoch))
        self.last_estimate = est
        # its stamp is the joint sample's, unchanged; the bytes (or the one preallocated message,
        # refilled) are also the answer to a re-sent sample
        msg = self._state_msg
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = sec, nsec
        data = self._state_bytes(est, sec, nsec) if cdr.ENABLED else None
        self._last_msg = data if data is not None else estimate_to_rolling_state(est, stamp, into=msg)
        self._pub.publish(self._last_msg)
        self._inputs["joint_states"].tick(t_ns, now_ns)
        if est.valid:
            self._publish_tf(est, stamp)
        key = (est.valid, est.failed_input, self.estimator.status().phase, est.contact_case)
        if key != self._diag_key:
            if est.valid and self._diag_key is not None and not self._diag_key[0]:
                self.get_logger().info(f"estimate valid (case {est.contact_case})")
            elif not est.valid:
                self.get_logger().warn(f"estimate invalid: {est.reason}", throttle_duration_sec=1.0)
            self._diag_key = key
            self.publish_diagnostics()

    # -- diagnostics -------------------------------------------------------------------------------
    def diagnostics(self) -> DiagnosticArray:
        """One status per input and one for the estimate; the failing input is ERROR."""
        st = self.estimator.status()
        est = self.last_estimate
        failed = "" if est is None or est.valid else est.failed_input
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        node, hardware_id = self.get_name(), self.get_fully_qualified_name()  # software only: the node

        def status(label: str, level: bytes, message: str, values: dict[str, Any]) -> DiagnosticStatus:
            if label in self._inputs:  # the input's rate and stamp-age checks (newest periodic report)
                lvl, message, values = merge_checks((level[0], message, {k: str(v) for k, v in values.items()}),
                                                    self._inputs[label].last)
                level = bytes([lvl])
            return DiagnosticStatus(level=level, name=status_name(node, label), message=message,
                                    hardware_id=hardware_id,
                                    values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

        for label, count_key in (("joint_states", "joint_rejected"), ("imu", "imu_rejected")):
            new_rejects = st.counts[count_key] - self._reported[count_key]
            self._reported[count_key] = st.counts[count_key]
            latched = label == "imu" and st.latched
            if failed == label or latched:
                level, message = DiagnosticStatus.ERROR, (st.latched if latched else est.reason)  # type: ignore[union-attr]
            elif new_rejects:
                level, message = DiagnosticStatus.WARN, f"{new_rejects} samples rejected: {st.last_problem[label]}"
            else:
                level, message = DiagnosticStatus.OK, "ok"
            prefix = "joint" if label == "joint_states" else "imu"
            arr.status.append(status(label, level, message, {
                "samples": st.counts[f"{prefix}_samples"], "rejected": st.counts[count_key],
                "last_problem": st.last_problem[label]}))
        if est is None:
            level, message = DiagnosticStatus.WARN, "no joint sample yet"
        elif est.valid:
            level, message = DiagnosticStatus.OK, f"valid, case {est.contact_case}"
        elif failed == "init":
            level, message = DiagnosticStatus.WARN, est.reason
        else:
            level, message = DiagnosticStatus.ERROR, est.reason
        arr.status.append(status("estimate", level, message, {
            "phase": st.phase, "contact_case": st.contact_case, "gyro_bias_rad_s": f"{st.bias:.6g}",
            "bias_window": st.bias_window, "failed_input": failed, "landings": st.counts["landings"],
            "invalid_estimates": st.counts["estimates_invalid"],
            **({f"pair_{k}": v for k, v in self.pair_counts.items()} if self.pair_by_stamp else {}),
            "closure_residual_m": "nan" if est is None else f"{est.closure_residual:.3g}",
            "pivot_x_m": f"{self.frames.pivot_x:.4f}", "contact_case_changes": self.frames.case_changes,
            "tf": "floor -> base_link on /tf" if self._tf_pub is not None else "off (tf2_msgs not importable)"}))
        return arr

    def _periodic_diagnostics(self) -> None:
        """The timer's report: advance the inputs' rate windows, then publish (on-change reports
        between two of these reuse the newest rate checks)."""
        now_ns = self.get_clock().now().nanoseconds
        for topic in self._inputs.values():
            topic.update(now_ns)
        self.publish_diagnostics()

    def _publish_tf(self, est: Estimate, stamp: Any) -> None:
        """floor -> base_link of a valid estimate (fivebar_ros.model.frames), stamped as its joint sample.

        Without a /tf publisher (no tf2_msgs) nothing is published, so the transform (about 30 us) is
        computed only when :attr:`last_transform` is read; the pivot tracker still sees every case
        change with the old case's last state, which is all its pivot position depends on."""
        q = [*est.theta, est.phi]
        if self._tf_pub is None:
            pending = self._tf_pending
            if pending is not None and pending[0] != est.contact_case:
                self.frames.update(*pending)  # the old case's last state: where the new pivot is
                self._last_tf = self.frames.update(est.contact_case, q)
                self._tf_pending = None
            else:
                self._tf_pending = (est.contact_case, q)
            return
        tf = self._last_tf = self.frames.update(est.contact_case, q)
        if tf is None:
            return
        self._tf_pub.publish(TFMessage(transforms=[transform_stamped(tf, stamp)]))

    @property
    def last_transform(self) -> Transform | None:
        """floor -> base_link of the newest valid estimate (REP 103), or None before one."""
        if self._tf_pending is not None:
            self._last_tf = self.frames.update(*self._tf_pending)
            self._tf_pending = None
        return self._last_tf

    def publish_diagnostics(self) -> None:
        """Publish :meth:`diagnostics` on ``/diagnostics``."""
        self._diag_pub.publish(self.diagnostics())


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/estimator`` (``ros2 run fivebar_ros estimator``):
    :func:`fivebar_ros.nodes.run.run_node` (exit status 1 on bad parameters)."""
    run_node(EstimatorNode, "estimator", args)
