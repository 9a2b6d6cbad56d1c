"""Fault campaign, sample values: NaN, infinities and absurd magnitudes never reach the linear algebra; they are
stored as missing, counted per sensor and reason, and the other sensors keep identifying (docs/reliability.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fault_bags import T0, at, write_faulty_bag

from isolation_monitor.cli import main
from isolation_monitor.core.oma.align import MAX_ABS_ACCELERATION, SensorChunk
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.oma.stream import VALUE_NOT_FINITE, VALUE_OUT_OF_RANGE, WindowStream
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.status_names import sensor_status_name

FS = 25.0
CONFIG = PipelineConfig(window_s=300.0)


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, 700.0, FS, seed=12)


def spoiled(record):
    """Inf on A1 and NaN on A2 at the same instant (160 s), one 1e200 sample on A4 (220 s)."""
    data = record.data.copy()
    data[4000, 0:3] = np.inf
    data[4000, 3:6] = np.nan
    data[5500, 9] = 1e200
    return data


def test_the_pipeline_itself_sets_absurd_values_missing(model, record):
    data = spoiled(record)
    n = round(300 * FS)
    w = ModalPipeline(model, FS, CONFIG).identify(record.t[3000:3000 + n], data[3000:3000 + n])
    assert len(w.modes) >= 5  # no LinAlgError, the window identified
    assert any("A1: 1 sample(s) infinite" in note for note in w.quality.notes)
    assert any("A4: 1 sample(s)" in note for note in w.quality.notes)


@pytest.mark.parametrize("kind", ["thread", "process"])
def test_the_stream_counts_them_and_its_worker_lives_on(model, record, kind):
    data = spoiled(record)
    stream = WindowStream(model, FS, CONFIG, kind=kind)
    windows, errors = [], []
    try:
        for a in range(0, record.t.size, 50):  # 2 s pumps, as the node would
            stream.add([SensorChunk(s, record.t[a:a + 50], data[a:a + 50, 3 * s:3 * s + 3]) for s in range(4)])
            got, errs = stream.poll()
            windows += got
            errors += errs
        windows += list(stream.finish())
    finally:
        stream.close()
    assert errors == [] and len(windows) == 3 and all(len(w.modes) >= 5 for w in windows)
    assert stream.counts.samples_dropped == (("A1", VALUE_NOT_FINITE, 1), ("A2", VALUE_NOT_FINITE, 1),
                                             ("A4", VALUE_OUT_OF_RANGE, 1))
    first = dict(((s, r), n) for s, r, n in windows[0].quality.dropped)
    assert first == {("A1", VALUE_NOT_FINITE): 1, ("A2", VALUE_NOT_FINITE): 1, ("A4", VALUE_OUT_OF_RANGE): 1}


def test_a_sensor_gone_infinite_is_a_channel_fault_and_the_others_identify(model, record):
    """A1 reads +inf for 200 s: every sample counted, A1 not used in the windows it spoils (the reason in its
    status), the three others identify every window."""
    from isolation_monitor.core.monitor.service import MonitorService

    data = record.data.copy()
    bad = (record.t >= record.t[0] + 100) & (record.t < record.t[0] + 300)
    data[bad, 0:3] = np.inf
    stream = WindowStream(model, FS, CONFIG)
    try:
        stream.add([SensorChunk(s, record.t, data[:, 3 * s:3 * s + 3]) for s in range(4)])
        windows = list(stream.finish())
    finally:
        stream.close()
    assert stream.counts.samples_dropped == (("A1", VALUE_NOT_FINITE, int(bad.sum())),)
    assert all(len(w.modes) >= 5 for w in windows)
    service = MonitorService(model)
    a1 = [next(s for s in service.grade(w).statuses if s.name == sensor_status_name("A1")) for w in windows]
    assert a1[0].level.name == "ERROR" and "not used" in a1[0].message and "value not finite" in a1[0].message
    assert a1[0].values["samples dropped"] == str(int(bad.sum()))


def test_bag_with_inf_nan_and_1e200_is_analysed_with_every_value_accounted_for(tmp_path, capsys):
    def fault(k, t, xyz):
        if k == 0:
            xyz[at(t, 160.0)] = np.inf
        elif k == 1:
            xyz[at(t, 160.0)] = np.nan
        elif k == 3:
            xyz[at(t, 220.0), 2] = 1e200
        return xyz

    bag = write_faulty_bag(tmp_path / "values", fs=FS, duration_s=700.0, values=fault)
    out = tmp_path / "values.json"
    code = main(["analyze", str(bag), "--window", "300", "--json", str(out), "--quiet"])
    text = capsys.readouterr()
    assert code == 0 and "Traceback" not in text.err and "LinAlgError" not in text.err
    doc = json.loads(out.read_text())
    assert [len(w["modes"]) >= 5 for w in doc["windows"]] == [True, True, True]
    assert doc["summary"]["samples_dropped"] == [
        {"sensor": "A1", "reason": VALUE_NOT_FINITE, "samples": 1},
        {"sensor": "A2", "reason": VALUE_NOT_FINITE, "samples": 1},
        {"sensor": "A4", "reason": VALUE_OUT_OF_RANGE, "samples": 1}]
    first = doc["windows"][0]
    a4 = next(s for s in first["diagnostics"] if s["name"] == sensor_status_name("A4"))
    assert "value out of range" in a4["message"] and a4["values"]["samples dropped"] == "1"
    assert first["start_s"] == T0 and "value out of range (A4 1)" in text.out
    assert MAX_ABS_ACCELERATION < 1e200
