"""Preprocessing rules, one by one, on simulated reference-facility data with a fault put in by hand."""

import numpy as np
import pytest

from isolation_monitor.core.oma.pipeline import ModalPipeline
from isolation_monitor.core.oma.preprocess import decimate, fill_and_split
from isolation_monitor.core.sim.simulate import simulate

FS = 200.0


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, 600.0, FS, seed=21)


@pytest.fixture(scope="module")
def baseline(model, record):
    return ModalPipeline(model, FS).identify(record.t, record.data)


def run(model, record, data):
    return ModalPipeline(model, FS).identify(record.t, data)


def channel(result, name):
    return next(c for c in result.quality.channels if c.sensor == name)


def freqs(result):
    return np.array([m.frequency_hz for m in result.modes])


def test_short_nan_burst_is_filled_and_counted(model, record, baseline):
    data = record.data.copy()
    data[30000:30060] = np.nan  # 0.3 s on every channel
    result = run(model, record, data)
    assert result.quality.gaps == 1
    assert any("filled 60 samples" in n for n in result.quality.notes)
    assert len(result.modes) == 6
    assert np.allclose(freqs(result), freqs(baseline), rtol=2e-3)


def test_long_gap_splits_the_window(model, record):
    data = record.data.copy()
    data[50000:54000] = np.nan  # 20 s missing
    result = run(model, record, data)
    assert result.quality.gaps == 1
    assert not any("filled" in n for n in result.quality.notes)
    assert len(result.modes) == 6


def test_mostly_missing_window_is_rejected_with_a_reason(model, record):
    data = record.data.copy()
    data[10000:80000] = np.nan
    result = run(model, record, data)
    assert result.modes == ()
    assert any(n.startswith("rejected: only") for n in result.quality.notes)


def test_dead_channel_drops_its_sensor_and_the_rest_still_identify(model, record):
    data = record.data.copy()
    data[:, 4] = 0.0  # A2 y reads a constant
    result = run(model, record, data)
    a2 = channel(result, "A2")
    assert not a2.used and "no signal (y)" in a2.reason
    assert all(channel(result, n).used for n in ("A1", "A3", "A4"))
    assert result.quality.observable and len(result.modes) == 6


def test_stuck_and_clipped_channels_are_named(model, record):
    data = record.data.copy()
    data[:, 0] = np.repeat(data[::500, 0], 500)  # A1 x: a reading that updates every 2.5 s
    z = data[:, 2]
    data[:, 2] = np.clip(z, None, np.quantile(z, 0.99))  # A1 z saturates
    result = run(model, record, data)
    assert not channel(result, "A1").used and channel(result, "A1").reason == "clipped (z); stuck (x)"
    assert result.quality.observable and len(result.modes) == 6


def test_flipped_sensor_is_found_by_its_rigid_body_residual(model, record, baseline):
    data = record.data.copy()
    mean = data[:, 6:9].mean(axis=0)
    data[:, 6:9] = 2 * mean - data[:, 6:9]  # A3 dynamic part flipped in all axes
    result = run(model, record, data)
    a3 = channel(result, "A3")
    assert not a3.used and a3.reason == "polarity (xyz)"
    assert a3.residual_ratio > 1.0
    assert len(result.modes) == 6
    assert np.allclose(freqs(result), freqs(baseline), rtol=5e-3)


def test_single_flipped_axis_is_named(model, record):
    data = record.data.copy()
    data[:, 8] = 2 * data[:, 8].mean() - data[:, 8]  # A3 z only
    result = run(model, record, data)
    a3 = channel(result, "A3")
    assert not a3.used and a3.reason == "polarity (z)"
    assert all(channel(result, n).used and channel(result, n).residual_ratio < 0.3 for n in ("A1", "A2", "A4"))


