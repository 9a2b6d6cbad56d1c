"""Identification and grading on generated blocks of the hard classes (known truth, fixed seeds): heavily and
non-proportionally damped, close pairs, three sensors, rotated sensors; and short windows on the reference block.

Seeds: per class the first (from 1) whose sample rate is at most 200 Hz (a fast simulation), plus heavy-damping
seed 2, six modes at 12-22 % damping within a factor 1.55 in frequency, which one 600 s window cannot separate:
there the point is honest reporting, not identification.
"""

import numpy as np
import pytest

from isolation_monitor.core.modal import mac_matrix, subspace_share
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.results import Level
from isolation_monitor.core.sim.generator import generate_facility
from isolation_monitor.core.sim.simulate import simulate

WINDOW_S = 600.0
CASES = [("heavy_damping", 4), ("close_pair", 1), ("close_damped", 1), ("three_sensors", 2),
         ("rotated_sensors", 1), ("heavy_damping", 2)]


@pytest.fixture(scope="module", params=CASES, ids=[f"{k}-{s}" for k, s in CASES])
def case(request):
    """(generated facility, pipeline, its window of 600 s healthy data, the graded window)."""
    kind, seed = request.param
    g = generate_facility(seed, kind)
    rec = g.simulate(WINDOW_S, seed=1)
    pipeline = ModalPipeline(g.model, g.fs)
    window = pipeline.identify(rec.t, rec.data)
    service = MonitorService(g.model, diagnosis=diagnosis_config("auto", window_step_s=300.0, expected_windows=1))
    return g, pipeline, window, service.grade(window)


def _matches(g, pipeline, window):
    """Per true mode the identified mode standing for it (one-to-one, within 5 % and with at least half of its
    shape in the span of the true modes overlapping it), or None."""
    h = pipeline.sensor_map
    truth = g.truth
    tf = np.array([m.frequency_hz for m in truth])
    tz = np.array([m.damping_ratio for m in truth])
    ts = np.array([h @ m.shape for m in truth])
    taken, out = set(), []
    for i in np.argsort(tz):
        group = [j for j in range(tf.size) if abs(tf[j] - tf[i]) < max(0.03 * tf[i], tz[i] * tf[i] + tz[j] * tf[j])]
        best = None
        for k, m in enumerate(window.modes):
            share = subspace_share((h @ m.shape)[None], ts[group])[0]
            if k in taken or abs(m.frequency_hz / tf[i] - 1) > 0.05 or share < 0.5:
                continue
            if best is None or abs(m.frequency_hz - tf[i]) < abs(window.modes[best].frequency_hz - tf[i]):
                best = k
        if best is not None:
            taken.add(best)
        out.append((int(i), best))
    return sorted(out)


def _resolvable(g):
    """True modes whose Au-law σ in one window is below a quarter of the distance to the nearest other mode."""
    f = np.array([m.frequency_hz for m in g.truth])
    z = np.array([m.damping_ratio for m in g.truth])
    au = f * np.sqrt(z / (2 * np.pi * f * WINDOW_S))
    nearest = np.array([np.min(np.abs(np.delete(f, i) - f[i])) for i in range(f.size)])
    return au < 0.25 * nearest


def test_resolvable_modes_are_found_within_their_uncertainty(case):
    g, pipeline, window, _ = case
    if g.kind == "heavy_damping" and g.seed == 2:
        pytest.skip("six overlapping modes at 12-22 %: the honest-reporting case")
    h = pipeline.sensor_map
    for i, k in _matches(g, pipeline, window):
        mode = g.truth[i]
        if not _resolvable(g)[i]:
            continue
        assert k is not None, f"{g.facility.name}: mode {i + 1} at {mode.frequency_hz:.3f} Hz not found"
        got = window.modes[k]
        err = abs(got.frequency_hz / mode.frequency_hz - 1)
        assert err < max(0.02 if mode.damping_ratio > 0.1 else 0.01, 4 * got.frequency_std_hz / mode.frequency_hz)
        nearest = min(abs(m.frequency_hz / mode.frequency_hz - 1) for m in g.truth if m is not mode)
        if nearest > 0.03:
            assert mac_matrix(h @ got.shape, h @ mode.shape)[0, 0] > 0.9


