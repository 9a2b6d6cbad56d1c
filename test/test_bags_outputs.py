"""Results bag, JSON document and HTML report from windows with known content (assessed by the real core)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.assess import assess
from isolation_monitor.core.monitor.summary import summarise
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, Stabilisation, WindowResult
from isolation_monitor.io.analysis import Analysis, document, format_summary, format_window
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.layout import ModeTable
from isolation_monitor.io.report import write_report
from isolation_monitor.io.results_bag import ResultsBag
from isolation_monitor.io.schema import window_from_json
from isolation_monitor.status_names import ISOLATION_STATUS_NAME, MODE_STATUS_PREFIX

MODEL = RigidBodyModel.from_facility(load_facility(default_facility_path()))


def known_records(n: int = 6, shifted_mode: int = 4, shift: float = 0.93, seed: int = 0):
    """Windows whose modes are the predicted ones with small scatter; one mode drops by `shift` in the second half."""
    rng = np.random.default_rng(seed)
    pred = MODEL.damped_modes()
    records = []
    for k in range(n):
        modes = []
        for m in pred:
            f = m.frequency_hz * (1 + 0.001 * rng.normal()) * (shift if m.index == shifted_mode and k >= n // 2 else 1)
            modes.append(IdentifiedMode(f, m.damping_ratio, np.real(m.shape), frequency_std_hz=0.002 * f,
                                        damping_std=0.002))
        f_poles = np.repeat([m.frequency_hz for m in modes], 5)
        st = Stabilisation(np.tile(np.arange(10, 60, 10), 6), f_poles, np.full(30, 0.02), np.ones(30, bool),
                           np.geomspace(1.0, 1e-6, 40))
        q = DataQuality(channels=tuple(ChannelQuality(s.name, True) for s in MODEL.facility.sensors),
                        n_samples=12000, fs_hz=200.0)
        w = WindowResult(100.0 + 30.0 * k, 160.0 + 30.0 * k, tuple(modes), q, st)
        records.append((w, assess(MODEL, w)))
    return records


def test_results_bag_is_readable_on_the_input_timeline(tmp_path):
    records = known_records()
    offset = 5_000_000_000
    bag = ResultsBag(tmp_path / "results", MODEL, offset_ns=offset)
    for w, a in records:
        bag.write_window(w, a)
    bag.close()
    with AnyReader([tmp_path / "results"]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
        assert topics == {"/isolation_monitor/predicted_modes": 1, "/isolation_monitor/identified_modes": 6,
                          "/isolation_monitor/window": 6, "/diagnostics": 6, "/isolation_monitor/isolation_ok": 6}
        ok, tables, diag_times, windows = [], [], [], []
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/isolation_monitor/isolation_ok":
                ok.append(msg.data)
            elif conn.topic == "/isolation_monitor/identified_modes":
                tables.append(ModeTable.from_layout(msg.layout.dim, msg.data))
            elif conn.topic == "/diagnostics":
                diag_times.append(t)
                names = [s.name for s in msg.status]
                assert ISOLATION_STATUS_NAME in names
                assert msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 == pytest.approx(t * 1e-9 - 5.0)
            elif conn.topic == "/isolation_monitor/window":
                windows.append(window_from_json(msg.data)[0])
    assert ok == [a.isolation_ok for _, a in records]
    assert diag_times == [round(w.end_s * 1e9) + offset for w, _ in records]
    assert np.allclose(tables[-1].column("frequency_hz"), sorted(m.frequency_hz for m in records[-1][0].modes))
    assert [w.start_s for w in windows] == [w.start_s for w, _ in records]


def test_results_bag_refuses_to_overwrite(tmp_path):
    (tmp_path / "results").mkdir()
    with pytest.raises(ValueError, match="already exists"):
        ResultsBag(tmp_path / "results", MODEL)


def test_json_document_flags_the_shifted_mode_and_follows_the_schema():
    records = known_records()
    result = Analysis(facility=MODEL.facility.name, bag="b", records=records)
    doc = json.loads(json.dumps(document(result, MODEL)))
    assert set(doc) == {"facility", "model", "bag", "windows", "summary", "effectiveness", "recordings",
                        "skipped_bags", "recordings_in_history"}
    assert doc["model"]["kind"] == "design"
    w = doc["windows"][0]
    # the keys of the first --json version are kept (window schema 2 adds some: docs/schema.md)
    assert {"start_s", "end_s", "modes", "diagnostics"} <= set(w) and w["schema_version"] == 2
    assert {"frequency_hz", "frequency_std_hz", "damping_ratio", "damping_std", "shape", "mac", "predicted_index",
            "deviation_pct"} <= set(w["modes"][0])
    assert {"name", "level", "message", "values"} <= set(w["diagnostics"][0])
    assert {d["level"] for win in doc["windows"] for d in win["diagnostics"]} <= {"OK", "WARN", "ERROR", "STALE"}
    first, last = doc["windows"][0], doc["windows"][-1]
    assert all(d["level"] == "OK" for d in first["diagnostics"])
    bad = {d["name"] for d in last["diagnostics"] if d["level"] != "OK"}
    assert any(n.startswith(MODE_STATUS_PREFIX + "4 ") for n in bad)
    assert not any(n.startswith(f"{MODE_STATUS_PREFIX}{i} ") for n in bad for i in (1, 2, 3, 5, 6))
    shifted = next(m for m in last["modes"] if m["predicted_index"] == 4)
    assert shifted["deviation_pct"] == pytest.approx(-7.0, abs=0.5)
    s = doc["summary"]
    assert s["windows"] == 6 and s["complete"] is True
    assert s["modes"][3]["worst_level"] == "ERROR" and s["modes"][0]["worst_level"] == "OK"
    text = format_summary(summarise(MODEL, records), "f", "b") + format_window(records[-1])
    assert "mode" in text and "ERROR" in text


def test_report_page_is_self_contained_with_all_figures(tmp_path):
    records = known_records()
    result = Analysis(facility=MODEL.facility.name, bag="b", records=records)
    page = write_report(tmp_path / "report", records, MODEL, bag="b", summary=summarise(MODEL, result.records))
    text = page.read_text()
    for name in ("stabilisation", "singular_values", "mac", "frequency_trend", "damping_trend", "mode_shapes"):
        png = tmp_path / "report" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert text.count("data:image/png;base64,") == 6
    assert "surge" in text and "ERROR" in text


def test_report_says_since_when_in_utc_with_its_provenance(tmp_path):
    # A recording stamped in Unix time (2026-01-01 00:00 UTC on): the page gives UTC times, the window of the
    # estimated change point, when it was made, the facility file with its SHA-256 and the thresholds.
    from datetime import datetime, timezone

    from isolation_monitor.core.monitor.assess import Thresholds
    from isolation_monitor.core.monitor.diagnosis import Diagnosis, SupportChange
    from isolation_monitor.core.results import Level
    from isolation_monitor.io.config import file_sha256

    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc).timestamp()
    records = []
    for w, _ in known_records():
        shifted = WindowResult(w.start_s + t0, w.end_s + t0, w.modes, w.quality, w.stabilisation)
        records.append((shifted, assess(MODEL, shifted)))
    change = SupportChange("S07", "z", -24.8, (-27.0, -22.7), 0.97)
    z = {"z": (0.0,) * 6, "alarm": (False,) * 6}
    diagnoses = [Diagnosis("none", Level.OK, "no change", w.end_s, **z) if k < 3 else
                 Diagnosis("support", Level.ERROR, "support S07 z", w.end_s, supports=(change,),
                           since_s=records[3][0].end_s, n_windows=k - 2, **z) for k, (w, _) in enumerate(records)]
    facility_file = default_facility_path()
    page = write_report(tmp_path / "r", records, MODEL, bag="b", summary=summarise(MODEL, records),
                        diagnoses=diagnoses, thresholds=Thresholds(), facility_file=str(facility_file),
                        facility_sha256=file_sha256(facility_file), settings=[("window (s)", "60")],
                        generated=datetime(2026, 1, 2, 8, 30, tzinfo=timezone.utc))
    text = page.read_text()
    # Window 4 spans 190-250 s after t0: the change point's window, and the diagnosis has stood 3 windows.
    assert "window 2026-01-01 00:03:10 UTC – 2026-01-01 00:04:10 UTC" in text
    assert "stood for 3 window(s)" in text
    assert "Report generated 2026-01-02 08:30:00 UTC" in text
    assert file_sha256(facility_file) in text and len(file_sha256(facility_file)) == 64
    assert "frequency_warn_pct" in text and "window (s)" in text
    assert " s</td>" not in text  # no times relative to the recording's start once stamps are Unix time
