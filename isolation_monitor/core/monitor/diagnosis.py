"""Where did the isolation change? One-parameter nonlinear model updates ranked by likelihood.

Each hypothesis changes the model along one direction that is linear in its parameter θ:
K(θ) = K₀ + θ ΔK, M(θ) = M₀ + θ ΔM (a support's stiffness on one axis, a bridge spring at a point, added mass).
For each, the full eigenproblem is solved over θ (no linearisation), the predicted changes of the mode
frequencies and sensor-point mode shapes are compared with the observed changes against the reference, and the
best θ, its χ² profile interval and a posterior probability are reported. Hypotheses whose ΔK are identical
(e.g. the x-stiffness of supports on the same side, whose x position does not enter K) form one group: the data
cannot tell them apart, and the report lists them together.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats

from ..errors import ConfigError
from ..model.rigid_body import RigidBodyModel, rigid_map
from ..results import DataQuality, IdentifiedMode, Level, WindowResult
from .effectiveness import predicted_isolation
from .trend import (
    Baseline,
    BaselineConfig,
    BaselineStatistics,
    TrendConfig,
    TrendMonitor,
    TrendStatus,
    excitation_factor,
)

AXES = ("x", "y", "z")
FAMILIES = ("support", "bridge", "payload")


@dataclass(frozen=True)
class Hypothesis:
    """One direction of change: K(θ) = K₀ + θ ΔK, M(θ) = M₀ + θ ΔM, θ within `bounds`.

    For a support θ is the fractional stiffness change; for a bridge the bridge stiffness as a fraction of the
    total support stiffness along that axis; for a payload the added mass as a fraction of the total mass.
    """

    family: str
    name: str
    axis: str
    d_k: np.ndarray
    d_m: np.ndarray
    bounds: tuple[float, float]
    location: np.ndarray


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
class Reference:
    """What 'unchanged' looks like: reference frequencies and unit sensor-point shapes, with their 1-σ.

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


def unit_shapes(model_shapes: np.ndarray, sensor_map: np.ndarray) -> np.ndarray:
    """Sensor-point translation vectors (rows) of q-shapes (columns), unit norm, largest component positive."""
    s = (sensor_map @ model_shapes).T
    s = s / np.linalg.norm(s, axis=1, keepdims=True)
    idx = np.argmax(np.abs(s), axis=1)
    return s * np.sign(s[np.arange(len(s)), idx])[:, None]


def align(shapes: np.ndarray, to: np.ndarray) -> np.ndarray:
    """Flip each row of `shapes` so it has a non-negative dot product with the same row of `to`."""
    sgn = np.sign(np.sum(shapes * to, axis=1))
    sgn[sgn == 0] = 1.0
    return shapes * sgn[:, None]


def mac_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MAC between every row of `a` and every row of `b` (real vectors)."""
    num = (a @ b.T) ** 2
    den = np.outer(np.sum(a * a, axis=1), np.sum(b * b, axis=1))
    return num / np.maximum(den, 1e-300)


class ModelFamily:
    """The reference model and the modal predictions of any K₀ + θ ΔK, M₀ + θ ΔM, tracked to its modes."""

    def __init__(self, model: RigidBodyModel) -> None:
        self.model = model
        self.H = model.sensor_map()
        self.K0 = model.K
        self.M0 = model.M
        w2, phi = scipy.linalg.eigh(self.K0, self.M0)
        self.f0 = np.sqrt(np.maximum(w2, 0.0)) / (2 * np.pi)
        self.s0 = unit_shapes(phi, self.H)

    def predict(self, d_k: np.ndarray, d_m: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """Relative frequency changes (n,) and shape changes (n, 3·ns) of the reference modes at θ."""
        w2, phi = scipy.linalg.eigh(self.K0 + theta * d_k, self.M0 + theta * d_m)
        f = np.sqrt(np.maximum(w2, 0.0)) / (2 * np.pi)
        s = unit_shapes(phi, self.H)
        # Track modes by shape (and frequency as a tie-breaker): close modes may swap order as θ grows.
        cost = (1.0 - mac_matrix(self.s0, s)) + 0.1 * np.abs(np.log(f[None, :] / self.f0[:, None]))
        _, col = scipy.optimize.linear_sum_assignment(cost)
        s = align(s[col], self.s0)
        return f[col] / self.f0 - 1.0, s - self.s0


def support_hypotheses(model: RigidBodyModel, bounds: tuple[float, float] = (-0.95, 0.1)) -> list[Hypothesis]:
    """A stiffness change of one support on one of its own axes (θ = Δk/k)."""
    cg = model.mass_properties.cg
    out = []
    for s in model.facility.supports:
        t = rigid_map(s.position - cg)
        for a in range(3):
            if s.stiffness[a] <= 0:
                continue
            e = t.T @ s.rotation[:, a]
            out.append(Hypothesis("support", s.name, AXES[a], s.stiffness[a] * np.outer(e, e), np.zeros((6, 6)),
                                  bounds, s.position.copy()))
    return out


def bridge_points(model: RigidBodyModel) -> list[tuple[str, np.ndarray]]:
    """Candidate contact points of a bridge: every support and the middles and corners of the block's faces at
    the supports' height and at the top (the bounding box of the supports and sensors)."""
    f = model.facility
    pts = np.array([s.position for s in f.supports] + [s.position for s in f.sensors])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid = 0.5 * (lo + hi)
    zs = sorted({float(np.mean([s.position[2] for s in f.supports])), float(hi[2])})
    out = [(f"at {s.name}", s.position.copy()) for s in f.supports]
    for z in zs:
        level = "top" if z == hi[2] and len(zs) > 1 else "spring level"
        for label, x, y in (("+x end", hi[0], mid[1]), ("-x end", lo[0], mid[1]), ("+y side", mid[0], hi[1]),
                            ("-y side", mid[0], lo[1]), ("+x+y corner", hi[0], hi[1]), ("+x-y corner", hi[0], lo[1]),
                            ("-x+y corner", lo[0], hi[1]), ("-x-y corner", lo[0], lo[1])):
            out.append((f"{label}, {level}", np.array([x, y, z])))
    return out


