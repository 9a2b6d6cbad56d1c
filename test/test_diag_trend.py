"""Control-chart limits from false-alarm rates, and the charts' behaviour on known-truth sequences."""

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.monitor.trend import (
    Baseline,
    BaselineConfig,
    TrendConfig,
    TrendMonitor,
    cusum_arl,
    cusum_threshold,
    ewma_arl,
    ewma_threshold,
)


def test_cusum_arl_matches_the_classic_two_sided_value():
    # k = 0.5, h = 4.77 is the textbook two-sided CUSUM with ARL0 ≈ 370 (Montgomery, Table 9.x).
    assert cusum_arl(4.77, 0.5) / 2 == pytest.approx(370, rel=0.03)
    assert cusum_threshold(370, 0.5) == pytest.approx(4.77, abs=0.03)


def test_ewma_arl_matches_lucas_saccucci():
    # Lucas & Saccucci (1990): lambda = 0.1, L = 2.814 gives ARL0 = 500.
    assert ewma_arl(2.814, 0.1) == pytest.approx(500, rel=0.02)
    assert ewma_threshold(500, 0.1) == pytest.approx(2.814, abs=0.01)


def test_thresholds_grow_with_the_required_quiet_time():
    short = TrendMonitor(6, TrendConfig(false_alarm_days=1))
    long = TrendMonitor(6, TrendConfig(false_alarm_days=365))
    assert np.all(long.cusum_limit > short.cusum_limit)
    assert long.ewma_limit > short.ewma_limit


def test_false_alarm_rate_holds_on_white_noise():
    # One false alarm per half day at 288 windows/day, one mode: mean run length ≈ 144 windows.
    cfg = TrendConfig(false_alarm_days=0.5, window_correlation=0.0)
    rng = np.random.default_rng(3)
    runs = []
    tm = TrendMonitor(1, cfg)
    for _ in range(40):
        tm.reset()
        for n in range(1, 20000):
            if tm.update(n * 300.0, rng.standard_normal(1)).any_alarm:
                runs.append(n)
                break
    expected = cfg.arl0(3) / 3  # three charts (two CUSUMs and an EWMA) for the one mode
    assert 0.5 * expected < np.mean(runs) < 2.0 * expected


def test_a_one_sigma_shift_alarms_and_marks_its_onset():
    rng = np.random.default_rng(0)
    tm = TrendMonitor(2, TrendConfig())
    for n in range(50):
        assert not tm.update(n, rng.standard_normal(2)).any_alarm
    for n in range(50, 200):
        st = tm.update(n, rng.standard_normal(2) + np.array([2.0, 0.0]))
        if st.any_alarm:
            break
    assert st.alarm[0] and not st.alarm[1]
    assert 45 <= st.onset_s[0] <= 60
    assert n < 80


def test_missing_values_leave_the_chart_unchanged():
    tm = TrendMonitor(2, TrendConfig())
    a = tm.update(0.0, np.array([3.0, 1.0]))
    b = tm.update(1.0, np.array([np.nan, 1.0]))
    assert b.cusum_high[0] == a.cusum_high[0] and b.ewma[0] == a.ewma[0]


def test_reference_uncertainty_widens_the_guard_band():
    z = np.full(1, 1.0)
    plain, guarded = TrendMonitor(1), TrendMonitor(1)
    for n in range(100):
        p = plain.update(n, z)
        g = guarded.update(n, z, reference_sd=np.array([0.5]))
    assert p.any_alarm and not g.any_alarm


def test_baseline_holds_back_recent_windows_and_learns_the_mean():
    cfg = BaselineConfig(min_windows=10, lag_windows=5, max_windows=100)
    b = Baseline(2, cfg, window_correlation=0.0, shape_rank=1)
    rng = np.random.default_rng(1)
    shape = np.tile(np.array([1.0, 0.0]), (2, 1))
    for n in range(30):
        b.add(n, np.array([1.0, 2.0]) + 0.01 * rng.standard_normal(2), np.full(2, 0.01), shape)
    assert b.ready and b.n_windows == 25
    st = b.statistics()
    assert np.allclose(st.shape, shape) and np.allclose(st.window_shape_std, 0.0)
    assert np.allclose(st.frequency_hz, [1.0, 2.0], atol=0.01)
    assert np.allclose(st.frequency_std_hz, 0.01 / 5, rtol=0.4)
    assert np.all(st.calibration >= 1.0)
    b.discard_pending()
    b.add(31, np.array([5.0, 5.0]), np.full(2, 0.01), shape)
    assert b.n_windows == 25  # the new window waits behind the lag


def test_bad_chart_settings_are_refused():
    with pytest.raises(ConfigError):
        TrendConfig(window_correlation=1.0)
    with pytest.raises(ConfigError):
        BaselineConfig(min_windows=1)
