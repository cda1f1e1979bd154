"""The socketcand server against python-can's own socketcand client, and fivebar-emulator behind it.

Real components: python-can's ``socketcand`` interface on localhost TCP, the ``virtual`` bus of the
served side, and (last test) the emulator as a process of its own. Waits are for frames to arrive,
with bounds far above any scheduling delay; nothing decides on how fast they come.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from fivebar_ros.can.devices import DeviceKind, load_device_table
from fivebar_ros.can.socketcand import SETTLE_S, SocketcandServer, frame_to_ascii, parse_send
from fivebar_ros.cli.emulator import EmulatorProcess

#: s: the bound of every wait for a frame (a loaded machine delays a thread by tens of ms)
WAIT_S = 10.0


@pytest.fixture
def served() -> Iterator[tuple[SocketcandServer, can.BusABC, str]]:
    """A server on a free port for a virtual channel, and a device-side bus on that channel."""
    channel = f"socketcand-test-{uuid.uuid4().hex}"
    server = SocketcandServer(lambda _name: can.Bus(interface="virtual", channel=channel,
                                                    receive_own_messages=False)).start()
    device = can.Bus(interface="virtual", channel=channel)
    yield server, device, channel
    server.stop()
    device.shutdown()


def _client(server: SocketcandServer) -> can.BusABC:
    bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=server.port, tcp_tune=True)
    time.sleep(2 * SETTLE_S)  # frames before the client's raw mode settles are dropped by design
    return bus


def _recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(WAIT_S)
    assert msg is not None, "no frame within the wait"
    return msg


FRAMES = [
    can.Message(arbitration_id=0x123, data=b"\x01\x0f\xff", is_extended_id=False),
    can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF, data=b"", is_extended_id=True),
    can.Message(arbitration_id=0x010, data=b"\x00", is_extended_id=True),
]


@pytest.mark.parametrize("msg", FRAMES, ids=lambda m: f"{m.arbitration_id:x}")
def test_ascii_round_trip(msg: can.Message) -> None:
    """What the server writes parses back (python-can's parser) and what the client writes parses here."""
    from can.interfaces.socketcand.socketcand import (
        convert_ascii_message_to_can_message,
        convert_can_message_to_ascii_message,
    )

    msg.timestamp = 1234.5678905
    back = convert_ascii_message_to_can_message(frame_to_ascii(msg))
    assert (back.arbitration_id, back.is_extended_id, bytes(back.data)) == (
        msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
    assert back.timestamp == pytest.approx(msg.timestamp, abs=1e-6)
    sent = parse_send(convert_can_message_to_ascii_message(msg))
    assert (sent.arbitration_id, sent.is_extended_id, bytes(sent.data)) == (
        msg.arbitration_id, msg.is_extended_id, bytes(msg.data))


@pytest.mark.parametrize("command, why", [
    ("< send 123 3 01 02 >", "does not match"),
    ("< send 800 1 00 >", "out of range"),
    ("< send 123 1 zz >", "invalid literal"),
    ("< send 123 1 100 >", "range"),
    ("< send 123 9 0 0 0 0 0 0 0 0 0 >", "at most 8"),
    ("< send >", "without id"),
    ("< frame 123 1.0 00 >", "not a send"),
])
def test_a_malformed_send_names_what_is_wrong(command: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        parse_send(command)


@pytest.mark.parametrize("chunks", [
    [b"< " + b"x" * 300, b"< send 7ff 1 5 >"],
    [b"< " + b"x" * 300 + b"< send 7ff 1 5 >"],
    [b"< " + b"x" * 100, b"x" * 200, b"< send 7", b"ff 1 5 >"],
    [b"junk", b"< send 7ff 1 5 >"],
], ids=["apart", "together", "split", "text-before"])
def test_the_reader_resynchronises_once_per_bad_stretch(chunks: list[bytes]) -> None:
    """However TCP splits or joins the stream, one bad stretch is one malformed count and the good
    command after it survives."""
    from fivebar_ros.can.socketcand import ServerCounters, _CommandReader

    a, b = socket.socketpair()
    with a, b:
        for chunk in chunks:
            a.sendall(chunk)
        a.shutdown(socket.SHUT_WR)
        counters = ServerCounters()
        reader = _CommandReader(b, counters)
        commands = []
        while (command := reader.next()) is not None:
            commands.append(command)
    assert commands == ["< send 7ff 1 5 >"]
    assert counters.malformed == 1


def test_frames_both_ways(served: tuple[SocketcandServer, can.BusABC, str]) -> None:
    server, device, _ = served
    client = _client(server)
    try:
        for msg in FRAMES:
            client.send(msg)
            got = _recv(device)
            assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == (
                msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
        for msg in FRAMES:
            device.send(msg)
            got = _recv(client)
            assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == (
                msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
            # the stamp is the served bus' (the virtual bus stamps on send), so the client's
            # latency figures include the TCP hop
            assert got.timestamp <= time.time()
        assert (server.counters.to_bus, server.counters.to_client, server.counters.malformed) == (4, 4, 0)
    finally:
        client.shutdown()


def test_malformed_commands_are_counted_and_never_reach_the_bus(
        served: tuple[SocketcandServer, can.BusABC, str]) -> None:
    server, device, _ = served
    with socket.create_connection(("127.0.0.1", server.port), timeout=WAIT_S) as raw:
        assert raw.recv(64) == b"< hi >"
        raw.sendall(b"< open can0 >")
        assert raw.recv(64) == b"< ok >"
        raw.sendall(b"< rawmode >")
        assert raw.recv(64) == b"< ok >"
        # split across segments anywhere, garbage between: only the two good frames go out
        for chunk in (b"< send 12", b"3 1 aa >junk< send 123 2 01 >", b"< send 1 1 zz >< send 456 0  >",
                      b"< " + b"x" * 300, b"< send 7ff 1 5 >"):
            raw.sendall(chunk)
        got = [_recv(device), _recv(device), _recv(device)]
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x123, b"\xaa"), (0x456, b""), (0x7FF, b"\x05")]
    assert device.recv(0.2) is None
    deadline = time.monotonic() + WAIT_S
    while server.counters.malformed < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    # "junk", the dlc mismatch, the bad hex, the 300 characters without ">"
    assert server.counters.malformed == 4
    assert server.counters.to_bus == 3


def test_a_second_client_after_the_first_left(served: tuple[SocketcandServer, can.BusABC, str]) -> None:
    server, device, _ = served
    for k in range(2):
        client = _client(server)
        device.send(can.Message(arbitration_id=0x100 + k, data=b"\x01"))
        assert _recv(client).arbitration_id == 0x100 + k
        client.shutdown()
    deadline = time.monotonic() + WAIT_S
    while server.counters.clients < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.counters.clients == 2


def test_the_emulator_process_serves_the_devices() -> None:
    """fivebar-emulator as its own process: the device table's encoders and gyro stream to a client,
    and the plant is held and released by its stdin commands."""
    emu = EmulatorProcess("--hold")
    try:
        client = can.Bus(interface="socketcand", channel="can0", host=emu.host, port=emu.port)
        table = load_device_table(None)
        streamed = {d.can_ids["rate" if d.kind == DeviceKind.GYRO else "feedback"]
                    for d in table.devices.values() if d.kind in (DeviceKind.ENCODER, DeviceKind.GYRO)}
        seen: set[int] = set()
        deadline = time.monotonic() + WAIT_S
        while not streamed <= seen and time.monotonic() < deadline:
            msg = client.recv(0.5)
            if msg is not None:
                seen.add(msg.arbitration_id)
        client.shutdown()
        assert streamed <= seen, f"no frames of {sorted(streamed - seen)}"
        assert emu.ask("release", "release: ") == "release: done"
        assert "plant running" in emu.ask("status", "status: ")
    finally:
        emu.close()
    assert emu.proc.returncode == 0


def test_the_driver_process_runs_the_emulator_process_over_socketcand(rclpy_context: Any,
                                                                      node_executable: Callable[[str], Path]) -> None:
    """The bench set-up of docs/nodes.md, three processes: fivebar-emulator, the driver executable on
    ``can_interface: socketcand`` (host and port in python-can's CAN_CONFIG), and this test on DDS.
    The encoders reach joint_states, the gyro imu/data_raw, the commands the motors (the emulator's
    applied torques), and a SIGINT to the driver leaves them disabled at zero torque."""
    import json
    import os
    import signal

    import rclpy
    from sensor_msgs.msg import Imu, JointState

    exe = node_executable("driver")
    emu = EmulatorProcess("--hold")
    ns = f"/sock_{uuid.uuid4().hex[:10]}"
    env = dict(os.environ, CAN_CONFIG=json.dumps(emu.can_config))
    # timeouts far above this shared machine's stalls, as in the driver's signal test: the path is tested here
    driver = subprocess.Popen([sys.executable, str(exe), "--ros-args", "-r", f"__ns:={ns}",
                               "-p", "can_interface:=socketcand", "-p", "can_channel:=can0", "-p", "autostart:=true",
                               "-p", "command_timeout:=1.0", "-p", "device_timeout:=10.0"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    node = rclpy.create_node(f"sock_probe_{uuid.uuid4().hex[:8]}", namespace=ns, context=rclpy_context)
    joints: list[JointState] = []
    imus: list[Imu] = []
    node.create_subscription(JointState, "joint_states", joints.append, 10)
    node.create_subscription(Imu, "imu/data_raw", imus.append, 10)
    pub = node.create_publisher(JointState, "effort_command", 10)
    executor = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        # a bound only for a child that never gets there (start, DDS discovery, the enable); nothing is
        # decided by how soon
        deadline = time.monotonic() + 120.0
        applied: dict[str, float] = {}
        while time.monotonic() < deadline:
            assert driver.poll() is None, f"the driver exited: {driver.stderr.read() if driver.stderr else ''}"
            msg = JointState()
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.name, msg.effort = ["left_motor_joint", "right_motor_joint"], [2.0, -2.0]
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.01)
            if joints and imus and len(joints) % 25 == 0:
                applied = emu.truth()["applied"]
                if all(abs(v) > 0.5 for v in applied.values()):
                    break
        assert applied and all(abs(v) > 0.5 for v in applied.values()), f"no torque reached the motors: {applied}"
        encoders = {"left_base_joint", "left_motor_joint", "right_base_joint", "right_motor_joint"}
        assert encoders <= set(joints[-1].name)
        held = [dict(zip(m.name, m.position, strict=True)) for m in joints[-5:]]
        assert all(abs(h[j] - held[0][j]) < 1e-9 for h in held for j in encoders)  # the held robot, read over TCP
        assert all(abs(m.angular_velocity.z) < 0.05 for m in imus[-5:])
        driver.send_signal(signal.SIGINT)
        assert driver.wait(timeout=60.0) == 0
        # the last frames cross the TCP hop and the emulator's next period after the driver has gone
        truth = emu.truth()
        deadline = time.monotonic() + WAIT_S
        while any(truth["enabled"].values()) and time.monotonic() < deadline:
            time.sleep(0.05)
            truth = emu.truth()
        assert truth["enabled"] == {"left_motor": False, "right_motor": False}
        assert all(v == 0.0 for v in truth["applied"].values())
    finally:
        executor.shutdown()
        node.destroy_node()
        if driver.poll() is None:
            driver.kill()
            driver.wait()
        emu.close()
