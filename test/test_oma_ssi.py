"""SSI-cov on a known-truth system: a 3-DOF chain's exact discrete-time response to white noise."""

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from isolation_monitor.core.errors import ConfigError, DataError
from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.oma.efdd import efdd
from isolation_monitor.core.oma.ssi import SsiConfig, mpc, ssi_cov

FS = 10.0


def chain():
    """M, K, C of a 3-mass chain fixed at one end, damping ratios about 2 %."""
    m = np.diag([1.0, 1.2, 0.9])
    k = 150.0 * np.array([[2, -1, 0], [-1, 2, -1], [0, -1, 1]])
    c = 0.004 * k + 0.05 * m
    return m, k, c


def truth():
    m, k, c = chain()
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.linalg.solve(m, k), -np.linalg.solve(m, c)]])
    lam, vec = np.linalg.eig(a)
    keep = lam.imag > 0
    lam, vec = lam[keep], vec[:3, keep]
    order = np.argsort(np.abs(lam))
    return np.abs(lam[order]) / (2 * np.pi), -lam[order].real / np.abs(lam[order]), vec[:, order].T


def response(duration_s, seed, noise=0.0):
    """Accelerations (n, 3): exact ZOH discretisation, each complex mode filtered on its own."""
    m, k, c = chain()
    minv = np.linalg.inv(m)
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-minv @ k, -minv @ c]])
    b = np.vstack([np.zeros((3, 3)), minv])
    ad = scipy.linalg.expm(a / FS)
    bd = np.linalg.solve(a, (ad - np.eye(6)) @ b)
    lam, v = np.linalg.eig(ad)
    rng = np.random.default_rng(seed)
    n = int(duration_s * FS)
    w = rng.standard_normal((n, 3))
    u = np.linalg.solve(v, bd @ w.T)
    z = np.vstack([scipy.signal.lfilter([0, 1], [1, -lam[i]], u[i]) for i in range(6)])
    x = (v @ z).real
    acc = (-minv @ k @ x[:3] - minv @ c @ x[3:] + minv @ w.T).T
    return acc + noise * acc.std() * rng.standard_normal(acc.shape)


# Three outputs and three modes: orders up to 24 (the default 40 suits the six rigid-body channels).
CFG = SsiConfig(max_order=24)


def identify(y, cfg=CFG):
    return ssi_cov((y,), FS, (0.2, 4.5), 0.8, cfg)


def test_known_truth_frequencies_damping_and_shapes():
    f_true, z_true, shapes = truth()
    assert 0.8 < f_true[0] < f_true[2] < 4.5
    result = identify(response(2400.0, seed=1, noise=0.05))
    assert len(result.modes) == 3
    for mode, f, z, s in zip(result.modes, f_true, z_true, shapes, strict=True):
        assert abs(mode.frequency_hz - f) < max(4 * mode.frequency_std_hz, 1e-3 * f)
        assert abs(mode.damping_ratio - z) < 0.25 * z
        assert mac_matrix(mode.shape[None], s[None])[0, 0] > 0.99
        assert mode.mpc > 0.95
        au = f * np.sqrt(z / (2 * np.pi * f * 2400.0))  # Au's lower bound on the frequency's standard deviation
        assert 0.5 * au < mode.frequency_std_hz < 0.02 * f
    stab = result.stabilisation
    assert stab.orders.shape == stab.frequency_hz.shape == stab.stable.shape
    assert stab.singular_values[0] >= stab.singular_values[-1]


def test_uncertainty_is_calibrated_over_seeds():
    f_true, _, _ = truth()
    zs = []
    for seed in range(12):
        result = identify(response(600.0, seed=100 + seed, noise=0.05))
        for mode in result.modes:
            j = int(np.argmin(np.abs(f_true - mode.frequency_hz)))
            zs.append((mode.frequency_hz - f_true[j]) / mode.frequency_std_hz)
    zs = np.array(zs)
    assert len(zs) >= 33
    assert 0.5 < np.sqrt(np.mean(zs**2)) < 1.6
    assert np.mean(np.abs(zs) < 1.96) > 0.8


def test_sine_dwell_is_a_harmonic_not_a_mode():
    y = response(1200.0, seed=2, noise=0.02)
    t = np.arange(y.shape[0]) / FS
    y = y + 0.5 * y.std(axis=0) * np.sin(2 * np.pi * 1.7 * t)[:, None]
    result = identify(y)
    assert any(abs(h - 1.7) < 0.01 for h in result.harmonics_hz)
    assert all(abs(m.frequency_hz - 1.7) > 0.05 for m in result.modes)
    assert len(result.modes) == 3


def test_efdd_cross_check_agrees_with_truth_in_frequency():
    f_true, z_true, shapes = truth()
    est = efdd((response(2400.0, seed=3, noise=0.05),), FS, list(zip(f_true, shapes, strict=True)))
    for e, f, z, s in zip(est, f_true, z_true, shapes, strict=True):
        assert e is not None
        assert abs(e.frequency_hz / f - 1) < 0.01
        assert z / 3 < e.damping_ratio < 3 * z  # indicative only: the bell's edges bias EFDD damping
        assert mac_matrix(e.shape[None], s[None])[0, 0] > 0.98


def test_mpc_and_mac_closed_forms():
    real = np.array([[1.0, -2.0, 0.5]])
    assert mpc(real)[0] == pytest.approx(1.0)
    assert mpc(real * np.exp(0.7j))[0] == pytest.approx(1.0)
    assert mpc(np.array([[1.0, 1j]]))[0] == pytest.approx(0.0, abs=1e-12)
    assert mac_matrix(real, 3 * real)[0, 0] == pytest.approx(1.0)
    assert mac_matrix(np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))[0, 0] == 0.0


def test_bad_settings_and_short_data():
    with pytest.raises(ConfigError, match="n_blocks"):
        SsiConfig(n_blocks=2).validate()
    with pytest.raises(DataError, match="too short"):
        identify(response(20.0, seed=0))


def test_heavy_damping_rows_rule_is_opt_in_and_bounded():
    """Block rows: one period of the lowest mode by default whatever the damping; with heavy_damping set, fewer
    where the median predicted damping exceeds it (in proportion), never below min_periods."""
    from isolation_monitor.core.oma.ssi import SsiConfig, hankel_rows

    fs, f0, nch = 100.0, 1.0, 2  # 100 samples per period; the order bound (max_order 40 / 2 + 1 = 21) is lower
    assert hankel_rows(fs, f0, nch, SsiConfig(), damping=0.2) == 100
    on = SsiConfig(heavy_damping=0.1)
    assert hankel_rows(fs, f0, nch, on, damping=0.05) == 100
    assert hankel_rows(fs, f0, nch, on, damping=0.16) == 63
    assert hankel_rows(fs, f0, nch, on, damping=0.4) == 50
