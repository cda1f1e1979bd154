"""The one real-time stepper (fivebar_ros/sim/realtime.py) on a synthetic clock: whole steps owed,
catch-up capped per call, a deficit beyond max_lag dropped and counted, never negative."""

from __future__ import annotations

import math

import pytest

from fivebar_ros.errors import ConfigError
from fivebar_ros.sim.realtime import RealtimeStepper


def test_follows_the_wall_clock_in_whole_steps() -> None:
    s = RealtimeStepper(step=0.001, max_lag=0.05, max_steps=4)
    s.start(10.0)
    plant_t, now = 0.0, 10.0
    for _ in range(1000):  # a 1 kHz loop with 0.3 ms of jitter either way
        now += 0.001 + (0.0003 if _ % 2 else -0.0003)
        plant_t += s.due(now, plant_t) * 0.001
        assert abs(s.lag(now, plant_t)) <= 0.0005 + 1e-12  # within half a step of the wall clock
    assert s.overruns == 0


def test_catch_up_is_capped_per_call_and_a_large_deficit_is_dropped() -> None:
    s = RealtimeStepper(step=0.001, max_lag=0.05, max_steps=4)
    s.start(0.0)
    assert s.due(0.010, 0.0) == 4  # 10 steps owed, 4 per call
    assert s.overruns == 0
    assert s.due(1.0, 0.004) == 4 and s.overruns == 1  # 1 s late: 0.05 s kept, the rest dropped
    assert s.lag(1.0, 0.004) == pytest.approx(0.05)
    assert s.due(1.0, 1.0e3) == 0  # ahead: nothing owed, never negative


def test_without_a_cap_the_whole_kept_lag_is_due() -> None:
    s = RealtimeStepper(step=0.001, max_lag=0.01)
    s.start(5.0, plant_t=2.0)
    assert s.due(6.0, 2.0) == 10 and s.overruns == 1


@pytest.mark.parametrize("kw", [{"step": 0.0, "max_lag": 0.05}, {"step": 0.001, "max_lag": math.nan},
                                {"step": 0.001, "max_lag": 0.05, "max_steps": 0}])
def test_bad_settings_are_refused_with_the_value(kw: dict) -> None:
    with pytest.raises(ConfigError, match="must be"):
        RealtimeStepper(**kw)
