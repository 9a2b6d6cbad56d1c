"""Statistical control of modal frequencies over days: a rolling baseline per mode and EWMA/CUSUM charts.

Deviations are normalised by their uncertainty (z = (f − f_baseline) / σ), so one chart setting suits every mode
and excitation level. Alarm limits are not free constants: they follow from a false-alarm rate ("one false alarm
per N days over all modes") through the charts' in-control average run length (ARL₀): Siegmund's approximation
for the CUSUM, the Brook-Evans Markov chain for the EWMA. Overlapping windows give correlated estimates; the
z values are scaled by the long-run standard deviation of a lag-1 correlated sequence, √(1 + 2ρ).
"""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats

from ..errors import ConfigError
from ..modal import align_signs


def cusum_arl(h: float, k: float) -> float:
    """In-control ARL of a one-sided CUSUM on N(0, 1) data (Siegmund 1985), in samples."""
    b = h + 1.166
    return float((np.exp(2 * k * b) - 2 * k * b - 1) / (2 * k * k))


@functools.lru_cache(maxsize=64)
def cusum_threshold(arl0: float, k: float) -> float:
    """Decision interval h giving a two-sided CUSUM (two one-sided charts) the in-control ARL `arl0`."""
    if arl0 <= 1 or k <= 0:
        raise ConfigError(f"CUSUM needs arl0 > 1 and k > 0, got arl0={arl0}, k={k}")
    return float(scipy.optimize.brentq(lambda h: np.log(cusum_arl(h, k) / 2) - np.log(arl0), 1e-3, 100.0))


