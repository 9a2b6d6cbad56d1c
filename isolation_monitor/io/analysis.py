"""What `analyze` produced and how it is shown: the run record, the --json document, the text tables.

The windows of the document are graded window documents of the one window schema (io/schema.py); the summary
statistics are core/monitor/summary.py's.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any

from ..core.model.rigid_body import RigidBodyModel
from ..core.monitor.assess import Thresholds
from ..core.monitor.diagnoser import DiagnosisConfig
from ..core.monitor.diagnosis import Diagnosis
from ..core.monitor.effectiveness import effectiveness_summary
from ..core.monitor.service import Graded
from ..core.monitor.summary import GradingSummary, Record, isolation_level, mode_level, paired, summarise
from ..core.oma.stream import DROP_REASONS, StreamCounts
from ..core.results import Level
from ..core.timebase import stamp_text
from ..status_names import ISOLATION_STATUS_NAME
from .schema import graded_to_dict

if TYPE_CHECKING:
    from .archive import Recording


@dataclass
class RecordingResult:
    """One recording of an analysis (bags that continue each other): where its data lie, how reading and
    identification went (filled in by whoever identified it: this process or a worker), and its graded windows
    (`Analysis.records[first_window:first_window + windows]`)."""

    name: str
    bags: tuple[str, ...]
    first_stamp_s: float = math.nan
    last_stamp_s: float = math.nan
    storage: str = ""
    sample_rate_hz: float = math.nan
    duration_s: float = math.nan
    offset_ns: int = 0
    messages: int = 0  # sensor messages read
    stream: StreamCounts | None = None
    error: str | None = None  # what stopped it (the windows before are kept)
    first_window: int = 0
    windows: int = 0
    worker: str | None = None  # host:pid of the worker process that identified it (None: this process)
    wall_s: float = math.nan  # identification in the worker
    cpu_s: float = math.nan
    peak_rss_mb: float = math.nan  # the worker's peak resident memory so far
    notes: list[str] = field(default_factory=list)  # what reading it found odd but lost nothing over

    @classmethod
    def of(cls, recording: Recording) -> RecordingResult:
        return cls(recording.name, tuple(str(p) for p in recording.paths), recording.first_s, recording.last_s)

    def records(self, analysis: Analysis) -> list[Record]:
        return analysis.records[self.first_window:self.first_window + self.windows]

    def to_dict(self, analysis: Analysis) -> dict[str, Any]:
        """The --json "recordings" entry: the recording, its windows' worst isolation level and how it went."""
        records = self.records(analysis)
        out: dict[str, Any] = {
            "name": self.name, "bags": list(self.bags), "first_stamp_s": _num(self.first_stamp_s),
            "last_stamp_s": _num(self.last_stamp_s), "duration_s": _num(self.duration_s), "storage": self.storage,
            "sample_rate_hz": _num(self.sample_rate_hz), "messages_read": self.messages, "windows": self.windows,
            "status": recording_level(records).name,
            "isolation_ok_windows": sum(bool(a.isolation_ok) for _, a in records),
            "complete": self.error is None, "error": self.error}
        if self.worker is not None:
            out["identification"] = {"worker": self.worker, "wall_s": _num(self.wall_s), "cpu_s": _num(self.cpu_s),
                                     "peak_rss_mb": _num(self.peak_rss_mb)}
        return out


def recording_level(records: Sequence[Record]) -> Level:
    """The worst isolation level of a recording's windows (STALE without any)."""
    return max((isolation_level(a) for _, a in records), default=Level.STALE)


def _add_counts(a: StreamCounts | None, b: StreamCounts | None) -> StreamCounts | None:
    """Two streams' counts together (the archive's)."""
    if a is None or b is None:
        return a or b
    dropped: Counter[tuple[str, str]] = Counter()
    missing: Counter[str] = Counter()
    for s, r, n in (*a.samples_dropped, *b.samples_dropped):
        dropped[s, r] += n
    for s, n in (*a.missing_samples, *b.missing_samples):
        missing[s] += n
    keyed = {"samples_dropped": tuple((s, r, n) for (s, r), n in dropped.items()),
             "missing_samples": tuple(missing.items())}
    return StreamCounts(**{f.name: keyed[f.name] if f.name in keyed else getattr(a, f.name) + getattr(b, f.name)
                           for f in fields(StreamCounts)})


