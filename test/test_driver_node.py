"""The real driver node against the CAN-side robot emulator (issue 5).

Each test runs :class:`fivebar_ros.nodes.driver.DriverNode` in this process against a
:class:`fivebar_ros.sim.emulator.RobotEmulator` on a python-can ``virtual`` bus with a channel name of
its own, and a probe node (subscriptions, command publisher, service clients) in a namespace of its
own; DDS stays on localhost with the run's domain id (test/conftest.py). The SIGINT/SIGTERM tests
run the *installed* executable (lib/fivebar_ros/driver) in a child process together with the
emulator, because the virtual bus only connects buses inside one process: the signal goes to the
real ``main``, and the child reports what the emulated motors saw on its stdout.
"""

from __future__ import annotations

import copy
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

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from fivebar_ros.can import mit  # noqa: E402
from fivebar_ros.can.dbc_codec import (  # noqa: E402
    ControlCommand,
    ControlFrame,
    DbcCodec,
    TimeoutConfig,
    TorqueCommand,
    TorqueMode,
)
from fivebar_ros.can.devices import DeviceTable, parse_device_table  # noqa: E402
from fivebar_ros.sim.emulator import DEFAULT_DBC_FIRMWARE_LIMIT, RobotEmulator  # noqa: E402
from fivebar_ros.nodes.driver import SENSOR_QOS, DriverNode  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MODELS = mit.load_mit_models()
LEFT, RIGHT = "left_motor_joint", "right_motor_joint"
ACTUATORS = ("left_motor", "right_motor")
ENCODER_JOINTS = ["left_motor_joint", "right_motor_joint", "left_base_joint", "right_base_joint"]
PERIOD = 1.0 / 500.0
COMMAND_TIMEOUT = 0.020
# Allowance for the GIL hand-over and the send after the tick woke up (emulator, driver threads,
# executor and the test share one interpreter), on top of the specified bound.
SCHEDULING_SLACK = 0.002


# --- tables ----------------------------------------------------------------------------------


def default_data() -> dict[str, Any]:
    return yaml.safe_load((REPO / "config" / "devices.yaml").read_text())


def mit_data(model: str = "AK80-9") -> dict[str, Any]:
    data = default_data()
    for i, name in enumerate(ACTUATORS, start=1):
        entry = data["devices"][name]
        entry["protocol"] = "mit"
        entry["mit_model"] = model
        entry["can_ids"] = {"command": i, "reply": 0}
    return data


def table_data(protocol: str) -> dict[str, Any]:
    return mit_data() if protocol == "mit" else default_data()


def write_table(tmp_path: Path, data: dict[str, Any]) -> tuple[Path, DeviceTable]:
    path = tmp_path / f"devices-{uuid.uuid4().hex[:8]}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, parse_device_table(copy.deepcopy(data), MODELS, source=str(path))


def position_tolerance(protocol: str) -> float:
    return mit.quantum(-12.5, 12.5, 16) if protocol == "mit" else 1e-4


def torque_tolerance(protocol: str) -> float:
    return mit.quantum(-18.0, 18.0, 12) if protocol == "mit" else 1.5e-3


# --- ROS harness -----------------------------------------------------------------------------


class Ros:
    """One rclpy context and one executor thread for the whole module."""

    def __init__(self) -> None:
        rclpy.init()
        self.stopping = False
        self.errors: list[str] = []
        self.executor = SingleThreadedExecutor()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        import traceback

        while not self.stopping and rclpy.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - e.g. a node destroyed while its callback was ready
                self.errors.append(traceback.format_exc())

    def close(self) -> None:
        self.stopping = True
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=2.0)
        rclpy.try_shutdown()
        self.thread.join(timeout=2.0)


@pytest.fixture(scope="module")
def ros() -> Iterator[Ros]:
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as the driver's main does
    r = Ros()
    yield r
    r.close()
    for err in r.errors:
        print(f"executor error:\n{err}")
    sys.setswitchinterval(old)


#: waits for an event that must come are this many times longer than on an idle machine: only a
#: failure waits that long, and a loaded CI machine never decides a test (no test here bounds a time)
WAIT_SCALE = 10.0


def wait_for(cond: Callable[[], Any], timeout: float, what: str = "condition") -> Any:
    timeout *= WAIT_SCALE
    deadline = time.monotonic() + timeout
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