def test_every_mode_is_found_or_reported_unresolved(case):
    g, pipeline, window, _ = case
    reported = {k for u in window.unresolved for k in u.modes}
    for i, k in _matches(g, pipeline, window):
        assert k is not None or i + 1 in reported, f"{g.facility.name}: mode {i + 1} neither found nor reported"
    for u in window.unresolved:
        assert u.reason and (u.identified < len(u.modes) or u.window_needed_s > WINDOW_S * 0.9)
        assert np.isnan(u.window_needed_s) or u.window_needed_s > 0


def test_a_healthy_block_grades_without_alarm(case):
    g, _, _, graded = case
    bad = [(s.name, s.message) for s in graded.statuses if s.level > Level.OK]
    assert not bad, f"{g.facility.name}: {bad}"
    assert graded.isolation_ok and graded.diagnosis.kind == "none"


@pytest.mark.parametrize("fs", [25.0, 200.0])
def test_short_windows_widen_uncertainty_instead_of_alarming(model, fs):
    """A healthy 200 s recording in 60 s windows (50 % overlap): no ERROR, no diagnosis, no bridge; modes the
    windows are too short to separate (surge/sway 0.8 %, roll/heave 2.5 % apart) are reported as such."""
    rec = simulate(model, 200.0, fs, seed=2)
    windows = ModalPipeline(model, fs, PipelineConfig(window_s=60.0)).push(rec.t, rec.data)
    service = MonitorService(model, diagnosis=diagnosis_config("auto", window_step_s=30.0, expected_windows=5))
    assert len(windows) == 5
    for w in windows:
        graded = service.grade(w)
        assert graded.isolation_ok and graded.diagnosis.kind == "none", graded.diagnosis.message
        assert max(s.level for s in graded.statuses) < Level.ERROR
        assert any(set(u.modes) == {4, 5} and u.window_needed_s > 60.0 for u in w.unresolved)


@pytest.mark.parametrize(("window_s", "seed", "duration_s"), [(300.0, 4, 600.0), (60.0, 3, 300.0)],
                         ids=["300s-seed4", "60s-seed3"])
def test_short_windows_against_the_model_widen_the_shape_sigma(model, window_s, seed, duration_s):
    """Healthy reference block, model reference, windows shorter than the 600 s the shape σ was measured on:
    no diagnosis, no ERROR. 300 s seed 4 is the archived false alarm (ERROR "support S12 z stiffness −32.3 %",
    likelihood ratio 48.6 > 33.8, with the shape σ fixed and the undamped reference); 60 s seed 3 is diagnosed
    twice when only the shape σ stays fixed."""
    rec = simulate(model, duration_s, 25.0, seed=seed)
    windows = ModalPipeline(model, 25.0, PipelineConfig(window_s=window_s)).push(rec.t, rec.data)
    service = MonitorService(model, diagnosis=diagnosis_config("auto", window_step_s=window_s / 2,
                                                               expected_windows=len(windows)))
    assert len(windows) == int((duration_s - window_s) // (window_s / 2)) + 1
    diagnoser = service.diagnoser
    assert diagnoser.config.use_model_reference
    sigma = diagnoser.shape_std(np.full(diagnoser.n_modes, np.nan), window_s)
    assert np.all(sigma > diagnoser.config.shape_std)  # wider than in the 600 s windows it was measured on
    for w in windows:
        graded = service.grade(w)
        assert graded.diagnosis.kind == "none", f"{w.start_s:g} s: {graded.diagnosis.message}"
        assert graded.isolation_ok and max(s.level for s in graded.statuses) < Level.ERROR
        assert diagnoser.glr < 0.5 * diagnoser.glr_limit