@dataclass
class Analysis:
    """What an analysis produced so far (kept when it stops early)."""

    facility: str
    bag: str
    records: list[Record] = field(default_factory=list)
    sample_rate_hz: float = float("nan")
    duration_s: float = float("nan")
    storage: str = ""
    messages: int = 0
    first_stamp_s: float = 0.0
    error: str | None = None
    shown: Record | None = None  # the window the report details, with stabilisation
    diagnoses: list[Diagnosis] = field(default_factory=list)  # one per record (empty: not diagnosed)
    restored_windows: int = 0  # windows replayed from --history before this recording
    history_added: int = 0  # windows stored in --history
    history_known: int = 0  # windows not stored: the same data was already in --history
    history_failed: list[str] = field(default_factory=list)  # why windows could not be stored in --history
    stream: StreamCounts | None = None  # what the stream did with the samples
    warnings: list[str] = field(default_factory=list)  # what the bag reader found odd but lost nothing over
    recordings: list[RecordingResult] = field(default_factory=list)  # in time order, as graded
    skipped_bags: list[tuple[str, str]] = field(default_factory=list)  # (bag, why) of bags that could not be read
    planned: int = 0  # recordings found (in `recordings` once graded, or in `in_history`)
    in_history: list[RecordingResult] = field(default_factory=list)  # skipped: --history holds them whole
    thresholds: Thresholds | None = None  # what the windows were graded with
    diagnosis_config: DiagnosisConfig | None = None  # ... and diagnosed with (None: not diagnosed)
    facility_file: str = ""  # the facility file analysed against and its SHA-256 (hex)
    facility_sha256: str = ""

    def start_recording(self, recording: RecordingResult) -> None:
        """The windows kept from now on are `recording`'s."""
        recording.first_window = len(self.records)
        self.recordings.append(recording)

    def end_recording(self, recording: RecordingResult) -> None:
        """`recording` is done (or stopped): the run's totals include it."""
        recording.windows = len(self.records) - recording.first_window
        done = self.recordings
        self.storage = "+".join(sorted({s for r in done for s in r.storage.split("+") if s}))
        self.duration_s = sum(r.duration_s for r in done if math.isfinite(r.duration_s)) if done else math.nan
        self.messages = sum(r.messages for r in done)
        first = done[0]
        self.sample_rate_hz, self.first_stamp_s = first.sample_rate_hz, first.first_stamp_s
        self.stream = None
        for r in done:
            self.stream = _add_counts(self.stream, r.stream)
        archive = len(done) > 1 or self.planned > 1
        self.warnings = [f"{r.name}: {n}" if archive and not n.startswith(r.bags[0]) else n
                         for r in done for n in r.notes]

    def position(self, recording: RecordingResult) -> int:
        """`recording`'s place (from 1) among the `planned` ones in time order, counting those the history already
        held (a resumed run says 'recording 2/3' for the second night, not 'recording 1/3')."""
        before = sum(r.first_stamp_s < recording.first_stamp_s for r in self.in_history)
        return before + next((k + 1 for k, r in enumerate(self.recordings) if r is recording), len(self.recordings))

    @property
    def failed(self) -> list[tuple[str, str]]:
        """(bag or recording, why) of everything that could not be analysed whole, in time order."""
        return [*self.skipped_bags, *((r.name, r.error) for r in self.recordings if r.error is not None)]

    def keep(self, graded: Graded) -> None:
        """Record a graded window without its stabilisation data (memory stays small however long the bag), except
        for the one the report's single-window figures show: the window pairing most modes, the latest on ties."""
        record = (graded.window, graded.assessment)
        if self.shown is None or paired(record) >= paired(self.shown):
            self.shown = record
        self.records.append((replace(graded.window, stabilisation=None), graded.assessment))
        if graded.diagnosis is not None:
            self.diagnoses.append(graded.diagnosis)


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def summary_dict(result: Analysis, summary: GradingSummary) -> dict[str, Any]:
    """The --json "summary": the grading summary, then how the run went."""
    modes = [{**asdict(m), "worst_level": m.worst_level.name} for m in summary.modes]
    out: dict[str, Any] = {
        "windows": summary.windows, "status": summary.status.name,
        "isolation_ok_windows": summary.isolation_ok_windows, "isolation_ok": summary.isolation_ok, "modes": modes,
        "sample_rate_hz": _num(result.sample_rate_hz), "duration_s": _num(result.duration_s),
        "storage": result.storage, "messages_read": result.messages, "complete": result.error is None,
        "error": result.error, "warnings": result.warnings}
    out["ungraded_windows"] = summary.ungraded_windows
    if result.stream is not None:
        c = result.stream
        out.update(late_samples=c.late_samples, duplicate_samples=c.duplicate_samples, gaps=c.gaps,
                   stamp_jumps=c.jumps, clock_steps=c.clock_steps, dropped_rows=c.dropped_rows,
                   samples_dropped=[{"sensor": s, "reason": r, "samples": n} for s, r, n in c.samples_dropped],
                   samples_dropped_by_reason=c.dropped_by_reason(),
                   missing_samples={s: n for s, n in c.missing_samples},
                   data_complete=not (c.total_dropped or c.dropped_rows or c.clock_steps))
    if result.diagnoses:
        out.update(diagnosis_kinds=summary.diagnosis_kinds, diagnosis_reference=summary.diagnosis_reference,
                   history_windows_restored=result.restored_windows, history_windows_added=result.history_added,
                   history_windows_already=result.history_known)
    out.update(recordings=len(result.recordings), recordings_failed=sum(r.error is not None for r in result.recordings),
               recordings_found=result.planned, bags_skipped=len(result.skipped_bags),
               recordings_in_history=len(result.in_history))
    return out


