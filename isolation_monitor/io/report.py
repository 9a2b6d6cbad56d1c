"""A self-contained HTML report of an analysis: tables plus PNG figures (also embedded, so one file is enough).

Written to answer "since when?" as well as "what?": times are absolute UTC wherever the data's stamps are Unix
time, and the page records when it was made, from which facility file (with its SHA-256) and with which
thresholds. Figures: stabilisation diagram, singular-value spectrum, predicted-vs-identified MAC matrix (close-mode
groups framed: their graded MAC is on the group's subspace), frequency and damping trends with 2-σ bands and the
WARN/ERROR limits, a 3-D sketch of the block on its supports with each mode shape (the diagnosed support or point
marked), and (when the windows were diagnosed) the diagnosis with the most likely supports and the per-mode
normalised deviation z.
"""

from __future__ import annotations

import base64
import html
import io
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ..core.modal import close_groups, mac_matrix
from ..core.model.rigid_body import RigidBodyModel, rigid_map
from ..core.monitor.assess import Assessment, Thresholds
from ..core.monitor.diagnoser import DiagnosisConfig
from ..core.monitor.diagnosis import Diagnosis, SupportChange
from ..core.monitor.summary import GradingSummary, Record, mode_level, paired
from ..core.results import Level, WindowResult
from ..core.timebase import utc
from ..status_names import MODE_STATUS_PREFIX, PREFIX
from .analysis import RecordingResult, recording_level

LEVEL_COLOURS = {Level.OK: "#2e7d32", Level.WARN: "#ef6c00", Level.ERROR: "#c62828", Level.STALE: "#757575"}
# Where to look from, by a mode's dominant motion (u, v, w, θx, θy, θz): across the motion, so it shows.
VIEWS = ({"elev": 20, "azim": -80}, {"elev": 20, "azim": -15}, {"elev": 15, "azim": -70},
         {"elev": 15, "azim": -15}, {"elev": 15, "azim": -80}, {"elev": 75, "azim": -70})


# Stamps from this on (1973-03-03) are taken as Unix time and shown as UTC dates; smaller ones (a simulation's
# clock starting at 0 or 1000 s) as seconds from the recording's start.
UNIX_TIME_FROM_S = 1e8
NAMED_COLOUR = "#d50000"
MAC_NOTE_DIFFERENCE = 0.05  # a graded (close-group subspace) MAC this far from the own-shape MAC is explained


def _since(t: float, t0: float, digits: int) -> str:
    """Seconds from the recording's start, without a '-0' for a grid point a hair before the first stamp."""
    return f"{round(t - t0, digits) + 0.0:.{digits}f}"


@dataclass(frozen=True)
class TimeAxis:
    """How the report writes and plots a time of the data's clock: UTC when the stamps are Unix time, else seconds
    from the recording's start `t0`."""

    t0: float

    @property
    def absolute(self) -> bool:
        return self.t0 >= UNIX_TIME_FROM_S

    def text(self, t: float, digits: int = 0) -> str:
        return utc(t) if self.absolute else f"{_since(t, self.t0, digits)} s"

    def values(self, stamps: Sequence[float]) -> tuple[np.ndarray, list[slice]]:
        """Plot coordinates of stamps (s from `t0`, or UTC dates) and the runs to draw as lines: an archive's
        recordings are joined only where their windows follow each other (gaps longer than 3 window steps
        break)."""
        t = np.asarray(stamps, float)
        if not self.absolute:
            return t - self.t0, [slice(0, len(t))]
        step = np.diff(t)
        typical = float(np.median(step)) if step.size else 0.0
        breaks = [0, *(np.flatnonzero(step > 3 * typical) + 1).tolist(), len(t)]
        x = (t * 1e6).astype("datetime64[us]")
        return x, [slice(a, b) for a, b in itertools.pairwise(breaks)]

    def short(self, t: float) -> str:
        """A compact form for table headers: `01-01 00:10` (UTC) or `600 s`."""
        if self.absolute:
            return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%m-%d %H:%M")
        return f"{_since(t, self.t0, 0)} s"

    def label(self, what: str, t: np.ndarray | None = None) -> str:
        """An x-axis label; with the plotted times `t` on one UTC day, that day."""
        if not self.absolute:
            return f"{what}, time in recording (s)"
        days = {datetime.fromtimestamp(x, tz=timezone.utc).date() for x in np.asarray(t if t is not None else [])}
        return f"{what} (UTC, {days.pop().isoformat()})" if len(days) == 1 else f"{what} (UTC)"

    def format(self, ax: Any, t: np.ndarray) -> None:
        """Date ticks in UTC on `ax`'s x axis when absolute: times of day when `t` lies on one day."""
        if self.absolute:
            import matplotlib.dates as mdates

            one_day = len({datetime.fromtimestamp(x, tz=timezone.utc).date() for x in np.asarray(t)}) == 1
            ax.xaxis.set_major_locator(mdates.AutoDateLocator(tz=timezone.utc, minticks=3, maxticks=7))
            ax.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M" if one_day else "%m-%d %H:%M",
                                                              tz=timezone.utc))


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
    axis = TimeAxis(t0)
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
    ax.set_title(f"Stabilisation diagram, window {axis.text(window.start_s)} – {axis.text(window.end_s)}",
                 fontsize=10)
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


