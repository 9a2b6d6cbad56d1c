"""Fault campaign, history: a set of windows keyed by facility content, pipeline settings and data time, so
re-analysing never counts data twice and a changed facility or setting starts a new baseline (docs/reliability.md).
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3

import numpy as np
import pytest
import yaml
from fault_bags import FACILITY, T0, write_faulty_bag

from isolation_monitor.cli import main
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config, facility_digest
from isolation_monitor.core.oma.pipeline import PipelineConfig, pipeline_id
from isolation_monitor.io.analysis import Analysis
from isolation_monitor.io.config import default_facility_path
from isolation_monitor.io.history import LEGACY, History, HistoryFile
from isolation_monitor.io.schema import window_to_dict
from isolation_monitor.offline import Options, analyze
from isolation_monitor.testing import synthetic_windows

FS = 25.0
CONFIG = PipelineConfig(window_s=300.0)
SERIES = (facility_digest(FACILITY), pipeline_id(FS, CONFIG))


def degraded_model() -> RigidBodyModel:
    supports = [dataclasses.replace(s, stiffness=s.stiffness * np.array([1.0, 1.0, 0.5])) if s.name == "S07" else s
                for s in FACILITY.supports]
    return RigidBodyModel.from_facility(FACILITY.with_supports(supports))


@pytest.fixture(scope="module")
def degraded_bag(tmp_path_factory):
    return write_faulty_bag(tmp_path_factory.mktemp("degraded") / "s07", fs=FS, model=degraded_model())


@pytest.fixture(scope="module")
def degraded_long_bag(tmp_path_factory):
    """1800 s: five windows of the pipeline's 600 s, in which the model reference names S07 kz x 0.5 (300 s windows
    widen the shapes' σ by √2, and five of them do not)."""
    return write_faulty_bag(tmp_path_factory.mktemp("degraded_long") / "s07", fs=FS, duration_s=1800.0,
                            model=degraded_model())


def run(bag, history_path, model, config=CONFIG, reference="auto") -> Analysis:
    with History(history_path, FACILITY.name) as h:
        return analyze(bag, model, config, Options(reference=reference), history=h)


def test_rerunning_analyze_again_and_again_gives_the_first_runs_diagnosis(tmp_path, model, degraded_long_bag):
    """The issue's loop: one recording analysed into one history again and again (ten times: the issue's failures
    came at runs 3 and 7). Before, run 3 named a support and run 7 claimed '-16.6 % (95 %: -16.6 ... -16.6 %)' from
    75 stored windows, 3 distinct."""
    path = tmp_path / "h.sqlite"
    config = PipelineConfig(window_s=600.0)
    series = (SERIES[0], pipeline_id(FS, config))
    first = run(degraded_long_bag, path, model, config)
    d0 = first.diagnoses[-1]
    assert d0.kind == "support" and first.history_added == 5
    lo, hi = d0.supports[0].interval_pct
    assert hi - lo > 1.0
    for _ in range(9):
        again = run(degraded_long_bag, path, model, config)
        assert (again.history_added, again.history_known, again.restored_windows) == (0, 5, 0)
        assert [d.to_dict() for d in again.diagnoses] == [d.to_dict() for d in first.diagnoses]
    with History(path, FACILITY.name) as h:
        assert len(h) == 5 and len(h.diagnoses()) == 5 and h.count(series) == 5


def test_the_same_recording_twice_adds_nothing_and_says_so(tmp_path, capsys, degraded_bag):
    history = tmp_path / "h.sqlite"
    args = ["analyze", str(degraded_bag), "--window", "300", "--history", str(history), "--quiet"]
    assert main(args) == 0
    assert "5 windows added" in capsys.readouterr().out
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "0 windows added, 5 not added (already in the history" in out


def continuation(tmp_path, name: str, offset_s: float, seed: int):
    """A recording of the same block `offset_s` later (its own data: another seed)."""
    return write_faulty_bag(tmp_path / name, fs=FS, seed=seed, stamps=lambda k, t: t + offset_s)


def later_part(tmp_path, name: str, start_s: float, duration_s: float, seed: int = 3):
    """The same data as `write_faulty_bag(seed=seed)` from `start_s` on (a second recorder started later)."""
    return write_faulty_bag(tmp_path / name, fs=FS, seed=seed, duration_s=start_s + duration_s, skip_s=start_s)


def test_an_overlapping_recording_adds_only_its_new_windows(tmp_path, model):
    """A (50-950 s) then B (650-1550 s): B's first window is A's last data: not added; its later windows are, and
    B's diagnosis resumes from A's windows before it."""
    a, b = continuation(tmp_path, "a", 0.0, 3), later_part(tmp_path, "b", 600.0, 900.0)
    path = tmp_path / "h.sqlite"
    ra = run(a, path, model)
    rb = run(b, path, model)
    assert (ra.history_added, rb.history_added, rb.history_known) == (5, 4, 1)
    assert rb.restored_windows == 4  # A's windows starting before B's first
    with History(path, FACILITY.name) as h:
        starts = [w.start_s - T0 for w in h.windows()]
        assert starts == [0, 150, 300, 450, 600, 750, 900, 1050, 1200]
        assert h.coverage(SERIES, T0, T0 + 1500.0) == pytest.approx(1.0)
        assert h.coverage(SERIES, T0 + 1500.0, T0 + 3000.0) == 0.0
        assert h.coverage((SERIES[0], "other settings"), T0, T0 + 900.0) == 0.0


