"""The shape likelihood-ratio detector against a learnt baseline: calibrated shape scatter, known-truth data."""

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.monitor.diagnoser import Diagnoser, DiagnosisConfig
from isolation_monitor.core.monitor.trend import BaselineConfig, shape_metric
from isolation_monitor.core.results import Level
from isolation_monitor.testing import diagnose_until_alarm, scaled_support, synthetic_windows

STEP = 300.0


def implied_covariance(metric: np.ndarray, scale: float) -> np.ndarray:
    """The channel-space covariance a whitening A stands for: scale² (A Aᵀ)⁺."""
    return scale**2 * np.linalg.pinv(metric @ metric.T)


def test_shape_metric_recovers_an_anisotropic_scatter():
    # Deviations in a 4-dimensional range of 6 channels, tangent to the mean shape: σ 0.08 along one
    # direction, 0.02 along the two others; 2000 seeded windows recover the covariance within 10 %.
    rng = np.random.default_rng(3)
    basis = np.linalg.qr(rng.standard_normal((6, 4)))[0]
    mean = basis @ np.array([1.0, 0.0, 0.0, 0.0])
    tangent = basis[:, 1:]
    truth = tangent @ np.diag([0.08, 0.02, 0.02]) ** 2 @ tangent.T
    dev = rng.multivariate_normal(np.zeros(6), truth, size=2000)
    metric = shape_metric(dev, mean, basis, scale=0.05, floor=0.01)
    assert metric.shape == (6, 3)
    got = implied_covariance(metric, 0.05)
    assert np.linalg.norm(got - truth) / np.linalg.norm(truth) < 0.1
    assert np.allclose(got @ mean, 0.0, atol=1e-12)  # unit shapes do not vary along themselves
    # The floor lifts the small eigenvalues to that fraction of the mean (the largest is kept).
    raw = np.linalg.eigvalsh(got)[-3:]
    floored = np.linalg.eigvalsh(implied_covariance(shape_metric(dev, mean, basis, 0.05, floor=0.5), 0.05))[-3:]
    assert np.allclose(floored, np.maximum(raw, 0.5 * raw.mean()), rtol=1e-6)
    assert shape_metric(dev[:5], mean, basis, 0.05) is None  # too few windows to say


def test_baseline_learns_the_scatter_of_mixed_close_modes(model, localiser):
    # Synthetic windows whose close modes (roll/heave 2.5 %, surge/sway 0.7 % apart) mix by 0.15 rad: the
    # baseline's whitening puts heave's scatter along roll's shape, of the size put in (within 25 %).
    rng = np.random.default_rng(5)
    ws = synthetic_windows(model, STEP * np.arange(1, 401), rng, shape_std=0.01, mixing_std=0.15, p_missing=0.0)
    d = Diagnoser(model, DiagnosisConfig(baseline=BaselineConfig(min_windows=400, max_windows=400)), localiser)
    for w in ws:
        d.observe(w)
    st = d.baseline.statistics()
    f0, s0 = localiser.family.f0, localiser.family.s0
    i = int(np.argmin(np.abs(f0 - 1.40)))  # heave; its partner roll at 1.37 Hz
    j = int(np.argmin(np.abs(f0 - 1.366)))
    cov = implied_covariance(st.shape_metric[i], st.window_shape_std[i])
    partner = s0[j] - (s0[j] @ st.shape[i]) * st.shape[i]
    partner /= np.linalg.norm(partner)
    along = partner @ cov @ partner
    assert along == pytest.approx(0.15**2 * (1 - (s0[i] @ s0[j]) ** 2), rel=0.25)
    top = np.linalg.eigh(cov)[1][:, -1]
    assert abs(top @ partner) > 0.95  # the largest scatter lies along the partner


