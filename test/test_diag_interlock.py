"""The interlock rule in core: the grading's verdict, the node's conditions, re-baselining through the service."""

from __future__ import annotations

import math

import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.monitor.interlock_rule import InterlockState, combine, input_condition, not_ok
from isolation_monitor.core.monitor.service import WAITING, MonitorService, diagnosis_config
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, WindowResult
from isolation_monitor.io.history import History


def window(model, scale=1.0, end_s=600.0, extra=()) -> WindowResult:
    modes = tuple(IdentifiedMode(m.frequency_hz * scale, m.damping_ratio, m.shape) for m in model.damped_modes())
    chans = tuple(ChannelQuality(s, True) for s in model.facility.sensor_names)
    return WindowResult(end_s - 600.0, end_s, modes + tuple(extra), DataQuality(channels=chans, n_samples=12000))


def test_combine_keeps_the_first_failing_reason():
    ok = InterlockState(True, "fine")
    assert combine(ok, InterlockState(True, "also fine")).ok
    assert combine(ok, not_ok("inactive"), not_ok("no data")) == not_ok("inactive")
    with pytest.raises(ValueError):
        combine()


@pytest.mark.parametrize(("heard", "data", "ok", "words"), [
    (None, None, False, "no status from the identifier"),
    (2.5, 0.1, False, "no status from the identifier for 2.5 s"),
    (0.5, None, False, "no sensor data received yet"),
    (0.5, math.inf, False, "no sensor data received yet"),
    (0.5, 2.4, False, "no sensor data for 2.4 s"),
    (0.5, 1.2, True, "flowing"),
])
def test_input_condition(heard, data, ok, words):
    state = input_condition(heard, data, timeout_s=2.0)
    assert state.ok is ok and words in state.reason
    assert input_condition(None, None, timeout_s=0.0).ok  # not watched


def test_service_verdict_follows_grading_and_staleness(model):
    service = MonitorService(model)
    assert service.interlock == not_ok(WAITING)
    service.grade(window(model))
    assert service.interlock.ok
    graded = service.grade(window(model, scale=0.9, end_s=900.0))  # every mode 10 % low: ERROR
    assert not graded.isolation_ok and not service.interlock.ok
    assert service.interlock.reason.startswith("isolation ERROR: a mode deviates beyond the error limit")
    service.grade(window(model, end_s=1200.0))
    assert service.interlock.ok
    service.stale("no identified window for 901 s")
    assert service.interlock == not_ok("no identified window for 901 s")


def test_rebaseline_restarts_learning_and_is_remembered_by_the_history(model, localiser, tmp_path):
    path = tmp_path / "h.sqlite"
    with History(path, model.facility.name) as history:
        service = MonitorService(model, diagnosis=diagnosis_config("baseline"), history=history,
                                 localiser=localiser)
        for k in range(4):
            service.grade(window(model, end_s=600.0 + 300 * k))
        assert service.rebaseline() == 1500.0
        assert len(service.diagnoser.recent) == 0
        for k in range(4, 6):
            service.grade(window(model, end_s=600.0 + 300 * k))
        assert history.baseline_after_s == 1500.0
        restarted = MonitorService(model, diagnosis=diagnosis_config("baseline"), history=history,
                                   localiser=localiser)
        assert restarted.restore() == 2  # only the windows graded after the re-baseline
    with pytest.raises(ConfigError, match="compares with the model"):
        MonitorService(model, diagnosis=diagnosis_config("model"), localiser=localiser).rebaseline()
    with pytest.raises(ConfigError, match="no diagnosis"):
        MonitorService(model).rebaseline()
