"""Spurious-pole vetting (core/oma/vetting.py, issue 21) on known truth: six analysed channels holding five modes
(orthonormal shapes) and noise; the sixth shape direction holds no mode. Every genuine mode is kept, a pole where
no mode is (in the empty direction, on the flank of a genuine mode, unphysically damped, or stable at too few
orders) is dropped, over seeds."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.oma.ssi import SsiMode
from isolation_monitor.core.oma.vetting import VettingConfig, vet_poles, vetted

FS = 10.0
F = np.array([1.0, 1.3, 1.7, 2.2, 2.6])
ZETA = 0.03
ORDERS = 20


def _signals(seed: int, duration_s: float = 600.0) -> tuple[np.ndarray, np.ndarray]:
    """(rows (n, 6), shapes (6, 6) orthonormal rows): modes 1-5 excited by white noise, direction 6 noise only."""
    rng = np.random.default_rng(seed)
    shapes = np.linalg.qr(rng.standard_normal((6, 6)))[0].T
    n = int(duration_s * FS)
    y = np.zeros((n, 6))
    for f, s in zip(F, shapes[:5], strict=False):
        lam = 2 * np.pi * f * (-ZETA + 1j * np.sqrt(1 - ZETA**2))
        p = np.exp(lam / FS)
        q = scipy.signal.lfilter([1.0], [1.0, -2 * p.real, abs(p) ** 2], rng.standard_normal(n))
        y += np.outer(q / q.std(), s)
    return y + 0.05 * rng.standard_normal((n, 6)), shapes


def _pole(f: float, shape: np.ndarray, zeta: float = ZETA, n_orders: int = 15) -> SsiMode:
    return SsiMode(f, zeta, np.asarray(shape, complex), 1.0, 0.002 * f, 0.01, 2 * ORDERS, n_orders)


@pytest.mark.parametrize("seed", range(4))
def test_genuine_modes_are_kept_and_a_pole_where_no_mode_is_is_dropped(seed):
    y, shapes = _signals(seed)
    genuine = [_pole(f, s) for f, s in zip(F, shapes[:5], strict=False)]
    spurious = [_pole(3.1, shapes[5]),  # the empty direction: no mode there
                _pole(1.15, shapes[0]),  # on the flank of mode 1's bell, between modes 1 and 2
                _pole(1.7, shapes[2], zeta=0.6),  # not a physical damping
                _pole(2.2, shapes[3], n_orders=2)]  # stable at 2 of 20 orders
    verdicts = vet_poles((y,), FS, genuine + spurious, ORDERS)
    assert [v.kept for v in verdicts[:5]] == [True] * 5, [v.failed for v in verdicts[:5]]
    assert not any(v.kept for v in verdicts[5:]), [v.failed for v in verdicts[5:]]
    assert any("noise" in r or "peak" in r or "energy" in r for r in verdicts[5].failed)
    assert any("peak" in r for r in verdicts[6].failed)
    assert any("damping" in r for r in verdicts[7].failed)
    assert any("orders" in r for r in verdicts[8].failed)


def test_vetted_drops_with_a_note_and_can_be_turned_off():
    y, shapes = _signals(7)
    poles = [_pole(1.0, shapes[0]), _pole(3.1, shapes[5])]
    kept, notes = vetted((y,), FS, poles, ORDERS)
    assert [m.frequency_hz for m in kept] == [1.0]
    assert len(notes) == 1 and notes[0].startswith("vetting: pole at 3.1 Hz dropped")
    kept, notes = vetted((y,), FS, poles, ORDERS, VettingConfig(enabled=False))
    assert len(kept) == 2 and notes == []
    with pytest.raises(ConfigError):
        VettingConfig(max_damping=0.0).validate()
