"""A self-contained HTML report of an analysis: tables plus PNG figures (also embedded, so one file is enough).

Figures: stabilisation diagram, singular-value spectrum, predicted-vs-identified MAC matrix, frequency and
damping trends with 2-σ bands, a 3-D sketch of the block on its supports with each mode shape, and (when the
windows were diagnosed) the diagnosis with the most likely supports and the per-mode normalised deviation z.
"""

from __future__ import annotations

import base64
import html
import io
import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..core.modal import mac_matrix
from ..core.model.rigid_body import RigidBodyModel, rigid_map
from ..core.monitor.assess import Assessment
from ..core.monitor.diagnosis import Diagnosis
from ..core.monitor.summary import GradingSummary, Record, mode_level, paired
from ..core.results import Level, WindowResult
from ..status_names import MODE_STATUS_PREFIX, PREFIX
from .analysis import RecordingResult, recording_level, utc

LEVEL_COLOURS = {Level.OK: "#2e7d32", Level.WARN: "#ef6c00", Level.ERROR: "#c62828", Level.STALE: "#757575"}
# Where to look from, by a mode's dominant motion (u, v, w, θx, θy, θz): across the motion, so it shows.
VIEWS = ({"elev": 20, "azim": -80}, {"elev": 20, "azim": -15}, {"elev": 15, "azim": -70},
         {"elev": 15, "azim": -15}, {"elev": 15, "azim": -80}, {"elev": 75, "azim": -70})


def _since(t: float, t0: float, digits: int) -> str:
    """Seconds from the recording's start, without a '-0' for a grid point a hair before the first stamp."""
    return f"{round(t - t0, digits) + 0.0:.{digits}f}"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    data = buf.getvalue()
    path.write_bytes(data)
    return data


def figure_html(figures: Sequence[tuple[str, str, bytes]]) -> list[str]:
    """(file name, caption, PNG) figures as HTML sections: embedded, with a link to the file beside the page."""
    e = html.escape
    return [f"<h2>{e(caption)}</h2><img alt='{e(caption)}' src='data:image/png;base64,"
            f"{base64.b64encode(data).decode()}'><p><small>also as <a href='{e(name)}'>{e(name)}</a></small></p>"
            for name, caption, data in figures]


