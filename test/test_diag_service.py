"""core/monitor/service.py: the grading both drivers run: reference choice, thresholds, how a diagnosis joins an
assessment, stale statuses, persistence."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor import service as diagnose
from isolation_monitor.core.monitor.assess import assess
from isolation_monitor.core.monitor.diagnosis import Diagnosis, SupportChange
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, Level, WindowResult
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.status_names import DIAGNOSIS_STATUS_NAME, EFFECTIVENESS_STATUS_NAME, ISOLATION_STATUS_NAME

MODEL = RigidBodyModel.from_facility(load_facility(default_facility_path()))


def test_auto_reference_is_the_model_only_while_too_few_windows_for_a_baseline():
    need = diagnose.diagnosis_config().baseline.min_windows
    short, long = (diagnose.diagnosis_config("auto", expected_windows=n) for n in (need - 1, need))
    assert short.use_model_reference and short.shape_std == diagnose.MODEL_REFERENCE_SHAPE_STD
    assert short.glr_spans == diagnose.MODEL_REFERENCE_GLR_SPANS
    assert not long.use_model_reference and long.shape_std == diagnose.diagnosis_config("baseline").shape_std
    assert long.glr_spans == diagnose.diagnosis_config("baseline").glr_spans  # the diagnosis' own default
    assert diagnose.diagnosis_config("model", false_alarm_days=30.0).trend.false_alarm_days == 30.0
    for bad in ({"reference": "modal"}, {"false_alarm_days": 0.0}, {"false_alarm_days": float("nan")}):
        with pytest.raises(ConfigError):
            diagnose.diagnosis_config(**bad)


def test_a_diagnosis_that_says_not_ok_opens_the_interlock_of_an_ok_window():
    modes = tuple(IdentifiedMode(m.frequency_hz, m.damping_ratio, m.shape) for m in MODEL.damped_modes())
    chans = tuple(ChannelQuality(s, True) for s in MODEL.facility.sensor_names)
    graded = assess(MODEL, WindowResult(0.0, 600.0, modes, DataQuality(channels=chans, n_samples=15000)))
    assert graded.isolation_ok
    bridge = Diagnosis("bridge", Level.ERROR, "bridge at S20 x", 600.0, isolation_ok=False,
                       supports=(SupportChange("at S20", "x", 20.0, (17.0, 24.0), 0.97, "bridge"),))
    out = diagnose.with_diagnosis(graded, bridge)
    assert not out.isolation_ok and out.statuses[-1].level == Level.ERROR
    assert "bridge at S20" in out.statuses[-1].message
    status = out.statuses[-2]
    assert (status.name, status.level, status.hardware_id) == (DIAGNOSIS_STATUS_NAME, Level.ERROR, MODEL.facility.name)
    assert status.values["kind"] == "bridge" and float(status.values["change (%)"]) == 20.0
    assert [s.name for s in out.statuses[:-2]] == [s.name for s in graded.statuses[:-1]]
    calm = diagnose.with_diagnosis(graded, Diagnosis("none", Level.OK, "no change", 600.0))
    assert calm.isolation_ok and calm.statuses[-1] == graded.statuses[-1]
    stale = diagnose.with_stale_diagnosis(graded.statuses, "no window", out.statuses)
    assert stale[-2].level == Level.STALE and stale[-2].values["kind"] == "bridge"
    assert np.all([a == b for a, b in zip(stale[:-2], graded.statuses[:-1], strict=True)])


def healthy_window(end_s: float = 600.0, step_s: float | None = None) -> WindowResult:
    modes = tuple(IdentifiedMode(m.frequency_hz, m.damping_ratio, m.shape) for m in MODEL.damped_modes())
    chans = tuple(ChannelQuality(s, True) for s in MODEL.facility.sensor_names)
    return WindowResult(end_s - 600.0, end_s, modes, DataQuality(channels=chans, n_samples=15000), step_s=step_s)


def test_thresholds_from_parameter_values_and_from_name_value_texts_agree():
    params = {"frequency_warn_pct": 1.5, "missing_level": "ERROR", "facility_file": "ignored.yaml"}
    texts = ["frequency_warn_pct=1.5", "missing_level=error"]
    assert diagnose.thresholds_from(params) == diagnose.thresholds_from(texts, option="--threshold")
    assert diagnose.thresholds_from(texts).missing_level == Level.ERROR
    for bad, match in ((["frequency_warn_pct"], "--threshold 'frequency_warn_pct': expected NAME=VALUE"),
                       (["mac_warn=high"], "'high' is not a valid value for mac_warn"),
                       (["frequency_error_pct=0.5"], "frequency_error_pct")):
        with pytest.raises(ConfigError, match=match):
            diagnose.thresholds_from(bad, option="--threshold")
    with pytest.raises(ConfigError, match="missing_level must be OK, WARN or ERROR"):
        diagnose.thresholds_from({"missing_level": "LOUD"})


class FailingStore:
    """A history that cannot be written (a full disk): the grading must stand."""

    def add(self, window, diagnosis=None, series=("", "")):
        raise ConfigError("disk full")

    def windows(self, last=None, after_s=None, *, series=None, before_s=None):
        return []

    baseline_after_s = None

    def set_baseline_after(self, time_s):
        raise ConfigError("disk full")

    def latest_series(self, facility_digest):
        return None

    def count(self, series, before_s=None):
        return 0

    def __len__(self):
        return 0


def test_service_grades_waits_goes_stale_and_reports_a_failed_store(localiser):
    service = diagnose.MonitorService(MODEL, diagnosis=diagnose.diagnosis_config("model"), history=FailingStore(),
                                      localiser=localiser)
    waiting = {s.name: s for s in service.statuses}
    assert waiting[DIAGNOSIS_STATUS_NAME].level == Level.STALE
    assert waiting[EFFECTIVENESS_STATUS_NAME].level == Level.OK  # states the prediction until a window came
    graded = service.grade(healthy_window())
    assert graded.isolation_ok and graded.diagnosis.kind == "none" and graded.effectiveness.level == Level.OK
    assert [s.name for s in graded.statuses][-3:] == [DIAGNOSIS_STATUS_NAME, EFFECTIVENESS_STATUS_NAME,
                                                      ISOLATION_STATUS_NAME]
    assert graded.notes == ("window not stored in the history: disk full",)
    stale = service.stale("no identified window for 900 s")
    assert {s.level for s in stale} == {Level.STALE} and service.statuses == stale
    assert [s.values for s in stale] == [s.values for s in graded.statuses]  # last values kept


def test_the_diagnosis_is_calibrated_for_the_windows_own_step(localiser):
    service = diagnose.MonitorService(MODEL, diagnosis=diagnose.diagnosis_config("model"), localiser=localiser)
    limit = service.diagnoser.glr_limit
    assert service.grade(healthy_window(step_s=300.0)).notes == ()  # the default step: nothing to do
    graded = service.grade(healthy_window(900.0, step_s=150.0))  # e.g. an identifier with 300 s windows
    assert graded.notes and "150 s" in graded.notes[0]
    assert service.diagnoser.config.trend.window_step_s == 150.0 and service.diagnoser.glr_limit > limit
    # the diagnosis pairs with the assessment's gates (the service passes thresholds.pairing)
    expected = replace(diagnose.diagnosis_config("model", window_step_s=150.0), pairing=service.thresholds.pairing)
    assert service.diagnoser.config == expected
