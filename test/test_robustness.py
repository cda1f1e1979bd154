"""fivebar_ros.planning.robustness: the perturbed plant model, the run classification and the two executors.

Cross-checks: the in-memory model built from robot.yaml's parameters equals the URDF-built one;
a uniformly scaled plant scales M(q) and the total mass; the robustness loop on the nominal plant
reproduces RollingSimulator.run; a 2x2 map plus a noisy run gives identical results on a local
process pool and on a Dask LocalCluster (loopback only, no dashboard) that the test starts.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fivebar_ros.planning import robustness as rb
from fivebar_ros.resources import config_dir
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig

#: tolerance of model terms computed along two code paths (round-off of Pinocchio, kg m^2)
MODEL_TOL = 1e-12
#: a state off the paper's initial one (rad, rad/s), so the check is not at a special point
Q_TEST = PAPER_Q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.3])
QD_TEST = np.array([0.1, -0.2, 0.3, -0.1, 1.2])


def test_unit_scales_rebuild_the_urdf_model() -> None:
    nominal = rb.nominal_model()
    rebuilt = rb.perturbed_model(nominal, rb.uniform_scales())
    a, b = nominal.case_model("A"), rebuilt.case_model("A")
    Ma, ba = a.mass_and_bias(Q_TEST, QD_TEST)
    Mb, bb = b.mass_and_bias(Q_TEST, QD_TEST)
    np.testing.assert_allclose(Mb, Ma, rtol=0, atol=MODEL_TOL)
    np.testing.assert_allclose(bb, ba, rtol=0, atol=MODEL_TOL)
    np.testing.assert_allclose(b.lengths, a.lengths, rtol=0, atol=1e-15)


def test_perturbed_model_changes_the_plant() -> None:
    nominal = rb.nominal_model()
    a = nominal.case_model("A")
    # mass and inertia x1.1, lengths kept: M and C + G scale by 1.1 exactly, the COG does not move
    heavy = rb.perturbed_model(nominal, rb.uniform_scales(mass=1.1, length=1.0)).case_model("A")
    assert heavy.mass == pytest.approx(1.1 * a.mass, rel=1e-12)
    assert rb.plant_model(rb.uniform_scales(mass=1.1)).robot.total_mass == pytest.approx(1.1 * nominal.robot.total_mass)
    Ma, ba = a.mass_and_bias(Q_TEST, QD_TEST)
    Mh, bh = heavy.mass_and_bias(Q_TEST, QD_TEST)
    np.testing.assert_allclose(Mh, 1.1 * Ma, rtol=1e-12)
    np.testing.assert_allclose(bh, 1.1 * ba, rtol=1e-12)
    np.testing.assert_allclose(heavy.com(Q_TEST), a.com(Q_TEST), atol=1e-14)
    # lengths x0.9 (inertia ~ m l^2): every length and the COG shrink by 0.9, the angles still close
    small = rb.perturbed_model(nominal, rb.uniform_scales(length=0.9)).case_model("A")
    np.testing.assert_allclose(small.lengths, 0.9 * a.lengths, rtol=1e-12)
    np.testing.assert_allclose(small.com(Q_TEST), 0.9 * a.com(Q_TEST), rtol=1e-12)
    # one link's mass alone: the total changes by exactly that link's share
    scales = list(rb.uniform_scales())
    scales[0] = (1.2, 1.0, 1.0)
    first = nominal.robot.links[nominal.robot.loop_links[0]].mass
    assert rb.plant_model(tuple(scales)).robot.total_mass == pytest.approx(nominal.robot.total_mass + 0.2 * first)


def test_nominal_run_reproduces_the_simulator() -> None:
    for kappa in (0.8, 1.0):
        cm = rb.nominal_model().case_model("A")
        log = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=kappa)), SimConfig()).run(
            PAPER_Q0, PAPER_QD0)
        res = rb.run_one(rb.RunSpec(kappa=kappa))
        ends = [e for _, e in log.events if e != "singular"]
        assert res.end_event == ends[0]
        assert res.t_end == pytest.approx(log.t[-1], abs=1e-12)
        # same integrator on the same torques: phi_G agrees to round-off
        assert res.max_phi_g == pytest.approx(max(log.phi_g), abs=1e-9)
        peak = float(np.max(np.abs(np.asarray(log.torque_commanded)))) / ControlParams().torque_limit[0]
        assert res.peak_torque_ratio == pytest.approx(peak, abs=1e-9)


def _tiny_specs() -> list[rb.RunSpec]:
    # 2x2: kappa {0.8, 1.0} x plant {nominal, mass +10 %}, then a low-friction floor (pinned flag)
    # and a noisy, late sensor (a seeded realisation that must be the same on both executors)
    specs = [rb.RunSpec(kappa=k, link_scales=s) for s in ((), rb.uniform_scales(mass=1.1)) for k in (0.8, 1.0)]
    specs.append(rb.RunSpec(mu=0.2))
    specs.append(rb.RunSpec(latency=0.01, sigma_q=math.radians(0.3), sigma_qd=math.radians(6.0), seed=1234))
    return specs


def test_map_cells_are_real_runs() -> None:
    specs = _tiny_specs()
    with rb.open_executor(None, workers=2) as ex:
        res = rb.run_specs(specs, ex, progress=False)
    outcomes = [r.outcome for r in res]
    assert outcomes[0] == "success"            # the paper's point passes 90 deg and lands
    assert outcomes[1] == "fell_back"          # kappa 1.0 (Fig. 6) falls back
    assert outcomes[2] != "success"            # a 10 % heavier plant than the controller's model fails
    assert res[2].total_mass == pytest.approx(1.1 * res[0].total_mass)
    assert outcomes[4] == "slip"               # mu 0.2 is below the roll's |F_t|/F_n
    assert res[0].max_friction_ratio < 0.3 < 1.0  # ...which mu 1.0 (the paper's) holds
    assert res[4].max_friction_ratio > 0.2


def test_process_pool_and_dask_cluster_agree() -> None:
    import distributed  # type: ignore[import-untyped,unused-ignore]  # pinned in requirements.txt
    specs = _tiny_specs()
    with rb.open_executor(None, workers=2) as ex:
        local = rb.run_specs(specs, ex, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        with rb.open_executor(cluster.scheduler_address) as ex:
            remote = rb.run_specs(specs, ex, progress=False)
    assert remote == local  # bitwise: the same pure function of the same specs and seeds


def test_a_run_around_a_stored_plan() -> None:
    """``plan=True``: the case's stored plan is the law (nominal plant: it succeeds, as the planner
    found), and a mismatch sample keeps the base run's settings."""
    base = rb.RunSpec(case="A", plan=True, rate_hz=1000.0, mu=0.6, duration=3.0)
    from fivebar_ros.planning.planner import load_plan

    assert rb.law_params(base) == load_plan(None, "A")
    assert rb.run_one(base).outcome == "success"
    specs = rb.mismatch_sample(3, base=base)
    assert all(s.plan and s.case == "A" and s.rate_hz == 1000.0 and s.link_scales for s in specs)


