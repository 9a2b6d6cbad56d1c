"""Fault campaign, time: header stamps that jump, repeat or go back, and batches of any size (docs/reliability.md).

One rule (core/oma/stream.py) on one time base (header stamps), for both drivers: what continues the data is
placed, a jump counts only when two sensors agree, a lone wild stamp costs its own sample, repeated stamps are
dropped; everything dropped is counted per sensor and reason and carried by the windows of its time.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from fault_bags import T0, at, write_faulty_bag
from test_oma_stream import run

from isolation_monitor.cli import main
from isolation_monitor.core.oma.align import SensorChunk, StreamAligner
from isolation_monitor.core.oma.pipeline import PipelineConfig
from isolation_monitor.core.oma.stream import CLOCK_BACK, DUPLICATE, STAMP_JUMP, WindowStream
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.status_names import ISOLATION_STATUS_NAME, sensor_status_name

FS = 25.0
WINDOW = ["--window", "300", "--overlap", "0.5"]  # 900 s recordings: windows at 50, 200, 350, 500, 650 s
YEARS_10 = 10 * 365.25 * 86400.0


def test_a_batch_is_aligned_whole_whatever_its_size():
    """The issue's example: four sensors' 173-sample batches (3.5 s at 50 Hz, longer than the 1 s delay budget)."""
    a = StreamAligner(4, 50.0)
    t = np.arange(173) / 50
    for i in range(4):
        a.add(i, t, np.ones((173, 3)))
    x = a.flush()[1]
    assert (int(np.isnan(x).any(axis=1).sum()), a.late) == (0, 0)  # was (9, 36)


def test_late_means_data_time_beyond_the_delay_not_a_buffer_size():
    a = StreamAligner(2, 100.0, max_delay_s=1.0)
    t = np.arange(1000) / 100  # 10 s of sensor 0 at once
    a.add(0, t, np.ones((1000, 3)))
    assert a.pop()[0].size == 900  # what is 1 s older than the newest stamp goes (NaN for sensor 1) ...
    a.add(1, t[900:], np.ones((100, 3)))  # ... sensor 1's last second is still in time
    a.add(1, t[:10], np.ones((10, 3)))  # its first 0.1 s is 9.9 s late
    _, rows = a.flush()
    assert not np.isnan(rows).any() and a.late == 10 and int(a.missing[1]) == 900


def sensor_batches(record, seconds: float, lag_s: float = 0.0):
    """The record as per-sensor batches of `seconds`, sensor 3's lagging `lag_s` behind the others."""
    n = round(seconds * FS)
    lag = round(lag_s * FS)
    size = record.t.size
    for a in range(0, size + lag, n):
        chunk = []
        for s in range(4):
            lo, hi = (a - lag, a + n - lag) if s == 3 else (a, a + n)
            lo, hi = max(lo, 0), min(hi, size)
            if hi > lo:
                chunk.append(SensorChunk(s, record.t[lo:hi], record.data[lo:hi, 3 * s:3 * s + 3]))
        yield chunk


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, 700.0, FS, seed=11)


CONFIG = PipelineConfig(window_s=300.0)


def run_stream(model, chunks, **kw):
    stream = WindowStream(model, FS, CONFIG, **kw)
    return run(stream, chunks), stream.counts


def test_a_stalled_pump_and_a_lagging_sensor_lose_nothing(model, record):
    """1.5 s batches (a stalled node) with one sensor's messages 0.5 s behind the others: every sample placed."""
    windows, counts = run_stream(model, sensor_batches(record, 1.5, lag_s=0.5))
    assert counts.total_dropped == 0 and all(n == 0 for _, n in counts.missing_samples)
    assert [w.start_s for w in windows] == pytest.approx([record.t[0], record.t[0] + 150, record.t[0] + 300])
    assert all(w.quality.gaps == 0 and not w.quality.dropped for w in windows)


def shifted(record, sensor: int, mask: np.ndarray, by_s: float) -> list[list[SensorChunk]]:
    t = record.t.copy()
    stamps = [t.copy() for _ in range(4)]
    stamps[sensor][mask] += by_s
    return [[SensorChunk(s, stamps[s][a:a + 5], record.data[a:a + 5, 3 * s:3 * s + 3]) for s in range(4)]
            for a in range(0, t.size, 5)]  # 0.2 s pumps, as live


@pytest.mark.parametrize("by_s", [3600.0, YEARS_10, -3600.0, 30.0, np.nan])
def test_one_wild_stamp_costs_one_sample(model, record, by_s):
    clean, _ = run_stream(model, shifted(record, 1, np.zeros(record.t.size, bool), 0.0))
    mask = np.zeros(record.t.size, bool)
    mask[4000] = True  # 160 s in
    windows, counts = run_stream(model, shifted(record, 1, mask, by_s))
    assert [w.start_s for w in windows] == [w.start_s for w in clean]
    assert all(len(w.modes) == len(c.modes) for w, c in zip(windows, clean, strict=True))
    if np.isnan(by_s):
        assert counts.samples_dropped == (("A2", "stamp not finite", 1),)
    else:  # a stamp its own sensor had passed is a (one-sample) step back of its clock
        assert counts.samples_dropped == (("A2", STAMP_JUMP if by_s > 0 else CLOCK_BACK, 1),)
    assert counts.gaps == counts.jumps == 0 and counts.clock_steps == (by_s < 0)
    first = windows[0].quality.dropped  # the window of that time says so
    assert first and first[0][0] == "A2" and not windows[-1].quality.dropped


