"""The real driver node against the CAN-side robot emulator, in lockstep on simulated time.

Each test runs :class:`fivebar_ros.nodes.driver.DriverNode` in this process, in stepped mode on
simulated time (``use_sim_time``, a ``/clock`` of its own), against a stepped
:class:`fivebar_ros.sim.emulator.RobotEmulator` on a python-can ``virtual`` channel of its own, and a
probe node in a namespace of its own (test/can_lockstep.py: one period is the clock advanced, the
emulator stepped, the driver stepped, the published messages awaited). Every receive time, stamp,
watchdog and timeout decision is at a known simulated time, so the tests assert it exactly; how soon
it happens on the wall clock is fivebar_ros/bench/reaction_bench.py's question. DDS stays on
localhost with the run's domain id (test/conftest.py). The SIGINT/SIGTERM tests run the *installed*
executable (lib/fivebar_ros/driver, its own threads on the system clock) in a child process together
with the emulator, because the virtual bus only connects buses inside one process: the signal goes
to the real ``main``, and the child reports what the emulated motors saw on its stdout; they wait for
events and decide nothing on elapsed time.

Separate suite only: the robot process' ``driver`` (fivebar_ros.nodes.robot.CanDriverPart) runs inside
the loop on the loop's clock, so this rig cannot step it, and it takes the law's torques by a call,
not from ``effort_command``; its parameter checks are test_robot_parts.py's (the same sets accepted
and refused as here), its CAN cycle on the emulator test_control_loop.py's.
"""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
import yaml

from can_lockstep import (  # type: ignore[import-not-found]
    ACTUATORS,
    LEFT,
    NS_PER_S,
    PERIOD_NS,
    REPO,
    RIGHT,
    T0_NS,
    LockstepRig,
    Ros,
    mit_data,
    rig_factory_fixture,
    ros_fixture,
    stamp_ns,
    table_data,
    wait_for,
    write_table,
)

rclpy = pytest.importorskip("rclpy")

from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from fivebar_ros.can import mit  # noqa: E402
from fivebar_ros.can.dbc_codec import (  # noqa: E402
    ControlCommand,
    ControlFrame,
    DbcCodec,
    TimeoutConfig,
    TorqueCommand,
    TorqueMode,
)
from fivebar_ros.can.devices import parse_device_table  # noqa: E402
from fivebar_ros.sim.emulator import DEFAULT_DBC_FIRMWARE_LIMIT, RobotEmulator  # noqa: E402

MODELS = mit.load_mit_models()
ENCODER_JOINTS = ["left_motor_joint", "right_motor_joint", "left_base_joint", "right_base_joint"]
MS = 1_000_000
COMMAND_TIMEOUT_NS = 20 * MS
DEVICE_TIMEOUT_NS = 100 * MS


def position_tolerance(protocol: str) -> float:
    """rad: a reading's resolution (MIT: 16-bit positions, truncated: up to one quantum off)."""
    return mit.quantum(-12.5, 12.5, 16) + 1e-9 if protocol == "mit" else 2.5e-5 + 1e-9


def torque_tolerance(protocol: str) -> float:
    return mit.quantum(-18.0, 18.0, 12) if protocol == "mit" else 1.5e-3


@pytest.fixture(scope="module")
def ros() -> Iterator[Ros]:
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as the driver's main does
    yield from ros_fixture()
    sys.setswitchinterval(old)


@pytest.fixture
def rig_factory(ros: Ros, tmp_path: Path) -> Iterator[Callable[..., LockstepRig]]:
    yield from rig_factory_fixture(ros, tmp_path)


def torque_events(rig: LockstepRig, device: str, since_ns: int = 0) -> list[tuple[int, float]]:
    """(simulated ns, device N.m) of every torque frame ``device`` acted on since ``since_ns``."""
    return [(round(e.t * NS_PER_S), e.value) for e in rig.emu.events(device, kinds=("torque",))
            if round(e.t * NS_PER_S) >= since_ns]


# --- the emulator alone, stepped ---------------------------------------------------------------


