"""Localisation on known-truth modal changes of the reference facility (model-generated, with and without noise)."""

import numpy as np
import pytest

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.localise import ModalObservation, ModalReference
from isolation_monitor.testing import scaled_support


def observe(localiser, changed, freq_sd=0.001, shape_sd=0.01, rng=None):
    """Observation of `changed` against the reference model's modes, optionally with noise."""
    fam = localiser.family
    pr, pd = fam.predict(changed.K - fam.K0, changed.M - fam.M0, 1.0)
    f = fam.f0 * (1 + pr)
    s = fam.s0 + pd
    if rng is not None:
        f = f * (1 + freq_sd * rng.standard_normal(f.size))
        s = s + shape_sd * rng.standard_normal(s.shape)
        s /= np.linalg.norm(s, axis=1, keepdims=True)
    obs = ModalObservation(f, f * freq_sd, s, np.full(f.size, shape_sd))
    return obs, ModalReference(fam.f0, np.zeros(f.size), fam.s0, np.zeros(f.size))


def test_exact_single_support_change_is_recovered(localiser, model):
    obs, ref = observe(localiser, scaled_support(model, "S13", "z", 0.7))
    best = localiser.fit_all(obs, ref)[0]
    assert (best.family, best.names, best.axis) == ("support", ("S13",), "z")
    assert best.theta[0] == pytest.approx(-0.3, abs=2e-3)
    assert best.chi2 < 1e-3
    assert best.interval[0, 0] < -0.3 < best.interval[0, 1]
    assert best.probability > 0.99


def test_probabilities_sum_to_one_and_are_sorted(localiser, model):
    obs, ref = observe(localiser, scaled_support(model, "S05", "z", 0.8), 0.003, 0.03, np.random.default_rng(2))
    fits = localiser.fit_all(obs, ref)
    p = np.array([f.probability for f in fits])
    assert p.sum() == pytest.approx(1.0)
    assert np.all(np.diff(p) <= 1e-12)


def test_mirror_supports_are_told_apart_by_mode_shapes_only(localiser, model):
    # S07 and S08 are mirror images across the block's long axis: same frequencies, mirrored shape changes.
    changed = scaled_support(model, "S08", "z", 0.75)
    obs, ref = observe(localiser, changed, 0.002, 0.02, np.random.default_rng(5))
    fits = localiser.fit_all(obs, ref)
    assert fits[0].names == ("S08",)
    blind = ModalObservation(obs.frequency_hz, obs.frequency_std_hz, obs.shape, np.full(6, 1e3))
    chi2 = {f.names[0]: f.chi2 for f in localiser.fit_all(blind, ref) if f.family == "support" and f.axis == "z"}
    assert chi2["S07"] == pytest.approx(chi2["S08"], abs=1e-3)


def test_horizontal_changes_form_groups_the_data_cannot_split(localiser):
    # A support's x stiffness enters K only through its y and z: all supports on one side are equivalent.
    groups = {(g[0].axis, tuple(h.name for h in g)) for g in localiser.groups if g[0].family == "support"}
    assert ("x", tuple(f"S{i:02d}" for i in range(1, 21, 2))) in groups
    assert ("y", ("S07", "S08")) in groups
    assert sum(1 for a, _ in groups if a == "z") == 20


def test_bridge_is_recognised_and_sized(localiser, model):
    fam = localiser.family
    bridge = next(g[0] for g in localiser.groups if g[0].family == "bridge" and g[0].name.startswith("+x end")
                  and g[0].axis == "x")
    changed = RigidBodyModel(model.facility, model.mass_properties, model.M, model.K + 0.2 * bridge.d_k, model.C)
    obs, ref = observe(localiser, changed, 0.003, 0.03, np.random.default_rng(7))
    best = localiser.fit_all(obs, ref)[0]
    assert best.family == "bridge" and best.axis == "x"
    assert best.theta[0] == pytest.approx(0.2, rel=0.15)
    assert fam.f0.size == 6


def test_uniform_mass_change_is_a_payload(localiser, model):
    changed = RigidBodyModel(model.facility, model.mass_properties, model.M * 1.04, model.K, model.C)
    obs, ref = observe(localiser, changed, 0.002, 0.02, np.random.default_rng(8))
    best = localiser.fit_all(obs, ref)[0]
    assert (best.family, best.names[0]) == ("payload", "uniform")
    assert best.theta[0] == pytest.approx(0.04, abs=0.01)


def test_two_supports_need_the_sparse_fallback(localiser, model):
    changed = scaled_support(scaled_support(model, "S03", "z", 0.6), "S18", "z", 0.6)
    obs, ref = observe(localiser, changed, 0.0005, 0.005)
    fits = localiser.fit_all(obs, ref)
    pair = localiser.fit_pair(obs, ref, fits)
    assert pair is not None and set(pair.names) == {"S03", "S18"}
    assert pair.chi2 < 0.01 * fits[0].chi2
    assert np.allclose(pair.theta, -0.4, atol=0.02)
