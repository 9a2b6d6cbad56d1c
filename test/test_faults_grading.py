"""Fault campaign, grading: a window the data cannot support (no mode identified, all sensors missing, windows
too short to identify) never kills deviation_monitor or analyze; it is graded 'cannot grade' with the reason, its
statuses go STALE and the interlock is not OK (docs/reliability.md)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import rclpy
from fault_bags import write_faulty_bag
from std_msgs.msg import String

from isolation_monitor.bringup import bringup
from isolation_monitor.cli import main
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config
from isolation_monitor.core.oma.align import SensorChunk
from isolation_monitor.core.oma.pipeline import PipelineConfig
from isolation_monitor.core.oma.stream import WindowStream
from isolation_monitor.core.results import ChannelQuality, DataQuality, Level, WindowResult
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.io.schema import window_to_json
from isolation_monitor.ros.common import LATCHED_QOS
from isolation_monitor.status_names import (
    DIAGNOSIS_STATUS_NAME,
    ISOLATION_STATUS_NAME,
    MODE_STATUS_PREFIX,
    sensor_status_name,
)
from isolation_monitor.testing import synthetic_windows
from isolation_monitor.topics import WINDOW_TOPIC


def empty_window(model, start_s: float = 3000.0) -> WindowResult:
    q = DataQuality(channels=tuple(ChannelQuality(n, False, "no data (xyz)", gap_fraction=1.0)
                                   for n in model.facility.sensor_names), n_samples=15000, fs_hz=25.0,
                    observable=False, notes=("rejected: no usable sensor",))
    return WindowResult(start_s, start_s + 600.0, (), q, step_s=300.0)


def by_name(statuses):
    return {s.name: s for s in statuses}


@pytest.mark.parametrize("reference", [None, "model", "baseline"])
def test_a_window_without_modes_cannot_be_graded(model, localiser, reference):
    diagnosis = None if reference is None else diagnosis_config(reference)
    service = MonitorService(model, diagnosis=diagnosis, localiser=localiser)
    for w in synthetic_windows(model, 300.0 * np.arange(2, 6), np.random.default_rng(0)):
        assert service.grade(w).isolation_ok
    graded = service.grade(empty_window(model))
    assert graded.isolation_ok is False and graded.cannot_grade == "no mode identified (no usable sensor)"
    st = by_name(graded.statuses)
    assert st[ISOLATION_STATUS_NAME].level == Level.STALE and "cannot grade" in st[ISOLATION_STATUS_NAME].message
    assert all(s.level == Level.STALE for n, s in st.items() if n.startswith(MODE_STATUS_PREFIX))
    assert st[sensor_status_name("A1")].level == Level.ERROR  # the data quality is still reported
    if reference is not None:
        assert st[DIAGNOSIS_STATUS_NAME].level in (Level.STALE, Level.ERROR)
    assert not service.interlock.ok and "cannot grade" in service.interlock.reason
    good = synthetic_windows(model, [3600.0], np.random.default_rng(1))[0]
    assert service.grade(good).isolation_ok  # and it grades the next window again


def test_sixty_second_windows_at_50_hz_are_refused_plainly_not_fatally(model):
    """SSI cannot identify 60 s at 50 Hz here: every window says so, none crashes the stream or the grading."""
    record = simulate(model, 200.0, 50.0, seed=2)
    stream = WindowStream(model, 50.0, PipelineConfig(window_s=60.0))
    try:
        stream.add([SensorChunk(s, record.t, record.data[:, 3 * s:3 * s + 3]) for s in range(4)])
        windows = list(stream.finish())
    finally:
        stream.close()
    service = MonitorService(model)
    graded = [service.grade(w) for w in windows]
    assert len(graded) >= 5 and all(not g.isolation_ok for g in graded if g.cannot_grade)
    assert all(g.cannot_grade or g.window.modes for g in graded)


def test_all_sensors_missing_cannot_be_graded(model):
    record = simulate(model, 700.0, 25.0, seed=3)
    stream = WindowStream(model, 25.0, PipelineConfig(window_s=300.0))
    nan = np.full_like(record.data, np.nan)
    try:
        stream.add([SensorChunk(s, record.t, nan[:, 3 * s:3 * s + 3]) for s in range(4)])
        windows = list(stream.finish())
    finally:
        stream.close()
    service = MonitorService(model)
    graded = [service.grade(w) for w in windows]
    assert len(graded) == 3 and all(g.cannot_grade and not g.isolation_ok for g in graded)
    assert stream.counts.dropped_by_reason() == {"value not finite": 4 * record.t.size}


def test_analyze_of_windows_too_short_to_identify_exits_0_and_says_so(tmp_path, capsys):
    bag = write_faulty_bag(tmp_path / "short", fs=50.0, duration_s=200.0)
    out = tmp_path / "short.json"
    code = main(["analyze", str(bag), "--window", "30", "--json", str(out)])  # 60 s identify since issue 14
    text = capsys.readouterr()
    assert code == 0 and "Traceback" not in text.err
    assert "CANNOT GRADE" in text.out and "could not be graded (isolation not OK in them)" in text.out
    import json

    s = json.loads(out.read_text())["summary"]
    assert s["ungraded_windows"] == s["windows"] - s["isolation_ok_windows"] and s["isolation_ok"] is False


def test_deviation_monitor_publishes_stale_and_not_ok_for_a_window_without_modes(model):
    """Over DDS: the node keeps running, /diagnostics says 'cannot grade' at STALE, isolation_ok goes false, and a
    good window afterwards is graded again."""
    h = model.sensor_map()
    good = synthetic_windows(model, [1200.0, 1500.0], np.random.default_rng(4))
    with bringup(["model", "monitor", "probe"], name_suffix="_faults_grading",
                 parameters={"diagnosis_reference": "model", "input_timeout_s": 0.0}) as suite:
        monitor, probe = suite.node("monitor"), suite.node("probe")
        node = rclpy.create_node("faults_grading_window_pub", context=suite.context)
        try:
            pub = node.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS)
            assert suite.wait_until(lambda: pub.get_subscription_count() > 0, 10.0)
            pub.publish(String(data=window_to_json(good[0], h)))
            assert suite.wait_until(lambda: probe.isolation_ok is True, 15.0), probe.statuses
            pub.publish(String(data=window_to_json(empty_window(model, 1800.0), h)))
            assert suite.wait_until(lambda: probe.isolation_ok is False, 15.0)

            def iso():
                return probe.statuses.get(ISOLATION_STATUS_NAME)

            assert suite.wait_until(lambda: iso() is not None and iso().level == Level.STALE, 10.0), iso()
            assert "cannot grade this window: no mode identified" in iso().message
            pub.publish(String(data=window_to_json(good[1], h)))
            assert suite.wait_until(lambda: probe.isolation_ok is True, 15.0)
            assert monitor.windows == 3
        finally:
            node.destroy_node()


def test_up_with_windows_too_short_to_identify_runs_on_and_stops_cleanly():
    """The issue's `up` at 60 s windows and 50 Hz exited 1 with a traceback; now it shows the windows as
    'cannot grade' and stops with 0 after --duration (30 s windows: 60 s ones identify since issue 14)."""
    cmd = [sys.executable, "-m", "isolation_monitor.cli", "up", "--simulate", "--speed", "10", "--rate", "50",
           "--window", "30", "--use-sim-time", "--duration", "20"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=os.environ.copy())
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out
    assert "cannot grade" in out, out[-3000:]