def test_emulator_firmware_clamp_timeout_and_mit_specials() -> None:
    codec = DbcCodec.load()
    channel = f"fivebar-test-{uuid.uuid4().hex}"
    t0, period = 1000.0, 0.002
    emu = RobotEmulator(channel, hold=True).open(t0)
    with can.Bus(interface="virtual", channel=channel) as host:
        host.send(codec.encode(0x031, TimeoutConfig(0.03)))
        host.send(codec.encode(0x011, ControlFrame(ControlCommand.ENABLE)))
        host.send(codec.encode(0x021, TorqueCommand(30.0, TorqueMode.TORQUE, 0)))
        emu.step(t0 + period)
        left = emu.truth().actuators["left_motor"]
        assert left.enabled and left.commands == 1 and left.received_torque == pytest.approx(30.0, abs=1e-3)
        assert left.applied_torque == pytest.approx(DEFAULT_DBC_FIRMWARE_LIMIT)  # the firmware's own clamp
        # the device-side watchdog: no command for more than 30 ms since the last one (at t0 + period)
        k = 1
        while not emu.truth().actuators["left_motor"].timeout_active:
            k += 1
            emu.step(t0 + k * period)
        # exactly the first step more than 30 ms after the command (the firmware's float clock)
        assert (t0 + k * period) - (t0 + period) > 0.03 >= (t0 + (k - 1) * period) - (t0 + period)
        assert emu.truth().actuators["left_motor"].applied_torque == 0.0
        assert [e.kind for e in emu.events("left_motor")] == ["timeout_config", "enable", "torque"]
    emu.stop()
    table = parse_device_table(mit_data(), MODELS)
    model = MODELS["AK80-9"]
    channel = f"fivebar-test-{uuid.uuid4().hex}"
    emu = RobotEmulator(channel, table, hold=True).open(t0)
    with can.Bus(interface="virtual", channel=channel) as host:
        for data in (mit.ENTER_MOTOR_MODE, mit.pack_torque_command(2.0, model), mit.SET_ZERO_POSITION,
                     mit.EXIT_MOTOR_MODE):
            host.send(can.Message(arbitration_id=1, is_extended_id=False, data=data))
        emu.step(t0 + period)
        replies = []
        msg = host.recv(timeout=0.0)
        while msg is not None:
            if msg.arbitration_id == 0:
                replies.append(msg)
            msg = host.recv(timeout=0.0)
        assert len(replies) == 4 and all(r.data[0] == 1 and r.dlc == 8 for r in replies)
        decoded = [mit.unpack_reply(bytes(r.data), model) for r in replies]
        assert decoded[1].torque == pytest.approx(2.0, abs=mit.quantum(-18, 18, 12))
        assert decoded[2].position == pytest.approx(0.0, abs=mit.quantum(-12.5, 12.5, 16))  # set zero
        assert decoded[3].torque == pytest.approx(0.0, abs=mit.quantum(-18, 18, 12))  # exit: no torque
        assert [e.kind for e in emu.events("left_motor")] == ["enable", "torque", "set_zero", "disable"]
        assert not emu.truth().enabled["left_motor"]
    emu.stop()


# --- sensors ---------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_joint_states_and_gyro_match_the_emulator_truth(rig_factory: Callable[..., LockstepRig], protocol: str) -> None:
    rig = rig_factory(protocol)
    rig.start()
    rig.period(20)
    # one complete sample and one gyro sample per period, stamped with that period's receive time
    assert [stamp_ns(js) for js in rig.joint_states] == [T0_NS + k * PERIOD_NS for k in range(1, 22)]
    assert [stamp_ns(imu) for imu in rig.imus] == [T0_NS + k * PERIOD_NS for k in range(1, 22)]
    truth = rig.emu.truth()
    tol = position_tolerance(protocol)
    vtol = mit.quantum(-50, 50, 12) if protocol == "mit" else 2e-3
    for js in rig.joint_states:
        assert list(js.name) == ENCODER_JOINTS
        for name, p, v in zip(js.name, js.position, js.velocity, strict=True):
            assert p == pytest.approx(truth.position[name], abs=tol), name
            assert v == pytest.approx(truth.velocity[name], abs=vtol if name in (LEFT, RIGHT) else 2e-3), name
        effort = dict(zip(js.name, js.effort, strict=True))
        assert math.isnan(effort["left_base_joint"]) and math.isnan(effort["right_base_joint"])  # no torque sensor
        assert abs(effort[LEFT]) <= torque_tolerance(protocol) and abs(effort[RIGHT]) <= torque_tolerance(protocol)
    gyro = rig.table.gyros()[0]
    for imu in rig.imus:
        assert imu.header.frame_id == "base_link"
        assert imu.angular_velocity.z == pytest.approx(truth.gyro_rate, abs=2e-5)
        assert list(imu.angular_velocity_covariance) == pytest.approx(list(gyro.angular_velocity_covariance))
        assert imu.orientation_covariance[0] == -1.0 and imu.linear_acceleration_covariance[0] == -1.0