# --- figures --------------------------------------------------------------------------------------------------
def stabilisation_figure(window: WindowResult, model: RigidBodyModel, path: Path, t0: float = 0.0) -> bytes:
    """Poles against model order (stable ones filled), predicted frequencies as dashed lines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    st = window.stabilisation
    if st is not None and len(st.orders):
        ax.scatter(st.frequency_hz[~st.stable], st.orders[~st.stable], s=8, c="#b0b0b0", label="pole")
        ax.scatter(st.frequency_hz[st.stable], st.orders[st.stable], s=14, c="#1565c0", label="stable pole")
    for k, m in enumerate(model.damped_modes()):
        ax.axvline(m.frequency_hz, color="#c62828", ls="--", lw=1.0, zorder=3, label="predicted" if k == 0 else None)
    for k, m in enumerate(window.modes):
        ax.axvline(m.frequency_hz, color="#2e7d32", lw=1.2, alpha=0.6, label="identified" if k == 0 else None)
    top = 1.5 * max(m.frequency_hz for m in model.damped_modes())
    ax.set_xlim(0, top)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("model order")
    ax.set_title(f"Stabilisation diagram, window {_since(window.start_s, t0, 0)}-{_since(window.end_s, t0, 0)} s")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def singular_value_figure(window: WindowResult, path: Path) -> bytes:
    """Singular values of the SSI block Toeplitz matrix: the gap shows the model order the data support."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.5))
    sv = np.asarray(window.stabilisation.singular_values if window.stabilisation is not None else [], float)
    if sv.size:
        ax.semilogy(np.arange(1, sv.size + 1), sv / sv[0], "o-", ms=3, color="#1565c0")
        ax.set_xlim(0.5, min(sv.size, 60) + 0.5)
        ax.axvline(12.5, color="#c62828", ls="--", lw=1, label="2 × 6 rigid-body modes")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no singular values in this window", ha="center", transform=ax.transAxes)
    ax.set_xlabel("singular value number")
    ax.set_ylabel("σ / σ₁")
    ax.set_title("Singular-value spectrum (SSI-cov Toeplitz matrix)")
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def mac_figure(window: WindowResult, assessment: Assessment, model: RigidBodyModel, path: Path) -> bytes:
    """MAC between every predicted and every identified mode, on the shapes at the sensors."""
    plt = _pyplot()
    h = model.sensor_map()
    pred = model.damped_modes()
    ident = sorted(window.modes, key=lambda m: m.frequency_hz)
    fig, ax = plt.subplots(figsize=(1.2 + 1.0 * max(len(ident), 1), 5))
    if ident:
        mac = mac_matrix(np.array([h @ np.real(m.shape) for m in pred]),
                         np.array([h @ np.real(m.shape) for m in ident]))
        im = ax.imshow(mac, vmin=0, vmax=1, cmap="Blues")
        for i in range(mac.shape[0]):
            for j in range(mac.shape[1]):
                ax.text(j, i, f"{mac[i, j]:.2f}", ha="center", va="center", fontsize=8,
                        color="white" if mac[i, j] > 0.6 else "black")
        ax.set_xticks(range(len(ident)), [f"{m.frequency_hz:.3f} Hz" for m in ident], rotation=45, ha="right")
        fig.colorbar(im, ax=ax, fraction=0.05, label="MAC")
    else:
        ax.text(0.5, 0.5, "no identified modes", ha="center", transform=ax.transAxes)
    ax.set_yticks(range(len(pred)), [f"{m.index} {m.label} {m.frequency_hz:.3f} Hz" for m in pred])
    ax.set_xlabel("identified")
    ax.set_ylabel("predicted")
    ax.set_title("MAC, predicted vs identified")
    return _save(fig, path)


def _time_axis(stamps: Sequence[float], t0: float, dates: bool) -> tuple[np.ndarray, list[slice]]:
    """x values of stamps (s from `t0`, or UTC dates for an archive) and the runs to draw as lines: an archive's
    recordings are joined only where their windows follow each other (gaps longer than 3 window steps break)."""
    t = np.asarray(stamps, float)
    if not dates:
        return t - t0, [slice(0, len(t))]
    step = np.diff(t)
    typical = float(np.median(step)) if step.size else 0.0
    breaks = [0, *(np.flatnonzero(step > 3 * typical) + 1).tolist(), len(t)]
    x = (t * 1e6).astype("datetime64[us]")
    return x, [slice(a, b) for a, b in itertools.pairwise(breaks)]


