"""A vertex that reaches the floor while the robot lies on its floor link (fivebar_ros.sim.multistep
rest phase): located to the instant inside the physics step, never a rolling step started with the
landing vertex below the floor (which the impact map refuses). The landing vertex (link 2's far
end) coming down flat beside the lying floor link is a landing on the next pivot, mapped by the
impact map as one from rolling; another vertex ends the run.

The plant is sample 11 (seed 0) of config/uncertainty.yaml's realistic set, the stored full turn
with its feedback, mu 0.6, 6 N m, 1 kHz: after the fourth landing (a ``rest`` impact into case E)
step 5's crawl brings the landing vertex down while the robot still lies on its floor link (on the
nominal robot the floor link lifts by 1e-4 deg first, and the same landing comes from rolling).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fivebar_ros.cli.sim import build_parser, controller_model, start_on
from fivebar_ros.cli.steps import roll_steps
from fivebar_ros.model.plant_description import UncertaintySet
from fivebar_ros.planning.planner import plan_for_sim
from fivebar_ros.model.impact import LANDING_VERTEX
from fivebar_ros.sim.multistep import MultiStepResult
from fivebar_ros.sim.simulator import PAPER_Q0

UNCERTAINTY = Path(__file__).resolve().parents[1] / "config" / "uncertainty.yaml"
SAMPLE = 11
RATE = 1000.0


@pytest.fixture(scope="module")
def sampled_turn() -> MultiStepResult:
    args = build_parser().parse_args(
        ["--plan", "--steps", "5", "--tracking", "--mu", "0.6", "--torque-limit", "6", "--rate", str(RATE),
         "--duration", "15", "--uncertainty", str(UNCERTAINTY), "--sample", str(SAMPLE)])
    args.quiet = True
    model = controller_model(args)
    plant = UncertaintySet.from_yaml(args.uncertainty, args.set).sample(SAMPLE, args.seed)
    q0 = start_on(plant.robot_model().case_model(args.case, 0.0), PAPER_Q0)
    qd0 = np.zeros(5)
    qd0[4] = math.radians(args.phi_dot0_deg)
    return roll_steps(args, model, plan_for_sim(args), q0, qd0, plant=plant)[0]


def test_the_landing_vertex_down_while_lying_is_a_landing_at_the_located_contact(
        sampled_turn: MultiStepResult) -> None:
    assert sampled_turn.landings == 5 and [s.end for s in sampled_turn.steps] == ["landed"] * 5
    last = sampled_turn.segments[-1]
    assert last.log.event[-1] == "landed"
    vertices = last.model.vertices(last.log.q[-1])
    # the contact instant, not the tick after it: the landing vertex on the floor to round-off, the
    # other two above it
    assert abs(float(vertices[LANDING_VERTEX, 1])) < 1e-9
    assert float(np.min(np.delete(vertices[1:4, 1], LANDING_VERTEX - 1))) > 0.05
    assert float(np.min(last.model.vertices(last.log.q[-2])[1:4, 1])) > 0.0
    # still lying on the floor link there (phi held at 0): the rest phase found it, not a roll
    assert last.log.q[-1][4] == 0.0
    ticks = (last.log.t[-1] - last.log.t[-2]) * RATE
    assert 0.0 < ticks <= 1.0 + 1e-9
    impact = sampled_turn.steps[-1].impact
    assert impact is not None and impact.qd7_minus[6] == 0.0 and impact.kinetic_after <= impact.kinetic_before
