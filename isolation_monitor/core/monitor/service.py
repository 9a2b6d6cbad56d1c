"""The grading service both drivers run on each identified window: assessment, diagnosis, effectiveness, history.

`MonitorService.grade(window)` is the one chain `analyze` and the deviation_monitor node share (assess -> Diagnoser
-> the diagnosis status folded in -> the effectiveness status -> what to persist), so the two cannot grade a window
differently. Also here: the drivers' shared choices (which reference the diagnosis compares with, the false-alarm
rate, threshold values from NAME=VALUE text or from parameter values) and the `isolation_monitor: diagnosis`
status built from a `Diagnosis`. Pure core: no rclpy, no sqlite (the history is a `HistoryStore`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, Protocol

import numpy as np

from ...status_names import DIAGNOSIS_STATUS_NAME, EFFECTIVENESS_STATUS_NAME, ISOLATION_STATUS_NAME
from ..errors import ConfigError, IsolationMonitorError
from ..model.rigid_body import RigidBodyModel
from ..results import Level, Status, WindowResult
from .assess import Assessment, PredictedModes, Thresholds, assess, stale_statuses
from .diagnoser import Diagnoser, DiagnosisConfig
from .diagnosis import Diagnosis
from .effectiveness import EffectivenessTracker
from .interlock import ISOLATION_OK, InterlockState, not_ok
from .localise import Localiser
from .model_fit import calibrated_config, model_fit_diagnosis, with_model_value

REFERENCES = ("auto", "model", "baseline")
WAITING = "waiting for the first identified window"
# Against the model (no learnt shape scatter): a unit shape's σ per direction and the likelihood-ratio spans,
# measured as docs/diagnosis.md ("Integration", Reference) tells.
MODEL_REFERENCE_SHAPE_STD = 0.07
MODEL_REFERENCE_GLR_SPANS = (1, 2, 4, 8, 16, 24, 48, 96, 144)


class HistoryStore(Protocol):
    """Where graded windows persist (`io.history.History`): the service restores the diagnoser from it."""

    def add(self, window: WindowResult, diagnosis: Diagnosis | None = None) -> None: ...

    def windows(self, last: int | None = None, after_s: float | None = None) -> list[WindowResult]: ...

    def __len__(self) -> int: ...

    @property
    def baseline_after_s(self) -> float | None: ...

    def set_baseline_after(self, time_s: float) -> None: ...


@dataclass(frozen=True)
class HistoryRecord:
    """What the history keeps of a graded window: the window and the diagnosis made after it."""

    window: WindowResult
    diagnosis: Diagnosis | None


@dataclass(frozen=True)
class Graded:
    """One graded window: the assessment with every status (modes, sensors, diagnosis, effectiveness, isolation,
    in publication order), the diagnosis (None when not diagnosed), and what was stored in the history."""

    window: WindowResult
    assessment: Assessment
    diagnosis: Diagnosis | None
    record: HistoryRecord
    notes: tuple[str, ...] = ()  # one-line reports for the driver's log: not stored, diagnosis recalibrated

    @property
    def statuses(self) -> tuple[Status, ...]:
        return self.assessment.statuses

    @property
    def isolation_ok(self) -> bool:
        return self.assessment.isolation_ok

    @property
    def effectiveness(self) -> Status:
        return next(s for s in self.statuses if s.name == EFFECTIVENESS_STATUS_NAME)


# -- configuration shared by the drivers ---------------------------------------------------------------------------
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


THRESHOLD_NAMES = tuple(f.name for f in fields(Thresholds))


def _threshold_value(name: str, value: object) -> Any:
    """One threshold from a parameter value or text: a level name for missing_level, else a number."""
    if name == "missing_level":
        if isinstance(value, Level):
            return value
        if not isinstance(value, str) or value.strip().upper() not in ("OK", "WARN", "ERROR"):
            raise ConfigError(f"missing_level must be OK, WARN or ERROR, got {value!r}")
        return Level[value.strip().upper()]
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            raise ConfigError(f"{name} must be a number, got {value!r}") from None
    return value  # Thresholds checks the numbers


def thresholds_from(values: Mapping[str, object] | Iterable[str], *, option: str = "threshold") -> Thresholds:
    """Thresholds from parameter values (a mapping; keys that are no threshold are ignored, absent ones keep
    their defaults) or from NAME=VALUE texts (`analyze --threshold`, named `option` in errors), with the names of
    the deviation_monitor's parameters; ConfigError naming the bad one."""
    if isinstance(values, Mapping):
        return Thresholds(**{k: _threshold_value(k, v) for k, v in values.items() if k in THRESHOLD_NAMES})
    given: dict[str, Any] = {}
    for item in values:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in THRESHOLD_NAMES:
            raise ConfigError(f"{option} {item!r}: expected NAME=VALUE with NAME one of {', '.join(THRESHOLD_NAMES)}")
        try:
            given[name] = _threshold_value(name, text)
        except ConfigError:
            raise ConfigError(f"{option} {item!r}: {text!r} is not a valid value for {name}") from None
    return Thresholds(**given)


