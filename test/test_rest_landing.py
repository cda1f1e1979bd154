"""A vertex that reaches the floor while the robot lies on its floor link (fivebar_ros.sim.multistep
rest phase): located to the instant inside the physics step and the run's end, never a rolling step
started with the landing vertex below the floor (which the impact map refuses).

The plant is sample 11 (seed 0) of config/uncertainty.yaml's realistic set, the stored full turn
with its feedback, mu 0.6, 6 N m, 1 kHz: after the fourth landing (a ``rest`` impact into case E)
the landing vertex comes down while the robot still lies on its floor link.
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
from fivebar_ros.sim.multistep import END_LANDED_OTHER, MultiStepResult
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


def test_a_vertex_down_while_lying_ends_the_run_at_the_located_contact(sampled_turn: MultiStepResult) -> None:
    assert sampled_turn.landings == 4
    assert sampled_turn.end == END_LANDED_OTHER
    last = sampled_turn.segments[-1]
    assert last.log.event[-1] == "landed"
    heights = last.model.vertices(last.log.q[-1])[1:4, 1]
    # the contact instant, not the tick after it: the lowest vertex on the floor to round-off
    assert abs(float(np.min(heights))) < 1e-9
    assert float(np.min(last.model.vertices(last.log.q[-2])[1:4, 1])) > 0.0
    # still lying on the floor link there (phi held at 0): the rest phase found it, not a roll
    assert last.log.q[-1][4] == 0.0
    ticks = (last.log.t[-1] - last.log.t[-2]) * RATE
    assert 0.0 < ticks <= 1.0 + 1e-9
