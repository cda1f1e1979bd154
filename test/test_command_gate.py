"""The command gate and watchdog (fivebar_ros.command_gate) on a synthetic clock: exact, no ROS.

The same class serves the CAN driver (DriverCore) and the simulated robot (the mock driver); the
driver's own behaviour through it is in test_driver_core.py, the mock's in test_integration.py.
"""

from __future__ import annotations

import math

import pytest

from fivebar_ros.command_gate import GATE_COUNTERS, CommandGate
from fivebar_ros.errors import ConfigError

MS = 1_000_000  # ns
J = ("left_motor_joint", "right_motor_joint")
T0 = 10_000 * MS


def gate(**kw: object) -> CommandGate:
    return CommandGate(J, 0.020, limits=(6.0, 4.0), **kw)  # type: ignore[arg-type]


def test_accepts_clamps_and_remembers() -> None:
    g = gate()
    assert g.offer(J, (1.0, -2.0), T0, T0) == {J[0]: 1.0, J[1]: -2.0}
    assert g.offer(J, (10.0, -10.0), T0 + MS, T0 + MS) == {J[0]: 6.0, J[1]: -4.0}
    assert g.counters["clamped"] == 2 and g.counters["commands_accepted"] == 2 == g.counters["commands_received"]
    assert g.applied(T0 + MS) == [6.0, -4.0]
    # one joint alone updates that joint only
    assert g.offer((J[1],), (1.5,), T0 + 2 * MS, T0 + 2 * MS) == {J[1]: 1.5}
    assert g.applied(T0 + 2 * MS) == [6.0, 1.5]


@pytest.mark.parametrize(("names", "efforts", "stamp", "reason"), [
    (J, (1.0,), T0, "rejected_malformed"),
    ((J[0], J[0]), (1.0, 1.0), T0, "rejected_malformed"),
    ((J[0], "elbow_joint"), (1.0, 1.0), T0, "rejected_unknown_name"),
    (J, (math.nan, 1.0), T0, "rejected_nonfinite"),
    (J, (1.0, math.inf), T0, "rejected_nonfinite"),
    (J, (1.0, 1.0), 0, "rejected_stale"),  # unstamped
    (J, (1.0, 1.0), T0 - 21 * MS, "rejected_stale"),  # older than command_timeout
    (J, (1.0, 1.0), T0 + 21 * MS, "rejected_stale"),  # further in the future than that
])
def test_rejects_whole_and_counts_by_reason(names: tuple, efforts: tuple, stamp: int, reason: str) -> None:
    g = gate()
    assert g.offer(J, (2.0, 2.0), T0 - MS, T0 - MS) is not None
    assert g.offer(names, efforts, stamp, T0) is None
    assert g.counters[reason] == 1 and g.last_rejection
    assert sum(g.counters[k] for k in GATE_COUNTERS if k.startswith("rejected_")) == 1
    assert g.command == {J[0]: 2.0, J[1]: 2.0}  # the rejected command changed nothing
    assert g.received_ns == {J[0]: T0 - MS, J[1]: T0 - MS}


def test_stamp_age_boundary_is_inclusive() -> None:
    g = gate()
    assert g.offer(J, (1.0, 1.0), T0 - 20 * MS, T0) is not None  # exactly command_timeout old: accepted
    assert g.offer(J, (1.0, 1.0), T0 + 20 * MS, T0) is not None
    assert g.offer(J, (1.0, 1.0), T0 - 20 * MS - 1, T0) is None


def test_inactive_and_unstamped_options() -> None:
    g = gate()
    assert g.offer(J, (1.0, 1.0), T0, T0, enabled=False) is None and g.counters["rejected_inactive"] == 1
    g2 = gate(allow_zero_stamp=True)
    assert g2.offer(J, (1.0, 1.0), 0, T0) is not None


def test_watchdog_exact_boundary_and_trips() -> None:
    g = gate()
    assert g.tick(T0) == list(J)  # no command yet: stale (not a trip: never fresh)
    assert g.counters["watchdog_trips"] == 0
    g.offer(J, (3.0, -3.0), T0, T0)
    assert g.applied(T0 + 20 * MS) == [3.0, -3.0]  # fresh up to and including command_timeout
    assert g.applied(T0 + 20 * MS + 1) == [0.0, 0.0]  # then zero
    assert g.counters["watchdog_trips"] == 2  # one per actuator, once
    assert g.applied(T0 + 50 * MS) == [0.0, 0.0] and g.counters["watchdog_trips"] == 2
    g.offer(J, (1.0, 1.0), T0 + 60 * MS, T0 + 60 * MS)  # resumes
    assert g.applied(T0 + 60 * MS) == [1.0, 1.0] and not g.watchdog_active(T0 + 60 * MS)
    assert g.watchdog_active(T0 + 81 * MS)


def test_watchdog_is_per_joint() -> None:
    g = gate()
    g.offer(J, (1.0, 1.0), T0, T0)
    g.offer((J[0],), (2.0,), T0 + 15 * MS, T0 + 15 * MS)
    assert g.applied(T0 + 25 * MS) == [2.0, 0.0]


def test_forget_and_live_settings() -> None:
    g = gate()
    g.offer(J, (1.0, 1.0), T0, T0)
    g.forget()
    assert g.applied(T0) == [0.0, 0.0] and g.counters["watchdog_trips"] == 0
    g.set_limits((1.0, 1.0))
    assert g.offer(J, (2.0, -2.0), T0, T0) == {J[0]: 1.0, J[1]: -1.0}
    g.set_timeout(0.005)
    assert g.applied(T0 + 5 * MS) == [1.0, -1.0] and g.applied(T0 + 5 * MS + 1) == [0.0, 0.0]
    for bad in ((1.0,), (1.0, 0.0), (1.0, math.nan)):
        with pytest.raises(ConfigError):
            g.set_limits(bad)
    with pytest.raises(ConfigError):
        g.set_timeout(0.0)


def test_construction_errors() -> None:
    with pytest.raises(ConfigError):
        CommandGate((), 0.02, limits=())
    with pytest.raises(ConfigError):
        CommandGate((J[0], J[0]), 0.02, limits=(1.0, 1.0))
    with pytest.raises(ConfigError):
        CommandGate(J, 0.02, limits=(1.0,))
    with pytest.raises(ConfigError):
        CommandGate(J, 0.02, limits=(1.0, 1.0), counters={"clamped": 0})


def test_counts_into_a_shared_dict() -> None:
    counters = dict.fromkeys((*GATE_COUNTERS, "frames_received"), 0)
    g = CommandGate(J, 0.02, limits=(6.0, 6.0), counters=counters)
    g.offer(J, (7.0, 1.0), T0, T0)
    assert counters["commands_accepted"] == 1 and counters["clamped"] == 1 and counters["frames_received"] == 0
