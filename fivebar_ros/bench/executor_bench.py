"""Benchmark: CPU per node process under each rclpy executor, beside a bare relay; composition.

Every figure is a process' CPU time (user + system, /proc) over ``--seconds`` s of wall clock, as a
fraction of one core, with its inputs published by a feeder in another process (not counted):

1. the reference: a bare relay (subscribe JointState, republish it) at 1 kHz, per executor, and its
   CPU per message (us);
2. the estimator alone (``ros2 run fivebar_ros estimator``) on joint_states + imu/data_raw at 500 Hz
   each (the paper's start pose at rest, so that the estimate is valid after the bias window);
3. the controller alone (``controller``, autostart, trigger timer) at 500 Hz and 1 kHz on
   rolling_state at 499 Hz (the paper's initial state);
4. the estimator -> controller chain on the same sensor stream at 500 Hz: separate processes
   (``estimator`` + ``controller``) against one process (``estimator_controller``, one executor).

``conversions`` also prints the per-message cost of rclpy's message conversion against the nodes'
serialized I/O (fivebar_ros/nodes/cdr.py). ``FIVEBAR_CDR=0`` in the environment makes the nodes use
rclpy's conversion (the A/B switch of that change).

Executors: ``single`` (SingleThreadedExecutor) and ``events`` (rclpy.experimental EventsExecutor),
each node's read-only ``executor`` parameter (fivebar_ros/nodes/run.py). The load average before each
run is printed: other jobs on this 2-core machine show up in it and in the figures.

No assertions: it prints. Run ``python -m fivebar_ros.bench.executor_bench [--seconds 5]
[--executors single events] [--only relay,estimator,controller,chain] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from typing import Any

from fivebar_ros.bench import harness

#: a feeder for another process: argv[1] mode (relay | sensors | state), argv[2] rate (Hz); runs
#: until stdin closes, then prints its ticks per second (the rate it reached on this machine) and,
#: in relay mode, the relayed messages per second
FEEDER = r"""
import math, sys, threading, time
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState
from fivebar_ros.msg import RollingState

mode, rate = sys.argv[1], float(sys.argv[2])
rclpy.init()
node = rclpy.create_node("bench_feeder")
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
clock = node.get_clock()
got = [0]
ticks = [0]
if mode == "relay":
    pub = node.create_publisher(JointState, "relay_in", qos)
    node.create_subscription(JointState, "relay_out", lambda m: got.__setitem__(0, got[0] + 1), qos)
    js = JointState(name=["a", "b", "c", "d"], position=[0.1] * 4, velocity=[0.2] * 4, effort=[0.0] * 4)
    def tick():
        js.header.stamp = clock.now().to_msg()
        pub.publish(js)
elif mode == "sensors":
    from fivebar_ros.model.dynamics import RobotModel
    model = RobotModel.load()
    q = np.radians([288.0, 108.0, 72.0, 72.0, 0.0])
    x = model.case("A").to_physical(q)
    pub_js = node.create_publisher(JointState, "joint_states", qos)
    pub_imu = node.create_publisher(Imu, "imu/data_raw", qos)
    js = JointState(name=list(model.robot.encoder_joints), position=[float(v) for v in x[:4]],
                    velocity=[0.0] * 4, effort=[0.0] * 4)
    imu = Imu()
    imu.header.frame_id = "base_link"
    imu.orientation_covariance[0] = -1.0
    imu.linear_acceleration_covariance[0] = -1.0
    def tick():
        stamp = clock.now().to_msg()
        imu.header.stamp = stamp
        js.header.stamp = stamp
        pub_imu.publish(imu)
        pub_js.publish(js)
else:
    pub = node.create_publisher(RollingState, "rolling_state", qos)
    msg = RollingState(valid=True, contact_case="A", floor_link="link1", pivot_joint="left_base_joint")
    msg.theta = [math.radians(a) for a in (288.0, 108.0, 72.0, 72.0)]
    msg.phi, msg.phi_dot = math.radians(20.0), math.radians(68.0)
    def tick():
        msg.header.stamp = clock.now().to_msg()
        pub.publish(msg)
def counted():
    ticks[0] += 1
    tick()
