"""The run's window settings (core/settings.py): validated once, in the words of whoever gave them, and one
window step for every driver."""

import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.oma.stream import WindowStream
from isolation_monitor.core.settings import MIN_WINDOW_SAMPLES, RunSettings, check_options


def test_the_step_is_a_whole_number_of_samples():
    s = RunSettings(window_s=600.0, overlap=0.5, rate_hz=200.0)
    assert (s.window_n, s.hop_n, s.step_s) == (120_000, 60_000, 300.0)
    odd = RunSettings(window_s=10.01, overlap=1 / 3, rate_hz=100.0)  # 1001 samples, a step of 667
    assert odd.hop_n == 667 and odd.step_s == pytest.approx(6.67)
    assert odd.expected_windows(10.01) == 1 and odd.expected_windows(10.01 + 6.67) == 2
    assert odd.expected_windows(5.0) == 0


def test_pipeline_and_stream_advance_by_the_settings_step(model):
    config = PipelineConfig(window_s=10.01, overlap=1 / 3)
    settings = RunSettings(config.window_s, config.overlap, 100.0)
    assert ModalPipeline(model, 100.0, config).hop_n == settings.hop_n
    stream = WindowStream(model, 100.0, config)
    try:
        assert stream.step_s == settings.step_s
    finally:
        stream.close()


@pytest.mark.parametrize(("values", "expect"), [
    ({"rate_hz": 1e9}, "rate_hz must lie in (0, 20000] Hz"),
    ({"window_s": 0.0}, "window_s must lie in (0, 86400] s"),
    ({"overlap": 0.99}, "overlap must lie in [0, 0.95]"),
    ({"window_s": 0.1, "rate_hz": 100.0}, f"at least {MIN_WINDOW_SAMPLES} are needed"),
    ({"window_s": 86400.0, "rate_hz": 2000.0, "channels": 12}, "a 86400 s window at 2000 Hz holds 1.73e+08 rows"),
])
def test_bad_settings_are_one_clear_error(values, expect):
    with pytest.raises(ConfigError) as info:
        RunSettings(**values)
    assert expect in str(info.value)


def test_options_are_refused_in_the_users_words():
    with pytest.raises(ConfigError, match=r"^--window must lie in"):
        check_options(1e12, None, None, ("--window", "--overlap", "--rate"))
    with pytest.raises(ConfigError, match=r"^--rate must lie in"):
        RunSettings(600.0, 0.5, -1.0, labels=("--window", "--overlap", "--rate"))
    check_options(None, None, None, ("--window", "--overlap", "--rate"))  # nothing given: nothing to refuse