def trend_figure(records: Sequence[Record], quantity: str, path: Path, t0: float = 0.0, dates: bool = False) -> bytes:
    """Per predicted mode: identified frequency or damping per window with a 2-σ band, and the prediction; on a
    date axis over an archive's whole span (`dates`)."""
    plt = _pyplot()
    matches0 = records[0][1].matches
    n = len(matches0)
    cols = 3
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(12, 2.8 * rows), squeeze=False, sharex=True)
    t, runs = _time_axis([0.5 * (w.start_s + w.end_s) for w, _ in records], t0, dates)
    for k in range(n):
        ax = axes[k // cols][k % cols]
        m0 = matches0[k]
        val = np.full(len(records), np.nan)
        std = np.full(len(records), np.nan)
        for r, (_, a) in enumerate(records):
            idm = a.matches[k].identified
            if idm is not None:
                val[r] = idm.frequency_hz if quantity == "frequency" else 100 * idm.damping_ratio
                s = idm.frequency_std_hz if quantity == "frequency" else 100 * idm.damping_std
                std[r] = s if np.isfinite(s) else 0.0
        pred = m0.predicted_hz if quantity == "frequency" else 100 * m0.predicted_damping
        ax.axhline(pred, color="#c62828", ls="--", lw=1, label="predicted")
        for j, run in enumerate(runs):
            ax.fill_between(t[run], (val - 2 * std)[run], (val + 2 * std)[run], color="#1565c0", alpha=0.2,
                            label="±2σ" if j == 0 else None)
            ax.plot(t[run], val[run], "o-", color="#1565c0", ms=4 if not dates else 2.5,
                    label="identified" if j == 0 else None)
        levels = [mode_level(a, k + 1) for _, a in records]
        bad = [r for r, lv in enumerate(levels) if lv >= Level.WARN and np.isfinite(val[r])]
        if bad:
            ax.scatter(t[bad], val[bad], s=40, facecolors="none",
                       edgecolors=[LEVEL_COLOURS[levels[r]] for r in bad], lw=1.5, zorder=3)
        ax.set_title(f"mode {m0.index} ({m0.label})", fontsize=10)
        ax.set_ylabel("frequency (Hz)" if quantity == "frequency" else "damping (%)")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=7, loc="best")
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("window centre (UTC)" if dates else "window centre, time in recording (s)")
    if dates:
        fig.autofmt_xdate()
    fig.suptitle(f"Identified {quantity} per window (circles: WARN/ERROR)", y=1.0)
    fig.tight_layout()
    return _save(fig, path)