def test_wrong_gain_and_dead_sensor_are_described(model, record):
    data = record.data.copy()
    mean = data[:, 9:12].mean(axis=0)
    data[:, 9:12] = mean + 0.4 * (data[:, 9:12] - mean)  # A4 reads 40 %
    result = run(model, record, data)
    a4 = channel(result, "A4")
    assert not a4.used and a4.reason == "gain 0.40"
    rng = np.random.default_rng(1)
    data = record.data.copy()
    data[:, 3:6] = data[:, 3:6].mean(axis=0) + 1e-5 * rng.standard_normal((data.shape[0], 3))  # A2: noise only
    a2 = channel(run(model, record, data), "A2")
    assert not a2.used and a2.reason.startswith("dead")


def test_good_sensors_have_small_residuals(baseline):
    for c in baseline.quality.channels:
        assert c.used and c.reason == "" and c.residual_ratio < 0.1 and c.gap_fraction == 0.0


def test_sensor_with_too_many_gaps_is_not_used(model, record):
    data = record.data.copy()
    rows = np.random.default_rng(2).random(data.shape[0]) < 0.3
    data[rows, 9:12] = np.nan
    result = run(model, record, data)
    a4 = channel(result, "A4")
    assert not a4.used and a4.reason.startswith("gaps") and a4.gap_fraction == pytest.approx(0.3, abs=0.01)


def test_too_few_sensors_is_unobservable(model, record):
    data = record.data.copy()
    data[:, 0:6] = 0.0
    result = run(model, record, data)
    assert result.modes == () and not result.quality.observable
    assert "unobservable" in result.quality.notes[-1]


def test_decimation_keeps_the_band_and_removes_what_would_alias():
    fs, q, band = 200.0, 18, 4.4
    t = np.arange(36000) / fs
    x = np.column_stack([np.sin(2 * np.pi * 1.5 * t), np.sin(2 * np.pi * 9.0 * t) + 3.0 + 0.01 * t,
                         np.sin(2 * np.pi * 4.0 * t)])
    y = decimate(x, q, fs, band)
    assert y.shape == (2000, 3)
    ty = t[::q][:2000]  # zero phase: no delay
    assert np.allclose(y[100:-100, 0], np.sin(2 * np.pi * 1.5 * ty[100:-100]), atol=5e-3)
    assert np.allclose(y[100:-100, 2], np.sin(2 * np.pi * 4.0 * ty[100:-100]), atol=5e-3)  # flat to the band edge
    assert np.max(np.abs(y[100:-100, 1])) < 5e-3  # 9 Hz (would alias to 2.1 Hz), mean and trend all gone


def test_decimation_leaves_no_trace_of_strong_content_above_the_band():
    """A shaker test puts 40-60 dB more above the band than the modes have in it. Lines at 5.0 Hz (0.6 Hz above
    the band edge) and at 20.2 Hz (which a block mean over 9 samples would fold to 2.0 Hz at 11.1 Hz, only
    19 dB down) stay 60 dB down in what is kept; the dropped ends take the filter's edge ringing with them."""
    fs, q, band, flat = 200.0, 18, 4.4, 3.3
    t = np.arange(60000) / fs
    weak = 1e-2 * np.sin(2 * np.pi * 1.5 * t)
    strong = np.sin(2 * np.pi * 5.0 * t + 0.3) + np.sin(2 * np.pi * 20.2 * t + 1.1)
    y = decimate(np.column_stack([weak + strong, weak]), q, fs, band, flat)
    edge = int(np.ceil(4.0 / (band - flat) * fs / q))
    assert y.shape == (60000 // q - 2 * edge, 2)
    d = y[:, 0] - y[:, 1]
    k = np.arange(d.size)
    d -= np.polyval(np.polyfit(k, d, 1), k)  # the strong lines shift the fitted mean and trend a little
    assert np.max(np.abs(d)) < 1e-3
    assert np.max(np.abs(d[d.size // 4:-d.size // 4])) < 2e-4


def test_fill_and_split_interpolates_short_runs_only():
    x = np.arange(20.0)[:, None].repeat(2, axis=1)
    x[5:7] = np.nan
    x[12:16, 1] = np.nan
    segments, gaps, filled = fill_and_split(x, max_fill=2, min_len=3)
    assert gaps == 2 and filled == 2
    assert np.allclose(x[5:7], [[5, 5], [6, 6]])
    assert segments == [(0, 12), (16, 20)]