def test_older_data_is_merged_in_time_order(tmp_path, model):
    a, b = continuation(tmp_path, "a", 0.0, 3), continuation(tmp_path, "b", 900.0, 4)
    path = tmp_path / "h.sqlite"
    rb = run(b, path, model)  # the later recording first
    ra = run(a, path, model)
    assert (rb.history_added, ra.history_added, ra.restored_windows) == (5, 5, 0)  # nothing lies before A
    with History(path, FACILITY.name) as h:
        starts = [w.start_s for w in h.windows()]
        assert starts == sorted(starts) and len(starts) == 10
    rc = run(b, path, model)  # B again: resumes from A's windows, as if analysed in order
    assert (rc.history_added, rc.restored_windows) == (0, 5)


def test_a_changed_facility_or_setting_starts_a_new_baseline(tmp_path, capsys, degraded_bag):
    history = tmp_path / "h.sqlite"
    base = ["analyze", str(degraded_bag), "--history", str(history), "--quiet", "--json", str(tmp_path / "o.json")]
    assert main([*base, "--window", "300"]) == 0
    capsys.readouterr()
    assert main([*base, "--window", "240"]) == 0  # another setting
    text = capsys.readouterr()
    assert "a new baseline starts: the history's 5 windows were made with other" in text.err
    doc = json.loads((tmp_path / "o.json").read_text())["summary"]
    assert doc["history_windows_restored"] == 0 and doc["history_windows_added"] > 0
    mapping = yaml.safe_load(default_facility_path().read_text())
    mapping["supports"][0]["stiffness"] = [float(v) * 1.1 for v in mapping["supports"][0]["stiffness"]]  # recalibrated
    edited = tmp_path / "facility.yaml"
    edited.write_text(yaml.safe_dump(mapping))
    assert main([*base, "--window", "300", "--facility", str(edited)]) == 0  # same name, other values
    text = capsys.readouterr()
    assert "a new baseline starts" in text.err
    with History(history, FACILITY.name) as h:
        assert len(h.series()) == 3 and sum(n for _, n in h.series()) == len(h)


def test_a_restarted_monitor_does_not_store_the_latched_window_again(tmp_path, model, localiser):
    """The deviation_monitor restarts and receives the identifier's latched last window once more."""
    path = tmp_path / "h.sqlite"
    windows = [dataclasses.replace(w, step_s=300.0)
               for w in synthetic_windows(model, 300.0 * np.arange(2, 12), np.random.default_rng(5))]
    first = MonitorService(model, diagnosis=diagnosis_config("model"), history=HistoryFile(path, FACILITY.name),
                           localiser=localiser)
    first.restore()
    graded = [first.grade(w) for w in windows]
    again = MonitorService(model, diagnosis=diagnosis_config("model"), history=HistoryFile(path, FACILITY.name),
                           localiser=localiser)
    assert again.restore() == 10
    replay = again.grade(windows[-1])
    assert replay.not_stored and "already in the history" in replay.not_stored
    assert replay.diagnosis.to_dict() == graded[-1].diagnosis.to_dict()  # resumed from the 9 before it
    assert len(HistoryFile(path, FACILITY.name)) == 10


def test_a_schema_2_file_with_repeated_windows_is_converted_to_each_span_once(tmp_path, model, localiser):
    """A file the issue's loop wrote: the same 3 windows stored 25 times each."""
    path = tmp_path / "v2.sqlite"
    windows = synthetic_windows(model, 300.0 * np.arange(2, 5), np.random.default_rng(6))
    db = sqlite3.connect(path)
    db.executescript("""
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        CREATE TABLE windows (id INTEGER PRIMARY KEY, start_s REAL NOT NULL, end_s REAL NOT NULL, doc TEXT NOT NULL);
        CREATE TABLE diagnoses (id INTEGER PRIMARY KEY, time_s REAL NOT NULL, kind TEXT NOT NULL,
            level TEXT NOT NULL, message TEXT NOT NULL, json TEXT NOT NULL);""")
    with db:
        db.executemany("INSERT INTO meta VALUES (?, ?)", [("schema", "2"), ("facility", FACILITY.name)])
        db.executemany("INSERT INTO windows (start_s, end_s, doc) VALUES (?, ?, ?)",
                       [(w.start_s, w.end_s, json.dumps(window_to_dict(w))) for _ in range(25) for w in windows])
    db.close()
    with History(path, FACILITY.name) as h:
        assert len(h) == 3 and h.count(LEGACY) == 3
        assert [w.start_s for w in h.windows()] == [w.start_s for w in windows]


def test_a_window_sent_again_is_diagnosed_once(model, localiser):
    """Live, without a history: the identifier re-sends its last window (a restart, a latched topic) three times;
    the diagnosis counts it once, so its interval cannot shrink."""
    bad = degraded_model()
    windows = [dataclasses.replace(w, step_s=300.0)
               for w in synthetic_windows(bad, 300.0 * np.arange(2, 6), np.random.default_rng(7))]
    service = MonitorService(model, diagnosis=diagnosis_config("model"), localiser=localiser)
    graded = [service.grade(w) for w in windows]
    again = [service.grade(windows[-1]) for _ in range(3)]
    assert all(g.diagnosis.to_dict() == graded[-1].diagnosis.to_dict() for g in again)
    assert all("not diagnosed again" in " ".join(g.notes) for g in again)
    assert service.grade(dataclasses.replace(windows[-1], start_s=windows[-1].start_s + 300.0,
                                             end_s=windows[-1].end_s + 300.0)).notes == ()
