"""The grading service both drivers run on each identified window: assessment, diagnosis, effectiveness, history.

`MonitorService.grade(window)` is the one chain `analyze` and the deviation_monitor node share (assess -> Diagnoser
-> the diagnosis status folded in -> the effectiveness status -> what to persist), so the two cannot grade a window
differently. Also here: the drivers' shared choices (which reference the diagnosis compares with, the false-alarm
rate, threshold values from NAME=VALUE text or from parameter values) and the `deviation_monitor: diagnosis`
status built from a `Diagnosis`. Pure core: no rclpy, no sqlite (the history is a `HistoryStore`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, Protocol

import numpy as np

from ...status_names import DIAGNOSIS_STATUS_NAME, EFFECTIVENESS_STATUS_NAME, ISOLATION_STATUS_NAME, MODE_STATUS_PREFIX
from ..errors import ConfigError, IsolationMonitorError
from ..model.facility import Facility
from ..model.rigid_body import RigidBodyModel
from ..results import Level, Status, WindowResult, independent_run, window_step
from .assess import (
    Assessment,
    PredictedModes,
    Thresholds,
    assess,
    frequency_level,
    pairing_range,
    stale_statuses,
)
from .coherence import OneChange, one_change
from .diagnoser import Diagnoser, DiagnosisConfig
from .diagnosis import Diagnosis
from .effectiveness import EffectivenessTracker
from .interlock_rule import ISOLATION_OK, ErrorConfirmation, InterlockState, not_ok
from .localise import Localiser
from .model_fit import calibrated_config, calibrated_std_pct, model_fit_diagnosis, with_model_value

REFERENCES = ("auto", "model", "baseline")
WAITING = "waiting for the first identified window"
# Against the model (no learnt shape scatter): a unit shape's σ per direction and the likelihood-ratio spans,
# measured as docs/diagnosis.md ("Integration", Reference) tells.
MODEL_REFERENCE_SHAPE_STD = 0.07
MODEL_REFERENCE_GLR_SPANS = (1, 2, 4, 8, 16, 24, 48, 96, 144)


Series = tuple[str, str]  # a history series: (facility digest, pipeline id)


class HistoryStore(Protocol):
    """Where graded windows persist (`io.history.History`, a set of windows per series): the service resumes the
    diagnoser from the windows of its series before the window it grades."""

    def add(self, window: WindowResult, diagnosis: Diagnosis | None = None,
            series: Series = ("", "")) -> str | None: ...

    def windows(self, last: int | None = None, after_s: float | None = None, *, series: Series | None = None,
                before_s: float | None = None) -> list[WindowResult]: ...

    def holds(self, window: WindowResult, series: Series) -> bool | None: ...

    def latest_series(self, facility_digest: str) -> Series | None: ...

    def count(self, series: Series, before_s: float | None = None) -> int: ...

    def coverage(self, series: Series, start_s: float, end_s: float) -> float: ...

    def __len__(self) -> int: ...

    @property
    def baseline_after_s(self) -> float | None: ...

    def set_baseline_after(self, time_s: float) -> None: ...


def facility_digest(facility: Facility) -> str:
    """A short digest of a facility's content (every value; not the file it came from): the history's windows of
    a facility whose values changed (a calibration, an edit) start a new series instead of mixing."""
    def plain(x: object) -> object:
        if dataclasses.is_dataclass(x) and not isinstance(x, type):
            return {f.name: plain(getattr(x, f.name)) for f in fields(x) if f.name != "source"}
        if isinstance(x, np.ndarray):
            return [plain(v) for v in x.tolist()]
        if isinstance(x, list | tuple):
            return [plain(v) for v in x]
        if isinstance(x, float):
            return repr(x)
        return x

    text = json.dumps(plain(facility), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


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
    cannot_grade: str | None = None  # why the window could not be graded (its statuses STALE, isolation not OK)
    not_stored: str | None = None  # why the history did not take the window (the same data is already in it)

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
                       glr_spans=MODEL_REFERENCE_GLR_SPANS, glr_all_windows=True)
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
              "since (s)": _num(d.since_s, ".1f"), "one window suffices": str(d.coherent).lower(),
              "where": top.name if top else "", "axis": top.axis if top else "",
              "change (%)": _num(top.change_pct, "+.1f") if top else "",
              "change 95 % low (%)": _num(top.interval_pct[0], "+.1f") if top else "",
              "change 95 % high (%)": _num(top.interval_pct[1], "+.1f") if top else "",
              "probability": _num(top.stated_probability, ".2f") if top else "",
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


def cannot_grade(window: WindowResult, assessment: Assessment) -> str | None:
    """Why a window cannot support a verdict on the isolation (None: it can): no mode identified (the
    identification's own reason, e.g. too few usable samples), sensors that do not observe all six motions, or no
    identified mode that pairs with a predicted one. A mode above the frequency limit (a bridged isolation) is a
    finding, not a lack of data: such a window is graded."""
    iso = next(s for s in assessment.statuses if s.name == ISOLATION_STATUS_NAME)
    if iso.level >= Level.ERROR and not any(m.identified is not None for m in assessment.matches) and window.modes:
        return None  # a bridge (a certain mode above the limit) is an ERROR found in the data
    rejected = [n.removeprefix("rejected: ") for n in window.quality.notes if n.startswith("rejected: ")]
    if not window.modes:
        return "no mode identified" + (f" ({'; '.join(rejected)})" if rejected else "")
    if not window.quality.observable:
        return "the sensors in use do not observe all six rigid-body motions"
    if not any(m.identified is not None for m in assessment.matches):
        return f"none of the {len(window.modes)} identified modes matches a predicted mode"
    return None


def ungraded(assessment: Assessment, reason: str) -> Assessment:
    """The assessment of a window that cannot be graded: the mode statuses and the isolation status STALE with the
    reason (their values kept), the sensor statuses as assessed, and `isolation_ok` false (the interlock falls
    when the monitor cannot vouch for the isolation)."""
    out = []
    for s in assessment.statuses:
        if s.name.startswith(MODE_STATUS_PREFIX):
            s = replace(s, level=Level.STALE, message=f"cannot grade: {reason}")
        elif s.name == ISOLATION_STATUS_NAME:
            s = replace(s, level=Level.STALE, message=f"cannot grade this window: {reason}",
                        values={**s.values, "graded": "false"})
        out.append(s)
    return replace(assessment, statuses=tuple(out), isolation_ok=False)


def _not_diagnosed(diagnosis: Diagnosis, reason: str) -> Diagnosis:
    """The diagnosis after a window that cannot be graded: a sensor fault stands as found; anything else is
    STALE (the recent windows' verdict is kept in the message, it was not refreshed)."""
    if diagnosis.kind == "sensor":
        return diagnosis
    return replace(diagnosis, level=Level.STALE, isolation_ok=False,
                   message=f"not diagnosed: {reason} (the recent windows: {diagnosis.message})")


def replay_count(config: DiagnosisConfig) -> int:
    """How many of the newest stored windows rebuild a diagnoser's baseline and charts."""
    return config.baseline.max_windows + config.baseline.lag_windows + config.max_windows


def restore(diagnoser: Diagnoser, history: HistoryStore, series: Series | None = None,
            before_s: float | None = None) -> int:
    """Replay enough stored windows (of `series`, starting before `before_s`, if given; only those graded after the
    last re-baseline) to rebuild the diagnoser's baseline and charts; returns how many."""
    windows = history.windows(last=replay_count(diagnoser.config), after_s=history.baseline_after_s, series=series,
                              before_s=before_s)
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
        # a calibrated model's predictions carry their fit's σ: a deviation within it is no finding (assessment)
        # bounded: a candidate beyond what a physical change of the block can reach is never paired (issue 21)
        ref = PredictedModes.from_model(model, bounded=True)
        trust = calibrated_std_pct(model.facility, ref.frequency_hz.size)
        ref = ref if trust is None else replace(ref, frequency_std_pct=np.array(trust))
        self.reference = replace(ref, hardware_id=hardware_id) if hardware_id else ref
        self.effectiveness = EffectivenessTracker(model)
        self.facility_digest = facility_digest(model.facility)
        self._localiser = localiser
        self.diagnoser: Diagnoser | None = None
        self._series: Series | None = None  # the history series the diagnoser was resumed from
        self._resumed_to = -math.inf  # start of the newest window replayed into it
        self._checked = True  # the window after a restore was checked against what was replayed
        self.restored = 0  # windows replayed into the diagnoser (for the run's summary)
        self.history_added = self.history_known = 0  # windows stored, and not stored (already in the history)
        self.history_failed: list[str] = []  # why windows could not be stored (a failed write, other content)
        self._pending: list[str] = []  # notes for the next graded window
        self._diagnosed_to: float | None = None  # start of the newest window the diagnoser has seen
        self._last_diagnosis: Diagnosis | None = None  # what it said then
        # start of the last window whose assessment saw a change (for the next window's diagnosis verdict)
        self._change_seen_start: float | None = None
        self.set_diagnosis(diagnosis)
        self.windows = 0  # graded so far
        # a mode ERROR stands only with a real change's evidence: persistence, or one window's coherent change
        self.confirmation = ErrorConfirmation(explain=self._one_change)
        self.last_end_s: float | None = None  # data time of the latest graded window's end
        self.statuses: tuple[Status, ...] = ()
        self.interlock: InterlockState = not_ok(WAITING)
        self.stale(WAITING)

    def _one_change(self, window: WindowResult, ref: PredictedModes, thresholds: Thresholds) -> OneChange | None:
        """The one harmful change of the model family that explains this window's gross shift, if any (the
        localiser is built on first need when no diagnosis made one)."""
        if self._localiser is None:
            self._localiser = Localiser(self.model)
        return one_change(window, ref, thresholds, self._localiser)

    def set_diagnosis(self, config: DiagnosisConfig | None) -> None:
        """A fresh Diagnoser with these settings (None: no diagnosis), trusting a calibrated model to its fit
        (`model_fit.calibrated_config`); `restore()` resumes it from the history."""
        self._diagnosed_to, self._last_diagnosis = None, None
        if config is None:
            self.diagnoser = None
            return
        config = calibrated_config(config, self.model.facility, self.reference.frequency_hz.size)
        self._localiser = self._localiser or Localiser(self.model, families=config.families)
        # the diagnosis pairs identified modes with the assessment's gates (core/modal.py) and physical reach
        self.diagnoser = Diagnoser(self.model, replace(config, pairing=self.thresholds.pairing), self._localiser,
                                   pair_range_hz=pairing_range(self.reference, self.thresholds))

    def restore(self, series: Series | None = None, before_s: float | None = None) -> int:
        """Resume the diagnosis from the history: from the windows of `series` (default: this facility's series
        that was added to last) starting before `before_s` (default: all); how many stored windows were replayed
        (HistoryError when the history cannot be read: the diagnosis then starts afresh). The first window graded
        after it resumes again from the windows before it if it is not newer than those replayed (the same
        recording again) or belongs to another series (other settings)."""
        if self.diagnoser is None or self.history is None:
            return 0
        diagnoser = self.diagnoser
        self.set_diagnosis(diagnoser.config)
        try:
            series = series or self.history.latest_series(self.facility_digest)
            windows = [] if series is None else self.history.windows(
                last=replay_count(diagnoser.config), after_s=self.history.baseline_after_s, series=series,
                before_s=before_s)
            for w in windows:
                self.diagnoser.observe(w)
        except BaseException:
            self.set_diagnosis(diagnoser.config)  # not half-restored
            raise
        self._series, self._checked, self.restored = series, False, len(windows)
        self._diagnosed_to = windows[-1].start_s if windows else None
        self._resumed_to = windows[-1].start_s if windows else -math.inf
        others = len(self.history) - (self.history.count(series) if series is not None else 0)
        if not windows and others:
            self._pending.append(f"a new baseline starts: the history's {others} windows were made with other "
                                 f"facility values or identification settings and are not mixed with these")
        return len(windows)

    def _resume_for(self, window: WindowResult) -> list[str]:
        """Resume the diagnosis for `window` when needed: its series differs from the one resumed (first window,
        changed settings or facility values), or it is not newer than the windows replayed. Notes for the log."""
        if self.diagnoser is None or self.history is None:
            return []
        series = (self.facility_digest, window.pipeline_id)
        step = window_step(window)
        known = self._series == series and (self._checked or window.start_s >= self._resumed_to + 0.5 * step)
        self._checked = True
        if known:
            return []
        try:
            n = self.restore(series, before_s=window.start_s - 0.5 * step)
        except IsolationMonitorError as exc:
            self._series, self._checked = series, True
            return [f"diagnosis starts afresh: {exc}"]
        self._checked = True
        notes = []
        if n:
            notes.append(f"diagnosis resumed from the {n} stored windows before {window.start_s:.3f} s")
        elif self.history.count(series):
            notes.append(f"diagnosis starts afresh: the history holds no window of this facility and settings "
                         f"before {window.start_s:.3f} s (the recording is older than those stored, or already in)")
        return notes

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
        assessment = self.confirmation.apply(assessment, window, self.reference, self.thresholds, window_step(window))
        notes = self._follow_step(window.step_s)
        notes += self._resume_for(window)
        notes, self._pending = self._pending + notes, []
        reason = cannot_grade(window, assessment)
        diagnosis = None
        if self.diagnoser is not None:
            if self.diagnoser.config.pairing != self.thresholds.pairing:  # thresholds changed since
                self.diagnoser.config = replace(self.diagnoser.config, pairing=self.thresholds.pairing)
            step = window_step(window)
            if self._diagnosed_to is not None and window.start_s < self._diagnosed_to + 0.5 * step \
                    and self._last_diagnosis is not None:
                # the same data again (a re-sent window) or stamps gone back: counted once, never twice
                diagnosis = self._last_diagnosis
                notes.append(f"window {window.start_s:.3f} s does not follow the last diagnosed one "
                             f"({self._diagnosed_to:.3f} s): graded, not diagnosed again")
            else:
                diagnosis = self.diagnoser.update(window)
                against_model = self.diagnoser.config.use_model_reference or not self.diagnoser.baseline.ready
                diagnosis = model_fit_diagnosis(diagnosis, assessment, self.model.facility, self.thresholds,
                                                against_model)
                diagnosis = self._confirm_diagnosis(diagnosis, assessment, window)
                self._diagnosed_to, self._last_diagnosis = window.start_s, diagnosis
            if reason is not None:
                diagnosis = _not_diagnosed(diagnosis, reason)
            assessment = with_diagnosis(assessment, diagnosis)
        if reason is not None:
            assessment = ungraded(assessment, reason)
        self.effectiveness.update(window)
        statuses = self.effectiveness.apply(assessment.statuses, self.reference.hardware_id)
        assessment = replace(assessment, statuses=with_model_value(statuses, self.model.facility,
                                                                   ISOLATION_STATUS_NAME))
        record = HistoryRecord(window, diagnosis)
        known = None
        if self.history is not None:
            try:
                known = self.history.add(record.window, record.diagnosis, (self.facility_digest, window.pipeline_id))
            except IsolationMonitorError as exc:  # the grading stands; the driver reports it
                notes.append(f"window not stored in the history: {exc}")
                self.history_failed.append(str(exc))
            else:
                if known:
                    self.history_known += 1
                else:
                    self.history_added += 1
        self.windows += 1
        self.last_end_s = window.end_s
        self.statuses = assessment.statuses
        iso = next(st for st in assessment.statuses if st.name == ISOLATION_STATUS_NAME)
        self.interlock = ISOLATION_OK if assessment.isolation_ok else not_ok(f"isolation {iso.level.name}: "
                                                                             f"{iso.message}")
        return Graded(window, assessment, diagnosis, record, tuple(notes), reason, known)

    def _confirm_diagnosis(self, diagnosis: Diagnosis, assessment: Assessment, window: WindowResult) -> Diagnosis:
        """A diagnosis that says the isolation is not OK from one window alone (a gross window, `n_windows` 1, or
        windows that overlap and span less than two window lengths) stands, like a mode ERROR, only with a real
        change's evidence (issue 21): the previous overlapping window's assessment saw a change too (a mode's
        frequency off beyond its warning limit and noise, or one coherent change; not that window's own diagnosis,
        whose windows this verdict shares: one outlier window in two overlapping spans read as two windows of
        evidence and tripped a healthy close-damped block, bench_soak), this window has one coherent change
        (against the model: the assessment's `coherence`; against the learnt baseline: `Diagnosis.coherent`), or a
        mode lies above the frequency limit. Otherwise it is WARN, "not confirmed", and the next window decides."""
        raw_alarm = not diagnosis.isolation_ok and diagnosis.kind != "sensor"
        step = window_step(window)
        follows = self._change_seen_start is not None and \
            0 < window.start_s - self._change_seen_start <= self.confirmation.rule.follow_steps * step
        iso = next(s for s in assessment.statuses if s.name == ISOLATION_STATUS_NAME)
        one_change_seen = "one change" in iso.values
        # this window's assessment saw a change (for the next one to lean on)
        seen = one_change_seen or any(
            m.identified is not None and frequency_level(m, self.thresholds) > Level.OK for m in assessment.matches)
        self._change_seen_start = float(window.start_s) if seen else None
        # the data the verdict rests on: windows that overlap are one piece of evidence until they span two
        # window lengths (3 windows at 50 % overlap); on two overlapping windows a healthy close-damped block's
        # likelihood ratio crossed its limit once in 479 windows (bench_soak), a spurious pole in both read as a
        # bridge (issue 21)
        alone = diagnosis.n_windows >= independent_run(window)
        if not raw_alarm or alone or not diagnosis.frequency_limit_ok or follows or one_change_seen \
                or diagnosis.coherent:
            return diagnosis
        what = "one window" if diagnosis.n_windows <= 1 else f"{diagnosis.n_windows} overlapping windows"
        return replace(diagnosis, level=Level.WARN, isolation_ok=True,
                       message=f"{diagnosis.message}; not confirmed: {what} (the next overlapping window decides)")

    def _follow_step(self, step_s: float | None) -> list[str]:
        """The diagnosis' false-alarm limits count windows per day: calibrate them for the windows' own step when
        it is known and differs (a node told nothing of the identifier's window_s and overlap)."""
        d = self.diagnoser
        if d is None or step_s is None or not step_s > 0 or step_s == d.config.trend.window_step_s:
            return []
        self.set_diagnosis(replace(d.config, trend=replace(d.config.trend, window_step_s=float(step_s))))
        self._series = None  # resumed again for this window (`_resume_for`)
        return [f"diagnosis calibrated for the windows' step of {step_s:g} s (was {d.config.trend.window_step_s:g} s)"]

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