def test_stamps_repeating_for_every_sensor_are_dropped_and_the_step_counted(model, record):
    """Every clock steps back 120 s at 400 s (live: NTP or a person setting the clock): the repeated stamps are
    dropped until they pass the newest ones, once counted as a step, and the windows after it are identified."""
    t = record.t.copy()
    step = t >= record.t[0] + 400.0
    stamps = np.where(step, t - 120.0, t)
    chunks = [[SensorChunk(s, stamps[a:a + 5], record.data[a:a + 5, 3 * s:3 * s + 3]) for s in range(4)]
              for a in range(0, t.size, 5)]
    windows, counts = run_stream(model, chunks)
    assert counts.clock_steps == 1 and counts.gaps == 0
    assert sorted(counts.samples_dropped) == [(s, CLOCK_BACK, round(120 * FS)) for s in ("A1", "A2", "A3", "A4")]
    assert any("stepped back 120" in n for w in windows for n in w.quality.notes)
    assert len(windows) >= 2 and all(len(w.modes) >= 4 for w in windows)


def test_a_step_back_longer_than_a_window_restarts_on_the_new_time(model, record):
    t = record.t.copy()
    stamps = np.where(t >= record.t[0] + 350.0, t - 86400.0, t)  # the clock went back a day
    chunks = [[SensorChunk(s, stamps[a:a + 50], record.data[a:a + 50, 3 * s:3 * s + 3]) for s in range(4)]
              for a in range(0, t.size, 50)]
    windows, counts = run_stream(model, chunks)
    assert counts.clock_steps == 1 and counts.total_dropped == 0
    assert windows[0].start_s == record.t[0] and windows[-1].start_s == pytest.approx(record.t[0] + 350 - 86400)
    assert any("restarted on the new time" in n for n in windows[-1].quality.notes)


def test_a_confirmed_forward_jump_is_a_gap_not_a_drop(model, record):
    """All sensors jump 100 s (an outage): the stamps agree, so it is a gap of missing rows, nothing dropped."""
    t = record.t.copy()
    stamps = np.where(t >= record.t[0] + 200.0, t + 100.0, t)
    chunks = [[SensorChunk(s, stamps[a:a + 5], record.data[a:a + 5, 3 * s:3 * s + 3]) for s in range(4)]
              for a in range(0, t.size, 5)]
    windows, counts = run_stream(model, chunks)
    assert counts.jumps == 1 and counts.total_dropped == 0 and counts.gaps == 0
    assert any("jumped 100 s forward" in n for w in windows for n in w.quality.notes)


# -- real bags through analyze ---------------------------------------------------------------------------------------
def analyze_doc(bag, tmp_path, capsys, *extra):
    out = tmp_path / f"{bag.name}.json"
    code = main(["analyze", str(bag), *WINDOW, "--json", str(out), "--quiet", *extra])
    text = capsys.readouterr()
    assert code == 0, text.err
    assert "Traceback" not in text.err
    return json.loads(out.read_text()), text.out + text.err


