"""Driver benchmark (issue 5): frames decoded and published per second, frame -> joint_states latency.

The real :class:`fivebar_ros.nodes.driver.DriverNode` runs in this process against a
:class:`fivebar_ros.sim.emulator.RobotEmulator` on a python-can ``virtual`` bus (DDS on localhost), as in
test/test_driver_node.py. Printed, per emulator streaming rate:

- the bus's own frame rate (every frame the emulator sent or received: feedback, gyro, heartbeats,
  the driver's torque frames), the frames per second the driver decoded (DriverCore.on_frame), and
  the joint_states / imu messages per second it published;
- the latency from a feedback frame's arrival (``recv`` returned in the reader thread; the stamp of
  the joint_states message) to the return of its ``publish``, median and p99; from the frame's send
  on the virtual bus (its timestamp) to the same point; and to the subscriber's callback in another
  node of this process (adds DDS and an executor), median and p99.

Plus the decode cost alone, without ROS or a bus (DriverCore.on_frame on pre-encoded frames).
The driver's control rate stays 500 Hz (its watchdog ticks answer with actuator feedback); above
500 Hz the encoders and the gyro stream faster than the actuators reply, so joint_states stays
near 500 Hz while the decoded frame rate grows. Figures, never assertions.

Run: ``python -m fivebar_ros.bench.driver_bench [--seconds 4] [--rates 500 1000 2000]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
import uuid
from collections.abc import Sequence

import numpy as np

from fivebar_ros.can.dbc_codec import DbcCodec, GyroRate, JointFeedback
from fivebar_ros.can.devices import load_device_table
from fivebar_ros.can.driver_core import DriverCore
from fivebar_ros.sim.emulator import RobotEmulator


def _pct(values: Sequence[float], p: float) -> float:
    return float(np.percentile(values, p)) if len(values) else float("nan")


def decode_cost(n: int = 20000) -> float:
    """us per frame for DriverCore.on_frame (with complete_sample / gyro_sample per set of 5)."""
    table = load_device_table()
    codec = DbcCodec.load()
    core = DriverCore(table, codec)
    frames = [codec.encode(fid, JointFeedback(0.1 * i, 0.2, 0.3 if fid < 0x103 else None, False, 0, True, False))
              for i, fid in enumerate((0x101, 0x102, 0x103, 0x104))]
    frames.append(codec.encode(0x125, GyroRate(0.5)))
    t0 = time.perf_counter()
    for k in range(n):
        msg = frames[k % len(frames)]
        core.on_frame(msg, k)
        if k % len(frames) == len(frames) - 1:
            core.complete_sample()
            core.gyro_sample()
    return (time.perf_counter() - t0) / n * 1e6


def message_cost(n: int = 5000) -> float:
    """us to build one sensor_msgs/JointState from a JointSample (the node's joint_state_msg)."""
    from fivebar_ros.can.driver_core import JointSample
    from fivebar_ros.nodes.driver import joint_state_msg

    sample = JointSample(("a", "b", "c", "d"), (0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (0.5, 0.6, float("nan"), float("nan")), 1)
    t0 = time.perf_counter()
    for _ in range(n):
        joint_state_msg(sample)
    return (time.perf_counter() - t0) / n * 1e6


def run_rate(rate_hz: float, seconds: float) -> dict[str, float]:
    """One run with the emulator streaming at ``rate_hz``; returns the figures."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from fivebar_ros.nodes.driver import SENSOR_QOS, DriverNode

    channel = f"fivebar-bench-{uuid.uuid4().hex}"
    ns = f"/bench_{uuid.uuid4().hex[:8]}"
    emu = RobotEmulator(channel, hold=True, rate_hz=rate_hz).start()
    node = DriverNode(namespace=ns, parameter_overrides=[
        Parameter("can_interface", value="virtual"), Parameter("can_channel", value=channel),
        Parameter("device_timeout", value=1.0)])
    probe = rclpy.create_node(f"bench_probe_{uuid.uuid4().hex[:8]}", namespace=ns)
    sub_latency: list[int] = []

    def on_js(msg: JointState) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        sub_latency.append(probe.get_clock().now().nanoseconds - stamp)

    probe.create_subscription(JointState, "joint_states", on_js, SENSOR_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    executor.add_node(probe)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        node.trigger_configure()
        node.trigger_activate()
        time.sleep(0.5)  # warm up: discovery, first samples
        assert node.core is not None
        counts0, _, _ = node.stats.snapshot()
        decoded0 = node.core.counters["frames_received"]
        bus0 = emu.frames_sent + emu.frames_received
        node.stats.reset_latency()
        sub_latency.clear()
        t0 = time.perf_counter()
        time.sleep(seconds)
        elapsed = time.perf_counter() - t0
        counts, latency, wire = node.stats.snapshot()
        decoded = node.core.counters["frames_received"] - decoded0
        bus = emu.frames_sent + emu.frames_received - bus0
        sub = list(sub_latency)
        ticks = [late for _, late in node.stats.ticks()]
    finally:
        node.trigger_deactivate()
        spinning.clear()
        thread.join(timeout=2.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        probe.destroy_node()
        emu.stop()
    return {
        "rate_hz": rate_hz,
        "bus_fps": bus / elapsed,
        "decoded_fps": decoded / elapsed,
        "joint_states_hz": (counts["joint_states_published"] - counts0["joint_states_published"]) / elapsed,
        "imu_hz": (counts["imu_published"] - counts0["imu_published"]) / elapsed,
        "lat_median_us": _pct(latency, 50) / 1e3,
        "lat_p99_us": _pct(latency, 99) / 1e3,
        "wire_median_us": _pct(wire, 50) / 1e3,
        "wire_p99_us": _pct(wire, 99) / 1e3,
        "sub_median_us": _pct(sub, 50) / 1e3,
        "sub_p99_us": _pct(sub, 99) / 1e3,
        "tick_late_p99_us": _pct(ticks, 99) * 1e6,
        "samples": float(len(latency)),
    }


def main(argv: list[str] | None = None) -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="measurement time per rate (s)")
    parser.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0, 2000.0],
                        help="emulator streaming rates (Hz); the driver's control rate stays 500 Hz")
    args = parser.parse_args([] if argv is None else argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sys.setswitchinterval(0.0005)  # as the driver's main does

    per_frame = decode_cost()
    per_msg = message_cost()
    print("driver benchmark (DriverNode + RobotEmulator, python-can virtual bus, DDS localhost)")
    print(f"  decode alone (DriverCore.on_frame, no ROS): {per_frame:6.1f} us/frame -> {1e6 / per_frame:8.0f} frames/s; "
          f"JointState build {per_msg:5.1f} us")
    import rclpy

    rclpy.init()
    try:
        rows = [run_rate(rate, args.seconds) for rate in args.rates]
    finally:
        rclpy.try_shutdown()
    print("  emulator  bus frames  decoded   joint_states  imu     frame->publish   wire->publish    "
          "frame->subscriber  tick late")
    print("  rate Hz   per s       per s     per s         per s   med / p99 us     med / p99 us     "
          "med / p99 us       p99 us")
    for r in rows:
        print(f"  {r['rate_hz']:7.0f}  {r['bus_fps']:9.0f}  {r['decoded_fps']:8.0f}  {r['joint_states_hz']:11.0f}  "
              f"{r['imu_hz']:6.0f}  {r['lat_median_us']:6.0f} / {r['lat_p99_us']:6.0f}  "
              f"{r['wire_median_us']:6.0f} / {r['wire_p99_us']:6.0f}  {r['sub_median_us']:7.0f} / {r['sub_p99_us']:7.0f}"
              f"  {r['tick_late_p99_us']:9.0f}")
    print("  (frame->publish: recv in the reader thread to publish() returned, the joint_states stamp's frame;"
          " wire: from the sender's send on the virtual bus; the emulator, the driver and the subscriber share"
          " one interpreter here, so these are upper bounds for the driver alone)")


if __name__ == "__main__":
    main(sys.argv[1:])
