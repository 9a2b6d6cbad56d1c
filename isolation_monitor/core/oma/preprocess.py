"""Window preprocessing: channel checks, gaps, anti-alias decimation and the rigid-body projection (Eq. 2).

One window of raw specific-force rows (samples, 3·n_sensors) becomes a few gap-free segments of the 6-DOF
rigid-body acceleration q̈ at an analysis rate suited to the rigid-body band, plus the data-quality facts that
say which sensors were used and why the others were not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from ..errors import ConfigError
from ..results import ChannelQuality, DataQuality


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
    residual_noise_factor: float = 4.0  # ... and its residual power this many times what sensor noise leaves
    max_condition: float = 1.0e3  # largest acceptable condition number of the (length-scaled) sensor map
    flat_fraction: float = 0.75  # the anti-alias low-pass is flat to this share of the band edge, zero from it

    def validate(self) -> None:
        """Raise ConfigError naming the first value that cannot work."""
        positive = ("min_segment_s", "clip_fraction", "stuck_fraction", "residual_drop", "residual_warn",
                    "residual_outlier_factor", "residual_noise_factor", "max_condition")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"preprocess.{name} must be > 0, got {getattr(self, name)}")
        if self.max_fill_s < 0:
            raise ConfigError(f"preprocess.max_fill_s must be >= 0, got {self.max_fill_s}")
        for name in ("max_gap_fraction", "min_usable_fraction", "stuck_fraction", "flat_fraction"):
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


def channel_major(data: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Copy (samples, channels) into a C-ordered (channels, samples) array, transposing in cache-sized row
    blocks (several times faster than one strided copy)."""
    out = np.empty((data.shape[1], data.shape[0]))
    for a in range(0, data.shape[0], chunk):
        out[:, a:a + chunk] = data[a:a + chunk].T
    return out


def channel_faults(x: np.ndarray, cfg: PreprocessConfig, has_nan: bool | None = None) -> list[str]:
    """Per row of x (channels, samples; NaN where missing): '' or 'no data' / 'no signal' / 'stuck' /
    'clipped'. Channel-major so that every reduction runs along contiguous memory."""
    if np.isnan(x.sum()) if has_nan is None else has_nan:
        finite = np.isfinite(x)
        count = finite.sum(axis=1)
        lo = np.where(finite, x, np.inf).min(axis=1)
        hi = np.where(finite, x, -np.inf).max(axis=1)
        pairs = np.count_nonzero(finite[:, 1:] & finite[:, :-1], axis=1)
    else:
        count = np.full(x.shape[0], x.shape[1])
        lo, hi = x.min(axis=1), x.max(axis=1)
        pairs = count - 1
    out = []
    for c, row in enumerate(x):
        rail = max(3, int(cfg.clip_fraction * count[c]))
        if count[c] < 3:
            out.append("no data")
        elif hi[c] - lo[c] <= 1e-12 * max(abs(hi[c]), 1.0):
            out.append("no signal")
        elif np.count_nonzero(row[1:] == row[:-1]) >= cfg.stuck_fraction * max(pairs[c], 1):
            out.append("stuck")
        elif np.count_nonzero(row == hi[c]) >= rail or np.count_nonzero(row == lo[c]) >= rail:
            out.append("clipped")
        else:
            out.append("")
    return out


def _runs(mask: np.ndarray) -> np.ndarray:
    """(k, 2) start/stop indices of the runs of True in a 1-D bool array."""
    edges = np.diff(np.concatenate([[0], mask.view(np.int8), [0]]))
    return np.column_stack([np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]])


def fill_and_split(x: np.ndarray, max_fill: int, min_len: int,
                   has_nan: bool | None = None) -> tuple[list[tuple[int, int]], int, int]:
    """Bridge short NaN runs of x (samples, channels; any memory layout) in place by linear interpolation;
    split at long ones.

    Returns the kept (start, stop) segments (each at least `min_len` samples), the number of gaps and the
    number of samples filled.
    """
    n = x.shape[0]
    if has_nan is None:
        has_nan = bool(np.isnan(x.sum()))
    bad = np.isnan(x.T).any(axis=0) if has_nan else np.zeros(n, bool)
    runs = _runs(bad)
    filled = 0
    cuts = []
    for a, b in runs:
        if b - a <= max_fill and a > 0 and b < n:
            w = (np.arange(a, b) - (a - 1)) / (b - a + 1)
            x[a:b] = x[a - 1] + w[:, None] * (x[b] - x[a - 1])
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