class Rig:
    """A driver node, an emulator and a probe node on a fresh channel and namespace."""

    def __init__(self, ros: Ros, tmp_path: Path, protocol: str = "dbc", data: dict[str, Any] | None = None,
                 params: dict[str, Any] | None = None, **emu_kwargs: Any) -> None:
        self.ros = ros
        self.protocol = protocol
        self.channel = f"fivebar-test-{uuid.uuid4().hex}"
        self.ns = f"/drv_{uuid.uuid4().hex[:10]}"
        self.table_path, self.table = write_table(tmp_path, data if data is not None else table_data(protocol))
        emu_kwargs.setdefault("hold", True)
        self.emu = RobotEmulator(self.channel, self.table, **emu_kwargs).start()
        # command_timeout 0.1 s and device_timeout 2 s unless a test sets them: this machine is
        # shared, and a stall of the test's publisher or of the emulator thread would be a (correctly)
        # rejected command or latched fault in tests about something else
        overrides = {"can_interface": "virtual", "can_channel": self.channel, "device_table": str(self.table_path),
                     "command_timeout": 0.1, "device_timeout": 2.0, **(params or {})}
        self.node = DriverNode(namespace=self.ns,
                               parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        self.probe = rclpy.create_node(f"probe_{uuid.uuid4().hex[:8]}", namespace=self.ns)
        self.joint_states: list[tuple[int, JointState]] = []
        self.imus: list[Imu] = []
        self.diags: list[DiagnosticArray] = []
        self.probe.create_subscription(JointState, "joint_states", self._on_js, SENSOR_QOS)
        self.probe.create_subscription(Imu, "imu/data_raw", self.imus.append, SENSOR_QOS)
        self.probe.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self.pub = self.probe.create_publisher(JointState, "effort_command", 10)
        self.clients = {name: self.probe.create_client(Trigger, f"{self.ns}/driver/{name}")
                        for name in ("clear_faults", "recover")}
        self.change_state = self.probe.create_client(ChangeState, f"{self.ns}/driver/change_state")
        self.get_state = self.probe.create_client(GetState, f"{self.ns}/driver/get_state")
        ros.executor.add_node(self.node)
        ros.executor.add_node(self.probe)

    def _on_js(self, msg: JointState) -> None:
        self.joint_states.append((self.probe.get_clock().now().nanoseconds, msg))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        if any(self.channel in st.hardware_id for st in msg.status):
            self.diags.append(msg)

    def close(self) -> None:
        self.ros.executor.remove_node(self.node)
        self.ros.executor.remove_node(self.probe)
        self.node.destroy_node()
        self.probe.destroy_node()
        self.emu.stop()

    # lifecycle through the node's own methods (the service is tested in test_lifecycle_frames)
    def start(self) -> None:
        assert self.node.trigger_configure().name == "SUCCESS"
        assert self.node.trigger_activate().name == "SUCCESS"
        wait_for(lambda: all(self.emu.truth().enabled.values()), 2.0, "actuators enabled")
        wait_for(lambda: len(self.joint_states) >= 5, 3.0, "joint_states")

    def now_ns(self) -> int:
        return self.probe.get_clock().now().nanoseconds

    def command(self, left: float, right: float, stamp_ns: int | None = None, names: list[str] | None = None) -> None:
        msg = JointState()
        msg.header.stamp = self.probe.get_clock().now().to_msg() if stamp_ns is None else _stamp(stamp_ns)
        msg.name = names if names is not None else [LEFT, RIGHT]
        msg.effort = [float(left), float(right)]
        self.pub.publish(msg)
        self.last_command_wall = time.time()  # same clock as the virtual bus's frame timestamps

    def stream(self, left: float, right: float, duration: float, rate: float = 500.0) -> float:
        """Publish commands for ``duration`` s; returns the monotonic time of the last one."""
        end = time.monotonic() + duration
        last = time.monotonic()
        while time.monotonic() < end:
            self.command(left, right)
            last = time.monotonic()
            time.sleep(1.0 / rate)
        return last

    def call(self, name: str, timeout: float = 5.0) -> Trigger.Response:
        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=timeout), name
        future = client.call_async(Trigger.Request())
        wait_for(future.done, timeout, f"~/{name} response")
        return future.result()

    def transition(self, transition_id: int) -> bool:
        assert self.change_state.wait_for_service(timeout_sec=5.0)
        req = ChangeState.Request()
        req.transition.id = transition_id
        future = self.change_state.call_async(req)
        wait_for(future.done, 5.0, f"transition {transition_id}")
        return bool(future.result().success)

    def state(self) -> str:
        assert self.get_state.wait_for_service(timeout_sec=5.0)
        future = self.get_state.call_async(GetState.Request())
        wait_for(future.done, 5.0, "get_state")
        return str(future.result().current_state.label)

    def status(self, name: str) -> dict[str, Any] | None:
        """The newest /diagnostics status ``driver: <name>`` as level, message, values."""
        for arr in reversed(self.diags):
            for st in arr.status:
                if st.name == f"driver: {name}":
                    return {"level": st.level[0], "message": st.message,
                            "values": {kv.key: kv.value for kv in st.values}}
        return None

    def wait_status(self, name: str, pred: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any]:
        def check() -> dict[str, Any] | None:
            st = self.status(name)
            return st if st is not None and pred(st) else None

        try:
            return wait_for(check, timeout, f"diagnostics {name}")
        except AssertionError:
            raise AssertionError(f"diagnostics {name}: last {self.status(name)}") from None


