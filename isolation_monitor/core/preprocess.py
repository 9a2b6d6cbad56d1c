"""Window preprocessing: channel checks, gaps, anti-alias decimation and the rigid-body projection (Eq. 2).

One window of raw specific-force rows (samples, 3·n_sensors) becomes a few gap-free segments of the 6-DOF
rigid-body acceleration q̈ at an analysis rate suited to the rigid-body band, plus the data-quality facts that
say which sensors were used and why the others were not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from .errors import ConfigError
from .results import ChannelQuality, DataQuality


@dataclass(frozen=True)
class PreprocessConfig:
    """Rules for gaps, bad channels and sensors that disagree with rigid-body motion."""

    max_fill_s: float = 0.5  # gaps up to this long are filled by linear interpolation (and counted)
    max_gap_fraction: float = 0.2  # a sensor missing more of the window than this is not used
    min_segment_s: float = 30.0  # gap-free stretches shorter than this are not analysed
    min_usable_fraction: float = 0.5  # a window with less usable data than this is rejected
    clip_fraction: float = 1e-3  # share of samples sitting on the channel's extreme value that means clipping
    stuck_fraction: float = 0.9  # share of repeated consecutive values that means a stuck channel
    residual_drop: float = 0.35  # leave-one-out rigid-body residual ratio above which a sensor is not used
    residual_warn: float = 0.1  # ... above which a used sensor gets a warning
    residual_outlier_factor: float = 3.0  # and only when it is this many times the median of the others
    max_condition: float = 1.0e3  # largest acceptable condition number of the (length-scaled) sensor map

    def validate(self) -> None:
        """Raise ConfigError naming the first value that cannot work."""
        positive = ("min_segment_s", "clip_fraction", "stuck_fraction", "residual_drop", "residual_warn",
                    "residual_outlier_factor", "max_condition")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"preprocess.{name} must be > 0, got {getattr(self, name)}")
        if self.max_fill_s < 0:
            raise ConfigError(f"preprocess.max_fill_s must be >= 0, got {self.max_fill_s}")
        for name in ("max_gap_fraction", "min_usable_fraction", "stuck_fraction"):
            if not 0 < getattr(self, name) <= 1:
                raise ConfigError(f"preprocess.{name} must be in (0, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class Prepared:
    """A preprocessed window: q̈ segments at `fs`, each (n_k, 6) as (a, L·α) in m/s² with L = `scale` (m),
    the quality facts, or why the window was rejected."""

    segments: tuple[np.ndarray, ...]
    fs: float
    scale: float
    quality: DataQuality
    rejected: str = ""


def decimation_factor(fs: float, band_hz: float) -> int:
    """Integer factor that brings `fs` down to about 2.5x the band edge (Nyquist 1.25x the band edge)."""
    if band_hz <= 0 or fs <= 0:
        raise ConfigError(f"rates must be positive, got fs={fs} Hz, band={band_hz} Hz")
    if fs < 2.0 * band_hz:
        raise ConfigError(f"sample rate {fs} Hz is below twice the analysis band edge {band_hz:.3g} Hz")
    return max(1, int(np.floor(fs / (2.5 * band_hz))))


def length_scale(sensor_map: np.ndarray) -> float:
    """Characteristic lever arm (m) that makes rotations comparable with translations in the sensor map."""
    rot = sensor_map[:, 3:]
    return float(np.sqrt(np.mean(np.sum(rot * rot, axis=1)) * 1.5)) or 1.0


def scaled_map(sensor_map: np.ndarray, scale: float) -> np.ndarray:
    """Sensor map for q̈ scaled as (a, L·α): all six columns in m/s²."""
    return np.hstack([sensor_map[:, :3], sensor_map[:, 3:] / scale])


def observability(h: np.ndarray) -> tuple[int, float]:
    """Rank and condition number of a (length-scaled) sensor map."""
    if h.shape[0] == 0:
        return 0, float("inf")
    s = np.linalg.svd(h, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0]))
    return rank, float(s[0] / s[-1]) if rank == h.shape[1] else float("inf")


def channel_faults(x: np.ndarray, cfg: PreprocessConfig) -> list[str]:
    """Per channel of x (channels, samples, NaN where missing): '' or 'stuck' / 'clipped' / 'no signal'."""
    out = []
    for row in x:
        v = row[np.isfinite(row)]
        if v.size < 3:
            out.append("no data")
            continue
        lo, hi = float(v.min()), float(v.max())
        if hi - lo <= 1e-12 * max(abs(hi), 1.0):
            out.append("no signal")
            continue
        d = np.diff(v)
        if np.count_nonzero(d == 0) >= cfg.stuck_fraction * d.size:
            out.append("stuck")
            continue
        rail = max(3, int(cfg.clip_fraction * v.size))
        if np.count_nonzero(v >= hi) >= rail or np.count_nonzero(v <= lo) >= rail:
            out.append("clipped")
            continue
        out.append("")
    return out


def _runs(mask: np.ndarray) -> np.ndarray:
    """(k, 2) start/stop indices of the runs of True in a 1-D bool array."""
    edges = np.diff(np.concatenate([[0], mask.view(np.int8), [0]]))
    return np.column_stack([np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]])


def fill_and_split(x: np.ndarray, max_fill: int, min_len: int) -> tuple[list[tuple[int, int]], int, int]:
    """Bridge short NaN runs of x (channels, samples) in place by linear interpolation; split at long ones.

    Returns the kept (start, stop) segments (each at least `min_len` samples), the number of gaps and the
    number of samples filled.
    """
    n = x.shape[1]
    bad = np.isnan(x).any(axis=0)
    runs = _runs(bad)
    filled = 0
    cuts = []
    for a, b in runs:
        if b - a <= max_fill and a > 0 and b < n:
            w = (np.arange(a, b) - (a - 1)) / (b - a + 1)
            x[:, a:b] = x[:, a - 1, None] + w[None, :] * (x[:, b, None] - x[:, a - 1, None])
            filled += b - a
        else:
            cuts.append((a, b))
    segments = []
    start = 0
    for a, b in cuts:
        if a - start >= min_len:
            segments.append((start, a))
        start = b
    if n - start >= min_len:
        segments.append((start, n))
    return segments, len(runs), filled


def decimate(x: np.ndarray, q: int, fs: float, band_hz: float) -> np.ndarray:
    """Detrend x (channels, samples), low-pass it (flat to `band_hz`, cosine roll-off to the new Nyquist) and
    keep every q-th sample, exactly in the frequency domain. Returns (channels, samples // q)."""
    n = x.shape[1]
    tt = np.linspace(-1.0, 1.0, n)
    mean = x.mean(axis=1)
    slope = (x @ tt) / max(float(tt @ tt), 1e-300)
    y = x - mean[:, None] - slope[:, None] * tt[None, :]
    n_out = n // q
    if q == 1:
        return y[:, :n_out]
    k = scipy.fft.next_fast_len(n_out, real=True)
    m = k * q
    spec = scipy.fft.rfft(y, n=m, axis=1)[:, : k // 2 + 1]
    f = np.arange(spec.shape[1]) * fs / m
    nyq = fs / q / 2.0
    gain = np.where(f <= band_hz, 1.0, np.cos(0.5 * np.pi * np.clip((f - band_hz) / (nyq - band_hz), 0, 1)) ** 2)
    return scipy.fft.irfft(spec * gain, n=k, axis=1)[:, :n_out] * (k / m)


def _loo_residuals(y: np.ndarray, h: np.ndarray, sensors: list[int]) -> dict[int, tuple[float, float, np.ndarray]]:
    """Leave-one-sensor-out check: fit q̈ to the other sensors and predict this one.

    Per sensor: (residual ratio of its prediction, residual ratio of the others' own fit, per-axis gain of
    the measurement on the prediction). A faulty sensor is the one whose removal leaves the rest consistent.
    """
    out = {}
    for s in sensors:
        others = [c for o in sensors if o != s for c in range(3 * o, 3 * o + 3)]
        own = list(range(3 * s, 3 * s + 3))
        if observability(h[others])[0] < 6:
            continue
        qhat = np.linalg.lstsq(h[others], y[others], rcond=None)[0]
        pred = h[own] @ qhat
        meas = y[own]
        fit = h[others] @ qhat
        ratio = float(np.sqrt(np.sum((meas - pred) ** 2) / max(np.sum(pred * pred), 1e-300)))
        rest = float(np.sqrt(np.sum((y[others] - fit) ** 2) / max(np.sum(fit * fit), 1e-300)))
        gain = np.sum(meas * pred, axis=1) / np.maximum(np.sum(pred * pred, axis=1), 1e-300)
        out[s] = (ratio, rest, gain)
    return out


def _describe(ratio: float, gain: np.ndarray) -> str:
    """Name what a sensor's disagreement with rigid-body motion looks like."""
    axes = "".join("xyz"[i] for i in range(3) if gain[i] < -0.5)
    if axes:
        return f"polarity ({axes})"
    if np.all(np.abs(gain) < 0.25):
        return "dead (no rigid-body signal)"
    if np.all(np.abs(gain - np.median(gain)) < 0.1) and abs(np.median(gain) - 1) > 0.05:
        return f"gain {np.median(gain):.2f}"
    return f"residual {ratio:.2f} (loose mounting or noise)"


def preprocess(data: np.ndarray, fs: float, sensor_map: np.ndarray, sensor_names: tuple[str, ...],
               band_hz: float, cfg: PreprocessConfig) -> Prepared:
    """Turn one window of specific-force rows into q̈ segments at the analysis rate (see module docstring)."""
    n, n_ch = data.shape
    n_s = len(sensor_names)
    q = decimation_factor(fs, band_hz)
    fs_a = fs / q
    scale = length_scale(sensor_map)
    h_all = scaled_map(sensor_map, scale)
    x = np.array(data.T, dtype=float, order="C")
    nan = np.isnan(x)
    sensor_nan = nan.reshape(n_s, 3, n).any(axis=1)
    gap_frac = sensor_nan.mean(axis=1)
    # Rows where every sensor is missing are window gaps; only what a sensor misses alone counts against it.
    alone = (sensor_nan & ~sensor_nan.all(axis=0)).mean(axis=1)
    faults = channel_faults(x, cfg)
    reasons: dict[int, str] = {}
    for s in range(n_s):
        bad_axes = [(a, faults[3 * s + a]) for a in range(3) if faults[3 * s + a]]
        if alone[s] > cfg.max_gap_fraction:
            reasons[s] = f"gaps {100 * gap_frac[s]:.0f} %"
        elif bad_axes:
            kinds = sorted({k for _, k in bad_axes})
            reasons[s] = "; ".join(f"{k} ({''.join('xyz'[a] for a, kk in bad_axes if kk == k)})" for k in kinds)
    used = [s for s in range(n_s) if s not in reasons]
    notes: list[str] = []
    cols = [c for s in used for c in range(3 * s, 3 * s + 3)]
    xs = x[cols]
    segments_idx, n_gaps, n_filled = fill_and_split(xs, round(cfg.max_fill_s * fs),
                                                    max(int(np.ceil(cfg.min_segment_s * fs)), 4 * q))
    if n_filled:
        notes.append(f"filled {n_filled} samples ({n_filled / fs:.2f} s) in short gaps")
    dec = [decimate(xs[:, a:b], q, fs, band_hz) for a, b in segments_idx] if cols else []
    residual: dict[int, float] = {}
    warn: dict[int, str] = {}
    if dec:
        y_all = np.concatenate(dec, axis=1)
        y = np.zeros((n_ch, y_all.shape[1]))
        y[cols] = y_all
        while True:
            res = _loo_residuals(y, h_all, used)
            if not res:
                break
            residual.update({s: r for s, (r, _, _) in res.items()})
            culprit = min(res, key=lambda s: res[s][1])  # the sensor whose removal leaves the rest consistent
            ratio, rest, gain = res[culprit]
            if ratio > cfg.residual_outlier_factor * rest:
                if ratio > cfg.residual_drop:
                    reasons[culprit] = _describe(ratio, gain)
                    used.remove(culprit)
                    continue
                if ratio > cfg.residual_warn:
                    warn[culprit] = _describe(ratio, gain)
            break
    cols_used = [c for s in used for c in range(3 * s, 3 * s + 3)]
    rank, cond = observability(h_all[cols_used])
    observable = rank == 6 and cond <= cfg.max_condition
    channels = tuple(ChannelQuality(sensor=sensor_names[s], used=s in used, reason=reasons.get(s, warn.get(s, "")),
                                    residual_ratio=residual.get(s, float("nan")), gap_fraction=float(gap_frac[s]))
                     for s in range(n_s))
    usable = sum(b - a for a, b in segments_idx)
    rejected = ""
    if not used:
        rejected = "no usable sensor"
    elif not observable:
        rejected = (f"unobservable: the {len(used)} usable sensors see {rank} of 6 rigid-body motions"
                    if rank < 6 else f"sensor map too ill-conditioned (condition {cond:.3g})")
    elif usable < cfg.min_usable_fraction * n:
        rejected = f"only {100 * usable / n:.0f} % of the window is usable (gaps)"
    segs: tuple[np.ndarray, ...] = ()
    exc = float("nan")
    if not rejected:
        pinv = np.linalg.pinv(h_all[cols_used])
        pos = {c: i for i, c in enumerate(cols)}
        rows = [pos[c] for c in cols_used]
        segs = tuple(np.ascontiguousarray((pinv @ d[rows]).T) for d in dec)
        qq = np.concatenate(segs)
        exc = float(np.sqrt(np.mean(np.sum(qq[:, :3] ** 2, axis=1))))
    quality = DataQuality(channels=channels, n_samples=n, fs_hz=fs, analysis_fs_hz=fs_a, gaps=n_gaps,
                          excitation_rms=exc, observable=observable, condition_number=cond,
                          notes=tuple(notes + ([f"rejected: {rejected}"] if rejected else [])))
    return Prepared(segments=segs, fs=fs_a, scale=scale, quality=quality, rejected=rejected)
