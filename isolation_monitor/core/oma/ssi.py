"""Covariance-driven stochastic subspace identification (SSI-cov) with automatic pole selection.

Output covariances are summed per time block, so the same sums give the window's Hankel matrix and its
leave-one-block-out (jackknife) replicates, from which the 1-σ frequency and damping uncertainties follow.
Poles over a range of model orders are checked for stability (frequency, damping, MAC) and grouped by
hierarchical clustering on frequency distance + (1 − MAC); clusters present at enough orders are modes, and
stable clusters with near-zero damping are harmonics (e.g. a shaker sine dwell), reported apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.stats
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from ..errors import ConfigError, DataError
from ..modal import mac_matrix
from ..results import Stabilisation


@dataclass(frozen=True)
class SsiConfig:
    """Model orders, stability tolerances and clustering thresholds; the defaults need no per-window tuning."""

    block_rows: int = 0  # 0: chosen from the lowest expected mode (`periods` of it)
    periods: float = 1.0
    column_factor: float = 1.5  # block columns per block row of the Hankel matrix
    max_order: int = 30
    order_step: int = 2
    n_blocks: int = 12  # time blocks for the jackknife uncertainty
    freq_tol: float = 0.01  # relative frequency change allowed between consecutive orders
    damping_tol: float = 0.25  # relative damping change allowed between consecutive orders ...
    damping_tol_abs: float = 0.002  # ... plus this absolute change (near-zero damping scatters relatively most)
    mac_tol: float = 0.95
    min_mpc: float = 0.0  # close modes get complex estimated shapes, so MPC rejects nothing by default
    max_damping: float = 0.2
    min_damping: float = -0.01  # poles below this damping (growing: unphysical) are never modes
    cluster_distance: float = 0.03  # |Δf|/f + (1 − MAC) below which poles belong together
    min_cluster_fraction: float = 0.4  # share of the orders at which a cluster must appear
    harmonic_damping: float = 0.002  # stable poles less damped than this are harmonics, not modes
    duplicate_mac: float = 0.9  # a cluster repeats a bigger one when their MAC exceeds this and they lie ...
    duplicate_frequency: float = 0.02  # ... closer than this relative distance or than the half-power bandwidth
    replicate_distance: float = 0.1  # a jackknife replicate's pole within |Δf|/f + (1 − MAC) of this is the mode's

    def validate(self) -> None:
        """Raise ConfigError naming the first value that cannot work."""
        if self.block_rows < 0 or self.order_step < 1 or self.max_order < 2:
            raise ConfigError("ssi: block_rows must be >= 0, order_step >= 1 and max_order >= 2")
        if self.n_blocks < 3:
            raise ConfigError(f"ssi.n_blocks must be >= 3 for the jackknife, got {self.n_blocks}")
        for name in ("periods", "freq_tol", "damping_tol", "max_damping", "cluster_distance", "harmonic_damping",
                     "duplicate_frequency", "replicate_distance"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ssi.{name} must be > 0, got {getattr(self, name)}")
        if not self.damping_tol_abs >= 0 or not self.min_damping < self.max_damping:
            raise ConfigError("ssi.damping_tol_abs must be >= 0 and ssi.min_damping below ssi.max_damping")
        for name in ("mac_tol", "min_mpc", "min_cluster_fraction", "duplicate_mac"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"ssi.{name} must be in [0, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class SsiMode:
    """One selected mode: complex shape in the analysed channels, 1-σ jackknife uncertainties."""

    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray
    mpc: float
    frequency_std_hz: float
    damping_std: float
    order: int
    n_orders: int  # at how many model orders the cluster appeared


@dataclass(frozen=True)
class SsiResult:
    modes: tuple[SsiMode, ...]
    harmonics_hz: tuple[float, ...]
    stabilisation: Stabilisation


@dataclass(frozen=True)
class _Poles:
    order: int
    frequency: np.ndarray
    damping: np.ndarray
    shapes: np.ndarray  # (n_poles, channels) complex


def mpc(shapes: np.ndarray) -> np.ndarray:
    """Modal phase collinearity of each row of a complex (m, nch) array: 1 for a real (mono-phase) shape."""
    re, im = shapes.real, shapes.imag
    sxx = np.sum(re * re, axis=1)
    syy = np.sum(im * im, axis=1)
    sxy = np.sum(re * im, axis=1)
    root = np.sqrt((sxx - syy) ** 2 + 4 * sxy * sxy)
    return np.asarray((root / np.maximum(sxx + syy, 1e-300)) ** 2)


def block_sums(segments: tuple[np.ndarray, ...], max_lag: int, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """Lag-product sums Σ y[t+k] y[t]ᵀ per time block of the start index t, k = 0..max_lag.

    Returns sums (n_blocks, max_lag + 1, nch, nch) and pair counts (n_blocks, max_lag + 1); products never span
    two segments (gaps), so each replicate and the whole are unbiased covariance estimates.
    """
    nch = segments[0].shape[1]
    total = sum(s.shape[0] for s in segments)
    edges = np.linspace(0, total, n_blocks + 1).round().astype(int)
    sums = np.zeros((n_blocks, max_lag + 1, nch, nch))
    counts = np.zeros((n_blocks, max_lag + 1))
    offset = 0
    for y in segments:
        n = y.shape[0]
        for b in range(n_blocks):
            a0, b0 = max(edges[b] - offset, 0), min(edges[b + 1] - offset, n)
            if b0 <= a0:
                continue
            if b0 + max_lag <= n:  # all lags inside the segment: one batched product over a strided view
                lagged = np.lib.stride_tricks.sliding_window_view(y[a0:b0 + max_lag], b0 - a0, axis=0)
                sums[b] += lagged @ y[a0:b0]
                counts[b] += b0 - a0
                continue
            for k in range(max_lag + 1):
                stop = min(b0, n - k)
                if stop > a0:
                    sums[b, k] += y[a0 + k:stop + k].T @ y[a0:stop]
                    counts[b, k] += stop - a0
        offset += n
    return sums, counts


def hankel(cov: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Block Hankel matrix [R_{i+j+1}] (`rows` x `cols` blocks) from covariances (lags, nch, nch)."""
    nch = cov.shape[1]
    idx = np.add.outer(np.arange(rows), np.arange(cols)) + 1
    return np.asarray(cov[idx].transpose(0, 2, 1, 3).reshape(rows * nch, cols * nch))


