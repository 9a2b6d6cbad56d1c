"""Fault campaign, signals (docs/reliability.md): every command and node stops on SIGINT, SIGTERM and SIGHUP as on
Ctrl-C, also as a shell's background job (SIGINT ignored), also during start-up; partial outputs are kept, the
open segment closed, published messages delivered; never a traceback. Real processes, real bags."""

from __future__ import annotations

import json
import signal
import time

import pytest
from faults import command, descendants, kill, started, wait_for_line, wait_gone
from rosbags.highlevel import AnyReader
from test_bags_read import random_sensor_data, write_imu_bag

from isolation_monitor.io.config import share_dir

BUNDLED = share_dir() / "bags" / "healthy_baseline.mcap"  # 20 min at 25 Hz: twelve 100 s windows


@pytest.mark.parametrize(("sig", "background", "status", "said"), [
    (signal.SIGTERM, False, 143, "terminated (SIGTERM)"),  # what `timeout` sends
    (signal.SIGINT, True, 130, "interrupted"),  # `analyze ... &` in a script: SIGINT was ignored
    (signal.SIGHUP, False, 129, "terminated (SIGHUP)"),  # the terminal closed
])
def test_analyze_keeps_its_finished_windows_on_any_stop_signal(tmp_path, sig, background, status, said):
    out, results = tmp_path / "partial.json", tmp_path / "partial_bag"
    cmd = command("isolation-monitor", "analyze", str(BUNDLED), "--window", "100", "--overlap", "0",
                  "--json", str(out), "--out", str(results))
    with started(cmd, background=background) as proc:
        assert wait_for_line(proc.stdout, "window", 120) is not None  # the first of twelve windows is done
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert err.strip().endswith(f"isolation-monitor analyze: {said}") and "Traceback" not in err
    doc = json.loads(out.read_text())
    assert 1 <= len(doc["windows"]) < 12
    assert doc["summary"]["complete"] is False and doc["summary"]["error"] == said
    with AnyReader([results]) as reader:  # the results bag was closed, so it is readable
        assert {c.topic: c.msgcount for c in reader.connections}["/diagnostics"] == len(doc["windows"])


def test_analyze_started_under_nohup_runs_on_through_sighup(tmp_path):
    """`nohup isolation-monitor analyze ...`: the user asked for SIGHUP to be ignored, so a closed terminal does not
    stop the analysis; it finishes every window (and SIGTERM would still stop it)."""
    out = tmp_path / "all.json"
    cmd = command("isolation-monitor", "analyze", str(BUNDLED), "--window", "100", "--overlap", "0", "--json", str(out))
    with started(cmd, nohup=True) as proc:
        assert wait_for_line(proc.stdout, "window", 120) is not None
        proc.send_signal(signal.SIGHUP)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "Traceback" not in err, err
    doc = json.loads(out.read_text())
    assert len(doc["windows"]) == 12 and doc["summary"]["complete"] is True


def test_simulate_stopped_by_sigterm_leaves_no_partial_bag(tmp_path):
    out = tmp_path / "sim.mcap"
    cmd = command("isolation-monitor", "simulate", "--out", str(out), "--duration", "36000", "--rate", "50")
    with started(cmd) as proc:
        deadline = time.monotonic() + 60
        while not out.with_name("sim.partial").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert err.strip().endswith("isolation-monitor simulate: terminated (SIGTERM)")
    assert list(tmp_path.iterdir()) == []  # neither the bag nor the half-written .partial folder


def test_replay_drains_on_sigterm_and_background_record_closes_on_sigint(tmp_path):
    """replay -> record over DDS: replay stopped by SIGTERM delivers every message it published; record, started
    as a background job (SIGINT ignored), still stops on SIGINT and closes its segment with all of them."""
    bag = write_imu_bag(tmp_path / "src", random_sensor_data(30.0, 50.0))  # 6000 messages over 30 s
    rec = tmp_path / "rec"
    with started(command("isolation-monitor", "record", str(rec), "--reliable"), background=True) as recorder:
        assert wait_for_line(recorder.stdout, "recording", 60) is not None
        with started(command("isolation-monitor", "replay", str(bag), "--wait", "15")) as player:
            assert wait_for_line(player.stdout, "replaying", 60) is not None
            time.sleep(2.0)
            player.send_signal(signal.SIGTERM)
            out, err = player.communicate(timeout=60)
        assert player.returncode == 0 and "Traceback" not in err, err
        assert "replay terminated (SIGTERM)" in out
        published = int(out.split("published ")[1].split()[0])
        assert 0 < published < 6000
        time.sleep(0.5)
        recorder.send_signal(signal.SIGINT)
        out, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 0 and "Traceback" not in err, err
    (segment,) = rec.iterdir()
    with AnyReader([segment]) as reader:  # closed cleanly: metadata.yaml written, readable
        assert sum(c.msgcount for c in reader.connections) == published