node.create_timer(1.0 / rate, counted)
t0 = time.monotonic()
ex = SingleThreadedExecutor()
ex.add_node(node)
stop = threading.Event()
def spin():
    while not stop.is_set():
        ex.spin_once(timeout_sec=0.1)
th = threading.Thread(target=spin)
th.start()
sys.stdin.read()
stop.set()
th.join()
wall = time.monotonic() - t0
print(ticks[0] / wall, got[0] / wall, flush=True)
"""

#: the bare relay for another process: argv[1] executor kind
RELAY = r"""
import sys
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from fivebar_ros.nodes.run import make_executor, spin

rclpy.init()
node = rclpy.create_node("bench_relay")
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(JointState, "relay_out", qos)
node.create_subscription(JointState, "relay_in", pub.publish, qos)
ex = make_executor(sys.argv[1])
ex.add_node(node)
try:
    spin(ex)
except KeyboardInterrupt:
    pass
"""


class Procs:
    """Child processes of one measurement (each in a process group of its own; SIGINT then kill at exit)."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, cmd: list[str], stdin: bool = False) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(cmd, env=self.env, stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                             stdout=subprocess.PIPE if stdin else subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True, cwd="/")
        self.procs.append(p)
        return p

    def close(self) -> None:
        import signal

        for p in self.procs:
            if p.poll() is None:
                if p.stdin is not None:
                    p.stdin.close()
                else:
                    p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def node_cmd(executable: str, executor: str, params: dict[str, Any]) -> list[str]:
    """``lib/fivebar_ros/<executable> --ros-args --params-file config/params.yaml -p ...``."""
    from fivebar_ros.resources import config_dir, node_executable
    from fivebar_ros.trial.runner import ros_value

    cmd = [str(node_executable(executable)), "--ros-args", "--params-file", str(config_dir() / "params.yaml"),
           "-p", f"executor:={executor}"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={ros_value(v)}"]
    return cmd


def cpu_window(env: dict[str, str], feeder: tuple[str, float], nodes: list[list[str]], warmup: float,
               seconds: float) -> tuple[list[float], tuple[float, float]]:
    """Start the feeder and ``nodes`` (commands), wait ``warmup`` s, measure ``seconds`` s; returns each
    node process' CPU (cores; NaN for one that ended) and the feeder's (tick rate, relayed rate) in Hz."""
    procs = Procs(env)
    try:
        ps = [procs.start(c) for c in nodes]
        time.sleep(1.0)  # the nodes first: the feeder's first samples find their subscriptions
        fd = procs.start([sys.executable, "-c", FEEDER, feeder[0], str(feeder[1])], stdin=True)
        time.sleep(warmup)
        meter = harness.CpuMeter({str(i): p.pid for i, p in enumerate(ps)}).start()
        time.sleep(seconds)
        cores = meter.stop()
        assert fd.stdin is not None and fd.stdout is not None
        fd.stdin.close()
        try:
            tick_hz, relayed_hz = (float(v) for v in fd.stdout.read().decode().split())
        except ValueError:
            tick_hz = relayed_hz = float("nan")
        return [float("nan") if c is None else c for c in cores.values()], (tick_hz, relayed_hz)
    finally:
        procs.close()


def conversions(n: int = 20000) -> list[tuple[str, float, float]]:
    """(what, us per message built new, us refilling the node's preallocated one) for the node shells'
    per-message conversions (fivebar_ros/nodes/driver_interface.py, convert.py)."""
    import numpy as np
    from builtin_interfaces.msg import Time

    from fivebar_ros.can.driver_core import GyroSample, JointSample
    from fivebar_ros.estimation.estimator import Estimate
    from fivebar_ros.nodes.convert import estimate_to_rolling_state
    from fivebar_ros.nodes.driver_interface import SensorMessages, imu_msg, joint_state_msg

    def us(fn: Any) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n * 1e6

    js = JointSample(("a", "b", "c", "d"), (0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (0.5, 0.6, 0.0, 0.0), 123456789)
    gy = GyroSample("base_link", 0.5, False, 123456789, (1e3, 0.0, 0.0, 0.0, 1e3, 0.0, 0.0, 0.0, 1e-6))
    est = Estimate(stamp=0.0, valid=True, reason="", contact_case="A", floor_link="link1",
                   pivot_joint="left_base_joint", phi=0.3, phi_dot=1.0, phi_g=1.3, phi_g_dot=1.0,
                   cog=np.array([0.1, 0.2]), cog_dot=np.array([0.0, 0.1]),
                   theta=np.radians([288.0, 108.0, 72.0, 72.0]), theta_dot=np.zeros(4), closure_residual=1e-12)
    msgs = SensorMessages()
    out = [("JointState from a joint sample", us(lambda: joint_state_msg(js)), us(lambda: msgs.joint_state(js))),
           ("Imu from a gyro sample", us(lambda: imu_msg(gy)), us(lambda: msgs.imu(gy)))]
    from fivebar_ros.msg import RollingState

    stamp, into = Time(sec=1, nanosec=2), RollingState()
    out.append(("RollingState from an estimate", us(lambda: estimate_to_rolling_state(est, stamp)),
                us(lambda: estimate_to_rolling_state(est, stamp, into=into))))
    return out


def serialized(n: int = 20000) -> list[tuple[str, float, float]]:
    """(what, us with rclpy's message conversion, us with fivebar_ros/nodes/cdr.py) per message: a
    received message taken apart (what a subscription's take costs in Python) and a published one
    serialized (what ``publish`` converts), the nodes' hot paths."""
    import math

    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Imu, JointState

    from fivebar_ros.msg import RollingState
    from fivebar_ros.nodes import cdr

    def us(fn: Any) -> float:
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(n // 3):
                fn()
            best = min(best, (time.perf_counter() - t0) / (n // 3) * 1e6)
        return best

    names = ["left_base_joint", "left_motor_joint", "right_base_joint", "right_motor_joint"]
    js = JointState(name=names, position=[0.1] * 4, velocity=[0.2] * 4, effort=[0.0] * 4)
    imu = Imu()
    imu.header.frame_id = "base_link"
    imu.orientation_covariance[0] = imu.linear_acceleration_covariance[0] = -1.0
    rs = RollingState(valid=True, contact_case="A", floor_link="link1", pivot_joint="left_base_joint")
    b_js, b_imu, b_rs = serialize_message(js), serialize_message(imu), serialize_message(rs)
    cmd = JointState(name=names[1::2], effort=[0.5, -0.5])
    def fill(m: JointState) -> None:
        m.name, m.effort = names[1::2], [0.0, 0.0]

    tpl = cdr.Template(JointState, fill, ["effort"])
    return [("JointState received", us(lambda: deserialize_message(b_js, JointState)),
             us(lambda: cdr.read_joint_state(b_js))),
            ("Imu received", us(lambda: deserialize_message(b_imu, Imu)), us(lambda: cdr.read_imu(b_imu))),
            ("RollingState received", us(lambda: deserialize_message(b_rs, RollingState)),
             us(lambda: cdr.read_rolling_state(b_rs))),
            ("effort_command published", us(lambda: serialize_message(cmd)), us(lambda: tpl.pack(1, 2, (0.5, -0.5))))]


NAME = "executor_bench"


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's flags."""
    p = harness.parser(NAME, __doc__)
    p.add_argument("--seconds", type=harness.positive(float), default=5.0,
                   help="s measured per run (default %(default)s)")
    p.add_argument("--warmup", type=float, default=2.5, help="s before measuring (default %(default)s; the "
                                                            "estimator's bias window is 1 s at 500 Hz)")
    p.add_argument("--executors", nargs="+", default=["single", "events"], choices=("single", "events"))
    p.add_argument("--only", default="conversions,relay,estimator,controller,chain",
                   help="comma-separated parts (default %(default)s)")
    return p


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Print the figures; return them (CPU in cores, costs in us per message)."""
    parts = set(args.only.split(","))
    from fivebar_ros.trial.runner import suite_env, unique_domain_id

    env = suite_env(unique_domain_id())
    print(f"CPU per node process (fraction of one core, /proc, {args.seconds:g} s each), inputs from a feeder "
          f"process; {os.cpu_count()} cores")
    out: dict[str, Any] = {"conversions": [], "serialized": [], "runs": []}

    def load() -> str:
        return f"(load {os.getloadavg()[0]:.2f})"

    if "conversions" in parts:
        for what, new, refill in conversions():
            print(f"  {what}: {new:.2f} us new, {refill:.2f} us refilling the preallocated message "
                  f"({new - refill:+.2f} us saved per message)", flush=True)
            out["conversions"].append({"what": what, "new_us": new, "refill_us": refill})
        for what, conv, raw in serialized():
            print(f"  {what}: {conv:.2f} us with rclpy's message conversion, {raw:.2f} us serialized "
                  f"(fivebar_ros/nodes/cdr.py; {conv - raw:+.2f} us saved per message)", flush=True)
            out["serialized"].append({"what": what, "rclpy_us": conv, "cdr_us": raw})
    for ex in args.executors:
        out["runs"] += _executor_runs(env, ex, parts, args.warmup, args.seconds, load)
    return out


def _executor_runs(env: dict[str, str], ex: str, parts: set[str], warmup: float, seconds: float,
                   load: Any) -> list[dict[str, Any]]:
    """The CPU runs of one executor kind (printed); their figures."""
    runs: list[dict[str, Any]] = []
    if "relay" in parts:
        (c,), (_, relayed) = cpu_window(env, ("relay", 1000.0), [[sys.executable, "-c", RELAY, ex]], 1.0, seconds)
        per = c / relayed * 1e6 if relayed else float("nan")
        print(f"  [{ex:6}] bare relay 1 kHz JointState: {c:.3f} core, {per:.0f} us CPU per message "
              f"({relayed:.0f} Hz relayed) {load()}", flush=True)
        runs.append({"executor": ex, "run": "bare relay 1 kHz", "cores": c, "us_per_message": per,
                     "relayed_hz": relayed})
    if "estimator" in parts:
        (c,), (hz, _) = cpu_window(env, ("sensors", 500.0), [node_cmd("estimator", ex, {})], warmup, seconds)
        print(f"  [{ex:6}] estimator alone, 500 Hz joints + 500 Hz gyro: {c:.3f} core (inputs at {hz:.0f} Hz "
              f"each) {load()}", flush=True)
        runs.append({"executor": ex, "run": "estimator alone 500 Hz", "cores": c, "input_hz": hz})
    # start_rate 0: the law runs every cycle although the inputs show a robot at rest (the cost measured)
    if "controller" in parts:
        for rate in (500.0, 1000.0):
            (c,), (hz, _) = cpu_window(env, ("state", 499.0),
                                       [node_cmd("controller", ex, {"autostart": True, "rate_hz": rate,
                                                                    "start_rate": 0.0})],
                                       1.5, seconds)
            print(f"  [{ex:6}] controller alone at {rate:g} Hz: {c:.3f} core (rolling_state at {hz:.0f} Hz) "
                  f"{load()}", flush=True)
            runs.append({"executor": ex, "run": f"controller alone {rate:g} Hz", "cores": c, "input_hz": hz})
    if "chain" in parts:
        sep, (hz1, _) = cpu_window(env, ("sensors", 500.0), [node_cmd("estimator", ex, {}),
                                                             node_cmd("controller", ex, {"autostart": True,
                                                                                         "start_rate": 0.0})],
                                   warmup, seconds)
        (comp,), (hz2, _) = cpu_window(env, ("sensors", 500.0),
                                       [node_cmd("estimator_controller", ex, {"controller:autostart": True,
                                                                                  "controller:start_rate": 0.0})],
                                       warmup, seconds)
        print(f"  [{ex:6}] estimator -> controller at 500 Hz: separate {sep[0]:.3f} + {sep[1]:.3f} = "
              f"{sum(sep):.3f} core (inputs {hz1:.0f} Hz); composed (one process) {comp:.3f} core (inputs "
              f"{hz2:.0f} Hz) {load()}", flush=True)
        runs.append({"executor": ex, "run": "estimator -> controller 500 Hz", "separate_cores": sep,
                     "composed_cores": comp, "input_hz": [hz1, hz2]})
    return runs


def main(argv: list[str] | None = None) -> int:
    """Print the figures (and with ``--json PATH`` write them)."""
    return harness.run(NAME, build_parser(), measure, argv)


if __name__ == "__main__":
    raise SystemExit(main())
