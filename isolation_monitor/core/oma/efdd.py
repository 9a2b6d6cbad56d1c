"""Enhanced frequency-domain decomposition (EFDD): the cross-check estimator for SSI.

The output spectral matrix is decomposed frequency by frequency; around each SSI mode the singular vector
that best matches the SSI shape traces a single-degree-of-freedom bell, whose inverse transform is a decaying
correlation function: its zero crossings give the frequency and its logarithmic decrement the damping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from ..errors import ConfigError
from ..modal import mac_matrix


@dataclass(frozen=True)
class EfddConfig:
    """Where and how EFDD looks for a reference mode's bell."""

    resolution_hz: float = 0.01  # spectral line spacing wanted (shortened to fit the longest segment)
    mac_threshold: float = 0.8  # singular vectors this similar to the peak's (and the reference's) form the bell
    search_fraction: float = 0.03  # the peak is looked for within this fraction of the reference frequency
    span_factor: float = 1.3  # the spectrum is decomposed from the lowest reference / this to the highest x this

    def validate(self) -> None:
        """Raise ConfigError naming the first value that cannot work."""
        if not (self.resolution_hz > 0 and self.search_fraction > 0 and self.span_factor > 1):
            raise ConfigError("efdd: resolution_hz and search_fraction must be > 0 and span_factor > 1")
        if not 0 < self.mac_threshold <= 1:
            raise ConfigError(f"efdd.mac_threshold must be in (0, 1], got {self.mac_threshold}")


@dataclass(frozen=True)
class EfddMode:
    """An EFDD estimate near a reference mode."""

    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray  # (nch,) complex singular vector at the peak


def spectral_matrix(segments: tuple[np.ndarray, ...], fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """Welch estimate (Hann, 50 % overlap) of the one-sided output spectral matrix: f (nf,), G (nf, nch, nch)."""
    win = np.hanning(nperseg)
    step = nperseg // 2
    nf = nperseg // 2 + 1
    nch = segments[0].shape[1]
    g = np.zeros((nf, nch, nch), complex)
    frames = 0
    for y in segments:
        if y.shape[0] < nperseg:
            continue
        x = np.lib.stride_tricks.sliding_window_view(y, nperseg, axis=0)[::step] * win  # (frames, l, nperseg)
        spec = scipy.fft.rfft(x, axis=2).transpose(2, 1, 0)  # (nf, l, frames)
        g += spec @ np.conj(spec.transpose(0, 2, 1))
        frames += (y.shape[0] - nperseg) // step + 1
    g *= 2.0 / (fs * np.sum(win * win) * max(frames, 1))
    return np.arange(nf) * fs / nperseg, g


def _slope(v: np.ndarray) -> float:
    """Least-squares slope of v against 0, 1, 2, ..."""
    i = np.arange(v.size) - 0.5 * (v.size - 1)
    return float(i @ (v - v.mean()) / (i @ i))


def _decay(r: np.ndarray, fs: float) -> tuple[float, float]:
    """Natural frequency (Hz) and damping ratio from an SDOF correlation function r: zero crossings give the
    damped frequency and the logarithmic decrement of the extrema (from 0.9 down to 0.1 of r[0]) the damping."""
    r = r / r[0]
    ext = np.nonzero((np.abs(r[1:-1]) >= np.abs(r[:-2])) & (np.abs(r[1:-1]) > np.abs(r[2:])))[0] + 1
    amp = np.abs(r[ext])
    if ext.size == 0:
        return float("nan"), float("nan")
    below = np.nonzero(amp < 0.1)[0]
    stop = int(below[0]) if below.size else ext.size
    sel = np.arange(stop)[amp[:stop] < 0.9]
    if sel.size < 3:
        return float("nan"), float("nan")
    end = ext[sel[-1]]
    seg = r[: end + 1]
    cross = np.nonzero(np.sign(seg[:-1]) != np.sign(seg[1:]))[0]
    if cross.size < 2:
        return float("nan"), float("nan")
    tc = (cross + seg[cross] / (seg[cross] - seg[cross + 1])) / fs
    half = _slope(tc)
    fd = 1.0 / (2 * half)
    # Each extremum is half a period after the previous one: ln|r| falls by δ/2 per extremum.
    delta = -2.0 * _slope(np.log(amp[sel]))
    zeta = delta / np.sqrt(4 * np.pi**2 + delta**2)
    return fd / np.sqrt(max(1 - zeta * zeta, 1e-12)), float(zeta)


def efdd(segments: tuple[np.ndarray, ...], fs: float, references: list[tuple[float, np.ndarray]],
         cfg: EfddConfig = EfddConfig()) -> list[EfddMode | None]:
    """EFDD estimates near each reference (frequency Hz, shape); None where no bell could be traced."""
    mac_threshold = cfg.mac_threshold
    nperseg = int(2 ** np.ceil(np.log2(fs / cfg.resolution_hz)))
    longest = max(s.shape[0] for s in segments)
    nperseg = min(nperseg, int(2 ** np.floor(np.log2(max(longest // 4, 8)))))
    f, g = spectral_matrix(segments, fs, nperseg)
    lo = min(f0 for f0, _ in references) / cfg.span_factor
    hi = max(f0 for f0, _ in references) * cfg.span_factor
    keep = (f >= lo) & (f <= hi)  # the bells lie near the references: decompose only there
    f, g = f[keep], g[keep]
    sval, svec = np.linalg.eigh(g)  # ascending; Hermitian, so these are the singular values/vectors
    out: list[EfddMode | None] = []
    for f0, ref in references:
        window = np.nonzero(np.abs(f - f0) <= cfg.search_fraction * f0)[0]
        if window.size == 0:
            out.append(None)
            continue
        macs = mac_matrix(ref, svec.transpose(0, 2, 1).reshape(-1, svec.shape[1])).reshape(f.size, -1)
        pick = np.argmax(macs, axis=1)
        val = sval[np.arange(f.size), pick]
        vec = svec[np.arange(f.size), :, pick]
        k0 = int(window[np.argmax(val[window] * (macs[window, pick[window]] >= mac_threshold))])
        peak = vec[k0]
        similar = mac_matrix(peak, vec)[0] >= mac_threshold
        left = k0 - int(np.argmin(similar[k0::-1])) if not similar[: k0 + 1].all() else -1
        right = k0 + int(np.argmin(similar[k0:])) if not similar[k0:].all() else f.size
        bell = np.zeros(nperseg // 2 + 1)
        first = int(np.argmax(keep))
        bell[first + left + 1:first + right] = val[left + 1:right]
        r = scipy.fft.irfft(bell)[: nperseg // 2]
        fn, zeta = _decay(r, fs)
        out.append(EfddMode(fn, zeta, peak) if np.isfinite(fn) else None)
    return out