# -- success over an uncertainty set ------------------------------------------------------------
SET_FILE = str(config_dir() / "uncertainty.yaml")


@pytest.mark.parametrize(("s", "n"), [(0, 30), (28, 30), (30, 30), (17, 30), (1, 3), (100, 200)])
def test_wilson_lower_bound_is_the_lower_root_of_the_score_equation(s: int, n: int) -> None:
    # independent computation: the p below p_hat solving (p_hat - p)^2 = z^2 p (1 - p) / n
    z, ph = rb.Z95, s / n
    a, b, c = 1 + z * z / n, -(2 * ph + z * z / n), ph * ph
    root = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert rb.wilson_lower(s, n) == pytest.approx(max(root, 0.0), abs=1e-12)
    assert 0.0 <= rb.wilson_lower(s, n) <= ph


def test_a_set_run_is_classified_as_the_success_rule_says() -> None:
    run = rb.SampleRun(SET_FILE, "realistic", 0, 1, "plans", "B")
    res = rb.run_sample(run)
    assert res.outcome != "error", res.message
    # the same run by hand: the plan of B on sample 1, the nominal controller
    from fivebar_ros.control import plans as store
    from fivebar_ros.model.plant_description import UncertaintySet
    from fivebar_ros.sim.multistep import roll
    from fivebar_ros.sim.simulator import SimConfig, plant_config

    plant = UncertaintySet.from_yaml(SET_FILE).sample(1, 0)
    prm = plant.robot_model()
    limits = store.Limits()
    config = plant_config(SimConfig(rate_hz=limits.rate_hz, duration=limits.duration, mu=limits.mu), plant)
    q0, qd0 = rb._initial_state(rb.RunSpec(case="B"), prm.case_model("B").lengths)
    law = store.load_plan(None, "B", limits, allow_infeasible=True)
    result = roll(rb.nominal_model(), "B", q0, qd0, 1, config, lambda _c: law, plant_model=prm)
    applied = max(float(np.max(np.abs(np.asarray(s.log.torque)) * plant.gains())) for s in result.segments)
    landed = result.landings == 1 and result.steps[0].singular_steps == 0
    assert res.success == (landed and applied <= rb.SET_TORQUE_LIMIT + 1e-9)
    assert res.peak_applied == pytest.approx(applied, rel=1e-12)
    assert res.landings == result.landings


