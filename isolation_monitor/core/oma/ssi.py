"""Covariance-driven stochastic subspace identification (SSI-cov) with automatic pole selection that holds for
close and heavily damped modes.

Output covariances are summed per time block, so the same sums give the window's Hankel matrix and its
leave-one-block-out (jackknife) replicates, from which the 1-σ frequency and damping uncertainties follow.
The Hankel matrix is weighted by the inverse square roots of the past and future output covariances (canonical
variate analysis, CVA): every mode then weighs by how coherently it is seen rather than by its power, which keeps
heavily damped, weakly excited modes out of the noise subspace. Poles over a range of model orders are stable
when the previous order has poles within frequency and damping tolerances scaled by the mode's bandwidth whose
shapes span this pole's shape (the subspace of a close group, so shapes rotating within a pair from order to
order stay stable). Stable poles within their bandwidths of each other form a group; the number of poles the
group shows at most model orders is its number of modes, and its poles are split into that many modes by
frequency at each order. Stable groups with near-zero damping are harmonics (e.g. a shaker sine dwell).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.stats
from scipy.optimize import linear_sum_assignment

from ..errors import ConfigError, DataError
from ..modal import mac_matrix, mpc, subspace_share
from ..results import Stabilisation

WEIGHTINGS = ("cva", "none")
MIN_ORDERS = 5  # a group seen at fewer model orders than this (whatever their share) is chance, not a mode
MIN_BLOCKS = 6  # fewest jackknife blocks (a window holding fewer is too short)
PRIOR_ORDERS = 3  # fewest orders at which a group must show k poles to be k modes the model predicts there
PRIOR_MARGIN = 0.03  # a predicted mode lies in a group within this share of its span (model and block differ
# by a few per cent; a wider margin, e.g. the group's damping, let heavily damped noise groups borrow the prior)


@dataclass(frozen=True)
class SsiConfig:
    """Hankel size, model orders, stability tolerances and grouping; the defaults need no per-window tuning."""

    block_rows: int = 0  # 0: chosen from the lowest expected mode (`periods` of it)
    periods: float = 1.0
    # ... times heavy_damping / the median predicted damping in the band where that exceeds heavy_damping, at least
    # min_periods: heavily damped correlations have died out within a period and longer lags add only noise
    # (benchmarks/bench_efficiency.py). 0 (default): off. At 0.1, generated heavy classes gain 9-17 % in f RMS but
    # show more heavily damped noise groups (docs/identification.md, issue 22): not on until those are vetted
    heavy_damping: float = 0.0
    min_periods: float = 0.5
    column_factor: float = 1.0  # block columns per block row of the Hankel matrix
    max_order: int = 40
    order_step: int = 2
    n_blocks: int = 12  # time blocks for the jackknife uncertainty
    weighting: str = "cva"  # 'cva' (canonical variate analysis) or 'none' (plain SSI-cov)
    regularisation: float = 1e-3  # added to the covariance Toeplitz matrices' diagonal, share of their mean
    freq_tol: float = 0.01  # relative frequency change allowed between consecutive orders ...
    freq_tol_damping: float = 0.2  # ... or this share of the damping ratio, whichever is larger
    damping_tol: float = 0.25  # relative damping change allowed (plus damping_tol_abs)
    damping_tol_abs: float = 0.005
    subspace_tol: float = 0.9  # share of a pole's shape that the previous order's neighbours must span
    group_distance: float = 1.0  # poles closer than this many max(1 %, ζ/2) (relative frequency) group together
    min_fraction: float = 0.3  # share of the orders at which a group must appear
    split_fraction: float = 0.3  # share of the orders at which a group must show k poles to be k modes
    # ... or this share (and at least PRIOR_ORDERS orders) when the model predicts at least k modes in the group:
    # heavily damped, overlapping modes show all their poles at fewer orders than well-separated ones
    prior_fraction: float = 0.15
    # lowest model order (0: order_step); -1: 2 x the predicted modes in the band (fewer states cannot hold them
    # all). Not the default: fewer orders lower the count a group needs, which let heavily damped noise groups in
    min_order: int = 0
    duplicate_mac: float = 0.9  # two modes of one group with shapes this alike are one mode split in two
    min_mpc: float = 0.0  # close modes get complex estimated shapes, so MPC rejects nothing by default
    max_damping: float = 0.3
    harmonic_damping: float = 0.002  # stable poles less damped than this are harmonics, not modes

    def validate(self) -> None:
        """Raise ConfigError naming the first value that cannot work."""
        if self.block_rows < 0 or self.order_step < 1 or self.max_order < 2:
            raise ConfigError("ssi: block_rows must be >= 0, order_step >= 1 and max_order >= 2")
        if self.n_blocks < MIN_BLOCKS:
            raise ConfigError(f"ssi.n_blocks must be >= {MIN_BLOCKS} for the jackknife, got {self.n_blocks}")
        if self.weighting not in WEIGHTINGS:
            raise ConfigError(f"ssi.weighting must be one of {', '.join(WEIGHTINGS)}, got {self.weighting!r}")
        for name in ("periods", "min_periods", "column_factor", "freq_tol", "damping_tol", "max_damping",
                     "group_distance", "harmonic_damping", "regularisation"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ssi.{name} must be > 0, got {getattr(self, name)}")
        for name in ("freq_tol_damping", "damping_tol_abs", "heavy_damping"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"ssi.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("subspace_tol", "min_mpc", "min_fraction", "split_fraction", "duplicate_mac", "prior_fraction"):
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
    n_orders: int  # at how many model orders the mode appeared
    group: int = 0  # index into SsiResult.groups: modes of one group were separated from each other


@dataclass(frozen=True)
class PoleGroup:
    """Stable poles within their bandwidths of each other: the modes split from it, or none if it was too rare.

    `support` is the share of the model orders at which the group showed `n_modes` poles (or, for one mode, any)."""

    frequency_hz: tuple[float, float]
    damping_ratio: float  # median over the group's poles
    n_modes: int
    support: float


@dataclass(frozen=True)
class SsiResult:
    modes: tuple[SsiMode, ...]
    harmonics_hz: tuple[float, ...]
    stabilisation: Stabilisation
    groups: tuple[PoleGroup, ...] = ()
    poles: tuple[Poles, ...] = ()  # per model order, every pole (what the stabilisation diagram shows, with shapes)


@dataclass(frozen=True)
class Poles:
    """Every pole of one model order's realisation: frequencies (Hz), damping ratios, complex shapes (rows, in
    the analysed channels)."""

    order: int
    frequency: np.ndarray
    damping: np.ndarray
    shapes: np.ndarray  # (n_poles, channels) complex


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
    """Block Hankel matrix [R_{i+j+1}] (`rows` x `cols` blocks) from covariances (..., lags, nch, nch), one per
    leading index (jackknife replicates)."""
    nch = cov.shape[-1]
    idx = np.add.outer(np.arange(rows), np.arange(cols)) + 1
    blocks = np.swapaxes(cov[..., idx, :, :], -3, -2)
    return np.asarray(blocks.reshape(*cov.shape[:-3], rows * nch, cols * nch))


def toeplitz(cov: np.ndarray, blocks: int, past: bool = False) -> np.ndarray:
    """Block Toeplitz covariance of `blocks` consecutive outputs: [R_{i−j}] (future), or [R_{j−i}] (`past`)."""
    nch = cov.shape[1]
    lag = np.subtract.outer(np.arange(blocks), np.arange(blocks))
    if past:
        lag = -lag
    full = np.where((lag >= 0)[:, :, None, None], cov[np.abs(lag)], np.swapaxes(cov[np.abs(lag)], 2, 3))
    return np.asarray(full.transpose(0, 2, 1, 3).reshape(blocks * nch, blocks * nch))


def left_svd(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left singular vectors and singular values of a wide matrix, from the eigen-decomposition of H Hᵀ."""
    w, u = np.linalg.eigh(h @ h.T)
    order = np.argsort(w)[::-1]
    return u[:, order], np.sqrt(np.clip(w[order], 0, None))