def test_joint_states_follow_a_moving_robot(rig_factory: Callable[..., LockstepRig]) -> None:
    rig = rig_factory("dbc", hold=False)  # the passive roll: the robot moves for about 1 s
    rig.start()
    rig.period(150)
    first = rig.joint_states[0]
    for js in rig.joint_states:
        t = stamp_ns(js)
        for name, p in zip(js.name, js.position, strict=True):
            # the encoders' values are the robot's at the stamp's step; the actuators' feedback answers
            # the command the emulator handled before it stepped the plant: the step before
            when = t if name not in (LEFT, RIGHT) else t - PERIOD_NS
            assert p == pytest.approx(rig.truths[when].position[name], abs=2.5e-5), (name, t)
    moved = max(abs(js.position[2] - first.position[2]) for js in rig.joint_states)
    assert moved > 1e-3  # the robot really moved


# --- commands --------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_commands_reach_the_actuators_scaled_and_clamped(rig_factory: Callable[..., LockstepRig], protocol: str) -> None:
    data = table_data(protocol)
    data["devices"]["left_motor"].update(direction=-1, gear_ratio=2.0)  # device torque = -effort / 2
    rig = rig_factory(protocol, data=data)
    rig.start()
    rig.period(3, each=lambda r: r.command(2.0, -9.0))
    truth = rig.emu.truth()
    tol = torque_tolerance(protocol)
    left, right = truth.actuators["left_motor"], truth.actuators["right_motor"]
    assert left.received_torque == pytest.approx(-1.0, abs=tol)  # scaled by direction and gear
    assert right.received_torque == pytest.approx(-6.0, abs=tol)  # clamped by the driver to 6 N.m
    assert truth.applied["left_motor"] == pytest.approx(2.0, abs=2 * tol)  # joint side at the plant
    assert truth.applied["right_motor"] == pytest.approx(-6.0, abs=tol)
    rig.period(1)
    effort = dict(zip(rig.joint_states[-1].name, rig.joint_states[-1].effort, strict=True))  # measured, joint side
    assert effort[LEFT] == pytest.approx(2.0, abs=2 * tol) and effort[RIGHT] == pytest.approx(-6.0, abs=tol)
    # bad commands are rejected whole and counted, one per period
    rig.command(math.nan, 1.0)
    rig.period(1)
    rig.command(1.0, 1.0, names=[LEFT, "left_base_joint"])
    rig.period(1)
    rig.command(1.0, 1.0, stamp=rig.t_ns - NS_PER_S)
    core = rig.node.core
    assert core is not None
    # the gate counts a command as received before it judges it, in the driver's executor thread:
    # wait for the verdict itself (read at once, a loaded machine can come between the two)
    wait_for(lambda: core.counters["rejected_stale"] >= 1, "the stale command to be counted")
    counts = {k: core.counters[k] for k in ("rejected_nonfinite", "rejected_unknown_name", "rejected_stale",
                                            "commands_accepted", "clamped")}
    assert counts == {"rejected_nonfinite": 1, "rejected_unknown_name": 1, "rejected_stale": 1,
                      "commands_accepted": 3, "clamped": 3}
    st = rig.diagnostics_now("commands")
    assert st["values"]["rejected_stale"] == "1" and st["values"]["clamped"] == "3"


# --- lifecycle -------------------------------------------------------------------------------


def _transition(rig: LockstepRig, client: Any, transition_id: int) -> bool:
    assert client.wait_for_service(timeout_sec=30.0)
    req = ChangeState.Request()
    req.transition.id = transition_id
    future = client.call_async(req)
    wait_for(future.done, f"transition {transition_id}")
    return bool(future.result().success)


