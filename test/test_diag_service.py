"""core/monitor/service.py: the grading both drivers run: reference choice, thresholds, how a diagnosis joins an
assessment, stale statuses, persistence."""

from __future__ import annotations

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor import service as diagnose
from isolation_monitor.core.monitor.assess import assess
from isolation_monitor.core.monitor.diagnosis import Diagnosis, SupportChange
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, Level, WindowResult
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.status_names import DIAGNOSIS_STATUS_NAME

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