def mac_figure(window: WindowResult, assessment: Assessment, model: RigidBodyModel, path: Path,
               thresholds: Thresholds | None = None) -> bytes:
    """MAC between every predicted and every identified mode, on the shapes at the sensors; predicted modes closer
    than `close_modes_pct` are framed, with the MAC they were graded with (on their shapes' common subspace)."""
    plt = _pyplot()
    th = thresholds or Thresholds()
    h = model.sensor_map()
    pred = model.damped_modes()
    ident = sorted(window.modes, key=lambda m: m.frequency_hz)
    fig, ax = plt.subplots(figsize=(2.6 + 1.0 * max(len(ident), 1), 5))
    if ident:
        mac = mac_matrix(np.array([h @ np.real(m.shape) for m in pred]),
                         np.array([h @ np.real(m.shape) for m in ident]))
        im = ax.imshow(mac, vmin=0, vmax=1, cmap="Blues")
        for i in range(mac.shape[0]):
            for j in range(mac.shape[1]):
                ax.text(j, i, f"{mac[i, j]:.2f}", ha="center", va="center", fontsize=8,
                        color="white" if mac[i, j] > 0.6 else "black")
        ax.set_xticks(range(len(ident)), [f"{m.frequency_hz:.3f} Hz" for m in ident], rotation=45, ha="right")
        fig.colorbar(im, ax=ax, fraction=0.05, pad=0.22, label="MAC with the mode's own predicted shape")
        for group in _close_groups(model, th):
            lo, hi = min(group), max(group)
            ax.add_patch(_pyplot().Rectangle((-0.5, lo - 0.5), len(ident), hi - lo + 1, fill=False,
                                             ec=LEVEL_COLOURS[Level.WARN], lw=2, ls="--", clip_on=False))
            own = own_shape_mac(model, assessment)
            for i in group:
                m = assessment.matches[i]
                if abs(m.mac - own[i]) >= MAC_NOTE_DIFFERENCE:
                    ax.text(len(ident) - 0.35, i, f"graded {_fmt(m.mac, '.2f')}", va="center", fontsize=8,
                            color=LEVEL_COLOURS[Level.WARN])
    else:
        ax.text(0.5, 0.5, "no identified modes", ha="center", transform=ax.transAxes)
    ax.set_yticks(range(len(pred)), [f"{m.index} {m.label} {m.frequency_hz:.3f} Hz" for m in pred])
    ax.set_xlabel("identified")
    ax.set_ylabel("predicted")
    ax.set_title("MAC, predicted vs identified" + ("\n(framed: close modes, graded on their common subspace)"
                                                   if ident and _close_groups(model, th) else ""), fontsize=10)
    return _save(fig, path)


def _close_groups(model: RigidBodyModel, thresholds: Thresholds) -> list[tuple[int, ...]]:
    """The predicted modes (0-based) the assessment grades on a shared subspace: groups of two or more."""
    f = [m.frequency_hz for m in model.damped_modes()]
    return sorted({g for g in close_groups(f, thresholds.close_modes_pct) if len(g) > 1})