def left_svd(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left singular vectors and singular values of a wide matrix, from the eigen-decomposition of H Hᵀ."""
    w, u = np.linalg.eigh(h @ h.T)
    order = np.argsort(w)[::-1]
    return u[:, order], np.sqrt(np.clip(w[order], 0, None))


@dataclass(frozen=True)
class _Realisation:
    """Projections of the Hankel left singular vectors that give A at every order by a small solve."""

    gram: np.ndarray  # U_upᵀ U_up, (m, m)
    shift: np.ndarray  # U_upᵀ U_down, (m, m)
    out: np.ndarray  # first block row of U, (nch, m)


def realisation(u: np.ndarray, max_order: int, nch: int) -> _Realisation:
    """Precompute what `poles_at_order` needs from the left singular vectors u for orders up to max_order."""
    um = u[:, :max_order]
    up, down = um[:-nch], um[nch:]
    return _Realisation(gram=up.T @ up, shift=up.T @ down, out=um[:nch])


def poles_at_order(r: _Realisation, order: int, fs: float) -> _Poles:
    """Continuous-time poles and shapes of the order-n realisation.

    In the basis of the first n singular vectors, A = (U_upᵀ U_up)⁻¹ U_upᵀ U_down (the least-squares shift
    solution) and the shapes are U_1 ψ; scaling by the singular values changes neither.
    """
    a = np.linalg.solve(r.gram[:order, :order], r.shift[:order, :order])
    mu, psi = np.linalg.eig(a)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.log(mu.astype(complex)) * fs
    keep = np.isfinite(lam) & (lam.imag > 0)
    lam = lam[keep]
    w = np.abs(lam)
    shapes = (r.out[:, :order] @ psi[:, keep]).T
    return _Poles(order=order, frequency=w / (2 * np.pi), damping=-lam.real / w, shapes=shapes)


def _stable(cur: _Poles, prev: _Poles | None, cfg: SsiConfig) -> np.ndarray:
    """Which poles of `cur` have a partner at the previous order within the frequency/damping/MAC tolerances."""
    if prev is None or prev.frequency.size == 0 or cur.frequency.size == 0:
        return np.zeros(cur.frequency.size, bool)
    df = np.abs(cur.frequency[:, None] - prev.frequency[None, :]) / cur.frequency[:, None]
    dz = np.abs(cur.damping[:, None] - prev.damping[None, :])
    ok = (df <= cfg.freq_tol) & (dz <= cfg.damping_tol * np.abs(cur.damping[:, None]) + cfg.damping_tol_abs)
    ok &= mac_matrix(cur.shapes, prev.shapes) >= cfg.mac_tol
    return np.asarray(ok.any(axis=1))


def _match(ref_f: np.ndarray, ref_shapes: np.ndarray, poles: _Poles, cfg: SsiConfig) -> np.ndarray:
    """Per reference mode, the index of the closest pole (frequency distance + 1 − MAC), or -1 if none is within
    `cfg.replicate_distance`."""
    if poles.frequency.size == 0:
        return np.full(ref_f.size, -1)
    d = np.abs(poles.frequency[None, :] - ref_f[:, None]) / ref_f[:, None] + 1 - mac_matrix(ref_shapes, poles.shapes)
    best = np.argmin(d, axis=1)
    return np.where(d[np.arange(ref_f.size), best] < cfg.replicate_distance, best, -1)


def ssi_cov(segments: tuple[np.ndarray, ...], fs: float, band_hz: tuple[float, float], lowest_hz: float,
            cfg: SsiConfig = SsiConfig()) -> SsiResult:
    """Identify the modes in `band_hz` from gap-free segments (each (n_k, nch)) sampled at `fs`.

    `lowest_hz` (the lowest mode expected) sets the time span of the block rows when `cfg.block_rows` is 0.
    """
    if not segments:
        raise DataError("no data segments to identify from")
    nch = segments[0].shape[1]
    rows = cfg.block_rows or max(int(np.ceil(cfg.periods * fs / lowest_hz)), int(np.ceil(cfg.max_order / nch)) + 1)
    total = sum(s.shape[0] for s in segments)
    if total < 10 * rows * cfg.n_blocks // 2 or min(s.shape[0] for s in segments) <= 2 * rows:
        raise DataError(f"window too short for SSI: {total} samples at {fs:.3g} Hz with {rows} block rows")
    max_order = min(cfg.max_order, (rows - 1) * nch)
    orders = list(range(cfg.order_step, max_order + 1, cfg.order_step))
    cols = max(rows, int(np.ceil(cfg.column_factor * rows)))
    sums, counts = block_sums(segments, rows + cols, cfg.n_blocks)
    tot_s, tot_c = sums.sum(axis=0), counts.sum(axis=0)
    h_full = hankel(tot_s / tot_c[:, None, None], rows, cols)
    u, s = left_svd(h_full)
    real = realisation(u, max_order, nch)
    all_poles: list[_Poles] = []
    stable_flags = []
    prev = None
    for n in orders:
        p = poles_at_order(real, n, fs)
        stable_flags.append(_stable(p, prev, cfg))
        all_poles.append(p)
        prev = p
    order_arr = np.concatenate([np.full(p.frequency.size, p.order) for p in all_poles])
    freq = np.concatenate([p.frequency for p in all_poles])
    damp = np.concatenate([p.damping for p in all_poles])
    shapes = np.concatenate([p.shapes for p in all_poles])
    stable = np.concatenate(stable_flags)
    stab = Stabilisation(orders=order_arr, frequency_hz=freq, damping_ratio=damp, stable=stable, singular_values=s)
    cand = np.nonzero(stable & (freq >= band_hz[0]) & (freq <= band_hz[1]) & (damp > cfg.min_damping)
                      & (damp < cfg.max_damping) & (mpc(shapes) >= cfg.min_mpc))[0]
    clusters = _clusters(cand, freq, shapes, cfg)
    accepted = []
    harmonics = []
    for members in clusters:
        members = _one_per_order(members, order_arr, freq)
        if len(members) < cfg.min_cluster_fraction * len(orders):
            continue
        if np.median(damp[members]) < cfg.harmonic_damping:
            harmonics.append(float(np.median(freq[members])))
            continue
        accepted.append(members)
    modes_raw = _merge_duplicates(_representatives(accepted, order_arr), freq, damp, shapes, cfg)
    cluster_of = {int(i): c for c in accepted for i in c}
    right = h_full.T @ (u[:, :max_order] / np.maximum(s[:max_order], 1e-300))  # V_n of the full Hankel
    std = _jackknife(modes_raw, sums, counts, (rows, cols), right, nch, fs, order_arr, freq, shapes, cfg)
    modes = []
    for (rep, n_members), (sf, sz) in zip(modes_raw, std, strict=True):
        members = cluster_of[rep]
        # Frequency and damping: the cluster's median over the model orders; shape and σ: the common order.
        modes.append(SsiMode(frequency_hz=float(np.median(freq[members])),
                             damping_ratio=float(np.median(damp[members])), shape=shapes[rep],
                             mpc=float(mpc(shapes[rep][None, :])[0]), frequency_std_hz=sf, damping_std=sz,
                             order=int(order_arr[rep]), n_orders=n_members))
    modes.sort(key=lambda m: m.frequency_hz)
    return SsiResult(modes=tuple(modes), harmonics_hz=tuple(sorted(harmonics)), stabilisation=stab)


def _clusters(cand: np.ndarray, freq: np.ndarray, shapes: np.ndarray, cfg: SsiConfig) -> list[np.ndarray]:
    """Average-linkage clusters of the candidate poles on |Δf|/f + (1 − MAC)."""
    if cand.size == 0:
        return []
    if cand.size == 1:
        return [cand]
    f = freq[cand]
    d = (np.abs(f[:, None] - f[None, :]) / np.maximum(f[:, None], f[None, :])
         + 1 - mac_matrix(shapes[cand], shapes[cand]))
    d = np.clip(0.5 * (d + d.T), 0, None)
    np.fill_diagonal(d, 0.0)
    labels = fcluster(linkage(squareform(d, checks=False), method="average"), cfg.cluster_distance,
                      criterion="distance")
    return [cand[labels == k] for k in np.unique(labels)]


def _representatives(clusters: list[np.ndarray], orders: np.ndarray) -> list[tuple[int, int]]:
    """(pole, cluster size) per cluster, all at one common model order where the cluster has a pole
    there (the order shared by most clusters, nearest the median), else at the cluster's own median order.
    One common order keeps the jackknife to one realisation per replicate."""
    if not clusters:
        return []
    all_orders = np.concatenate([orders[c] for c in clusters])
    candidates = np.unique(all_orders)
    shared = np.array([sum(o in orders[c] for c in clusters) for o in candidates])
    best = candidates[shared == shared.max()]
    common = int(best[np.argmin(np.abs(best - np.median(all_orders)))])
    out = []
    for c in clusters:
        at = c[orders[c] == common]
        rep = int(at[0]) if at.size else int(c[np.argsort(orders[c], kind="stable")[len(c) // 2]])
        out.append((rep, len(c)))
    return out


def _one_per_order(members: np.ndarray, orders: np.ndarray, freq: np.ndarray) -> np.ndarray:
    """Keep one pole per model order in a cluster: the one closest to the cluster's median frequency."""
    med = np.median(freq[members])
    best: dict[int, int] = {}
    for i in members:
        o = int(orders[i])
        if o not in best or abs(freq[i] - med) < abs(freq[best[o]] - med):
            best[o] = int(i)
    return np.array(sorted(best.values()))


def _merge_duplicates(modes: list[tuple[int, int]], freq: np.ndarray, damp: np.ndarray, shapes: np.ndarray,
                      cfg: SsiConfig) -> list[tuple[int, int]]:
    """Drop a cluster that repeats a bigger one (a noisy mode split over two poles at high orders): MAC above
    `cfg.duplicate_mac` and closer in frequency than `cfg.duplicate_frequency` or than the half-power bandwidth."""
    keep: list[tuple[int, int]] = []
    for mode in sorted(modes, key=lambda m: -m[1]):
        rep = mode[0]
        dup = any(abs(freq[rep] - freq[r]) < max(cfg.duplicate_frequency, 2 * damp[r]) * freq[r]
                  and mac_matrix(shapes[rep], shapes[r])[0, 0] > cfg.duplicate_mac for r, _ in keep)
        if not dup:
            keep.append(mode)
    return keep


def _jackknife(modes: list[tuple[int, int]], sums: np.ndarray, counts: np.ndarray, size: tuple[int, int],
               right: np.ndarray, nch: int, fs: float, orders: np.ndarray, freq: np.ndarray,
               shapes: np.ndarray, cfg: SsiConfig) -> list[tuple[float, float]]:
    """1-σ jackknife (leave one time block out) of each mode's frequency and damping at its own model order.

    A replicate's observability matrix is its Hankel matrix projected on the full estimate's right singular
    vectors (O_b = H_b V_n): the replicate's own column space without a decomposition per replicate."""
    if not modes:
        return []
    nb = sums.shape[0]
    tot_s, tot_c = sums.sum(axis=0), counts.sum(axis=0)
    needed = sorted({int(orders[rep]) for rep, _ in modes})
    f_rep = np.full((len(modes), nb), np.nan)
    z_rep = np.full((len(modes), nb), np.nan)
    for b in range(nb):
        cov = (tot_s - sums[b]) / (tot_c - counts[b])[:, None, None]
        real = realisation(hankel(cov, *size) @ right[:, : needed[-1]], needed[-1], nch)
        for n in needed:
            p = poles_at_order(real, n, fs)
            js = [j for j, (rep, _) in enumerate(modes) if int(orders[rep]) == n]
            reps = [modes[j][0] for j in js]
            for j, i in zip(js, _match(freq[reps], shapes[reps], p, cfg), strict=True):
                if i >= 0:
                    f_rep[j, b], z_rep[j, b] = p.frequency[i], p.damping[i]
    widen: dict[int, float] = {}
    return [(_jk_std(f_rep[j], widen), _jk_std(z_rep[j], widen)) for j in range(len(modes))]


def _jk_std(values: np.ndarray, widen: dict[int, float]) -> float:
    """Jackknife standard deviation sqrt((n−1)/n Σ (θ_i − θ̄)²) over the replicates that matched, times
    t(0.975, n−1)/1.96: the estimate has only n−1 degrees of freedom, and users form 95 % intervals as ±1.96σ.
    `widen` memoises that factor per n for one call of `_jackknife`."""
    v = values[np.isfinite(values)]
    if v.size < 3:
        return float("nan")
    if v.size not in widen:
        widen[v.size] = float(scipy.stats.t.ppf(0.975, v.size - 1)) / 1.959964
    return widen[v.size] * float(np.sqrt((v.size - 1) / v.size * np.sum((v - v.mean()) ** 2)))
