"""fivebar_ros.diagnostics: names, hardware ids, FrequencyStatus / TimeStampStatus on a synthetic clock.

Also the controller's cycle summary (fivebar_ros.control.supervisor.cycle_status), the driver's
status names (DriverCore) and config/diagnostic_aggregator.yaml against the names the nodes emit.
ROS-free.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import yaml

from fivebar_ros import diagnostics as D
from fivebar_ros.control.supervisor import FAULT_LEVELS, CycleOutput, Fault, cycle_status
from fivebar_ros.errors import ConfigError
from fivebar_ros.resources import config_dir
from fivebar_ros.topics import NODE_CONTROLLER, NODE_DRIVER, NODE_ESTIMATOR, NODE_MOCK_DRIVER

S = 1_000_000_000  # ns per s
MS = 1_000_000


# -- names and hardware ids -------------------------------------------------------------------------

def test_status_names_are_node_colon_component() -> None:
    assert D.status_name("estimator", "imu") == "estimator: imu"
    # a namespaced or fully qualified node name: the node's own name, as diagnostic_updater uses
    assert D.status_name("/robot1/estimator", "imu") == "estimator: imu"
    assert D.status_name("/controller", "control") == "controller: control"
    assert D.component_of("driver: CAN bus") == "CAN bus"
    assert D.component_of("no node") == "no node"
    renamed = D.for_node([{"name": "driver: gyro", "level": 0}], "left_driver")
    assert renamed == [{"name": "left_driver: gyro", "level": 0}]
    with pytest.raises(ConfigError, match="must not be empty"):
        D.status_name("driver", " ")
    with pytest.raises(ConfigError, match="node name"):
        D.status_name("/", "x")


def test_hardware_ids() -> None:
    assert D.can_bus_hardware_id("socketcan", "can0") == "socketcan:can0"
    ids = {"control": 0x011, "command": 0x021, "feedback": 0x101, "heartbeat": 0x701}
    assert D.can_device_hardware_id("can0", "left_motor", ids) == "can0:left_motor:0x011"
    # MIT: the reply id is the host's CAN_MASTER, shared by every motor: the motor's id is its command id
    assert D.can_device_hardware_id("can0", "right_motor", {"command": 0x002, "reply": 0x000}) == "can0:right_motor:0x002"
    with pytest.raises(ConfigError, match="no CAN ids"):
        D.can_device_hardware_id("can0", "x", {})


def test_make_status_and_merge() -> None:
    st = D.make_status("/estimator", "imu", "/estimator", D.WARN, "late", {"n": 3, "ok": True, "x": 0.5})
    assert st == {"name": "estimator: imu", "hardware_id": "/estimator", "level": 1, "message": "late",
                  "values": {"n": "3", "ok": "true", "x": "0.5"}}
    with pytest.raises(ConfigError, match="level"):
        D.make_status("n", "c", "h", 7, "", {})
    # diagnostic_updater's mergeSummary: the worst level; messages of the non-OK parts joined
    assert D.merge_summary([(0, "fine"), (1, "slow"), (0, "ok too"), (2, "broken"), (1, "late")]) == \
        (2, "slow; broken; late")
    assert D.merge_summary([(0, "a"), (0, "b")]) == (0, "a; b")
    assert D.merge_summary([(0, "a"), (1, "")]) == (1, "a")
    assert D.merge_checks((0, "a", {"k": "1"}), (1, "b", {"k": "2", "j": "3"})) == (1, "b", {"k": "2", "j": "3"})
    assert D.informational((2, "bad", {"k": "v"})) == (0, "", {"k": "v"})


# -- FrequencyStatus ----------------------------------------------------------------------------------

def _run_rate(fs: D.FrequencyStatus, t0: int, hz: float, seconds: int, report_every: int = S) -> tuple[int, D.Check]:
    """Events at ``hz`` on the synthetic clock, a report every ``report_every`` ns; the last report."""
    t, next_report = t0, t0 + report_every
    period = round(S / hz) if hz > 0 else None
    end = t0 + seconds * S
    last: D.Check = (D.OK, "", {})
    next_event = t0 + (period or end + 1)
    while t < end:
        t = min(next_event, next_report)
        if t == next_event:
            fs.tick()
            next_event += period or end + 1
        if t == next_report:
            last = fs.run(t)
            next_report += report_every
    return t, last


def test_frequency_status_levels_on_a_synthetic_clock() -> None:
    fs = D.FrequencyStatus(min_freq=450.0, max_freq=550.0, tolerance=0.1, window=5)
    assert fs.run(0)[:2] == (D.ERROR, "No events recorded.")  # nothing yet, no window yet
    assert fs.started
    t, (level, msg, values) = _run_rate(fs, 0, 500.0, 10)
    assert (level, msg) == (D.OK, "Desired frequency met")
    assert float(values["Actual frequency (Hz)"]) == pytest.approx(500.0, rel=1e-3)
    assert values["Duration of window (s)"] == "5.000000"  # the last 5 reports
    assert values["Events in window"] == "2500"
    assert values["Minimum acceptable frequency (Hz)"] == "405.000000"
    assert values["Maximum acceptable frequency (Hz)"] == "605.000000"
    assert "Target frequency (Hz)" not in values
    # the rate drops to 300 Hz: too low once the window holds mostly the slow part
    t, (level, msg, values) = _run_rate(fs, t, 300.0, 5)
    assert (level, msg) == (D.WARN, "Frequency too low.")
    assert float(values["Actual frequency (Hz)"]) == pytest.approx(300.0, rel=1e-3)
    t, (level, msg, _v) = _run_rate(fs, t, 700.0, 5)
    assert (level, msg) == (D.WARN, "Frequency too high.")
    # silence for a whole window: ERROR
    t, (level, msg, values) = _run_rate(fs, t, 0.0, 5)
    assert (level, msg) == (D.ERROR, "No events recorded.") and values["Events in window"] == "0"
    assert values["Events since startup"] == str(5000 + 1500 + 3500)


def test_frequency_status_tolerance_bounds_are_inclusive_and_exact() -> None:
    """500 Hz target, 10 %: 450 Hz is the lowest rate still met, on exact integer-ns arithmetic."""
    for hz, expected in ((450.0, D.OK), (449.0, D.WARN), (550.0, D.OK), (551.0, D.WARN)):
        fs = D.FrequencyStatus(500.0, 500.0, tolerance=0.1, window=1)
        fs.clear(0)
        for _ in range(int(hz)):
            fs.tick()
        level, _msg, values = fs.run(S)
        assert level == expected, (hz, values)
        assert values["Target frequency (Hz)"] == "500.000000"


def test_frequency_status_clock_going_back_restarts_and_bad_settings_raise() -> None:
    fs = D.FrequencyStatus(1.0)
    fs.clear(10 * S)
    fs.tick()
    assert fs.run(5 * S)[:2] == (D.WARN, "No frequency window yet.")  # a restarted simulation
    fs.tick()
    assert fs.run(6 * S)[:2] == (D.OK, "Desired frequency met")
    assert "Maximum acceptable frequency (Hz)" not in fs.run(7 * S)[2]  # no upper bound
    for kwargs, match in (({"min_freq": -1.0}, "min_freq"), ({"min_freq": 5.0, "max_freq": 1.0}, "max_freq"),
                          ({"min_freq": 1.0, "tolerance": 1.5}, "tolerance"), ({"min_freq": 1.0, "window": 0}, "window"),
                          ({"min_freq": math.nan}, "min_freq")):
        with pytest.raises(ConfigError, match=match):
            D.FrequencyStatus(**kwargs)  # type: ignore[arg-type]
    fs = D.FrequencyStatus(10.0, 20.0)
    with pytest.raises(ConfigError, match="max_freq"):
        fs.set_bounds(30.0, 20.0)
    assert (fs.min_freq, fs.max_freq) == (10.0, 20.0)  # a rejected change changes nothing


# -- TimeStampStatus ---------------------------------------------------------------------------------

def test_timestamp_status_on_a_synthetic_clock() -> None:
    ts = D.TimeStampStatus(min_acceptable=-0.01, max_acceptable=0.05)
    assert ts.run()[:2] == (D.WARN, "No data since last update.")
    for k in range(100):  # 2 ms transport delay
        now = S + k * 2 * MS
        ts.tick(now - 2 * MS, now)
    level, msg, values = ts.run()
    assert (level, msg) == (D.OK, "Timestamps are reasonable.")
    assert values["Earliest timestamp delay (s)"] == "0.002000" and values["Latest timestamp delay (s)"] == "0.002000"
    # one late sample (60 ms old) and one from the future (20 ms ahead) in the next interval
    ts.tick(2 * S - 60 * MS, 2 * S)
    ts.tick(2 * S + 20 * MS, 2 * S)
    level, msg, values = ts.run()
    assert level == D.ERROR
    assert msg == "Timestamps too far in future seen.; Timestamps too far in past seen."
    assert values["Late diagnostic update count"] == "1" and values["Early diagnostic update count"] == "1"
    # the boundary itself is acceptable (delay == max_acceptable)
    ts.tick(3 * S - 50 * MS, 3 * S)
    assert ts.run()[0] == D.OK
    ts.tick(0, 4 * S)
    level, msg, values = ts.run()
    assert (level, msg) == (D.ERROR, "Zero timestamp seen.") and values["Zero seen diagnostic update count"] == "1"
    with pytest.raises(ConfigError, match="min_acceptable"):
        D.TimeStampStatus(0.1, 0.05)


def test_topic_status_within_a_gap() -> None:
    """An input that must come every 10 ms: rate and age merged into one check, prefixed keys."""
    topic = D.TopicStatus.within(0.010, prefix="joint_states ", future=0.001)
    assert topic.last == (D.OK, "", {}) and not topic.frequency.started
    t = 2 * MS
    topic.tick(t - MS, t)  # the first message starts the window
    assert topic.frequency.started
    for _ in range(499):  # 500 Hz, 1 ms latency
        t += 2 * MS
        topic.tick(t - MS, t)
    level, msg, values = topic.update(S)
    assert level == D.OK, msg
    assert values["joint_states Minimum acceptable frequency (Hz)"] == "90.000000"  # 100 Hz - 10 %
    assert values["joint_states Latest acceptable timestamp delay (s)"] == "0.010000"
    assert values["joint_states Earliest acceptable timestamp delay (s)"] == "-0.001000"
    # 50 Hz, samples 20 ms old: both too low and too old
    for _ in range(50):
        t += 20 * MS
        topic.tick(t - 20 * MS, t)
    level, msg, values = topic.update(2 * S)
    assert level == D.ERROR and msg.startswith("joint_states: ")
    assert "Timestamps too far in past seen." in msg
    # a receive time of 0 (sim clock not started): counted, its stamp not judged
    topic.tick(5 * MS, 0)
    assert topic.stamps is not None and topic.stamps.run()[:2] == (D.WARN, "No data since last update.")
    with pytest.raises(ConfigError, match="max_gap"):
        D.TopicStatus.within(0.0)


# -- the controller's summary ------------------------------------------------------------------------

def test_controller_cycle_status_levels() -> None:
    assert cycle_status(None, active=False)[:2] == (D.OK, "inactive: commanding nothing")
    assert cycle_status(None, active=True)[:2] == (D.OK, "active: no cycle yet")
    ok = CycleOutput(mode="cog", torque=np.array([0.5, -0.25]), contact_case="A", saturated=True, input_age=0.002)
    level, msg, values = cycle_status(ok, active=True)
    assert (level, msg) == (D.OK, "mode cog (torque saturated)")
    assert values["torque_N_m"] == "0.5 -0.25" and values["saturated"] == "true" and values["fault_code"] == "NONE"
    hold = CycleOutput(mode="hold", torque=np.zeros(2))
    assert cycle_status(hold, True)[:2] == (D.OK, "hold after landing: zero torque until ~/reset")
    held = CycleOutput(mode="hold", torque=np.array([1.0, -0.5]))
    assert cycle_status(held, True)[:2] == (D.OK, "hold after landing: the law's last torque (landing_hold), "
                                                  "then zero until ~/reset")
    for code in Fault:
        if code == Fault.NONE:
            continue
        out = CycleOutput(mode="fault", torque=np.zeros(2), fault_code=code, fault_text=f"bad {code.name}")
        level, msg, _ = cycle_status(out, True)
        assert level == FAULT_LEVELS[code] and code.name in msg and f"bad {code.name}" in msg
    assert FAULT_LEVELS[Fault.INPUT_TIMEOUT] == D.ERROR and FAULT_LEVELS[Fault.INPUT_MISSING] == D.WARN
    assert set(FAULT_LEVELS) == set(Fault)


# -- the driver's statuses and the aggregator config -------------------------------------------------

def _driver_status_names() -> list[tuple[str, str]]:
    from fivebar_ros.can.devices import load_device_table
    from fivebar_ros.can.driver_core import DriverCore

    core = DriverCore(load_device_table())
    return [(d["name"], d["hardware_id"]) for d in core.diagnostics(10 * S)]


def test_driver_statuses_are_named_and_identified_from_the_device_table() -> None:
    from fivebar_ros.can.devices import load_device_table

    table = load_device_table()
    got = dict(_driver_status_names())
    for name, device in table.devices.items():
        hwid = got[f"{NODE_DRIVER}: {name}"]
        assert hwid == f"{table.bus.channel}:{name}:0x{min(device.can_ids.values()):03X}"
    assert got[f"{NODE_DRIVER}: CAN bus"] == got[f"{NODE_DRIVER}: commands"] == \
        f"{table.bus.interface}:{table.bus.channel}"
    assert all(re.fullmatch(r"driver: [A-Za-z_ ]+", n) for n in got), sorted(got)


def _analyzers(node: dict, path: str = "") -> list[tuple[str, dict]]:
    out = []
    for val in node.values():
        if isinstance(val, dict) and "type" in val:
            here = f"{path}/{val['path']}"
            if val["type"] == "diagnostic_aggregator/AnalyzerGroup":
                out += _analyzers(val["analyzers"], here)
            else:
                out.append((here, val))
    return out


def _matches(analyzer: dict, name: str) -> bool:
    def as_list(v: object) -> list[str]:
        return [v] if isinstance(v, str) else list(v)  # type: ignore[arg-type]
    return (any(name.startswith(p) for p in as_list(analyzer.get("startswith", [])))
            or any(c in name for c in as_list(analyzer.get("contains", [])))
            or name in as_list(analyzer.get("name", [])) or name in as_list(analyzer.get("expected", [])))


def test_aggregator_yaml_groups_every_status_the_suite_publishes() -> None:
    """config/diagnostic_aggregator.yaml: the analyzer-node format, every GenericAnalyzer of a known
    type, and each status name of every node matched by exactly one analyzer (none left to 'Other')."""
    raw = yaml.safe_load((config_dir() / "diagnostic_aggregator.yaml").read_text())
    params = raw["analyzers"]["ros__parameters"]
    assert params["path"]
    analyzers = _analyzers({k: v for k, v in params.items() if k != "path"})
    assert analyzers and all(a["type"] == "diagnostic_aggregator/GenericAnalyzer" for _, a in analyzers)
    names = [n for n, _ in _driver_status_names()] + [f"{NODE_DRIVER}: node"]
    names += [f"{NODE_MOCK_DRIVER}: {c}" for c in ("plant", "commands")]
    names += [f"{NODE_ESTIMATOR}: {c}" for c in ("joint_states", "imu", "estimate")]
    names += [f"{NODE_CONTROLLER}: {c}" for c in ("control", "rolling_state")]
    for name in names:
        hits = [path for path, a in analyzers if _matches(a, name)]
        assert len(hits) == 1, (name, hits)
    # the expected statuses are ones the nodes really publish (an 'expected' one missing is an error)
    for _, a in analyzers:
        for e in ([a["expected"]] if isinstance(a.get("expected"), str) else a.get("expected", [])):
            assert e in names, e
