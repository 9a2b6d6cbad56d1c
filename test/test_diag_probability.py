"""The diagnosis' stated probability: the posterior's closed forms, honest sets, and frequencies over seeds."""

import numpy as np
import pytest
import scipy.integrate

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.diagnoser import Diagnoser, DiagnosisConfig
from isolation_monitor.core.monitor.localise import (
    Localiser,
    MagnitudePrior,
    ModalObservation,
    ModalReference,
    pair_uncertainty,
)
from isolation_monitor.core.monitor.trend import BaselineConfig
from isolation_monitor.core.sim.generator import generate_facility
from isolation_monitor.testing import scaled_support, synthetic_windows

STEP = 300.0


def noisy(localiser, changed, rng, freq_sd=0.002, shape_sd=0.02):
    """An observation of `changed` against the exact reference model, noise as stated (shapes in H's range)."""
    fam = localiser.family
    pr, pd = fam.predict(changed.K - fam.K0, changed.M - fam.M0, 1.0)
    f = fam.f0 * (1 + pr) * (1 + freq_sd * rng.standard_normal(fam.f0.size))
    s = fam.s0 + pd + shape_sd * rng.standard_normal((fam.f0.size, localiser.rank)) @ localiser.basis.T
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    ref = ModalReference(fam.f0, np.zeros(fam.f0.size), fam.s0, np.zeros(fam.f0.size))
    return ModalObservation(f, freq_sd * f, s, np.full(fam.f0.size, shape_sd)), ref


@pytest.mark.parametrize("prior", [MagnitudePrior(), MagnitudePrior(0.1, 0.02), MagnitudePrior(1.0, 0.5)])
def test_magnitude_prior_is_a_density_over_the_range(prior):
    bounds = (-0.95, 0.1)
    total, _ = scipy.integrate.quad(lambda t: float(np.exp(prior.log_density(t, bounds))), *bounds, points=[0.0])
    assert total == pytest.approx(1.0, abs=1e-6)
    # A broken spring is possible but rare: far less dense than a moderate loss.
    assert prior.log_density(-0.94, bounds) < prior.log_density(-0.25, bounds)


def test_laplace_volume_is_exact_for_a_quadratic_chi2():
    # χ² = Σ ((x − μ) / σ)²: the posterior is Gaussian with covariance diag(σ²), its volume (2π)^(3/2) Π σ.
    sd = np.array([0.02, 0.05, 0.03])
    bounds = np.array([[-0.95, 0.1]] * 3)
    mu = np.array([-0.3, -0.2, -0.4])
    interval, occam, identified = pair_uncertainty(lambda x: float(np.sum(((x - mu) / sd) ** 2)), mu, bounds)
    assert identified
    assert occam == pytest.approx(np.log((2 * np.pi) ** 1.5 * np.prod(sd) / 1.05**3), abs=1e-4)
    assert interval == pytest.approx(np.column_stack([mu - 1.96 * sd, mu + 1.96 * sd]), rel=1e-3)


def test_posterior_is_normalised_marginal_likelihood_times_prior(localiser, model):
    obs, ref = noisy(localiser, scaled_support(model, "S05", "z", 0.8), np.random.default_rng(3))
    fits = localiser.fit_all(obs, ref)
    p = np.array([f.probability for f in fits])
    assert p.sum() + localiser.unlisted_probability == pytest.approx(1.0, abs=1e-12)
    # Every fit keeps its evidence, a pair the data do not pin down too (its loose direction integrated over the
    # prior, docs/diagnosis.md): it is worded "location uncertain", never dropped.
    log_evidence = np.array([localiser.log_evidence(f) for f in fits])
    expected = np.exp(log_evidence - log_evidence.max())
    assert p == pytest.approx(expected / expected.sum() * (1 - localiser.unlisted_probability), abs=1e-9)


def test_places_the_data_cannot_split_are_stated_as_one_set(localiser, model):
    # Frequencies alone (shapes uninformative) cannot tell the mirror supports S07 and S08 apart: one stated set
    # "S07 z or S08 z" carrying their summed probability, which is then nearly certain.
    obs, ref = noisy(localiser, scaled_support(model, "S08", "z", 0.7), np.random.default_rng(5))
    blind = ModalObservation(obs.frequency_hz, obs.frequency_std_hz, obs.shape, np.full(6, 1e3))
    fits = localiser.fit_all(blind, ref)
    members, p = localiser.credible_set(fits, blind, ref)
    names = {m.names[0] for m in members if m.axis == "z"}
    assert {"S07", "S08"} <= names
    assert p == pytest.approx(sum(m.probability for m in members), abs=0.05)
    assert p > max(f.probability for f in fits) and p > 0.8


def test_two_moderate_changes_are_preferred_to_one_broken_spring():
    # An unseen 8-support block, its first two supports -25 % vertical, noise as stated (10 seeds): the pair leads
    # in most, and no single support beyond -80 % ever does.
    g = generate_facility(25)
    model = RigidBodyModel.from_facility(g.facility)
    loc = Localiser(model)
    a, b = (s.name for s in g.facility.supports[:2])
    changed = scaled_support(scaled_support(model, a, "z", 0.75), b, "z", 0.75)
    pair_leads, broken = 0, 0
    for seed in range(10):
        fits = loc.fit_all(*noisy(loc, changed, np.random.default_rng(seed)))
        best = fits[0]
        pair_leads += set(best.names) == {a, b} and best.axis == "z,z"
        broken += len(best.groups) == 1 and best.family == "support" and best.theta[0] < -0.8
    assert pair_leads >= 8 and broken == 0


def test_stated_probability_is_a_frequency_for_neighbouring_supports(model, localiser):
    # S13 z -30 % after a learnt baseline (synthetic windows, 2 h): over 20 seeds the leading hypothesis is right
    # about as often as it says (its neighbour S11 is the usual confusion).
    cfg = DiagnosisConfig(baseline=BaselineConfig(min_windows=48))
    faulty = scaled_support(model, "S13", "z", 0.7)
    hits, stated = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        d = Diagnoser(model, cfg, localiser)
        for w in synthetic_windows(model, STEP * np.arange(1, 61), rng):
            d.observe(w)
        windows = synthetic_windows(faulty, STEP * np.arange(61, 85), rng)
        for w in windows[:-1]:
            d.observe(w)
        last = d.update(windows[-1])
        lead = [c for c in last.supports if np.isfinite(c.set_probability)]
        places = {f"{c.name} {c.axis}" for c in lead[:1]} | set(lead[0].alternatives if lead else ())
        hits.append(last.kind == "support" and len(lead) == 1 and "S13 z" in places)
        stated.append(last.probability)
    assert np.mean(hits) >= 0.7
    assert abs(np.mean(hits) - np.mean(stated)) <= 0.15