@pytest.fixture(scope="module")
def clean_doc(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clean")
    bag = write_faulty_bag(folder / "clean", fs=FS)
    out = folder / "clean.json"
    assert main(["analyze", str(bag), *WINDOW, "--json", str(out), "--quiet"]) == 0
    return json.loads(out.read_text())


def one_stamp(sensor: int, when_s: float, by_s: float):
    def fault(k, t):
        if k == sensor:
            t[at(t, when_s)] += by_s
        return t
    return fault


@pytest.mark.parametrize(("name", "by_s"), [("plus_1h", 3600.0), ("plus_10_years", YEARS_10)])
def test_bag_with_one_wild_stamp_is_analysed_as_if_clean(tmp_path, capsys, clean_doc, name, by_s):
    bag = write_faulty_bag(tmp_path / name, fs=FS, stamps=one_stamp(1, 450.0, by_s))
    doc, out = analyze_doc(bag, tmp_path, capsys)
    s, c = doc["summary"], clean_doc["summary"]
    assert (s["windows"], s["isolation_ok_windows"]) == (c["windows"], c["isolation_ok_windows"])
    assert [len(w["modes"]) for w in doc["windows"]] == [len(w["modes"]) for w in clean_doc["windows"]]
    assert s["samples_dropped"] == [{"sensor": "A2", "reason": STAMP_JUMP, "samples": 1}]
    assert s["data_complete"] is False and "stamp jump (A2 1)" in out
    hit = [w for w in doc["windows"] if w["quality"]["dropped"]]
    assert [round(w["start_s"] - T0) for w in hit] == [150, 300]  # the windows holding 450 s


def test_ten_years_ahead_costs_no_memory_in_a_real_process(tmp_path):
    bag = write_faulty_bag(tmp_path / "ten_years", fs=FS, duration_s=700.0, stamps=one_stamp(0, 100.0, YEARS_10))
    proc = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "analyze", str(bag), *WINDOW, "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr and "MemoryError" not in proc.stderr
    assert "stamp jump (A1 1)" in proc.stdout


def test_bag_with_one_sensor_hours_off_keeps_the_others_data(tmp_path, capsys):
    """A3's clock jumps 3 h ahead at 300 s: its own samples are set apart, the three others identify every window
    (none without data); A3 is not used there and its status says so."""
    def fault(k, t):
        return np.where(t >= T0 + 300.0, t + 10800.0, t) if k == 2 else t

    bag = write_faulty_bag(tmp_path / "a3_plus_3h", fs=FS, stamps=fault)
    doc, out = analyze_doc(bag, tmp_path, capsys)
    assert doc["summary"]["windows"] == 5 and all(len(w["modes"]) >= 5 for w in doc["windows"])
    assert doc["summary"]["samples_dropped"] == [{"sensor": "A3", "reason": STAMP_JUMP, "samples": 600 * 25}]
    late = [w for w in doc["windows"] if w["start_s"] >= T0 + 300.0]
    for w in late:
        a3 = next(st for st in w["diagnostics"] if st["name"] == sensor_status_name("A3"))
        assert a3["level"] == "ERROR" and "not used" in a3["message"]
        assert w["quality"]["dropped"][0]["sensor"] == "A3"
    assert "stamp jump (A3 15000)" in out


def test_bag_with_two_sensors_hours_off_cannot_be_graded_there(tmp_path, capsys):
    """A3 and A4 jump 3 h ahead together: two sensors agree, so the data jumps with them? No: the other two are
    placed first and keep the time base; A3 and A4 are held, then dropped. Two sensors cannot observe six motions:
    those windows cannot be graded and the interlock is not OK in them."""
    def fault(k, t):
        return np.where(t >= T0 + 300.0, t + 10800.0, t) if k in (2, 3) else t

    bag = write_faulty_bag(tmp_path / "a3_a4_plus_3h", fs=FS, stamps=fault)
    doc, _ = analyze_doc(bag, tmp_path, capsys)
    late = [w for w in doc["windows"] if w["start_s"] >= T0 + 300.0]
    assert late and all(w["isolation_ok"] is False for w in late)
    iso = [next(st for st in w["diagnostics"] if st["name"] == ISOLATION_STATUS_NAME) for w in late]
    assert all(st["level"] == "STALE" and "cannot grade" in st["message"] for st in iso)
    assert doc["summary"]["ungraded_windows"] >= len(late)


def test_bag_whose_clocks_all_step_back_is_flagged_and_counted(tmp_path, capsys):
    """Every stamp from 500 s on is 300 s earlier: the 300 s of repeated stamps are dropped, counted, noted in
    the windows and the summary, which no longer says the data are complete."""
    bag = write_faulty_bag(tmp_path / "back_300", fs=FS, stamps=lambda k, t: np.where(t >= T0 + 500.0, t - 300.0, t))
    doc, out = analyze_doc(bag, tmp_path, capsys)
    s = doc["summary"]
    assert s["clock_steps"] == 1 and s["data_complete"] is False
    by = s["samples_dropped_by_reason"]
    assert by[CLOCK_BACK] + by.get(DUPLICATE, 0) == 4 * 300 * 25  # every repeated sample, none silently
    assert any("stepped back" in n for w in doc["windows"] for n in w["quality"]["notes"])
    assert "the clocks stepped back 1 time(s)" in out


def test_bag_with_one_sensor_on_another_clock_from_the_start_is_analysed(tmp_path, capsys):
    """A1 stamps Unix time (+1.7e9 s), the others time since boot: once refused whole ('not synchronised'), now a
    warning; A1's samples are set apart, the others identify every window on their own timeline."""
    bag = write_faulty_bag(tmp_path / "a1_unix", fs=FS, stamps=lambda k, t: t + 1.7e9 if k == 0 else t)
    doc, out = analyze_doc(bag, tmp_path, capsys)
    assert doc["summary"]["windows"] == 5 and all(len(w["modes"]) >= 5 for w in doc["windows"])
    assert doc["windows"][0]["start_s"] == T0
    assert doc["summary"]["samples_dropped"] == [{"sensor": "A1", "reason": STAMP_JUMP, "samples": 900 * 25}]
    assert "warning" in out and "A1 start +1.7e+09 s from those of the other sensors" in out
