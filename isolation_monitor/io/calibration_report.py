"""HTML report of a calibration: residuals per mode before and after, parameters with their 95 % intervals and
priors, parameter correlations, and the warnings (PNG figures, also embedded so the page is one file)."""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from ..core.model.calibrate import Calibration
from ..core.model.measured import ModalData
from .report_figures import _pyplot, _save
from .report_tables import figure_html


def residual_figure(cal: Calibration, path: Path) -> bytes:
    """Frequency deviation from the measured modes (%), design vs calibrated, with the measurement's ±2σ."""
    plt = _pyplot()
    res = cal.residuals
    x = np.arange(len(res))
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    two_sigma = [200 * r.measured_std_hz / r.measured_hz for r in res]
    ax.bar(x, two_sigma, width=0.8, bottom=[-s for s in two_sigma], color="#ddd", label="measured ± 2σ")
    ax.bar(x - 0.18, [r.design_deviation_pct for r in res], width=0.34, color="#c62828", label="design model")
    ax.bar(x + 0.18, [r.calibrated_deviation_pct for r in res], width=0.34, color="#2e7d32", label="calibrated model")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xticks(x, [f"{r.index}\n{r.label}\n{r.measured_hz:.3f} Hz" for r in res], fontsize=8)
    ax.set_ylabel("model − measured (%)")
    ax.set_title("Frequency residual per measured mode")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def parameter_figure(cal: Calibration, path: Path) -> bytes:
    """Each parameter in units of its prior's σ from the design (so factors, masses and positions share one
    axis): the prior's 95 % band, the calibrated value and its 95 % interval, the value written beside it."""
    plt = _pyplot()
    params = cal.parameter_set.parameters
    n = len(params)
    fig, ax = plt.subplots(figsize=(7.5, 0.38 * n + 1.3))
    y = np.arange(n)[::-1]
    ax.axvspan(-1.96, 1.96, color="#eee", label="prior: design ± 1.96 τ")
    for yi, p, e in zip(y, params, cal.parameters, strict=True):
        z, half = (e.theta - p.prior_mean) / p.prior_std, 1.96 * e.std / p.prior_std
        ax.errorbar([z], [yi], xerr=[[half], [half]], fmt="o", color="#1565c0", capsize=3,
                    label="calibrated, 95 %" if yi == y[0] else None)
        unit = f" {p.unit}" if p.unit else ""
        ax.annotate(f"{e.value:.4g}{unit} ({e.interval[0]:.4g} … {e.interval[1]:.4g})", (min(z + half, 4.0), yi),
                    xytext=(6, 0), textcoords="offset points", va="center", fontsize=7)
    ax.axvline(0.0, color="k", lw=0.6)
    ax.set_xlim(-4.5, 7.5)
    ax.set_yticks(y, [p.name for p in params], fontsize=8)
    ax.set_xlabel("(θ − design) / prior σ; intervals wider than the axis are cut")
    ax.set_title("Parameters")
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    return _save(fig, path)


def correlation_figure(cal: Calibration, path: Path) -> bytes:
    plt = _pyplot()
    names = [e.name for e in cal.parameters]
    n = len(names)
    fig, ax = plt.subplots(figsize=(0.45 * n + 2.5, 0.45 * n + 1.8))
    im = ax.imshow(cal.correlation, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(n), names, rotation=70, fontsize=7)
    ax.set_yticks(range(n), names, fontsize=7)
    for i in range(n):
        for j in range(n):
            if i != j and abs(cal.correlation[i, j]) >= 0.5:
                ax.text(j, i, f"{cal.correlation[i, j]:+.2f}", ha="center", va="center", fontsize=6)
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation")
    ax.set_title("Parameter correlations (|r| ≥ 0.5 printed)")
    fig.tight_layout()
    return _save(fig, path)


def _f(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else "-"


def write_calibration_report(out_dir: str | Path, cal: Calibration, data: ModalData, out_file: str) -> Path:
    """`out_dir/index.html` and its figures; returns the page's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = [("residuals.png", "Frequency residuals, design vs calibrated",
                residual_figure(cal, out / "residuals.png")),
               ("parameters.png", "Parameters with 95 % intervals", parameter_figure(cal, out / "parameters.png"))]
    if len(cal.parameters) > 1:
        figures.append(("correlation.png", "Parameter correlations", correlation_figure(cal, out / "correlation.png")))
    e = html.escape
    dof = max(cal.dof, 1)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>calibration: {e(cal.facility.name)}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1100px}table{border-collapse:collapse;"
             "margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}th{background:#eee}"
             "img{max-width:100%;border:1px solid #ddd}</style></head><body>",
             f"<h1>Calibration of {e(cal.facility.name)}</h1>",
             f"<p>Design file <code>{e(cal.design.source)}</code>; data {e(', '.join(data.source))}; as-built file "
             f"<code>{e(out_file)}</code>. Fit χ²/dof {cal.chi2_design / dof:.3g} with the design, "
             f"{cal.birge:.3g} calibrated ({cal.dof} degrees of freedom).</p>"]
    parts += [f"<p style='color:#ef6c00'>warning: {e(w)}</p>" for w in cal.warnings]
    parts.append("<h2>Modes</h2><table><tr><th>measured mode</th><th>measured (Hz)</th><th>σ (Hz)</th>"
                 "<th>design (Hz)</th><th>deviation (%)</th><th>calibrated (Hz)</th><th>σ (Hz)</th>"
                 "<th>deviation (%)</th>"
                 "<th>MAC design</th><th>MAC calibrated</th><th>damping measured / design / calibrated (%)</th></tr>")
    for r in cal.residuals:
        parts.append(f"<tr><td>{r.index} {e(r.label)}</td><td>{r.measured_hz:.4f}</td><td>{r.measured_std_hz:.4f}"
                     f"</td><td>{r.design_hz:.4f}</td><td>{r.design_deviation_pct:+.2f}</td>"
                     f"<td>{r.calibrated_hz:.4f}</td><td>{_f(r.calibrated_std_hz, '.4f')}</td>"
                     f"<td>{r.calibrated_deviation_pct:+.2f}</td>"
                     f"<td>{_f(r.design_mac, '.3f')}</td><td>{_f(r.calibrated_mac, '.3f')}</td>"
                     f"<td>{_f(100 * r.measured_damping, '.2f')} / {_f(100 * r.design_damping, '.2f')} / "
                     f"{_f(100 * r.calibrated_damping, '.2f')}</td></tr>")
    parts.append("</table><h2>Parameters</h2><table><tr><th>parameter</th><th>design</th><th>calibrated</th>"
                 "<th>95 % interval</th><th>from the data (%)</th></tr>")
    for p, est in zip(cal.parameter_set.parameters, cal.parameters, strict=True):
        unit = f" {p.unit}" if p.unit else ""
        parts.append(f"<tr><td>{e(est.name)}</td><td>{est.design_value:.4g}{unit}</td><td>{est.value:.4g}{unit}</td>"
                     f"<td>{est.interval[0]:.4g} … {est.interval[1]:.4g}{unit}</td>"
                     f"<td>{100 * est.data_share:.0f}</td></tr>")
    parts.append("</table>")
    parts += figure_html(figures)
    parts.append("</body></html>")
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page