def _state(client: Any) -> str:
    assert client.wait_for_service(timeout_sec=30.0)
    future = client.call_async(GetState.Request())
    wait_for(future.done, "get_state")
    return str(future.result().current_state.label)


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_lifecycle_transitions_send_the_right_frames(rig_factory: Callable[..., LockstepRig], protocol: str) -> None:
    rig = rig_factory(protocol)
    change = rig.probe.create_client(ChangeState, f"{rig.ns}/driver/change_state")
    get = rig.probe.create_client(GetState, f"{rig.ns}/driver/get_state")
    assert _state(get) == "unconfigured"
    rig.set_clock(T0_NS)
    rig.emu.open(T0_NS / NS_PER_S)
    assert _transition(rig, change, Transition.TRANSITION_CONFIGURE)
    assert _state(get) == "inactive"
    rig.period(10)
    rig.command(1.0, 1.0)  # rejected: not active
    rig.period(10)
    assert rig.emu.events(kinds=("enable", "torque", "timeout_config")) == []
    assert rig.joint_states == [] and rig.imus == []  # decoded, not published
    core = rig.node.core
    assert core is not None and core.counters["rejected_inactive"] == 1 and core.counters["frames_received"] > 0

    t_activate = rig.t_ns
    assert _transition(rig, change, Transition.TRANSITION_ACTIVATE)
    rig.period(1)
    assert all(rig.emu.truth().enabled.values())
    assert rig.joint_states and rig.imus and stamp_ns(rig.joint_states[0]) == t_activate + PERIOD_NS
    for name in ACTUATORS:
        kinds = [e.kind for e in rig.emu.events(name)]
        if protocol == "dbc":  # device-side watchdog first, then enable, then zero torque
            assert kinds[:3] == ["timeout_config", "enable", "torque"]
            timeout = rig.emu.events(name, kinds=("timeout_config",))[0].value
            assert timeout == pytest.approx(rig.table.driver.device_command_timeout)
        else:  # enter motor mode (FF..FC), then zero torque
            assert kinds[:2] == ["enable", "torque"]
        assert abs(torque_events(rig, name)[0][1]) <= torque_tolerance(protocol)

    rig.period(5, each=lambda r: r.command(1.0, -1.0))
    t_deactivate = rig.t_ns
    published = len(rig.joint_states)
    assert _transition(rig, change, Transition.TRANSITION_DEACTIVATE)
    rig.period(5)
    truth = rig.emu.truth()
    assert not any(truth.enabled.values()) and all(v == 0.0 for v in truth.applied.values())
    for name in ACTUATORS:
        after = [e for e in rig.emu.events(name) if round(e.t * NS_PER_S) > t_deactivate and e.kind in ("torque", "disable")]
        # the last command (published before the transition), zero torque, then disable (DBC Control
        # DISABLE / MIT FF..FD), all handled at the next step, and nothing after: the tick sends nothing
        assert [e.kind for e in after][-2:] == ["torque", "disable"] and abs(after[-2].value) <= torque_tolerance(protocol)
        assert {round(e.t * NS_PER_S) for e in after} == {t_deactivate + PERIOD_NS}
    assert len(rig.joint_states) == published  # publishing stopped at the transition

    assert _transition(rig, change, Transition.TRANSITION_CLEANUP)
    assert _state(get) == "unconfigured"
    rig.emu.step((rig.t_ns + PERIOD_NS) / NS_PER_S)
    kinds = [e.kind for e in rig.emu.events() if e.device in ACTUATORS and round(e.t * NS_PER_S) > rig.t_ns]
    assert kinds == ["torque", "torque", "disable", "disable"]  # the cleanup's zero torque + disable
    rig.t_ns += PERIOD_NS
    # configure again on the same channel: the bus is reopened
    assert _transition(rig, change, Transition.TRANSITION_CONFIGURE)
    assert _transition(rig, change, Transition.TRANSITION_ACTIVATE)
    rig.period(1)
    assert all(rig.emu.truth().enabled.values())


# --- signals: the installed executable in a child process --------------------------------------