def model_dict(model: RigidBodyModel) -> dict[str, Any]:
    """Which model the recording was graded against: its file, 'design' or 'calibrated', and from when."""
    rec = model.facility.calibration
    out: dict[str, Any] = {"source": model.facility.source, "kind": model.facility.model_kind}
    if rec is not None:
        out.update(calibrated=rec.date, design=rec.design, recordings=list(rec.recordings))
    return out


def document(result: Analysis, model: RigidBodyModel) -> dict[str, Any]:
    """The --json document: graded window documents (with their diagnosis when diagnosed, the last one also at the
    top), the summary, and the isolation effectiveness (predicted, and measured where there are floor sensors)."""
    h = model.sensor_map()
    diagnoses: list[Diagnosis | None] = list(result.diagnoses) or [None] * len(result.records)
    windows = [graded_to_dict(w, a, d, h) for (w, a), d in zip(result.records, diagnoses, strict=True)]
    doc = {"facility": result.facility, "model": model_dict(model), "bag": result.bag, "windows": windows,
           "summary": summary_dict(result, summarise(model, result.records, result.diagnoses)),
           "effectiveness": effectiveness_summary(model, [w for w, _ in result.records])}
    if result.diagnoses:
        doc["diagnosis"] = result.diagnoses[-1].to_dict()
    doc["recordings"] = [r.to_dict(result) for r in result.recordings]
    doc["skipped_bags"] = [{"bag": b, "error": why} for b, why in result.skipped_bags]
    doc["recordings_in_history"] = [{"name": r.name, "bags": list(r.bags), "first_stamp_s": _num(r.first_stamp_s),
                                     "last_stamp_s": _num(r.last_stamp_s), "windows_stored": r.windows}
                                    for r in result.in_history]
    return doc


