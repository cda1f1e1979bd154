"""Plans judged over an ensemble of sampled plants (fivebar_ros.planning.ensemble, fivebar-plan --ensemble)."""

from __future__ import annotations

import concurrent.futures as cf
from dataclasses import replace
from pathlib import Path

import pytest

from fivebar_ros.cli import plan as plan_cli
from fivebar_ros.control.law import ControlParams
from fivebar_ros.control.plans import Limits, load_plan
from fivebar_ros.errors import ConfigError
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.planning import ensemble as ens
from fivebar_ros.planning.evaluation import Evaluation, evaluate
from fivebar_ros.planning.law_search import plan_case
from fivebar_ros.resources import config_dir

UNCERTAINTY = str(config_dir() / "uncertainty.yaml")
#: a short, fast run: case B's stored plan lands in 0.77 s
LIMITS = Limits(mu=0.6, torque_limit=6.0, duration=1.2)


def _evaluation(margins: dict[str, float], energy: float = 1.0, end: str = "landed") -> Evaluation:
    return Evaluation(end=end, t_end=1.0, passed=True, landed=end == "landed", max_phi_g=2.0, peak_torque=5.0,
                      min_normal=20.0, friction_used=0.3, max_cond=10.0, energy=energy, saturated_steps=0,
                      singular_steps=0, margins=margins)


def test_combine_takes_worst_margins_mean_energy_and_mean_violation() -> None:
    good = _evaluation({"goal": 0.5, "torque": 0.1, "friction": 0.2}, energy=1.0)
    bad = _evaluation({"goal": 0.4, "torque": -0.3, "friction": -0.1}, energy=3.0, end="slip")
    out = ens.combine([good, bad])
    assert out.margins == {"goal": 0.4, "torque": -0.3, "friction": -0.1}
    assert out.energy == pytest.approx(2.0)
    assert out.violation == pytest.approx(0.2)  # (0 + 0.4) / 2
    assert not out.feasible and out.end == "slip"  # the worst plant's run
    assert (out.plants, out.feasible_plants) == (2, 1)
    assert out.objective() > 1e3
    both = ens.combine([good, good])
    assert both.feasible and both.violation == 0.0 and both.objective() == pytest.approx(1.0)
    with pytest.raises(ConfigError):
        ens.combine([])


def test_command_limit_keeps_the_strongest_motor_within_its_rating() -> None:
    assert ens.command_limit(UNCERTAINTY, "realistic") == pytest.approx(6.0 / 1.10)
    assert ens.command_limit(UNCERTAINTY, "stress") == pytest.approx(6.0 / 1.20)


@pytest.mark.parametrize("kwargs, match", [({"samples": 0}, "samples"), ({"seed": -1}, "seed"),
                                           ({"uncertainty": "/nonexistent.yaml"}, "does not exist"),
                                           ({"set_name": "nope"}, "no set")])
def test_bad_ensemble_spec_is_refused(kwargs: dict[str, object], match: str) -> None:
    spec = ens.EnsembleSpec(**{"uncertainty": UNCERTAINTY, **kwargs})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=match):
        spec.validate()


def test_nominal_member_is_the_planners_own_evaluation_bit_for_bit() -> None:
    """The ensemble's nominal plant runs exactly as the single-plant planner judges a candidate."""
    params = load_plan(None, "B", allow_infeasible=True)
    model = RobotModel.load().case_model("B")
    spec = ens.EnsembleSpec(UNCERTAINTY, samples=1)
    plant = ens.ensemble_plant(spec, -1, "B", LIMITS)
    for strict in (False, True):
        mine = ens.run_on_plant(model, params, LIMITS, plant, strict)
        theirs = evaluate(model, params, LIMITS, strict=strict)
        assert mine == theirs


