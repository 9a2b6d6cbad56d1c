"""The report's HTML sections: the diagnosis and "since when", the MAC note on close modes, per-window status
matrix, an archive's recordings, figures as embedded images, and the provenance with the settings table."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import fields
from datetime import datetime, timezone

import numpy as np

from ..core.model.rigid_body import RigidBodyModel
from ..core.monitor.assess import Thresholds
from ..core.monitor.diagnoser import DiagnosisConfig
from ..core.monitor.diagnosis import Diagnosis
from ..core.monitor.summary import Record
from ..core.results import Level
from ..core.timebase import stamp_text
from ..status_names import MODE_STATUS_PREFIX, task_of
from .analysis import RecordingResult, recording_level
from .report_figures import LEVEL_COLOURS, MAC_NOTE_DIFFERENCE, TimeAxis, close_mode_groups, fmt, own_shape_mac


def figure_html(figures: Sequence[tuple[str, str, bytes]]) -> list[str]:
    """(file name, caption, PNG) figures as HTML sections: embedded, with a link to the file beside the page."""
    e = html.escape
    return [f"<h2>{e(caption)}</h2><img alt='{e(caption)}' src='data:image/png;base64,"
            f"{base64.b64encode(data).decode()}'><p><small>also as <a href='{e(name)}'>{e(name)}</a></small></p>"
            for name, caption, data in figures]


def diagnosis_section(diagnoses: Sequence[Diagnosis], axis: TimeAxis,
                       windows: Sequence[tuple[float, float]] = ()) -> list[str]:
    """The last diagnosis in words, since when it stands (`windows`: the analysed windows' (start, end), to name
    the window of the estimated change point), its most likely places of change, and how the windows were
    diagnosed."""
    e = html.escape
    d = diagnoses[-1]
    kinds = [x.kind for x in diagnoses]
    counts = ", ".join(f"{k}: {kinds.count(k)}" for k in dict.fromkeys(kinds))
    parts = ["<h2>Diagnosis</h2><table><tr><th>level</th><th>diagnosis (last window)</th></tr>",
             f"<tr>{level_cell(d.level)}<td>{e(d.message)}</td></tr></table>"]
    parts += _since_when(diagnoses, axis, windows)
    parts.append(f"<p>Compared with the {e(d.reference)}; {d.n_windows} window(s) combined; residual "
                 f"(χ²/dof) {fmt(d.residual, '.2f')} against {fmt(d.null_residual, '.2f')} for no change; "
                 f"isolation OK: {'yes' if d.isolation_ok else '<b>no</b>'}. Windows by diagnosis: {e(counts)}.</p>")
    changes = d.supports or ((d.payload,) if d.payload else ())
    if changes:
        pair = d.kind == "support" and len(changes) > 1 and changes[0].probability == changes[1].probability
        if pair:
            parts.append("<p>The first two rows are one hypothesis: both supports changed together (their "
                         "probability is that of the pair).</p>")
        parts.append("<table><tr><th>where</th><th>axis</th><th>change (%)</th><th>95 % interval (%)</th>"
                     "<th>probability</th><th>indistinguishable from</th></tr>")
        for c in changes:
            lo, hi = c.interval_pct
            parts.append(f"<tr><td>{e(c.name)}</td><td>{e(c.axis)}</td><td>{fmt(c.change_pct, '+.1f')}"
                         f"</td><td>{fmt(lo, '+.1f')} … {fmt(hi, '+.1f')}</td><td>{fmt(c.probability, '.2f')}"
                         f"</td><td>{e(', '.join(c.equivalent))}</td></tr>")
        parts.append("</table>")
    if d.sensors:
        parts.append("<p>Faulty sensors: " + e(", ".join(f"{s.name} ({s.reason})" for s in d.sensors)) + "</p>")
    return parts


def _since_when(diagnoses: Sequence[Diagnosis], axis: TimeAxis, windows: Sequence[tuple[float, float]]) -> list[str]:
    """"Since when?" in words: the estimated change point of the last diagnosis (`Diagnosis.since_s`, with its
    window's start when it is one of `windows`), how long the present diagnosis has stood, and the first window of
    the recording diagnosed as changed. Nothing when the last window found no change."""
    e = html.escape
    d = diagnoses[-1]
    if d.kind == "none":
        return []
    run = 1
    while run < len(diagnoses) and diagnoses[-run - 1].kind == d.kind:
        run += 1
    first = next(x for x in diagnoses if x.kind != "none")
    text = "<p><b>Since when:</b> "
    if math.isfinite(d.since_s):
        start = next((s for s, end in windows if abs(end - d.since_s) < 1e-6), None)
        where = (f"{e(axis.text(start))} – {e(axis.text(d.since_s))}" if start is not None
                 else f"ending {e(axis.text(d.since_s))}")
        text += (f"the change is estimated to have happened in the window {where} (the {d.n_windows} window(s) "
                 f"from it are combined in this diagnosis). ")
    text += (f"The present diagnosis ({e(d.kind)}) has stood for {run} window(s), since the window ending "
             f"{e(axis.text(diagnoses[-run].time_s))}; the first window of this recording diagnosed as changed "
             f"({e(first.kind)}) ended {e(axis.text(first.time_s))}.</p>")
    return [text]


def mac_note(records: Sequence[Record], model: RigidBodyModel, thresholds: Thresholds) -> list[str]:
    """Where the graded (close-mode subspace) MAC differs from the MAC with the mode's own predicted shape: why,
    with both medians per mode."""
    groups = close_mode_groups(model, thresholds)
    if not groups or not records:
        return []
    pred = model.damped_modes()
    own = np.array([own_shape_mac(model, a) for _, a in records])
    graded = np.array([[m.mac for m in a.matches] for _, a in records])
    with np.errstate(invalid="ignore"):
        differ = np.abs(graded - own) >= MAC_NOTE_DIFFERENCE
    rows = []
    for g in groups:
        for i in g:
            if not differ[:, i].any():
                continue
            seen = np.isfinite(own[:, i]) & np.isfinite(graded[:, i])
            rows.append(f"<tr><td>{pred[i].index} {html.escape(pred[i].label)}</td>"
                        f"<td>{fmt(float(np.median(graded[seen, i])), '.3f')}</td>"
                        f"<td>{fmt(float(np.median(own[seen, i])), '.3f')}</td>"
                        f"<td>{int(differ[:, i].sum())} of {int(seen.sum())}</td></tr>")
    if not rows:
        return []
    names = "; ".join(" and ".join(f"{pred[i].index} ({pred[i].label})" for i in g) + " predicted "
                      f"{100 * (pred[max(g)].frequency_hz / pred[min(g)].frequency_hz - 1):.1f} % apart"
                      for g in groups)
    return [f"<p><b>MAC of close modes.</b> Modes {html.escape(names)}: closer than <code>close_modes_pct</code> = "
            f"{thresholds.close_modes_pct:g} %, so any mix of their shapes is an equally valid identification (the "
            "data cannot separate nearly repeated modes, nor can a small model error). Such a mode is therefore "
            "graded on the MAC of its identified shape with the plane (or space) the group's predicted shapes "
            "span, not with its own predicted shape: the first can be high while the second, shown in the MAC "
            "matrix below, is low without anything being wrong.</p>"
            "<table><tr><th>mode</th><th>graded MAC (group subspace, median)</th>"
            "<th>MAC with its own predicted shape (median)</th>"
            f"<th>windows where they differ by ≥ {MAC_NOTE_DIFFERENCE:g}</th></tr>" + "".join(rows) + "</table>"]


def level_cell(level: Level) -> str:
    return f'<td style="color:white;background:{LEVEL_COLOURS[level]};text-align:center">{level.name}</td>'


def status_matrix(records: Sequence[Record], axis: TimeAxis) -> list[str]:
    """Sensors and the overall isolation status in every window (the message shows on hover)."""
    e = html.escape
    names = [s.name for s in records[0][1].statuses if not s.name.startswith(MODE_STATUS_PREFIX)] if records else []
    if not names:
        return []
    rows = [f"<h2>Sensors and isolation per window</h2><table><tr><th>status \\ window start"
            f"{' (UTC)' if axis.absolute else ''}</th>"
            + "".join(f"<th>{axis.short(w.start_s)}</th>" for w, _ in records) + "</tr>"]
    for name in names:
        cells = []
        for _, a in records:
            st = next((s for s in a.statuses if s.name == name), None)
            if st is None:
                cells.append("<td>–</td>")
            else:
                cells.append(level_cell(st.level).replace("<td ", f"<td title='{e(st.message)}' ", 1))
        rows.append(f"<tr><td>{e(task_of(name))}</td>{''.join(cells)}</tr>")
    rows.append("</table>")
    return rows


def archive_section(records: Sequence[Record], recordings: Sequence[RecordingResult]) -> list[str]:
    """An archive's recordings: a status strip (one cell per recording, its windows' worst isolation level; grey
    hatched: not analysed whole) and a table of them."""
    e = html.escape
    n_ok = sum(r.windows > 0 and recording_level_of(records, r) == Level.OK for r in recordings)
    first, last = recordings[0].first_stamp_s, max(r.last_stamp_s for r in recordings)

    def at(t: float) -> str:  # a UTC date for Unix-time stamps, else seconds from the archive's start
        return e(stamp_text(t, first))

    parts = [f"<h2>Archive: {len(recordings)} recordings</h2>",
             f"<p>From {at(first)} to {at(last)}; {len(records)} windows; OK in {n_ok} of "
             f"{sum(r.windows > 0 for r in recordings)} recordings with windows. One cell per recording, in time "
             "order: the worst isolation status of its windows (hover for the recording).</p>",
             "<table><tr>"]
    for i, r in enumerate(recordings, 1):
        level = recording_level_of(records, r)
        title = e(f"{i}: {r.name}, {stamp_text(r.first_stamp_s, first)}, {r.windows} windows, {level.name}"
                  + (f"; {r.error}" if r.error else ""), quote=True)
        style = f"background:{LEVEL_COLOURS[level]}" if r.error is None else \
            "background:repeating-linear-gradient(45deg,#bdbdbd,#bdbdbd 3px,#fff 3px,#fff 6px)"
        parts.append(f"<td title=\"{title}\" style='{style};width:14px;height:22px;padding:0'></td>")
    parts.append("</tr></table>")
    parts.append("<table><tr><th>#</th><th>recording</th><th>start</th><th>duration (s)</th><th>windows</th>"
                 "<th>isolation OK</th><th>status</th><th>not analysed whole because</th></tr>")
    for i, r in enumerate(recordings, 1):
        graded = records[r.first_window:r.first_window + r.windows]
        parts.append(f"<tr><td>{i}</td><td><code>{e(r.name)}</code></td><td>{at(r.first_stamp_s)}</td>"
                     f"<td>{fmt(r.last_stamp_s - r.first_stamp_s, '.0f')}</td><td>{r.windows}</td>"
                     f"<td>{sum(bool(a.isolation_ok) for _, a in graded)}</td>"
                     f"{level_cell(recording_level_of(records, r))}<td>{e(r.error or '')}</td></tr>")
    parts.append("</table>")
    return parts


def recording_level_of(records: Sequence[Record], r: RecordingResult) -> Level:
    return recording_level(records[r.first_window:r.first_window + r.windows])


def provenance(records: Sequence[Record], model: RigidBodyModel, axis: TimeAxis, generated: datetime,
               facility_file: str | None, facility_sha256: str | None) -> list[str]:
    """When the page was made, what the recording spans, from which facility file: what a reader needs to trust,
    repeat or compare it (the settings are in `settings_table`)."""
    e = html.escape
    try:
        from importlib.metadata import version

        made_by = f"isolation_monitor {version('isolation_monitor')}"
    except Exception:  # not installed (run from a source tree): the name is enough
        made_by = "isolation_monitor"
    span = (f"windows from {e(axis.text(records[0][0].start_s))} to {e(axis.text(records[-1][0].end_s))}"
            if records else "no windows")
    if not axis.absolute:
        span += " (the stamps are not Unix time, so no dates: times are from the recording's start)"
    where = facility_file or model.facility.source
    digest = f", SHA-256 <code>{e(facility_sha256)}</code>" if facility_sha256 else ""
    parts = [f"<p>Report generated {e(generated.astimezone(timezone.utc).strftime('%Y-%m-%d %H:%M:%S UTC'))} by "
             f"{e(made_by)}. Recording: {span}. Facility file <code>{e(where)}</code>{digest}.</p>"]
    return parts


# What a value of 0 means for the settings where it is not a plain number (core.monitor.assess.Thresholds: "a limit
# of 0 disables that check"; max_frequency_hz 0 takes the facility's own requirement).
ZERO_MEANS = {"max_frequency_hz": "0 = the facility's requirements.max_frequency_hz"}
ZERO_OFF = "0 = off: this check is not made"


def settings_table(model: RigidBodyModel, thresholds: Thresholds, diagnosis: DiagnosisConfig | None,
                   settings: Sequence[tuple[str, str]]) -> list[str]:
    """The analysis' settings and thresholds, collapsed (a reader opens it to repeat or compare the analysis);
    each 0 says what it means."""
    e = html.escape
    rows = [(k, v, "") for k, v in settings]
    for f in fields(thresholds):
        value = getattr(thresholds, f.name)
        meaning = ""
        if isinstance(value, int | float) and not isinstance(value, bool) and value == 0:
            meaning = ZERO_MEANS.get(f.name, ZERO_OFF)
            if f.name == "max_frequency_hz":
                meaning += f" ({model.facility.requirements.max_frequency_hz:g} Hz)"
        rows.append((f.name, _setting(value), meaning))
    if diagnosis is not None:
        rows += [(f"diagnosis {name}", _setting(getattr(diagnosis, name)), "")
                 for name in ("use_model_reference", "model_uncertainty_pct", "model_tolerance_pct", "gross_z",
                              "error_change_pct", "error_min_probability", "min_delta_chi2")]
        rows.append(("diagnosis false_alarm_days", _setting(diagnosis.trend.false_alarm_days), ""))
    return ["<details id='settings'><summary>Settings and thresholds of this analysis (click to open)</summary>"
            "<table><tr><th>name</th><th>value</th><th>meaning of the value</th></tr>"
            + "".join(f"<tr><td>{e(k)}</td><td>{e(v)}</td><td>{e(m)}</td></tr>" for k, v, m in rows)
            + "</table></details>"]


def effectiveness_line(model: RigidBodyModel) -> list[str]:
    """The model's verdict on the isolation requirement, worded as `isolation-monitor model` words it (OK / NOT
    MET), so the page never says OK beside the model's NOT MET; measured values are in the status tables."""
    from ..core.monitor.effectiveness import db_text, predicted_isolation

    pred = predicted_isolation(model)
    verdict = "OK" if pred.meets_requirement else "NOT MET"
    colour = LEVEL_COLOURS[Level.OK if pred.meets_requirement else Level.WARN]
    floor = ("measured by the floor sensors: see the effectiveness figure and statuses"
             if model.facility.floor_sensors else "not measured (no floor sensors in the facility)")
    return [f"<p id='effectiveness'>Isolation effectiveness (model): predicted worst force transmissibility "
            f"{db_text(pred.worst_db)} dB at {pred.worst_frequency_hz:.3g} Hz against the requirement "
            f"{pred.requirement_db:g} dB: <b style='color:{colour}'>{verdict}</b>; {floor}.</p>"]


def _setting(value: object) -> str:
    if isinstance(value, Level):
        return value.name
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
