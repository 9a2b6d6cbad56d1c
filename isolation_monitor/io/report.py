"""A self-contained HTML report of an analysis: tables plus PNG figures (also embedded, so one file is enough).

Written to answer "since when?" as well as "what?": times are absolute UTC wherever the data's stamps are Unix
time, and the page records when it was made, from which facility file (with its SHA-256) and with which
thresholds. The page is assembled here; its figures are in `report_figures.py`, its tables and sections in
`report_tables.py`.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path

from ..core.model.rigid_body import RigidBodyModel
from ..core.monitor.assess import Thresholds
from ..core.monitor.diagnoser import DiagnosisConfig
from ..core.monitor.diagnosis import Diagnosis
from ..core.monitor.summary import GradingSummary, Record, mode_level, paired
from .analysis import RecordingResult
from .report_figures import (
    TimeAxis,
    effectiveness_figure,
    fmt,
    mac_figure,
    mode_shape_figure,
    named_places,
    singular_value_figure,
    stabilisation_figure,
    trend_figure,
    z_trend_figure,
)
from .report_tables import (
    archive_section,
    diagnosis_section,
    effectiveness_line,
    figure_html,
    level_cell,
    mac_note,
    provenance,
    settings_table,
    status_matrix,
)


def write_report(out_dir: str | Path, records: Sequence[Record], model: RigidBodyModel, *, bag: str,
                 summary: GradingSummary, notes: Sequence[str] = (), t0: float | None = None,
                 shown: Record | None = None, diagnoses: Sequence[Diagnosis] = (),
                 thresholds: Thresholds | None = None, diagnosis_config: DiagnosisConfig | None = None,
                 facility_file: str | None = None, facility_sha256: str | None = None,
                 settings: Sequence[tuple[str, str]] = (), generated: datetime | None = None,
                 recordings: Sequence[RecordingResult] = ()) -> Path:
    """Write `out_dir/index.html` and its PNG figures; returns the page's path. `shown` is the window of the
    single-window figures with its stabilisation data (default: the record pairing most modes); `diagnoses` the
    windows' diagnoses (a diagnosis section and z-trend figure when given); `thresholds` and `diagnosis_config`
    what the windows were graded with (drawn on the trends and listed), `facility_file` and its
    `facility_sha256`, `settings` other (name, value) pairs of the analysis, `generated` the page's date (now);
    `recordings` an archive's (more than one: an archive section, and the trends over the whole span)."""
    dates = len(recordings) > 1
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    th = thresholds or Thresholds()
    figures: list[tuple[str, str, bytes]] = []
    t0 = records[0][0].start_s if t0 is None and records else (t0 or 0.0)
    axis = TimeAxis(t0)
    named = named_places(model, diagnoses[-1] if diagnoses else None)
    if records:
        w, a = shown or max(reversed(records), key=paired)
        which = f"window {axis.text(w.start_s)} – {axis.text(w.end_s)} (the one pairing most modes)"
        figures = [
            ("stabilisation.png", f"Stabilisation diagram, {which}", stabilisation_figure(
                w, model, out / "stabilisation.png", t0)),
            ("singular_values.png", f"Singular-value spectrum, {which}",
             singular_value_figure(w, out / "singular_values.png")),
            ("mac.png", f"MAC matrix, predicted vs identified, {which}",
             mac_figure(w, a, model, out / "mac.png", th)),
            ("frequency_trend.png", "Frequency trend" + (" over the archive" if dates else "")
             + ", with the WARN/ERROR limits", trend_figure(records, "frequency", out / "frequency_trend.png", axis,
                                                            th)),
            ("damping_trend.png", "Damping trend" + (" over the archive" if dates else "")
             + ", with the WARN/ERROR limits", trend_figure(records, "damping", out / "damping_trend.png", axis, th)),
            ("mode_shapes.png", f"Mode shapes, {which}" + ("; ringed: where the diagnosis puts the change"
                                                           if named else ""),
             mode_shape_figure(a, model, out / "mode_shapes.png", named)),
        ]
    if records and model.facility.floor_sensors:
        figures.append(("effectiveness.png", "Isolation effectiveness: measured floor/block ratio, prediction and "
                        "requirement", effectiveness_figure(records, model, out / "effectiveness.png")))
    if diagnoses:
        figures.append(("z_trend.png", "Diagnosis: normalised frequency deviation per window",
                        z_trend_figure(diagnoses, out / "z_trend.png", axis,
                                       [m.label for m in model.damped_modes()], diagnosis_config)))
    fac = model.facility
    e = html.escape
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>isolation_monitor: {e(fac.name)}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1300px}table{border-collapse:collapse;"
             "margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}th{background:#eee}"
             "img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}</style></head><body>",
             f"<h1>Isolation monitor report: {e(fac.name)}</h1>",
             f"<p>Model: {e(fac.describe_model())}.</p>",
             f"<p>Bag <code>{e(bag)}</code>; {len(records)} windows analysed. "
             f"Overall: <b>{e(summary.status.name)}</b>; isolation OK in "
             f"{summary.isolation_ok_windows} of {len(records)} windows.</p>"]
    parts += provenance(records, model, axis, generated or datetime.now(timezone.utc), facility_file,
                        facility_sha256)
    parts += [f"<p style='color:#c62828'>{e(n)}</p>" for n in notes]
    parts += effectiveness_line(model)
    if dates:
        parts += archive_section(records, recordings)
    if diagnoses:
        parts += diagnosis_section(diagnoses, axis, [(w.start_s, w.end_s) for w, _ in records])
    parts += settings_table(model, th, diagnosis_config, settings)  # below the diagnosis, collapsed
    parts.append("<h2>Summary per predicted mode (median over windows)</h2><table><tr><th>mode</th><th>predicted "
                 "(Hz)</th><th>identified (Hz)</th><th>deviation (%)</th><th>MAC</th><th>damping predicted (%)</th>"
                 "<th>damping identified (%)</th><th>found in windows</th><th>worst status</th></tr>")
    for m in summary.modes:
        parts.append(f"<tr><td>{m.index} {e(m.label)}</td><td>{fmt(m.predicted_hz, '.4f')}</td>"
                     f"<td>{fmt(m.identified_hz, '.4f')}</td><td>{fmt(m.deviation_pct, '+.2f')}</td>"
                     f"<td>{fmt(m.mac, '.3f')}</td><td>{fmt(100 * m.predicted_damping, '.2f')}</td>"
                     f"<td>{fmt(100 * m.damping_ratio if m.damping_ratio is not None else None, '.2f')}</td>"
                     f"<td>{m.windows_found}</td>{level_cell(m.worst_level)}</tr>")
    parts.append("</table>")
    parts += mac_note(records, model, th)
    parts += figure_html(figures)
    parts.append(f"<h2>Windows</h2><table><tr><th>start{' (UTC)' if axis.absolute else ''}</th>"
                 f"<th>end{' (UTC)' if axis.absolute else ''}</th><th>mode</th><th>predicted (Hz)"
                 "</th><th>identified (Hz)</th><th>deviation (%)</th><th>MAC (graded)</th><th>damping (%)</th>"
                 "<th>status</th></tr>")
    for w, a in records:
        for m in a.matches:
            idm = m.identified
            parts.append(f"<tr><td>{axis.text(w.start_s, 1)}</td><td>{axis.text(w.end_s, 1)}</td>"
                         f"<td>{m.index} {e(m.label)}</td>"
                         f"<td>{m.predicted_hz:.4f}</td><td>{fmt(idm.frequency_hz if idm else None, '.4f')}</td>"
                         f"<td>{fmt(m.deviation_pct, '+.2f')}</td><td>{fmt(m.mac, '.3f')}</td>"
                         f"<td>{fmt(100 * idm.damping_ratio if idm else None, '.2f')}</td>"
                         f"{level_cell(mode_level(a, m.index))}</tr>")
    parts.append("</table>")
    parts += status_matrix(records, axis)
    parts.append("<h2>Diagnostics of the last window</h2><table><tr><th>name</th><th>level</th>"
                 "<th>message</th></tr>")
    for s in records[-1][1].statuses if records else ():
        parts.append(f"<tr><td>{e(s.name)}</td>{level_cell(s.level)}<td>{e(s.message)}</td></tr>")
    parts.append("</table></body></html>")
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page