@pytest.fixture(scope="module")
def mixed_run(model, localiser):
    """6 h learning + 24 h of healthy windows whose close modes mix (0.15 rad, other shape scatter 0.02): the
    learnt diagnoser and its likelihood ratios, whitened and, for the same windows, with an isotropic shape σ."""
    rng = np.random.default_rng(11)
    d = Diagnoser(model, DiagnosisConfig(), localiser)
    whitened, isotropic = [], []
    for w in synthetic_windows(model, STEP * np.arange(1, 361), rng, shape_std=0.02, mixing_std=0.15):
        d.observe(w)
        if d.baseline.ready:
            ref = replace(d.reference()[0], shape_metric=None)
            recent = [r.observation for r in d.recent]
            obs = [d.combine(recent[-n:]) for n in d.config.glr_spans if n <= len(recent)]
            whitened.append(d.glr)
            isotropic.append(max(localiser.likelihood_ratios(obs, ref)))
    return d, np.array(whitened), np.array(isotropic), rng


def test_whitened_detector_keeps_quiet_where_an_isotropic_one_alarms(mixed_run):
    d, whitened, isotropic, _ = mixed_run
    assert d.glr_limit == pytest.approx(1.25 * d.glr_nominal)
    assert whitened.size >= 288 and np.all(whitened < d.glr_nominal)  # 24 h: not even the nominal limit
    # The same windows graded with an isotropic shape σ: a tail 2-3x heavier (at the nominal limit: 32.2 against
    # 32.7 with the scatter per rank − 1 direction; beyond the learnt limit while it was divided by the rank).
    assert np.percentile(isotropic, 99) > 2 * np.percentile(whitened, 99) and isotropic.max() > 2 * whitened.max()


def test_whitened_detector_finds_and_names_a_support_loss(mixed_run, model):
    d, _, _, rng = mixed_run
    faulty = scaled_support(model, "S13", "z", 0.75)
    t = STEP * np.arange(361, 373)
    results = diagnose_until_alarm(d, synthetic_windows(faulty, t, rng, shape_std=0.02, mixing_std=0.15))
    first = next(i for i, r in enumerate(results) if r is not None and r.kind != "none")
    assert first <= 3 and d.glr > d.glr_limit
    # Named on S13's side: S13 or a neighbour (S11, S15) leads and S13 is among the two leading changes; which of
    # the neighbours leads can turn on one seed's noise (see test_diag_diagnoser.py's properties over 20 seeds).
    last = results[-1]
    assert last.kind == "support" and last.supports[0].name in {"S11", "S13", "S15"}
    assert "S13" in [s.name for s in last.supports[:2]]


def test_a_window_claiming_too_small_a_sigma_is_not_a_change(model, localiser):
    # Healthy scatter but every σ reported 10x too small: against the baseline no σ counts as less than half its
    # median, so the window is not the 10 σ excursion it claims to be.
    rng = np.random.default_rng(21)
    d = Diagnoser(model, DiagnosisConfig(), localiser)
    for w in synthetic_windows(model, STEP * np.arange(1, 81), rng, p_missing=0.0):
        d.update(w)
    w = synthetic_windows(model, STEP * np.arange(81, 82), rng, p_missing=0.0)[0]
    overconfident = replace(w, modes=tuple(replace(m, frequency_std_hz=m.frequency_std_hz / 10) for m in w.modes))
    median = d.baseline.statistics().reported_std_hz
    assert np.all(d.pair(overconfident, d.reference()[0]).frequency_std_hz >= 0.5 * median)
    assert d.update(overconfident).level == Level.OK


def test_against_the_model_a_recording_after_the_change_is_tested_as_a_whole(model, localiser):
    """`glr_all_windows` (the drivers' model reference): 11 windows of a block that changed before the recording
    began are tested over all 11, not only the last 8; the limit pays for the one more span (Bonferroni)."""
    from isolation_monitor.core.monitor.service import diagnosis_config

    config = diagnosis_config("model")
    assert config.glr_all_windows
    faulty = scaled_support(model, "S07", "z", 0.85)
    windows = synthetic_windows(faulty, STEP * np.arange(2, 13), np.random.default_rng(4), shape_std=0.03)
    spans, limits = {}, {}
    for whole in (True, False):
        d = Diagnoser(model, replace(config, glr_all_windows=whole), localiser)
        for w in windows:
            d.update(w)
        spans[whole], limits[whole] = d.glr_span, d.glr_limit
    assert spans[True] == 11 and spans[False] <= 8
    assert limits[False] < limits[True] < limits[False] + 1.0