# -- the diagnosis as statuses -------------------------------------------------------------------------------------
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


def restore(diagnoser: Diagnoser, history: HistoryStore) -> int:
    """Replay enough stored windows to rebuild the diagnoser's baseline and charts (only those graded after the
    last re-baseline); returns how many."""
    cfg = diagnoser.config
    windows = history.windows(last=cfg.baseline.max_windows + cfg.baseline.lag_windows + cfg.max_windows,
                              after_s=history.baseline_after_s)
    for w in windows:
        diagnoser.observe(w)
    return len(windows)


# -- the service ---------------------------------------------------------------------------------------------------
class MonitorService:
    """Grades identified windows of one facility, window after window, for both drivers.

    `diagnosis`: the Diagnoser's settings (`diagnosis_config`), None for assessment only. `history`: where graded
    windows are stored, and what `restore()` resumes the diagnosis from. `hardware_id` of the statuses defaults to
    the facility name; `localiser` may be shared by services of the same model (it depends on the model only).
    """

    def __init__(self, model: RigidBodyModel, thresholds: Thresholds | None = None,
                 diagnosis: DiagnosisConfig | None = None, history: HistoryStore | None = None, *,
                 hardware_id: str | None = None, localiser: Localiser | None = None) -> None:
        self.model = model
        self.thresholds = thresholds or Thresholds()
        self.history = history
        ref = PredictedModes.from_model(model)
        self.reference = replace(ref, hardware_id=hardware_id) if hardware_id else ref
        self.effectiveness = EffectivenessTracker(model)
        self._localiser = localiser
        self.diagnoser: Diagnoser | None = None
        self.set_diagnosis(diagnosis)
        self.windows = 0  # graded so far
        self.last_end_s: float | None = None  # data time of the latest graded window's end
        self.statuses: tuple[Status, ...] = ()
        self.interlock: InterlockState = not_ok(WAITING)
        self.stale(WAITING)

    def set_diagnosis(self, config: DiagnosisConfig | None) -> None:
        """A fresh Diagnoser with these settings (None: no diagnosis), trusting a calibrated model to its fit
        (`model_fit.calibrated_config`); `restore()` resumes it from the history."""
        if config is None:
            self.diagnoser = None
            return
        config = calibrated_config(config, self.model.facility)
        self._localiser = self._localiser or Localiser(self.model, families=config.families)
        # the diagnosis pairs identified modes with the assessment's gates (core/modal.py)
        self.diagnoser = Diagnoser(self.model, replace(config, pairing=self.thresholds.pairing), self._localiser)

    def restore(self) -> int:
        """Resume the diagnosis from the history; how many stored windows were replayed (HistoryError when the
        history cannot be read: the diagnosis then starts afresh)."""
        if self.diagnoser is None or self.history is None:
            return 0
        diagnoser = self.diagnoser
        try:
            return restore(diagnoser, self.history)
        except BaseException:
            self.set_diagnosis(diagnoser.config)  # not half-restored
            raise

    def rebaseline(self) -> float:
        """Accept the present state as the new normal (after a repair or an intended change): the diagnosis learns
        its baseline anew from the windows graded from now on. Returns the data time it starts after (the latest
        graded window's end; -inf before any), recorded in the history so `restore()` replays only what follows.
        ConfigError when there is no learnt baseline to replace (no diagnosis, or it compares with the model)."""
        if self.diagnoser is None:
            raise ConfigError("no diagnosis is configured, so there is no baseline to re-learn")
        if self.diagnoser.config.use_model_reference:
            raise ConfigError("the diagnosis compares with the model (reference 'model'), not with a learnt "
                              "baseline: there is nothing to re-learn")
        after = self.last_end_s if self.last_end_s is not None else -math.inf
        if self.history is not None:
            self.history.set_baseline_after(after)  # first: a history that cannot record it changes nothing
        self.diagnoser.rebaseline()
        return after

    def set_hardware_id(self, hardware_id: str | None) -> None:
        """Statuses under another hardware_id (default: the facility name), from the next window on."""
        self.reference = replace(self.reference, hardware_id=hardware_id or self.model.facility.name)
        self.effectiveness = EffectivenessTracker(self.model)
        self.windows = 0
        self.stale(WAITING)

    def update_predicted(self, frequency_hz: np.ndarray, damping_ratio: np.ndarray,
                         sensor_shapes: np.ndarray) -> None:
        """New predicted modes to grade against (a payload change published by the model node); DataError when
        their count or sensor columns differ."""
        self.reference = self.reference.with_modes(frequency_hz, damping_ratio, sensor_shapes)

    def grade(self, window: WindowResult, sensor_shapes: np.ndarray | None = None) -> Graded:
        """Assess, diagnose, add the effectiveness status, and store one window. `sensor_shapes` (n_modes,
        3·n_sensors): the identified shapes at the sensors if already known (default: from the model's map).
        DataError (nothing changed) when the window does not fit the predicted modes."""
        assessment = assess(self.reference, window, self.thresholds, identified_sensor_shapes=sensor_shapes)
        notes = self._follow_step(window.step_s)
        diagnosis = None
        if self.diagnoser is not None:
            if self.diagnoser.config.pairing != self.thresholds.pairing:  # thresholds changed since
                self.diagnoser.config = replace(self.diagnoser.config, pairing=self.thresholds.pairing)
            diagnosis = self.diagnoser.update(window)
            against_model = self.diagnoser.config.use_model_reference or not self.diagnoser.baseline.ready
            diagnosis = model_fit_diagnosis(diagnosis, assessment, self.model.facility, self.thresholds, against_model)
            assessment = with_diagnosis(assessment, diagnosis)
        self.effectiveness.update(window)
        statuses = self.effectiveness.apply(assessment.statuses, self.reference.hardware_id)
        assessment = replace(assessment, statuses=with_model_value(statuses, self.model.facility,
                                                                   ISOLATION_STATUS_NAME))
        record = HistoryRecord(window, diagnosis)
        if self.history is not None:
            try:
                self.history.add(record.window, record.diagnosis)
            except IsolationMonitorError as exc:  # the grading stands; the driver reports it
                notes.append(f"window not stored in the history: {exc}")
        self.windows += 1
        self.last_end_s = window.end_s
        self.statuses = assessment.statuses
        iso = next(st for st in assessment.statuses if st.name == ISOLATION_STATUS_NAME)
        self.interlock = ISOLATION_OK if assessment.isolation_ok else not_ok(f"isolation {iso.level.name}: "
                                                                             f"{iso.message}")
        return Graded(window, assessment, diagnosis, record, tuple(notes))

    def _follow_step(self, step_s: float | None) -> list[str]:
        """The diagnosis' false-alarm limits count windows per day: calibrate them for the windows' own step when
        it is known and differs (a node told nothing of the identifier's window_s and overlap)."""
        d = self.diagnoser
        if d is None or step_s is None or not step_s > 0 or step_s == d.config.trend.window_step_s:
            return []
        self.set_diagnosis(replace(d.config, trend=replace(d.config.trend, window_step_s=float(step_s))))
        note = f"diagnosis calibrated for the windows' step of {step_s:g} s (was {d.config.trend.window_step_s:g} s)"
        try:
            n = self.restore()
        except IsolationMonitorError as exc:
            return [f"{note}; it starts afresh: {exc}"]
        return [f"{note}; resumed from {n} stored windows" if self.history is not None else note]

    def stale(self, reason: str) -> tuple[Status, ...]:
        """Every status at STALE with `reason` (no window for too long), keeping the last values; the effectiveness
        status goes STALE only once a window was graded (before, it states the prediction)."""
        self.interlock = not_ok(reason)
        statuses = stale_statuses(self.reference, reason, self.statuses)
        if self.diagnoser is not None:
            statuses = with_stale_diagnosis(statuses, reason, self.statuses)
        statuses = self.effectiveness.apply(statuses, self.reference.hardware_id,
                                            stale=reason if self.windows else None)
        self.statuses = with_model_value(statuses, self.model.facility, ISOLATION_STATUS_NAME)
        return self.statuses
