"""Shared pytest setup for fivebar_ros.

- DDS traffic stays on this machine: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, and a ROS_DOMAIN_ID
  unique to this test run unless one is already set (scripts/env.sh sets one per shell).
- Markers, assigned here by module, test name and fixture (:data:`INTEGRATION_MODULES`,
  :data:`INTEGRATION_FIXTURES`, :data:`SLOW_TESTS`, :data:`SLOW_FIXTURES`) rather than in the test
  files: ``integration`` (the test starts ROS processes or nodes on DDS) and ``slow`` (0.3 s or
  more: a simulated run, a subprocess, an optimisation). ``make test-fast`` runs ``-m "not integration and not slow"``; ``make test``
  runs everything.
- Fixtures: ``repo_root``; ``install_prefix`` (the colcon install prefix of fivebar_ros,
  install/fivebar_ros) and ``node_executable`` (a function: node name -> path of
  lib/fivebar_ros/<name>); ``model`` (the robot model, one per module); ``rclpy_context`` and
  ``rclpy_module_context`` (an initialised rclpy Context of its own, per test or per module: nodes
  in one context are one DDS participant); ``dbc_codec``, ``mit_models`` and ``device_data`` (the
  CAN codec of config/fivebar.dbc, the MIT actuator models, a fresh copy of config/devices.yaml).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from fivebar_ros.resources import install_prefix as _install_prefix

# Before anything imports rclpy: rcl reads these at rclpy.init().
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "fivebar_ros"

# -- markers -----------------------------------------------------------------------------------------

#: modules whose every test starts ROS processes or nodes on DDS
INTEGRATION_MODULES = frozenset({
    "test_controller_node",  # ControllerNode in process, a publisher process
    "test_driver_node",      # DriverNode against the CAN emulator, over DDS
    "test_estimator_node",   # EstimatorNode in process, over DDS
    "test_integration",      # whole-suite trials
    "test_robot_node",       # the robot executable (one process, the loop) over DDS
    "test_robot_parts",      # the robot's nodes beside the separate ones, in process (rclpy)
    "test_bringup_mock",     # calibration and identification through the mock driver and the excitation node
    "test_signals_events",   # node processes and their signal handling
})
#: tests, by module and function name, that start nodes on DDS in a module that is otherwise ROS-free
INTEGRATION_TESTS: dict[str, frozenset[str]] = {
    "test_trial_plant": frozenset({
        "test_a_sampled_plants_single_step_through_the_suite_is_its_replay",
    }),
    "test_socketcand": frozenset({
        "test_the_driver_process_runs_the_emulator_process_over_socketcand",
    }),
    "test_mock_plant_config": frozenset({
        "test_node_lockstep_starts_under_a_sensor_latency",
        "test_node_publishes_the_plants_offset_and_gain",
    }),
}
#: a test that uses one of these fixtures starts rclpy or a node executable
INTEGRATION_FIXTURES = frozenset({"rclpy_context", "rclpy_module_context", "ros", "context"})
#: tests that take 0.3 s or more (a simulated run, a subprocess, an optimisation), by module and
#: test function name (every parametrisation of it). Measured with ``pytest --durations=0`` on a
#: shared 2-core machine at load 2-5, where these take 0.3-17 s each, about 135 s together; the
#: rest of the ROS-free tests take about 12 s together (plus 6 s of collection). Re-measure when adding a test that runs
#: a simulation: ``pytest test/ -m "not integration and not slow" --durations=15``.
SLOW_TESTS: dict[str, frozenset[str]] = {
    "test_socketcand": frozenset({
        "test_the_emulator_process_serves_the_devices",
        "test_the_driver_process_runs_the_emulator_process_over_socketcand",
    }),
    "test_bag": frozenset({
        "test_topics_filter_and_keep_messages",
    }),
    "test_bench_harness": frozenset({
        "test_every_bench_module_is_in_the_catalog_and_takes_the_shared_flags",
    }),
    "test_landing_guard": frozenset({
        "test_offline_the_third_landing_slips_without_the_landing_guard_and_holds_with_it",
    }),
    "test_floor_guard": frozenset({
        "test_the_guard_keeps_step_4_on_its_pivot_on_a_sampled_robot",
        "test_the_guard_is_a_controller_parameter_laid_over_the_plans",
        "test_the_projection_is_the_closest_feasible_torque",
        "test_through_the_suite_the_guard_keeps_the_pivot_after_the_second_landing",
        "test_through_the_suite_the_landing_guard_keeps_the_pivot_across_the_third_landing",
        "test_the_supervisor_counts_the_cycles_the_guard_changed",
    }),
    "test_ensemble": frozenset({
        "test_nominal_member_is_the_planners_own_evaluation_bit_for_bit",
        "test_ensemble_plan_is_stored_with_its_ensemble",
        "test_executor_path_equals_in_process_path",
        "test_sampled_plant_differs_and_is_judged_with_its_own_floor",
        "test_a_plan_made_for_the_set_holds_on_its_ensemble_again",
        "test_the_controller_runs_the_plans_made_for_the_set_at_their_limits",
        "test_plans_made_for_the_set_are_made_for_it",
        "test_an_ensemble_with_latency_runs_its_plants_delayed",
    }),
    "test_calibration": frozenset({
        "test_a_narrow_sweep_reports_its_weak_combination_and_a_jig_fixes_it",
        "test_a_reversed_encoder_is_found",
        "test_a_sweep_without_motion_or_of_another_robot_is_refused",
        "test_cli_refuses_a_log_of_another_device_table",
        "test_cli_refuses_a_reversed_torque",
        "test_cli_writes_the_calibrated_table",
        "test_offsets_from_a_wide_sweep",
        "test_torque_signs_from_a_jog",
    }),
    "test_can_log_plot": frozenset({
        "test_a_driver_log_decodes_to_what_the_driver_published",
        "test_fivebar_plot_takes_a_can_log",
    }),
    "test_can_gyro_scale": frozenset({
        "test_calibration_writes_the_scale_and_the_driver_then_reads_si",
    }),
    "test_can_codecs": frozenset({
        "test_feedback_round_trip",
        "test_layout_matches_cantools_on_every_message",
        "test_mit_command_round_trip",
        "test_mit_reply_round_trip",
        "test_torque_command_round_trip",
    }),
    "test_can_fuzz": frozenset({
        "test_thirty_seconds_with_one_percent_lost_frames_reject_no_genuine_frame",
    }),
    "test_control": frozenset({
        "test_singular_configuration_is_flagged_and_bounded",
    }),
    "test_trial_plant": frozenset({
        "test_the_reports_offline_reference_runs_on_the_mocks_plant",
    }),
    "test_rest_landing": frozenset({
        "test_the_landing_vertex_down_while_lying_is_a_landing_at_the_located_contact",
    }),
    "test_control_loop": frozenset({
        "test_the_can_backend_drives_the_emulator",
        "test_the_loop_on_the_simulated_robot_is_the_lockstep_replay",
    }),
    "test_estimation": frozenset({
        "test_accelerometer_corrects_a_wrong_bias",
        "test_bias_estimated_at_rest",
        "test_case_and_phi_follow_a_landing",
        "test_projection_reduces_encoder_error",
        "test_trial_differentiated_positions",
        "test_trial_other_seeds",
        "test_trial_phi_g_with_reported_velocities",
        "test_trial_with_accelerometer",
    }),
    "test_fast_paths": frozenset({
        "test_plant_rolls_as_the_reference_simulator_until_the_landing",
        "test_runs_match_the_reference_simulator",
    }),
    "test_frames": frozenset({
        "test_urdf_tree_and_transform_put_every_joint_on_the_model_vertices",
    }),
    "test_bringup_rehearsal": frozenset({
        "test_the_full_turn_run_counts_landings_on_the_plant_it_is_given",
    }),
    "test_excitation_player": frozenset({
        "test_player_tracks_on_the_mock_core_lying_on_the_floor_link",
    }),
    "test_gait": frozenset({
        "test_stored_plans_file_loads_as_a_gait_or_a_sequence",
        "test_stored_full_turn_ends_where_no_step_can_begin",
        "test_sim_tracking_loads_the_stored_feedback_per_step",
        "test_sim_samples_runs_each_sample_and_counts_the_ends",
    }),
    "test_identification": frozenset({
        "test_cli_identifies_from_bags_and_writes_a_description",
        "test_cli_simulates_the_excitations_on_a_described_plant",
        "test_excitation_motion_closes_and_is_differentiated_consistently",
        "test_identification_meets_the_targets",
        "test_the_effort_delay_is_found_on_the_held_out_data",
        "test_without_a_payload_the_scale_rests_on_the_prior",
    }),
    "test_impact": frozenset({
        "test_penalty_contact_simulation_agrees_with_the_map",
    }),
    "test_layout": frozenset({
        "test_import_graph_has_no_cycle",
        "test_imports_follow_the_layers",
        "test_ros_modules_only_in_the_ros_layers",
    }),
    "test_lockstep": frozenset({
        "test_plant_reaction_is_the_momentum_rate_of_the_com",
        "test_release_from_start_delay_or_the_recorded_stamp",
        "test_replay_follows_the_fixed_grid_runner_within_the_estimators_error",
        "test_replay_of_a_plant_of_its_own",
        "test_replay_refuses_what_it_does_not_model",
        "test_seeded_noise_is_replayed_and_the_seed_matters",
        "test_the_landing_hold_keeps_the_old_pivot_within_its_friction",
    }),
    "test_mock_robot": frozenset({
        "test_dropout_is_seeded_and_has_its_rate",
        "test_gyro_noise_and_bias_while_frozen",
    }),
    "test_mujoco_plant": frozenset({
        "test_cli_plant_mujoco",
        "test_default_path_does_not_import_mujoco",
        "test_slippery_floor_slips",
    }),
    "test_multistep": frozenset({
        "test_a_hop_after_a_release_landing_goes_on_lying_on_the_floor_link",
        "test_cli_help_names_the_new_flags",
        "test_cli_steps_writes_csv_and_plots",
        "test_fixed_grid_is_the_suites_plant_and_controller",
        "test_params_for_step_is_asked_per_step_with_the_state_it_starts_from",
        "test_steps_chain_through_next_cases",
    }),
    "test_planner": frozenset({
        "test_a_profile_of_a_laws_own_torques_replays_it_and_is_stored_as_a_plan",
        "test_a_single_case_plan_keeps_the_stored_sequences",
        "test_replay_feedback_starts_the_next_step_where_the_tracked_step_lands",
        "test_profile_cma_stops_at_a_warm_start_that_is_feasible_and_reports_the_best_otherwise",
        "test_profile_lift_reports_an_evaluation_its_profile_reproduces",
        "test_static_lift_bounds_what_a_slow_lift_from_lying_can_do",
        "test_stored_plan_meets_its_constraints_independently",
        "test_stored_sequence_holds_per_step_plans_with_the_starts_they_were_made_for",
        "test_stored_sequence_step_meets_its_constraints_independently",
        "test_tiny_plan_of_case_a_round_trips_through_the_file_and_fivebar_sim",
        "test_tiny_sequence_plan_round_trips_through_the_file_and_fivebar_sim",
        "test_torque_profile_is_what_is_sent_through_the_rest_phase_and_the_roll",
    }),
    "test_plant": frozenset({
        "test_a_landing_while_lying_is_the_fixed_grid_runners",
        "test_falls_back_and_rests",
        "test_landing_goes_through_the_impact_map",
        "test_rolling_matches_the_offline_simulator",
        "test_the_impact_state_is_the_located_contacts",
    }),
    "test_plant_runs": frozenset({
        "test_fivebar_sim_steps_on_mujoco_runs_mujoco",
        "test_multistep_csv_motor_torques_and_the_report_use_the_motors",
        "test_roll_separates_plant_and_model",
    }),
    "test_repository": frozenset({
        "test_the_repository_speaks_of_the_product_alone",
    }),
    "test_robustness": frozenset({
        "test_set_runs_take_a_plans_file_with_its_own_limits",
        "test_a_run_around_a_stored_plan",
        "test_a_set_run_is_classified_as_the_success_rule_says",
        "test_cli_set_writes_the_summary",
        "test_map_cells_are_real_runs",
        "test_nominal_run_reproduces_the_simulator",
        "test_process_pool_and_dask_cluster_agree",
    }),
    "test_simulator": frozenset({
        "test_cli_bad_input_exits_2_with_a_message",
        "test_cli_writes_the_documented_csv",
        "test_control_rate_choice_is_converged",
        "test_fig6_kappa_1_fails_to_pass_90_deg",
        "test_passive_run_conserves_energy",
        "test_slope_experiment_of_sec5_switching_passes_shape_only_fails",
        "test_uphill_slope_decelerates_more",
    }),
    "test_supervisor": frozenset({
        "test_a_plans_file_sets_the_law_of_each_planned_case",
        "test_tracking_runs_the_feedback_stored_with_the_plans",
    }),
    "test_tracking": frozenset({
        "test_feedback_reduces_a_seeded_deviation",
        "test_growth_from_landing_to_landing_is_below_one_with_feedback",
        "test_riccati_converges_to_the_algebraic_solution",
        "test_stored_gains_reload_bit_for_bit",
        "test_the_package_plans_carry_feedback_that_reloads_identically",
        "test_two_linearisations_agree_along_a_planned_step",
    }),
    "test_trial_report": frozenset({
        "test_compare_offline_without_samples_is_empty",
        "test_fall_back_is_not_reproduced",
        "test_identical_run_is_reproduced",
        "test_max_phi_g_is_the_first_roll_over_s",
        "test_missed_commands_are_counted",
        "test_no_landing_is_not_reproduced",
        "test_no_switch_is_not_reproduced",
        "test_not_passing_90_is_not_reproduced",
        "test_phi_g_beyond_the_criterion_is_not_reproduced",
        "test_phi_g_error_after_the_window_is_not_compared",
        "test_phi_g_within_the_criterion_is_reproduced",
        "test_report_writes_plots_and_json",
        "test_robot_bag_without_metadata",
        "test_settings_other_than_the_run_are_not_reproduced",
        "test_switch_more_than_one_period_off_is_not_reproduced",
        "test_switch_one_period_late_is_reproduced",
    }),
}

#: module fixtures that run simulations (seconds each): a test that uses one is ``slow`` too
SLOW_FIXTURES: dict[str, frozenset[str]] = {
    "test_mujoco_plant": frozenset({"runs"}),
    "test_planner": frozenset({"paper_vs_auto", "sequence_run"}),
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every collected test ``integration`` and ``slow`` by the tables above."""
    for item in items:
        module = item.module.__name__.rpartition(".")[2] if item.module is not None else ""
        name = getattr(item, "originalname", item.name)
        fixtures = getattr(item, "fixturenames", ())
        if (module in INTEGRATION_MODULES or name in INTEGRATION_TESTS.get(module, ())
                or INTEGRATION_FIXTURES.intersection(fixtures)):
            item.add_marker(pytest.mark.integration)
        if name in SLOW_TESTS.get(module, ()) or SLOW_FIXTURES.get(module, frozenset()).intersection(fixtures):
            item.add_marker(pytest.mark.slow)


