"""Identification on non-proportionally, heavily damped blocks and on close pairs 1-3 % apart (issue 22): known
truth from the generator's 'nonproportional' and 'near_pair' classes, rates over seeds, one 600 s window each.

Seeds: the first facility seeds of each class sampled at most at 125 Hz (fast simulations); simulation seed 1
(the benchmarks' development used seed 0).
"""

import numpy as np
import pytest

from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.oma.pipeline import ModalPipeline, window_needed_s
from isolation_monitor.core.sim.generator import generate_facility

WINDOW_S = 600.0


def _fast(kind, n):
    """The first n facilities of a class sampled at most at 125 Hz."""
    out = []
    seed = 1
    while len(out) < n:
        g = generate_facility(seed, kind)
        if g.fs <= 125.0:
            out.append(g)
        seed += 1
    return out


def _window(g):
    rec = g.simulate(WINDOW_S, seed=1)
    pipeline = ModalPipeline(g.model, g.fs)
    return pipeline, pipeline.identify(rec.t, rec.data)


def _nearest(window, f, gate=0.05):
    """Index of the identified mode nearest f within `gate` (relative), or None."""
    d = [abs(m.frequency_hz / f - 1) for m in window.modes]
    return int(np.argmin(d)) if d and min(d) <= gate else None


@pytest.fixture(scope="module")
def pairs():
    return [(g, *_window(g)) for g in _fast("near_pair", 5)]


def test_close_pairs_keep_their_own_shapes(pairs):
    """Each member of a pair 1-3 % apart carries its own complex shape (MAC >= 0.95) in most windows the Au law
    resolves, and never its neighbour's."""
    good, resolvable = 0, 0
    for g, pipeline, window in pairs:
        h = pipeline.sensor_map
        f = np.array([m.frequency_hz for m in g.truth])
        z = np.array([m.damping_ratio for m in g.truth])
        i = int(np.argmin(np.diff(f) / f[:-1]))
        assert 1.0 <= 100 * (f[i + 1] / f[i] - 1) <= 3.03
        truth = np.array([h @ g.truth[k].complex_shape for k in (i, i + 1)])
        if window_needed_s(f[i], f[i + 1], max(z[i], z[i + 1])) > WINDOW_S:
            assert any({i + 1, i + 2} <= set(u.modes) for u in window.unresolved), g.describe()
            continue
        resolvable += 1
        centre = 0.5 * (f[i] + f[i + 1])
        near = sorted(window.modes, key=lambda m: abs(m.frequency_hz - centre))[:2]
        assert len(near) == 2 and all(abs(m.frequency_hz / centre - 1) < 0.03 for m in near), g.describe()
        macs = []
        for a, got in enumerate(sorted(near, key=lambda m: m.frequency_hz)):  # the lower pole is the lower member
            m = mac_matrix(truth, (h @ got.complex_shape)[None])[:, 0]
            assert m[a] > m[1 - a], f"{g.describe()}: member {a + 1} carries its neighbour's shape"
            macs.append(m[a])
        good += min(macs) >= 0.95
    assert resolvable >= 4 and good >= resolvable - 1


def test_a_pair_the_au_law_cannot_separate_is_reported_not_separable():
    g = generate_facility(4, "close_pair")  # 0.30 % apart at 3 %: a 600 s window cannot tell them apart
    f = np.array([m.frequency_hz for m in g.truth])
    i = int(np.argmin(np.diff(f) / f[:-1]))
    assert window_needed_s(f[i], f[i + 1], g.truth[i].damping_ratio) > 4 * WINDOW_S
    _, window = _window(g)
    assert any({i + 1, i + 2} <= set(u.modes) for u in window.unresolved)


def test_nonproportional_heavy_damping_modes_are_found_within_their_uncertainty():
    """Dampers at 2-4 corner supports only, 10-25 % damping: the modes the Au law resolves are found, their
    frequencies and damping within their stated 95 % intervals in about 95 % of cases."""
    found, resolvable, inside_f, inside_z, n = 0, 0, 0, 0, 0
    for g in _fast("nonproportional", 4):
        _, window = _window(g)
        f = np.array([m.frequency_hz for m in g.truth])
        z = np.array([m.damping_ratio for m in g.truth])
        for j, mode in enumerate(g.truth):
            nearest = np.min(np.abs(np.delete(f, j) - f[j])) / f[j]
            if np.sqrt(z[j] / (2 * np.pi * f[j] * WINDOW_S)) >= 0.25 * nearest:
                continue
            resolvable += 1
            k = _nearest(window, f[j], gate=min(0.05, 0.5 * nearest))
            if k is None:
                continue
            found += 1
            got = window.modes[k]
            n += 1
            inside_f += abs(got.frequency_hz - mode.frequency_hz) <= 1.96 * got.frequency_std_hz
            inside_z += abs(got.damping_ratio - mode.damping_ratio) <= 1.96 * got.damping_std
    assert resolvable >= 15
    assert found >= 0.9 * resolvable
    assert inside_f >= 0.8 * n and inside_z >= 0.8 * n


def test_prior_shapes_take_the_nearest_predicted_modes_when_more_lie_in_the_margin():
    """A group of two identified modes 20 %-damped with three predicted modes inside its damping margin: the two
    nearest in frequency lend their shapes' projections (each mode the one it resembles), the third none; a span
    that does not hold the predicted shapes keeps the data's shapes."""
    from isolation_monitor.core.oma.pipeline import prior_shapes
    from isolation_monitor.core.oma.ssi import SsiMode

    rng = np.random.default_rng(5)
    true = rng.normal(size=(3, 6)) + 0.2j * rng.normal(size=(3, 6))
    pred_hz = np.array([1.00, 1.04, 1.15])
    # the identified shapes: mixtures of the first two true shapes (the span is right, the rotation is not)
    mix = np.array([[0.9, 0.45], [0.4, -0.9]])
    shapes = mix @ true[:2]

    def mode(f, s):
        return SsiMode(frequency_hz=f, damping_ratio=0.2, shape=s, mpc=1.0, frequency_std_hz=0.01,
                       damping_std=0.01, order=10, n_orders=10, group=0)

    out = prior_shapes((mode(1.005, shapes[0]), mode(1.045, shapes[1])), pred_hz, true, 0.9)
    macs = mac_matrix(true[:2], np.array([m.shape for m in out]))
    assert np.all(np.diag(macs) > 1 - 1e-9)
    other = np.linalg.qr(rng.normal(size=(6, 6)))[0][:2] + 0j  # a span far from the predicted shapes
    kept = prior_shapes((mode(1.005, other[0]), mode(1.045, other[1])), pred_hz, true, 0.9)
    assert all(np.array_equal(k.shape, o) for k, o in zip(kept, other, strict=True))
