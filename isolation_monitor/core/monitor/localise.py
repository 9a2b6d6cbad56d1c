"""Localiser statistics: χ² of observed modal changes against every hypothesis, fits, intervals, posteriors."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import scipy.optimize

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
    """The best 1-parameter (or few-parameter) fit of one hypothesis group."""

    family: str
    names: tuple[str, ...]  # the group: members the data cannot tell apart, first = representative
    axis: str
    theta: np.ndarray  # (n_params,)
    interval: np.ndarray  # (n_params, 2) 95 % profile interval
    chi2: float
    dof: int
    probability: float = float("nan")
    location: np.ndarray | None = None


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


class Localiser:
    """Ranks hypotheses for an observed modal change; `fit_all(obs, ref)` returns fits, most probable first."""

    def __init__(self, model: RigidBodyModel, *, families: Sequence[str] = FAMILIES,
                 family_prior: dict[str, float] | None = None, grid: int = 29) -> None:
        unknown = set(families) - set(FAMILIES)
        if unknown:
            raise ConfigError(f"unknown hypothesis families {sorted(unknown)}; choose from {', '.join(FAMILIES)}")
        self.family = ModelFamily(model)
        self.rank = int(np.linalg.matrix_rank(self.family.H))
        # Orthonormal basis of the sensor map's range: rigid-body shapes and their errors live there.
        self.basis = np.linalg.svd(self.family.H, full_matrices=False)[0][:, :self.rank]
        makers = {"support": support_hypotheses, "bridge": bridge_hypotheses, "payload": payload_hypotheses}
        self.groups = [g for fam in families for g in group_hypotheses(makers[fam](model))]
        prior = {"support": 0.6, "bridge": 0.2, "payload": 0.2} if family_prior is None else dict(family_prior)
        counts = {fam: sum(len(g) for g in self.groups if g[0].family == fam) for fam in families}
        # Each member hypothesis has an equal share of its family's prior; a group carries the sum of its members'.
        self.log_prior = np.log(np.array([prior.get(g[0].family, 0.0) * len(g) / counts[g[0].family]
                                          for g in self.groups]) + 1e-300)
        # Predictions on a fixed θ grid per group do not depend on the data: computed once.
        self._grids = [np.unique(np.concatenate([np.linspace(*g[0].bounds, grid), [0.0]])) for g in self.groups]
        self._pred: list[PredictedChange] = []  # per group, stacked over its grid
        for g, thetas in zip(self.groups, self._grids, strict=True):
            preds = [self.family.predict(g[0].d_k, g[0].d_m, t) for t in thetas]
            self._pred.append(PredictedChange(np.array([p.frequency for p in preds]),
                                              np.array([p.shape for p in preds])))
        # All groups stacked (grids padded by repeating their last point) for one vectorised evaluation.
        width = max(len(t) for t in self._grids)
        self._all_r = np.array([np.concatenate([r, np.repeat(r[-1:], width - len(r), axis=0)]) for r, _ in self._pred])
        self._all_d = np.array([np.concatenate([d, np.repeat(d[-1:], width - len(d), axis=0)]) for _, d in self._pred])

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
        """Best θ, its χ² and the 95 % profile interval for group k (grid, then bounded refinement)."""
        h = self.groups[k][0]
        grid, vals = self._grids[k], self._grid_chi2(k, data)
        i = int(np.argmin(vals))
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        lo, hi = h.bounds
        res = scipy.optimize.minimize_scalar(lambda t: self.chi2(h.d_k, h.d_m, t, data), bounds=(a, b),
                                             method="bounded", options={"xatol": 1e-4 * (hi - lo)})
        theta, best = (float(res.x), float(res.fun)) if res.fun < vals[i] else (float(grid[i]), float(vals[i]))
        return GroupFit(theta, best, self._interval(h, data, theta, best, grid, vals))

    def _interval(self, h: Hypothesis, data: Residuals, theta: float, best: float, grid: np.ndarray,
                  vals: np.ndarray) -> np.ndarray:
        """Where the χ² profile rises by 3.84 (95 %, one parameter), scaled by the fit's Birge ratio when poor."""
        dof = max(data.n_seen * self.rank - 1, 1)
        level = best + 3.84 * max(1.0, best / dof)

        def f(t: float) -> float:
            return self.chi2(h.d_k, h.d_m, t, data) - level

        lo, hi = h.bounds
        out = np.array([lo, hi], float)
        left = grid[(grid < theta) & (vals > level)]
        if left.size:
            out[0] = scipy.optimize.brentq(f, left.max(), theta, xtol=1e-5)
        right = grid[(grid > theta) & (vals > level)]
        if right.size:
            out[1] = scipy.optimize.brentq(f, theta, right.min(), xtol=1e-5)
        return out

    def fit_all(self, obs: ModalObservation, ref: ModalReference, refine: int = 8) -> list[Fit]:
        """Every hypothesis group fitted on its grid, the `refine` best refined with intervals; posterior
        probabilities over the groups; most probable first."""
        data = self.residuals(obs, ref)
        if not data.n_seen:
            return []
        dof = self.dof(obs)
        coarse = [self._grid_chi2(k, data) for k in range(len(self.groups))]
        order = np.argsort([c.min() for c in coarse])
        fits = []
        for rank, k in enumerate(order):
            g = self.groups[k]
            h = g[0]
            if rank < refine:
                theta, chi2, interval = self.fit_one(int(k), data)
            else:
                i = int(np.argmin(coarse[k]))
                theta, chi2, interval = float(self._grids[k][i]), float(coarse[k][i]), np.array(h.bounds, float)
            fits.append(Fit(h.family, tuple(m.name for m in g), h.axis, np.array([theta]), interval[None, :], chi2,
                            dof - 1, location=h.location))
        logp = self.log_prior - 0.5 * np.array([f.chi2 for f in fits])
        p = np.exp(logp - logp.max())
        p /= p.sum()
        fits = [Fit(f.family, f.names, f.axis, f.theta, f.interval, f.chi2, f.dof, float(pi), f.location)
                for f, pi in zip(fits, p, strict=True)]
        return sorted(fits, key=lambda f: -f.probability)

    def likelihood_ratio(self, obs: ModalObservation, ref: ModalReference) -> float:
        """χ²(no change) − min over hypotheses and grid of χ²: the generalised likelihood ratio (×2) of the best
        one-parameter change (grid only, vectorised: a few ms)."""
        return self.likelihood_ratios([obs], ref)[0]

    def likelihood_ratios(self, observations: Sequence[ModalObservation], ref: ModalReference) -> list[float]:
        """`likelihood_ratio` of several observations against one reference (whitening the predictions once)."""
        metric = ref.shape_metric
        pred = self._all_d if metric is None else np.matmul(self._all_d.transpose(2, 0, 1, 3),
                                                            metric[:, None]).transpose(1, 2, 0, 3)
        out = []
        for obs in observations:
            res = self.residuals(obs, ref)
            r, sr, d, sd, seen = res.r, res.sr, res.d, res.sd, res.seen
            if not res.n_seen:
                out.append(0.0)
                continue
            if metric is not None:
                d = np.einsum("nc,ncm->nm", d, metric)
            c = np.sum(((r - self._all_r)[:, :, seen] / sr[seen]) ** 2, axis=2)
            c += np.sum(np.sum((d - pred)[:, :, seen] ** 2, axis=3) / sd[seen] ** 2, axis=2)
            null = np.sum((r[seen] / sr[seen]) ** 2) + np.sum(np.sum(d[seen] ** 2, axis=1) / sd[seen] ** 2)
            out.append(max(float(null - c.min()), 0.0))
        return out

    def fit_pair(self, obs: ModalObservation, ref: ModalReference, candidates: Sequence[Fit], leaders: int = 3,
                 ) -> Fit | None:
        """Sparse fallback: the best two-support change, pairing each of the `leaders` best single-support fits
        with every other support group (a greedy, matching-pursuit style search on the nonlinear model)."""
        data = self.residuals(obs, ref)
        supports = [g[0] for g in self.groups if g[0].family == "support"]
        by_name = {(h.name, h.axis): h for h in supports}
        lead = [by_name[(f.names[0], f.axis)] for f in candidates if f.family == "support"][:leaders]
        best: Fit | None = None
        tried: set[frozenset[tuple[str, str]]] = set()
        for a, fa in zip(lead, [f for f in candidates if f.family == "support"], strict=False):
            for b in supports:
                key = frozenset(((a.name, a.axis), (b.name, b.axis)))
                if b is a or key in tried:
                    continue
                tried.add(key)

                def c2(x: np.ndarray, a: Hypothesis = a, b: Hypothesis = b) -> float:
                    return self.chi2(x[0] * a.d_k + x[1] * b.d_k, np.zeros((6, 6)), 1.0, data)

                bounds = [a.bounds, b.bounds]
                x0 = np.array([float(fa.theta[0]), -0.05])
                res = scipy.optimize.minimize(c2, x0, method="L-BFGS-B", bounds=bounds)
                if best is None or res.fun < best.chi2:
                    best = Fit("support", (a.name, b.name), f"{a.axis},{b.axis}", res.x, np.zeros((2, 2)),
                               float(res.fun), self.dof(obs) - 2)
                    best_c2, best_bounds = c2, bounds
        if best is None:
            return None
        interval = self._pair_interval(best_c2, best.theta, best_bounds, best.chi2)
        return replace(best, interval=interval)

    @staticmethod
    def _pair_interval(c2: Callable[[np.ndarray], float], x: np.ndarray, bounds: list[tuple[float, float]],
                       best: float) -> np.ndarray:
        """95 % intervals of a two-parameter fit from the χ² curvature (finite differences), within the bounds."""
        h = 1e-3
        hess = np.zeros((2, 2))
        for i in range(2):
            for j in range(2):
                ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
                hess[i, j] = (c2(x + ei + ej) - c2(x + ei - ej) - c2(x - ei + ej) + c2(x - ei - ej)) / (4 * h * h)
        try:
            cov = 2.0 * np.linalg.inv(hess)
            sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        except np.linalg.LinAlgError:
            sd = np.full(2, np.inf)
        lo = np.maximum(x - 1.96 * sd, [b[0] for b in bounds])
        hi = np.minimum(x + 1.96 * sd, [b[1] for b in bounds])
        return np.column_stack([lo, hi])
