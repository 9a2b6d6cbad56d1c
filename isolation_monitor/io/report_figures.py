"""The report's figures (PNG via matplotlib, Agg): stabilisation diagram, singular values, MAC matrix, frequency,
damping and z trends, the 3-D mode-shape sketch, isolation effectiveness; and `TimeAxis`, the one x-axis
convention of every chart: each window is plotted at its END (what the diagnosis' `time_s`, "since when" and the
tables' times refer to), in UTC when the stamps are Unix time."""

from __future__ import annotations

import io
import itertools
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ..core.frames import block_box, box_edges, displaced
from ..core.modal import close_groups, mac_matrix
from ..core.model.rigid_body import RigidBodyModel, rigid_map
from ..core.monitor.assess import Assessment, Thresholds
from ..core.monitor.diagnoser import DiagnosisConfig
from ..core.monitor.diagnosis import Diagnosis, SupportChange
from ..core.monitor.summary import Record, mode_level
from ..core.results import Level, WindowResult
from ..core.timebase import UNIX_TIME_FROM_S, utc  # the time rule (Unix time or seconds)

LEVEL_COLOURS = {Level.OK: "#2e7d32", Level.WARN: "#ef6c00", Level.ERROR: "#c62828", Level.STALE: "#757575"}
# Where to look from, by a mode's dominant motion (u, v, w, θx, θy, θz): across the motion, so it shows.
VIEWS = ({"elev": 20, "azim": -80}, {"elev": 20, "azim": -15}, {"elev": 15, "azim": -70},
         {"elev": 15, "azim": -15}, {"elev": 15, "azim": -80}, {"elev": 75, "azim": -70})
# Where to look from, by a mode's dominant motion (u, v, w, θx, θy, θz): across the motion, so it shows.
VIEWS = ({"elev": 20, "azim": -80}, {"elev": 20, "azim": -15}, {"elev": 15, "azim": -70},
         {"elev": 15, "azim": -15}, {"elev": 15, "azim": -80}, {"elev": 75, "azim": -70})


# Where to look from, by a mode's dominant motion (u, v, w, θx, θy, θz): across the motion, so it shows.
VIEWS = ({"elev": 20, "azim": -80}, {"elev": 20, "azim": -15}, {"elev": 15, "azim": -70},
         {"elev": 15, "azim": -15}, {"elev": 15, "azim": -80}, {"elev": 75, "azim": -70})


NAMED_COLOUR = "#d50000"
# Where to look from, by a mode's dominant motion (u, v, w, θx, θy, θz): across the motion, so it shows.
VIEWS = ({"elev": 20, "azim": -80}, {"elev": 20, "azim": -15}, {"elev": 15, "azim": -70},
         {"elev": 15, "azim": -15}, {"elev": 15, "azim": -80}, {"elev": 75, "azim": -70})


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


_KEPT: list[list[Any]] = []  # figures kept open for inspection (`kept_figures`)


def _save(fig, path: Path) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    if _KEPT:
        _KEPT[-1].append(fig)
    else:
        _pyplot().close(fig)
    data = buf.getvalue()
    path.write_bytes(data)
    return data


@contextmanager
def kept_figures() -> Iterator[list[Any]]:
    """The figures drawn inside the block, kept open (their artists can be inspected), closed on exit."""
    figs: list[Any] = []
    _KEPT.append(figs)
    try:
        yield figs
    finally:
        _KEPT.remove(figs)
        for fig in figs:
            _pyplot().close(fig)


def fmt(x: float | None, spec: str) -> str:
    """A number for a table or a label; '–' for none or not finite."""
    return "–" if x is None or not np.isfinite(x) else format(x, spec)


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
        for group in close_mode_groups(model, th):
            lo, hi = min(group), max(group)
            ax.add_patch(_pyplot().Rectangle((-0.5, lo - 0.5), len(ident), hi - lo + 1, fill=False,
                                             ec=LEVEL_COLOURS[Level.WARN], lw=2, ls="--", clip_on=False))
            own = own_shape_mac(model, assessment)
            for i in group:
                m = assessment.matches[i]
                if abs(m.mac - own[i]) >= MAC_NOTE_DIFFERENCE:
                    ax.text(len(ident) - 0.35, i, f"graded {fmt(m.mac, '.2f')}", va="center", fontsize=8,
                            color=LEVEL_COLOURS[Level.WARN])
    else:
        ax.text(0.5, 0.5, "no identified modes", ha="center", transform=ax.transAxes)
    ax.set_yticks(range(len(pred)), [f"{m.index} {m.label} {m.frequency_hz:.3f} Hz" for m in pred])
    ax.set_xlabel("identified")
    ax.set_ylabel("predicted")
    ax.set_title("MAC, predicted vs identified" + ("\n(framed: close modes, graded on their common subspace)"
                                                   if ident and close_mode_groups(model, th) else ""), fontsize=10)
    return _save(fig, path)