def z_trend_figure(diagnoses: Sequence[Diagnosis], path: Path, t0: float = 0.0,
                   labels: Sequence[str] = (), dates: bool = False) -> bytes:
    """Per mode the diagnosis' normalised frequency deviation z = (f - f_ref) / σ per window (alarms ringed); on
    a date axis over an archive's whole span (`dates`)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 3.8))
    t, runs = _time_axis([d.time_s for d in diagnoses], t0, dates)
    for k in range(len(diagnoses[0].z)):
        z = np.array([d.z[k] for d in diagnoses], float)
        name = f"mode {k + 1} ({labels[k]})" if k < len(labels) else f"mode {k + 1}"
        line = None
        for run in runs:
            line, = ax.plot(t[run], z[run], "o-", ms=3, lw=1, label=name if line is None else None,
                            color=None if line is None else line.get_color())
        alarm = np.array([d.alarm[k] for d in diagnoses], bool)
        if alarm.any() and line is not None:
            ax.scatter(t[alarm], z[alarm], s=60, facecolors="none", edgecolors=line.get_color(), lw=1.5)
    ax.axhline(0, color="#757575", lw=0.8)
    ax.set_xlabel("window end (UTC)" if dates else "window end, time in recording (s)")
    if dates:
        fig.autofmt_xdate()
    ax.set_ylabel("z (σ)")
    ax.set_title(f"Normalised frequency deviation against the {diagnoses[-1].reference} (rings: chart alarm)")
    ax.legend(fontsize=7, ncol=3, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _diagnosis_section(diagnoses: Sequence[Diagnosis]) -> list[str]:
    """The last diagnosis in words, its most likely places of change, and how the windows were diagnosed."""
    e = html.escape
    d = diagnoses[-1]
    kinds = [x.kind for x in diagnoses]
    counts = ", ".join(f"{k}: {kinds.count(k)}" for k in dict.fromkeys(kinds))
    parts = ["<h2>Diagnosis</h2><table><tr><th>level</th><th>diagnosis (last window)</th></tr>",
             f"<tr>{_level_cell(d.level)}<td>{e(d.message)}</td></tr></table>",
             f"<p>Compared with the {e(d.reference)}; {d.n_windows} window(s) combined; residual "
             f"(χ²/dof) {_fmt(d.residual, '.2f')} against {_fmt(d.null_residual, '.2f')} for no change; "
             f"isolation OK: {'yes' if d.isolation_ok else '<b>no</b>'}. Windows by diagnosis: {e(counts)}.</p>"]
    changes = d.supports or ((d.payload,) if d.payload else ())
    if changes:
        parts.append("<table><tr><th>where</th><th>axis</th><th>change (%)</th><th>95 % interval (%)</th>"
                     "<th>probability</th><th>indistinguishable from</th></tr>")
        for c in changes:
            lo, hi = c.interval_pct
            parts.append(f"<tr><td>{e(c.name)}</td><td>{e(c.axis)}</td><td>{_fmt(c.change_pct, '+.1f')}"
                         f"</td><td>{_fmt(lo, '+.1f')} … {_fmt(hi, '+.1f')}</td><td>{_fmt(c.probability, '.2f')}"
                         f"</td><td>{e(', '.join(c.equivalent))}</td></tr>")
        parts.append("</table>")
    if d.sensors:
        parts.append("<p>Faulty sensors: " + e(", ".join(f"{s.name} ({s.reason})" for s in d.sensors)) + "</p>")
    return parts


def _block_box(model: RigidBodyModel) -> tuple[np.ndarray, np.ndarray]:
    """Corner ranges of a box sketching the block: spans supports and sensors, from the floor to the sensors."""
    f = model.facility
    pts = np.array([s.position for s in f.supports] + [s.position for s in f.sensors])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    lo = np.array([lo[0], lo[1], min(0.0, lo[2])])
    return lo, hi


def _edges(lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(corners[a] != corners[b]) == 1]
    return [(corners[a], corners[b]) for a, b in pairs]


def _displace(points: np.ndarray, shape: np.ndarray, cg: np.ndarray, scale: float) -> np.ndarray:
    return np.array([p + scale * (rigid_map(p - cg) @ shape) for p in points])


def mode_shape_figure(assessment: Assessment, model: RigidBodyModel, path: Path) -> bytes:
    """A 3-D sketch per predicted mode: block at rest (grey), predicted shape (red), identified shape (blue)."""
    plt = _pyplot()
    cg = model.mass_properties.cg
    lo, hi = _block_box(model)
    size = float(np.max(hi - lo))
    edges = _edges(lo, hi)
    pred = model.damped_modes()
    h = model.sensor_map()
    supports = np.array([s.position for s in model.facility.supports])
    sensors = np.array([s.position for s in model.facility.sensors])
    fig = plt.figure(figsize=(13, 8.5))
    for k, (pm, match) in enumerate(zip(pred, assessment.matches, strict=True)):
        ax = fig.add_subplot(2, 3, k + 1, projection="3d")
        for a, b in edges:
            ax.plot(*np.c_[a, b], color="#9e9e9e", lw=0.8)
        ax.scatter(*supports.T, marker="^", s=18, c="#5d4037", label="supports")
        ax.scatter(*sensors.T, marker="o", s=14, c="#000000", label="sensors")
        shapes = [(np.real(pm.shape), "#c62828", "-", "predicted")]
        if match.identified is not None:
            s = np.real(match.identified.shape)
            s = s if float((h @ s) @ (h @ np.real(pm.shape))) >= 0 else -s
            shapes.append((s, "#1565c0", "--", "identified"))
        for shape, colour, ls, label in shapes:
            corner_motion = max(np.linalg.norm(rigid_map(p - cg) @ shape) for a, b in edges for p in (a, b))
            scale = 0.2 * size / corner_motion if corner_motion > 0 else 0.0
            for n, (a, b) in enumerate(edges):
                da, db = _displace(np.array([a, b]), shape, cg, scale)
                ax.plot(*np.c_[da, db], color=colour, ls=ls, lw=1.3, label=label if n == 0 else None)
        text = f"{pm.frequency_hz:.3f} Hz predicted"
        if match.identified is not None:
            text += f"\n{match.identified.frequency_hz:.3f} Hz identified, MAC {match.mac:.2f}"
        ax.set_title(f"mode {pm.index}: {pm.label}\n{text}", fontsize=9)
        ax.set_box_aspect(tuple(np.maximum(hi - lo, 0.2 * size)))
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        view = VIEWS[int(np.argmax(pm.energy))]
        ax.view_init(**view)
        if view["elev"] > 60:
            ax.set_zticks([])
        if k == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Rigid-body mode shapes on the block (displacements exaggerated)")
    fig.tight_layout()
    return _save(fig, path)


# --- page -----------------------------------------------------------------------------------------------------
def _fmt(x: float | None, spec: str) -> str:
    return "–" if x is None or not np.isfinite(x) else format(x, spec)


def _level_cell(level: Level) -> str:
    return f'<td style="color:white;background:{LEVEL_COLOURS[level]};text-align:center">{level.name}</td>'


def _status_matrix(records: Sequence[Record], t0: float) -> list[str]:
    """Sensors and the overall isolation status in every window (the message shows on hover)."""
    e = html.escape
    names = [s.name for s in records[0][1].statuses if not s.name.startswith(MODE_STATUS_PREFIX)] if records else []
    if not names:
        return []
    rows = ["<h2>Sensors and isolation per window</h2><table><tr><th>status</th>"
            + "".join(f"<th>{_since(w.start_s, t0, 0)} s</th>" for w, _ in records) + "</tr>"]
    for name in names:
        cells = []
        for _, a in records:
            st = next((s for s in a.statuses if s.name == name), None)
            if st is None:
                cells.append("<td>–</td>")
            else:
                cells.append(_level_cell(st.level).replace("<td ", f"<td title='{e(st.message)}' ", 1))
        rows.append(f"<tr><td>{e(name.removeprefix(PREFIX + ': '))}</td>{''.join(cells)}</tr>")
    rows.append("</table>")
    return rows


def _archive_section(records: Sequence[Record], recordings: Sequence[RecordingResult]) -> list[str]:
    """An archive's recordings: a status strip (one cell per recording, its windows' worst isolation level; grey
    hatched: not analysed whole) and a table of them."""
    e = html.escape
    n_ok = sum(r.windows > 0 and _recording_level(records, r) == Level.OK for r in recordings)
    first, last = recordings[0].first_stamp_s, max(r.last_stamp_s for r in recordings)
    parts = [f"<h2>Archive: {len(recordings)} recordings</h2>",
             f"<p>From {e(utc(first))} to {e(utc(last))}; {len(records)} windows; OK in {n_ok} of "
             f"{sum(r.windows > 0 for r in recordings)} recordings with windows. One cell per recording, in time "
             "order: the worst isolation status of its windows (hover for the recording).</p>",
             "<table><tr>"]
    for i, r in enumerate(recordings, 1):
        level = _recording_level(records, r)
        title = e(f"{i}: {r.name}, {utc(r.first_stamp_s)}, {r.windows} windows, {level.name}"
                  + (f"; {r.error}" if r.error else ""), quote=True)
        style = f"background:{LEVEL_COLOURS[level]}" if r.error is None else \
            "background:repeating-linear-gradient(45deg,#bdbdbd,#bdbdbd 3px,#fff 3px,#fff 6px)"
        parts.append(f"<td title=\"{title}\" style='{style};width:14px;height:22px;padding:0'></td>")
    parts.append("</tr></table>")
    parts.append("<table><tr><th>#</th><th>recording</th><th>start (UTC)</th><th>duration (s)</th><th>windows</th>"
                 "<th>isolation OK</th><th>status</th><th>not analysed whole because</th></tr>")
    for i, r in enumerate(recordings, 1):
        graded = records[r.first_window:r.first_window + r.windows]
        parts.append(f"<tr><td>{i}</td><td><code>{e(r.name)}</code></td><td>{e(utc(r.first_stamp_s))}</td>"
                     f"<td>{_fmt(r.last_stamp_s - r.first_stamp_s, '.0f')}</td><td>{r.windows}</td>"
                     f"<td>{sum(bool(a.isolation_ok) for _, a in graded)}</td>"
                     f"{_level_cell(_recording_level(records, r))}<td>{e(r.error or '')}</td></tr>")
    parts.append("</table>")
    return parts


def _recording_level(records: Sequence[Record], r: RecordingResult) -> Level:
    return recording_level(records[r.first_window:r.first_window + r.windows])


def effectiveness_figure(records: Sequence[Record], model: RigidBodyModel, path: Path) -> bytes:
    """Measured floor/block ratio vs frequency (median over the shaker-on windows, and over the ambient ones), the
    predicted force transmissibility (worst direction), the model's floor/block ratio when the facility has a
    foundation, and the requirement line."""
    from ..core.monitor.effectiveness import predicted_floor_ratio, predicted_isolation, shaker_ran

    plt = _pyplot()
    fac = model.facility
    fig, ax = plt.subplots(figsize=(9, 4.5))
    measured = [w.isolation for w, _ in records if w.isolation is not None]
    top = max((m.band_hz[1] for m in measured), default=fac.requirements.test_band_hz[1])
    pred = predicted_isolation(model)
    sel = pred.frequency_hz <= top
    ax.semilogx(pred.frequency_hz[sel], pred.transmissibility_db.max(axis=1)[sel], color="#c62828", lw=1.5,
                label="predicted force transmissibility (worst direction)")
    if fac.foundation is not None:
        ax.semilogx(pred.frequency_hz[sel], predicted_floor_ratio(model, pred.frequency_hz[sel]), color="#c62828",
                    ls=":", lw=1.5, label="predicted floor/block acceleration (vertical shaker, foundation model)")
    for on, colour, what in ((True, "#1565c0", "shaker running"), (False, "#9e9e9e", "ambient, not graded")):
        group = [w.isolation for w, _ in records if w.isolation is not None and shaker_ran(w) == on]
        if group:
            f, _ = group[0].in_band()
            curves = [g.in_band()[1] for g in group if g.in_band()[1].shape == f.shape]
            ax.semilogx(f, np.median(curves, axis=0), color=colour, lw=1.2,
                        label=f"measured floor/block, {what} (median of {len(curves)} windows)")
    ax.axhline(fac.requirements.transmissibility_db, color="k", ls="--", lw=1,
               label=f"requirement {fac.requirements.transmissibility_db:g} dB")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("ratio (dB)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"Isolation effectiveness, floor sensors {', '.join(fac.floor_sensor_names)}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def write_report(out_dir: str | Path, records: Sequence[Record], model: RigidBodyModel, *, bag: str,
                 summary: GradingSummary, notes: Sequence[str] = (), t0: float | None = None,
                 shown: Record | None = None, diagnoses: Sequence[Diagnosis] = (),
                 recordings: Sequence[RecordingResult] = ()) -> Path:
    """Write `out_dir/index.html` and its PNG figures; returns the page's path. `shown` is the window of the
    single-window figures with its stabilisation data (default: the record pairing most modes); `diagnoses` the
    windows' diagnoses (a diagnosis section and z-trend figure when given); `recordings` an archive's (more than
    one: an archive section, and the trends on a date axis over the whole span)."""
    dates = len(recordings) > 1
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, str, bytes]] = []
    t0 = records[0][0].start_s if t0 is None and records else (t0 or 0.0)
    if records:
        w, a = shown or max(reversed(records), key=paired)
        which = f"window {_since(w.start_s, t0, 0)}-{_since(w.end_s, t0, 0)} s (the one pairing most modes)"
        figures = [
            ("stabilisation.png", f"Stabilisation diagram, {which}", stabilisation_figure(
                w, model, out / "stabilisation.png", t0)),
            ("singular_values.png", f"Singular-value spectrum, {which}",
             singular_value_figure(w, out / "singular_values.png")),
            ("mac.png", f"MAC matrix, predicted vs identified, {which}", mac_figure(w, a, model, out / "mac.png")),
            ("frequency_trend.png", "Frequency trend" + (" over the archive" if dates else ""),
             trend_figure(records, "frequency", out / "frequency_trend.png", t0, dates)),
            ("damping_trend.png", "Damping trend" + (" over the archive" if dates else ""),
             trend_figure(records, "damping", out / "damping_trend.png", t0, dates)),
            ("mode_shapes.png", f"Mode shapes, {which}", mode_shape_figure(a, model, out / "mode_shapes.png")),
        ]
    if records and model.facility.floor_sensors:
        figures.append(("effectiveness.png", "Isolation effectiveness: measured floor/block ratio, prediction and "
                        "requirement", effectiveness_figure(records, model, out / "effectiveness.png")))
    if diagnoses:
        figures.append(("z_trend.png", "Diagnosis: normalised frequency deviation per window",
                        z_trend_figure(diagnoses, out / "z_trend.png", t0,
                                       [m.label for m in model.damped_modes()], dates)))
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
    parts += [f"<p style='color:#c62828'>{e(n)}</p>" for n in notes]
    if dates:
        parts += _archive_section(records, recordings)
    if diagnoses:
        parts += _diagnosis_section(diagnoses)
    parts.append("<h2>Summary per predicted mode (median over windows)</h2><table><tr><th>mode</th><th>predicted "
                 "(Hz)</th><th>identified (Hz)</th><th>deviation (%)</th><th>MAC</th><th>damping predicted (%)</th>"
                 "<th>damping identified (%)</th><th>found in windows</th><th>worst status</th></tr>")
    for m in summary.modes:
        parts.append(f"<tr><td>{m.index} {e(m.label)}</td><td>{_fmt(m.predicted_hz, '.4f')}</td>"
                     f"<td>{_fmt(m.identified_hz, '.4f')}</td><td>{_fmt(m.deviation_pct, '+.2f')}</td>"
                     f"<td>{_fmt(m.mac, '.3f')}</td><td>{_fmt(100 * m.predicted_damping, '.2f')}</td>"
                     f"<td>{_fmt(100 * m.damping_ratio if m.damping_ratio is not None else None, '.2f')}</td>"
                     f"<td>{m.windows_found}</td>{_level_cell(m.worst_level)}</tr>")
    parts.append("</table>")
    parts += figure_html(figures)
    parts.append("<h2>Windows</h2><table><tr><th>start (s)</th><th>end (s)</th><th>mode</th><th>predicted (Hz)"
                 "</th><th>identified (Hz)</th><th>deviation (%)</th><th>MAC</th><th>damping (%)</th>"
                 "<th>status</th></tr>")
    for w, a in records:
        for m in a.matches:
            idm = m.identified
            parts.append(f"<tr><td>{_since(w.start_s, t0, 1)}</td><td>{_since(w.end_s, t0, 1)}</td>"
                         f"<td>{m.index} {e(m.label)}</td>"
                         f"<td>{m.predicted_hz:.4f}</td><td>{_fmt(idm.frequency_hz if idm else None, '.4f')}</td>"
                         f"<td>{_fmt(m.deviation_pct, '+.2f')}</td><td>{_fmt(m.mac, '.3f')}</td>"
                         f"<td>{_fmt(100 * idm.damping_ratio if idm else None, '.2f')}</td>"
                         f"{_level_cell(mode_level(a, m.index))}</tr>")
    parts.append("</table>")
    parts += _status_matrix(records, t0)
    parts.append("<h2>Diagnostics of the last window</h2><table><tr><th>name</th><th>level</th>"
                 "<th>message</th></tr>")
    for s in records[-1][1].statuses if records else ():
        parts.append(f"<tr><td>{e(s.name)}</td>{_level_cell(s.level)}<td>{e(s.message)}</td></tr>")
    parts.append("</table></body></html>")
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page