def test_set_summary_counts_and_bounds() -> None:
    runs = [rb.SampleRun(SET_FILE, "realistic", 0, k, "paper", "A") for k in range(4)]
    results = [rb.SampleResult(r, o, 1, 5.0, 5.0, 0, o == "success")
               for r, o in zip(runs, ("success", "slip", "success", "torque"), strict=True)]
    s = rb.summarize_set(results)["paper"]["A"]
    assert (s["runs"], s["successes"], s["failed_samples"]) == (4, 2, [1, 3])
    assert s["outcomes"] == {"success": 2, "slip": 1, "torque": 1}
    assert s["wilson_lower_95"] == pytest.approx(rb.wilson_lower(2, 4))
    assert s["first_failures"] == {"step 1 (A): slip": 1, "torque": 1}
    effects = rb.dimension_effects(results, "paper", "A")
    assert len(effects) == 46 and all(-1.0 <= v <= 1.0 for _, v in effects)


def test_the_summary_names_the_step_where_a_turn_first_failed() -> None:
    """A turn's failure is named by its step and that step's case (the landings before it), and a
    failure judged over the whole run (torque, singular) by its outcome alone."""
    ends = (("fell_back", 3), ("fell_back", 3), ("slip", 0), ("torque", 5), ("slip", 4), ("success", 5))
    runs = [rb.SampleRun(SET_FILE, "realistic", 0, k, "plans_feedback", "turn") for k in range(len(ends))]
    results = [rb.SampleResult(r, o, n, 5.0, 5.0, 0, o == "success") for r, (o, n) in zip(runs, ends, strict=True)]
    assert rb.step_cases("A", 5) == ["A", "B", "C", "D", "E"]
    assert rb.summarize_set(results)["plans_feedback"]["turn"]["first_failures"] == {
        "step 4 (D): fell_back": 2, "step 1 (A): slip": 1, "step 5 (E): slip": 1, "torque": 1}


def test_cli_set_refuses_a_bad_file_and_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fivebar_ros.cli.robustness import main

    bad = tmp_path / "u.yaml"
    bad.write_text("sets:\n  realistic:\n    floor: {mu: {range: [0.9, 0.2]}}\n")
    out = tmp_path / "out"
    assert main(["--uncertainty", str(bad), "--samples", "2", "--out", str(out), "--workers", "1"]) == 2
    assert "lo > hi" in capsys.readouterr().err
    assert not out.exists()
    assert main(["--uncertainty", SET_FILE, "--set", "gentle", "--samples", "2", "--out", str(out)]) == 2
    assert not out.exists()


