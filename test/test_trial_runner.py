"""The trial runner's end rule (fivebar_ros.trial.runner.EndWatch), on synthetic states: no ROS.

The rule must agree with the offline multi-step runner (fivebar_ros.sim.multistep) on what ends a
step: a landing (the contact case changes), the first step's fall-back, and in a step that started
from a landing only the touchdown after MAX_TOUCHDOWNS rocking ones.
"""

from __future__ import annotations

from fivebar_ros.sim import multistep
from fivebar_ros.trial.runner import FELL_PHI, MAX_TOUCHDOWNS, EndWatch

UP = 0.01  # rad, rolling
DOWN = 0.0  # rad, on the floor link


def feed(watch: EndWatch, states: list[tuple[str, float]], t0: float = 0.1, dt: float = 0.002) -> list[str]:
    return [watch.update(case, phi, t0 + k * dt) for k, (case, phi) in enumerate(states)]


def test_the_trial_runner_rocks_as_the_offline_runner() -> None:
    assert MAX_TOUCHDOWNS == multistep.MAX_TOUCHDOWNS and DOWN <= FELL_PHI


def test_the_first_step_ends_at_its_fall_back() -> None:
    out = feed(EndWatch(steps=5), [("A", UP), ("A", UP), ("A", DOWN)])
    assert out == ["", "", "fell back"]


def test_a_step_after_a_landing_rocks_up_to_max_touchdowns_then_ends() -> None:
    watch = EndWatch(steps=5)
    assert feed(watch, [("A", UP), ("B", DOWN)]) == ["", ""]  # landed in B, lying: not a fall-back
    for _ in range(MAX_TOUCHDOWNS):  # lift, touch down: rocking, recording goes on
        assert feed(watch, [("B", UP), ("B", DOWN), ("B", DOWN)]) == ["", "", ""]
    assert watch.touchdowns == MAX_TOUCHDOWNS
    assert feed(watch, [("B", UP), ("B", DOWN)]) == ["", "fell back"]


def test_the_touchdowns_are_counted_per_step_and_landings_end_the_trial() -> None:
    watch = EndWatch(steps=3)
    feed(watch, [("A", UP), ("B", DOWN), ("B", UP), ("B", DOWN)])
    assert watch.touchdowns == 1
    assert feed(watch, [("C", UP)]) == [""] and watch.touchdowns == 0  # a new step
    assert feed(watch, [("C", UP), ("D", DOWN)]) == ["", "landed"]  # the third landing
