"""Localiser statistics: χ² of observed modal changes against every hypothesis, fits, intervals, posteriors."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import scipy.interpolate
import scipy.optimize
import scipy.stats

from ..errors import ConfigError
from ..modal import align_signs
from ..model.rigid_body import RigidBodyModel
from .hypotheses import (
    FAMILIES,
    Hypothesis,
    ModelFamily,
    PredictedChange,
    bridge_hypotheses,
    group_hypotheses,
    payload_hypotheses,
    support_hypotheses,
)


@dataclass(frozen=True)
class ModalObservation:
    """Observed modes paired to the reference modes: NaN where a reference mode was not seen.

    `shape` rows are unit sensor-point translation vectors, sign-aligned with the reference shapes.
    """

    frequency_hz: np.ndarray  # (n_modes,)
    frequency_std_hz: np.ndarray  # (n_modes,)
    shape: np.ndarray  # (n_modes, 3·n_sensors)
    shape_std: np.ndarray  # (n_modes,) per direction within the range of the sensor map
    n_windows: int = 1


@dataclass(frozen=True)
class ModalReference:
    """What 'unchanged' looks like (the model's modes or a learnt baseline): reference frequencies and unit
    sensor-point shapes, with their 1-σ.

    `shape_metric` (modes, channels, m), when given, whitens shape differences: a mode's shape χ² is
    ‖d @ shape_metric[i]‖² / σ² instead of ‖d‖² / σ² (a learnt baseline's measured, anisotropic scatter).
    """

    frequency_hz: np.ndarray
    frequency_std_hz: np.ndarray
    shape: np.ndarray
    shape_std: np.ndarray
    source: str = "model"
    shape_metric: np.ndarray | None = None


@dataclass(frozen=True)
class Fit:
    """The best fit of one hypothesis: a one-parameter group, or two support groups changing together.

    `groups` indexes `Localiser.groups`, one per parameter; `log_occam` is the log of the Laplace Occam factor
    (the parameters' posterior volume over their prior volume, ≤ 0) that the posterior probability includes.
    """

    family: str
    names: tuple[str, ...]  # one group: its members the data cannot tell apart, first = representative; a pair:
    # one representative per part
    axis: str  # a pair: "axis_a,axis_b"
    theta: np.ndarray  # (n_params,)
    interval: np.ndarray  # (n_params, 2) 95 % interval
    chi2: float
    dof: int
    probability: float = float("nan")
    location: np.ndarray | None = None
    groups: tuple[int, ...] = ()
    log_occam: float = 0.0
    identified: bool = True  # False: a pair the data do not pin down (see `pair_uncertainty`); never ranked


@dataclass(frozen=True)
class Residuals:
    """An observation against a reference as the χ² needs it: relative frequency changes `r` and their σ `sr`
    (modes,), unit-shape changes `d` (modes, channels) and their σ `sd` (modes,), which modes were `seen`, and
    the reference's shape whitening of the seen modes (`metric`, None: isotropic)."""

    r: np.ndarray
    sr: np.ndarray
    d: np.ndarray
    sd: np.ndarray
    seen: np.ndarray
    metric: np.ndarray | None

    @property
    def n_seen(self) -> int:
        return int(np.sum(self.seen))


class GroupFit(NamedTuple):
    """The best θ of one hypothesis group, its χ² and its 95 % interval (2,)."""

    theta: float
    chi2: float
    interval: np.ndarray


@dataclass(frozen=True)
class MagnitudePrior:
    """The prior over a support change's size θ = Δk/k (docs/diagnosis.md, "The probability model"): most changes
    are moderate (a zero-mean normal of 1-σ `change_std`, truncated to the search range), and a fraction `broken`
    of them anything in the range with equal density (a broken or removed spring: possible, rare). Bridges and
    payloads keep a uniform prior over their range."""

    change_std: float = 0.3
    broken: float = 0.1

    def __post_init__(self) -> None:
        if not self.change_std > 0 or not 0 < self.broken <= 1:
            raise ConfigError(f"magnitude prior needs change_std > 0 and broken in (0, 1], got {self.change_std}, "
                              f"{self.broken}")

    def log_density(self, theta: float | np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
        """log p(θ) over `bounds` (normalised there)."""
        lo, hi = bounds
        sd = self.change_std
        mass = scipy.stats.norm.cdf(hi / sd) - scipy.stats.norm.cdf(lo / sd)
        t = np.asarray(theta, float)
        normal = (1.0 - self.broken) * scipy.stats.norm.pdf(t / sd) / (sd * mass)
        return np.asarray(np.log(normal + self.broken / (hi - lo)))


@dataclass(frozen=True)
class _Setup:
    """What a `Localiser` computes from the model alone (`_setup`): the model family, the sensor map's rank and
    range basis, the hypothesis groups and their predicted changes on each group's fixed θ grid (per group, and
    all groups stacked with grids padded by repeating their last point, for one vectorised evaluation)."""

    family: ModelFamily
    rank: int
    basis: np.ndarray
    groups: list[list[Hypothesis]]
    grids: list[np.ndarray]
    pred: list[PredictedChange]
    all_r: np.ndarray
    all_d: np.ndarray
    splines: list[scipy.interpolate.CubicSpline]  # per group: θ -> (modes, 1 + channels), frequency then shape


_SETUPS: dict[bytes, _Setup] = {}
_SETUP_CACHE_SIZE = 8


def _model_key(model: RigidBodyModel, families: tuple[str, ...], grid: int) -> bytes:
    """A digest of everything a `_Setup` depends on: the matrices, the facility (supports, sensors, sizes) and
    the settings. Two models with the same digest get the same set-up."""
    h = hashlib.sha256()
    for a in (model.K, model.M, model.C, model.sensor_map(), model.mass_properties.cg):
        h.update(np.ascontiguousarray(a, float).tobytes())
    h.update(repr((model.facility, families, grid)).encode())
    return h.digest()


def _setup(model: RigidBodyModel, families: tuple[str, ...], grid: int) -> _Setup:
    """The model-only part of a `Localiser`, computed once per model (a few `Localiser`s of one model, e.g. one
    per diagnoser, restarts or tests, share it; it is never changed after construction)."""
    key = _model_key(model, families, grid)
    hit = _SETUPS.get(key)
    if hit is not None:
        return hit
    family = ModelFamily(model)
    rank = int(np.linalg.matrix_rank(family.H))
    # Orthonormal basis of the sensor map's range: rigid-body shapes and their errors live there.
    basis = np.linalg.svd(family.H, full_matrices=False)[0][:, :rank]
    makers = {"support": support_hypotheses, "bridge": bridge_hypotheses, "payload": payload_hypotheses}
    groups = [g for fam in families for g in group_hypotheses(makers[fam](model))]
    grids = [np.unique(np.concatenate([np.linspace(*g[0].bounds, grid), [0.0]])) for g in groups]
    pred: list[PredictedChange] = []
    for g, thetas in zip(groups, grids, strict=True):
        preds = [family.predict(g[0].d_k, g[0].d_m, t) for t in thetas]
        pred.append(PredictedChange(np.array([p.frequency for p in preds]), np.array([p.shape for p in preds])))
    width = max(len(t) for t in grids)
    all_r = np.array([np.concatenate([r, np.repeat(r[-1:], width - len(r), axis=0)]) for r, _ in pred])
    all_d = np.array([np.concatenate([d, np.repeat(d[-1:], width - len(d), axis=0)]) for _, d in pred])
    for a in (basis, all_r, all_d):
        a.setflags(write=False)
    splines = [scipy.interpolate.CubicSpline(t, np.concatenate([p.frequency[:, :, None], p.shape], axis=2), axis=0)
               for t, p in zip(grids, pred, strict=True)]
    out = _Setup(family, rank, basis, groups, grids, pred, all_r, all_d, splines)
    if len(_SETUPS) >= _SETUP_CACHE_SIZE:
        _SETUPS.pop(next(iter(_SETUPS)))
    _SETUPS[key] = out
    return out


# Support groups whose pairs the additive screen tries (`Localiser._additive_screen`): those that explain most alone.
SCREEN_GROUPS = 32
# Support groups screened (additively) with every other group, not only with the best `SCREEN_GROUPS`.
SCREEN_STRONG = 12
# A screened pair with a part this close to 0 nests a single change (`Localiser._unlisted`): about one grid step.
UNLISTED_NEST = 0.04
# The step (in θ) by which the forward search finds the directions a base's parameters move its prediction in.
FORWARD_STEP = 0.01
# Points of the fine θ grid a one-parameter χ² profile is evaluated on (`Localiser.fit_one`): steps of 0.1 % of
# the range.
FINE_GRID = 1001
# The axis of a support change (docs/diagnosis.md, "The probability model"): vertical only (an air spring losing
# pressure, a package levelled), every axis alike (springs lost from a package, aging), x or y only (rarer: a
# lateral restraint).
AXIS_PRIOR = {"z": 0.4, "xyz": 0.4, "x": 0.1, "y": 0.1}


class Localiser:
    """Ranks hypotheses for an observed modal change; `fit_all(obs, ref)` returns fits, most probable first.

    Priors (docs/diagnosis.md, "The probability model"): `family_prior` per family (support 0.6, bridge 0.2,
    payload 0.2), shared evenly by the family's member hypotheses; of the support family's share,
    `two_support_prior` is on two supports changing together and `three_support_prior` on three (every triple
    alike). A support change is on an axis drawn from `axis_prior` (vertical only, every axis alike, x or y
    only), shared evenly by that axis' members; the second of two changing supports changed the same way as the
    first with probability `same_axis` (a common cause: two air springs losing pressure, two packages aging),
    else on an axis drawn afresh; each axis combination is shared evenly by its pairs of members in different
    groups. Sizes: `magnitude_prior` for support changes, uniform over the range for bridges and payloads.
    """

    def __init__(self, model: RigidBodyModel, *, families: Sequence[str] = FAMILIES,
                 family_prior: dict[str, float] | None = None, two_support_prior: float = 0.25,
                 three_support_prior: float = 0.1, magnitude_prior: MagnitudePrior | None = None,
                 axis_prior: dict[str, float] | None = None, same_axis: float = 0.8, grid: int = 29) -> None:
        unknown = set(families) - set(FAMILIES)
        if unknown:
            raise ConfigError(f"unknown hypothesis families {sorted(unknown)}; choose from {', '.join(FAMILIES)}")
        if min(two_support_prior, three_support_prior) < 0 or two_support_prior + three_support_prior >= 1:
            raise ConfigError(f"two_support_prior and three_support_prior must be >= 0 with a sum below 1, got "
                              f"{two_support_prior}, {three_support_prior}")
        self.magnitude_prior = magnitude_prior or MagnitudePrior()
        several = two_support_prior + three_support_prior
        setup = _setup(model, tuple(families), grid)
        self.family, self.rank, self.basis, self.groups = setup.family, setup.rank, setup.basis, setup.groups
        self._grids, self._pred, self._all_r, self._all_d = setup.grids, setup.pred, setup.all_r, setup.all_d
        self._splines = setup.splines
        if not 0 <= same_axis <= 1:
            raise ConfigError(f"same_axis must be in [0, 1], got {same_axis}")
        self.same_axis = same_axis
        self.unlisted_probability = 0.0  # of the last `fit_all`: the screened pairs it fitted none of
        prior = {"support": 0.6, "bridge": 0.2, "payload": 0.2} if family_prior is None else dict(family_prior)
        counts = {fam: sum(len(g) for g in self.groups if g[0].family == fam) for fam in families}
        self.supports = [k for k, g in enumerate(self.groups) if g[0].family == "support"]
        axis_share = self._axis_shares(AXIS_PRIOR if axis_prior is None else axis_prior)
        # Each member hypothesis has an equal share of its family's prior (a support's: of its axis' share); a group
        # carries the sum of its members'.
        share = {fam: prior.get(fam, 0.0) * (1.0 - several if fam == "support" else 1.0) for fam in families}
        self.log_prior = np.log(np.array([share[g[0].family] * len(g) * (
            axis_share[g[0].axis] if g[0].family == "support" else 1.0 / counts[g[0].family])
            for g in self.groups]) + 1e-300)
        self.width = np.array([g[0].bounds[1] - g[0].bounds[0] for g in self.groups])
        # Two supports: per pair of support groups, the prior of the pair (its members' pairs summed; a pair
        # within one group is the group's own one-parameter change).
        self.pair_log_prior = self._pair_priors(prior.get("support", 0.0) * two_support_prior, same_axis)
        sizes = np.array([len(self.groups[k]) for k in self.supports], float)
        self.pair_prior = prior.get("support", 0.0) * two_support_prior if len(self.supports) > 1 else 0.0
        # Three: every triple of members in three different groups (elementary symmetric polynomial e3 of sizes).
        e1, e2, e3 = sizes.sum(), np.sum(sizes**2), np.sum(sizes**3)
        n_triples = (e1**3 - 3 * e1 * e2 + 2 * e3) / 6
        self.triple_prior = prior.get("support", 0.0) * three_support_prior / n_triples if n_triples >= 1 else 0.0

    def _axis_shares(self, axis_prior: dict[str, float]) -> dict[str, float]:
        """Per support axis, one member hypothesis' share of a support change: the axis' prior (renormalised over
        the axes this facility's supports have) over its number of members."""
        members: dict[str, int] = {}
        for k in self.supports:
            members[self.groups[k][0].axis] = members.get(self.groups[k][0].axis, 0) + len(self.groups[k])
        if any(w < 0 for w in axis_prior.values()) or (members and not sum(axis_prior.get(a, 0.0)
                                                                           for a in members) > 0):
            raise ConfigError(f"axis_prior needs weights >= 0 on some of {sorted(members)}, got {axis_prior}")
        total = sum(axis_prior.get(a, 0.0) for a in members)
        self.axis_probability = {a: axis_prior.get(a, 0.0) / total for a in members} if members else {}
        return {a: self.axis_probability[a] / n for a, n in members.items()}

    def _pair_priors(self, two: float, same_axis: float) -> np.ndarray:
        """log prior of every pair of support groups (supports, supports): the axis combination's probability
        (`same_axis`, `axis_probability`) shared evenly by its pairs of members in different groups, times the
        members' pairs the two groups hold. -inf on the diagonal."""
        axes = [self.groups[k][0].axis for k in self.supports]
        size = np.array([len(self.groups[k]) for k in self.supports], float)
        p = self.axis_probability
        combos: dict[tuple[str, str], float] = {}
        for a in p:
            for b in p:
                key = (min(a, b), max(a, b))
                combos[key] = combos.get(key, 0.0) + p[a] * (same_axis * (a == b) + (1 - same_axis) * p[b])
        n = len(self.supports)
        pairs: dict[tuple[str, str], float] = {}
        for i in range(n):
            for j in range(i + 1, n):
                key = (min(axes[i], axes[j]), max(axes[i], axes[j]))
                pairs[key] = pairs.get(key, 0.0) + size[i] * size[j]
        total = sum(combos[c] for c in pairs)
        out = np.full((n, n), -np.inf)
        for i in range(n):
            for j in range(n):
                key = (min(axes[i], axes[j]), max(axes[i], axes[j]))
                if i != j and two > 0:
                    out[i, j] = np.log(two * combos[key] / total * size[i] * size[j] / pairs[key])
        return out

    # -----------------------------------------------------------------------------------------------------
    @staticmethod
    def residuals(obs: ModalObservation, ref: ModalReference) -> Residuals:
        """Observed relative frequency and shape changes against `ref`, with their σ (NaN rows = unseen)."""
        r = obs.frequency_hz / ref.frequency_hz - 1.0
        sr = np.hypot(obs.frequency_std_hz, ref.frequency_std_hz) / ref.frequency_hz
        d = align_signs(np.nan_to_num(obs.shape), ref.shape) - ref.shape
        sd = np.hypot(obs.shape_std, ref.shape_std)
        seen = np.isfinite(r) & np.isfinite(sr) & (sr > 0) & np.all(np.isfinite(obs.shape), axis=1)
        return Residuals(r, sr, d, sd, seen, None if ref.shape_metric is None else ref.shape_metric[seen])

    @staticmethod
    def _shape_chi2(diff: np.ndarray, sd: np.ndarray, metric: np.ndarray | None) -> np.ndarray:
        """Σ over the (seen) modes of shape differences (..., modes, channels) over their σ, whitened by the
        reference's metric when it has one."""
        if metric is not None:
            diff = np.einsum("...nc,ncm->...nm", diff, metric)
        return np.asarray(np.sum(np.sum(diff**2, axis=-1) / sd**2, axis=-1))

    def chi2(self, d_k: np.ndarray, d_m: np.ndarray, theta: float, data: Residuals) -> float:
        """χ² of the observed changes against those the model predicts at θ."""
        seen = data.seen
        pr, pd = self.family.predict(d_k, d_m, theta)
        c = np.sum(((data.r - pr)[seen] / data.sr[seen]) ** 2)
        c += self._shape_chi2((data.d - pd)[seen], data.sd[seen], data.metric)
        return float(c)

    def whitened_residual(self, d_k: np.ndarray, d_m: np.ndarray, data: Residuals) -> np.ndarray:
        """The observed changes minus those the model predicts for K₀ + ΔK, M₀ + ΔM, whitened: its squared norm
        is `chi2` (for Gauss-Newton fits)."""
        seen = data.seen
        pr, pd = self.family.predict(d_k, d_m, 1.0)
        diff = (data.d - pd)[seen]
        if data.metric is not None:
            diff = np.einsum("nc,ncm->nm", diff, data.metric)
        return np.concatenate([(data.r - pr)[seen] / data.sr[seen], (diff / data.sd[seen, None]).ravel()])

    def dof(self, obs: ModalObservation) -> int:
        """Independent observations: per seen mode one frequency and rank(H) − 1 shape components (shapes from
        a rigid-body projection live in the rank(H) = 6 dimensional range of the sensor map, at unit norm)."""
        seen = np.isfinite(obs.frequency_hz)
        return int(np.sum(seen) * self.rank)

    def null_chi2(self, obs: ModalObservation, ref: ModalReference) -> float:
        """χ² of 'nothing changed'."""
        return self.chi2(np.zeros((6, 6)), np.zeros((6, 6)), 0.0, self.residuals(obs, ref))

    def _grid_chi2(self, k: int, data: Residuals) -> np.ndarray:
        """χ² at every precomputed grid point of group k (vectorised over the grid)."""
        seen = data.seen
        pr, pd = self._pred[k]
        c = np.sum(((data.r - pr)[:, seen] / data.sr[seen]) ** 2, axis=1)
        return np.asarray(c + self._shape_chi2((data.d - pd)[:, seen], data.sd[seen], data.metric))

    def fit_one(self, k: int, data: Residuals) -> GroupFit:
        """Best θ, its χ² and the 95 % profile interval for group k: the χ² profile on a fine θ grid from the
        predictions' cubic splines through the set-up's grid (`profile`; no eigenproblem), then one Newton step on
        the exact χ² (three eigenproblems, so θ and χ² are the model's own, not the spline's)."""
        h = self.groups[k][0]
        lo, hi = h.bounds
        fine = np.linspace(lo, hi, FINE_GRID)
        prof = self.profile(k, data, fine)
        i = int(np.argmin(prof))
        step = 1e-3 * (hi - lo)
        t0 = float(np.clip(fine[i], lo + step, hi - step))
        cm, c0, cp = (self.chi2(h.d_k, h.d_m, t, data) for t in (t0 - step, t0, t0 + step))
        theta, best = t0, c0
        curv = (cp + cm - 2 * c0) / step**2
        if curv > 0:
            t1 = float(np.clip(t0 - (cp - cm) / (2 * step) / curv, t0 - 2 * step, t0 + 2 * step))
            c1 = self.chi2(h.d_k, h.d_m, t1, data)
            if c1 < best:
                theta, best = t1, c1
        for t, c in ((t0 - step, cm), (t0 + step, cp)):
            if c < best:
                theta, best = t, c
        return GroupFit(theta, best, self._interval(data, theta, best, fine, prof))

    def profile(self, k: int, data: Residuals, thetas: np.ndarray) -> np.ndarray:
        """χ² of group k at every θ of `thetas`, from cubic splines of its predicted changes through the set-up's
        θ grid (smooth in θ: to 10⁻⁶ of a frequency on the reference facility; tested against the exact χ²)."""
        seen = data.seen
        spline = self._splines[k]
        pred = spline(thetas)  # (θ, modes, 1 + channels)
        pr, pd = pred[:, :, 0], pred[:, :, 1:]
        c = np.sum(((data.r - pr)[:, seen] / data.sr[seen]) ** 2, axis=1)
        return np.asarray(c + self._shape_chi2((data.d - pd)[:, seen], data.sd[seen], data.metric))

    def _interval(self, data: Residuals, theta: float, best: float, fine: np.ndarray, prof: np.ndarray,
                  ) -> np.ndarray:
        """Where the χ² profile (`prof` on `fine`, put at `best` at its minimum) rises by 3.84 (95 %, one
        parameter), scaled by the fit's Birge ratio when poor; the range's end where it never does."""
        dof = max(data.n_seen * self.rank - 1, 1)
        level = 3.84 * max(1.0, best / dof)
        rise = prof - prof.min()
        out = np.array([fine[0], fine[-1]], float)
        left = np.nonzero((fine < theta) & (rise > level))[0]
        if left.size:
            j = int(left.max())
            out[0] = np.interp(level, [rise[j + 1], rise[j]], [fine[j + 1], fine[j]])
        right = np.nonzero((fine > theta) & (rise > level))[0]
        if right.size:
            j = int(right.min())
            out[1] = np.interp(level, [rise[j - 1], rise[j]], [fine[j - 1], fine[j]])
        return np.array([min(out[0], theta), max(out[1], theta)])

    def fit_all(self, obs: ModalObservation, ref: ModalReference, refine: int = 8, pairs: int = 3,
                screened: int = 10) -> list[Fit]:
        """Every hypothesis group fitted on its grid, the `refine` best refined with intervals; two-support changes:
        the `screened` most promising of each pair screen (`fit_pairs`), every pair of the `pairs` + 1 best single
        support changes, and a second and third support added forward; posterior probabilities over all of them
        (likelihood times prior times the Laplace Occam factor, so a two-parameter change must earn its extra
        parameter; a pair the data do not pin down, `pair_uncertainty`, keeps its evidence), normalised together
        with the screened pairs none of these fitted (`unlisted_probability`); most probable first."""
        data = self.residuals(obs, ref)
        if not data.n_seen:
            return []
        dof = self.dof(obs)
        coarse = [self._grid_chi2(k, data) for k in range(len(self.groups))]
        # Ranked by the grid's parabolic minimum (precise data vary faster than the grid step); the `refine` best
        # and the two best of every family are refined, so no family is judged on its grid alone.
        order = np.argsort([self._parabolic_min(self._grids[k], c) for k, c in enumerate(coarse)])
        chosen = set(order[:refine].tolist())
        for fam in {g[0].family for g in self.groups}:
            chosen.update([int(k) for k in order if self.groups[k][0].family == fam][:2])
        fits = []
        for k in order:
            g = self.groups[k]
            h = g[0]
            if k in chosen:
                theta, chi2, interval = self.fit_one(int(k), data)
                occam = self._single_occam(int(k), data, theta, chi2)
            else:
                i = int(np.argmin(coarse[k]))
                theta, chi2, interval = float(self._grids[k][i]), float(coarse[k][i]), np.array(h.bounds, float)
                occam = np.nan
            fits.append(Fit(h.family, tuple(m.name for m in g), h.axis, np.array([theta]), interval[None, :], chi2,
                            dof - 1, location=h.location, groups=(int(k),), log_occam=occam))
        # A group not refined has no trustworthy curvature: it gets the least favourable factor of the refined.
        least = min((f.log_occam for f in fits if np.isfinite(f.log_occam)), default=0.0)
        fits = [f if np.isfinite(f.log_occam) else replace(f, log_occam=least) for f in fits]
        top = min(fits, key=lambda f: f.chi2 - 2 * self.log_prior[f.groups[0]])
        screen = self._additive_screen(data) if len(self.supports) > 1 and self.pair_prior > 0 else None
        fitted = self._fit_pairs(data, dof, screened, top.chi2, float(self.log_prior[top.groups[0]]), screen)
        # Greedy forward: a second support on the two best single support changes, a third on the two best pairs
        # that beat the best single change.
        singles = sorted((f for f in fits if f.family == "support"),
                         key=lambda f: -self.log_evidence(f))[:2]
        known = {tuple(sorted(f.groups)) for f in fitted}
        fitted += [f for f in self._fit_forward(data, dof, singles) if tuple(sorted(f.groups)) not in known]
        # Two neighbours that each explain the change alone (each overshooting it) are a pair neither screen nor
        # the forward step may rank first: every pair of the `pairs` best single support changes is fitted too.
        best = sorted((f for f in fits if f.family == "support"),
                      key=lambda f: -self.log_evidence(f))[:pairs + 1]
        for i, a in enumerate(best):
            for b in best[i + 1:]:
                key = tuple(sorted((a.groups[0], b.groups[0])))
                if key in known or any(tuple(sorted(f.groups)) == key for f in fitted):
                    continue
                ta, tb = float(a.theta[0]), float(b.theta[0])
                fit = self._fit_parts(data, dof, (a.groups[0], b.groups[0]),
                                      [np.array([ta / 2, tb / 2]), np.array([ta, 0.0]), np.array([0.0, tb])])
                if fit is not None:
                    fitted.append(fit)
        single = top.chi2 / 2 - self.log_prior[top.groups[0]]
        lead = sorted((f for f in fitted if -self.log_evidence(f) < single),
                      key=lambda f: -self.log_evidence(f))
        fits += fitted + self._fit_forward(data, dof, lead[:2])
        fits += self._fit_backward(data, dof, fits)
        logp = np.array([self.log_evidence(f) for f in fits])
        # A pair or triple the data do not pin down keeps its evidence with the unconstrained directions integrated
        # over their prior (`pair_uncertainty`): it may be probable, but is never stated as pinned down (the
        # diagnoser words it "location uncertain" and never makes it an ERROR).
        rest = self._unlisted(fits, screen, data)
        top_logp = max(float(logp.max()), float(rest.max(initial=-np.inf)))
        p = np.exp(logp - top_logp)
        unlisted = float(np.sum(np.exp(rest - top_logp)))
        total = p.sum() + unlisted
        p /= total
        self.unlisted_probability = unlisted / total
        fits = [replace(f, probability=float(pi)) for f, pi in zip(fits, p, strict=True)]
        return sorted(fits, key=lambda f: -f.probability)

    def _unlisted(self, fits: Sequence[Fit], screen: tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]] | None,
                  data: Residuals) -> np.ndarray:
        """log evidence of the screened pairs that were not fitted (`fit_all` names none of them, but the truth
        may be among them: they share the probability): the additive screen's χ², the pair's prior and its own
        Laplace factor from the screen's linearisation (`_screen_occam`). Pairs with a part the screen holds at
        0 are left out (they nest a single change, which is listed)."""
        pairs = [f for f in fits if len(f.groups) == 2]
        if screen is None or not pairs:
            return np.zeros(0)
        chi2, start = screen[1][0]
        index = {k: i for i, k in enumerate(self.supports)}
        mask = np.isfinite(chi2) & np.all(np.abs(start) > UNLISTED_NEST, axis=2)
        for f in pairs:
            a, b = (index[k] for k in f.groups)
            mask[a, b] = mask[b, a] = False
        ia, ib = np.nonzero(mask)
        occam = self._screen_occam(data, ia, ib, start[ia, ib])
        return np.asarray(self.pair_log_prior[ia, ib] + occam - 0.5 * chi2[ia, ib])

    def _screen_occam(self, data: Residuals, a: np.ndarray, b: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """log Laplace factor (2π)^(k/2) √det Σ_θ · p(θ_a) p(θ_b) of support-group pairs (indices into
        `supports`) at their screened θ (pairs, 2), with Σ_θ = (JᵀJ)⁻¹ from the slopes J of the parts' whitened
        predictions on their grids and each direction's curvature at least the prior's: the first-order version
        of what `_fit_parts` computes exactly (`pair_uncertainty`), at most 0. Before, every unlisted pair had the
        median factor of the fitted pairs, about e^2.5 more than its own on a 38-support block: the pairs nobody
        fitted took half the probability there, and a stated p of 0.5-0.7 was right 79 % of the time."""
        _, pred = self._whitened(data, self.supports)
        slope = np.zeros_like(pred)
        at = np.zeros(theta.shape, int)  # each part's grid point
        density = np.zeros(len(a))  # log p(θ_a) + log p(θ_b)
        for i, k in enumerate(self.supports):
            grid = self._grids[k]
            slope[i, :len(grid)] = np.gradient(pred[i, :len(grid)], grid, axis=0)
            for part, idx in ((0, a), (1, b)):
                sel = idx == i
                at[sel, part] = np.abs(grid[None, :] - theta[sel, part][:, None]).argmin(axis=1)
                density[sel] += self.magnitude_prior.log_density(theta[sel, part], self.groups[k][0].bounds)
        width = self.width[self.supports]
        jac = np.stack([slope[a, at[:, 0]] * width[a, None], slope[b, at[:, 1]] * width[b, None]], axis=2)
        # The χ² Hessian 2 JᵀJ in units of the parts' widths, each curvature at least the prior's (as
        # `pair_uncertainty` clips an unconstrained direction): Σ_θ's eigenvalues 2 / curvature.
        curvature = np.maximum(np.linalg.eigvalsh(2 * np.einsum("pmi,pmj->pij", jac, jac)), PRIOR_CURVATURE)
        log_volume = np.log(2 * np.pi) + 0.5 * np.sum(np.log(2 / curvature), axis=1) + np.log(width[a] * width[b])
        return np.asarray(np.minimum(0.0, log_volume + density))

    @staticmethod
    def _parabolic_min(grid: np.ndarray, vals: np.ndarray) -> float:
        """The minimum of the parabola through the grid's lowest point and its neighbours (at most that point's
        value, at least 0)."""
        i = int(np.argmin(vals))
        if i == 0 or i == len(vals) - 1:
            return float(vals[i])
        (x0, x1, x2), (y0, y1, y2) = grid[i - 1:i + 2], vals[i - 1:i + 2]
        # Divided differences: y = y1 + b (x − x1) + a (x − x1)², minimum y1 − b² / 4a.
        a = ((y2 - y1) / (x2 - x1) - (y1 - y0) / (x1 - x0)) / (x2 - x0)
        b = (y2 - y1) / (x2 - x1) - a * (x2 - x1)
        return float(min(y1, max(y1 - b * b / (4 * a), 0.0))) if a > 0 else float(y1)

    def log_density(self, k: int, theta: float) -> float:
        """log of group k's prior density of its parameter at θ: `magnitude_prior` for a support, uniform over
        the range otherwise."""
        h = self.groups[k][0]
        if h.family == "support":
            return float(self.magnitude_prior.log_density(theta, h.bounds))
        return float(-np.log(self.width[k]))

    def _single_occam(self, k: int, data: Residuals, theta: float, chi2: float) -> float:
        """log of the Laplace Occam factor √(2π) σ_θ p(θ̂) of group k's parameter (σ_θ from the χ² curvature at
        its best θ, p its prior density there): the marginal likelihood over θ is exp(−χ²/2) times this. At most
        0 (a parameter the data do not constrain costs nothing)."""
        h = self.groups[k][0]
        step = 1e-3 * self.width[k]
        curv = (self.chi2(h.d_k, h.d_m, theta + step, data) + self.chi2(h.d_k, h.d_m, theta - step, data)
                - 2 * chi2) / step**2
        if not curv > 0:
            return 0.0
        return min(0.0, float(np.log(np.sqrt(2 * np.pi * 2.0 / curv))) + self.log_density(k, theta))

    def likelihood_ratio(self, obs: ModalObservation, ref: ModalReference) -> float:
        """χ²(no change) − min over hypotheses and grid of χ²: the generalised likelihood ratio (×2) of the best
        one-parameter change (grid only, vectorised: a few ms)."""
        return self.likelihood_ratios([obs], ref)[0]

    def likelihood_ratios(self, observations: Sequence[ModalObservation], ref: ModalReference) -> list[float]:
        """`likelihood_ratio` of several observations against one reference, all at once: with weights w per
        mode, χ² = Σ w ‖u − p‖² = null − (2 Σ w u·p − Σ w ‖p‖²), so only the bracket is evaluated over every
        group and grid point (einsum: these products are slower threaded on a loaded machine)."""
        metric = ref.shape_metric
        pred = self._all_d if metric is None else np.einsum("gtnc,ncm->gtnm", self._all_d, metric)
        out = [0.0] * len(observations)
        rows = [(i, self.residuals(obs, ref)) for i, obs in enumerate(observations)]
        rows = [(i, res) for i, res in rows if res.n_seen]
        if not rows:
            return out
        seen = np.array([res.seen for _, res in rows])
        with np.errstate(invalid="ignore", divide="ignore"):
            wf = np.where(seen, 1.0 / np.array([res.sr for _, res in rows]) ** 2, 0.0)  # (obs, modes)
            ws = np.where(seen, 1.0 / np.array([res.sd for _, res in rows]) ** 2, 0.0)
        r = np.where(seen, np.array([res.r for _, res in rows]), 0.0)
        d = np.nan_to_num(np.array([res.d for _, res in rows]))
        if metric is not None:
            d = np.einsum("onc,ncm->onm", d, metric)
        d = np.where(seen[:, :, None], d, 0.0)
        gain = (2 * np.einsum("gtn,on->ogt", self._all_r, wf * r) - np.einsum("gtn,on->ogt", self._all_r**2, wf)
                + 2 * np.einsum("gtnm,onm->ogt", pred, d * ws[:, :, None])
                - np.einsum("gtn,on->ogt", np.sum(pred**2, axis=3), ws))
        best = gain.reshape(len(rows), -1).max(axis=1)
        for (i, _), b in zip(rows, best, strict=True):
            out[i] = max(float(b), 0.0)
        return out

    def _whitened(self, data: Residuals, groups: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """The observed changes and the groups' grid predictions as whitened vectors (χ² = squared distance):
        (m,) and (groups, grid points, m); shapes in the orthonormal basis of the sensor map's range."""
        seen = data.seen
        r = data.r[seen] / data.sr[seen]
        pr = self._all_r[list(groups)][:, :, seen] / data.sr[seen]
        d, pd = data.d[seen], self._all_d[list(groups)][:, :, seen]
        if data.metric is not None:
            d, pd = np.einsum("nc,ncm->nm", d, data.metric), np.einsum("gtnc,ncm->gtnm", pd, data.metric)
        else:
            d, pd = d @ self.basis, pd @ self.basis
        d, pd = d / data.sd[seen, None], pd / data.sd[seen, None]
        u = np.concatenate([r, d.ravel()])
        return u, np.concatenate([pr, pd.reshape(*pd.shape[:2], -1)], axis=2)

    def _pair_log_prior(self, ka: int, kb: int) -> float:
        index = {k: i for i, k in enumerate(self.supports)}
        return float(self.pair_log_prior[index[ka], index[kb]])

    def fit_pairs(self, obs: ModalObservation, ref: ModalReference, n: int = 3) -> list[Fit]:
        """The `n` most promising changes of two support groups together, fitted (see `fit_all`), whatever the
        one-parameter fits."""
        data = self.residuals(obs, ref)
        return self._fit_pairs(data, self.dof(obs), n, np.inf, -np.inf) if data.n_seen else []

    def _fit_pairs(self, data: Residuals, dof: int, n: int, single_chi2: float, single_log_prior: float,
                   screen: tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]] | None = None) -> list[Fit]:
        """Two support groups changing together: every pair screened two ways (`_additive_screen`,
        `_eigen_screen`), the `n` best of each by prior and screened χ² fitted with the full nonlinear model
        (`gauss_newton`, from every screen's start), each with its curvature interval and Occam factor.

        A candidate is fitted only when its lowest screened χ², or the exact one at its best start, is below the best
        one-parameter fit's (`single_chi2`, prior `single_log_prior`) by at least half of what the pair's lower
        prior costs it: the others could not become probable (the Occam factor of their second parameter costs
        them more again), and fitting them would only take time."""
        sup = self.supports
        if n <= 0 or len(sup) < 2 or self.pair_prior <= 0:
            return []
        log_prior = self.pair_log_prior
        upper = np.triu(np.ones((len(sup), len(sup)), bool), 1)
        single, screens = screen if screen is not None else self._additive_screen(data)
        screens = [*screens, self._eigen_screen(data)]
        # Each screen's `n` best, by prior and screened χ²; a pair one screen chose gets every screen's start and
        # lowest χ² (one screen may rank a pair well from a poor start that another screen places well).
        found: set[tuple[int, int]] = set()
        for chi2, _ in screens:
            score = np.where(upper, chi2 / 2 - log_prior, np.inf)
            found.update((int(a), int(b)) for a, b in zip(*np.unravel_index(np.argsort(score, axis=None)[:n],
                                                                            score.shape), strict=True)
                         if np.isfinite(score[a, b]))
        out = []
        for a, b in sorted(found):
            screened = [(float(chi2[a, b]), start[a, b]) for chi2, start in screens if np.isfinite(chi2[a, b])]
            low, starts = min(c for c, _ in screened), [x for _, x in screened]
            gate = single_chi2 - (single_log_prior - log_prior[a, b])
            # The part that explains more on its own first.
            first = single[a] <= single[b]
            ka, kb = (sup[a], sup[b]) if first else (sup[b], sup[a])
            fit = self._fit_pair(data, dof, ka, kb, [x if first else x[::-1] for x in starts],
                                 np.inf if low < gate else gate)
            if fit is not None:
                out.append(fit)
        return out

    def _additive_screen(self, data: Residuals, keep: int = SCREEN_GROUPS,
                         ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """Pairs of support groups on both θ grids with their predicted changes added (exact to first order,
        vectorised over pairs): each group's best χ² alone (groups,), and the screen's χ² (groups, groups) with
        the θ pair at its minimum (groups, groups, 2). Only pairs among the `keep` groups that explain most alone,
        and pairs of the `SCREEN_STRONG` best with any other, are screened (the rest inf): screening all costs
        O(groups²·grid²), and the eigen-equation screen still sees every pair."""
        sup = self.supports
        u, pred = self._whitened(data, sup)
        width = pred.shape[1]
        alone = np.sum((u - pred) ** 2, axis=2)  # (groups, grid)
        single = alone.min(axis=1)
        best = np.full((len(sup), len(sup)), np.inf)
        start = np.zeros((len(sup), len(sup), 2))
        grids = np.array([np.concatenate([g, np.repeat(g[-1:], width - len(g))])
                          for g in (self._grids[k] for k in sup)])
        chosen = np.sort(np.argsort(single)[:keep])
        sub = pred[chosen]
        flat = sub.reshape(-1, sub.shape[2])
        # einsum, not BLAS: these small products are slower threaded on a loaded machine than in one loop.
        extra = (np.sum(flat**2, axis=1) - 2 * np.einsum("gm,m->g", flat, u)).reshape(len(chosen), width)
        for ia_, a in enumerate(chosen[:-1]):
            # ‖u − p_a − p_b‖² = ‖u − p_a‖² + ‖p_b‖² − 2 u·p_b + 2 p_a·p_b over both grids at once.
            rest = chosen[ia_ + 1:]
            c = (alone[a][:, None, None] + extra[None, ia_ + 1:]
                 + 2 * np.einsum("tm,sm->ts", sub[ia_], flat[(ia_ + 1) * width:]).reshape(width, len(rest), width))
            idx = np.argmin(c.transpose(1, 0, 2).reshape(len(rest), -1), axis=1)
            ta, tb = np.unravel_index(idx, (width, width))
            best[a, rest] = c[ta, np.arange(len(rest)), tb]
            start[a, rest] = np.column_stack([grids[a, ta], grids[rest, tb]])
        # The `SCREEN_STRONG` groups that explain most alone also with every other group: a pair's second part
        # may explain little alone (on a 38-support block the true second part ranked 33rd, 72nd and 79th alone).
        flat_all = pred.reshape(-1, pred.shape[2])
        extra_all = (np.sum(flat_all**2, axis=1) - 2 * np.einsum("gm,m->g", flat_all, u)).reshape(len(sup), width)
        others = np.arange(len(sup))
        for a in np.argsort(single)[:SCREEN_STRONG]:
            c = (alone[a][:, None, None] + extra_all[None]
                 + 2 * np.einsum("tm,sm->ts", pred[a], flat_all).reshape(width, len(sup), width))
            idx = np.argmin(c.transpose(1, 0, 2).reshape(len(sup), -1), axis=1)
            ta, tb = np.unravel_index(idx, (width, width))
            val = c[ta, others, tb]
            lo, hi = np.minimum(a, others), np.maximum(a, others)
            better = (others != a) & (val < best[lo, hi])
            first = a < others
            best[lo[better], hi[better]] = val[better]
            pair = np.column_stack([np.where(first, grids[a, ta], grids[others, tb]),
                                    np.where(first, grids[others, tb], grids[a, ta])])
            start[lo[better], hi[better]] = pair[better]
        return single, [(best, start)]

    def _eigen_screen(self, data: Residuals) -> tuple[np.ndarray, np.ndarray]:
        """Every pair of support groups by the eigen-equation residual: each seen mode, with its observed
        frequency and shape carried onto the model (λ, φ), satisfies (K₀ + θ_a ΔK_a + θ_b ΔK_b − λ M₀) φ = 0,
        which is linear in θ and exact however large the change, so a weighted linear least squares per pair
        (all pairs at once) ranks the pairs even where the additive screen's χ² is poor. Returns the residual
        (groups, groups), scaled as a χ², and the θ pair (groups, groups, 2), clipped to the bounds."""
        fam = self.family
        sup = self.supports
        seen = data.seen
        lam = (2 * np.pi * fam.f0[seen] * (1 + data.r[seen])) ** 2
        shapes = fam.s0[seen] + data.d[seen]
        hinv = np.linalg.pinv(fam.H)
        phi = shapes @ hinv.T  # (seen, 6) q-shapes, mass-normalised below
        scale = 1.0 / np.sqrt(np.einsum("ni,ij,nj->n", phi, fam.M0, phi))
        phi *= scale[:, None]
        proj = self.basis @ self.basis.T
        rows_u, rows_g = [], []
        for i in range(len(lam)):
            a = fam.K0 - lam[i] * fam.M0
            mphi = fam.M0 @ phi[i]
            # The equation's error from the frequency's and the shape's (in the sensor map's range) errors.
            sl = 2 * lam[i] * data.sr[seen][i]
            ah = scale[i] * a @ hinv @ proj
            cov = sl**2 * np.outer(mphi, mphi) + data.sd[seen][i] ** 2 * ah @ ah.T
            val, vec = np.linalg.eigh(cov)
            w = (vec / np.sqrt(np.maximum(val, 1e-12 * val.max()))).T
            rows_u.append(w @ (-a @ phi[i]))
            rows_g.append(np.array([w @ (self.groups[k][0].d_k @ phi[i]) for k in sup]))
        u = np.concatenate(rows_u)
        g = np.concatenate(rows_g, axis=1).T  # (equations, groups)
        q, v = g.T @ g, g.T @ u
        qa, qb, qab = np.diag(q)[:, None], np.diag(q)[None, :], q
        det = qa * qb - qab**2
        with np.errstate(invalid="ignore", divide="ignore"):
            ta = (qb * v[:, None] - qab * v[None, :]) / det
            tb = (qa * v[None, :] - qab * v[:, None]) / det
        lo = np.array([self.groups[k][0].bounds[0] for k in sup])
        hi = np.array([self.groups[k][0].bounds[1] for k in sup])
        ta = np.clip(np.nan_to_num(ta), lo[:, None], hi[:, None])
        tb = np.clip(np.nan_to_num(tb), lo[None, :], hi[None, :])
        resid = u @ u - 2 * (ta * v[:, None] + tb * v[None, :]) + ta**2 * qa + tb**2 * qb + 2 * ta * tb * qab
        return resid, np.stack([ta, tb], axis=2)

    def _fit_pair(self, data: Residuals, dof: int, ka: int, kb: int, starts: Sequence[np.ndarray],
                  gate: float = np.inf) -> Fit | None:
        """Two support groups changing together (`_fit_parts`)."""
        return self._fit_parts(data, dof, (ka, kb), starts, gate)

    def _fit_parts(self, data: Residuals, dof: int, ks: tuple[int, ...], starts: Sequence[np.ndarray],
                   gate: float = np.inf) -> Fit | None:
        """Several support groups changing together, fitted from the best of the θ vectors `starts`; the fit's
        parts in the order given, its Occam factor with each part's prior density (`log_density`). None when the
        χ² at that start is not below `gate`."""
        hs = [self.groups[k][0] for k in ks]

        def c2(x: np.ndarray) -> float:
            return self.chi2(sum((t * h.d_k for t, h in zip(x, hs, strict=True)), np.zeros((6, 6))),
                             sum((t * h.d_m for t, h in zip(x, hs, strict=True)), np.zeros((6, 6))), 1.0, data)

        def vec(x: np.ndarray) -> np.ndarray:
            return self.whitened_residual(sum((t * h.d_k for t, h in zip(x, hs, strict=True)), np.zeros((6, 6))),
                                          sum((t * h.d_m for t, h in zip(x, hs, strict=True)), np.zeros((6, 6))),
                                          data)

        bounds = [h.bounds for h in hs]
        c0, x0 = min(((c2(x), x) for x in starts), key=lambda cx: cx[0])
        if not c0 < gate:
            return None
        box = np.array(bounds, float)
        x, chi2 = gauss_newton(vec, np.asarray(x0, float), box)
        interval, occam, identified = pair_uncertainty(c2, x, box)
        occam = min(0.0, occam + float(np.sum(np.log(box[:, 1] - box[:, 0])))
                    + sum(self.log_density(k, float(t)) for k, t in zip(ks, x, strict=True)))
        return Fit("support", tuple(h.name for h in hs), ",".join(h.axis for h in hs), x, interval, chi2,
                   dof - len(ks), groups=tuple(ks), log_occam=occam, identified=identified)

    def _fit_forward(self, data: Residuals, dof: int, bases: Sequence[Fit], n: int = 2) -> list[Fit]:
        """One more support group on each of `bases` (a one-group fit gives pairs, a pair triples): greedy forward
        search instead of all pairs or triples. For each base, every other support group is screened on its grid
        against what the base leaves unexplained (additive, vectorised over groups and grid), and the `n` best by
        prior and screened χ² are fitted with the full model (`_fit_parts`), only when the screened χ² beats the
        base's by more than the prior the extra part costs."""
        if len(self.supports) < 2:
            return []
        u, pred = self._whitened(data, self.supports)
        sizes = np.array([len(self.groups[k]) for k in self.supports], float)
        out: list[Fit] = []
        for base in bases:
            parts = len(base.groups)
            share = self.pair_prior if parts == 1 else self.triple_prior
            if parts > 2 or share <= 0:
                continue
            v = self._whitened_prediction(data, base.groups, base.theta)
            # The base's parts may re-balance when another joins (each alone overshoots what it shares with it):
            # the directions its parameters move the prediction in are projected out of the screen's residual.
            q = np.linalg.qr(np.column_stack([
                self._whitened_prediction(data, base.groups, base.theta + step) - v
                for step in FORWARD_STEP * np.eye(parts)]))[0]
            e = u - v - pred
            c = np.sum(e**2, axis=2) - np.sum((e @ q) ** 2, axis=2)  # (groups, grid): the base plus one group
            if parts == 1:
                log_prior = self.pair_log_prior[self.supports.index(base.groups[0])]
            else:
                log_prior = np.log(share * float(np.prod([len(self.groups[k]) for k in base.groups])) * sizes)
            score = c.min(axis=1) / 2 - log_prior
            cost = base.chi2 / 2 - self._log_prior(base)
            added = 0
            for j in np.argsort(score):
                kc = self.supports[int(j)]
                if kc in base.groups:
                    continue
                if added >= n or not score[j] < cost:
                    break
                t = self._grids[kc][int(np.argmin(c[j, :len(self._grids[kc])]))]
                fit = self._fit_parts(data, dof, (*base.groups, kc), [np.array([*base.theta, t])])
                if fit is not None and not any(sorted(f.groups) == sorted(fit.groups) for f in out):
                    out.append(fit)
                    added += 1
        return out

    def _fit_backward(self, data: Residuals, dof: int, fits: Sequence[Fit], n: int = 4) -> list[Fit]:
        """The pairs inside the `n` most probable triples that have a part the data do not need (its 95 % interval
        holds 0), fitted without that part where not listed: the forward search reaches a pair's third part from a
        pair of wrong neighbours, and a triple must not carry the pair it nests out of the list."""
        known = {tuple(sorted(f.groups)) for f in fits}
        out: list[Fit] = []
        for f in sorted((f for f in fits if len(f.groups) == 3),
                        key=lambda f: -self.log_evidence(f))[:n]:
            for i in range(3):
                keep = [j for j in range(3) if j != i]
                key = tuple(sorted(f.groups[j] for j in keep))
                if key in known or not f.interval[i, 0] <= 0 <= f.interval[i, 1]:
                    continue
                fit = self._fit_parts(data, dof, tuple(f.groups[j] for j in keep), [f.theta[keep]])
                if fit is not None:
                    known.add(key)
                    out.append(fit)
        return out

    def _whitened_prediction(self, data: Residuals, groups: Sequence[int], theta: np.ndarray) -> np.ndarray:
        """The predicted changes of the groups at θ (their changes added, the full model) as `_whitened`'s
        vector."""
        p = self.family.predict(*self._change(groups, theta), 1.0)
        seen = data.seen
        pd = p.shape[seen]
        pd = np.einsum("nc,ncm->nm", pd, data.metric) if data.metric is not None else pd @ self.basis
        return np.concatenate([p.frequency[seen] / data.sr[seen], (pd / data.sd[seen, None]).ravel()])

    def change_of(self, fit: Fit) -> tuple[np.ndarray, np.ndarray]:
        """ΔK, ΔM of a fit at its estimate (its parts' changes added)."""
        return self._change(fit.groups, fit.theta)

    def _change(self, groups: Sequence[int], theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ΔK, ΔM of the groups at θ, their changes added."""
        d_k, d_m = np.zeros((6, 6)), np.zeros((6, 6))
        for k, t in zip(groups, theta, strict=True):
            d_k = d_k + float(t) * self.groups[k][0].d_k
            d_m = d_m + float(t) * self.groups[k][0].d_m
        return d_k, d_m

    def separation(self, a: Fit, b: Fit, obs: ModalObservation, ref: ModalReference) -> float:
        """How far apart the data could tell two fitted hypotheses: the χ² of b's predicted changes against a's,
        with the observation's uncertainties (the expected Δχ² between them were a true)."""
        data = self.residuals(obs, ref)
        if not data.n_seen:
            return 0.0
        pa = self.family.predict(*self.change_of(a), 1.0)
        return self.chi2(*self.change_of(b), 1.0, replace(data, r=pa.frequency, d=pa.shape))

    def credible_set(self, fits: Sequence[Fit], obs: ModalObservation, ref: ModalReference,
                     max_separation: float = 9.0, min_probability: float = 0.02) -> tuple[list[Fit], float]:
        """The leading hypothesis and those the data cannot tell from it, with their summed probability.

        Members: the most probable fit, then every other of at least `min_probability` of the same family whose
        predictions lie within `max_separation` (χ², default 9: 3 σ) of its own (`separation`), e.g. neighbouring
        supports "S11 or S13", or one support −45 % and two neighbours −25 % each. Fits that only add parts to a
        member (a second support at a size the data do not tell from 0: its interval holds 0) are no other
        place; their probability goes to the set (however small each), they are not named."""
        if not fits:
            return [], 0.0
        lead = fits[0]
        members, total = [lead], lead.probability
        for f in fits[1:]:
            nests = any(set(m.groups) < set(f.groups) and all(
                f.interval[i, 0] <= 0 <= f.interval[i, 1] for i, k in enumerate(f.groups) if k not in m.groups)
                for m in members)
            if nests:  # however small each: together they may be a good share
                total += f.probability
            elif f.probability < min_probability:
                continue
            elif f.family == lead.family and self.separation(lead, f, obs, ref) <= max_separation:
                members.append(f)
                total += f.probability
        return members, min(total, 1.0)

    def log_evidence(self, fit: Fit) -> float:
        """log of a fit's unnormalised posterior: its hypothesis' prior times the marginal likelihood over its
        sizes (the Laplace approximation: exp(−χ²/2) times the Occam factor)."""
        return self._log_prior(fit) + fit.log_occam - 0.5 * fit.chi2

    def _log_prior(self, fit: Fit) -> float:
        """log prior of a fit's hypothesis (one group, a pair or a triple)."""
        if len(fit.groups) == 1:
            return float(self.log_prior[fit.groups[0]])
        if len(fit.groups) == 2:
            return self._pair_log_prior(*fit.groups)
        return float(np.log(self.triple_prior * np.prod([len(self.groups[k]) for k in fit.groups])))


# A direction of a two-parameter fit is constrained by the data when its χ² curvature (in units of the parameters'
# widths) exceeds that of a Gaussian as wide as the prior: σ² = 2 / curvature < 1 / (2π).
PRIOR_CURVATURE = 4 * np.pi
AT_BOUND = 1e-6  # a part this close to its bound (fraction of its width) is held there by the bound, not the data


def pair_uncertainty(c2: Callable[[np.ndarray], float], x: np.ndarray, bounds: np.ndarray,
                     ) -> tuple[np.ndarray, float, bool]:
    """The 95 % intervals (n, 2), log Occam factor and identifiability of a fit of n ≥ 2 parameters (two or three
    supports) at `x` within `bounds` (n, 2), from the χ² Hessian H (finite differences, covariance 2 H⁻¹).

    The Occam factor is the Laplace volume (2π)^(n/2) √det Σ over the box of the bounds (uniform prior; the
    caller replaces the box by its prior density). Identified only when H is positive definite with every
    curvature above the prior's (`PRIOR_CURVATURE`) and no part sits at its bound: otherwise the data do not pin
    the change down (a flat or saddle direction, or an estimate held by the search range), the Laplace
    approximation behind the Occam factor does not hold, and each part along an unconstrained direction gets its
    whole range as its interval. An interval never has zero width."""
    n = len(x)
    width = bounds[:, 1] - bounds[:, 0]
    h = 1e-3
    hess = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            ei, ej = np.eye(n)[i] * h * width[i], np.eye(n)[j] * h * width[j]
            hess[i, j] = hess[j, i] = (c2(x + ei + ej) - c2(x + ei - ej) - c2(x - ei + ej)
                                       + c2(x - ei - ej)) / (4 * h * h)
    val, vec = np.linalg.eigh(hess) if np.all(np.isfinite(hess)) else (np.zeros(n), np.eye(n))
    loose = val <= PRIOR_CURVATURE
    cov = 2.0 * (vec / np.maximum(val, PRIOR_CURVATURE)) @ vec.T * np.outer(width, width)
    sd = np.sqrt(np.diag(cov))
    lo = np.maximum(x - 1.96 * sd, bounds[:, 0])
    hi = np.minimum(x + 1.96 * sd, bounds[:, 1])
    free = np.any(np.abs(vec[:, loose]) > 0.1, axis=1)  # parts with a share in an unconstrained direction
    lo, hi = np.where(free, bounds[:, 0], lo), np.where(free, bounds[:, 1], hi)
    pinned = np.any(np.minimum(x - bounds[:, 0], bounds[:, 1] - x) <= AT_BOUND * width)
    occam = min(0.0, float(0.5 * n * np.log(2 * np.pi) + 0.5 * np.log(np.linalg.det(cov)) - np.sum(np.log(width))))
    return np.column_stack([lo, hi]), occam, not (loose.any() or pinned)


def gauss_newton(vec: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, bounds: np.ndarray,
                 iterations: int = 30) -> tuple[np.ndarray, float]:
    """The minimum of ‖vec(x)‖² within `bounds` (n, 2) from x0: projected Gauss-Newton with a forward-difference
    Jacobian and step halving (a few iterations for a χ² that is nearly quadratic in a few parameters; L-BFGS-B
    with numerical gradients needed several times the model evaluations). Returns x and the χ² there."""
    width = bounds[:, 1] - bounds[:, 0]
    x = np.clip(x0, bounds[:, 0], bounds[:, 1])
    r = vec(x)
    best = float(r @ r)
    for _ in range(iterations):
        h = 1e-5 * width
        jac = np.empty((r.size, x.size))
        for i in range(x.size):
            step = np.where(np.arange(x.size) == i, h, 0.0)
            # Step inwards at an upper bound.
            sign = -1.0 if x[i] + h[i] > bounds[i, 1] else 1.0
            jac[:, i] = (vec(x + sign * step) - r) / (sign * h[i])
        # Parameters held at a bound by the downhill direction stay there (projected step).
        grad = jac.T @ r
        free = ~(((x <= bounds[:, 0]) & (grad > 0)) | ((x >= bounds[:, 1]) & (grad < 0)))
        dx = np.zeros_like(x)
        if free.any():
            dx[free] = np.linalg.lstsq(jac[:, free], -r, rcond=None)[0]
        moved = False
        for _ in range(8):
            xn = np.clip(x + dx, bounds[:, 0], bounds[:, 1])
            rn = vec(xn)
            cn = float(rn @ rn)
            if cn < best:
                moved = best - cn > 1e-9 * max(best, 1.0)
                x, r, best = xn, rn, cn
                break
            dx = dx / 2
        if not moved or np.all(np.abs(dx) < 1e-7 * width):
            break
    return x, best