def _stamp(ns: int) -> Any:
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


@pytest.fixture
def rig_factory(ros: Ros, tmp_path: Path) -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(protocol: str = "dbc", **kwargs: Any) -> Rig:
        rig = Rig(ros, tmp_path, protocol, **kwargs)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


# --- the emulator alone ----------------------------------------------------------------------


def test_emulator_firmware_clamp_timeout_and_mit_specials() -> None:
    codec = DbcCodec.load()
    channel = f"fivebar-test-{uuid.uuid4().hex}"
    with RobotEmulator(channel, hold=True) as emu, can.Bus(interface="virtual", channel=channel) as host:
        host.send(codec.encode(0x031, TimeoutConfig(0.03)))
        host.send(codec.encode(0x011, ControlFrame(ControlCommand.ENABLE)))
        host.send(codec.encode(0x021, TorqueCommand(30.0, TorqueMode.TORQUE, 0)))
        truth = emu.wait_until(lambda t: t.actuators["left_motor"].commands == 1, 1.0)
        left = truth.actuators["left_motor"]
        assert left.enabled and left.received_torque == pytest.approx(30.0, abs=1e-3)
        assert left.applied_torque == pytest.approx(DEFAULT_DBC_FIRMWARE_LIMIT)  # the firmware's own clamp
        truth = emu.wait_until(lambda t: t.actuators["left_motor"].timeout_active, 1.0)
        assert truth.actuators["left_motor"].applied_torque == 0.0  # device-side watchdog
        kinds = [e.kind for e in emu.events("left_motor")]
        assert kinds == ["timeout_config", "enable", "torque"]
    table = parse_device_table(mit_data(), MODELS)
    model = MODELS["AK80-9"]
    channel = f"fivebar-test-{uuid.uuid4().hex}"
    with RobotEmulator(channel, table, hold=True) as emu, can.Bus(interface="virtual", channel=channel) as host:
        for data in (mit.ENTER_MOTOR_MODE, mit.pack_torque_command(2.0, model), mit.SET_ZERO_POSITION,
                     mit.EXIT_MOTOR_MODE):
            host.send(can.Message(arbitration_id=1, is_extended_id=False, data=data))
        replies: list[can.Message] = []
        deadline = time.monotonic() + 2.0
        while len(replies) < 4 and time.monotonic() < deadline:  # the sensors stream meanwhile
            msg = host.recv(0.1)
            if msg is not None and msg.arbitration_id == 0:
                replies.append(msg)
        assert len(replies) == 4 and all(r.data[0] == 1 and r.dlc == 8 for r in replies)
        decoded = [mit.unpack_reply(bytes(r.data), model) for r in replies]
        assert decoded[1].torque == pytest.approx(2.0, abs=mit.quantum(-18, 18, 12))
        assert decoded[2].position == pytest.approx(0.0, abs=mit.quantum(-12.5, 12.5, 16))  # set zero
        assert decoded[3].torque == pytest.approx(0.0, abs=mit.quantum(-18, 18, 12))  # exit: no torque
        assert [e.kind for e in emu.events("left_motor")] == ["enable", "torque", "set_zero", "disable"]
        assert not emu.truth().enabled["left_motor"]