# --- text ---------------------------------------------------------------------------------------------------------
def format_window(graded: Graded | Record, t0: float = 0.0) -> str:
    """The per-window table: one row per predicted mode; times in s from `t0` (the recording's first stamp)."""
    window, assessment = (graded.window, graded.assessment) if isinstance(graded, Graded) else graded
    tags = f"  [{', '.join(window.tags)}]" if window.tags else ""
    start, end = (round(x - t0, 1) + 0.0 for x in (window.start_s, window.end_s))  # no '-0.0'
    floor = f"   floor/block {window.isolation.band_db:.1f} dB" if window.isolation is not None else ""
    iso = next(s for s in assessment.statuses if s.name == ISOLATION_STATUS_NAME)
    verdict = "OK" if assessment.isolation_ok else f"CANNOT GRADE ({iso.message.split(': ', 1)[-1]})" \
        if iso.level == Level.STALE else "NOT OK"
    head = f"window {start:8.1f} - {end:8.1f} s   isolation {verdict}{floor}{tags}"
    lines = [head, f"  {'mode':<18} {'pred Hz':>8} {'ident Hz':>9} {'dev %':>7} {'MAC':>6} {'zeta %':>7}  status"]
    for m in assessment.matches:
        idm = m.identified
        f = f"{idm.frequency_hz:9.4f}" if idm else f"{'-':>9}"
        z = f"{100 * idm.damping_ratio:7.2f}" if idm else f"{'-':>7}"
        dev = f"{m.deviation_pct:+7.2f}" if idm else f"{'-':>7}"
        mac = f"{m.mac:6.3f}" if idm else f"{'-':>6}"
        lines.append(f"  {m.index} {m.label:<16} {m.predicted_hz:8.4f} {f} {dev} {mac} {z}  "
                     f"{mode_level(assessment, m.index).name}")
    if isinstance(graded, Graded) and graded.diagnosis is not None:
        lines.append(f"  {format_diagnosis(graded.diagnosis)}")
    return "\n".join(lines)


def format_recording(r: RecordingResult, index: int, total: int) -> str:
    """The line above a recording's windows in an archive: which, from when, how long."""
    length = r.last_stamp_s - r.first_stamp_s
    return f"recording {index}/{total}: {r.name}, from {stamp_text(r.first_stamp_s)}, {length:.1f} s"


def format_archive(result: Analysis) -> str:
    """The archive's lines of the summary: its recordings and span, and each one not analysed whole."""
    recs = result.recordings
    graded = [r for r in recs if r.windows]
    ok = sum(recording_level(r.records(result)) == Level.OK for r in graded)
    seen = [*recs, *result.in_history]
    span = (f"{stamp_text(min(r.first_stamp_s for r in seen))} to {stamp_text(max(r.last_stamp_s for r in seen))}"
            if seen else "none")
    hours = result.duration_s / 3600 if math.isfinite(result.duration_s) else 0.0
    lines = [f"archive: {len(recs)} recordings analysed, {span}, {hours:.1f} h of data, "
             f"{len(result.records)} windows; OK in {ok} of {len(graded)} recordings with windows"]
    if result.in_history:
        lines.append(f"  {len(result.in_history)} recordings already in the history, not analysed again")
    lines += [f"  not analysed whole: {named(name, why)}" for name, why in result.failed]
    return "\n".join(lines)


def named(name: str, why: str) -> str:
    """'bag: why', once: bag errors start with the bag already."""
    return why if why.startswith(name) else f"{name}: {why}"


def format_diagnosis(d: Diagnosis) -> str:
    """One line: the diagnosis' level, message and what it compared with."""
    return f"diagnosis: {d.level.name} {d.message} [against the {d.reference}, {d.n_windows} window(s)]"


def _fmt(x: float | None, spec: str, width: int) -> str:
    return format(x, spec) if x is not None else "-".rjust(width)