def test_sampled_plant_differs_and_is_judged_with_its_own_floor() -> None:
    params = load_plan(None, "B", allow_infeasible=True)
    model = RobotModel.load().case_model("B")
    spec = ens.EnsembleSpec(UNCERTAINTY, samples=2, seed=ens.ENSEMBLE_SEED)
    nominal = ens.run_on_plant(model, params, LIMITS, ens.ensemble_plant(spec, -1, "B", LIMITS), True)
    plant = ens.ensemble_plant(spec, 0, "B", LIMITS)
    assert 0.45 <= plant.config.mu <= 0.80 and plant.config.mu != LIMITS.mu
    assert plant.config.torque_gain != (1.0, 1.0)
    sampled = ens.run_on_plant(model, params, LIMITS, plant, True)
    assert sampled.energy != nominal.energy and sampled.t_end != nominal.t_end
    # the friction margin is measured against the plant's own mu: the same plant on a floor 0.2 more
    # grippy (the same run, which does not slip on either) has a margin larger by 0.2 N_min / (m g) at least
    grippy = replace(plant, config=replace(plant.config, mu=plant.config.mu + 0.2))
    wider = ens.run_on_plant(model, params, LIMITS, grippy, True)
    assert sampled.end == wider.end == "landed"
    weight = model.mass * model.g
    assert wider.margins["friction"] >= sampled.margins["friction"] + 0.2 * sampled.min_normal / weight - 1e-9


def test_an_ensemble_with_latency_runs_its_plants_delayed() -> None:
    """--ensemble-latency: each sampled plant carries its sensor and command latencies and jitter
    (the nominal plant none), the run differs from the same plant's undelayed one, and the stored
    ensemble entry says so (an entry without the key is an ensemble without latency)."""
    params = load_plan(None, "B", allow_infeasible=True)
    model = RobotModel.load().case_model("B")
    plain = ens.EnsembleSpec(UNCERTAINTY, samples=1, seed=ens.ENSEMBLE_SEED)
    late = replace(plain, latency=True)
    p0, p1 = ens.ensemble_plant(plain, 0, "B", LIMITS), ens.ensemble_plant(late, 0, "B", LIMITS)
    assert p0.config.sensor_latency == 0.0 and p1.config.sensor_latency > 0.0 and p1.config.command_latency > 0.0
    assert ens.ensemble_plant(late, -1, "B", LIMITS).config.sensor_latency == 0.0
    a, b = (ens.run_on_plant(model, params, LIMITS, p, True) for p in (p0, p1))
    assert a.t_end != b.t_end or a.energy != b.energy
    assert "latency" not in plain.as_dict() and late.as_dict()["latency"] is True


def test_executor_path_equals_in_process_path() -> None:
    params = load_plan(None, "B", allow_infeasible=True)
    spec = ens.EnsembleSpec(UNCERTAINTY, samples=2, seed=ens.ENSEMBLE_SEED)
    serial = ens.EnsembleJudge(spec, "B").per_plant(params, LIMITS, True)
    with cf.ProcessPoolExecutor(max_workers=2) as pool:
        mapped = ens.EnsembleJudge(spec, "B", pool).per_plant(params, LIMITS, True)
    assert serial == mapped and len(serial) == 3


def test_plan_case_refuses_an_ensemble_for_another_case_or_a_step_start() -> None:
    spec = ens.EnsembleSpec(UNCERTAINTY, samples=1)
    model = RobotModel.load().case_model("B")
    with pytest.raises(ConfigError, match="ensemble"):
        plan_case(model, LIMITS, budget=1, ensemble=ens.EnsembleJudge(spec, "A"))


def test_ensemble_plan_is_stored_with_its_ensemble(tmp_path: Path) -> None:
    """A tiny search (warm from the stored plan) writes an entry that names the ensemble it was made for
    and reloads as a plan; the stored nominal result is the strict nominal run."""
    out = tmp_path / "plans.yaml"
    rc = plan_cli.main(["--case", "B", "--mu", "0.6", "--torque-limit", "6", "--duration", "1.2", "--budget", "2",
                        "--ensemble", "1", "--warm-from", str(config_dir() / "plans.yaml"), "--out", str(out),
                        "--quiet"])
    from fivebar_ros.control.plans import read_plans

    entry = read_plans(out)["B"]
    assert entry["ensemble"]["samples"] == 1 and entry["ensemble"]["seed"] == ens.ENSEMBLE_SEED
    assert entry["ensemble"]["result"]["ensemble_plants"] == 2
    assert rc == (0 if entry["feasible"] else 1)
    params = load_plan(out, "B", Limits(mu=0.6, torque_limit=6.0, duration=1.2), allow_infeasible=True)
    assert isinstance(params, ControlParams)


