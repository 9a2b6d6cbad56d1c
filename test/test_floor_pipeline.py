"""Floor channels through the one pipeline: identification untouched, the measured ratio per window, its JSON
round trip, and the effectiveness grading (shaker-on windows only)."""

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.errors import DataError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.effectiveness import (
    effectiveness_status,
    effectiveness_summary,
    predicted_floor_ratio,
)
from isolation_monitor.core.oma.align import StreamAligner
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.oma.shaker import RUNNING_TAG
from isolation_monitor.core.results import Level, MeasuredIsolation
from isolation_monitor.core.sim.excitation import Excitation, Shaker
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.io.config import load_facility, share_dir
from isolation_monitor.io.schema import window_from_json, window_to_json
from isolation_monitor.status_names import EFFECTIVENESS_STATUS_NAME

FLOOR_FILE = share_dir() / "config" / "facilities" / "spacecraft_shaker_350t_floor.yaml"
FS = 40.0
CONFIG = PipelineConfig(window_s=200.0, overlap=0.0)


@pytest.fixture(scope="module")
def floor_model() -> RigidBodyModel:
    return RigidBodyModel.from_facility(load_facility(FLOOR_FILE))


@pytest.fixture(scope="module")
def record(floor_model):
    """400 s: ambient, then a strong random shaker test from 200 s on (one window each)."""
    ex = Excitation(shaker=Shaker(kind="random", force_asd=5000.0, start_s=200.0))
    return simulate(floor_model, 400.0, FS, excitation=ex, seed=11)


@pytest.fixture(scope="module")
def windows(floor_model, record):
    return ModalPipeline(floor_model, FS, CONFIG).push(record.t, np.hstack([record.data, record.floor]))


def test_floor_channels_leave_identification_bit_identical(model, record, windows):
    plain = ModalPipeline(model, FS, CONFIG).push(record.t, record.data)
    assert len(plain) == len(windows) == 2
    for a, b in zip(windows, plain, strict=True):
        assert b.isolation is None and a.isolation is not None
        assert len(a.modes) == len(b.modes) > 0
        for ma, mb in zip(a.modes, b.modes, strict=True):
            assert ma.frequency_hz == mb.frequency_hz and ma.damping_ratio == mb.damping_ratio
            np.testing.assert_array_equal(ma.shape, mb.shape)
        assert a.quality == b.quality


def test_window_ratio_over_the_measurable_band(floor_model, windows):
    ambient, tested = (w.isolation for w in windows)
    assert ambient.band_hz == tested.band_hz == (5.0, 0.4 * FS)
    assert tested.block_sensors == ("A1", "A2", "A3", "A4") and tested.floor_sensors == ("F1", "F2")
    # With the shaker the ratio follows the model (noise lifts it a little where the floor hardly moves)
    f, r = tested.in_band()
    pred = predicted_floor_ratio(floor_model, f)
    assert np.median(r - pred) == pytest.approx(0.0, abs=2.0)
    assert tested.band_db < -35.0 < ambient.band_db  # ambient: both move with the ground, no isolation to see


def test_floor_rows_through_the_aligner_with_a_silent_floor_sensor(floor_model, record):
    # F2 never publishes: its columns stay NaN, the ratio comes from F1 alone; one F1 gap is interpolated
    n_all = len(floor_model.facility.all_sensors)
    aligner = StreamAligner(n_all, FS, max_delay_s=2.0)
    rows = np.hstack([record.data, record.floor])
    keep = np.ones(record.t.size, bool)
    keep[1000:1020] = False
    pipeline = ModalPipeline(floor_model, FS, CONFIG)
    out = []
    for a in range(0, record.t.size, 40):  # one second at a time, as the drivers hand it on
        part = slice(a, a + 40)
        for s in range(n_all - 1):
            mask = keep[part] if s == 4 else slice(None)
            aligner.add(s, record.t[part][mask], rows[part][mask, 3 * s:3 * s + 3])
        out += pipeline.push(*aligner.pop())
    out += pipeline.push(*aligner.flush())
    (w1, w2) = out
    assert w1.isolation.floor_sensors == ("F1",) and w2.isolation.floor_sensors == ("F1",)
    assert w2.isolation.band_db < -35.0