# -- the build ---------------------------------------------------------------------------------------


def _find_install_prefix() -> Path | None:
    try:
        return _install_prefix()
    except FileNotFoundError:
        return None


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def install_prefix() -> Path:
    """The colcon install prefix of fivebar_ros (normally <repo>/install/fivebar_ros)."""
    prefix = _find_install_prefix()
    if prefix is None or not prefix.is_dir():
        pytest.fail("fivebar_ros is not built: run `make setup` (colcon build) first")
    return prefix


@pytest.fixture(scope="session")
def node_executable(install_prefix: Path) -> Callable[[str], Path]:
    """Return a function mapping a node name (driver, estimator, ...) to its executable."""

    def lookup(name: str) -> Path:
        path = install_prefix / "lib" / PACKAGE / name
        if not (path.is_file() and os.access(path, os.X_OK)):
            pytest.fail(f"node executable {path} is missing or not executable")
        return path

    return lookup


# -- the model ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def model() -> Any:
    """The robot model of config/robot.yaml (fivebar_ros.model.dynamics.RobotModel), one per module."""
    from fivebar_ros.model.dynamics import RobotModel

    return RobotModel.load()


# -- rclpy -------------------------------------------------------------------------------------------


def _rclpy_context() -> Iterator[Any]:
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def rclpy_context() -> Iterator[Any]:
    """An initialised rclpy Context of this test's own (shut down after it)."""
    yield from _rclpy_context()


@pytest.fixture(scope="module")
def rclpy_module_context() -> Iterator[Any]:
    """One initialised rclpy Context for the module (one DDS participant: nodes created in it find
    each other at once, without a discovery round per test)."""
    yield from _rclpy_context()


# -- CAN ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def dbc_codec() -> Any:
    """The CAN codec of config/fivebar.dbc (fivebar_ros.can.dbc_codec.DbcCodec; stateless, shared)."""
    from fivebar_ros.can.dbc_codec import DbcCodec

    return DbcCodec.load()


@pytest.fixture(scope="session")
def mit_models() -> Any:
    """The MIT-protocol actuator models (fivebar_ros.can.mit.load_mit_models())."""
    from fivebar_ros.can import mit

    return mit.load_mit_models()


@pytest.fixture
def device_data() -> dict[str, Any]:
    """A fresh copy of config/devices.yaml as loaded YAML (a test may change it)."""
    data = yaml.safe_load((REPO_ROOT / "config" / "devices.yaml").read_text())
    assert isinstance(data, dict)
    return data