def observability(cov: np.ndarray, rows: int, cols: int, max_order: int,
                  cfg: SsiConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(observability matrix O (rows·nch, max_order), right map R with O = H R, singular values).

    CVA: H_w = L₊⁻¹ H L₋⁻ᵀ with T₊ = L₊L₊ᵀ, T₋ = L₋L₋ᵀ the future and past output covariances (regularised: the
    anti-alias filter leaves the top of the analysis band empty); H_w = U S Vᵀ, O = L₊ U = H L₋⁻ᵀ V S⁻¹. A
    jackknife replicate's O is its own Hankel matrix times the same R (no decomposition per replicate).
    """
    h = hankel(cov, rows, cols)
    if cfg.weighting == "none":
        u, s = left_svd(h)
        right = h.T @ (u[:, :max_order] / np.maximum(s[:max_order], 1e-300))
        return u[:, :max_order], right, s
    lp, lm = (_root(t, cfg.regularisation) for t in (toeplitz(cov, rows), toeplitz(cov, cols, past=True)))
    hw = scipy.linalg.solve_triangular(lm, scipy.linalg.solve_triangular(lp, h, lower=True).T, lower=True).T
    u, s, vt = np.linalg.svd(hw, full_matrices=False)
    right = scipy.linalg.solve_triangular(lm, vt[:max_order].T, lower=True, trans="T") / np.maximum(
        s[:max_order], 1e-300)
    return lp @ u[:, :max_order], right, s


def _root(t: np.ndarray, regularisation: float) -> np.ndarray:
    """The lower Cholesky factor L (L Lᵀ = T) of a covariance Toeplitz matrix with `regularisation` x its mean
    diagonal added; when the sample covariances of a short record make T indefinite, of T with its eigenvalues
    clipped to that floor."""
    floor = regularisation * float(np.mean(np.diag(t)))
    t = t.copy()
    t[np.diag_indices_from(t)] += floor
    try:
        return np.linalg.cholesky(t)
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(t)
        return np.linalg.cholesky((v * np.maximum(w, floor)) @ v.T)


@dataclass(frozen=True)
class _Realisation:
    """Projections of the observability matrix that give A at every order by a small solve."""

    gram: np.ndarray  # O_upᵀ O_up, (m, m)
    shift: np.ndarray  # O_upᵀ O_down, (m, m)
    out: np.ndarray  # first block row of O, (nch, m)


def realisation(obs: np.ndarray, max_order: int, nch: int) -> _Realisation:
    """Precompute what `poles_at_order` needs from the observability matrix for orders up to max_order."""
    om = obs[:, :max_order]
    up, down = om[:-nch], om[nch:]
    return _Realisation(gram=up.T @ up, shift=up.T @ down, out=om[:nch])


def poles_at_order(r: _Realisation, order: int, fs: float) -> Poles:
    """Continuous-time poles and shapes of the order-n realisation.

    In the basis of the first n columns of O, A = (O_upᵀ O_up)⁻¹ O_upᵀ O_down (the least-squares shift solution)
    and the shapes are O_1 ψ.
    """
    a = np.linalg.solve(r.gram[:order, :order], r.shift[:order, :order])
    mu, psi = np.linalg.eig(a)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.log(mu.astype(complex)) * fs
    keep = np.isfinite(lam) & (lam.imag > 0)
    lam = lam[keep]
    w = np.abs(lam)
    shapes = (r.out[:, :order] @ psi[:, keep]).T
    return Poles(order=order, frequency=w / (2 * np.pi), damping=-lam.real / w, shapes=shapes)


def _stable(cur: Poles, prev: Poles | None, cfg: SsiConfig) -> np.ndarray:
    """Which poles of `cur` have neighbours at the previous order (frequency and damping within tolerances that
    scale with the damping) whose shapes span this pole's shape: the MAC for one neighbour, the subspace of a
    close group for several."""
    n = cur.frequency.size
    if prev is None or prev.frequency.size == 0 or n == 0:
        return np.zeros(n, bool)
    z = np.abs(cur.damping)[:, None]
    df = np.abs(cur.frequency[:, None] - prev.frequency[None, :]) / cur.frequency[:, None]
    near = df <= np.maximum(cfg.freq_tol, cfg.freq_tol_damping * z)
    near &= np.abs(cur.damping[:, None] - prev.damping[None, :]) <= cfg.damping_tol * z + cfg.damping_tol_abs
    count = near.sum(axis=1)
    out = np.zeros(n, bool)
    if not count.any():
        return out
    # share of s in span(P_N) = c_Nᴴ G_NN⁻¹ c_N / ‖s‖², with the previous shapes' Gram matrix G = P Pᴴ and their
    # products c = P s̄ taken once per order; for one neighbour that is the MAC |c|² / (G ‖s‖²)
    gram = np.conj(prev.shapes) @ prev.shapes.T
    cross = np.conj(prev.shapes) @ cur.shapes.T
    norm = np.maximum(np.sum(np.abs(cur.shapes) ** 2, axis=1), 1e-300)
    one = np.nonzero(count == 1)[0]
    if one.size:
        j = np.argmax(near[one], axis=1)
        share = np.abs(cross[j, one]) ** 2 / (np.maximum(np.real(gram[j, j]), 1e-300) * norm[one])
        out[one] = share >= cfg.subspace_tol
    two = np.nonzero(count == 2)[0]
    if two.size:  # the 2 x 2 solve in closed form, all such poles at once
        ja, jb = (np.nonzero(near[two])[1].reshape(-1, 2)).T
        ga, gb, gab = np.real(gram[ja, ja]), np.real(gram[jb, jb]), gram[ja, jb]
        ca, cb = cross[ja, two], cross[jb, two]
        det = ga * gb - np.abs(gab) ** 2
        quad = gb * np.abs(ca) ** 2 + ga * np.abs(cb) ** 2 - 2 * np.real(np.conj(ca) * gab * cb)
        ok = det > 1e-12 * ga * gb
        share2 = np.where(ok, quad / np.where(ok, det, 1.0), np.maximum(np.abs(ca) ** 2 / ga, np.abs(cb) ** 2 / gb))
        out[two] = share2 / norm[two] >= cfg.subspace_tol
    for i in np.nonzero(count > 2)[0]:
        nb = np.nonzero(near[i])[0]
        c = cross[nb, i]
        try:
            share_i = float(np.real(np.conj(c) @ np.linalg.solve(gram[np.ix_(nb, nb)], c))) / norm[i]
        except np.linalg.LinAlgError:  # neighbours with parallel shapes: their span is that of one of them
            share_i = float(subspace_share(cur.shapes[i][None], prev.shapes[nb])[0])
        out[i] = share_i >= cfg.subspace_tol
    return out


def _group_labels(freq: np.ndarray, damp: np.ndarray, cfg: SsiConfig) -> np.ndarray:
    """Single-linkage groups in frequency: sorted neighbours closer than group_distance x max(1 %, ζ/2)
    (relative) join. Returns a label per pole."""
    order = np.argsort(freq)
    f, z = freq[order], damp[order]
    scale = np.maximum(0.01, 0.25 * (z[1:] + z[:-1]))
    cut = (f[1:] - f[:-1]) / f[:-1] > cfg.group_distance * scale
    labels = np.empty(freq.size, int)
    labels[order] = np.concatenate([[0], np.cumsum(cut)])
    return labels


@dataclass(frozen=True)
class _Split:
    group: PoleGroup
    tracks: tuple[np.ndarray, ...]  # per mode, candidate indices (one per model order, the upper half of them)
    rep_order: int  # the order whose poles give the shapes and the jackknife
    n_orders: int  # at how many orders the group showed its modes


def _split(idx: np.ndarray, order_of: np.ndarray, freq: np.ndarray, damp: np.ndarray, shapes: np.ndarray,
           n_orders: int, cfg: SsiConfig, expected_hz: tuple[float, ...] = ()) -> _Split:
    """Split one group into modes: k = the largest number of poles the group shows at split_fraction of the
    orders or more (prior_fraction for k up to the modes the model predicts in the group, `expected_hz`, if then
    every mode lies within PRIOR_MARGIN of a predicted one; k poles with alike shapes are one mode split in two:
    k − 1); at every order with at least k poles, the poles are assigned one-to-one to k frequency centres (the
    medians of the orders with exactly k poles, then of the tracks)."""
    expected = len(expected_hz)
    per: dict[int, list[int]] = {}
    for j in idx:
        per.setdefault(int(order_of[j]), []).append(int(j))
    counts = np.array([len(v) for v in per.values()])
    span = (float(freq[idx].min()), float(freq[idx].max()))
    z_med = float(np.median(damp[idx]))

    def needed(kk: int, share: float) -> float:
        if kk <= expected:
            return min(max(share * n_orders, MIN_ORDERS), max(cfg.prior_fraction * n_orders, PRIOR_ORDERS))
        return max(share * n_orders, MIN_ORDERS)

    k = 1 if counts.size >= needed(1, cfg.min_fraction) else 0
    for kk in range(2, int(counts.max()) + 1):
        if np.sum(counts >= kk) >= needed(kk, cfg.split_fraction):
            k = kk
    k_data = 1 if counts.size >= max(cfg.min_fraction * n_orders, MIN_ORDERS) else 0
    for kk in range(2, int(counts.max()) + 1):
        if np.sum(counts >= kk) >= max(cfg.split_fraction * n_orders, MIN_ORDERS):
            k_data = kk
    while k >= 2:
        exact = [o for o, v in per.items() if len(v) == k] or [o for o, v in per.items() if len(v) >= k]
        rep = sorted(exact)[len(exact) // 2]
        centres = np.sort(np.median([sorted(freq[per[o]])[:k] for o in exact], axis=0)) \
            if all(len(per[o]) == k for o in exact) else np.sort(freq[per[rep]])[:k]
        tracks = _tracks(per, k, centres, freq)
        s = shapes[[int(t[np.argmin(np.abs(order_of[t] - rep))]) for t in tracks]]
        m = mac_matrix(s, s)
        # more modes than the data alone show only where each lies where the model predicts one
        borrowed = k > k_data and not all(
            min(abs(float(np.median(freq[t])) / f - 1) for f in expected_hz) <= PRIOR_MARGIN for t in tracks)
        if np.max(m[np.triu_indices(k, 1)]) < cfg.duplicate_mac and not borrowed:
            break
        k = k_data if borrowed else k - 1
    if k == 1 and k_data == 0 and not any(abs(float(np.median(freq[idx])) / f - 1) <= PRIOR_MARGIN
                                          for f in expected_hz):
        k = 0
    if k == 0:
        return _Split(PoleGroup(span, z_med, 0, counts.size / n_orders), (), 0, 0)
    if k == 1:
        med = float(np.median(freq[idx]))
        tracks = [np.array([min(v, key=lambda j: abs(freq[j] - med)) for _, v in sorted(per.items())])]
    used = sorted({int(order_of[j]) for j in tracks[0]})
    # Estimates converge as the model order grows (heavily damped modes come out several per cent high at low
    # orders): each mode's values come from the upper half of the orders at which the group shows it.
    cut = used[len(used) // 2]
    tracks = [t[order_of[t] >= cut] for t in tracks]
    upper = [o for o in used if o >= cut]
    rep = upper[len(upper) // 2]
    if k >= 2:  # the shapes from the order where the modes are told apart best: their shapes least alike
        at = {o: [int(t[order_of[t] == o][0]) for t in tracks] for o in upper
              if all(np.any(order_of[t] == o) for t in tracks)}
        rep = min(at, key=lambda o: np.max(mac_matrix(shapes[at[o]], shapes[at[o]])[np.triu_indices(k, 1)]))
    return _Split(PoleGroup(span, z_med, k, len(used) / n_orders), tuple(tracks), rep,
                  len(used))


def _tracks(per: dict[int, list[int]], k: int, centres: np.ndarray, freq: np.ndarray) -> list[np.ndarray]:
    """Per centre, one pole per order (orders with at least k poles), assigned one-to-one on the relative
    frequency distance; the centres move to the tracks' medians and the assignment is made once more."""
    for _ in range(2):
        tracks: list[list[int]] = [[] for _ in range(k)]
        order_c = np.argsort(centres)
        for _, v in sorted(per.items()):
            if len(v) < k:
                continue
            if len(v) == k:  # on a line with a convex cost the optimal assignment keeps the order
                for c, j in zip(order_c, sorted(v, key=lambda j: freq[j]), strict=True):
                    tracks[c].append(j)
                continue
            cost = np.abs(np.log(freq[v][:, None] / centres[None, :]))
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols, strict=True):
                tracks[c].append(v[r])
        centres = np.array([np.median(freq[t]) for t in tracks])
    return [np.array(t) for t in tracks]