def test_window_json_round_trip_keeps_the_isolation(floor_model, windows):
    w = replace(windows[1], tags=(RUNNING_TAG,))
    back, _ = window_from_json(window_to_json(w, floor_model.sensor_map()))
    f, r = w.isolation.in_band()
    assert back.isolation.band_db == pytest.approx(w.isolation.band_db, abs=0.01)
    np.testing.assert_allclose(back.isolation.frequency_hz, f, atol=1e-4)
    np.testing.assert_allclose(back.isolation.ratio_db, r, atol=0.01)
    assert back.isolation.floor_sensors == ("F1", "F2") and back.tags == (RUNNING_TAG,)
    old, _ = window_from_json(window_to_json(replace(w, isolation=None), floor_model.sensor_map()))
    assert old.isolation is None


def _window(windows, band_db: float, running: bool):
    w = windows[1]
    iso = MeasuredIsolation(w.isolation.frequency_hz, w.isolation.ratio_db, w.isolation.band_hz, band_db)
    return replace(w, isolation=iso, tags=(RUNNING_TAG,) if running else ())


def test_effectiveness_graded_only_on_shaker_windows(floor_model, model, windows):
    good, bad, ambient = (_window(windows, -30.0, True), _window(windows, -12.0, True),
                          _window(windows, -5.0, False))
    st = effectiveness_status(floor_model, ambient, None, "hw")
    assert st.name == EFFECTIVENESS_STATUS_NAME and st.level == Level.OK and "not graded" in st.message
    assert st.hardware_id == "hw" and st.values["requirement (dB)"] == "-20"
    assert effectiveness_status(floor_model, good, good, "hw").level == Level.OK
    warn = effectiveness_status(floor_model, ambient, bad, "hw")
    assert warn.level == Level.WARN and "misses -20 dB" in warn.message and warn.values["measured (dB)"] == "-12.0"
    assert "not measured" in effectiveness_status(model, None, None, "hw").message
    doc = effectiveness_summary(floor_model, [ambient, good, bad])
    s = doc["measured"]["summary"]
    assert (s["shaker_windows"], s["ambient_windows"], s["meets_requirement"]) == (2, 1, False)
    assert [w["meets_requirement"] for w in doc["measured"]["windows"]] == [None, True, False]
    assert effectiveness_summary(floor_model, [ambient])["measured"]["summary"]["meets_requirement"] is None
    assert effectiveness_summary(model, [ambient])["measured"] is None


def test_tracker_keeps_the_last_shaker_window_graded_while_ambient_ones_follow(floor_model, windows):
    from isolation_monitor.core.monitor.effectiveness import EffectivenessTracker
    from isolation_monitor.core.results import Status
    from isolation_monitor.status_names import ISOLATION_STATUS_NAME

    tracker = EffectivenessTracker(floor_model)
    iso = Status(ISOLATION_STATUS_NAME, Level.OK, "ok", "hw", {})
    (first,) = [s for s in tracker.apply((iso,), "hw") if s.name == EFFECTIVENESS_STATUS_NAME]
    assert "not measured yet" in first.message
    tracker.update(_window(windows, -12.0, True))
    tracker.update(_window(windows, -5.0, False))
    st, last = tracker.apply((iso,), "hw")
    assert last is iso and st.level == Level.WARN and st.values["measured (dB)"] == "-12.0"
    assert st.values["ambient (dB)"] == "-5.0"
    stale, _ = tracker.apply((iso,), "hw", stale="no identified window for 30 s")
    assert stale.level == Level.STALE and stale.message.startswith("no identified window for 30 s; last: shaker")


def test_prediction_needs_a_foundation(model):
    with pytest.raises(DataError, match="no foundation"):
        predicted_floor_ratio(model, [10.0])
