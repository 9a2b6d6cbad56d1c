"""core/modal.py: one MAC, one rule for zero shapes, one pairing shared by the assessment and the diagnosis."""

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.modal import (
    PairingGates,
    align_signs,
    mac_matrix,
    pair_modes,
    positive_largest,
    track_modes,
    unit_shapes,
)
from isolation_monitor.core.monitor.assess import assess
from isolation_monitor.core.monitor.diagnoser import Diagnoser
from isolation_monitor.testing import synthetic_windows


def test_a_zero_shape_agrees_with_nothing_in_every_form():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(3, 6))
    a[1] = 0.0
    weight = np.diag(rng.uniform(1, 2, 6))
    for m in (mac_matrix(a, a), mac_matrix(a + 0j, a * 1j), mac_matrix(a, a, weight)):
        assert np.all(np.isfinite(m))
        assert np.all(m[1] == 0.0) and np.all(m[:, 1] == 0.0)
        assert m[0, 0] == pytest.approx(1.0) and m[2, 2] == pytest.approx(1.0)
    u = unit_shapes(a.T, np.eye(6))
    assert np.all(u[1] == 0.0) and np.linalg.norm(u[0]) == pytest.approx(1.0)
    # never paired, even with a frequency that matches exactly
    pairs = pair_modes([1.0, 2.0], [[1, 0, 0], [0, 1, 0]], [1.0, 2.0], [[0, 0, 0], [0, 1, 0]])
    assert [(p.reference, p.identified) for p in pairs] == [(1, 1)]


def test_complex_mac_is_phase_and_scale_invariant():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(2, 5)) + 1j * rng.normal(size=(2, 5))
    assert np.diag(mac_matrix(a, (2 - 3j) * a)) == pytest.approx(1.0)


def test_sign_convention_and_alignment():
    assert positive_largest(np.array([0.2, -0.9, 0.1])) == pytest.approx([-0.2, 0.9, -0.1])
    rows = positive_largest(np.array([[1.0, -3.0], [0.5, 0.1]]))
    assert rows == pytest.approx(np.array([[-1.0, 3.0], [0.5, 0.1]]))
    s = np.array([[1.0, 0.0], [0.0, -1.0]])
    assert align_signs(s, np.array([[1.0, 0.1], [0.2, 1.0]])) == pytest.approx(np.eye(2))
    assert align_signs(s[0], np.array([-1.0, 0.0])) == pytest.approx([-1.0, 0.0])


def test_gates_forbid_far_and_unlike_partners():
    ref_s = np.eye(3)
    gates = PairingGates(max_deviation_pct=25.0, min_mac=0.3, close_modes_pct=0.0)
    # 1.3x the frequency: beyond 25 %
    assert pair_modes([1.0], ref_s[:1], [1.3], ref_s[:1], gates) == []
    # orthogonal shape at the right frequency: MAC 0
    assert pair_modes([1.0], ref_s[:1], [1.0], ref_s[1:2], gates) == []
    p = pair_modes([1.0, 2.0], ref_s[:2], [2.05, 1.02], ref_s[1::-1], gates)
    assert sorted((q.reference, q.identified) for q in p) == [(0, 1), (1, 0)]
    with pytest.raises(ConfigError):
        PairingGates(min_mac=1.5)


def test_close_modes_are_gated_on_their_shared_subspace():
    ref_f = np.array([1.00, 1.01, 2.0])
    ref_s = np.eye(3)
    mixed = np.array([[np.cos(0.9), np.sin(0.9), 0.0]])  # plain MAC with mode 1: 0.39, with mode 2: 0.61
    alone = pair_modes(ref_f, ref_s, [1.0], mixed, PairingGates(min_mac=0.7, close_modes_pct=0.0))
    grouped = pair_modes(ref_f, ref_s, [1.0], mixed, PairingGates(min_mac=0.7, close_modes_pct=3.0))
    assert alone == []
    assert len(grouped) == 1 and grouped[0].mac == pytest.approx(1.0)
    assert grouped[0].mode_mac == pytest.approx(mac_matrix(ref_s[grouped[0].reference], mixed)[0, 0])


def test_weighted_pairing_matches_damped_and_undamped_modes(model):
    undamped, damped = model.undamped_modes(), model.damped_modes()
    pairs = pair_modes([m.frequency_hz for m in undamped], [m.shape for m in undamped],
                       [m.frequency_hz for m in damped], [m.shape for m in damped], weight=model.M)
    assert sorted((p.reference, p.identified) for p in pairs) == [(i, i) for i in range(6)]
    assert min(p.mode_mac for p in pairs) > 0.99


def test_tracking_follows_shapes_when_close_modes_swap():
    ref_s = np.eye(2)
    col = track_modes([1.0, 1.02], ref_s, [1.01, 1.015], ref_s[::-1])
    assert list(col) == [1, 0]


def test_assessment_and_diagnosis_pair_the_same_modes(model):
    """With close-mode mixing, every mode the diagnoser uses is the one the assessment paired."""
    d = Diagnoser(model)
    ref = d.model_reference
    windows = synthetic_windows(model, 300.0 * np.arange(1, 121), np.random.default_rng(3), mixing_std=0.3)
    used = 0
    for w in windows:
        obs = d.pair(w, ref)
        graded = {m.index - 1: m.identified.frequency_hz for m in assess(model, w).matches if m.identified}
        for i in np.nonzero(np.isfinite(obs.frequency_hz))[0]:
            assert graded[i] == obs.frequency_hz[i]
            used += 1
    assert used > 0.95 * 6 * len(windows)