def bridge_hypotheses(model: RigidBodyModel, bounds: tuple[float, float] = (0.0, 3.0)) -> list[Hypothesis]:
    """A spring between a block point and the ground along a facility axis (θ = k_bridge / Σ k along it)."""
    cg = model.mass_properties.cg
    total = np.sum([np.diag(s.stiffness_matrix()) for s in model.facility.supports], axis=0)
    out = []
    for name, p in bridge_points(model):
        t = rigid_map(p - cg)
        for a in range(3):
            e = t[a]
            out.append(Hypothesis("bridge", name, AXES[a], total[a] * np.outer(e, e), np.zeros((6, 6)), bounds, p))
    return out


def payload_hypotheses(model: RigidBodyModel, bounds: tuple[float, float] = (-0.3, 0.5),
                       point_bounds: tuple[float, float] = (-0.1, 0.3)) -> list[Hypothesis]:
    """Mass scaled uniformly (all frequencies shift together) or a point mass added on the block top."""
    mp = model.mass_properties
    f = model.facility
    top = max(s.position[2] for s in f.sensors) if f.sensors else mp.cg[2]
    xs = [s.position[0] for s in f.sensors] or [mp.cg[0]]
    # Uniform scaling M(θ) = M₀ (1 + θ): indistinguishable from all springs softening together.
    out = [Hypothesis("payload", "uniform", "mass", np.zeros((6, 6)), model.M.copy(), bounds, mp.cg.copy())]
    for label, x in (("top centre", mp.cg[0]), ("top +x end", max(xs)), ("top -x end", min(xs))):
        p = np.array([x, mp.cg[1], top])
        t = rigid_map(p - mp.cg)
        out.append(Hypothesis("payload", label, "mass", np.zeros((6, 6)), mp.mass * t.T @ t, point_bounds, p))
    return out


