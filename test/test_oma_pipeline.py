"""ModalPipeline on simulated reference-facility data: known truth, chunk invariance, gaps in time, config."""

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError, DataError
from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.sim.simulate import simulate

FS = 200.0


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, 600.0, FS, seed=11)


def match(model, result, truth):
    """(frequency error, damping error ratio, MAC on sensor translations) per true mode, or None if missed."""
    h = model.sensor_map()
    out = []
    for m in truth:
        best = None
        for md in result.modes:
            if abs(md.frequency_hz / m.frequency_hz - 1) < 0.03:
                mc = mac_matrix((h @ md.shape)[None], (h @ m.shape)[None])[0, 0]
                if best is None or mc > best[2]:
                    best = (md.frequency_hz / m.frequency_hz - 1, md.damping_ratio / m.damping_ratio - 1, mc, md)
        out.append(best)
    return out


def test_identifies_all_six_modes_of_the_reference_facility(model, record):
    result = ModalPipeline(model, FS).identify(record.t, record.data)
    assert len(result.modes) == 6
    macs = []
    for m, got in zip(record.truth, match(model, result, record.truth), strict=True):
        assert got is not None, f"mode {m.label} at {m.frequency_hz:.3f} Hz not found"
        df, dz, mc, md = got
        assert abs(df) < 0.015, m.label
        assert abs(dz) < 0.6, m.label
        # surge and sway lie 0.8 % apart (half their bandwidth): their shapes mix somewhat in some windows
        assert mc > (0.7 if m.label in ("surge", "sway") else 0.95), m.label
        macs.append(mc)
        assert 0 < md.frequency_std_hz < 0.02 * m.frequency_hz
        assert 0 < md.damping_std < m.damping_ratio
    assert np.mean(macs) > 0.95
    q = result.quality
    assert all(c.used for c in q.channels) and q.observable and q.gaps == 0
    assert q.analysis_fs_hz < 20 and q.excitation_rms > 0
    assert result.stabilisation is not None and result.stabilisation.stable.any()
    assert result.end_s - result.start_s == pytest.approx(600.0)


def test_close_modes_near_1_4_hz_are_separated(model, record):
    result = ModalPipeline(model, FS).identify(record.t, record.data)
    close = [md for md in result.modes if 1.33 < md.frequency_hz < 1.43]
    assert len(close) == 2
    h = model.sensor_map()
    assert mac_matrix((h @ close[0].shape)[None], (h @ close[1].shape)[None])[0, 0] < 0.3


def test_chunked_push_equals_whole_record(model):
    rec = simulate(model, 900.0, FS, seed=3)
    cfg = PipelineConfig(window_s=400.0, overlap=0.5)
    whole = ModalPipeline(model, FS, cfg).push(rec.t, rec.data)
    pipe = ModalPipeline(model, FS, cfg)
    rng = np.random.default_rng(0)
    chunked = []
    i = 0
    while i < rec.t.size:
        n = int(rng.integers(1, 7000))
        chunked += pipe.push(rec.t[i:i + n], rec.data[i:i + n])
        i += n
    assert [w.start_s for w in whole] == [0.0, 200.0, 400.0] == [w.start_s for w in chunked]
    for a, b in zip(whole, chunked, strict=True):
        assert a.end_s == b.end_s
        assert [m.frequency_hz for m in a.modes] == [m.frequency_hz for m in b.modes]
        assert [m.damping_std for m in a.modes] == [m.damping_std for m in b.modes]


def test_time_jump_becomes_a_gap_and_duplicates_are_dropped(model):
    rec = simulate(model, 420.0, FS, seed=4)
    cfg = PipelineConfig(window_s=400.0, overlap=0.0)
    cut = 20000
    pipe = ModalPipeline(model, FS, cfg)
    # 5 s of rows never arrive, and 1 s of rows arrives twice
    out = pipe.push(rec.t[:cut], rec.data[:cut])
    out += pipe.push(rec.t[cut - 200:cut], rec.data[cut - 200:cut])
    out += pipe.push(rec.t[cut + 1000:], rec.data[cut + 1000:])
    assert len(out) == 1
    w = out[0]
    assert w.start_s == 0.0 and w.end_s == pytest.approx(400.0)
    assert w.quality.gaps == 1
    assert len(w.modes) >= 5


def test_bad_input_and_config_raise_one_line_errors(model):
    pipe = ModalPipeline(model, FS)
    with pytest.raises(DataError, match="shape"):
        pipe.push(np.arange(10.0), np.zeros((10, 5)))
    with pytest.raises(ConfigError, match="overlap"):
        PipelineConfig(overlap=1.0)
    with pytest.raises(ConfigError, match="fs"):
        ModalPipeline(model, -1.0)
    with pytest.raises(ConfigError, match="twice"):
        ModalPipeline(model, 5.0).identify(np.arange(3000) / 5.0, np.zeros((3000, 12)))


def test_shaker_sine_dwell_is_reported_as_a_harmonic(model):
    from isolation_monitor.core.sim.excitation import Excitation, Shaker

    exc = Excitation(shaker=Shaker(kind="sine", frequency_hz=3.0, amplitude_n=1000.0))
    rec = simulate(model, 600.0, FS, excitation=exc, seed=8)
    result = ModalPipeline(model, FS).identify(rec.t, rec.data)
    assert any(abs(h - 3.0) < 0.01 for h in result.harmonics_hz)
    assert all(abs(m.frequency_hz - 3.0) > 0.05 for m in result.modes)
    assert len(result.modes) == 6


def test_an_all_missing_window_is_rejected_not_raised(model):
    pipe = ModalPipeline(model, FS, PipelineConfig(window_s=120.0, overlap=0.0))
    n = int(120 * FS)
    out = pipe.push(np.arange(n) / FS, np.full((n, 12), np.nan))
    assert len(out) == 1 and out[0].modes == ()
    assert not any(c.used for c in out[0].quality.channels)
    assert out[0].quality.notes[-1].startswith("rejected:")