CHILD = r"""
import json, runpy, signal, sys, threading, time
signal.signal(signal.SIGINT, signal.default_int_handler)  # even if the test runner ignores SIGINT
signal.signal(signal.SIGTERM, signal.SIG_DFL)
from fivebar_ros.can.devices import load_device_table
from fivebar_ros.sim.emulator import RobotEmulator
exe, channel, table_path, ns = sys.argv[1:5]
emu = RobotEmulator(channel, load_device_table(table_path), hold=True).start()

def watch():
    emu.wait_until(lambda t: all(t.enabled.values()), 60.0)
    print("ENABLED", flush=True)
    emu.wait_until(lambda t: all(abs(a.applied_torque) > 0.5 for a in t.actuators.values()), 60.0)
    print("TORQUE", flush=True)

threading.Thread(target=watch, daemon=True).start()
sys.argv = [exe, "--ros-args", "-r", f"__ns:={ns}", "-p", "can_interface:=virtual", "-p", f"can_channel:={channel}",
            "-p", f"device_table:={table_path}", "-p", "autostart:=true",
            # timeouts far above this shared machine's stalls (a stall of more than device_timeout latches a
            # fault: zero torque, rightly, and the motors would never apply the test's torque): the test is
            # about the way out on a signal, the timeouts' own tests are in-process above
            "-p", "command_timeout:=1.0", "-p", "device_timeout:=10.0"]
try:
    runpy.run_path(exe, run_name="__main__")
finally:
    # the emulator has handled the last frames: every actuator disabled (an event awaited, generously)
    truth = emu.wait_until(lambda t: not any(t.enabled.values()), 60.0)
    events = {n: [(e.kind, e.value) for e in emu.events(n) if e.kind in ("torque", "disable", "enable")][-2:]
              for n in truth.actuators}
    emu.stop()
    print("RESULT " + json.dumps({"enabled": truth.enabled, "applied": truth.applied, "events": events}), flush=True)
"""


@pytest.mark.parametrize(("sig", "protocol"), [(signal.SIGINT, "dbc"), (signal.SIGTERM, "mit")])
def test_signal_leaves_the_motors_disabled(ros: Ros, tmp_path: Path, node_executable: Callable[[str], Path],
                                           sig: signal.Signals, protocol: str) -> None:
    exe = node_executable("driver")
    table_path, _ = write_table(tmp_path, table_data(protocol))
    channel = f"fivebar-test-{uuid.uuid4().hex}"
    ns = f"/sig_{uuid.uuid4().hex[:10]}"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(exe), channel, str(table_path), ns],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line.strip()) for line in proc.stdout], daemon=True).start()
    probe = rclpy.create_node(f"sig_probe_{uuid.uuid4().hex[:8]}", namespace=ns)
    pub = probe.create_publisher(JointState, "effort_command", 10)
    seen: list[str] = []
    try:
        # a bound only for a child that never gets there (its start, DDS discovery and the enable take
        # 1-30 s on this shared machine under load); nothing is decided by it
        deadline = time.monotonic() + 120.0
        while "TORQUE" not in seen:  # commands over DDS from this process until the motors apply them
            if time.monotonic() >= deadline:
                pytest.fail(f"child never applied torque; stdout {seen}; stderr:\n{_stderr(proc, kill=True)}")
            assert proc.poll() is None, f"child exited early; stderr:\n{_stderr(proc)}"
            msg = JointState()
            msg.header.stamp = probe.get_clock().now().to_msg()
            msg.name, msg.effort = [LEFT, RIGHT], [2.0, -2.0]
            pub.publish(msg)
            time.sleep(0.004)
            while not lines.empty():
                seen.append(lines.get())
        print(f"signal test ({protocol}): the motors applied torque {time.monotonic() - deadline + 120.0:.2f} s "
              f"after the first command")
        proc.send_signal(sig)
        rc = proc.wait(timeout=15.0)
        while True:
            try:
                seen.append(lines.get(timeout=2.0))
            except queue.Empty:
                break
    finally:
        probe.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    result_lines = [s for s in seen if s.startswith("RESULT ")]
    assert result_lines, f"no result; stdout {seen}; stderr:\n{_stderr(proc)}"
    result = json.loads(result_lines[-1][len("RESULT "):])
    assert rc == 0, _stderr(proc)
    assert result["enabled"] == {"left_motor": False, "right_motor": False}
    assert all(v == 0.0 for v in result["applied"].values())
    tol = torque_tolerance(protocol)
    for name in ACTUATORS:
        (k1, v1), (k2, _) = result["events"][name]
        assert (k1, k2) == ("torque", "disable") and abs(v1) <= tol  # zero torque, then disable, last


