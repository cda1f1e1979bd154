"""The bring-up rehearsal (fivebar_ros.bench.bringup_rehearsal): its full-turn run and its totals."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from fivebar_ros.bench import bringup_rehearsal as bb
from fivebar_ros.model.plant_description import PlantDescription, write_plant_dir
from fivebar_ros.model.robot import RobotParams
from fivebar_ros.resources import config_file


def test_the_full_turn_run_counts_landings_on_the_plant_it_is_given(tmp_path: Path) -> None:
    """The nominal robot as the plant makes the stored full turn (5 landings, as docs/planner.md
    has it); the same robot with motors 30 % weak does not, and the end names the step that failed."""
    nominal = PlantDescription(RobotParams.from_yaml(config_file("robot.yaml"))).validate("nominal")
    assert bb._full_turn(write_plant_dir(nominal, tmp_path / "nominal"), None) == (5, "full turn")
    weak = replace(nominal, torque_gain={j: 0.7 for j in nominal.robot.actuated_joints}).validate("weak")
    landed, end = bb._full_turn(write_plant_dir(weak, tmp_path / "weak"), None)
    assert landed < 5 and end.startswith(f"step {landed + 1} (")


def test_the_summary_counts_full_turns_landings_and_changes() -> None:
    rows = [bb.SampleRow(0, 5, "full turn", 5, "full turn", 0.0, (0.0, 0.0)),
            bb.SampleRow(1, 4, "step 5 (E): slip", 5, "full turn", 0.0, (0.0, 0.0)),
            bb.SampleRow(2, 3, "step 4 (D): slip", 0, "step 1 (A): slip", 0.0, (0.0, 0.0))]
    lines = bb.summary(rows)
    assert lines[0] == ("3 samples: full turns, controller on the nominal model 1 [0], on the identified model 2 "
                        "[0, 1]")
    assert lines[1] == "landings in all: nominal 12, identified 10"
    assert lines[2].endswith("[(1, 4, 5), (2, 3, 0)]") and len(lines) == 3  # no run with the gains in the driver
    rows = [replace(rows[0], landings_calibrated=5, end_calibrated="full turn"),
            replace(rows[2], landings_calibrated=4, end_calibrated="step 5 (E): slip")]
    assert bb.summary(rows)[3] == "with the identified gains in the driver: full turns 1 of 2 [0], landings 9"