def group_hypotheses(hyps: Sequence[Hypothesis]) -> list[list[Hypothesis]]:
    """Group hypotheses of a family whose ΔK, ΔM and bounds coincide: no modal data can separate them."""
    groups: list[list[Hypothesis]] = []
    for h in hyps:
        for g in groups:
            r = g[0]
            scale = max(np.abs(r.d_k).max(), np.abs(r.d_m).max(), 1e-300)
            if (r.family == h.family and r.axis == h.axis and r.bounds == h.bounds
                    and np.allclose(r.d_k, h.d_k, rtol=0, atol=1e-9 * scale)
                    and np.allclose(r.d_m, h.d_m, rtol=0, atol=1e-9 * scale)):
                g.append(h)
                break
        else:
            groups.append([h])
    return groups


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
        self._pred = []
        for g, thetas in zip(self.groups, self._grids, strict=True):
            preds = [self.family.predict(g[0].d_k, g[0].d_m, t) for t in thetas]
            self._pred.append((np.array([p[0] for p in preds]), np.array([p[1] for p in preds])))
        # All groups stacked (grids padded by repeating their last point) for one vectorised evaluation.
        width = max(len(t) for t in self._grids)
        self._all_r = np.array([np.concatenate([r, np.repeat(r[-1:], width - len(r), axis=0)]) for r, _ in self._pred])
        self._all_d = np.array([np.concatenate([d, np.repeat(d[-1:], width - len(d), axis=0)]) for _, d in self._pred])

    # -----------------------------------------------------------------------------------------------------
    @staticmethod
    def residuals(obs: ModalObservation, ref: Reference) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Observed relative frequency changes, their σ, observed shape changes and their σ (NaN rows = unseen)."""
        r = obs.frequency_hz / ref.frequency_hz - 1.0
        sr = np.hypot(obs.frequency_std_hz, ref.frequency_std_hz) / ref.frequency_hz
        d = align(np.nan_to_num(obs.shape), ref.shape) - ref.shape
        sd = np.hypot(obs.shape_std, ref.shape_std)
        return r, sr, d, sd

    @staticmethod
    def _shape_chi2(diff: np.ndarray, sd: np.ndarray, metric: np.ndarray | None) -> np.ndarray:
        """Σ over the (seen) modes of shape differences (..., modes, channels) over their σ, whitened by the
        reference's metric when it has one."""
        if metric is not None:
            diff = np.einsum("...nc,ncm->...nm", diff, metric)
        return np.sum(np.sum(diff**2, axis=-1) / sd**2, axis=-1)

    def chi2(self, d_k: np.ndarray, d_m: np.ndarray, theta: float, data: tuple) -> float:
        """χ² of the observed changes against those the model predicts at θ."""
        r, sr, d, sd, seen, metric = data
        pr, pd = self.family.predict(d_k, d_m, theta)
        c = np.sum(((r - pr)[seen] / sr[seen]) ** 2)
        c += self._shape_chi2((d - pd)[seen], sd[seen], metric)
        return float(c)

    def _data(self, obs: ModalObservation, ref: Reference) -> tuple:
        r, sr, d, sd = self.residuals(obs, ref)
        seen = np.isfinite(r) & np.isfinite(sr) & (sr > 0) & np.all(np.isfinite(obs.shape), axis=1)
        return r, sr, d, sd, seen, None if ref.shape_metric is None else ref.shape_metric[seen]

    def dof(self, obs: ModalObservation) -> int:
        """Independent observations: per seen mode one frequency and rank(H) − 1 shape components (shapes from
        a rigid-body projection live in the rank(H) = 6 dimensional range of the sensor map, at unit norm)."""
        seen = np.isfinite(obs.frequency_hz)
        return int(np.sum(seen) * self.rank)

    def null_chi2(self, obs: ModalObservation, ref: Reference) -> float:
        """χ² of 'nothing changed'."""
        return self.chi2(np.zeros((6, 6)), np.zeros((6, 6)), 0.0, self._data(obs, ref))

    def _grid_chi2(self, k: int, data: tuple) -> np.ndarray:
        """χ² at every precomputed grid point of group k (vectorised over the grid)."""
        r, sr, d, sd, seen, metric = data
        pr, pd = self._pred[k]
        c = np.sum(((r - pr)[:, seen] / sr[seen]) ** 2, axis=1)
        return c + self._shape_chi2((d - pd)[:, seen], sd[seen], metric)

    def fit_one(self, k: int, data: tuple) -> tuple[float, float, np.ndarray]:
        """Best θ, its χ² and the 95 % profile interval for group k (grid, then bounded refinement)."""
        h = self.groups[k][0]
        grid, vals = self._grids[k], self._grid_chi2(k, data)
        i = int(np.argmin(vals))
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        lo, hi = h.bounds
        res = scipy.optimize.minimize_scalar(lambda t: self.chi2(h.d_k, h.d_m, t, data), bounds=(a, b),
                                             method="bounded", options={"xatol": 1e-4 * (hi - lo)})
        theta, best = (float(res.x), float(res.fun)) if res.fun < vals[i] else (float(grid[i]), float(vals[i]))
        return theta, best, self._interval(h, data, theta, best, grid, vals)

    def _interval(self, h: Hypothesis, data: tuple, theta: float, best: float, grid: np.ndarray,
                  vals: np.ndarray) -> np.ndarray:
        """Where the χ² profile rises by 3.84 (95 %, one parameter), scaled by the fit's Birge ratio when poor."""
        dof = max(int(np.sum(data[4])) * self.rank - 1, 1)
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

    def fit_all(self, obs: ModalObservation, ref: Reference, refine: int = 8) -> list[Fit]:
        """Every hypothesis group fitted on its grid, the `refine` best refined with intervals; posterior
        probabilities over the groups; most probable first."""
        data = self._data(obs, ref)
        if not np.any(data[4]):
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

    def likelihood_ratio(self, obs: ModalObservation, ref: Reference) -> float:
        """χ²(no change) − min over hypotheses and grid of χ²: the generalised likelihood ratio (×2) of the best
        one-parameter change (grid only, vectorised: a few ms)."""
        return self.likelihood_ratios([obs], ref)[0]

    def likelihood_ratios(self, observations: Sequence[ModalObservation], ref: Reference) -> list[float]:
        """`likelihood_ratio` of several observations against one reference (whitening the predictions once)."""
        metric = ref.shape_metric
        pred = self._all_d if metric is None else np.matmul(self._all_d.transpose(2, 0, 1, 3),
                                                            metric[:, None]).transpose(1, 2, 0, 3)
        out = []
        for obs in observations:
            r, sr, d, sd, seen, _ = self._data(obs, ref)
            if not np.any(seen):
                out.append(0.0)
                continue
            if metric is not None:
                d = np.einsum("nc,ncm->nm", d, metric)
            c = np.sum(((r - self._all_r)[:, :, seen] / sr[seen]) ** 2, axis=2)
            c += np.sum(np.sum((d - pred)[:, :, seen] ** 2, axis=3) / sd[seen] ** 2, axis=2)
            null = np.sum((r[seen] / sr[seen]) ** 2) + np.sum(np.sum(d[seen] ** 2, axis=1) / sd[seen] ** 2)
            out.append(max(float(null - c.min()), 0.0))
        return out

    def fit_pair(self, obs: ModalObservation, ref: Reference, candidates: Sequence[Fit], leaders: int = 3,
                 ) -> Fit | None:
        """Sparse fallback: the best two-support change, pairing each of the `leaders` best single-support fits
        with every other support group (a greedy, matching-pursuit style search on the nonlinear model)."""
        data = self._data(obs, ref)
        supports = [g[0] for g in self.groups if g[0].family == "support"]
        by_name = {(h.name, h.axis): h for h in supports}
        lead = [by_name[(f.names[0], f.axis)] for f in candidates if f.family == "support"][:leaders]
        best: Fit | None = None
        tried: set[frozenset] = set()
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
    def _pair_interval(c2, x: np.ndarray, bounds: list, best: float) -> np.ndarray:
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


# ---------------------------------------------------------------------------------------------------------
# The diagnoser: pairing, baseline, trend charts, localisation and the report