def _stderr(proc: subprocess.Popen[str], kill: bool = False) -> str:
    """The child's stderr once it has exited (``kill``: SIGKILL it first, to read it now)."""
    if kill and proc.poll() is None:
        proc.kill()
        proc.wait()
    if proc.poll() is None or proc.stderr is None:
        return "(running)"
    err = proc.stderr.read()
    return err if len(err) <= 8000 else err[:4000] + "\n[...]\n" + err[-4000:]


def test_parameters_are_validated_and_rejected_sets_change_nothing(rig_factory: Callable[..., LockstepRig]) -> None:
    rig = rig_factory("dbc")
    node = rig.node
    bad = [
        Parameter("command_timeout", value=0.0001),  # below its range
        Parameter("bitrate", value=5),
        Parameter("can_interface", value="no_such_interface"),
        Parameter("can_channel", value=" "),
        Parameter("device_table", value="/nonexistent/devices.yaml"),
        Parameter("device_timeout", value=0.003),
        Parameter("command_timeout", value="fast"),  # wrong type
    ]
    for param in bad:
        before = node.get_parameter(param.name).value
        result = node.set_parameters([param])[0]
        assert not result.successful, param.name
        assert node.get_parameter(param.name).value == before
    # a set of several with one bad value changes none of them
    result = node.set_parameters_atomically([Parameter("auto_recover", value=True), Parameter("bitrate", value=1)])
    assert not result.successful and node.get_parameter("auto_recover").value is False
    assert node.set_parameters([Parameter("command_timeout", value=0.05)])[0].successful
    assert node.params.command_timeout == 0.05
    # a bus that cannot be opened fails configure cleanly
    node.set_parameters([Parameter("can_interface", value="socketcan"), Parameter("can_channel", value="nocan9")])
    assert node.trigger_configure().name == "FAILURE"
    assert node.core is None
    with pytest.raises(RuntimeError, match="stepped"):
        node.step()  # not configured


def test_params_file_driver_section_matches_the_declared_parameters() -> None:
    from dataclasses import fields

    from fivebar_ros.nodes.driver import DriverParams

    section = yaml.safe_load((REPO / "config" / "params.yaml").read_text())["driver"]["ros__parameters"]
    defaults = DriverParams()
    assert set(section) == {f.name for f in fields(DriverParams)}
    for name, value in section.items():
        assert type(value) is type(getattr(defaults, name)), name  # a wrong type would fail at declare
        assert value == getattr(defaults, name), name  # the file documents the defaults
    DriverParams(**section).validate()


