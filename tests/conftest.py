"""Shared fixtures: the case-4 scenario, its scene (read-only) and its arm models.

Expensive objects (pinocchio models, the initial IK of a scene) are built once per
session.  Fixtures handed out here are treated as read-only by the tests; a test
that steps a controller builds its own scene.  Plain helpers are in ``support.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from app.model.robot import ArmModel
from app.scenario import Scenario, load_scenario
from app.scenario.scene import Scene, build_scene
from tests.support import scenario_path


@pytest.fixture(scope="session")
def case4_scenario() -> Scenario:
    """``scenarios/case4_two_tools.toml``: two arms, tools converging."""
    return load_scenario(scenario_path("case4_two_tools"))


@pytest.fixture(scope="session")
def case4_scene(case4_scenario: Scenario) -> Scene:
    """The case-4 scene with its initial configuration (do not step its controller)."""
    return build_scene(case4_scenario)


@pytest.fixture(scope="session")
def arms(case4_scene: Scene) -> list[ArmModel]:
    """The left and right arm models of case 4 (bases mirrored about the patient)."""
    return case4_scene.arms


@pytest.fixture(scope="session")
def left_arm(arms: list[ArmModel]) -> ArmModel:
    """The left arm model of case 4."""
    return arms[0]


# ------------------------------------------------------------------ test tiers
SLOW_TESTS = (
    # a cold compile of three scenes in a process of its own (~80 s)
    "tests/core/test_hqp_kernels.py::test_no_kernel_is_compiled_for_a_constant_argument",
    # whole files: browser sessions, Dask clusters, soaks, bursts of real signals
    "tests/web/test_web_first_minute.py",
    "tests/sim/test_sweep.py",
    "tests/devtools/test_soak.py",
    "tests/web/test_stop_signals.py",
    # compiles every shipped scene into an empty cache
    "tests/core/test_kernel_cache.py::test_compile_leaves_no_kernel_of_a_shipped_scene_to_compile",
    "tests/runtime/test_first_start.py::test_first_start_answers_and_shows_progress_while_compiling",
    "tests/runtime/test_first_start.py::test_a_stop_signal_during_the_first_start_compile_stops_everything",
    "tests/runtime/test_first_start.py::test_a_failing_compile_is_one_error",
    "tests/runtime/test_first_start.py::test_a_killed_app_leaves_no_compile_behind",
    "tests/runtime/test_cores.py::test_serve_splits_the_cpus_unless_turned_off",
    # long closed loops and command-line runs in subprocesses
    "tests/sim/test_narms.py::test_three_arms_scenario_runs_from_the_command_line",
    "tests/core/test_obstacle_shapes.py::test_shapes_demo_runs_clean",
    "tests/runtime/test_session.py::test_a_killed_server_leaves_a_session_that_replays_up_to_its_last_line",
    "tests/runtime/test_session.py::test_sigterm_leaves_a_complete_session_that_replays_to_1e_9",
    "tests/runtime/test_session.py::test_run_session_writes_metrics_plots_report_and_export",
    "tests/runtime/test_session.py::test_panel_record_button_then_replay_with_the_time_slider",
    "tests/runtime/test_session.py::test_parquet_export_matches_csv",
    "tests/runtime/test_session.py::test_corrupted_session_line_is_one_line_exit_2",
    "tests/web/test_web_many_clients.py",
    # a new user's first page in Chromium (also marked browser)
    "tests/web/test_web_new_user.py::test_every_plot_draws_each_of_its_series_in_its_colour",
    "tests/web/test_web_new_user.py::test_software_webgl_notice_is_shown_once_per_browser",
    "tests/web/test_web_new_user.py::"
    "test_status_line_stays_in_view_when_the_panel_is_scrolled_to_the_bottom",
    "tests/devtools/test_bench.py::test_cli_json_is_the_only_stdout",
    "tests/sim/test_runner.py::test_cli_run_writes_metrics_and_plots",
    "tests/sim/test_runner.py::test_cli_set_manipulability_off",
    "tests/sim/test_examples.py",
    "tests/sim/test_anatomy.py",
    "tests/sim/test_comparable_cases.py",
    "tests/web/test_web_narms.py",
    "tests/core/test_pair_coherence.py::test_joint_velocities_are_those_of_measuring_every_pair",
    "tests/scenario/test_hostile.py::test_cli_refuses_hostile_values_fast_and_quietly",
    "tests/scenario/test_hostile.py::test_fast_sphere_through_both_tools_at_any_period",
    "tests/scenario/test_hostile.py::test_tool_tool_contact_is_measured_when_its_rows_are_off",
    "tests/scenario/test_hostile.py::test_contact_is_reported_with_everything_off",
    "tests/scenario/test_hostile.py::test_damper_keeps_safety_distance_with_avoidance_off",
    "tests/devtools/test_bench.py::test_drag_bench_is_deterministic_and_reports_the_drags",
    "tests/devtools/test_bench.py::test_memory_option_reports_rss",
    "tests/web/test_web_server.py::test_a_view_button_pressed_before_the_first_framing_is_not_undone",
    "tests/web/test_web_server.py::test_signal_stops_the_cli_server_and_frees_the_port",
    "tests/core/test_obstacle_shapes.py::test_convex_mesh_distance_is_the_mesh_distance",
    "tests/sim/test_runner.py::test_cli_bad_scenario_file",
    "tests/sim/test_runner.py::test_cli_run_quiet_has_no_traceback",
    "tests/sim/test_runner.py::test_good_template_runs",
    "tests/core/test_urdf_arms.py::test_xarm7_scenario_circles_under_the_rcm",
    "tests/core/test_urdf_arms.py::test_generated_7dof_urdf_circles_under_the_rcm",
    "tests/core/test_urdf_arms.py::test_xarm7_with_a_tool_urdf_and_a_straight_tool_hold_the_rcm",
    "tests/core/test_urdf_arms.py::test_generated_urdf_with_prismatic_joints_circles_under_the_rcm",
    "tests/core/test_urdf_arms.py::test_plots_of_a_single_arm_without_obstacles_do_not_warn",
    "tests/core/test_urdf_arms.py::test_example_robot_data_package_meshes_resolve_from_its_share_folder",
    "tests/sim/test_narms.py::test_four_panda_arms_run_headless",
    "tests/scenario/test_hostile.py::test_tool_trapped_in_sphere_does_not_drift",
    "tests/scenario/test_hostile.py::test_case1_path_holds_rcm_at_any_period",
    # the recorded session's fixture (a server in a subprocess, ~9 s)
    "tests/runtime/test_session.py::test_truncated_session_is_one_line_exit_2_naming_file_and_line",
    "tests/runtime/test_session.py::test_a_session_of_another_format_version_is_refused",
    # many servers or many connections each
    "tests/web/test_web_fuzz.py::test_scenario_picker_never_names_a_file",
    "tests/web/test_web_fuzz.py::test_burst_of_thousands_of_updates",
    "tests/web/test_access.py::test_no_control_without_the_access_code",
    "tests/web/test_web_new_user.py::"
    "test_endoscope_frustum_is_shown_and_labelled_where_an_arm_holds_the_endoscope",
    "tests/web/test_web_new_user.py::test_endoscope_frustum_is_hidden_in_teleop_and_labelled_when_shown",
    "tests/devtools/test_soak_landing.py",
    "tests/web/test_web_buffer_events.py::test_an_unguarded_push_from_another_thread_touches_the_loop",
    # command-line runs in subprocesses
    "tests/core/test_obstacle_shapes.py::test_cli_exit_2_one_line",
    "tests/sim/test_runner.py::test_cli_bad_override",
    "tests/scenario/test_hostile.py::test_start_outside_insertion_range_is_bad_input",
)
"""Tests of the slow tier (marker ``slow``) besides those marked in their files; the
README's quick command leaves them out.  Each entry is a file or a test's node id
without its parameters, and must name collected tests (checked below)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    seen = set()
    for item in items:
        node = item.nodeid.split("[", 1)[0]
        for entry in SLOW_TESTS:
            if node == entry or node.startswith(entry + "::"):
                item.add_marker(pytest.mark.slow)
                seen.add(entry)
    # An entry must name collected tests when its file was collected (a run of a few
    # files or folders checks their entries), and its file must exist.
    collected = {i.nodeid.split("::", 1)[0] for i in items}
    root = Path(str(config.rootpath))
    missing = [e for e in SLOW_TESTS if e not in seen
               and (e.split("::", 1)[0] in collected or not (root / e.split("::", 1)[0]).exists())]
    if missing:
        raise pytest.UsageError(f"tests/conftest.py SLOW_TESTS names no test: {missing}")