def ewma_arl(L: float, lam: float, states: int = 101) -> float:
    """In-control ARL of a two-sided EWMA chart with limits ±L·σ_EWMA on N(0, 1) data (Markov chain)."""
    c = L * np.sqrt(lam / (2 - lam))
    w = 2 * c / states
    u = -c + w * (np.arange(states) + 0.5)
    shift = (1 - lam) * u[:, None]
    p = (scipy.stats.norm.cdf((u[None, :] + w / 2 - shift) / lam)
         - scipy.stats.norm.cdf((u[None, :] - w / 2 - shift) / lam))
    arl = np.linalg.solve(np.eye(states) - p, np.ones(states))
    return float(arl[states // 2])


@functools.lru_cache(maxsize=64)
def ewma_threshold(arl0: float, lam: float) -> float:
    """Limit L (in units of the EWMA's stationary σ) giving the in-control ARL `arl0` (cached: every chart set of
    a configuration has the same, and the Markov chain's solves are most of a diagnoser's set-up)."""
    if arl0 <= 1 or not 0 < lam <= 1:
        raise ConfigError(f"EWMA needs arl0 > 1 and 0 < lambda <= 1, got arl0={arl0}, lambda={lam}")
    return float(scipy.optimize.brentq(lambda L: np.log(ewma_arl(L, lam)) - np.log(arl0), 0.5, 8.0, xtol=1e-3))


@dataclass(frozen=True)
class TrendConfig:
    """Chart settings; `false_alarm_days` is the mean time between false alarms over all charts together."""

    false_alarm_days: float = 365.0
    window_step_s: float = 300.0  # time between window results (600 s windows with 50 % overlap)
    window_correlation: float = 0.5  # lag-1 correlation of successive estimates (≈ the windows' overlap)
    cusum_k: tuple[float, ...] = (0.5, 0.25)  # reference values in σ, one CUSUM each: tuned to shifts of ≈ 2k
    ewma_lambda: float = 0.1
    bias_guard: float = 2.0  # guard band, in σ of the reference, against a baseline that is itself off

    def __post_init__(self) -> None:
        if self.false_alarm_days <= 0 or self.window_step_s <= 0:
            raise ConfigError("false_alarm_days and window_step_s must be positive")
        if not 0 <= self.window_correlation < 1:
            raise ConfigError(f"window_correlation must be in [0, 1), got {self.window_correlation}")
        if not self.cusum_k or any(not k > 0 for k in self.cusum_k):
            raise ConfigError(f"cusum_k must be one or more positive reference values, got {self.cusum_k}")

    def arl0(self, n_charts: int) -> float:
        """Per-chart in-control ARL (windows) so that n_charts charts together meet the false-alarm rate."""
        return self.false_alarm_days * 86400.0 / self.window_step_s * max(n_charts, 1)


@dataclass(frozen=True)
class TrendStatus:
    """The charts after one update, per mode (NaN before the first value): the EWMA, the CUSUMs as fractions of
    their limits (the largest over the reference values; ≥ 1 alarms), which alarm, and the excursion's start."""

    time_s: float
    z: np.ndarray
    ewma: np.ndarray
    cusum_high: np.ndarray
    cusum_low: np.ndarray
    alarm: np.ndarray  # bool per mode
    onset_s: np.ndarray  # start of the current excursion per mode (the CUSUMs' last zero), NaN if none
    ewma_limit: float

    @property
    def any_alarm(self) -> bool:
        return bool(np.any(self.alarm))

    @property
    def quiet(self) -> bool:
        """All CUSUMs below half their limit: nothing is building up."""
        return bool(np.all(np.maximum(self.cusum_high, self.cusum_low) < 0.5))


class TrendMonitor:
    """Two-sided CUSUMs (one per reference value k) and an EWMA per mode on uncertainty-normalised deviations."""

    def __init__(self, n_modes: int, config: TrendConfig | None = None) -> None:
        self.config = config or TrendConfig()
        self.n = n_modes
        self.k = np.array(self.config.cusum_k, float)[:, None]
        arl = self.config.arl0((len(self.k) + 1) * n_modes)  # the CUSUMs and an EWMA per mode
        self.cusum_limit = np.array([cusum_threshold(arl, float(k)) for k in self.k[:, 0]])
        self.ewma_limit = ewma_threshold(arl, self.config.ewma_lambda)
        self._scale = 1.0 / np.sqrt(1.0 + 2.0 * self.config.window_correlation)
        self.reset()

    def reset(self) -> None:
        """Restart all charts (after an acknowledged change or a new baseline)."""
        self.ewma = np.zeros(self.n)
        self.hi = np.zeros((len(self.k), self.n))
        self.lo = np.zeros((len(self.k), self.n))
        self.onset = np.full((len(self.k), self.n), np.nan)
        self.count = np.zeros(self.n, int)

    def update(self, time_s: float, z: np.ndarray, reference_sd: np.ndarray | None = None) -> TrendStatus:
        """Add one window's normalised deviations (NaN where a mode was not identified).

        `reference_sd` is the 1-σ of the reference itself in the same units: a baseline learnt from few windows
        is off by a fixed amount that no averaging removes, so both charts get a guard band of
        `bias_guard` · reference_sd (the CUSUMs on their reference values, the EWMA on its limit).
        """
        z = np.asarray(z, float)
        seen = np.isfinite(z)
        zs = np.where(seen, z * self._scale, 0.0)
        guard = np.zeros(self.n) if reference_sd is None else self.config.bias_guard * np.nan_to_num(
            np.asarray(reference_sd, float) * self._scale)
        lam, k = self.config.ewma_lambda, self.k + guard[None, :]
        self.ewma = np.where(seen, (1 - lam) * self.ewma + lam * zs, self.ewma)
        was_zero = (self.hi == 0) & (self.lo == 0)
        self.hi = np.where(seen, np.maximum(0.0, self.hi + zs - k), self.hi)
        self.lo = np.where(seen, np.maximum(0.0, self.lo - zs - k), self.lo)
        zero = (self.hi == 0) & (self.lo == 0)
        self.onset = np.where(seen & was_zero & ~zero, time_s, self.onset)
        self.onset = np.where(zero, np.nan, self.onset)
        self.count += seen
        # The EWMA's exact variance for the samples so far (it starts at zero), so early values are not muted.
        var = lam / (2 - lam) * (1 - (1 - lam) ** (2 * np.maximum(self.count, 1)))
        hi, lo = self.hi / self.cusum_limit[:, None], self.lo / self.cusum_limit[:, None]
        fired = np.maximum(hi, lo) > 1.0
        alarm = (np.abs(self.ewma) > self.ewma_limit * np.sqrt(var) + guard) | np.any(fired, axis=0)
        # The excursion start: of the charts that fired, else of all running ones, the earliest.
        onset = np.where(np.any(fired, axis=0), np.nanmin(np.where(fired, self.onset, np.inf), axis=0),
                         np.nanmin(np.where(np.isnan(self.onset), np.inf, self.onset), axis=0))
        onset = np.where(np.isinf(onset), np.nan, onset)
        return TrendStatus(time_s, z, self.ewma.copy(), hi.max(axis=0), lo.max(axis=0), alarm, onset,
                           self.ewma_limit)


def shape_metric(deviation: np.ndarray, mean_shape: np.ndarray, basis: np.ndarray, scale: float,
                 floor: float = 0.5, trim: float = 0.999, min_windows: int | None = None,
                 n_effective: float | None = None) -> np.ndarray | None:
    """Whitening of one mode's unit-shape deviations, (channels, rank − 1), from healthy windows.

    `deviation` (windows, channels) are aligned unit shapes minus `mean_shape`, each already divided by its
    window's excitation factor; `basis` (channels, rank) is an orthonormal basis of the sensor map's range, where
    rigid-body shapes live. SSI shape errors are far from isotropic: close modes mix, so most of the scatter lies
    along the partner's shape. Returned A gives a window's χ² as ‖d @ A‖² / σ² with σ = `scale` times the
    window's factor: the tangent-space covariance (unit norm removes the `mean_shape` direction) in units of
    `scale`², trimmed once of windows beyond its `trim` χ² quantile (mis-paired modes), eigenvalues floored at
    `floor` × their mean (a direction seen barely varying in a few dozen windows is not trusted to be exact).
    With `n_effective` (independent windows behind the estimate), the covariance is scaled by n / (n − p − 1)
    (p = rank − 1): a deviation whitened by a covariance estimated from n windows has that larger mean χ²
    (inverse-Wishart mean), so the stated χ² is the χ² the data give.
    None when there are too few windows (fewer than `min_windows`, default 2 × rank)."""
    rank = basis.shape[1]
    if len(deviation) < (2 * rank if min_windows is None else min_windows) or not scale > 0:
        return None
    u = basis.T @ mean_shape
    tangent = scipy.linalg.null_space(u[None, :] / np.linalg.norm(u))  # (rank, rank − 1)
    y = deviation @ basis @ tangent / scale
    cov = y.T @ y / (len(y) - 1)
    keep = np.einsum("ij,jk,ik->i", y, np.linalg.pinv(cov), y) <= scipy.stats.chi2.ppf(trim, rank - 1)
    if np.sum(keep) >= (2 * rank if min_windows is None else min_windows):
        cov = y[keep].T @ y[keep] / (np.sum(keep) - 1)
    if n_effective is not None and n_effective > rank + 1:
        cov = cov * n_effective / (n_effective - rank)
    w, v = np.linalg.eigh(cov)
    w = np.maximum(w, floor * max(float(np.mean(w)), 1e-300))
    return np.asarray(basis @ tangent @ v / np.sqrt(w))


@dataclass(frozen=True)
class BaselineStatistics:
    """Per-mode baseline: mean frequency and the σ of that mean, mean unit shape and the σ of that mean (per
    direction), one window's shape scatter, the calibration of reported σ (observed scatter / median reported,
    within the configured bounds) and that median, and the shapes' whitening (`shape_metric`; None per mode
    without a sensor-map basis or enough windows)."""

    frequency_hz: np.ndarray
    frequency_std_hz: np.ndarray
    shape: np.ndarray
    shape_std: np.ndarray
    window_shape_std: np.ndarray
    calibration: np.ndarray
    reported_std_hz: np.ndarray  # median reported frequency σ of one window
    shape_metric: tuple[np.ndarray | None, ...] = ()


@dataclass(frozen=True)
class BaselineEntry:
    """One window the baseline holds: its end time, per-mode frequencies and their σ, unit shapes."""

    time_s: float
    frequency_hz: np.ndarray
    frequency_std_hz: np.ndarray
    shape: np.ndarray


@dataclass(frozen=True)
class BaselineConfig:
    """How the per-mode baseline is learnt: from `min_windows` on, held `lag_windows` behind the newest data
    (so a fresh change is not absorbed), rolling over at most `max_windows`."""

    min_windows: int = 72  # 6 h at one window per 5 min
    lag_windows: int = 288  # 1 day: drifts slower than a day are tracked, faster ones are charted
    max_windows: int = 2016  # 7 days
    min_calibration: float = 1.0  # bounds on (observed scatter / reported σ): never trust σ smaller than reported
    max_calibration: float = 3.0
    shape_floor: float = 0.5  # floor of the shape scatter's eigenvalues, as a fraction of their mean (shape_metric)

    def __post_init__(self) -> None:
        if self.min_windows < 3 or self.lag_windows < 0 or self.max_windows < self.min_windows:
            raise ConfigError("baseline needs min_windows >= 3, lag_windows >= 0, max_windows >= min_windows")
        if not 0 < self.shape_floor <= 1:
            raise ConfigError(f"baseline shape_floor must be in (0, 1], got {self.shape_floor}")


def excitation_factor(frequency_std_hz: np.ndarray, reported_std_hz: np.ndarray) -> np.ndarray:
    """How much noisier than typical one window is (its reported frequency σ over the baseline's median, within
    0.5-3; 1 where unknown): shape scatter follows the excitation like the frequency scatter does."""
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.clip(np.asarray(frequency_std_hz, float) / reported_std_hz, 0.5, 3.0)
    return np.where(np.isfinite(q), q, 1.0)


@dataclass
class Baseline:
    """Rolling per-mode baseline of paired frequencies and unit sensor-point shapes."""

    n_modes: int
    config: BaselineConfig = field(default_factory=BaselineConfig)
    window_correlation: float = 0.5
    shape_rank: int = 6  # dimension of the space the shapes vary in (rank of the sensor map)
    shape_basis: np.ndarray | None = None  # (channels, shape_rank) orthonormal basis of that space, for shape_metric

    def __post_init__(self) -> None:
        self._pending: deque[BaselineEntry] = deque()
        self._kept: deque[BaselineEntry] = deque(maxlen=self.config.max_windows)
        self._stats: BaselineStatistics | None = None

    def add(self, time_s: float, frequency_hz: np.ndarray, frequency_std_hz: np.ndarray, shape: np.ndarray,
            absorb: bool = True) -> None:
        """Offer an in-control window; it joins the baseline once `lag_windows` newer ones have arrived and
        `absorb` is true (the caller holds absorption while its charts are building up towards an alarm)."""
        self._pending.append(BaselineEntry(time_s, np.asarray(frequency_hz, float), np.asarray(frequency_std_hz, float),
                                    np.asarray(shape, float)))
        while len(self._pending) > self.config.max_windows:
            self._pending.popleft()
        lag = self.config.lag_windows if self.ready else 0
        while absorb and len(self._pending) > lag:
            self._kept.append(self._pending.popleft())
            self._stats = None

    def discard_pending(self) -> None:
        """Forget windows not yet absorbed (they may hold the start of a change that was just detected)."""
        self._pending.clear()

    def clear(self) -> None:
        """Forget everything (a new baseline after maintenance or an accepted change)."""
        self._pending.clear()
        self._kept.clear()
        self._stats = None

    @property
    def n_windows(self) -> int:
        return len(self._kept)

    @property
    def ready(self) -> bool:
        return len(self._kept) >= self.config.min_windows

    def statistics(self) -> BaselineStatistics:
        """Per-mode statistics of the absorbed windows (cached until the baseline changes)."""
        if self._stats is None:
            self._stats = self._statistics()
        return self._stats

    def _statistics(self) -> BaselineStatistics:
        f = np.array([e.frequency_hz for e in self._kept])
        sd = np.array([e.frequency_std_hz for e in self._kept])
        s = np.array([e.shape for e in self._kept])
        n = np.sum(np.isfinite(f), axis=0)
        n_eff = np.maximum(n / (1.0 + 2.0 * self.window_correlation), 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.nanmean(f, axis=0)
            scatter = np.nanstd(f, axis=0, ddof=1)
            reported = np.nanmedian(sd, axis=0)
            calib = np.clip(scatter / reported, self.config.min_calibration, self.config.max_calibration)
            calib = np.where(np.isfinite(calib), calib, 1.0)
            shape = np.nanmean(s, axis=0)
            shape /= np.linalg.norm(shape, axis=1, keepdims=True)
            # Shapes from a rigid-body projection vary only within the rank-6 range of the sensor map.
            # Unit shapes vary in rank − 1 directions (the norm removes one): the scatter per direction.
            shape_scatter = np.sqrt(np.nansum(np.nanvar(s, axis=0, ddof=1), axis=1) / max(self.shape_rank - 1, 1))
            metrics = self._shape_metrics(s, sd, shape, reported, shape_scatter, n_eff)
        return BaselineStatistics(mean, scatter / np.sqrt(n_eff), shape, shape_scatter / np.sqrt(n_eff),
                                  shape_scatter, calib, reported, metrics)

    def _shape_metrics(self, s: np.ndarray, sd: np.ndarray, shape: np.ndarray, reported: np.ndarray,
                       scatter: np.ndarray, n_eff: np.ndarray) -> tuple[np.ndarray | None, ...]:
        """Per mode, the whitening of a window's shape deviation (see `shape_metric`)."""
        if self.shape_basis is None:
            return (None,) * self.n_modes
        factor = excitation_factor(sd, reported)
        out = []
        for i in range(self.n_modes):
            ok = np.all(np.isfinite(s[:, i]), axis=1)
            x = s[ok, i]
            dev = (align_signs(x, shape[i]) - shape[i]) / factor[ok, i, None]
            out.append(shape_metric(dev, shape[i], self.shape_basis, float(scatter[i]), self.config.shape_floor,
                                    n_effective=float(n_eff[i])))
        return tuple(out)

    def entries(self) -> list[BaselineEntry]:
        """The absorbed windows, oldest first."""
        return list(self._kept)