@pytest.mark.parametrize("argv", [["--case", "B", "--workers", "2"],
                                  ["--case", "A", "--steps", "2", "--ensemble", "2"]])
def test_cli_refuses_ensemble_flags_out_of_place(argv: list[str], tmp_path: Path) -> None:
    assert plan_cli.main([*argv, "--out", str(tmp_path / "p.yaml")]) == 2
    assert not (tmp_path / "p.yaml").exists()


def _stored_spec(entry: dict[str, object]) -> ens.EnsembleSpec:
    e = entry["ensemble"]
    assert isinstance(e, dict)
    return ens.EnsembleSpec(str(config_dir() / e["uncertainty"]), e["set"], int(e["seed"]), int(e["samples"]),
                            bool(e["nominal_included"]))


def test_plans_made_for_the_set_are_made_for_it() -> None:
    """config/plans_realistic.yaml: every plan names the ensemble it was judged on, keeps the motors of
    the set within their rating (its torque limit at most the set's command limit) and has its feedback."""
    from fivebar_ros.control.plans import read_plans

    plans = read_plans(config_dir() / "plans_realistic.yaml")
    cap = ens.command_limit(UNCERTAINTY, "realistic")
    assert set(plans) >= {"A", "B", "C"}
    for case, entry in plans.items():
        assert entry["ensemble"]["set"] == "realistic" and entry["ensemble"]["seed"] == ens.ENSEMBLE_SEED, case
        assert entry["limits"]["torque_limit"] <= cap + 1e-9, case
        if entry["feasible"]:
            assert entry["ensemble"]["result"]["ensemble_feasible"] == entry["ensemble"]["result"]["ensemble_plants"]
            assert "tracking" in entry, case


def test_a_plan_made_for_the_set_holds_on_its_ensemble_again() -> None:
    """Re-judging the stored B plan on its stored ensemble (strict, as fivebar-sim runs) gives the stored
    figures: feasible on every plant, the worst margins equal to their stored 5 digits."""
    from fivebar_ros.control.plans import read_plans

    path = config_dir() / "plans_realistic.yaml"
    entry = read_plans(path)["B"]
    limits = Limits(**entry["limits"])
    params = load_plan(path, "B", limits)
    again = ens.EnsembleJudge(_stored_spec(entry), "B")(params, limits, True)
    stored = entry["ensemble"]["result"]
    assert (again.plants, again.feasible_plants) == (stored["ensemble_plants"], stored["ensemble_feasible"])
    for key, value in stored["margins"].items():
        assert again.margins[key] == pytest.approx(value, abs=1e-5), key


def test_the_controller_runs_the_plans_made_for_the_set_at_their_limits() -> None:
    """The controller's plan loading (supervisor.load_plans, what plan_file validates on set) takes the
    plans for the set at their own limits (torque_limit 5.45, plan_mu 0.45) with their feedback, and
    refuses them, naming the mismatch, at the nominal plans' 6 N m."""
    from fivebar_ros.control.supervisor import load_plans

    path = str(config_dir() / "plans_realistic.yaml")
    plans = load_plans(path, ["A", "B", "C", "D"], ControlParams(torque_limit=(5.45, 5.45)), 0.45, 1000.0, True)
    assert sorted(plans) == ["A", "B", "C"]
    assert all(p.tracking_gains is not None and p.torque_limit == (5.45, 5.45) for p in plans.values())
    with pytest.raises(ConfigError, match="torque_limit"):
        load_plans(path, ["A"], ControlParams(torque_limit=(6.0, 6.0)), 0.45, 1000.0, True)
