"""A trial whose mock driver runs a plant that differs from the controller's model.

ROS-free part: ``fivebar-trial --uncertainty FILE --sample K`` / ``--plant-config DIR`` write the
mock's plant into the trial's output (so that it can be re-run from there) and refuse bad
combinations before anything runs; the report's offline references run on that plant.

Through the suite (sim clock, lockstep; the module is an integration module, see conftest.py): a
sampled plant of the realistic set, the default sensor noise and the set's sensor errors and
latencies, the estimator in the loop, the controller on the nominal model running the stored plan of
case A with its feedback (``tracking``) for one step from the Sec. 4.1 start. The suite's outcome is
landed, as offline on the same plant, and the trial is its replay tick by tick.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fivebar_ros.errors import ConfigError
from fivebar_ros.model.plant_description import PlantDescription, UncertaintySet

REPO = Path(__file__).resolve().parents[1]
UNCERTAINTY = REPO / "config" / "uncertainty.yaml"
#: a sample whose single step A lands offline (fivebar-sim --plan --steps 1 --tracking on samples 0-9:
#: 8 land, samples 3 and 8 slip at the set's mu; the suite's pinned pivot does not slip)
SAMPLE = 0


def _args(**kw: object) -> argparse.Namespace:
    base: dict[str, object] = {"plant_config": None, "uncertainty": None, "sample": None, "set": "realistic",
                               "seed": 0, "robot": False}
    base.update(kw)
    return argparse.Namespace(**base)


def test_the_sampled_plant_is_written_into_the_trials_output(tmp_path: Path) -> None:
    from fivebar_ros.cli.trial import PLANT_SUBDIR, mock_plant_dir

    path = mock_plant_dir(_args(uncertainty=str(UNCERTAINTY), sample=SAMPLE), tmp_path / "out")
    assert path == tmp_path / "out" / PLANT_SUBDIR
    written = PlantDescription.from_dir(path)
    drawn = UncertaintySet.from_yaml(UNCERTAINTY, "realistic").sample(SAMPLE, 0)
    assert written.robot == drawn.robot and written.robot != PlantDescription.from_dir(tmp_path).robot
    # re-run from the output: --plant-config OUT/plant gives the same plant
    again = mock_plant_dir(_args(plant_config=str(path)), tmp_path / "again")
    assert again is not None and PlantDescription.from_dir(again).robot == drawn.robot


@pytest.mark.parametrize("kw", [{"uncertainty": str(UNCERTAINTY)}, {"sample": 3},
                                {"uncertainty": str(UNCERTAINTY), "sample": -1},
                                {"uncertainty": str(UNCERTAINTY), "sample": 1, "plant_config": "x"},
                                {"uncertainty": str(UNCERTAINTY), "sample": 1, "robot": True}])
def test_bad_plant_flags_are_refused_before_anything_is_written(tmp_path: Path, kw: dict) -> None:
    from fivebar_ros.cli.trial import mock_plant_dir

    with pytest.raises(ConfigError):
        mock_plant_dir(_args(**kw), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_sampled_plants_single_step_through_the_suite_is_its_replay(tmp_path: Path) -> None:
    """Sample SAMPLE through the suite with the default sensor noise, the sample's encoder zeros,
    gyro bias and scale, sensor and command latencies with their jitter, torque gains and joint
    friction, the estimator in the loop and the controller tracking the stored plan of case A: it
    lands; the replay (the same plant, sensors, latencies, estimator and supervisor without ROS) is
    the trial tick by tick; the offline runner on the plant's delayed true state lands too (its
    landing time differs by what the sensor errors do to the law, not compared)."""
    from fivebar_ros.model.plant_description import write_plant_dir
    from fivebar_ros.trial.report import REPLAY_TOL_DEG

    drawn = UncertaintySet.from_yaml(UNCERTAINTY, "realistic").sample(SAMPLE, 0)
    assert drawn.sensor_latency > 0 and drawn.command_latency > 0 and drawn.latency_jitter > 0 and drawn.encoder_offset
    plant = write_plant_dir(drawn, tmp_path / "given")
    out = tmp_path / "trial"
    cmd = [sys.executable, "-m", "fivebar_ros.cli.trial", "--clock", "sim", "--plan", "--tracking", "--steps", "1",
           "--plant-config", str(plant), "--duration", "1.5", "--out", str(out), "--no-plots", "--quiet",
           "--domain-id", str(_domain()),
           # the set's encoder zeros (+-5 mrad on 0.25 m links) and lengths (+-0.5 mm) leave the
           # measured loop up to ~5 mm open on the nominal model: 3 mm would reject it as a slipped encoder
           "--param", "estimator:closure_tolerance:=0.01"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, f"fivebar-trial failed:\n{res.stdout}\n{res.stderr}"
    s = json.loads((out / "summary.json").read_text())
    assert PlantDescription.from_dir(out / "plant").robot == drawn.robot  # the plant ran is in the output
    assert s["end_event"] == "landed" and s["landing_time"] is not None, s
    rp = s["replay"]
    assert "error" not in rp and rp["exact"] and rp["max_abs_deg"] <= REPLAY_TOL_DEG and rp["case_differs"] == 0, rp
    assert s["offline"]["offline_end"] == "landed", s["offline"]
    # and the floor of the plant (its mu) would have held the pinned pivot up to the landing
    fl = s["floor"]
    assert fl["held"] and fl["mu"] == pytest.approx(drawn.mu) and fl["until_s"] > 0.5, fl
    assert s["processes"] == {"mock_driver": 0, "estimator": 0, "controller": 0}


def _domain() -> int:
    """This test run's ROS domain (conftest.py sets ROS_DOMAIN_ID for the integration tests)."""
    import os

    return int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)


def test_the_reports_offline_reference_runs_on_the_mocks_plant(tmp_path: Path) -> None:
    """offline_reference of a trial whose mock has a plant_config: the plant's dynamics (a sampled
    plant's phi differs from the nominal run's after 0.1 s), the nominal run without one."""
    import numpy as np

    from fivebar_ros.model.plant_description import write_plant_dir
    from fivebar_ros.trial.report import offline_plant, offline_reference
    from fivebar_ros.trial.settings import sim_trial_settings

    drawn = UncertaintySet.from_yaml(UNCERTAINTY, "realistic").sample(SAMPLE, 0)
    path = write_plant_dir(drawn, tmp_path / "p")
    nominal = sim_trial_settings(0.1)
    sampled = sim_trial_settings(0.1, mock_driver={"plant_config": str(path)})
    assert offline_plant(nominal) is None and offline_plant(sampled) is not None
    a, b = offline_reference(nominal), offline_reference(sampled)
    assert len(a.t) == len(b.t) > 50
    assert abs(float(a.q[-1][4]) - float(b.q[-1][4])) > 1e-5
    # the sampled start is on the plant's own loop, not the model's
    cm = offline_plant(sampled).robot_model().case_model("A", 0.0)
    assert float(np.hypot(*cm.terms(b.q[0], b.qd[0]).closure)) < 1e-9