def _drop_duplicates(chosen: list[tuple[int, np.ndarray, int]], support: list[int], freq: np.ndarray,
                     damp: np.ndarray, shapes: np.ndarray, cfg: SsiConfig) -> list[tuple[int, np.ndarray, int]]:
    """Drop a mode that repeats a better-supported one of another group: shapes alike (MAC > duplicate_mac) and
    closer than max(2 %, 2ζ) (a noisy mode split over two groups). Two distinct modes cannot share a shape: they
    are orthogonal in the mass metric, which on length-scaled rigid-body coordinates keeps their MAC well below."""
    keep: list[tuple[int, np.ndarray, int]] = []
    for item in sorted(chosen, key=lambda c: -support[c[0]]):
        g, tr, rep = item
        f = np.median(freq[tr])
        dup = any(gk != g and abs(f - np.median(freq[tk])) < max(0.02, 2 * np.median(damp[tk])) * np.median(freq[tk])
                  and mac_matrix(shapes[rep][None], shapes[rk][None])[0, 0] > cfg.duplicate_mac for gk, tk, rk in keep)
        if not dup:
            keep.append(item)
    return keep


def au_law(frequency_hz: float, damping: float, duration_s: float) -> tuple[float, float]:
    """1-σ of the frequency (Hz) and of the damping ratio that the best estimate from `duration_s` of ambient data
    can have (Au 2017, uncertainty law, well-separated mode at high SNR): f·√(ζ/(2π f T)) and √(ζ/(2π f T)).

    A jackknife over blocks shorter than the modes' decay times sees too little of the scatter (short windows);
    no estimate is more certain than this, so it floors the reported uncertainties."""
    z = max(abs(damping), 1e-4)
    rel = float(np.sqrt(z / (2 * np.pi * max(frequency_hz, 1e-12) * max(duration_s, 1e-12))))
    return frequency_hz * rel, rel