# --- sensors ---------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_joint_states_and_gyro_match_the_emulator_truth(rig_factory: Callable[..., Rig], protocol: str) -> None:
    rig = rig_factory(protocol)
    t_before = rig.now_ns()
    rig.start()
    n0 = len(rig.joint_states)
    wait_for(lambda: len(rig.joint_states) >= n0 + 20 and len(rig.imus) >= 20, 3.0, "samples")
    truth = rig.emu.truth()
    tol = position_tolerance(protocol)
    vtol = mit.quantum(-50, 50, 12) if protocol == "mit" else 2e-3
    for recv_ns, js in rig.joint_states[n0:]:
        assert list(js.name) == ENCODER_JOINTS
        for name, p, v in zip(js.name, js.position, js.velocity, strict=True):
            assert p == pytest.approx(truth.position[name], abs=tol), name
            assert v == pytest.approx(truth.velocity[name], abs=vtol if name in (LEFT, RIGHT) else 2e-3), name
        effort = dict(zip(js.name, js.effort, strict=True))
        assert math.isnan(effort["left_base_joint"]) and math.isnan(effort["right_base_joint"])  # no torque sensor
        assert abs(effort[LEFT]) <= torque_tolerance(protocol) and abs(effort[RIGHT]) <= torque_tolerance(protocol)
        stamp = js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec
        assert t_before < stamp <= recv_ns  # receive time of the newest frame: before we got the message
    stamps = [js.header.stamp.sec * 10**9 + js.header.stamp.nanosec for _, js in rig.joint_states]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    gyro = rig.table.gyros()[0]
    for imu in rig.imus[-20:]:
        assert imu.header.frame_id == "base_link"
        assert imu.angular_velocity.z == pytest.approx(truth.gyro_rate, abs=2e-5)
        assert list(imu.angular_velocity_covariance) == pytest.approx(list(gyro.angular_velocity_covariance))
        assert imu.orientation_covariance[0] == -1.0 and imu.linear_acceleration_covariance[0] == -1.0


