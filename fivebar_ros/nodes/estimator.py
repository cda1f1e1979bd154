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
  (``estimator: joint_states``, ``estimator: imu``) and one for the estimate.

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

Parameters (each with a descriptor and range; every set is validated and a rejected set changes
nothing): ``contact_case``, ``phi0``, ``bias_samples`` and ``gyro_bias`` re-initialise the estimator
when set (the robot must then rest at ``phi0`` for ``bias_samples`` gyro samples); the others
apply from the next sample.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState

from fivebar_ros.nodes.shutdown import is_shutdown_race
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import FivebarError
from fivebar_ros.estimation.estimator import BiasSettings, Estimate, Estimator, EstimatorSettings
from fivebar_ros.msg import RollingState
from fivebar_ros.nodes.convert import (
    estimate_to_rolling_state,
    imu_to_sample,
    joint_state_to_arrays,
    ns_to_sec,
    stamp_ns,
    stamp_to_sec,
)

#: reliable keep-last 10: the profile of every publisher of the suite
STATE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10,
                       durability=DurabilityPolicy.VOLATILE)
#: sensor inputs: best-effort keep-last 10 (matches reliable and best-effort writers)
SENSOR_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=10,
                        durability=DurabilityPolicy.VOLATILE)
#: sensor inputs with pair_by_stamp: reliable keep-last 10 (lockstep: one sample in flight, none lost)
PAIRED_SENSOR_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10,
                               durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_PERIOD = 1.0  # s
#: parameters whose change re-initialises the estimator (bias window at rest)
REINIT_PARAMETERS = ("contact_case", "phi0", "bias_samples", "gyro_bias")

_D = EstimatorSettings()


def _float_range(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]


#: name -> (default, descriptor fields); ranges in SI units
PARAMETERS: dict[str, tuple[Any, dict[str, Any]]] = {
    "contact_case": ("A", dict(type=ParameterType.PARAMETER_STRING,
                               description="contact case at start (config/cases.yaml), e.g. A; setting it re-initialises")),
    "phi0": (_D.phi0, dict(type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(-math.pi, math.pi),
                           description="rad, phi of the resting robot at start (0: flat on its floor link); "
                                       "setting it re-initialises")),
    "closure_tolerance": (_D.closure_tolerance, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(1e-6, 0.1),
        description="m, largest measured loop-closure residual of the encoder angles still valid")),
    "max_sample_gap": (_D.max_sample_gap, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(1e-4, 1.0),
        description="s, largest gap between samples of one input, and the largest gyro extrapolation")),
    "gyro_saturation": (_D.gyro_saturation, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(0.01, 200.0),
        description="rad/s, gyro full scale; |rate| at or above it loses phi until re-initialised")),
    "bias_samples": (_D.bias.samples, dict(
        type=ParameterType.PARAMETER_INTEGER, integer_range=[IntegerRange(from_value=0, to_value=1_000_000, step=1)],
        description="gyro samples averaged at rest for the bias (0: use gyro_bias); setting it re-initialises")),
    "gyro_bias": (_D.bias.fixed, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(-1.0, 1.0),
        description="rad/s, gyro bias used when bias_samples is 0; setting it re-initialises")),
    "accel_gain": (_D.accel_gain, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(0.0, 100.0),
        description="1/s, complementary-filter crossover of the accelerometer tilt (0: gyro only)")),
    "accel_gate": (_D.accel_gate, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(1e-3, 10.0),
        description="m/s^2, fuse the accelerometer only when | |f| - g | is at most this")),
    "encoder_weights": (list(_D.encoder_weights), dict(
        type=ParameterType.PARAMETER_DOUBLE_ARRAY,
        description="4 positive inverse variances (left_base, left_motor, right_base, right_motor) "
                    "of the closure projection")),
    "future_tolerance": (_D.future_tolerance, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(0.0, 10.0),
        description="s, a stamp later than the node's clock plus this is rejected")),
    "landing_tolerance": (_D.landing_tolerance, dict(
        type=ParameterType.PARAMETER_DOUBLE, floating_point_range=_float_range(0.0, 0.05),
        description="m, height of the far end of model link 2 at which the landing is declared")),
    "velocity_window": (_D.velocity_window, dict(
        type=ParameterType.PARAMETER_INTEGER, integer_range=[IntegerRange(from_value=3, to_value=1000, step=1)],
        description="samples of the position differentiator used when joint_states has no velocities")),
    "pair_by_stamp": (False, dict(
        type=ParameterType.PARAMETER_BOOL, read_only=True,
        description="process joint_states and imu samples of equal stamp together (sim-time lockstep: "
                    "deterministic; a repeated stamp re-publishes its estimate). Read at start.")),
}
#: parameters of the node itself, not of the estimator's maths
NODE_PARAMETERS = ("pair_by_stamp",)
#: unmatched samples kept per input while waiting for the other input of the same stamp
PAIR_PENDING_MAX = 50


def settings_from_values(values: dict[str, Any], model: RobotModel) -> EstimatorSettings:
    """Node parameter values -> validated :class:`EstimatorSettings` (raises FivebarError/TypeError)."""
    bias = BiasSettings(samples=int(values["bias_samples"]), fixed=float(values["gyro_bias"]))
    return EstimatorSettings(
        initial_case=str(values["contact_case"]), phi0=float(values["phi0"]), bias=bias,
        encoder_weights=tuple(float(v) for v in values["encoder_weights"]),  # type: ignore[arg-type]
        closure_tolerance=float(values["closure_tolerance"]), max_sample_gap=float(values["max_sample_gap"]),
        gyro_saturation=float(values["gyro_saturation"]), accel_gain=float(values["accel_gain"]),
        accel_gate=float(values["accel_gate"]), future_tolerance=float(values["future_tolerance"]),
        landing_tolerance=float(values["landing_tolerance"]), velocity_window=int(values["velocity_window"]),
    ).validate(model)


