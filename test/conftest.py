"""Test isolation: ROS traffic stays on this host and on a domain of this test process only."""
import os
import zlib


def _domain_id() -> int:
    """A DDS domain of this test process: one per pytest-xdist worker of this run (workers gw0, gw1, ... of one
    run get consecutive domains from a base drawn from the run's id), else drawn from the process id, so
    concurrent runs, their workers and developers' shells never see each other's nodes. 100-199: above the
    domains people use by hand (0-101 is the portable range; Fast DDS' ports stay valid up to 232)."""
    worker, run = os.environ.get("PYTEST_XDIST_WORKER"), os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if worker and run:
        count = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
        slots = max(1, 100 // count)
        return 100 + (zlib.crc32(run.encode()) % slots) * count + int(worker.lstrip("gw") or 0) % count
    return 100 + os.getpid() % 100


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if os.environ.get("PYTEST_XDIST_WORKER"):  # workers of one run must differ, whatever the shell set
    os.environ["ROS_DOMAIN_ID"] = str(_domain_id())
else:
    os.environ.setdefault("ROS_DOMAIN_ID", str(_domain_id()))
os.environ.setdefault("MPLBACKEND", "Agg")

# after the environment above: nothing below may start DDS or matplotlib before it is set
import pytest  # noqa: E402

from isolation_monitor.core.model.rigid_body import RigidBodyModel  # noqa: E402
from isolation_monitor.io.config import default_facility_path, load_facility  # noqa: E402

# Markers (registered in pytest.ini): `ros` for tests that start DDS participants, `slow` for large bags and long
# runs. Whole modules by file name, single tests by (file, function name); test_suite_markers.py checks that
# every name here still exists, so a renamed test cannot silently move into `make test-fast`.
ROS_MODULES = frozenset({
    "test_bags_live_offline.py", "test_bags_ros.py", "test_faults_interlock.py", "test_faults_live.py",
    "test_floor_ros.py",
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
    ("test_faults_interlock.py", "test_two_monitors_on_one_interlock_hold_it_false_and_name_each_other"),
    ("test_faults_interlock.py", "test_a_monitor_resumed_after_a_stall_never_repeats_its_old_true"),
    ("test_faults_interlock.py",
     "test_a_lifecycle_request_the_state_does_not_allow_is_answered_false_and_the_node_lives"),
    ("test_faults_interlock.py", "test_up_answers_an_invalid_lifecycle_request_and_keeps_running"),
    ("test_faults_interlock.py", "test_a_stopped_clock_source_is_named_as_the_reason"),
    ("test_faults_interlock.py", "test_a_wrong_message_type_on_a_live_sensor_topic_is_named"),
    ("test_faults_interlock.py", "test_use_sim_time_cannot_change_on_a_running_node"),
})
# whole analyses of recordings, many seeds or facilities, real processes and signals: the bulk of the suite's time
# (measured: these 14 modules took 385 of the 524 s `make test-fast` spent before they were marked)
SLOW_MODULES: frozenset[str] = frozenset({
    "test_diag_falsetrip.py", "test_faults_time.py", "test_faults_history.py", "test_bags_archive.py",
    "test_bags_analyze.py", "test_bags_archive_split.py", "test_faults_signals.py", "test_oma_generated.py",
    "test_bags_calibrate.py", "test_bags_outputs.py", "test_faults_bags.py", "test_bags_report.py",
    "test_model_calibrate.py", "test_floor_cli.py",
})
SLOW_TESTS = frozenset({
    ("test_diag_diagnoser.py", "test_softened_support_is_found_and_named"),  # 20 seeds x 68 windows
    ("test_diag_diagnoser.py", "test_slow_drift_is_seen_by_the_rolling_baseline"),  # 348 windows, one localised each
    ("test_timebase.py", "test_an_archive_stamped_since_boot_shows_no_1970_date"),  # simulate + analyze x 2
    # whole analyses of a recording, some in their own process (file-size limits, a locked history)
    *(("test_faults_outputs.py", name) for name in (
        "test_another_recording_with_the_same_stamps_is_never_taken_for_stored_data",
        "test_a_history_locked_by_another_writer_fails_the_run",
        "test_a_full_disk_while_writing_the_history_fails_the_run",
        "test_a_json_that_cannot_be_written_leaves_the_old_file_whole",
        "test_calibrate_out_onto_a_symlink_writes_its_target",
        "test_a_silent_sensor_beside_three_good_ones_is_a_warning_and_the_others_identify",
        "test_a_new_history_in_a_new_folder_is_created",
        "test_a_rate_within_the_tolerance_is_used",
        "test_json_onto_a_symlink_writes_its_target_and_keeps_the_link",
        "test_a_rate_the_stamps_deny_is_refused")),
    ("test_diag_falsetrip.py", "test_a_support_loss_the_diagnosis_finds_still_trips_within_two_windows"),  # 2 x 82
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
