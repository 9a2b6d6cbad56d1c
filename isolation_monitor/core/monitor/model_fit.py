"""What the grading service says about the model itself: design or calibrated, how far it is trusted, and when it
plainly does not fit the facility (several modes off with their shapes as predicted: the block differs from its
drawings, which no support or payload diagnosis should be made of). docs/calibrate.md ("Monitoring with it")."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..model.facility import Facility
from ..results import Level, Status
from .assess import Assessment, Thresholds, frequency_level
from .diagnoser import DiagnosisConfig
from .diagnosis import Diagnosis

# A calibrated model is trusted to its fit's 1-σ, mode by mode, but never better than this (twice the identification
# bias the pooling floors at, core/monitor/pooling.py). Measured (bench_calibrate, 8 blocks, per-mode σ): 3 h of
# healthy data graded against each calibrated file gave no WARN/ERROR window in 280, and a 30 % support loss was
# named top-1 after 1 h in 7 of 8 (the miss: the fit was 0.9 % off on the mode the loss moved, within its σ 0.5 %).
CALIBRATED_MODEL_FLOOR_PCT = 0.2
MIN_MODES_OFF = 3  # "several modes": at least this many, and at least half of those paired
MODEL_VALUE = "model"  # key of the isolation status' value saying which model it grades against
REPLACED_KINDS = ("none", "support", "payload")  # a bridge, a sensor fault or a crossed limit is always reported
# A support or payload change whose fit leaves χ²/dof below this explains the data: it is reported as found. On
# synthetic windows of the reference, single-support changes (-50 … -80 %) fitted to 0.34-0.38; the as-built
# state (springs 20 % softer horizontally, 4 % vertically) to 3.2 with its best one-parameter change.
SINGLE_CHANGE_FIT = 1.5


def calibrated_std_pct(facility: Facility, n_modes: int) -> tuple[float, ...] | None:
    """How far a calibrated model is trusted, per damped mode (in their order): its fit's frequency 1-σ in %, each
    at least `CALIBRATED_MODEL_FLOOR_PCT`; the largest of them for all modes when the record does not have one
    per mode of the model (`n_modes`); None for a design model."""
    record = facility.calibration
    if record is None or not record.frequency_std_pct:
        return None
    pct = tuple(max(CALIBRATED_MODEL_FLOOR_PCT, float(x)) for x in record.frequency_std_pct)
    return pct if len(pct) == n_modes else (max(pct),) * n_modes


def calibrated_config(config: DiagnosisConfig, facility: Facility, n_modes: int) -> DiagnosisConfig:
    """The diagnosis' trust in the model: a calibrated one's `calibrated_std_pct` instead of the generic
    `model_uncertainty_pct` of a design model."""
    pct = calibrated_std_pct(facility, n_modes)
    return config if pct is None else replace(config, model_uncertainty_pct=pct)


def describe(facility: Facility) -> str:
    """'design' or 'calibrated 2026-01-05T10:00:00Z from a.mcap (design d.yaml)': the value of the 'model' key."""
    return "design" if facility.calibration is None else facility.calibration.describe()


def global_mismatch(assessment: Assessment, thresholds: Thresholds) -> tuple[int, int, float, float, float] | None:
    """(modes off, modes paired, smallest and largest deviation %, median MAC) when the mismatch looks global:
    at least `MIN_MODES_OFF` and half the paired modes off in frequency (beyond the warning limit and their own
    σ) while the shapes still match (median MAC at least the warning limit); else None."""
    paired = [m for m in assessment.matches if m.identified is not None]
    off = [m for m in paired if frequency_level(m, thresholds) > Level.OK]
    if len(off) < max(MIN_MODES_OFF, math.ceil(len(paired) / 2)):
        return None
    mac = float(np.median([m.mac for m in paired]))
    if not mac >= thresholds.mac_warn:
        return None
    dev = [m.deviation_pct for m in off]
    return len(off), len(paired), min(dev), max(dev), mac


def model_fit_diagnosis(diagnosis: Diagnosis, assessment: Assessment, facility: Facility, thresholds: Thresholds,
                        against_model: bool) -> Diagnosis:
    """The diagnosis, or, while it compares with the model (`against_model`: no learnt baseline yet), the
    mismatch looks global and no single change found explains it (`SINGLE_CHANGE_FIT`), a plain 'the model does
    not fit this facility' with the calibrate command to run."""
    if not against_model or diagnosis.kind not in REPLACED_KINDS:
        return diagnosis
    if diagnosis.kind != "none" and diagnosis.residual <= SINGLE_CHANGE_FIT:
        return diagnosis  # one support or payload change explains the data
    found = global_mismatch(assessment, thresholds)
    if found is None:
        return diagnosis
    n_off, n_paired, lo, hi, mac = found
    what = "design model" if facility.calibration is None else "calibrated model"
    message = (f"the {what} does not fit this facility: {n_off} of {n_paired} modes are off ({lo:+.1f} … "
               f"{hi:+.1f} %) while their shapes match (median MAC {mac:.2f}) and no single support or payload "
               f"change explains them, so the block differs from its model; calibrate it on a healthy recording: "
               f"isolation-monitor calibrate RECORDING --facility {facility.source} --out ASBUILT.yaml, then monitor "
               f"with ASBUILT.yaml")
    # no support is blamed, so none trips the interlock; a crossed frequency limit still does (and so do the mode
    # statuses, which keep comparing with the model)
    return replace(diagnosis, kind="model", level=Level.WARN, message=message, supports=(), payload=None,
                   isolation_ok=diagnosis.frequency_limit_ok)


def with_model_value(statuses: tuple[Status, ...], facility: Facility, name: str) -> tuple[Status, ...]:
    """`statuses` with the status called `name` (the isolation status) saying which model it grades against."""
    value = describe(facility)
    return tuple(replace(s, values={**s.values, MODEL_VALUE: value}) if s.name == name else s for s in statuses)