def hankel_rows(fs: float, lowest_hz: float, nch: int, cfg: SsiConfig, damping: float = 0.0) -> int:
    """Block rows: `periods` of the lowest expected mode (fewer on heavily damped blocks: `damping` is the median
    predicted damping ratio, see SsiConfig.heavy_damping), and enough for the highest model order."""
    periods = cfg.periods
    if cfg.heavy_damping > 0 and damping > cfg.heavy_damping:
        periods = max(cfg.min_periods, periods * cfg.heavy_damping / damping)
    return cfg.block_rows or max(int(np.ceil(periods * fs / lowest_hz)), int(np.ceil(cfg.max_order / nch)) + 1)


def ssi_cov(segments: tuple[np.ndarray, ...], fs: float, band_hz: tuple[float, float], lowest_hz: float,
            cfg: SsiConfig = SsiConfig(), expected: tuple[tuple[float, float], ...] = ()) -> SsiResult:
    """Identify the modes in `band_hz` from gap-free segments (each (n_k, nch)) sampled at `fs`.

    `lowest_hz` (the lowest mode expected) sets the time span of the block rows when `cfg.block_rows` is 0 (and
    the median damping of the expected modes shortens it on heavily damped blocks).
    `expected`: the model's predicted (frequency Hz, damping ratio) per mode, a prior on how many modes a group
    of stable poles holds and on the lowest useful model order (none: the data alone decide).
    """
    if not segments:
        raise DataError("no data segments to identify from")
    nch = segments[0].shape[1]
    in_band = [(f, z) for f, z in expected if band_hz[0] <= f <= band_hz[1]]
    rows = hankel_rows(fs, lowest_hz, nch, cfg, float(np.median([z for _, z in in_band])) if in_band else 0.0)
    total = sum(s.shape[0] for s in segments)
    # A jackknife block holds at least 5 block rows of samples: short windows get fewer blocks (the t factor and
    # the Au-law floor widen their uncertainty accordingly).
    n_blocks = min(cfg.n_blocks, total // (5 * rows))
    if n_blocks < MIN_BLOCKS or min(s.shape[0] for s in segments) <= 2 * rows:
        raise DataError(f"window too short for SSI: {total} samples at {fs:.3g} Hz with {rows} block rows")
    max_order = min(cfg.max_order, (rows - 1) * nch)
    lowest_order = cfg.min_order if cfg.min_order >= 0 else 2 * len(in_band)
    first = max(cfg.order_step, min(lowest_order, max_order // 2) // cfg.order_step * cfg.order_step)
    orders = list(range(first, max_order + 1, cfg.order_step))
    cols = max(rows, int(np.ceil(cfg.column_factor * rows)))
    sums, counts = block_sums(segments, rows + cols, n_blocks)
    cov = sums.sum(axis=0) / counts.sum(axis=0)[:, None, None]
    obs, right, s = observability(cov, rows, cols, max_order, cfg)
    real = realisation(obs, max_order, nch)
    all_poles: list[Poles] = []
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
    # A pole whose half-power band reaches past the top of the band is shaped by the anti-alias filter there
    # (and the filter's edge itself gives such poles): not a mode this band can estimate.
    cand = np.nonzero(stable & (freq >= band_hz[0]) & (freq * (1 + damp) <= band_hz[1]) & (damp > -0.01)
                      & (damp < cfg.max_damping) & (mpc(shapes) >= cfg.min_mpc))[0]
    splits = []
    if cand.size:
        labels = _group_labels(freq[cand], damp[cand], cfg)
        for g in np.unique(labels):
            members = cand[labels == g]
            lo, hi = float(freq[members].min()), float(freq[members].max())
            near = tuple(f for f, _ in in_band if lo * (1 - PRIOR_MARGIN) <= f <= hi * (1 + PRIOR_MARGIN))
            splits.append(_split(members, order_arr, freq, damp, shapes, len(orders), cfg, near))
    chosen: list[tuple[int, np.ndarray, int]] = []  # (group, track, representative pole)
    harmonics = []
    for gi, sp in enumerate(splits):
        for tr in sp.tracks:
            if np.median(damp[tr]) < cfg.harmonic_damping:  # includes slightly negative: a sine's poles
                harmonics.append(float(np.median(freq[tr])))
                continue
            chosen.append((gi, tr, int(tr[np.argmin(np.abs(order_arr[tr] - sp.rep_order))])))
    chosen = _drop_duplicates(chosen, [sp.n_orders for sp in splits], freq, damp, shapes, cfg)
    std = _jackknife(_jackknife_poles([tr for _, tr, _ in chosen], [rep for _, _, rep in chosen], order_arr),
                     sums, counts, (rows, cols), right, real, fs, order_arr, freq, damp)
    duration_s = total / fs
    modes = []
    for (gi, tr, rep), (sf, sz) in zip(chosen, std, strict=True):
        f, z = float(np.median(freq[tr])), float(np.median(damp[tr]))
        # Floors: the Au law (no estimate from this record can be more certain) and the estimate's spread over
        # the model orders it was taken from (an estimate that depends on the arbitrary order is that uncertain;
        # overlapping, heavily damped modes mostly).
        f_floor, z_floor = au_law(f, z, duration_s)
        f_floor, z_floor = max(f_floor, float(np.std(freq[tr]))), max(z_floor, float(np.std(damp[tr])))
        # Blocks not much longer than the mode's decay time 1/(2π ζ f) share part of their scatter with their
        # neighbours, which the leave-one-block-out replicates do not see: widen by √(1 + 2 τ / block length).
        widen = float(np.sqrt(1.0 + 2.0 * n_blocks / (2 * np.pi * max(z, 1e-3) * f * duration_s)))
        modes.append(SsiMode(frequency_hz=f, damping_ratio=z, shape=shapes[rep], mpc=float(mpc(shapes[rep][None])[0]),
                             frequency_std_hz=float(np.fmax(widen * sf, f_floor)),
                             damping_std=float(np.fmax(widen * sz, z_floor)),
                             order=int(order_arr[rep]), n_orders=splits[gi].n_orders, group=gi))
    modes.sort(key=lambda m: m.frequency_hz)
    return SsiResult(modes=tuple(modes), harmonics_hz=tuple(sorted(harmonics)), stabilisation=stab,
                     groups=tuple(sp.group for sp in splits), poles=tuple(all_poles))


def _jackknife_poles(tracks: list[np.ndarray], reps: list[int], orders: np.ndarray) -> list[int]:
    """Per mode, the pole whose replicates give its uncertainty: at the one order most modes' tracks share (one
    realisation per replicate), else the mode's own representative pole."""
    if not tracks:
        return []
    candidates, shared = np.unique(np.concatenate([orders[t] for t in tracks]), return_counts=True)
    best = candidates[shared == shared.max()]
    common = int(best[np.argmin(np.abs(best - np.median(orders[reps])))])
    out = []
    for t, rep in zip(tracks, reps, strict=True):
        at = t[orders[t] == common]
        out.append(int(at[0]) if at.size else rep)
    return out


def _jackknife(reps: list[int], sums: np.ndarray, counts: np.ndarray, size: tuple[int, int], right: np.ndarray,
               real: _Realisation, fs: float, orders: np.ndarray, freq: np.ndarray,
               damp: np.ndarray) -> list[tuple[float, float]]:
    """1-σ jackknife (leave one time block out) of each mode's frequency and damping at the model order of its
    pole `reps`.

    A replicate's observability matrix is its Hankel matrix times the full estimate's right map (O_b = H_b R),
    so its state matrix A_b is in the full estimate's coordinates; each mode's eigenvalue then moves by the
    first-order perturbation δμ = wᵢᴴ (A_b − A) vᵢ (left and right eigenvectors of A, wᵢᴴvᵢ = 1): no
    decomposition and no pole matching per replicate, and close modes keep their own eigenvalue."""
    if not reps:
        return []
    nb = sums.shape[0]
    nch = real.out.shape[0]
    tot_s, tot_c = sums.sum(axis=0), counts.sum(axis=0)
    needed = sorted({int(orders[r]) for r in reps})
    f_rep = np.full((len(reps), nb), np.nan)
    z_rep = np.full((len(reps), nb), np.nan)
    base = {}
    for n in needed:
        a = np.linalg.solve(real.gram[:n, :n], real.shift[:n, :n])
        mu, v = np.linalg.eig(a)
        js = [j for j, r in enumerate(reps) if int(orders[r]) == n]
        target = np.exp((-damp[[reps[j] for j in js]] + 1j * np.sqrt(np.clip(1 - damp[[reps[j] for j in js]] ** 2,
                                                                               0, None)))
                        * 2 * np.pi * freq[[reps[j] for j in js]] / fs)
        idx = [int(np.argmin(np.abs(mu - t))) for t in target]
        w = np.linalg.inv(v)
        base[n] = (a, js, mu[idx], w[idx], v[:, idx])
    # all replicates at once: covariances (nb, lags, nch, nch), observability matrices (nb, rows·nch, n)
    covs = (tot_s[None] - sums) / (tot_c[None] - counts)[:, :, None, None]
    ob = hankel(covs, *size) @ right[:, : needed[-1]]
    up, down = ob[:, :-nch], ob[:, nch:]
    up_t = up.transpose(0, 2, 1)
    gram, shift = up_t @ up, up_t @ down
    for n, (a, js, mu, w, v) in base.items():
        delta = np.linalg.solve(gram[:, :n, :n], shift[:, :n, :n]) - a
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.log((mu[None] + np.einsum("ij,bjk,ki->bi", w, delta, v)).astype(complex)) * fs
        f_rep[js] = (np.abs(lam) / (2 * np.pi)).T
        z_rep[js] = (-lam.real / np.abs(lam)).T
    widen: dict[int, float] = {}
    return [(_jk_std(f_rep[j], widen), _jk_std(z_rep[j], widen)) for j in range(len(reps))]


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
