"""Localisation on known-truth modal changes of the reference facility (model-generated, with and without noise)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.localise import Localiser, ModalObservation, ModalReference, pair_uncertainty
from isolation_monitor.core.oma.worker import single_threaded_blas
from isolation_monitor.core.sim.generator import KINDS, generate_facility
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
    fits = localiser.fit_all(obs, ref)
    best = fits[0]
    assert (best.family, best.names, best.axis) == ("support", ("S13",), "z")
    assert best.theta[0] == pytest.approx(-0.3, abs=2e-3)
    assert best.chi2 < 1e-3
    assert best.interval[0, 0] < -0.3 < best.interval[0, 1]
    # The rest on two-support changes that nest it (a second part ≈ 0), which the stated set carries.
    members, stated = localiser.credible_set(fits, obs, ref)
    assert best.probability > 0.95 and members == [best] and stated > 0.98


def test_probabilities_sum_to_one_and_are_sorted(localiser, model):
    obs, ref = observe(localiser, scaled_support(model, "S05", "z", 0.8), 0.003, 0.03, np.random.default_rng(2))
    fits = localiser.fit_all(obs, ref)
    p = np.array([f.probability for f in fits])
    assert p.sum() + localiser.unlisted_probability == pytest.approx(1.0)  # the rest: pairs screened, not fitted
    assert np.all(np.diff(p) <= 1e-12)


def test_mirror_supports_are_told_apart_by_mode_shapes_only(localiser, model):
    # S07 and S08 are mirror images across the block's long axis: same frequencies, mirrored shape changes.
    # Over 20 seeds of noise: the mirror S07 never leads (S08's side does, every seed), and S08 itself leads in
    # 3/4 of them (18 of 20 on the development machine; a neighbour along the side, S06 or S10, in the others).
    changed = scaled_support(model, "S08", "z", 0.75)
    leads = []
    with single_threaded_blas():  # many small products: faster so on a busy machine, the same to rounding
        for seed in range(20):
            obs, ref = observe(localiser, changed, 0.002, 0.02, np.random.default_rng(seed))
            top = localiser.fit_all(obs, ref)[0]
            assert "S07" not in top.names and int(top.names[0][1:]) % 2 == 0
            leads.append(top.names)
    assert leads.count(("S08",)) >= 15
    obs, ref = observe(localiser, changed, 0.002, 0.02, np.random.default_rng(5))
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


def test_two_supports_are_one_hypothesis_among_all(localiser, model):
    changed = scaled_support(scaled_support(model, "S03", "z", 0.6), "S18", "z", 0.6)
    obs, ref = observe(localiser, changed, 0.0005, 0.005)
    fits = localiser.fit_all(obs, ref)
    best = fits[0]
    assert set(best.names) == {"S03", "S18"} and best.axis == "z,z" and len(best.groups) == 2
    single = next(f for f in fits if len(f.groups) == 1)
    assert best.chi2 < 0.01 * single.chi2
    assert np.allclose(best.theta, -0.4, atol=0.02)
    assert np.all(best.interval[:, 0] < best.theta) and np.all(best.theta < best.interval[:, 1])
    assert best.probability > 0.99 and best.log_occam < 0


def test_a_pair_must_earn_its_second_parameter(localiser, model):
    # One support changed, noise as stated (shapes within the sensor map's range): the two-support hypotheses that
    # nest it fit as well or a little better, but cost an Occam factor and a smaller prior, so they never lead.
    fam = localiser.family
    pr, pd = fam.predict(*(m - m0 for m, m0 in ((scaled_support(model, "S07", "z", 0.75).K, fam.K0),
                                                 (model.M, fam.M0))), 1.0)
    ref = ModalReference(fam.f0, np.zeros(6), fam.s0, np.zeros(6))
    pair_mass = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        f = fam.f0 * (1 + pr) * (1 + 0.003 * rng.standard_normal(6))
        s = fam.s0 + pd + 0.03 * rng.standard_normal((6, localiser.rank)) @ localiser.basis.T
        s /= np.linalg.norm(s, axis=1, keepdims=True)
        fits = localiser.fit_all(ModalObservation(f, 0.003 * f, s, np.full(6, 0.03)), ref)
        assert len(fits[0].groups) == 1 and fits[0].family == "support"
        pair_mass.append(sum(f.probability for f in fits if len(f.groups) == 2))
    assert np.mean(pair_mass) < 0.1
    pairs = localiser.fit_pairs(ModalObservation(f, 0.003 * f, s, np.full(6, 0.03)), ref, n=2)
    assert len(pairs) >= 2 and all(p.dof == fits[0].dof - 1 and p.log_occam < 0 for p in pairs)


BOUNDS = np.array([[-0.95, 0.1], [-0.95, 0.1]])


@pytest.mark.parametrize("name, c2, x", [
    ("flat valley", lambda x: 1e4 * (x[0] + x[1] + 0.6) ** 2, np.array([-0.3, -0.3])),
    ("saddle", lambda x: 1e3 * ((x[0] + 0.3) ** 2 - (x[1] + 0.3) ** 2), np.array([-0.3, -0.3])),
    ("nothing", lambda x: 5.0, np.array([-0.3, -0.3])),
])
def test_a_pair_the_data_do_not_pin_down_gets_its_whole_range(name, c2, x):
    # A Hessian that is singular or indefinite once gave zero-width intervals (variances clipped to 0).
    interval, occam, identified = pair_uncertainty(c2, x, BOUNDS)
    assert not identified and occam <= 0
    assert np.all(interval[:, 1] > interval[:, 0])
    # The parts along the unconstrained direction: both in a valley or with no data, the second at the saddle.
    assert np.allclose(interval, BOUNDS) if name != "saddle" else np.allclose(interval[1], BOUNDS[1])


def test_a_well_posed_pair_has_its_curvature_interval():
    sd = np.array([0.02, 0.05])
    interval, occam, identified = pair_uncertainty(lambda x: np.sum(((x + 0.4) / sd) ** 2), np.array([-0.4, -0.4]),
                                                   BOUNDS)
    assert identified and occam < 0
    assert interval == pytest.approx(np.column_stack([-0.4 - 1.96 * sd, -0.4 + 1.96 * sd]), rel=1e-3)


def test_a_pair_held_by_its_bound_is_not_identified_but_keeps_a_width():
    interval, _, identified = pair_uncertainty(lambda x: 1e3 * np.sum((x - [-0.4, 0.3]) ** 2),
                                               np.array([-0.4, 0.1]), BOUNDS)
    assert not identified
    assert interval[1, 0] < 0.1 == interval[1, 1]


def test_pairs_one_frequency_cannot_split_never_become_a_diagnosis(localiser, model):
    # Only one mode seen, shapes uninformative: no two-support split is identifiable, and every pair's interval
    # still has a width.
    fam = localiser.family
    changed = scaled_support(scaled_support(model, "S01", "z", 0.7), "S02", "z", 0.7)
    pr, pd = fam.predict(changed.K - fam.K0, changed.M - fam.M0, 1.0)
    f = fam.f0 * (1 + pr)
    f[1:] = np.nan
    s = (fam.s0 + pd) / np.linalg.norm(fam.s0 + pd, axis=1, keepdims=True)
    obs = ModalObservation(f, 0.002 * fam.f0, s, np.full(6, 1e3))
    ref = ModalReference(fam.f0, np.zeros(6), fam.s0, np.zeros(6))
    pairs = localiser.fit_pairs(obs, ref, n=3)
    assert pairs and not any(p.identified for p in pairs)
    assert all(np.all(p.interval[:, 1] - p.interval[:, 0] > 0.05) for p in pairs)
    # They keep their evidence (the unconstrained direction integrated over its prior) but none is pinned down, so
    # none is stated as a diagnosis (the diagnoser words it "location uncertain", never an ERROR).
    fits = localiser.fit_all(obs, ref)
    assert not any(f.identified for f in fits if len(f.groups) >= 2)
    assert sum(f.probability for f in fits) + localiser.unlisted_probability == pytest.approx(1.0)


def _recorded_evidence(case: int) -> tuple[Localiser, ModalObservation, ModalReference, tuple[str, ...]]:
    """A localisation's evidence recorded by bench_diagnosis --calibration --first-seed 800 (a learnt 4 h
    baseline, synthetic windows of a two-support change): the facility's localiser, observation, reference and
    the true places."""
    data = np.load(Path(__file__).parent / "data" / "localise_pair_evidence.npz")

    def fields(cls: type, part: str) -> dict:
        return {f.name: data[f"c{case}_{part}_{f.name}"] for f in dataclasses.fields(cls)
                if f"c{case}_{part}_{f.name}" in data}

    obs = ModalObservation(**{k: v.item() if v.ndim == 0 else v for k, v in fields(ModalObservation, "obs").items()})
    ref = ModalReference(**{k: v.item() if v.ndim == 0 else v for k, v in fields(ModalReference, "ref").items()})
    seed = int(data[f"c{case}_facility"])
    g = generate_facility(seed, KINDS[(seed - 800) % len(KINDS)])
    return Localiser(RigidBodyModel.from_facility(g.facility)), obs, ref, tuple(data[f"c{case}_truth"])


@pytest.mark.parametrize("case", [0, 1], ids=["near-pair-eigen-screen-start", "heavy-damping-pair-inside-triple"])
def test_the_pair_the_evidence_prefers_is_found(case):
    # Two recorded evidences where the search once missed the true pair although the data preferred it: a pair one
    # screen ranks well from a poor start (the other screen's start converges), and a pair found only inside a
    # triple whose third part is 0 within its interval. The true pair, fitted from the truth, must be listed and
    # lead: no hypothesis the localiser states is less probable than one it never fitted.
    loc, obs, ref, truth = _recorded_evidence(case)
    group_of = {f"{h.name} {h.axis}": k for k, g in enumerate(loc.groups) for h in g}
    ks = tuple(group_of[p] for p in truth)
    fits = loc.fit_all(obs, ref)
    true = loc._fit_parts(loc.residuals(obs, ref), loc.dof(obs), ks, [np.array([-0.25, -0.25])])
    evidence = [loc.log_evidence(f) for f in (true, fits[0])]
    assert evidence[0] > evidence[1] - 1e-6
    assert sorted(fits[0].groups) == sorted(ks)
