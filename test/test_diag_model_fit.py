"""The grading service on the model itself (core/monitor/model_fit.py): a model that plainly does not fit is said
so, with the calibrate command, instead of a payload or support diagnosis; a calibrated model is trusted to its
fit; every isolation status says which model it grades against."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.model.facility import CalibrationRecord
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.diagnosis import Diagnosis
from isolation_monitor.core.monitor.model_fit import CALIBRATED_MODEL_FLOOR_PCT, model_fit_diagnosis
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config
from isolation_monitor.core.results import Level
from isolation_monitor.status_names import DIAGNOSIS_STATUS_NAME, ISOLATION_STATUS_NAME
from isolation_monitor.testing import scaled_support, synthetic_windows

TIMES = 300.0 * np.arange(2, 8)


def as_built(model: RigidBodyModel, horizontal: float = 0.8, vertical: float = 0.96) -> RigidBodyModel:
    """The issue's plausible as-built state: every spring softer horizontally and vertically."""
    fac = model.facility
    k = np.array([horizontal, horizontal, vertical])
    return RigidBodyModel.from_facility(fac.with_supports([replace(s, stiffness=s.stiffness * k)
                                                           for s in fac.supports]))


def grade_all(model: RigidBodyModel, truth: RigidBodyModel, localiser, seed: int = 0) -> list:
    service = MonitorService(model, diagnosis=diagnosis_config("model"), localiser=localiser)
    return [service.grade(w) for w in synthetic_windows(truth, TIMES, np.random.default_rng(seed))]


def test_a_block_unlike_its_design_is_told_to_calibrate(model: RigidBodyModel, localiser) -> None:
    graded = grade_all(model, as_built(model), localiser)
    last = graded[-1].diagnosis
    assert last is not None and last.kind == "model" and last.level == Level.WARN
    assert "design model does not fit this facility" in last.message
    assert f"isolation-monitor calibrate RECORDING --facility {model.facility.source}" in last.message
    assert "no single support or payload change explains them" in last.message and not last.supports
    status = next(s for s in graded[-1].statuses if s.name == DIAGNOSIS_STATUS_NAME)
    assert status.values["kind"] == "model"


def test_a_support_fault_is_still_a_support_fault(model: RigidBodyModel, localiser) -> None:
    last = grade_all(model, scaled_support(model, "S07", "z", 0.5), localiser)[-1].diagnosis
    assert last is not None and last.kind == "support" and last.supports[0].axis == "z"


def test_only_while_comparing_with_the_model_and_never_over_a_bridge(model: RigidBodyModel, localiser) -> None:
    graded = grade_all(model, as_built(model), localiser)[-1]
    plain = replace(graded.diagnosis, kind="payload", message="payload change", residual=3.0)
    args = (graded.assessment, model.facility, MonitorService(model, localiser=localiser).thresholds)
    assert model_fit_diagnosis(plain, *args, against_model=False) is plain
    bridge = replace(plain, kind="bridge", level=Level.ERROR, isolation_ok=False)
    assert model_fit_diagnosis(bridge, *args, against_model=True) is bridge
    replaced = model_fit_diagnosis(replace(plain, kind="support", level=Level.ERROR, isolation_ok=False), *args,
                                   against_model=True)
    assert replaced.kind == "model" and replaced.level == Level.WARN and replaced.isolation_ok
    assert model_fit_diagnosis(plain, *args, against_model=True).kind == "model"
    explained = replace(plain, residual=0.4)  # one payload change explains the data: reported as such
    assert model_fit_diagnosis(explained, *args, against_model=True) is explained
    assert isinstance(plain, Diagnosis)


