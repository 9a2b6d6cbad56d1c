"""How both drivers (the deviation_monitor node and `analyze`) configure a `Diagnoser` and report its diagnosis.

One place for the choices the drivers share: which reference the diagnosis compares with, the false-alarm rate,
and the `isolation_monitor: diagnosis` status (stable name, key-values with units) built from a `Diagnosis`.
"""

from __future__ import annotations

import math
from dataclasses import replace

from ...status_names import DIAGNOSIS_STATUS_NAME
from ..errors import ConfigError
from ..results import Level, Status
from .assess import Assessment
from .diagnoser import DiagnosisConfig
from .diagnosis import Diagnosis

REFERENCES = ("auto", "model", "baseline")
# Against the model (no learnt baseline, so no measured shape scatter to whiten with, see core/monitor/trend.py
# shape_metric) a window's unit sensor-point shape is taken as this uncertain per direction, isotropically, and the
# likelihood-ratio detector (frequencies and shapes) runs over these spans at its nominal limit. Measured with
# Simulator -> ModalPipeline at 25 Hz, 600 s / 50 % windows: 73 healthy windows (two 3-h seeds and the bundled
# bag) and the 3 sensor-fault windows gave no structural diagnosis; S07 kz x 0.75 was named (-26.6 %) in 8 of 11
# windows of 1 h, the bundled S07 kz x 0.5 bag in all 3 windows (2 as S07), a 20 % x bridge in its only window.
# With 0.05 the bundled healthy bag's ratio reached 37 (limit 32.5, a false WARN); with 0.07 at most 19.
MODEL_REFERENCE_SHAPE_STD = 0.07
MODEL_REFERENCE_GLR_SPANS = (1, 2, 4, 8, 16, 24, 48, 96, 144)


def diagnosis_config(reference: str = "baseline", *, false_alarm_days: float = 365.0,
                     window_step_s: float = 300.0, expected_windows: int | None = None) -> DiagnosisConfig:
    """The drivers' DiagnosisConfig. `reference`: 'baseline' (learnt from the data, for long or continuous
    monitoring), 'model' (the model itself, for short recordings or a validated model) or 'auto' (the model
    unless `expected_windows` are enough for the baseline to be learnt)."""
    if reference not in REFERENCES:
        raise ConfigError(f"reference must be one of {', '.join(REFERENCES)}, got {reference!r}")
    if not (isinstance(false_alarm_days, int | float) and math.isfinite(false_alarm_days) and false_alarm_days > 0):
        raise ConfigError(f"false_alarm_days (--false-alarm-days) must be a finite number of days > 0, got "
                          f"{false_alarm_days!r}")
    base = DiagnosisConfig()
    if reference == "auto":
        short = expected_windows is not None and expected_windows < base.baseline.min_windows
        reference = "model" if short else "baseline"
    trend = replace(base.trend, false_alarm_days=float(false_alarm_days), window_step_s=float(window_step_s))
    if reference == "model":
        return replace(base, trend=trend, use_model_reference=True, shape_std=MODEL_REFERENCE_SHAPE_STD,
                       glr_spans=MODEL_REFERENCE_GLR_SPANS)
    return replace(base, trend=trend)


def _num(x: float | None, spec: str) -> str:
    return "" if x is None or not math.isfinite(x) else format(x, spec)


def diagnosis_status(diagnosis: Diagnosis, hardware_id: str) -> Status:
    """The diagnosis as one status: level and message from the diagnosis, the most likely change in the values."""
    d = diagnosis
    top = d.supports[0] if d.supports else d.payload
    values = {"kind": d.kind, "reference": d.reference, "isolation_ok": str(d.isolation_ok).lower(),
              "windows combined": str(d.n_windows), "residual (chi2/dof)": _num(d.residual, ".3g"),
              "max frequency (Hz)": _num(d.max_frequency_hz, ".4f"),
              "worst transmissibility (dB)": _num(d.transmissibility_worst_db, ".1f"),
              "where": top.name if top else "", "axis": top.axis if top else "",
              "change (%)": _num(top.change_pct, "+.1f") if top else "",
              "change 95 % low (%)": _num(top.interval_pct[0], "+.1f") if top else "",
              "change 95 % high (%)": _num(top.interval_pct[1], "+.1f") if top else "",
              "probability": _num(top.probability, ".2f") if top else "",
              "next most likely": ", ".join(s.name for s in d.supports[1:3]),
              "sensors": ", ".join(s.name for s in d.sensors)}
    return Status(DIAGNOSIS_STATUS_NAME, d.level, d.message, hardware_id, values)


def with_diagnosis(assessment: Assessment, diagnosis: Diagnosis) -> Assessment:
    """The window's assessment with the diagnosis folded in: its status just before the isolation status, which
    turns ERROR (and `isolation_ok` false) when the diagnosis says the isolation is not OK (a bridge, a crossed
    frequency limit, an ERROR)."""
    *rest, iso = assessment.statuses
    status = diagnosis_status(diagnosis, iso.hardware_id)
    ok = assessment.isolation_ok and diagnosis.isolation_ok
    if not diagnosis.isolation_ok and iso.level < Level.ERROR:
        iso = replace(iso, level=Level.ERROR, message=f"{iso.message}; diagnosis: {diagnosis.message}")
    return replace(assessment, statuses=(*rest, status, iso), isolation_ok=ok)


def with_stale_diagnosis(statuses: tuple[Status, ...], reason: str,
                         previous: tuple[Status, ...] = ()) -> tuple[Status, ...]:
    """`statuses` (from `assess.stale_statuses`) with the diagnosis status at STALE before the isolation status,
    keeping its last values so a display still shows them."""
    old = next((s for s in previous if s.name == DIAGNOSIS_STATUS_NAME), None)
    *rest, iso = statuses
    stale = Status(DIAGNOSIS_STATUS_NAME, Level.STALE, reason, iso.hardware_id, dict(old.values) if old else {})
    return (*rest, stale, iso)