def test_cli_set_writes_the_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from fivebar_ros.cli.robustness import main

    out = tmp_path / "out"
    assert main(["--uncertainty", SET_FILE, "--samples", "2", "--seed", "4", "--laws", "plans", "--cases", "B",
                 "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    b = summary["laws"]["plans"]["B"]
    assert b["runs"] == 2 and 0 <= b["successes"] <= 2 and sum(b["outcomes"].values()) == 2
    assert summary["seed"] == 4 and (out / "dimensions_plans.png").stat().st_size > 5_000
    rows = (out / "runs.csv").read_text().splitlines()
    assert rows[0].split(",") == list(rb.SET_RESULT_COLUMNS) and len(rows) == 3
    # the same samples again: the same outcomes (seeded plants, deterministic runs)
    again = [rb.run_sample(rb.SampleRun(SET_FILE, "realistic", 4, k, "plans", "B")) for k in range(2)]
    assert sorted(r.run.k for r in again if not r.success) == b["failed_samples"]
    capsys.readouterr()


def test_set_runs_take_a_plans_file_with_its_own_limits(tmp_path: Path) -> None:
    """``plans_file``: the plan laws read that file, each plan with the limits it was made for. A copy of
    the stored B plan declared for a 3 N m clamp runs clamped there (its peak sent torque 4.5 N m at
    6 N m), and a missing file is refused before any run."""
    import yaml

    from fivebar_ros.control import plans as store
    from fivebar_ros.errors import ConfigError

    doc = store.load_document(store.default_plans_path())
    entry = doc["plans"]["B"]
    entry["limits"]["torque_limit"] = 3.0
    path = tmp_path / "plans.yaml"
    path.write_text(yaml.safe_dump({"version": doc["version"], "plans": {"B": entry}}))
    ours = rb.run_sample(rb.SampleRun(SET_FILE, "realistic", 0, 1, "plans", "B", plans_file=str(path)))
    base = rb.run_sample(rb.SampleRun(SET_FILE, "realistic", 0, 1, "plans", "B"))
    assert base.peak_sent > 4.0 and ours.peak_sent <= 3.0 + 1e-12
    with pytest.raises(ConfigError, match="does not exist"):
        rb.sample_runs(SET_FILE, "realistic", 1, 0, ["plans"], ["B"], plans_file=str(tmp_path / "none.yaml"))


def test_identified_gains_leave_each_motor_its_identification_error_and_clamp_with_its_margin() -> None:
    """``identified_gain_error``: the driver divides by gains identified to within it, so a motor's
    effective gain is 1 / (1 + e) with |e| <= it (seeded by the run), not the sample's 0.9-1.1; every
    law's clamp is 6 N m (1 - it), so the applied torque stays within 6 N m; a bad value is refused."""
    from fivebar_ros.errors import ConfigError
    from fivebar_ros.model.plant_description import UncertaintySet

    err = 0.005
    plant = UncertaintySet.from_yaml(SET_FILE).sample(3, 0)
    run = rb.SampleRun(SET_FILE, "realistic", 0, 3, "plans", "B", identified_gain_error=err)
    assert rb.calibrated_plant(plant, rb.SampleRun(SET_FILE, "realistic", 0, 3, "plans", "B")) is plant
    gains = rb.calibrated_plant(plant, run).gains()
    assert np.all(np.abs(1.0 / gains - 1.0) <= err + 1e-12) and not np.allclose(gains, plant.gains())
    assert np.array_equal(gains, rb.calibrated_plant(plant, run).gains())  # seeded: the same again
    other = rb.calibrated_plant(plant, rb.SampleRun(SET_FILE, "realistic", 0, 4, "plans", "B", identified_gain_error=err))
    assert not np.array_equal(gains, other.gains())
    res = rb.run_sample(run)
    assert res.outcome != "error", res.message
    assert res.peak_sent <= rb.SET_TORQUE_LIMIT * (1.0 - err) + 1e-12 and res.peak_applied <= rb.SET_TORQUE_LIMIT
    for bad in (-0.01, 0.5, math.nan):
        with pytest.raises(ConfigError, match="identified_gain_error"):
            rb.sample_runs(SET_FILE, "realistic", 1, 0, ["plans"], ["B"], identified_gain_error=bad)


def test_fivebar_sim_effort_limit_clamps_every_law_of_the_sequence() -> None:
    """``fivebar-sim --effort-limit``: the stored full turn's laws clamp there (a driver's derated
    effort limit) instead of at their plans' 6 N m; step 1 peaks at 5.6 N m unclamped; a bad value is
    refused."""
    from fivebar_ros.cli import sim as clisim
    from fivebar_ros.cli.steps import roll_steps
    from fivebar_ros.errors import ConfigError

    def peak(extra: list[str]) -> float:
        args = clisim.build_parser().parse_args(
            ["--plan", "--steps", "2", "--mu", "0.6", "--torque-limit", "6", "--rate", "1000", "--duration", "2.5",
             *extra])
        args.quiet = True
        params, q0, qd0 = clisim._law_and_start(args)
        result, _ = roll_steps(args, clisim.controller_model(args), params, q0, qd0)
        return max(float(np.max(np.abs(np.asarray(s.log.torque)))) for s in result.segments)

    assert peak([]) > 5.5
    assert peak(["--effort-limit", "5.5"]) <= 5.5 + 1e-12
    with pytest.raises(ConfigError, match="effort-limit"):
        args = clisim.build_parser().parse_args(["--effort-limit", "-1"])
        clisim._law_and_start(args)


def test_the_feedback_law_is_measured_with_its_gains() -> None:
    """``plans_feedback`` is offered (the control layer has the feedback) and its plans carry the stored
    gains, where ``plans`` has none: the two laws measured are not the same law."""
    assert rb.tracking_available()
    assert rb._stored_plan("plans_feedback", "B").tracking_gains is not None
    assert rb._stored_plan("plans", "B").tracking_gains is None