def test_statuses_say_which_model_and_a_calibrated_one_is_trusted_to_its_fit(model: RigidBodyModel,
                                                                             localiser) -> None:
    design = MonitorService(model, diagnosis=diagnosis_config("model"), localiser=localiser)
    assert next(s for s in design.statuses if s.name == ISOLATION_STATUS_NAME).values["model"] == "design"
    assert design.diagnoser is not None and design.diagnoser.config.model_uncertainty_pct == 1.0
    record = CalibrationRecord("2026-01-05T10:00:00Z", "design.yaml", ("commissioning.mcap",),
                               frequency_std_pct=(0.05, 0.31, 0.1, 0.1, 0.1, 0.1))
    calibrated = replace(model, facility=replace(model.facility, calibration=record))
    service = MonitorService(calibrated, diagnosis=diagnosis_config("model"), localiser=localiser)
    assert service.diagnoser is not None
    assert service.diagnoser.config.model_uncertainty_pct == pytest.approx((0.2, 0.31, 0.2, 0.2, 0.2, 0.2))
    order = service.diagnoser.predicted_index  # the reference's modes in the damped modes' order
    assert service.diagnoser.model_reference.frequency_std_hz == pytest.approx(
        service.diagnoser.model_reference.frequency_hz * np.array([0.2, 0.31, 0.2, 0.2, 0.2, 0.2])[order] / 100)
    graded = service.grade(synthetic_windows(model, TIMES[:1], np.random.default_rng(1))[0])
    value = next(s for s in graded.statuses if s.name == ISOLATION_STATUS_NAME).values["model"]
    assert value == "calibrated 2026-01-05T10:00:00Z from commissioning.mcap (design design.yaml)"
    tight = replace(record, frequency_std_pct=(0.01,) * 6)
    service = MonitorService(replace(model, facility=replace(model.facility, calibration=tight)),
                             diagnosis=diagnosis_config("model"), localiser=localiser)
    assert service.diagnoser is not None
    assert service.diagnoser.config.model_uncertainty_pct == (CALIBRATED_MODEL_FLOOR_PCT,) * 6
    short = replace(record, frequency_std_pct=(0.05, 0.31))  # not one per mode of this model: the largest for all
    service = MonitorService(replace(model, facility=replace(model.facility, calibration=short)),
                             diagnosis=diagnosis_config("model"), localiser=localiser)
    assert service.diagnoser is not None
    assert service.diagnoser.config.model_uncertainty_pct == pytest.approx((0.31,) * 6)


def test_a_deviation_within_the_calibrated_models_own_sigma_is_no_finding(model: RigidBodyModel, localiser) -> None:
    """One window reads every mode 1.5 % high with a 0.3 % σ: against the design (exact) that is a WARN (beyond
    1 % and 4 σ); against a calibrated model known to 0.4 % per mode it is within 4 · hypot(0.3, 0.4) = 2 %."""
    (window,) = synthetic_windows(model, TIMES[:1], np.random.default_rng(3), frequency_std_pct=0.0, p_missing=0.0)
    window = replace(window, modes=tuple(replace(m, frequency_hz=m.frequency_hz * 1.015,
                                                 frequency_std_hz=m.frequency_hz * 0.003) for m in window.modes))
    record = CalibrationRecord("2026-01-05T10:00:00Z", "design.yaml", ("commissioning.mcap",),
                               frequency_std_pct=(0.4,) * 6)
    calibrated = replace(model, facility=replace(model.facility, calibration=record))
    levels = {}
    for name, m in (("design", model), ("calibrated", calibrated)):
        graded = MonitorService(m, localiser=localiser).grade(window)
        levels[name] = [s.level for s in graded.statuses if s.name.split(": ", 1)[-1].startswith("mode ")]
    assert levels["design"] == [Level.WARN] * 6
    assert levels["calibrated"] == [Level.OK] * 6


def test_per_mode_trust_that_cannot_be_put_in_the_references_order_falls_back_to_the_largest(
        model: RigidBodyModel, localiser) -> None:
    from isolation_monitor.core.monitor.diagnoser import Diagnoser, DiagnosisConfig

    d = Diagnoser(model, DiagnosisConfig(use_model_reference=True, model_uncertainty_pct=(0.3, 0.5)), localiser)
    ref = d.model_reference
    assert ref.frequency_std_hz == pytest.approx(ref.frequency_hz * 0.005)
