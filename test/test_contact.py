"""The one landing criterion (fivebar_ros/model/contact.py) and its users."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.contact import LANDING_CANDIDATES, NEXT_PIVOT_VERTEX, landing_vertex
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig


def _verts(heights: list[float]) -> np.ndarray:
    return np.column_stack([np.arange(5.0), np.asarray(heights)])


def test_the_pivot_and_the_floor_link_end_never_count() -> None:
    assert landing_vertex(_verts([-1.0, 0.2, 0.3, 0.2, -1.0])) is None


@pytest.mark.parametrize("heights, expect", [
    ([0, 0.0, 0.3, 0.2, 0], 1),
    ([0, 0.1, -1e-9, 0.2, 0], 2),
    ([0, 0.0005, 0.3, 0.2, 0], None),
    ([0, -0.001, 0.3, -0.002, 0], 3),  # two below: the lowest one
])
def test_landing_vertex_at_zero_tolerance(heights: list[float], expect: int | None) -> None:
    assert landing_vertex(_verts(heights)) == expect


def test_tolerance_widens_the_band() -> None:
    v = _verts([0, 0.0005, 0.3, 0.2, 0])
    assert landing_vertex(v, 0.001) == NEXT_PIVOT_VERTEX
    assert landing_vertex(v, 0.0004) is None
    assert set(LANDING_CANDIDATES) == {1, 2, 3}


def test_the_simulator_lands_where_the_criterion_says() -> None:
    """kappa 0.8 lands at 1.100 s on the far end of link 2: the last state is below the floor by
    less than one step's travel, and the state before it is above."""
    cm = RobotModel.load().case_model("A")
    log = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=0.8)), SimConfig(duration=2.0)).run()
    assert log.events[-1][1] == "landed"
    assert landing_vertex(cm.vertices(np.asarray(log.q[-1]))) == NEXT_PIVOT_VERTEX
    assert landing_vertex(cm.vertices(np.asarray(log.q[-2]))) is None
    assert landing_vertex(cm.vertices(PAPER_Q0)) is None and PAPER_QD0[4] > 0