def format_summary(s: GradingSummary, facility: str, bag: str, diagnosis: Diagnosis | None = None) -> str:
    """The summary table: one row per predicted mode (medians over the windows), then the last diagnosis."""
    lines = [f"summary: {facility}, {bag}: {s.windows} windows, status {s.status.name}, isolation OK in "
             f"{s.isolation_ok_windows}/{s.windows}",
             f"  {'mode':<18} {'pred Hz':>8} {'ident Hz':>9} {'dev %':>7} {'MAC':>6} {'zeta %':>7} {'found':>6}  worst"]
    for m in s.modes:
        z = None if m.damping_ratio is None else 100 * m.damping_ratio
        lines.append(f"  {m.index} {m.label:<16} {m.predicted_hz:8.4f} {_fmt(m.identified_hz, '9.4f', 9)} "
                     f"{_fmt(m.deviation_pct, '+7.2f', 7)} {_fmt(m.mac, '6.3f', 6)} {_fmt(z, '7.2f', 7)} "
                     f"{m.windows_found:>6}  {m.worst_level.name}")
    if s.ungraded_windows:
        lines.append(f"  {s.ungraded_windows} of {s.windows} windows could not be graded (isolation not OK in them)")
    if diagnosis is not None:
        kinds = ", ".join(f"{k} {n}" for k, n in s.diagnosis_kinds.items())
        lines.append(format_diagnosis(diagnosis) + (f"; windows: {kinds}" if kinds else ""))
    return "\n".join(lines)


def format_history(result: Analysis, path: str) -> str:
    """One line on what --history did: windows replayed, added, and not added again."""
    line = (f"history {path}: diagnosis resumed from {result.restored_windows} stored windows; "
            f"{result.history_added} windows added")
    if result.history_known:
        line += (f", {result.history_known} not added (already in the history: the same facility, settings and "
                 f"data time)")
    return line


def format_data(counts: StreamCounts | None, fs: float) -> str:
    """One line on what the data lost before identification (empty when nothing): samples dropped or set missing
    per reason and sensor, rows dropped, jumps and steps of the stamps."""
    if counts is None:
        return ""
    parts = []
    by_reason: dict[str, list[str]] = {}
    for sensor, reason, n in counts.samples_dropped:
        by_reason.setdefault(reason, []).append(f"{sensor} {n}")
    for reason, items in by_reason.items():
        parts.append(f"{reason} ({', '.join(items)}): {DROP_REASONS.get(reason, reason)}")
    if counts.dropped_rows:
        parts.append(f"{counts.dropped_rows} rows ({counts.dropped_rows / fs:.1f} s) dropped: identification too slow")
    if counts.clock_steps:
        parts.append(f"the clocks stepped back {counts.clock_steps} time(s)")
    if counts.jumps or counts.gaps:
        parts.append(f"the stamps jumped forward {counts.jumps + counts.gaps} time(s) ({counts.gaps} longer than a "
                     f"window: identification restarted)")
    if not parts:
        return ""
    return f"data: {counts.total_dropped} samples dropped or set missing; " + "; ".join(parts)


def format_effectiveness(e: dict[str, Any]) -> str:
    """One line from the --json "effectiveness" entry (core effectiveness_summary): predicted worst
    transmissibility, and the measured floor/block ratio with its verdict."""
    p = e["predicted"]
    line = (f"effectiveness: predicted worst {p['worst_db']:.1f} dB at {p['worst_frequency_hz']:g} Hz "
            f"(requirement {e['requirement_db']:g} dB)")
    m = e["measured"]
    if m is None:
        return line + "; not measured (no floor sensors in the facility)"
    s = m["summary"]
    if s["shaker_windows"]:
        verdict = "meets" if s["meets_requirement"] else "MISSES"
        return (line + f"; measured floor/block with the shaker: median {s['shaker_band_db_median']:.1f} dB, worst "
                f"{s['shaker_band_db_worst']:.1f} dB in {s['shaker_windows']} window(s): {verdict} the requirement")
    if s["ambient_windows"]:
        return line + (f"; measured floor/block {s['ambient_band_db_median']:.1f} dB (median of "
                       f"{s['ambient_windows']} ambient windows, shaker off: not graded)")
    return line + "; not measured (no floor data in the recording)"