def close_mode_groups(model: RigidBodyModel, thresholds: Thresholds) -> list[tuple[int, ...]]:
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
    ends = np.array([w.end_s for w, _ in records])  # one convention in every chart: the window's end
    t, runs = axis.values(ends)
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
            low = val - 2 * std if quantity == "frequency" else np.maximum(val - 2 * std, 0.0)  # ζ ≥ 0
            ax.fill_between(t[run], low[run], (val + 2 * std)[run], color="#1565c0", alpha=0.2,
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
        axis.format(ax, ends)
        if k == 0:
            ax.legend(fontsize=7, loc="best")
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel(axis.label("window end", ends))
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


def z_limits(n_modes: int, config: DiagnosisConfig | None = None) -> tuple[float, float]:
    """The diagnosis' alarm limits on the per-window z (σ): a single window beyond `gross_z` is a change at once;
    a sustained mean z beyond the second value makes the EWMA chart alarm (its limit L·σ_EWMA in steady state, in
    z units: the chart runs on z / √(1 + 2ρ) for overlapping windows), from the same false-alarm rate
    (`core.monitor.trend.TrendMonitor`). Without a learnt baseline's guard band."""
    from ..core.monitor.trend import TrendMonitor

    cfg = config or DiagnosisConfig()
    trend = TrendMonitor(max(n_modes, 1), cfg.trend)
    lam = cfg.trend.ewma_lambda
    sustained = trend.ewma_limit * math.sqrt(lam / (2 - lam)) * math.sqrt(1 + 2 * cfg.trend.window_correlation)
    return float(cfg.gross_z), float(sustained)


def z_trend_figure(diagnoses: Sequence[Diagnosis], path: Path, axis: TimeAxis,
                   labels: Sequence[str] = (), config: DiagnosisConfig | None = None) -> bytes:
    """Per mode the diagnosis' normalised frequency deviation z = (f - f_ref) / σ per window end, its alarm
    limits (`z_limits`: the single-window and the sustained-shift limit) and the chart alarms ringed; on a UTC
    date axis when the stamps are Unix time."""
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
    gross, sustained = z_limits(len(diagnoses[0].z), config)
    for value, colour, ls, text in ((sustained, LEVEL_COLOURS[Level.WARN], "-.",
                                     f"sustained-shift limit ±{sustained:.2g} σ (EWMA chart)"),
                                    (gross, LEVEL_COLOURS[Level.ERROR], ":", f"single-window limit ±{gross:g} σ")):
        ax.axhline(value, color=colour, ls=ls, lw=1.1, label=text)
        ax.axhline(-value, color=colour, ls=ls, lw=1.1)
    finite = np.abs(np.array([d.z for d in diagnoses], float))
    top = max(float(np.nanmax(finite, initial=0.0)), gross) * 1.1
    ax.set_ylim(-top, top)
    ax.axhline(0, color="#757575", lw=0.8)
    ax.set_xlabel(axis.label("window end", ends))
    axis.format(ax, ends)
    ax.set_ylabel("z (σ)")
    ax.set_title(f"Normalised frequency deviation against the {diagnoses[-1].reference} (rings: chart alarm)")
    ax.legend(fontsize=7, ncol=3, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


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
    from matplotlib.ticker import MaxNLocator

    plt = _pyplot()
    cg = model.mass_properties.cg
    lo, hi = block_box(model.facility)
    size = float(np.max(hi - lo))
    edges = box_edges(lo, hi)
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
                da, db = displaced(np.array([a, b]), shape, cg, scale)
                ax.plot(*np.c_[da, db], color=colour, ls=ls, lw=1.3, label=label if n == 0 else None)
        text = f"{pm.frequency_hz:.3f} Hz predicted"
        if match.identified is not None:
            text += f"\n{match.identified.frequency_hz:.3f} Hz identified, MAC {match.mac:.2f}"
        ax.set_title(f"mode {pm.index}: {pm.label}\n{text}", fontsize=9)
        aspect = np.maximum(hi - lo, 0.2 * size)
        ax.set_box_aspect(tuple(aspect), zoom=0.78)  # room for the axis labels inside the cell
        view = VIEWS[int(np.argmax(pm.energy))]
        ax.view_init(**view)
        # few ticks on a short axis, so its labels do not run into each other; no label for an axis seen end-on
        for axis3, name, extent in ((ax.xaxis, "x", aspect[0]), (ax.yaxis, "y", aspect[1]), (ax.zaxis, "z",
                                                                                           aspect[2])):
            axis3.set_major_locator(MaxNLocator(nbins=max(2, min(6, round(6 * extent / size)))))
            if not (name == "z" and view["elev"] > 60):
                axis3.set_label_text(f"{name} (m)", fontsize=7)
        ax.tick_params(labelsize=6, pad=1)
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
