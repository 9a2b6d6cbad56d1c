"""The HTML report reads right: limits on every chart, one x-axis convention, settings collapsed below the diagnosis
with their zeros explained, the effectiveness verdict the model's, damping bands at or above zero, 3-D labels
inside their cells; and the page renders in a real browser with every image loaded."""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_bags_outputs import MODEL, known_records

from isolation_monitor.core.monitor.assess import Thresholds, assess
from isolation_monitor.core.monitor.diagnoser import DiagnosisConfig
from isolation_monitor.core.monitor.diagnosis import Diagnosis, SupportChange
from isolation_monitor.core.monitor.effectiveness import db_text, effectiveness_status, predicted_isolation
from isolation_monitor.core.monitor.summary import summarise
from isolation_monitor.core.results import Level, WindowResult
from isolation_monitor.io.report import write_report
from isolation_monitor.io.report_figures import LEVEL_COLOURS, kept_figures, z_limits

CHROMIUM = "/usr/bin/chromium"


def _diagnosed(records):
    change = SupportChange("S07", "z", -24.8, (-27.0, -22.7), 0.97)
    out = []
    for k, (w, _) in enumerate(records):
        z = tuple(float(v) for v in np.linspace(-1, 1, 6) * (1 + 4 * (k >= 3)))
        alarm = tuple(k >= 3 and abs(v) > 3 for v in z)
        out.append(Diagnosis("none", Level.OK, "no change", w.end_s, z=z, alarm=alarm) if k < 3 else
                   Diagnosis("support", Level.ERROR, "support S07 z", w.end_s, supports=(change,), z=z, alarm=alarm,
                             since_s=records[3][0].end_s, n_windows=k - 2))
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A report of windows with a change in their second half and a wide damping uncertainty, its figures kept."""
    records = []
    for w, _ in known_records():
        modes = tuple(replace(m, damping_std=2.0 * m.damping_ratio) for m in w.modes)  # −2σ would cross zero
        w2 = WindowResult(w.start_s, w.end_s, modes, w.quality, w.stabilisation)
        records.append((w2, assess(MODEL, w2)))
    out = tmp_path_factory.mktemp("report")
    with kept_figures() as figs:
        page = write_report(out, records, MODEL, bag="b", summary=summarise(MODEL, records),
                            diagnoses=_diagnosed(records), thresholds=Thresholds(),
                            diagnosis_config=DiagnosisConfig(), settings=[("window (s)", "60")])
        yield page, records, {f.axes[0].get_title() if f._suptitle is None else f._suptitle.get_text(): f
                              for f in figs}


def _figure(figs, start):
    return next(f for title, f in figs.items() if title.startswith(start))


def test_the_z_trend_draws_its_alarm_limits(report):
    _, _, figs = report
    ax = _figure(figs, "Normalised frequency deviation").axes[0]
    gross, sustained = z_limits(6, DiagnosisConfig())
    assert 0 < sustained < gross == DiagnosisConfig().gross_z
    levels = sorted(round(float(line.get_ydata()[0]), 6) for line in ax.get_lines()
                    if len(set(line.get_ydata())) == 1 and line.get_ydata()[0] != 0)
    assert levels == sorted(round(v, 6) for v in (-gross, -sustained, sustained, gross))
    assert {line.get_color() for line in ax.get_lines() if line.get_linestyle() in ("-.", ":")} \
        == {LEVEL_COLOURS[Level.WARN], LEVEL_COLOURS[Level.ERROR]}


def test_every_chart_puts_a_window_at_its_end(report):
    _, records, figs = report
    ends = np.array([w.end_s for w, _ in records]) - records[0][0].start_s
    for start in ("Identified frequency", "Identified damping", "Normalised frequency deviation"):
        fig = _figure(figs, start)
        for ax in fig.axes:
            for line in ax.get_lines():
                x = np.asarray(line.get_xdata(), float)
                if len(x) == len(ends) and line.get_marker() == "o":
                    np.testing.assert_allclose(x, ends)
            if ax.get_xlabel():
                assert "window end" in ax.get_xlabel() and "centre" not in ax.get_xlabel()


def test_damping_bands_stay_at_or_above_zero(report):
    _, _, figs = report
    fig = _figure(figs, "Identified damping")
    bands = [c for ax in fig.axes for c in ax.collections if c.get_label() == "±2σ"]
    lows = [float(np.min(p.vertices[:, 1])) for c in bands for p in c.get_paths() if len(p.vertices)]
    assert lows and min(lows) >= 0.0


def test_3d_axis_labels_lie_inside_their_cells(report):
    _, _, figs = report
    fig = _figure(figs, "Rigid-body mode shapes")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.name == "3d"]
    assert len(axes) == 6
    for ax in axes:
        others = [o.get_position().transformed(fig.transFigure) for o in axes if o is not ax]
        for axis3 in (ax.xaxis, ax.yaxis, ax.zaxis):  # tick labels of one axis never run into each other
            boxes = [t.get_window_extent(renderer) for t in axis3.get_ticklabels() if t.get_visible() and t.get_text()]
            assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:]), ax.get_title()
            if not axis3.get_ticklabels() or not any(t.get_text() for t in axis3.get_ticklabels()):
                assert not axis3.label.get_text(), f"{ax.get_title()}: a label without ticks floats"
        for label in (ax.xaxis.label, ax.yaxis.label, ax.zaxis.label):
            if not label.get_text():
                continue
            box = label.get_window_extent(renderer)
            assert fig.bbox.contains(box.x0, box.y0) and fig.bbox.contains(box.x1, box.y1), label.get_text()
            assert not any(o.overlaps(box) for o in others), (ax.get_title(), label.get_text())


def test_settings_collapsed_below_the_diagnosis_with_zeros_explained_and_the_models_verdict(report):
    page, _, _ = report
    text = page.read_text()
    assert text.index("<h2>Diagnosis</h2>") < text.index("<details id='settings'>")
    assert "<details id='settings' open" not in text and "<details open" not in text
    row = text[text.index("<td>damping_error_pct</td>"):].split("</tr>")[0]
    assert "0 = off" in row
    row = text[text.index("<td>max_frequency_hz</td>"):].split("</tr>")[0]
    assert f"{MODEL.facility.requirements.max_frequency_hz:g} Hz" in row and "0 = the facility" in row
    pred = predicted_isolation(MODEL)
    verdict = "OK" if pred.meets_requirement else "NOT MET"
    line = text[text.index("<p id='effectiveness'>"):].split("</p>")[0]
    assert f"{db_text(pred.worst_db)} dB" in line and verdict in line
    status = effectiveness_status(MODEL, None, None, MODEL.facility.name)  # what the nodes and analyze publish
    assert verdict in status.message and f"{db_text(pred.worst_db)} dB" in status.message


def render_page(page: Path, out_png: Path | None, profile: Path) -> str:
    """The page's DOM after load in headless Chromium, with a marker listing images that did not load; and a
    screenshot to `out_png`."""
    probe = page.with_name("probe.html")
    probe.write_text(page.read_text().replace("</body>", (
        "<script>window.addEventListener('load', () => { const bad = [...document.images].filter("
        "i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt); const p = document.createElement('pre');"
        "p.id = 'image-check'; p.textContent = 'images ' + document.images.length + ' broken [' + bad.join('|') + ']';"
        "document.body.appendChild(p); });</script></body>")), encoding="utf-8")
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
             "--virtual-time-budget=5000"]
    dom = subprocess.run([*flags, "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
    if out_png is not None:
        subprocess.run([*flags, f"--screenshot={out_png}", "--window-size=1400,5200", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    return dom.stdout


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="no /usr/bin/chromium (Debian: apt-get install chromium)")
def test_the_page_renders_in_a_browser_with_every_image_loaded(report, tmp_path):
    page, _, _ = report
    dom = render_page(page, tmp_path / "page.png", tmp_path / "profile")
    assert 'id="image-check"' in dom, dom[-2000:]
    marker = dom[dom.index('id="image-check">') + len('id="image-check">'):].split("<")[0]
    n = int(marker.split()[1])
    assert n >= 7 and marker.endswith("broken []"), marker
    for section in ("<h2>Diagnosis</h2>", "Summary per predicted mode", "<h2>Windows</h2>", "id=\"settings\"",
                    "id=\"effectiveness\""):
        assert section in dom, section
    png = (tmp_path / "page.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000