def own_shape_mac(model: RigidBodyModel, assessment: Assessment) -> list[float]:
    """Per predicted mode, the MAC of its identified partner with its own predicted shape (NaN: unpaired); the
    assessment's `Match.mac` is on the close group's subspace instead."""
    h = model.sensor_map()
    out = []
    for pm, m in zip(model.damped_modes(), assessment.matches, strict=True):
        if m.identified is None:
            out.append(float("nan"))
        else:
            out.append(float(mac_matrix(h @ np.real(pm.shape), h @ np.real(m.identified.shape))[0, 0]))
    return out


def _limit_lines(ax: Any, centre: float, warn_pct: float, error_pct: float, floor: float | None = None) -> None:
    """The assessment's WARN and ERROR limits about `centre` (% of it; 0 = off) as horizontal lines."""
    for pct, colour, ls, name in ((warn_pct, LEVEL_COLOURS[Level.WARN], "-.", "WARN"),
                                  (error_pct, LEVEL_COLOURS[Level.ERROR], ":", "ERROR")):
        if pct > 0:
            lo, hi = centre * (1 - pct / 100), centre * (1 + pct / 100)
            ax.axhline(hi, color=colour, ls=ls, lw=1.1, label=f"{name} limit ±{pct:g} %")
            if floor is None or lo > floor:
                ax.axhline(lo, color=colour, ls=ls, lw=1.1)