class EstimatorNode(Node):
    """The estimator as a ROS 2 node (module docstring). ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, model: RobotModel | None = None, **kwargs: Any) -> None:
        super().__init__("estimator", **kwargs)
        self.model = model if model is not None else RobotModel.load()
        for name, (default, fields) in PARAMETERS.items():
            extra = ""
            if name == "contact_case":
                extra = f"one of {sorted(self.model.cases)}"
            self.declare_parameter(name, default, ParameterDescriptor(name=name, additional_constraints=extra,
                                                                      **fields))
        self.estimator = Estimator(self.model, settings_from_values(self._values(), self.model))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._epoch = self.get_clock().now().nanoseconds // 1_000_000_000
        self.pair_by_stamp = bool(self.get_parameter("pair_by_stamp").value)
        self._pending: dict[str, dict[int, Any]] = {"joint_states": {}, "imu": {}}
        self._last_pair_ns: int | None = None
        self._last_msg: RollingState | None = None
        self.pair_counts = {"pairs": 0, "repeated": 0, "unmatched_dropped": 0}
        qos = PAIRED_SENSOR_QOS if self.pair_by_stamp else SENSOR_QOS
        self._pub = self.create_publisher(RollingState, "rolling_state", STATE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        if self.pair_by_stamp:
            self.create_subscription(JointState, "joint_states", lambda m: self._on_paired("joint_states", m), qos)
            self.create_subscription(Imu, "imu/data_raw", lambda m: self._on_paired("imu", m), qos)
        else:
            self.create_subscription(JointState, "joint_states", self._on_joint_state, qos)
            self.create_subscription(Imu, "imu/data_raw", self._on_imu, qos)
        self.create_timer(DIAGNOSTICS_PERIOD, self.publish_diagnostics)
        self.last_estimate: Estimate | None = None
        self._diag_key: tuple[Any, ...] | None = None
        self._reported = {"joint_rejected": 0, "imu_rejected": 0}
        self.get_logger().info(f"estimating in case {self.estimator.case.name}, phi0 "
                               f"{self.estimator.settings.phi0:.4g} rad; rest for "
                               f"{self.estimator.settings.bias.samples} gyro samples")

    # -- parameters --------------------------------------------------------------------------------
    def _values(self, changes: dict[str, Any] | None = None) -> dict[str, Any]:
        values = {name: self.get_parameter(name).value for name in PARAMETERS if name not in NODE_PARAMETERS}
        values.update(changes or {})
        return values

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate the whole new parameter set; apply it only if every value is acceptable."""
        changes = {p.name: p.value for p in params if p.name in PARAMETERS and p.name not in NODE_PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            settings = settings_from_values(self._values(changes), self.model)
        except (FivebarError, TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.estimator.update_settings(settings)
        if any(name in changes for name in REINIT_PARAMETERS):
            self.estimator.reset(settings.initial_case, settings.phi0)
            self.get_logger().info(f"re-initialising in case {settings.initial_case} at phi0 {settings.phi0:.4g} rad "
                                   f"(robot must rest for {settings.bias.samples} gyro samples)")
        return SetParametersResult(successful=True)

    # -- inputs ------------------------------------------------------------------------------------
    def _now(self) -> float | None:
        """The node clock (s since the epoch), or None while it has no value (sim time before /clock)."""
        now_ns = self.get_clock().now().nanoseconds
        return None if now_ns == 0 else ns_to_sec(now_ns, self._epoch)

    def _on_paired(self, which: str, msg: Any) -> None:
        """pair_by_stamp: keep the sample until the other input's sample of the same stamp is here."""
        key = stamp_ns(msg.header.stamp)
        pending = self._pending[which]
        pending[key] = msg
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
        self._on_imu(imu)
        self._on_joint_state(js)

    def _on_imu(self, msg: Imu) -> None:
        rate, acc = imu_to_sample(msg)
        self.estimator.on_gyro(stamp_to_sec(msg.header.stamp, self._epoch), rate, acc, now=self._now())

    def _on_joint_state(self, msg: JointState) -> None:
        names, pos, vel, _eff = joint_state_to_arrays(msg)
        est = self.estimator.on_joints(stamp_to_sec(msg.header.stamp, self._epoch), names, pos, vel, now=self._now())
        self.last_estimate = est
        self._last_msg = estimate_to_rolling_state(est, msg.header.stamp)
        self._pub.publish(self._last_msg)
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
        name = self.get_fully_qualified_name()

        def status(label: str, level: bytes, message: str, values: dict[str, Any]) -> DiagnosticStatus:
            return DiagnosticStatus(level=level, name=f"{name}: {label}", message=message, hardware_id="fivebar",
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
            "closure_residual_m": "nan" if est is None else f"{est.closure_residual:.3g}"}))
        return arr

    def publish_diagnostics(self) -> None:
        """Publish :meth:`diagnostics` on ``/diagnostics``."""
        self._diag_pub.publish(self.diagnostics())


def main(args: list[str] | None = None) -> None:
    """Entry point of ``lib/fivebar_ros/estimator`` (``ros2 run fivebar_ros estimator``)."""
    rclpy.init(args=args)
    node = None
    failed = False
    try:
        node = EstimatorNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (RCLError, RuntimeError):
        if not is_shutdown_race():  # fivebar_ros/nodes/shutdown.py: a signal's shutdown in progress
            raise
    except (FivebarError, InvalidParameterValueException) as exc:  # bad parameters or config: no traceback
        print(f"estimator: {exc}", file=sys.stderr)
        failed = True
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if failed:
        sys.exit(1)