# Edge transients of the exact low-pass decay within a few cycles of its transition width (the cosine² edge's
# impulse response falls as 1/t³): 4 / width seconds leave less than 1e-4 of an out-of-band step in the band.
EDGE_CYCLES = 4.0
# The first stage must keep what folds into the analysis band this far down (a shaker test's response lies
# 30-60 dB above the ambient modes, so 100 dB leaves it 40 dB below them).
FIRST_STAGE_DB = 100.0


def stages(q: int) -> tuple[int, int]:
    """(q1, q2) with q1·q2 = q: a cheap first stage q1 (the largest divisor of q with q1 >= 3 and q2 >= 2), or
    (1, q) when q has none (then one exact low-pass at the input rate does everything)."""
    for q1 in range(q // 2, 2, -1):
        if q % q1 == 0:
            return q1, q // q1
    return 1, q


def first_stage(q1: int, q2: int) -> tuple[np.ndarray, int]:
    """Kernel of the first stage (a B-spline: the q1-point mean applied N times) and N. Its response has N-fold
    zeros at every multiple of the intermediate rate fs/q1, so the bands that fold into the analysis band (within
    fs/(q1·q2·2.5·...) of those multiples: the band edge is at most 1/(2 q2) of fs/q1) are FIRST_STAGE_DB down."""
    eps = 1.0 / (2.5 * q2)  # the band edge relative to fs/q1 at most (decimation_factor: fs/q >= 2.5 band)
    worst = np.sin(np.pi * eps) / (q1 * np.sin(np.pi * (1 - eps) / q1))
    n = 2 * int(np.ceil(FIRST_STAGE_DB / (-40.0 * np.log10(worst))))  # even: a whole-sample delay
    kernel = np.ones(1)
    for _ in range(n):
        kernel = np.convolve(kernel, np.ones(q1) / q1)
    return kernel, n


def _first_stage_gain(f: np.ndarray, fs: float, q1: int, n: int) -> np.ndarray:
    """Amplitude response of the first stage at input-rate frequencies f (real, positive below fs/q1)."""
    x = np.pi * np.asarray(f) / fs
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(x > 0, np.sin(q1 * x) / (q1 * np.sin(x)), 1.0)
    return g ** n


def _polyphase(row: np.ndarray, kernel: np.ndarray, q1: int, n_keep: int) -> np.ndarray:
    """Centred FIR of a 1-D signal kept at every q1-th sample: out[j] = Σ_k kernel[k] row[j·q1 + k − D], D the
    kernel's half length (the end values continued outside, so a constant such as gravity leaves no step),
    j < n_keep. As M contiguous matrix-vector products (M·q1 >= kernel length), not one strided product per
    output."""
    half = (kernel.size - 1) // 2
    m = -(-kernel.size // q1)
    padded_h = np.zeros(m * q1)
    padded_h[:kernel.size] = kernel
    total = (n_keep + m - 1) * q1
    xp = np.empty(total)
    take = min(row.size, total - half)
    xp[:half] = row[0]
    xp[half:half + take] = row[:take]
    xp[half + take:] = row[take - 1]
    blocks = xp.reshape(-1, q1)
    out = blocks[:n_keep] @ padded_h[:q1]
    for i in range(1, m):
        out += blocks[i:i + n_keep] @ padded_h[i * q1:(i + 1) * q1]
    return out


def decimate(x: np.ndarray, q: int, fs: float, band_hz: float, flat_hz: float | None = None) -> np.ndarray:
    """Detrend x (samples, channels), low-pass it and keep every q-th sample. Returns (n_out, channels).

    Two stages when q allows (`stages`): a short B-spline FIR kept at every q1-th sample, which is FIRST_STAGE_DB
    down wherever content would fold into the analysis band (and costs a few operations per input sample); then
    one exact frequency-domain low-pass at the intermediate rate that also undoes the first stage's droop in the
    band: flat to `flat_hz` (default `band_hz`), cosine² to zero at `band_hz` and zero above, so nothing from
    above the band edge is left to alias, however strong (a shaker test's 5-2000 Hz response is 40-60 dB above
    the ambient modes). The filter is circular, so the segment's ends ring with what lies out of band:
    EDGE_CYCLES / (band_hz − flat_hz) seconds are dropped at each end. With q of `decimation_factor`, band_hz
    lies below the new Nyquist frequency. Output sample i is at input sample i·q (no delay).
    """
    flat = band_hz if flat_hz is None else min(flat_hz, band_hz)
    n = x.shape[0]
    n_out = n // q
    q1, q2 = stages(q)
    kernel, order = first_stage(q1, q2) if q1 > 1 else (np.ones(1), 0)
    fs1 = fs / q1
    k = scipy.fft.next_fast_len(n_out, real=True)
    m = k * q2
    f = np.arange(k // 2 + 1) * fs1 / m
    width = max(band_hz - flat, 1e-12)
    gain = np.where(f <= flat, 1.0, np.cos(0.5 * np.pi * np.clip((f - flat) / width, 0, 1)) ** 2) * (k / m)
    gain[f >= band_hz] = 0.0
    if q1 > 1:
        inband = f < band_hz
        gain[inband] /= _first_stage_gain(f[inband], fs, q1, order)
    edge = min(int(np.ceil(EDGE_CYCLES / width * fs / q)), n_out // 4) if flat < band_hz else 0
    if q1 > 1:  # all channels at once: the intermediate rate keeps the arrays small
        n1 = min(n_out * q2, -(-n // q1))  # first-stage samples covering the input
        y = np.array([_polyphase(x[:, c], kernel, q1, n1) for c in range(x.shape[1])])
        tt = np.linspace(-1.0, 1.0, n1)  # the FIR keeps a mean and a linear trend: removed at the lower rate
        y -= y.mean(axis=1, keepdims=True) + np.outer(y @ tt / max(float(tt @ tt), 1e-300), tt)
        spec = scipy.fft.rfft(y, n=m, axis=1)[:, : k // 2 + 1]
        return np.asarray(scipy.fft.irfft(spec * gain, n=k, axis=1)[:, edge:n_out - edge].T.copy())
    tt = np.linspace(-1.0, 1.0, n)
    tt2 = max(float(tt @ tt), 1e-300)
    out = np.empty((n_out - 2 * edge, x.shape[1]))
    for c in range(x.shape[1]):  # one channel at a time keeps the full-rate spectrum small
        row = x[:, c]
        row = row - row.mean() - ((row @ tt) / tt2) * tt
        spec = scipy.fft.rfft(row, n=m)[: k // 2 + 1]
        out[:, c] = scipy.fft.irfft(spec * gain, n=k)[edge:n_out - edge]
    return out


def _loo_residuals(cov: np.ndarray, h: np.ndarray,
                   sensors: list[int]) -> dict[int, tuple[float, float, np.ndarray, float]]:
    """Leave-one-sensor-out check from the in-band channel covariance `cov` (channels x channels).

    Fit q̈ to the other sensors and predict this one; per sensor: (residual ratio of its prediction, residual
    ratio of the others' own fit, per-axis gain of the measurement on the prediction, the prediction's residual
    power over what sensor noise alone would leave). Every sum of squares is trace(W cov Wᵀ) for a linear map W,
    so no pass over the samples is needed. A faulty sensor is the one whose removal leaves the rest consistent.

    The noise part: the others' own fit leaves their noise outside the 6 rigid-body directions, σ² per channel
    from its 3(n−1) − 6 degrees of freedom; noise alone leaves this sensor a residual of σ² (3 + ‖H_s H_o⁺‖²)
    (its own and the others' propagated through the fit). A sensor that sees little rigid-body motion (near the
    CG, say) has a large residual ratio from noise alone; that is no fault.
    """
    n_ch = cov.shape[0]
    out = {}
    for s in sensors:
        others = [c for o in sensors if o != s for c in range(3 * o, 3 * o + 3)]
        own = list(range(3 * s, 3 * s + 3))
        if observability(h[others])[0] < 6:
            continue
        fit_q = np.zeros((6, n_ch))
        fit_q[:, others] = np.linalg.pinv(h[others])
        sel_own = np.zeros((3, n_ch))
        sel_own[:, own] = np.eye(3)
        sel_oth = np.zeros((len(others), n_ch))
        sel_oth[:, others] = np.eye(len(others))
        pred = h[own] @ fit_q
        fit = h[others] @ fit_q

        def ss(w: np.ndarray) -> np.ndarray:
            return np.asarray(np.einsum("ij,jk,ik->i", w, cov, w))

        miss = ss(sel_own - pred).sum()
        ratio = float(np.sqrt(miss / max(ss(pred).sum(), 1e-300)))
        rest_ss = ss(sel_oth - fit).sum()
        rest = float(np.sqrt(rest_ss / max(ss(fit).sum(), 1e-300)))
        gain = np.einsum("ij,jk,ik->i", sel_own, cov, pred) / np.maximum(ss(pred), 1e-300)
        dof = len(others) - 6
        excess = float("nan")
        if dof > 0:
            noise = rest_ss / dof * (3.0 + float(np.sum(pred[:, others] ** 2)))
            excess = float(miss / max(noise, 1e-300))
        out[s] = (ratio, rest, gain, excess)
    return out


def _fit_residuals(cov: np.ndarray, h: np.ndarray, sensors: list[int]) -> dict[int, float]:
    """Per sensor, rms(measurement − rigid-body fit) / rms(fit), the fit using all `sensors` together."""
    cols = [c for s in sensors for c in range(3 * s, 3 * s + 3)]
    fit_q = np.zeros((6, cov.shape[0]))
    fit_q[:, cols] = np.linalg.pinv(h[cols])
    out = {}
    for s in sensors:
        own = np.zeros((3, cov.shape[0]))
        own[:, 3 * s:3 * s + 3] = np.eye(3)
        pred = h[3 * s:3 * s + 3] @ fit_q
        err = np.einsum("ij,jk,ik->", own - pred, cov, own - pred)
        out[s] = float(np.sqrt(err / max(np.einsum("ij,jk,ik->", pred, cov, pred), 1e-300)))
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
    xt = channel_major(data)  # fast reductions along channels, and safe to fill in place
    x = xt.T
    has_nan = bool(np.isnan(xt.sum()))
    sensor_nan = np.isnan(xt).reshape(n_s, 3, n).any(axis=1) if has_nan else np.zeros((n_s, n), bool)
    gap_frac = sensor_nan.mean(axis=1)
    # Rows where every sensor is missing are window gaps; only what a sensor misses alone counts against it.
    alone = (sensor_nan & ~sensor_nan.all(axis=0)).mean(axis=1)
    faults = channel_faults(xt, cfg, has_nan)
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
    xs = x if len(cols) == n_ch else xt[cols].T
    segments_idx, n_gaps, n_filled = fill_and_split(xs, round(cfg.max_fill_s * fs),
                                                    max(int(np.ceil(cfg.min_segment_s * fs)), 4 * q), has_nan)
    if n_filled:
        notes.append(f"filled {n_filled} samples ({n_filled / fs:.2f} s) in short gaps")
    flat = cfg.flat_fraction * band_hz
    dec = [decimate(xs[a:b], q, fs, band_hz, flat) for a, b in segments_idx] if cols else []
    residual: dict[int, float] = {}
    warn: dict[int, str] = {}
    if dec:
        cov = np.zeros((n_ch, n_ch))
        cov[np.ix_(cols, cols)] = sum(d.T @ d for d in dec)
        while True:
            res = _loo_residuals(cov, h_all, used)
            if not res:
                break
            residual.update({s: r for s, (r, _, _, _) in res.items()})
            # The culprit is predicted worst relative to how well the others then agree among themselves.
            culprit = max(res, key=lambda s: res[s][0] / max(res[s][1], 1e-12))
            ratio, rest, gain, excess = res[culprit]
            if ratio > cfg.residual_outlier_factor * rest and not excess <= cfg.residual_noise_factor:
                if ratio > cfg.residual_drop:
                    reasons[culprit] = _describe(ratio, gain)
                    used.remove(culprit)
                    continue
                if ratio > cfg.residual_warn:
                    warn[culprit] = _describe(ratio, gain)
            break
    cols_used = [c for s in used for c in range(3 * s, 3 * s + 3)]
    rank, cond = observability(h_all[cols_used])
    if dec and rank == 6:
        residual.update(_fit_residuals(cov, h_all, used))  # the kept sensors against their own joint fit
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
        segs = tuple(d[:, rows] @ pinv.T for d in dec)
        qq = np.concatenate(segs)
        exc = float(np.sqrt(np.mean(np.sum(qq[:, :3] ** 2, axis=1))))
    quality = DataQuality(channels=channels, n_samples=n, fs_hz=fs, analysis_fs_hz=fs_a, gaps=n_gaps,
                          excitation_rms=exc, observable=observable, condition_number=cond,
                          notes=tuple(notes + ([f"rejected: {rejected}"] if rejected else [])))
    return Prepared(segments=segs, fs=fs_a, scale=scale, quality=quality, rejected=rejected)
