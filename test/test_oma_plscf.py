"""pLSCF (core/oma/plscf.py), the second identification family: closed-form checks on exact correlations of a
known state-space system, and known truth from simulated output-only data over seeds."""

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.oma.plscf import DIRECT_LAGS, PlscfConfig, correlations, half_spectra, plscf, plscf_poles

FS = 20.0
MODES = ((1.0, 0.15), (1.3, 0.20), (2.2, 0.10))  # (Hz, damping ratio): heavily damped, overlapping


def _system(seed=1):
    """Continuous poles, complex shapes (4 outputs) and the state-space pieces of a 3-mode system."""
    rng = np.random.default_rng(seed)
    lam = np.array([complex(-z * 2 * np.pi * f, 2 * np.pi * f * np.sqrt(1 - z * z)) for f, z in MODES])
    phi = rng.normal(size=(4, 3)) + 0.3j * rng.normal(size=(4, 3))
    return lam, phi


def _exact_correlations(lags):
    """R_k = Φ M^k Γ for a modal model with conjugate pairs (real R_k)."""
    lam, phi = _system()
    rng = np.random.default_rng(2)
    big_phi = np.c_[phi, np.conj(phi)]
    g = rng.normal(size=(3, 4)) + 1j * rng.normal(size=(3, 4))
    gamma = np.vstack([g, np.conj(g)])
    mu = np.exp(np.r_[lam, np.conj(lam)] / FS)
    return np.real(np.array([(big_phi * mu**k) @ gamma for k in range(lags)])), phi


def test_exact_half_spectra_give_the_poles_and_shapes():
    """Noise-free half-spectra of a known system: every mode's frequency, damping and complex shape exactly, with
    the exponential window's added decay taken off."""
    cov, phi = _exact_correlations(400)
    freq = np.linspace(0.3, 4.0, 300)
    beta = np.log(100) * FS / 400
    poles = plscf_poles(half_spectra(cov, FS, freq, beta), freq, FS, beta, range(2, 6))
    for p in poles[1:]:  # the lowest order (8 states) already holds the three modes and one spare pair
        for j, (f, z) in enumerate(MODES):
            i = int(np.argmin(np.abs(p.frequency - f)))
            assert p.frequency[i] == pytest.approx(f, rel=1e-6)
            assert p.damping[i] == pytest.approx(z, rel=1e-5)
            assert mac_matrix(phi[:, j], p.shapes[i])[0, 0] > 1 - 1e-8


@pytest.mark.parametrize("lags", [5, DIRECT_LAGS + 40])
def test_correlations_match_the_direct_sums_and_skip_gaps(lags):
    """Both paths (direct products for few lags, FFT for many) give the unbiased sums within each segment."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(700, 2)), rng.normal(size=(400, 2))
    r = correlations((a, b), lags)
    for k in (0, 1, 4, lags - 1):
        direct = (a[k:].T @ a[: 700 - k] + b[k:].T @ b[: 400 - k]) / (1100 - 2 * k)
        np.testing.assert_allclose(r[k], direct, rtol=1e-9, atol=1e-12)


def _simulate(seed, n):
    """Outputs of the 3-mode system driven by white noise (discrete modal states), plus 5 % sensor noise."""
    lam, phi = _system()
    rng = np.random.default_rng(seed)
    mu = np.exp(lam / FS)
    w = rng.normal(size=(n, 3)) + 1j * rng.normal(size=(n, 3))
    x = np.zeros((n, 3), complex)
    for t in range(1, n):
        x[t] = mu * x[t - 1] + w[t]
    y = np.real(x @ phi.T)
    return y + 0.05 * y.std() * rng.normal(size=y.shape)


def test_noisy_output_only_data_over_seeds():
    """Known truth from simulated ambient data (600 s): at the highest order each mode's pole (the one with the
    most alike shape near it) lies within 8 Au-law σ of the true frequency in every seed and within 4.5 σ RMS
    over the seeds (the well-separated law: these modes overlap, the 1.3 Hz one at about 3.5 σ RMS, as SSI on
    such modes); damping within 35 %, MAC >= 0.9."""
    _, phi = _system()
    n = 12000
    norm = {j: [] for j in range(len(MODES))}
    for seed in range(6):
        p = plscf((_simulate(seed, n),), FS, (0.4, 4.0), MODES, PlscfConfig(max_order=6))[-1]
        for j, (f, z) in enumerate(MODES):
            macs = mac_matrix(phi[:, j], p.shapes)[0]
            i = int(np.argmax(np.where(np.abs(p.frequency / f - 1) < 0.1, macs, -1.0)))
            au = np.sqrt(z / (2 * np.pi * f * n / FS))
            norm[j].append((p.frequency[i] / f - 1) / au)
            assert abs(p.damping[i] / z - 1) < 0.35
            assert macs[i] >= 0.9
    for j, e in norm.items():
        assert np.max(np.abs(e)) < 8, (j, e)
        assert np.sqrt(np.mean(np.square(e))) < 4.5, (j, e)


def test_config_is_checked():
    with pytest.raises(ConfigError):
        PlscfConfig(lines=4).validate()
    with pytest.raises(ConfigError):
        PlscfConfig(max_lags_fraction=1.5).validate()
