"""SQLite history: round trip, restart equivalence, and refusal of foreign or broken files."""

import numpy as np
import pytest

from isolation_monitor.core.monitor.diagnoser import Diagnoser, DiagnosisConfig
from isolation_monitor.core.monitor.service import restore
from isolation_monitor.core.monitor.trend import BaselineConfig
from isolation_monitor.core.results import ChannelQuality, DataQuality
from isolation_monitor.io.history import LEGACY, History, HistoryError
from isolation_monitor.testing import scaled_support, synthetic_windows

CONFIG = DiagnosisConfig(baseline=BaselineConfig(min_windows=30, lag_windows=10))


def test_windows_round_trip_exactly(tmp_path, model):
    q = DataQuality(channels=(ChannelQuality("A1", True, residual_ratio=0.01), ChannelQuality("A2", False, "dead")),
                    n_samples=120000, fs_hz=200.0, observable=True, notes=("gap filled",))
    ws = synthetic_windows(model, 300.0 * np.arange(1, 6), np.random.default_rng(0), quality=q)
    with History(tmp_path / "h.sqlite", model.facility.name) as h:
        for w in ws:
            h.add(w)
    with History(tmp_path / "h.sqlite", model.facility.name) as h:
        back = h.windows()
        assert len(h) == 5
        assert [w.end_s for w in h.windows(last=2)] == [ws[3].end_s, ws[4].end_s]
    for a, b in zip(ws, back, strict=True):
        assert (a.start_s, a.end_s) == (b.start_s, b.end_s)
        assert repr(a.quality) == repr(b.quality)  # NaN fields compare unequal, their repr does not
        for ma, mb in zip(a.modes, b.modes, strict=True):
            assert ma.frequency_hz == mb.frequency_hz and ma.frequency_std_hz == mb.frequency_std_hz
            np.testing.assert_array_equal(ma.shape, mb.shape)


def test_restart_resumes_the_same_trend(tmp_path, model, localiser):
    rng = np.random.default_rng(1)
    healthy = synthetic_windows(model, 300.0 * np.arange(1, 41), rng)
    faulty = synthetic_windows(scaled_support(model, "S04", "z", 0.7), 300.0 * np.arange(41, 56), rng)
    path = tmp_path / "h.sqlite"
    straight = Diagnoser(model, CONFIG, localiser)
    first = Diagnoser(model, CONFIG, localiser)
    with History(path, model.facility.name) as h:
        for w in healthy + faulty[:5]:
            h.add(w, first.update(w))
            straight.update(w)
    resumed = Diagnoser(model, CONFIG, localiser)
    with History(path, model.facility.name) as h:
        assert restore(resumed, h) == 45
        stored = h.diagnoses()
    assert len(stored) == 45 and stored[0]["kind"] == "none"
    # The learnt shape whitening (the likelihood-ratio detector's calibration) is rebuilt exactly too.
    learnt, back = straight.baseline.statistics().shape_metric, resumed.baseline.statistics().shape_metric
    assert all(m is not None for m in learnt) and resumed.glr_limit == straight.glr_limit
    for m, n in zip(learnt, back, strict=True):
        np.testing.assert_array_equal(m, n)
    for w in faulty[5:]:
        a, b = straight.update(w), resumed.update(w)
        assert a.to_dict() == b.to_dict() and straight.glr == resumed.glr
    assert a.kind == "support" and a.supports[0].name == "S04"


def test_another_facilitys_history_is_refused(tmp_path):
    History(tmp_path / "h.sqlite", "alpha").close()
    with pytest.raises(HistoryError, match="alpha"):
        History(tmp_path / "h.sqlite", "beta")


def test_a_file_that_is_not_a_database_is_refused(tmp_path):
    p = tmp_path / "h.sqlite"
    p.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(HistoryError, match="cannot use"):
        History(p, "alpha")


def test_a_history_of_schema_1_is_converted_and_a_newer_one_refused(tmp_path, model):
    import json
    import sqlite3

    path = tmp_path / "v1.sqlite"
    db = sqlite3.connect(path)  # the layout and compact rows version 1 wrote
    db.executescript("""
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        CREATE TABLE windows (id INTEGER PRIMARY KEY, start_s REAL NOT NULL, end_s REAL NOT NULL,
            modes TEXT NOT NULL, quality TEXT NOT NULL, tags TEXT NOT NULL);
        CREATE INDEX windows_end ON windows (end_s);
        CREATE TABLE diagnoses (id INTEGER PRIMARY KEY, time_s REAL NOT NULL, kind TEXT NOT NULL,
            level TEXT NOT NULL, message TEXT NOT NULL, json TEXT NOT NULL);""")
    modes = [{"f": 1.25, "fs": 0.002, "z": 0.04, "zs": None, "mpc": 0.99, "shape": [1, 0, 0, 0, 0, 0]}]
    quality = {"channels": [{"sensor": "A1", "used": True, "reason": "", "residual": 0.01, "gaps": 0.0}],
               "n": 15000, "fs": 25.0, "afs": 12.5, "gaps": 0, "rms": None, "observable": True, "cond": 3.0,
               "notes": []}
    with db:
        db.executemany("INSERT INTO meta VALUES (?, ?)", [("schema", "1"), ("facility", model.facility.name)])
        db.execute("INSERT INTO windows (start_s, end_s, modes, quality, tags) VALUES (0, 600, ?, ?, ?)",
                   (json.dumps(modes), json.dumps(quality), json.dumps(["shaker_running"])))
        db.execute("INSERT INTO diagnoses (time_s, kind, level, message, json) VALUES (600, 'none', 'OK', 'x', ?)",
                   (json.dumps({"kind": "none"}),))
    db.close()
    with History(path, model.facility.name) as h:
        (w,) = h.windows()
        assert (w.start_s, w.end_s, w.tags) == (0.0, 600.0, ("shaker_running",)) and len(h) == 1
        assert w.modes[0].frequency_std_hz == 0.002 and np.isnan(w.modes[0].damping_std)
        assert w.quality.channels[0].residual_ratio == 0.01 and h.diagnoses() == [{"kind": "none"}]
        assert h.add(w, series=LEGACY) is not None  # the same span again: not added
        assert h.add(w) is None  # in another series (known settings): a window of its own
    with History(path, model.facility.name) as h:  # converted once: now a schema-3 file
        assert len(h) == 2 and h.documents()[0]["schema_version"] == 2 and h.count(LEGACY) == 1
    with sqlite3.connect(path) as db:
        db.execute("UPDATE meta SET value = '4' WHERE key = 'schema'")
    db.close()
    with pytest.raises(HistoryError, match="history schema 4, this version reads 3"):
        History(path, model.facility.name)