@dataclass(frozen=True)
class DiagnosisConfig:
    """Settings of `Diagnoser`; every default suits 600 s windows with 50 % overlap."""

    trend: TrendConfig = field(default_factory=TrendConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    use_model_reference: bool = False  # compare with the model itself (validated model, simulation) not a baseline
    model_uncertainty_pct: float = 1.0  # 1-σ of the model's frequencies when it is the reference (0 in simulation)
    model_tolerance_pct: float = 5.0  # a deviation from the model this large is a change even without a baseline
    default_frequency_std_pct: float = 0.3  # used when a mode comes without frequency_std_hz
    shape_std: float = 0.05  # 1-σ of a window's unit sensor-point shape per direction within the range of H
    gross_z: float = 8.0  # one window this far from the baseline is a change at once (bridges)
    min_mac: float = 0.5  # pairing gates between identified and reference modes
    max_shift: float = 0.3
    sensor_residual_limit: float = 0.25  # a sensor whose non-rigid residual ratio exceeds this is faulty
    error_change_pct: float = 20.0  # a support change at least this large is an ERROR, smaller ones WARN
    min_delta_chi2: float = 9.0  # χ² gain over "no change" below which the location is called uncertain
    max_windows: int = 144  # windows combined at most for one localisation (12 h)
    # Windows back to test for a change with the likelihood ratio of frequencies and shapes; () = charts only.
    # Not 1: with 50 % overlap two windows average to the σ of one, so a lasting change is as plain after two
    # windows (5 min later), while a one-window identification glitch counts a quarter; the two largest healthy
    # simulated values (37.2, 39.0 against 40.6) were such single windows (a close mode missed, a σ 4x too small).
    glr_spans: tuple[int, ...] = (2, 4, 8, 16, 24, 48, 96, 144)
    # Against a learnt baseline its limit is the χ²₁ Bonferroni value times this. Measured (Simulator ->
    # ModalPipeline at 20 Hz, 6 h learning then 24 h, BaselineConfig.shape_floor 0.5): with spans 1-144, sim seeds
    # 0-70 (8 seeds, excitation 0.56-1.85x, 2304 windows) gave median / 90 / 99 / 99.9 % / max 5.8 / 10.0 / 16.3 /
    # 22.6 / 27.5 against 6.2 / 10.9 / 16.1 / 20.3 / 22.7 for ideal Gaussian errors (synthetic_windows, 8 seeds),
    # up to 1.21x heavier, hence 1.25; with spans 2-144, those seeds and sim seeds 1000-1050 (4032 windows) gave
    # a maximum of 20.9 (ideal: 22.7), the limit being 40.3 at one false alarm a year. With an isotropic shape σ
    # the same healthy windows reached 115 (225 of 2304 above the nominal 32.5).
    glr_inflation: float = 1.25
    families: tuple[str, ...] = FAMILIES

    def __post_init__(self) -> None:
        positive = ("model_tolerance_pct", "default_frequency_std_pct", "shape_std", "gross_z", "max_shift",
                    "sensor_residual_limit", "error_change_pct", "glr_inflation")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"diagnosis {name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.min_mac < 1:
            raise ConfigError(f"diagnosis min_mac must be in [0, 1), got {self.min_mac}")
        if self.max_windows < 1:
            raise ConfigError(f"diagnosis max_windows must be >= 1, got {self.max_windows}")
        unknown = set(self.families) - set(FAMILIES)
        if unknown or not self.families:
            raise ConfigError(f"diagnosis families must be some of {', '.join(FAMILIES)}, got {list(self.families)}")


@dataclass(frozen=True)
class SupportChange:
    """One localised change: a support's stiffness (%), a bridge's stiffness (% of the total along the axis) or
    a payload's mass (% of the total); `equivalent` lists places the data cannot tell apart from `name`."""

    name: str
    axis: str
    change_pct: float
    interval_pct: tuple[float, float]
    probability: float
    family: str = "support"
    equivalent: tuple[str, ...] = ()
    location: tuple[float, float, float] | None = None

    def to_dict(self) -> dict:
        out = {"name": self.name, "axis": self.axis, "change_pct": round(self.change_pct, 3),
               "interval_pct": [round(self.interval_pct[0], 3), round(self.interval_pct[1], 3)],
               "probability": round(self.probability, 4), "equivalent": list(self.equivalent)}
        if self.location is not None:
            out["location_m"] = [round(x, 3) for x in self.location]
        return out


@dataclass(frozen=True)
class SensorFault:
    """A sensor the data-quality facts accuse."""

    name: str
    reason: str
    excluded: bool

    def to_dict(self) -> dict:
        return {"name": self.name, "reason": self.reason, "excluded": self.excluded}


@dataclass(frozen=True)
class Diagnosis:
    """What changed, where, how sure; `to_dict()` is the `"diagnosis"` object of `analyze --json`."""

    kind: str  # "none" | "support" | "bridge" | "payload" | "sensor" | "model" (the model does not fit, model_fit.py)
    level: Level
    message: str
    time_s: float
    supports: tuple[SupportChange, ...] = ()
    residual: float = float("nan")  # χ²/dof of the best updated model
    null_residual: float = float("nan")  # χ²/dof of the unchanged model
    sensors: tuple[SensorFault, ...] = ()
    payload: SupportChange | None = None
    isolation_ok: bool = True
    frequency_limit_ok: bool = True
    max_frequency_hz: float = float("nan")
    reference: str = "model"
    n_windows: int = 0
    deviation_pct: tuple[float, ...] = ()  # per reference mode, this window against the reference (NaN unseen)
    z: tuple[float, ...] = ()
    alarm: tuple[bool, ...] = ()
    transmissibility_worst_db: float = float("nan")  # predicted worst force transmissibility of the updated model

    def to_dict(self) -> dict:
        def num(x: float) -> float | None:
            return round(float(x), 4) if np.isfinite(x) else None

        return {
            "kind": self.kind, "level": self.level.name, "message": self.message, "time_s": self.time_s,
            "supports": [s.to_dict() for s in self.supports],
            "residual": num(self.residual), "null_residual": num(self.null_residual),
            "sensors": [s.to_dict() for s in self.sensors],
            "payload": self.payload.to_dict() if self.payload else None,
            "isolation_ok": self.isolation_ok, "frequency_limit_ok": self.frequency_limit_ok,
            "max_frequency_hz": num(self.max_frequency_hz), "reference": self.reference, "windows": self.n_windows,
            "transmissibility_worst_db": num(self.transmissibility_worst_db),
            "modes": [{"index": i + 1, "deviation_pct": num(d), "z": num(z), "alarm": bool(a)}
                      for i, (d, z, a) in enumerate(zip(self.deviation_pct, self.z, self.alarm, strict=True))],
        }


def sensor_faults(quality: DataQuality, residual_limit: float) -> tuple[SensorFault, ...]:
    """Sensors that preprocessing excluded or warned about, or (when none was excluded) whose rigid-body residual
    ratio stands out: above `residual_limit` and above 3x the median of the others (a low excitation raises every
    sensor's ratio together; one bad sensor raises its own)."""
    out = []
    for ch in quality.channels:
        if not ch.used:
            out.append(SensorFault(ch.sensor, ch.reason or "excluded", True))
        elif ch.reason:
            out.append(SensorFault(ch.sensor, ch.reason, False))
    if out:
        return tuple(out)
    ratios = np.array([ch.residual_ratio for ch in quality.channels], float)
    for i, ch in enumerate(quality.channels):
        others = np.delete(ratios, i)
        others = others[np.isfinite(others)]
        r = ch.residual_ratio
        if np.isfinite(r) and r > residual_limit and (others.size == 0 or r > 3 * np.median(others)):
            out.append(SensorFault(ch.sensor, f"rigid-body residual {r:.2f}", False))
    return tuple(out)


class Diagnoser:
    """Feed it every window; it keeps the baseline and charts and says what changed.

    `update(window)` → `Diagnosis`; `observe(window)` does the same bookkeeping without localising (used to
    replay stored history after a restart).
    """

    def __init__(self, model: RigidBodyModel, config: DiagnosisConfig | None = None,
                 localiser: Localiser | None = None) -> None:
        self.model = model
        self.config = config or DiagnosisConfig()
        # The localiser depends only on the model: several diagnosers (or restarts) may share one.
        self.localiser = localiser or Localiser(model, families=self.config.families)
        fam = self.localiser.family
        self.n_modes = len(fam.f0)
        self.model_reference = Reference(fam.f0, fam.f0 * self.config.model_uncertainty_pct / 100.0, fam.s0,
                                         np.zeros(self.n_modes), "model")
        corr = self.config.trend.window_correlation
        self.baseline = Baseline(self.n_modes, self.config.baseline, corr, self.localiser.rank, self.localiser.basis)
        self.trend = TrendMonitor(self.n_modes, self.config.trend)
        # The likelihood-ratio detector (frequencies and shapes, every hypothesis, several spans) gets the same
        # false-alarm rate as the charts: Bonferroni over hypothesis groups and spans, χ²₁ tail; against a learnt
        # baseline times the inflation measured on healthy identified data (`glr_inflation`).
        tests = len(self.localiser.groups) * max(len(self.config.glr_spans), 1)
        p = self.config.trend.window_step_s / (self.config.trend.false_alarm_days * 86400.0) / tests
        self.glr_nominal = float(scipy.stats.chi2.isf(p, 1))
        self.glr_span = 0
        self.recent: deque[tuple[float, ModalObservation, np.ndarray]] = deque(maxlen=self.config.max_windows)
        self.status: TrendStatus | None = None
        self.glr = 0.0

    def rebaseline(self) -> None:
        """Accept the present state as the new normal (after a repair or an intended change): learn anew."""
        self.baseline.clear()
        self.trend.reset()
        self.recent.clear()
        self.status = None
        self.glr, self.glr_span = 0.0, 0

    @property
    def glr_limit(self) -> float:
        """The likelihood-ratio detector's limit: nominal against the model, inflated against a learnt baseline."""
        learnt = not self.config.use_model_reference and self.baseline.ready
        return self.glr_nominal * (self.config.glr_inflation if learnt else 1.0)

    # -----------------------------------------------------------------------------------------------------
    def reference(self) -> tuple[Reference, np.ndarray]:
        """The current reference and the per-mode calibration of reported σ (1 for the model)."""
        if self.config.use_model_reference or not self.baseline.ready:
            return self.model_reference, np.ones(self.n_modes)
        st = self.baseline.statistics()
        # A mode never seen in the baseline falls back to the model.
        m = self.model_reference
        ok = np.isfinite(st.frequency_hz)
        shape = np.where(ok[:, None], st.shape, m.shape)
        ref = Reference(np.where(ok, st.frequency_hz, m.frequency_hz), np.where(ok, st.frequency_std_hz,
                                                                                  m.frequency_std_hz),
                        shape, np.where(ok, st.shape_std, 0.0), "baseline", self._shape_metric(st, shape))
        return ref, st.calibration

    def _shape_metric(self, st: BaselineStatistics, shape: np.ndarray) -> np.ndarray:
        """The baseline's shape whitening per mode; isotropic in the shape's tangent space where it has none."""
        basis = self.localiser.basis
        out = []
        for i, metric in enumerate(st.shape_metric):
            if metric is None:
                metric = basis @ scipy.linalg.null_space((basis.T @ shape[i])[None, :])
            out.append(metric)
        return np.array(out)

    def shape_std(self, frequency_std_hz: np.ndarray) -> np.ndarray:
        """Per-mode σ of one window's unit shape: the baseline's observed scatter, scaled by how this window's
        reported frequency σ compares with the baseline's typical one (both follow the excitation); else the
        configured value."""
        if self.config.use_model_reference or not self.baseline.ready:
            return np.full(self.n_modes, self.config.shape_std)
        st = self.baseline.statistics()
        sd = st.window_shape_std * excitation_factor(frequency_std_hz, st.reported_std_hz)
        return np.where(np.isfinite(sd), np.maximum(sd, 0.1 * self.config.shape_std), self.config.shape_std)

    def pair(self, window: WindowResult, ref: Reference) -> ModalObservation:
        """Assign identified modes to reference modes (shape first, frequency second, one to one)."""
        n, c = self.n_modes, self.localiser.family.H.shape[0]
        f = np.full(n, np.nan)
        sd = np.full(n, np.nan)
        shapes = np.full((n, c), np.nan)
        modes = [m for m in window.modes if np.isfinite(m.frequency_hz) and m.frequency_hz > 0]
        if modes:
            s = unit_shapes(np.array([np.real(m.shape) for m in modes]).T, self.localiser.family.H)
            fid = np.array([m.frequency_hz for m in modes])
            mac = mac_matrix(ref.shape, s)
            shift = np.abs(np.log(fid[None, :] / ref.frequency_hz[:, None]))
            cost = (1.0 - mac) + shift
            cost = np.where((mac >= self.config.min_mac) & (shift <= self.config.max_shift), cost, 1e6)
            rows, cols = scipy.optimize.linear_sum_assignment(cost)
            for i, j in zip(rows, cols, strict=True):
                if cost[i, j] >= 1e6:
                    continue
                f[i] = fid[j]
                std = modes[j].frequency_std_hz
                sd[i] = std if np.isfinite(std) and std > 0 else fid[j] * self.config.default_frequency_std_pct / 100
                shapes[i] = s[j] * np.sign(s[j] @ ref.shape[i] or 1.0)
        if not self.config.use_model_reference and self.baseline.ready:
            # No window is trusted to be more than twice as precise as the baseline's typical one (the bound the
            # shape scatter uses too): one simulated healthy window reported surge's σ 4x below the median and
            # stood 6.5 σ off.
            least = 0.5 * self.baseline.statistics().reported_std_hz
            sd = np.where(np.isfinite(least), np.maximum(sd, least), sd)
        return ModalObservation(f, sd, shapes, self.shape_std(sd), 1)

    def combine(self, observations: Sequence[ModalObservation]) -> ModalObservation:
        """Average windows per mode (inverse-variance for frequencies), σ shrunk by the effective count."""
        f = np.array([o.frequency_hz for o in observations])
        sd = np.array([o.frequency_std_hz for o in observations])
        s = np.array([o.shape for o in observations])
        seen = np.isfinite(f)
        n = seen.sum(axis=0)
        infl = 1.0 + 2.0 * self.config.trend.window_correlation if len(observations) > 1 else 1.0
        w = np.where(seen, 1.0 / np.where(seen, sd, 1.0) ** 2, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            fm = np.sum(np.where(seen, f, 0.0) * w, axis=0) / w.sum(axis=0)
            fsd = np.sqrt(infl / w.sum(axis=0))
            sm = np.nansum(s, axis=0)
            sm /= np.linalg.norm(sm, axis=1, keepdims=True)
            ssd = np.sqrt(np.nanmean(np.array([o.shape_std for o in observations]) ** 2, axis=0) * infl
                          / np.maximum(n, 1))
        fm = np.where(n > 0, fm, np.nan)
        return ModalObservation(fm, np.where(n > 0, fsd, np.nan), np.where((n > 0)[:, None], sm, np.nan), ssd,
                                len(observations))

    # -----------------------------------------------------------------------------------------------------
    def observe(self, window: WindowResult) -> tuple[ModalObservation, TrendStatus | None, bool,
                                                     tuple[SensorFault, ...]]:
        """Bookkeeping for one window: pairing, sensor check, charts and baseline.

        Returns the paired observation, the charts (None before a baseline exists), whether the window alone is
        a gross change, and the accused sensors. A window with an accused sensor still in use is not charted.
        """
        faults = sensor_faults(window.quality, self.config.sensor_residual_limit)
        ref, calib = self.reference()
        obs = self.pair(window, ref)
        t = float(window.end_s)
        if any(not f.excluded for f in faults) or not window.quality.observable:
            return obs, self.status, False, faults
        rel = obs.frequency_hz / ref.frequency_hz - 1.0
        charted = ref.source == "baseline" or self.config.use_model_reference
        if charted:
            sd = calib * obs.frequency_std_hz
            z = (obs.frequency_hz - ref.frequency_hz) / sd
            self.status = self.trend.update(t, z, ref.frequency_std_hz / sd)
            z_all = (obs.frequency_hz - ref.frequency_hz) / np.hypot(sd, ref.frequency_std_hz)
            gross = bool(np.nanmax(np.abs(z_all), initial=0.0) > self.config.gross_z)
        else:
            gross = bool(np.nanmax(np.abs(rel), initial=0.0) * 100 > self.config.model_tolerance_pct)
        self.recent.append((t, obs, self.status.z if charted and self.status is not None else np.full(self.n_modes,
                                                                                                      np.nan)))
        glr = self._likelihood_ratio(ref) if charted else 0.0
        alarmed = gross or glr > self.glr_limit or (self.status is not None and self.status.any_alarm)
        if alarmed:
            self.baseline.discard_pending()
        elif not self.config.use_model_reference:
            was_ready = self.baseline.ready
            quiet = self.status is None or not charted or (self.status.quiet and glr < 0.5 * self.glr_limit)
            self.baseline.add(t, obs.frequency_hz, obs.frequency_std_hz, obs.shape, absorb=quiet)
            if self.baseline.ready and not was_ready:
                self.trend.reset()
        return obs, self.status if charted else None, gross, faults

    def _likelihood_ratio(self, ref: Reference) -> float:
        """Largest likelihood ratio of a change over the recent spans; remembers the span that gave it."""
        best, self.glr_span = 0.0, 0
        recent = [o for _, o, _ in self.recent]
        spans = [n for n in self.config.glr_spans if n <= len(recent)]
        ratios = self.localiser.likelihood_ratios([self.combine(recent[-n:]) for n in spans], ref)
        for n, lr in zip(spans, ratios, strict=True):
            if lr > best:
                best, self.glr_span = lr, n
        self.glr = best
        return best

    def update(self, window: WindowResult) -> Diagnosis:
        """Process one window and diagnose: none, a support, a bridge, a payload change, or a sensor fault."""
        obs, status, gross, faults = self.observe(window)
        ref, _ = self.reference()
        t = float(window.end_s)
        fmax = max((m.frequency_hz for m in window.modes if np.isfinite(m.frequency_hz)), default=float("nan"))
        limit = self.model.facility.requirements.max_frequency_hz
        limit_ok = not (np.isfinite(fmax) and fmax >= limit)
        common = {"time_s": t, "reference": ref.source, "max_frequency_hz": fmax, "frequency_limit_ok": limit_ok,
                  "deviation_pct": tuple(100 * (obs.frequency_hz / ref.frequency_hz - 1.0)),
                  "z": tuple(status.z) if status is not None else tuple(np.full(self.n_modes, np.nan)),
                  "alarm": tuple(bool(a) for a in status.alarm) if status is not None else (False,) * self.n_modes}
        if faults:
            names = ", ".join(f"{f.name} ({f.reason})" for f in faults)
            level = Level.WARN if window.quality.observable else Level.ERROR
            return Diagnosis("sensor", level, f"sensor fault, not a structural change: {names}", sensors=faults,
                             isolation_ok=limit_ok, n_windows=1, **common)
        charts = status is not None and status.any_alarm
        glr = self.glr_span > 0 and self.glr > self.glr_limit
        if not (gross or charts or glr or not limit_ok):
            return Diagnosis("none", Level.OK, "no change against the " + ref.source, n_windows=1, **common)
        if gross:
            observations = [obs]
        else:
            # The longer of the charts' change-point set and the likelihood ratio's best span.
            since = self._since_onset(status) if charts else []
            span = [o for _, o, _ in list(self.recent)[-self.glr_span:]] if glr else []
            observations = max(since, span, key=len) or [obs]
        return self._localise(self.combine(observations), ref, common, len(observations))

    def _since_onset(self, status: TrendStatus | None) -> list[ModalObservation]:
        """The windows since the change: the most likely change point (a shift in the mean of the normalised
        deviations, all modes together) among the windows since the earliest alarmed chart's last zero."""
        if status is None or not status.any_alarm:
            return [self.recent[-1][1]]
        onset = np.nanmin(np.where(status.alarm, status.onset_s, np.nan), initial=np.inf)
        times = np.array([t for t, _, _ in self.recent])
        start = int(np.searchsorted(times, onset))
        start = max(0, start - (len(times) - start) // 2)  # the CUSUM's last zero may be late or early
        z = np.nan_to_num(np.array([zz for _, _, zz in list(self.recent)[start:]]))
        if len(z) > 2:
            tail = np.cumsum(z[::-1], axis=0)[::-1]  # Σ_{t ≥ τ} z_t per mode
            n = np.arange(len(z), 0, -1)[:, None]
            tau = int(np.argmax(np.sum(tail**2 / n, axis=1)))
            start += tau
        picked = [o for _, o, _ in list(self.recent)[start:]]
        return picked or [self.recent[-1][1]]

    def _localise(self, obs: ModalObservation, ref: Reference, common: dict, n_windows: int) -> Diagnosis:
        cfg = self.config
        fits = self.localiser.fit_all(obs, ref)
        dof = max(self.localiser.dof(obs), 1)
        null = self.localiser.null_chi2(obs, ref)
        if not fits:
            return Diagnosis("none", Level.WARN, "change suspected but no mode could be paired", n_windows=n_windows,
                             **common)
        best = fits[0]
        kind = best.family
        same = [f for f in fits if f.family == kind]
        changes = [self._change(f) for f in same[:5] if f.probability >= 0.01 or f is best]
        residual = best.chi2 / dof
        if kind == "support" and best.chi2 > dof + 4 * np.sqrt(2 * dof):
            pair = self.localiser.fit_pair(obs, ref, same)
            if pair is not None and best.chi2 - pair.chi2 > cfg.min_delta_chi2:
                p = float(1.0 / (1.0 + np.exp(-(best.chi2 - pair.chi2 - cfg.min_delta_chi2) / 2)))
                changes = [SupportChange(n, a, 100 * th, (100 * iv[0], 100 * iv[1]), p, "support")
                           for n, a, th, iv in zip(pair.names, pair.axis.split(","), pair.theta, pair.interval,
                                                   strict=True)]
                residual = pair.chi2 / dof
        top = changes[0]
        conclusive = null - best.chi2 >= cfg.min_delta_chi2
        where = f"{top.name} {top.axis}" + (f" (or {', '.join(top.equivalent)})" if top.equivalent else "")
        text = f"{top.change_pct:+.1f} % (95 %: {top.interval_pct[0]:+.1f} … {top.interval_pct[1]:+.1f} %)"
        payload = None
        if kind == "bridge":
            level = Level.ERROR
            message = f"bridge {where}: adds {text} of the total {top.axis} stiffness; isolation short-circuited"
        elif kind == "payload":
            level = Level.WARN
            payload, changes = top, []
            message = f"payload change ({top.name}): mass {text}; update the model's payload"
        else:
            big = abs(top.change_pct) >= cfg.error_change_pct and top.probability >= 0.5
            level = Level.ERROR if big else Level.WARN
            others = "" if len(changes) < 2 or changes[1].probability < 0.05 else f"; next {changes[1].name}"
            message = f"support {where} stiffness {text}, p={top.probability:.2f}{others}"
        if not conclusive:
            message = "change detected, location uncertain; best guess: " + message
        if not common["frequency_limit_ok"]:
            level = Level.ERROR
            message += f"; a mode at {common['max_frequency_hz']:.2f} Hz is above the limit"
        isolation_ok = kind != "bridge" and common["frequency_limit_ok"] and level != Level.ERROR
        updated = self._updated_model(best)
        worst = predicted_isolation(updated).worst_db if updated is not None else float("nan")
        return Diagnosis(kind, level, message, supports=tuple(changes), residual=residual, null_residual=null / dof,
                         payload=payload, isolation_ok=isolation_ok, n_windows=n_windows,
                         transmissibility_worst_db=worst, **common)

    def _updated_model(self, fit: Fit) -> RigidBodyModel | None:
        """The model with the best single change applied (for its predicted isolation)."""
        for g in self.localiser.groups:
            h = g[0]
            if h.family == fit.family and h.name == fit.names[0] and h.axis == fit.axis:
                theta = float(fit.theta[0])
                return replace(self.model, K=self.model.K + theta * h.d_k, M=self.model.M + theta * h.d_m)
        return None

    @staticmethod
    def _change(f: Fit) -> SupportChange:
        loc = None if f.location is None else tuple(float(x) for x in f.location)
        return SupportChange(f.names[0], f.axis, 100 * float(f.theta[0]),
                             (100 * float(f.interval[0, 0]), 100 * float(f.interval[0, 1])), f.probability, f.family,
                             f.names[1:], loc)


# ---------------------------------------------------------------------------------------------------------
# Synthetic identified modes (for tests and benchmarks that need known truth without running identification)


def scaled_support(model: RigidBodyModel, name: str, axis: str, factor: float) -> RigidBodyModel:
    """The model with one support's stiffness on one axis multiplied by `factor`."""
    fac = model.facility
    fac.support(name)
    a = AXES.index(axis)
    supports = []
    for s in fac.supports:
        if s.name == name:
            k = s.stiffness.copy()
            k[a] *= factor
            s = replace(s, stiffness=k)
        supports.append(s)
    return RigidBodyModel.from_facility(fac.with_supports(supports))


def synthetic_windows(model: RigidBodyModel, times_s: np.ndarray, rng: np.random.Generator, *,
                      frequency_std_pct: float | np.ndarray = 0.3, shape_std: float = 0.05, correlation: float = 0.5,
                      p_missing: float = 0.03, level: np.ndarray | None = None, window_s: float = 600.0,
                      quality: DataQuality | None = None, mixing_std: float = 0.0,
                      close_pct: float = 3.0) -> list[WindowResult]:
    """Windows of identified modes of `model` (its damped modes) as identification would report them.

    Frequencies scatter with 1-σ `frequency_std_pct` (a scalar or one per mode, scaled per window by `level`,
    e.g. a varying excitation), unit sensor-point shapes with `shape_std` per direction in the range of the sensor
    map, both with lag-1 correlation `correlation` (≤ 0.5) between successive windows (overlap); a mode is missing
    with probability `p_missing`; the reported σ is the true one. `mixing_std` (rad, scaled by `level`) rotates
    the shapes of modes closer than `close_pct` within their shared plane by a random angle per window, as SSI
    mixes close modes: shape errors then lie mostly along the partner's shape, not evenly in every direction.
    """
    modes = model.damped_modes()
    h = model.sensor_map()
    hp = np.linalg.pinv(h)
    # Shape noise lives where a rigid-body projection puts it: in the range of H, `shape_std` per direction.
    proj = h @ hp
    n, c = len(modes), h.shape[0]
    f0 = np.array([m.frequency_hz for m in modes])
    s0 = unit_shapes(np.array([m.shape for m in modes]).T, h)
    scale = np.ones(len(times_s)) if level is None else np.asarray(level, float)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if abs(f0[j] / f0[i] - 1) * 100 < close_pct]
    # MA(1) noise: successive windows share data (lag-1 correlation), windows two steps apart do not.
    b = 1.0 if correlation >= 0.5 else (1 - np.sqrt(max(1 - 4 * correlation**2, 0.0))) / (2 * correlation or 1.0)
    norm = np.sqrt(1 + b * b)
    uf, us = rng.standard_normal(n), rng.standard_normal((n, c))
    out = []
    for k, t in enumerate(times_s):
        vf, vs = rng.standard_normal(n), rng.standard_normal((n, c))
        ef, es = (vf + b * uf) / norm, (vs + b * us) / norm
        uf, us = vf, vs
        sig = np.broadcast_to(np.asarray(frequency_std_pct, float), (n,)) / 100 * scale[k]
        mixed = s0.copy()
        for i, j in pairs:
            a = mixing_std * scale[k] * rng.standard_normal() if mixing_std > 0 else 0.0
            mixed[i], mixed[j] = np.cos(a) * s0[i] + np.sin(a) * s0[j], np.cos(a) * s0[j] - np.sin(a) * s0[i]
        ids = []
        for i in range(n):
            if rng.random() < p_missing:
                continue
            s = mixed[i] + shape_std * scale[k] * (proj @ es[i])
            f = f0[i] * (1 + sig[i] * ef[i])
            ids.append(IdentifiedMode(frequency_hz=float(f), damping_ratio=modes[i].damping_ratio, shape=hp @ s,
                                      frequency_std_hz=float(f * sig[i])))
        out.append(WindowResult(float(t) - window_s, float(t), tuple(ids), quality or DataQuality()))
    return out