# --- watchdog --------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_watchdog_zeroes_torque_one_tick_after_command_timeout(
    rig_factory: Callable[..., LockstepRig], protocol: str
) -> None:
    rig = rig_factory(protocol)
    rig.start()
    tol = torque_tolerance(protocol)
    core = rig.node.core
    assert core is not None
    trips0 = core.counters["watchdog_trips"]
    for _burst in range(3):
        rig.period(5, each=lambda r: r.command(3.0, -3.0))
        t_last = rig.t_ns  # the driver took the last command at this time (its clock)
        trips = core.counters["watchdog_trips"]
        rig.period(15)
        # stale once now - t_last > command_timeout: the first tick after it, at t_last + 22 ms (500 Hz),
        # sends zero torque; the emulator acts on it at its next step
        t_zero_tick = t_last + (COMMAND_TIMEOUT_NS // PERIOD_NS + 1) * PERIOD_NS
        for name in ACTUATORS:
            events = torque_events(rig, name, t_last + PERIOD_NS)
            nonzero = [t for t, v in events if abs(v) > 1.0]
            zeros = [t for t, v in events if abs(v) <= tol]
            assert nonzero == [t_last + PERIOD_NS]  # the last command's frame, handled at the next step
            assert zeros[0] == t_zero_tick + PERIOD_NS, (zeros[:3], t_zero_tick)
            assert all(t >= t_zero_tick + PERIOD_NS for t in zeros)  # none before: no early zeroing
            assert not any(abs(v) > tol for t, v in events if t > t_last + PERIOD_NS)
        assert core.counters["watchdog_trips"] == trips + 2  # one per actuator
        assert all(abs(a.applied_torque) <= tol for a in rig.emu.truth().actuators.values())
    st = rig.diagnostics_now("commands")
    assert st["level"] == 1 and "watchdog" in st["message"] and int(st["values"]["watchdog_trips"]) == trips0 + 6


# --- faults ----------------------------------------------------------------------------------


def test_dropped_frames_are_counted_and_reported(rig_factory: Callable[..., LockstepRig]) -> None:
    rig = rig_factory("dbc")
    rig.start()
    rig.diagnostics_now("left_base_encoder")  # the frame-rate and gap window starts here
    rig.emu.set_drop_probability(0.05)  # four in a row (beyond the allowance) about once in 160 000 frames
    rig.period(250)
    core = rig.node.core
    assert core is not None
    assert core.counters["counter_gaps"] >= 30 and not core.faulted
    # lost within the allowance: counted as gaps, no frame rejected
    assert {k: core.counters[k] for k in ("repeated_frames", "sequence_errors", "implausible_frames")} == dict.fromkeys(
        ("repeated_frames", "sequence_errors", "implausible_frames"), 0)
    dev = rig.diagnostics_now("left_base_encoder")
    assert dev["level"] == 1 and "dropped" in dev["message"] and int(dev["values"]["counter_gaps"]) > 0
    bus = rig.diagnostics_now("CAN bus")
    assert int(bus["values"]["counter_gaps"]) == core.counters["counter_gaps"]
    assert rig.diagnostics_now("commands")["level"] != 2
    n = len(rig.joint_states)
    assert 150 < n < 252  # still publishing, fewer complete samples
    rig.emu.set_drop_probability(0.0)
    rig.period(10)
    assert rig.diagnostics_now("left_base_encoder")["level"] == 0


def test_a_silent_device_is_a_latched_fault_until_cleared(rig_factory: Callable[..., LockstepRig]) -> None:
    rig = rig_factory("dbc")
    rig.start()
    rig.period(5, each=lambda r: r.command(2.0, 2.0))
    core = rig.node.core
    assert core is not None
    last_heard = rig.t_ns  # the right base encoder's last frame is received in this period
    rig.emu.silence("right_base_encoder")
    latched_at = None
    while latched_at is None:
        rig.period(1, each=lambda r: r.command(2.0, 2.0))
        latched_at = core.monitor.latched["right_base_encoder"].get("timeout")
        assert rig.t_ns - last_heard <= DEVICE_TIMEOUT_NS + PERIOD_NS, "never latched"
    # exactly the first tick at which the device has been silent for more than device_timeout
    assert latched_at == last_heard + (DEVICE_TIMEOUT_NS // PERIOD_NS + 1) * PERIOD_NS
    rig.period(1, each=lambda r: r.command(2.0, 2.0))
    assert all(a.applied_torque == 0.0 for a in rig.emu.truth().actuators.values())  # zeroed despite fresh commands
    dev = rig.diagnostics_now("right_base_encoder")
    assert dev["level"] == 2 and "timeout" in dev["message"]
    st = rig.diagnostics_now("commands")
    assert "right_base_encoder: timeout" in st["message"] and "zero torque" in st["message"]
    rig.emu.silence("right_base_encoder", False)
    rig.period(20, each=lambda r: r.command(2.0, 2.0))
    assert all(a.applied_torque == 0.0 for a in rig.emu.truth().actuators.values())  # still latched
    response = rig.call("clear_faults")
    assert response.success and "right_base_encoder: timeout" in response.message
    rig.period(15, each=lambda r: r.command(2.0, 2.0))
    assert not core.faulted
    assert rig.diagnostics_now("commands")["message"] == "commands fresh"
    truth = rig.emu.truth()
    assert all(a.applied_torque == pytest.approx(2.0, abs=1e-3) for a in truth.actuators.values())


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_garbage_frames_are_counted_and_dropped(rig_factory: Callable[..., LockstepRig], protocol: str) -> None:
    rig = rig_factory(protocol)
    rig.start()
    kinds = rig.emu.inject_garbage(60)
    rig.period(2)
    core = rig.node.core
    assert core is not None
    n_unknown = kinds.count("unknown_id")
    assert core.counters["unknown_frames"] == n_unknown
    assert core.counters["malformed_frames"] == len(kinds) - n_unknown
    bus = rig.diagnostics_now("CAN bus")
    assert bus["level"] == 0 and bus["values"]["last_malformed"]
    n = len(rig.joint_states)
    rig.period(20)
    assert len(rig.joint_states) == n + 20 and not core.faulted
    truth = rig.emu.truth()
    for name, p in zip(rig.joint_states[-1].name, rig.joint_states[-1].position, strict=True):
        assert p == pytest.approx(truth.position[name], abs=position_tolerance(protocol))  # nothing corrupted


def test_bus_off_zeroes_torque_until_recovered_and_cleared(rig_factory: Callable[..., LockstepRig]) -> None:
    rig = rig_factory("dbc")
    rig.start()
    rig.period(5, each=lambda r: r.command(2.0, 2.0))
    core = rig.node.core
    assert core is not None
    rig.emu.bus_off()
    rig.period(1, each=lambda r: r.command(2.0, 2.0))
    bus = rig.diagnostics_now("CAN bus")
    assert bus["values"]["bus_state"] == "bus_off" and bus["level"] == 2 and bus["values"]["bus_off_events"] == "1"
    assert "bus: bus_off" in rig.diagnostics_now("commands")["message"]
    # the devices hear nothing: their own watchdog (TimeoutConfig, 50 ms) zeroes the torque
    rig.period(30, each=lambda r: r.command(2.0, 2.0))
    truth = rig.emu.truth()
    assert all(a.timeout_active and a.applied_torque == 0.0 for a in truth.actuators.values())
    rig.period(30)  # every device silent for more than device_timeout: latched
    assert "timeout" in rig.diagnostics_now("left_motor")["message"]
    assert core.bus_health.value == "bus_off"  # no auto_recover
    response = rig.call("recover")
    assert response.success and "reopened" in response.message
    rig.period(2)
    assert rig.diagnostics_now("CAN bus")["values"]["bus_state"] == "active"
    st = rig.diagnostics_now("commands")
    assert st["level"] == 2 and "bus_off" not in st["message"] and "timeout" in st["message"]  # device faults stay
    assert rig.call("clear_faults").success
    rig.period(15, each=lambda r: r.command(1.5, 1.5))
    truth = rig.emu.truth()
    assert all(a.applied_torque == pytest.approx(1.5, abs=1e-3) for a in truth.actuators.values())
    assert rig.diagnostics_now("commands")["level"] == 0
    node = rig.diagnostics_now("node")
    assert node["values"]["bus_resets"] == "1" and "recovery attempt 1" in node["values"]["last_recovery"]


def test_bus_off_auto_recover(rig_factory: Callable[..., LockstepRig]) -> None:
    rig = rig_factory("mit", params={"auto_recover": True})
    rig.start()
    core = rig.node.core
    assert core is not None
    rig.emu.bus_off()
    rig.period(1)
    assert core.bus_health.value == "bus_off"
    t_off = rig.t_ns
    while core.bus_health.value != "active":
        rig.period(1)
        assert rig.t_ns - t_off <= 200 * MS, "never recovered"
    # the first automatic attempt comes at once (the backoff starts with the second), and the
    # reopened bus is active from the next step on
    assert core.counters["recover_attempts"] == 1 and core.counters["bus_off_events"] == 1
    n = len(rig.joint_states)
    rig.period(20)
    assert len(rig.joint_states) > n + 10


def test_device_fault_latches_and_clears(rig_factory: Callable[..., LockstepRig]) -> None:
    rig = rig_factory("dbc")
    rig.start()
    core = rig.node.core
    assert core is not None
    rig.emu.inject_device_fault("left_motor", "over_temperature")
    rig.period(2)
    dev = rig.diagnostics_now("left_motor")
    assert dev["level"] == 2 and "fault" in dev["message"]
    assert not rig.emu.truth().enabled["left_motor"]  # the firmware disabled its output
    response = rig.call("clear_faults")  # CLEAR_FAULTS reaches the firmware at the next step
    assert response.success
    rig.period(15)  # and the second clear, after the frames already in flight, 20 ms later
    assert not rig.emu.truth().actuators["left_motor"].faults and not core.faulted
    # documented end state: the fault is gone, the output stays off until deactivate + activate
    dev = rig.diagnostics_now("left_motor")
    assert dev["level"] == 1 and "output stage disabled" in dev["message"]