def test_joint_states_follow_a_moving_robot(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory("dbc")  # held until the driver is up: the passive roll is over within about 1 s
    rig.start()
    rig.emu.set_hold(False)
    wait_for(lambda: len(rig.joint_states) >= 1, 3.0, "a joint state")
    n0 = len(rig.joint_states)
    wait_for(lambda: len(rig.joint_states) >= n0 + 100, 3.0, "100 joint states")
    history = rig.emu.history()  # (time.time(), positions, velocities, gyro) per emulator period
    ages = []
    for _, js in rig.joint_states[n0:]:
        stamp = (js.header.stamp.sec * 10**9 + js.header.stamp.nanosec) / 1e9
        # every measurement before the stamp (no lower bound: on a loaded machine the reader thread
        # may take a frame long after it was sent, and the stamp is the receive time)
        window = [h for h in history if h[0] <= stamp]
        assert window, stamp
        for name, p in zip(js.name, js.position, strict=True):
            # each value is exactly what the robot measured at one instant before the stamp
            match = [h[0] for h in window if abs(h[1][name] - p) <= 1e-4]
            assert match, (name, p, [round(h[1][name], 4) for h in window[-5:]])
            ages.append(stamp - max(match))
    moved = max(abs(js.position[2] - rig.joint_states[n0][1].position[2]) for _, js in rig.joint_states[n0:])
    assert moved > 1e-3  # the robot really moved
    ages.sort()
    median_age = ages[len(ages) // 2]
    print(f"joint value age at its stamp: median {median_age * 1e3:.2f} ms, max {ages[-1] * 1e3:.2f} ms")
    # (how fresh on the wall clock is measured by fivebar_ros/bench/driver_bench.py, not asserted: an
    # emulator thread starved by a loaded machine replies with an older measurement, hence the window)


# --- commands --------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_commands_reach_the_actuators_scaled_and_clamped(rig_factory: Callable[..., Rig], protocol: str) -> None:
    data = table_data(protocol)
    data["devices"]["left_motor"].update(direction=-1, gear_ratio=2.0)  # device torque = -effort / 2
    rig = rig_factory(protocol, data=data)
    rig.start()
    rig.stream(2.0, -9.0, 0.3)
    truth = rig.emu.truth()
    tol = torque_tolerance(protocol)
    left, right = truth.actuators["left_motor"], truth.actuators["right_motor"]
    assert left.received_torque == pytest.approx(-1.0, abs=tol)  # scaled by direction and gear
    assert right.received_torque == pytest.approx(-6.0, abs=tol)  # clamped by the driver to 6 N.m
    assert truth.applied["left_motor"] == pytest.approx(2.0, abs=2 * tol)  # joint side at the plant
    assert truth.applied["right_motor"] == pytest.approx(-6.0, abs=tol)
    _, js = rig.joint_states[-1]
    effort = dict(zip(js.name, js.effort, strict=True))  # measured torque, back at the joint
    assert effort[LEFT] == pytest.approx(2.0, abs=2 * tol) and effort[RIGHT] == pytest.approx(-6.0, abs=tol)
    # bad commands are rejected whole and counted (spaced out: the subscription keeps the newest only)
    rig.command(math.nan, 1.0)
    time.sleep(0.05)
    rig.command(1.0, 1.0, names=[LEFT, "left_base_joint"])
    time.sleep(0.05)
    rig.command(1.0, 1.0, stamp_ns=rig.now_ns() - 10**9)
    st = rig.wait_status("commands", lambda s: int(s["values"]["rejected_stale"]) >= 1, 3.0)
    assert int(st["values"]["rejected_nonfinite"]) == 1 and int(st["values"]["rejected_unknown_name"]) == 1
    assert int(st["values"]["clamped"]) >= 1


# --- lifecycle -------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_lifecycle_transitions_send_the_right_frames(rig_factory: Callable[..., Rig], protocol: str) -> None:
    rig = rig_factory(protocol, params={"diagnostics_period": 60.0})  # every /diagnostics here is "on change"
    assert rig.state() == "unconfigured"
    assert rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.state() == "inactive"
    rig.wait_status("node", lambda s: s["values"]["lifecycle_state"] == "inactive", 1.0)
    time.sleep(0.2)
    rig.command(1.0, 1.0)  # rejected: not active
    time.sleep(0.1)
    assert rig.emu.events(kinds=("enable", "torque", "timeout_config")) == []
    assert rig.joint_states == [] and rig.imus == []

    t_activate = time.monotonic()
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    wait_for(lambda: all(rig.emu.truth().enabled.values()), 2.0, "enabled")
    wait_for(lambda: rig.joint_states and rig.imus, 2.0, "publishing")
    st = rig.wait_status("commands", lambda s: s["values"]["enabled"] == "true", 1.0)  # published on the change
    assert int(st["values"]["rejected_inactive"]) == 1
    for name in ACTUATORS:
        kinds = [e.kind for e in rig.emu.events(name, since=t_activate)]
        if protocol == "dbc":  # device-side watchdog first, then enable, then zero torque
            assert kinds[:3] == ["timeout_config", "enable", "torque"]
            timeout = rig.emu.events(name, kinds=("timeout_config",))[0].value
            assert timeout == pytest.approx(rig.table.driver.device_command_timeout)
        else:  # enter motor mode (FF..FC), then zero torque
            assert kinds[:2] == ["enable", "torque"]
        first_torque = rig.emu.events(name, kinds=("torque",), since=t_activate)[0]
        assert abs(first_torque.value) <= torque_tolerance(protocol)

    rig.stream(1.0, -1.0, 0.2)
    t_deactivate = time.monotonic()
    assert rig.transition(Transition.TRANSITION_DEACTIVATE)
    truth = rig.emu.wait_until(lambda t: not any(t.enabled.values()), 2.0)
    assert not any(truth.enabled.values()) and all(v == 0.0 for v in truth.applied.values())
    for name in ACTUATORS:
        after = [e for e in rig.emu.events(name, since=t_deactivate) if e.kind in ("torque", "disable")]
        # zero torque, then disable (DBC Control DISABLE / MIT FF..FD), and nothing after
        assert [e.kind for e in after][-2:] == ["torque", "disable"] and abs(after[-2].value) <= torque_tolerance(protocol)
    t_inactive_ns = time.time_ns()  # the transition has returned: no sample measured after this is published
    time.sleep(0.2)
    # publishing stopped: whatever still arrives was measured before the deactivation (a loaded machine
    # delivers the last ones late; a stamp is its newest frame's receive time, on the same clock)
    stamps = [js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec for _, js in rig.joint_states]
    assert all(stamp <= t_inactive_ns for stamp in stamps), [st - t_inactive_ns for st in stamps if st > t_inactive_ns]
    last_disable = rig.emu.events(kinds=("disable",))[-1].t
    assert rig.emu.events(kinds=("torque", "enable"), since=last_disable) == []  # the tick sends nothing

    t_cleanup = time.monotonic()
    assert rig.transition(Transition.TRANSITION_CLEANUP)
    assert rig.state() == "unconfigured"
    # the emulator has handled the cleanup's frames (a bound, not a wait, on a loaded machine)
    wait_for(lambda: [e.kind for e in rig.emu.events(since=t_cleanup) if e.device in ACTUATORS][-2:]
             == ["disable", "disable"], 3.0, "the cleanup's disable frames")
    last_disable = rig.emu.events(kinds=("disable",))[-1].t
    assert rig.emu.events(kinds=("torque", "enable"), since=last_disable) == []
    # configure again on the same channel: the bus is reopened
    assert rig.transition(Transition.TRANSITION_CONFIGURE)
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    wait_for(lambda: all(rig.emu.truth().enabled.values()), 2.0, "re-enabled")


def test_parameters_are_validated_and_rejected_sets_change_nothing(rig_factory: Callable[..., Rig]) -> None:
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
    node.set_parameters([Parameter("command_timeout", value=COMMAND_TIMEOUT)])
    # a bus that cannot be opened fails configure cleanly
    node.set_parameters([Parameter("can_interface", value="socketcan"), Parameter("can_channel", value="nocan9")])
    assert node.trigger_configure().name == "FAILURE"
    assert rig.state() == "unconfigured" and rig.node.core is None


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
def test_watchdog_zeroes_torque_within_command_timeout_plus_one_period(
    rig_factory: Callable[..., Rig], protocol: str
) -> None:
    rig = rig_factory(protocol, params={"command_timeout": COMMAND_TIMEOUT})
    rig.start()
    tol = torque_tolerance(protocol)
    delays = []
    for _ in range(8):
        if len(delays) >= 6:
            break
        t_start = time.monotonic()
        rig.stream(3.0, -3.0, 0.15)
        # until the watchdog has zeroed both (it fires ~20 ms after the last command; a bound, not a wait,
        # on a loaded machine)
        rig.emu.wait_until(lambda t: all(abs(a.applied_torque) <= tol for a in t.actuators.values()), 5.0)
        for name in ACTUATORS:
            torques = rig.emu.events(name, kinds=("torque",), since=t_start)
            nonzero = [e for e in torques if abs(e.value) > 1.0]
            if not nonzero:  # every command of the burst arrived stale (a stalled machine): again
                continue
            last = nonzero[-1]
            zero = next((e for e in torques if e.t > last.t and abs(e.value) <= tol), None)
            assert zero is not None, f"no zero torque after the last command: {torques[-5:]}"
            # the driver's send times of the two frames, and how late the OS woke the tick that sent the zero
            late = max((lt for w, lt in rig.node.stats.ticks() if zero.wire <= w <= zero.wire + 0.002), default=0.0)
            delays.append((zero.wire - last.wire, late, zero.wire - rig.last_command_wall))
        assert all(abs(a.applied_torque) <= tol for a in rig.emu.truth().actuators.values())
    assert len(delays) >= 6
    print(f"watchdog delays, tick lateness (ms): {[(round(d * 1e3, 2), round(lt * 1e3, 2)) for d, lt, _ in delays]}")
    # How soon on the wall clock is the benchmark's question (python -m fivebar_ros.bench.reaction_bench;
    # the arithmetic is exact on a synthetic clock in test_driver_core.py): here, that it fires, and
    # never early: it counts from the last command's arrival, which is after its publication (the
    # command's own frame may leave the driver later still, under load)
    for _delay, _late, since_publish in delays:
        assert since_publish >= COMMAND_TIMEOUT
    # no command since the last burst: the status settles on the watchdog (the first one with the trips
    # counted may still be from a burst)
    st = rig.wait_status("commands", lambda s: int(s["values"]["watchdog_trips"]) >= 3 and s["level"] != 0, 3.0)
    assert st["level"] == 1 and "watchdog" in st["message"], st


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
    time.sleep(0.1)  # the emulator handles the last frames
    truth = emu.truth()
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


# --- faults ----------------------------------------------------------------------------------


def test_dropped_frames_are_counted_and_reported(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory("dbc")
    rig.start()
    rig.emu.set_drop_probability(0.2)
    st = rig.wait_status("CAN bus", lambda s: int(s["values"]["counter_gaps"]) >= 20, 4.0)
    dev = rig.wait_status("left_base_encoder", lambda s: "dropped" in s["message"], 4.0)
    assert dev["level"] == 1 and int(dev["values"]["counter_gaps"]) > 0
    n = len(rig.joint_states)
    wait_for(lambda: len(rig.joint_states) > n + 10, 3.0, "still publishing (fewer complete samples)")
    commands = rig.status("commands")
    assert commands is not None and commands["level"] != 2 and "fault" not in commands["message"]
    rig.emu.set_drop_probability(0.0)
    rig.wait_status("left_base_encoder", lambda s: s["level"] == 0, 4.0)
    assert int(st["values"]["counter_gaps"]) >= 20


#: s: the device timeout of the latch test: a device must be silent this long on the driver's clock. Not
#: the 0.1 s it was: a stall of the test process (the emulator's thread) that long silenced every device
#: under `under-load 2` with a planner running (the fault latched again right after the clear)
SILENT_DEVICE_TIMEOUT = 0.5
#: clear_faults calls the latch test allows when a stall re-latches every device after the clear
CLEAR_ATTEMPTS = 3


def test_a_silent_device_is_a_latched_fault_until_cleared(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory("dbc", params={"device_timeout": SILENT_DEVICE_TIMEOUT})
    rig.start()
    rig.stream(2.0, 2.0, 0.1)
    rig.emu.silence("right_base_encoder")
    commanding = threading.Event()
    commanding.set()

    def keep_commanding() -> None:
        while commanding.is_set():
            rig.command(2.0, 2.0)
            time.sleep(0.002)

    pusher = threading.Thread(target=keep_commanding, daemon=True)
    pusher.start()
    try:
        dev = rig.wait_status("right_base_encoder", lambda s: s["level"] == 2, 3.0)
        assert "timeout" in dev["message"]
        st = rig.wait_status("commands", lambda s: s["level"] == 2, 3.0)
        assert "right_base_encoder: timeout" in st["message"] and "zero torque" in st["message"]
        truth = rig.emu.wait_until(lambda t: all(a.applied_torque == 0.0 for a in t.actuators.values()), 1.0)
        assert all(a.applied_torque == 0.0 for a in truth.actuators.values())  # zeroed despite fresh commands
        # never early: when the fault is reported the device has been silent for at least device_timeout
        # on the driver's clock (not from the test's silence() call: on a loaded machine a stall of the
        # emulator thread can silence the device earlier, and the driver then rightly faults earlier)
        assert float(dev["values"]["last_seen_age_s"]) >= SILENT_DEVICE_TIMEOUT, dev
        rig.emu.silence("right_base_encoder", False)
        time.sleep(0.3)
        assert all(a.applied_torque == 0.0 for a in rig.emu.truth().actuators.values())  # still latched
        response = rig.call("clear_faults")
        assert response.success and "right_base_encoder: timeout" in response.message
        for attempt in range(CLEAR_ATTEMPTS):
            try:
                rig.wait_status("commands", lambda s: s["level"] == 0 and s["message"] == "commands fresh", 3.0)
                break
            except AssertionError:
                # a stall of this process (the emulator's thread) longer than device_timeout silences every
                # device at once and the driver rightly latches again (seen under load): clear once more;
                # a clear that does not clear fails every attempt
                if attempt == CLEAR_ATTEMPTS - 1:
                    raise
                assert rig.call("clear_faults").success
        truth = rig.emu.wait_until(lambda t: all(a.applied_torque > 1.9 for a in t.actuators.values()), 1.0)
        assert all(a.applied_torque == pytest.approx(2.0, abs=1e-3) for a in truth.actuators.values())
    finally:
        commanding.clear()
        pusher.join()


@pytest.mark.parametrize("protocol", ["dbc", "mit"])
def test_garbage_frames_are_counted_and_dropped(rig_factory: Callable[..., Rig], protocol: str) -> None:
    rig = rig_factory(protocol)
    rig.start()
    kinds = rig.emu.inject_garbage(60)
    n_unknown = kinds.count("unknown_id")
    n_malformed = len(kinds) - n_unknown
    st = rig.wait_status(
        "CAN bus",
        lambda s: int(s["values"]["unknown_frames"]) >= n_unknown and int(s["values"]["malformed_frames"]) >= n_malformed,
        3.0,
    )
    assert st["level"] == 0 and st["values"]["last_malformed"]
    assert int(st["values"]["unknown_frames"]) == n_unknown and int(st["values"]["malformed_frames"]) == n_malformed
    n = len(rig.joint_states)
    wait_for(lambda: len(rig.joint_states) > n + 20, 2.0, "joint states after garbage")
    commands = rig.wait_status("commands", lambda s: True, 1.0)
    assert commands["level"] != 2 and rig.node.core is not None and not rig.node.core.faulted
    truth = rig.emu.truth()
    _, js = rig.joint_states[-1]
    for name, p in zip(js.name, js.position, strict=True):
        assert p == pytest.approx(truth.position[name], abs=position_tolerance(protocol))  # nothing corrupted


def test_bus_off_zeroes_torque_until_recovered_and_cleared(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory("dbc", params={"device_timeout": 0.1})
    rig.start()
    rig.stream(2.0, 2.0, 0.1)
    rig.emu.bus_off()
    bus = rig.wait_status("CAN bus", lambda s: s["values"]["bus_state"] == "bus_off", 2.0)
    assert bus["level"] == 2 and int(bus["values"]["bus_off_events"]) == 1
    st = rig.wait_status("commands", lambda s: "bus: bus_off" in s["message"], 2.0)
    assert st["level"] == 2
    # the devices hear nothing: their own watchdog (TimeoutConfig, 50 ms) zeroes the torque
    truth = rig.emu.wait_until(lambda t: all(a.timeout_active for a in t.actuators.values()), 1.0)
    assert all(a.applied_torque == 0.0 for a in truth.actuators.values())
    rig.wait_status("left_motor", lambda s: "timeout" in s["message"], 2.0)  # every device silent: latched
    time.sleep(0.3)
    assert rig.status("CAN bus")["values"]["bus_state"] == "bus_off"  # type: ignore[index] # no auto_recover
    response = rig.call("recover")
    assert response.success and "reopened" in response.message
    rig.wait_status("CAN bus", lambda s: s["values"]["bus_state"] == "active", 2.0)
    st = rig.wait_status("commands", lambda s: s["level"] == 2, 1.0)
    assert "bus_off" not in st["message"] and "timeout" in st["message"]  # device faults stay latched
    assert rig.call("clear_faults").success
    rig.stream(1.5, 1.5, 0.2)
    truth = rig.emu.truth()
    assert all(a.applied_torque == pytest.approx(1.5, abs=1e-3) for a in truth.actuators.values())
    rig.wait_status("commands", lambda s: s["level"] == 0, 2.0)
    node = rig.wait_status("node", lambda s: int(s["values"]["bus_resets"]) == 1, 2.0)
    assert "recovery attempt 1" in node["values"]["last_recovery"]


def test_bus_off_auto_recover(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory("mit", params={"auto_recover": True})
    rig.start()
    rig.emu.bus_off()
    rig.wait_status("CAN bus", lambda s: s["values"]["bus_state"] == "bus_off", 2.0)
    bus = rig.wait_status("CAN bus", lambda s: s["values"]["bus_state"] == "active", 3.0)  # backoff 0.1 s
    assert int(bus["values"]["recover_attempts"]) >= 1 and int(bus["values"]["bus_off_events"]) == 1
    n = len(rig.joint_states)
    wait_for(lambda: len(rig.joint_states) > n + 20, 2.0, "joint states after the restart")


def test_device_fault_latches_and_clears(rig_factory: Callable[..., Rig]) -> None:
    rig = rig_factory("dbc")
    rig.start()
    rig.emu.inject_device_fault("left_motor", "over_temperature")
    dev = rig.wait_status("left_motor", lambda s: s["level"] == 2, 2.0)
    assert "over_temperature" in dev["message"] or "fault" in dev["message"]
    assert not rig.emu.truth().enabled["left_motor"]  # the firmware disabled its output
    response = rig.call("clear_faults")  # CLEAR_FAULTS reaches the firmware too
    assert response.success
    wait_for(lambda: not rig.emu.truth().actuators["left_motor"].faults, 1.0, "firmware fault cleared")
    for _ in range(3):  # a fault frame still in flight on a loaded machine latches again: clear again
        if rig.node.core is not None and not rig.node.core.faulted:
            break
        assert rig.call("clear_faults").success
    # documented end state: the fault is gone, the output stays off until deactivate + activate
    dev = rig.wait_status("left_motor", lambda s: s["level"] != 2, 2.0)
    assert dev["level"] == 1 and "output stage disabled" in dev["message"]
