"""io/schema.py: the one window JSON schema of the window message, the history and `analyze --json`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from isolation_monitor.core.errors import DataError
from isolation_monitor.core.monitor.service import MonitorService
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, MeasuredIsolation, WindowResult
from isolation_monitor.io.schema import (
    SCHEMA_VERSION,
    graded_to_dict,
    window_from_dict,
    window_from_json,
    window_to_dict,
    window_to_json,
)


def a_window(**kw) -> WindowResult:
    quality = DataQuality(channels=(ChannelQuality("A1", True, gap_fraction=0.1),
                                    ChannelQuality("A2", False, reason="dead")), n_samples=1200, fs_hz=20.0,
                          condition_number=float("inf"), notes=("x",))
    iso = MeasuredIsolation(np.array([4.0, 5.0, 6.0]), np.array([-3.0, -20.123456, -30.0]), (5.0, 8.0),
                            -21.234567891, ("A1",), ("F1",))
    return WindowResult(10.0, 70.0, (IdentifiedMode(1.25, 0.04, np.arange(6.0) / 7, mpc=0.9),), quality,
                        tags=("running",), harmonics_hz=(12.5,), isolation=iso, **kw)


def test_window_message_round_trip(model):
    h = model.sensor_map()
    w = a_window()
    back, shapes = window_from_json(window_to_json(w, h))
    assert back.start_s == 10.0 and back.end_s == 70.0 and back.tags == ("running",) and back.harmonics_hz == (12.5,)
    assert back.modes[0].frequency_hz == 1.25 and np.isnan(back.modes[0].frequency_std_hz)
    np.testing.assert_array_equal(back.modes[0].shape, np.arange(6.0) / 7)
    np.testing.assert_array_equal(shapes[0], h @ (np.arange(6.0) / 7))
    c = back.quality.channels[1]
    assert (c.sensor, c.used, c.reason) == ("A2", False, "dead")
    assert np.isnan(back.quality.channels[0].residual_ratio) and np.isnan(back.quality.condition_number)
    assert back.isolation.band_db == w.isolation.band_db  # exact: the effectiveness status grades it
    np.testing.assert_array_equal(back.isolation.in_band()[0], [5.0, 6.0])  # the in-band spectrum only
    with pytest.raises(DataError):
        window_from_json("{}")
    with pytest.raises(DataError):
        window_from_json("[1, 2]")


def test_documents_carry_their_version_and_a_newer_one_is_refused(model):
    doc = window_to_dict(a_window())
    assert doc["schema_version"] == SCHEMA_VERSION and "sensor_shape" not in doc["modes"][0]
    assert "frequency_hz" not in doc["isolation"]  # no spectrum unless asked
    assert window_from_dict(doc)[1] is None
    old = {k: v for k, v in doc.items() if k != "schema_version"}  # a version-1 message (no version field)
    assert window_from_dict(old)[0].start_s == 10.0
    with pytest.raises(DataError, match=f"schema version {SCHEMA_VERSION + 1}"):
        window_from_dict({**doc, "schema_version": SCHEMA_VERSION + 1})
    bare = window_to_dict(WindowResult(0.0, 60.0, (), DataQuality()))
    assert "isolation" not in bare  # absent without floor data, as analyze --json always had it


def test_graded_document_is_the_window_document_plus_the_grading(model):
    w = WindowResult(0.0, 600.0, tuple(IdentifiedMode(m.frequency_hz, m.damping_ratio, m.shape)
                                       for m in model.damped_modes()),
                     DataQuality(channels=tuple(ChannelQuality(s, True) for s in model.facility.sensor_names)))
    graded = MonitorService(model).grade(w)
    doc = json.loads(json.dumps(graded_to_dict(w, graded.assessment, graded.diagnosis, model.sensor_map())))
    plain = window_to_dict(w, model.sensor_map())
    assert {k: v for k, v in doc.items() if k in plain and k != "modes"} == {k: v for k, v in plain.items()
                                                                             if k != "modes"}
    assert [{k: m[k] for k in p} for m, p in zip(doc["modes"], plain["modes"], strict=True)] == plain["modes"]
    assert set(doc["modes"][0]) - set(plain["modes"][0]) == {"mac", "predicted_index", "deviation_pct"}
    assert set(doc) - set(plain) == {"diagnostics", "isolation_ok"}  # no diagnosis without a diagnoser
    assert [m["predicted_index"] for m in doc["modes"]] == [1, 2, 3, 4, 5, 6]
    assert [d["name"] for d in doc["diagnostics"]] == [s.name for s in graded.statuses]
    assert doc["isolation_ok"] is True
    back, shapes = window_from_dict(doc)  # a graded document reads back as its window
    assert back.end_s == 600.0 and shapes.shape == (6, 3 * len(model.facility.sensors))