def test_replay_as_background_job_stops_on_sigint(tmp_path):
    bag = write_imu_bag(tmp_path / "src", random_sensor_data(30.0, 20.0))
    with started(command("isolation-monitor", "replay", str(bag), "--wait", "0"), background=True) as player:
        assert wait_for_line(player.stdout, "replaying", 60) is not None
        time.sleep(0.5)
        player.send_signal(signal.SIGINT)
        out, err = player.communicate(timeout=60)
    assert player.returncode == 0 and "replay interrupted" in out and "Traceback" not in err, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_record_closes_its_segment_on_sigterm_and_sighup(tmp_path, sig):
    bag = write_imu_bag(tmp_path / "src", random_sensor_data(10.0, 20.0))
    rec = tmp_path / "rec"
    with started(command("isolation-monitor", "record", str(rec), "--reliable")) as recorder:
        assert wait_for_line(recorder.stdout, "recording", 60) is not None
        with started(command("isolation-monitor", "replay", str(bag), "--wait", "15", "--rate", "20")) as player:
            out, err = player.communicate(timeout=60)
        published = int(out.split("published ")[1].split()[0])
        recorder.send_signal(sig)
        out, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 0 and "Traceback" not in err, err
    (segment,) = rec.iterdir()
    with AnyReader([segment]) as reader:
        assert sum(c.msgcount for c in reader.connections) == published == 800


@pytest.mark.parametrize("delay_s", [0.3, 1.0, 2.0])
def test_node_stopped_during_start_up_prints_no_traceback(delay_s):
    """rigid_body_model's console script: a Ctrl-C while Python imports, while ROS initialises or while the node is
    built is a clean stop."""
    with started(command("rigid_body_model")) as proc:
        time.sleep(delay_s)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "Traceback" not in err + out, err


def test_node_as_background_job_stops_on_sigint_and_on_sigterm():
    for sig in (signal.SIGINT, signal.SIGTERM):
        with started(command("deviation_monitor", "--ros-args", "-p", "autostart:=true"), background=True) as proc:
            assert wait_for_line(proc.stderr, "[WARN]", 60) is not None  # isolation_ok = false: it is up
            proc.send_signal(sig)
            _out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0 and "Traceback" not in err, (sig, err)


@pytest.mark.parametrize("delay_s", [0.5, 2.5])
def test_up_stopped_during_start_up_prints_no_traceback_and_leaves_no_process(delay_s):
    with started(command("isolation-monitor", "up")) as proc:
        time.sleep(delay_s)
        tree = descendants(proc.pid)
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    # 0: `up` stopped the suite; 130: interrupted before it started one (still parsing, on a loaded machine)
    assert proc.returncode in (0, 130) and "Traceback" not in err, err
    assert proc.returncode == 0 or err.strip().splitlines()[-1].endswith(": interrupted")
    assert not wait_gone(tree, 10)


def test_up_killed_leaves_no_orphan_worker_or_resource_tracker():
    """SIGKILL gives `up` no chance to stop its spawned identification worker: the worker notices and exits, and
    the multiprocessing resource tracker with it."""
    tree: set[int] = set()
    try:
        with started(command("isolation-monitor", "up")) as proc:
            assert wait_for_line(proc.stdout, "isolation_monitor up", 120) is not None
            tree = descendants(proc.pid)
            assert len(tree) >= 2  # the identification worker and the resource tracker
            proc.send_signal(signal.SIGKILL)
            proc.wait(30)
            left = wait_gone(tree, 10)
    finally:
        for pid in tree:  # orphans are no longer below the dead parent: end them by the pids seen
            kill(pid)
    assert not left, left


def test_a_stop_signal_inside_the_executor_constructor_is_raised_once_the_executor_is_whole():
    """CI once saw `Executor.__del__ ... no attribute '_sigint_gc'` on stderr: SIGINT landed inside rclpy's
    constructor (the node's start-up line was already out). A real SIGINT is raised at exactly that line here."""
    import gc
    import inspect
    import sys

    import rclpy
    from rclpy import executors
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from isolation_monitor import interrupts
    from isolation_monitor.ros.common import new_executor

    constructor = executors.Executor.__init__
    source, first = inspect.getsourcelines(constructor)
    target = first + next(i for i, text in enumerate(source) if "self._sigint_gc = " in text)
    raised = []

    def line_tracer(frame, event, arg):
        if event == "line" and frame.f_lineno == target and not raised:
            raised.append(target)
            signal.raise_signal(signal.SIGINT)
        return line_tracer

    def tracer(frame, event, arg):
        return line_tracer if frame.f_code is constructor.__code__ else None

    unraisable: list[object] = []
    previous_hook, sys.unraisablehook = sys.unraisablehook, unraisable.append
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    previous = interrupts.install()
    try:
        sys.settrace(tracer)
        try:
            with pytest.raises(KeyboardInterrupt):
                new_executor(context)
        finally:
            sys.settrace(None)
        gc.collect()
    finally:
        interrupts.restore(previous)
        sys.unraisablehook = previous_hook
        context.try_shutdown()
    assert raised and unraisable == []
