"""Test isolation: ROS traffic stays on this host and on a domain of this test process only."""
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# A domain per test process, so concurrent CI runs or developers' shells never see each other.
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.io.config import default_facility_path, load_facility

# Markers (registered in pytest.ini): `ros` for tests that start DDS participants, `slow` for large bags and long
# runs. Whole modules by file name, single tests by (file, function name); test_suite_markers.py checks that
# every name here still exists, so a renamed test cannot silently move into `make test-fast`.
ROS_MODULES = frozenset({
    "test_bags_live_offline.py", "test_bags_ros.py", "test_faults_live.py", "test_floor_ros.py",
    "test_ros_deploy.py", "test_ros_e2e.py", "test_ros_identifier.py", "test_ros_processes.py", "test_ros_up.py",
    "test_ros_native.py",
})
ROS_TESTS = frozenset({
    ("test_faults_grading.py", "test_deviation_monitor_publishes_stale_and_not_ok_for_a_window_without_modes"),
    ("test_faults_grading.py", "test_up_with_windows_too_short_to_identify_runs_on_and_stops_cleanly"),
    ("test_faults_inputs.py", "test_identifier_parameters_out_of_range_are_refused_at_start_up"),
    ("test_faults_inputs.py",
     "test_run_time_changes_out_of_range_are_refused_with_the_reason_and_the_nodes_keep_running"),
    ("test_faults_signals.py", "test_replay_drains_on_sigterm_and_background_record_closes_on_sigint"),
    ("test_faults_signals.py", "test_replay_as_background_job_stops_on_sigint"),
    ("test_faults_signals.py", "test_record_closes_its_segment_on_sigterm_and_sighup"),
    ("test_faults_signals.py", "test_up_stopped_during_start_up_prints_no_traceback_and_leaves_no_process"),
    ("test_faults_signals.py", "test_up_killed_leaves_no_orphan_worker_or_resource_tracker"),
    ("test_faults_signals.py",
     "test_a_stop_signal_inside_the_executor_constructor_is_raised_once_the_executor_is_whole"),
    ("test_faults_worker.py", "test_identifier_node_keeps_every_window_when_its_worker_is_killed"),
    ("test_ros_interlock.py", "test_a_stopped_or_killed_monitor_reads_not_ok_within_the_deadline"),
    ("test_ros_interlock.py", "test_a_monitor_starved_of_sensor_data_reads_not_ok_within_its_timeout"),
    ("test_ros_nodes.py", "test_model_node_latches_and_follows_payload"),
    ("test_ros_nodes.py", "test_bad_start_up_parameters_raise_one_clear_error"),
    ("test_ros_nodes.py", "test_monitor_grades_windows_interlocks_and_goes_stale"),
    ("test_ros_nodes.py", "test_bringup_leaves_no_threads_behind"),
    ("test_ros_params.py", "test_parameter_file_loads_and_applies"),
    ("test_ros_params.py", "test_bad_parameter_files_are_one_clear_error"),
    ("test_ros_params.py", "test_monitor_refuses_each_kind_of_bad_value_and_keeps_its_old_one"),
    ("test_ros_params.py", "test_parameter_file_keys_apply_under_a_namespace"),
    ("test_ros_params.py", "test_parameter_ranges_are_declared_for_ros2_param_describe"),
    ("test_ros_params.py", "test_what_a_user_types_last_wins_a_file_and_p_in_both_orders"),
})
SLOW_MODULES: frozenset[str] = frozenset()
SLOW_TESTS = frozenset({
    ("test_diag_diagnoser.py", "test_softened_support_is_found_and_named"),  # 20 seeds x 68 windows
    ("test_diag_probability.py", "test_stated_probability_is_a_frequency_for_neighbouring_supports"),  # 20 seeds
    ("test_diag_probability.py", "test_two_moderate_changes_are_preferred_to_one_broken_spring"),  # 10 fits
})


@pytest.hookimpl(tryfirst=True)  # before -m deselects
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark each test `ros` / `slow` from the tables above."""
    for item in items:
        key = (item.path.name, getattr(item, "originalname", item.name))
        if item.path.name in ROS_MODULES or key in ROS_TESTS:
            item.add_marker(pytest.mark.ros)
        if item.path.name in SLOW_MODULES or key in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def model() -> RigidBodyModel:
    """The bundled reference facility's model (the paper's 350 t block), built once for the whole run."""
    return RigidBodyModel.from_facility(load_facility(default_facility_path()))


@pytest.fixture(scope="session")
def localiser(model: RigidBodyModel):
    """The diagnosis' Localiser of the reference model (its hypothesis family), built once for the whole run."""
    from isolation_monitor.core.monitor.localise import Localiser

    return Localiser(model)