def trend_figure(records: Sequence[Record], quantity: str, path: Path, axis: TimeAxis,
                 thresholds: Thresholds | None = None) -> bytes:
    """Per predicted mode: identified frequency or damping per window with a 2-σ band, the prediction, and the
    WARN/ERROR limits the windows were graded with; on a UTC date axis when the stamps are Unix time (an
    archive's recordings joined only where their windows follow each other)."""
    plt = _pyplot()
    th = thresholds or Thresholds()
    matches0 = records[0][1].matches
    n = len(matches0)
    cols = 3
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(12, 2.9 * rows), squeeze=False, sharex=True)
    centres = np.array([0.5 * (w.start_s + w.end_s) for w, _ in records])
    t, runs = axis.values(centres)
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
        if quantity == "frequency":
            _limit_lines(ax, pred, th.frequency_warn_pct, th.frequency_error_pct)
        else:
            _limit_lines(ax, pred, th.damping_warn_pct, th.damping_error_pct, floor=0.0)
        for j, run in enumerate(runs):
            ax.fill_between(t[run], (val - 2 * std)[run], (val + 2 * std)[run], color="#1565c0", alpha=0.2,
                            label="±2σ" if j == 0 else None)
            ax.plot(t[run], val[run], "o-", color="#1565c0", ms=4 if len(records) < 200 else 2.5,
                    label="identified" if j == 0 else None)
        levels = [mode_level(a, k + 1) for _, a in records]
        bad = [r for r, lv in enumerate(levels) if lv >= Level.WARN and np.isfinite(val[r])]
        if bad:
            ax.scatter([t[r] for r in bad], val[bad], s=40, facecolors="none",
                       edgecolors=[LEVEL_COLOURS[levels[r]] for r in bad], lw=1.5, zorder=3)
        ax.set_title(f"mode {m0.index} ({m0.label})", fontsize=10)
        ax.set_ylabel("frequency (Hz)" if quantity == "frequency" else "damping (%)")
        ax.grid(alpha=0.3)
        axis.format(ax, centres)
        if k == 0:
            ax.legend(fontsize=7, loc="best")
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel(axis.label("window centre", centres))
    if quantity == "frequency":
        rule = (f"WARN beyond ±{th.frequency_warn_pct:g} %, ERROR beyond ±{th.frequency_error_pct:g} % of the "
                f"prediction" + (f", each only when also beyond {th.frequency_sigma:g} σ of the window's estimate"
                                 if th.frequency_sigma > 0 else ""))
    else:
        rule = (f"WARN beyond ±{th.damping_warn_pct:g} % of the prediction" if th.damping_warn_pct > 0
                else "no damping limit") + ("" if th.damping_error_pct > 0 else "; no ERROR limit on damping")
    fig.suptitle(f"Identified {quantity} per window (rings: windows graded WARN/ERROR)\n{rule}", y=1.0,
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def z_trend_figure(diagnoses: Sequence[Diagnosis], path: Path, axis: TimeAxis,
                   labels: Sequence[str] = ()) -> bytes:
    """Per mode the diagnosis' normalised frequency deviation z = (f - f_ref) / σ per window (alarms ringed); on
    a UTC date axis when the stamps are Unix time."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ends = np.array([d.time_s for d in diagnoses])
    t, runs = axis.values(ends)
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
    ax.set_xlabel(axis.label("window end", ends))
    axis.format(ax, ends)
    ax.set_ylabel("z (σ)")
    ax.set_title(f"Normalised frequency deviation against the {diagnoses[-1].reference} (rings: chart alarm)")
    ax.legend(fontsize=7, ncol=3, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _diagnosis_section(diagnoses: Sequence[Diagnosis], axis: TimeAxis,
                       windows: Sequence[tuple[float, float]] = ()) -> list[str]:
    """The last diagnosis in words, since when it stands (`windows`: the analysed windows' (start, end), to name
    the window of the estimated change point), its most likely places of change, and how the windows were
    diagnosed."""
    e = html.escape
    d = diagnoses[-1]
    kinds = [x.kind for x in diagnoses]
    counts = ", ".join(f"{k}: {kinds.count(k)}" for k in dict.fromkeys(kinds))
    parts = ["<h2>Diagnosis</h2><table><tr><th>level</th><th>diagnosis (last window)</th></tr>",
             f"<tr>{_level_cell(d.level)}<td>{e(d.message)}</td></tr></table>"]
    parts += _since_when(diagnoses, axis, windows)
    parts.append(f"<p>Compared with the {e(d.reference)}; {d.n_windows} window(s) combined; residual "
                 f"(χ²/dof) {_fmt(d.residual, '.2f')} against {_fmt(d.null_residual, '.2f')} for no change; "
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
            parts.append(f"<tr><td>{e(c.name)}</td><td>{e(c.axis)}</td><td>{_fmt(c.change_pct, '+.1f')}"
                         f"</td><td>{_fmt(lo, '+.1f')} … {_fmt(hi, '+.1f')}</td><td>{_fmt(c.probability, '.2f')}"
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


def _mac_note(records: Sequence[Record], model: RigidBodyModel, thresholds: Thresholds) -> list[str]:
    """Where the graded (close-mode subspace) MAC differs from the MAC with the mode's own predicted shape: why,
    with both medians per mode."""
    groups = _close_groups(model, thresholds)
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
                        f"<td>{_fmt(float(np.median(graded[seen, i])), '.3f')}</td>"
                        f"<td>{_fmt(float(np.median(own[seen, i])), '.3f')}</td>"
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


def named_places(model: RigidBodyModel, diagnosis: Diagnosis | None) -> list[tuple[str, np.ndarray, bool]]:
    """Where the diagnosis puts the change, to mark in the sketches: (label, position, primary) per place; the
    places its most probable hypothesis names first (both supports of a two-support change), then those it
    cannot tell apart from them (`equivalent`, not primary). Empty for no change or a sensor fault."""
    if diagnosis is None or diagnosis.kind in ("none", "sensor"):
        return []
    changes: Sequence[SupportChange] = (diagnosis.payload,) if diagnosis.payload else diagnosis.supports
    if not changes:
        return []
    top = [c for c in changes if c.probability == changes[0].probability][:2] if diagnosis.kind == "support" \
        else [changes[0]]
    by_name = {s.name: s.position for s in model.facility.supports}
    out: list[tuple[str, np.ndarray, bool]] = []
    for c in top:
        where = by_name.get(c.name, np.asarray(c.location, float) if c.location is not None else None)
        if where is not None:
            out.append((f"{c.name} {c.axis} {c.change_pct:+.0f} %", np.asarray(where, float), True))
        out += [(name, by_name[name], False) for name in c.equivalent if name in by_name]
    return out


def mode_shape_figure(assessment: Assessment, model: RigidBodyModel, path: Path,
                      named: Sequence[tuple[str, np.ndarray, bool]] = ()) -> bytes:
    """A 3-D sketch per predicted mode: block at rest (grey), predicted shape (red), identified shape (blue), and
    the places the diagnosis names (`named_places`) ringed."""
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
        for n, (label, p, primary) in enumerate(named):
            ax.scatter(*p, marker="o", s=170 if primary else 90, facecolors="none", edgecolors=NAMED_COLOUR,
                       lw=2.2 if primary else 1.0, depthshade=False,
                       label="named by the diagnosis" if n == 0 else None)
            if primary:
                ax.text(*(p + np.array([0.0, 0.0, 0.1 * size])), label.split()[0], color=NAMED_COLOUR, fontsize=7,
                        ha="center")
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
    title = "Rigid-body mode shapes on the block (displacements exaggerated)"
    if named:
        title += "; ringed: " + ", ".join(label for label, _, primary in named if primary)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# --- page -----------------------------------------------------------------------------------------------------
def _fmt(x: float | None, spec: str) -> str:
    return "–" if x is None or not np.isfinite(x) else format(x, spec)


def _level_cell(level: Level) -> str:
    return f'<td style="color:white;background:{LEVEL_COLOURS[level]};text-align:center">{level.name}</td>'


def _status_matrix(records: Sequence[Record], axis: TimeAxis) -> list[str]:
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


def _provenance(records: Sequence[Record], model: RigidBodyModel, axis: TimeAxis, generated: datetime,
                facility_file: str | None, facility_sha256: str | None, thresholds: Thresholds,
                diagnosis: DiagnosisConfig | None, settings: Sequence[tuple[str, str]]) -> list[str]:
    """When the page was made, what the recording spans, from which facility file, with which settings and
    thresholds: what a reader needs to trust, repeat or compare it."""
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
    rows = [*settings, *((f.name, _setting(getattr(thresholds, f.name))) for f in fields(thresholds))]
    if diagnosis is not None:
        rows += [(f"diagnosis {name}", _setting(getattr(diagnosis, name)))
                 for name in ("use_model_reference", "model_uncertainty_pct", "model_tolerance_pct", "gross_z",
                              "error_change_pct", "error_min_probability", "min_delta_chi2")]
        rows.append(("diagnosis false_alarm_days", _setting(diagnosis.trend.false_alarm_days)))
    parts.append("<details open><summary>Settings and thresholds of this analysis</summary><table><tr><th>name</th>"
                 "<th>value</th></tr>" + "".join(f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in rows)
                 + "</table></details>")
    return parts


def _setting(value: object) -> str:
    if isinstance(value, Level):
        return value.name
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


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
                                       [m.label for m in model.damped_modes()])))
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
    parts += _provenance(records, model, axis, generated or datetime.now(timezone.utc), facility_file,
                         facility_sha256, th, diagnosis_config, settings)
    parts += [f"<p style='color:#c62828'>{e(n)}</p>" for n in notes]
    if dates:
        parts += _archive_section(records, recordings)
    if diagnoses:
        parts += _diagnosis_section(diagnoses, axis, [(w.start_s, w.end_s) for w, _ in records])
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
    parts += _mac_note(records, model, th)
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
                         f"<td>{m.predicted_hz:.4f}</td><td>{_fmt(idm.frequency_hz if idm else None, '.4f')}</td>"
                         f"<td>{_fmt(m.deviation_pct, '+.2f')}</td><td>{_fmt(m.mac, '.3f')}</td>"
                         f"<td>{_fmt(100 * idm.damping_ratio if idm else None, '.2f')}</td>"
                         f"{_level_cell(mode_level(a, m.index))}</tr>")
    parts.append("</table>")
    parts += _status_matrix(records, axis)
    parts.append("<h2>Diagnostics of the last window</h2><table><tr><th>name</th><th>level</th>"
                 "<th>message</th></tr>")
    for s in records[-1][1].statuses if records else ():
        parts.append(f"<tr><td>{e(s.name)}</td>{_level_cell(s.level)}<td>{e(s.message)}</td></tr>")
    parts.append("</table></body></html>")
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page
