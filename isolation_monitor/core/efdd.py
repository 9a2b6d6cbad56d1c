"""Enhanced frequency-domain decomposition (EFDD): the cross-check estimator for SSI.

The output spectral matrix is decomposed frequency by frequency; around each SSI mode the singular vector
that best matches the SSI shape traces a single-degree-of-freedom bell, whose inverse transform is a decaying
correlation function: its zero crossings give the frequency and its logarithmic decrement the damping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from .ssi import mac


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
        idx = np.arange(0, y.shape[0] - nperseg + 1, step)
        x = np.stack([y[i:i + nperseg] for i in idx]) * win[None, :, None]
        spec = scipy.fft.rfft(x, axis=1)
        g += np.einsum("kfi,kfj->fij", spec, np.conj(spec))
        frames += len(idx)
    g *= 2.0 / (fs * np.sum(win * win) * max(frames, 1))
    return np.arange(nf) * fs / nperseg, g


def _decay(r: np.ndarray, fs: float) -> tuple[float, float]:
    """Damped frequency (Hz) and damping ratio from a normalised correlation function r (zero crossings and
    the logarithmic decrement of the peaks between 0.95 and 0.2 of r[0])."""
    r = r / r[0]
    below = np.nonzero(np.abs(r) < 0.2)[0]
    end = int(below[0]) if below.size else r.size
    end = max(end, int(np.argmax(r < 0)) * 4)  # keep at least a few cycles
    seg = r[: min(end, r.size)]
    cross = np.nonzero(np.sign(seg[:-1]) != np.sign(seg[1:]))[0]
    if cross.size < 3:
        return float("nan"), float("nan")
    tc = (cross + seg[cross] / (seg[cross] - seg[cross + 1])) / fs
    half = np.polyfit(np.arange(tc.size), tc, 1)[0]
    fd = 1.0 / (2 * half)
    peaks = np.nonzero((seg[1:-1] > seg[:-2]) & (seg[1:-1] >= seg[2:]) & (seg[1:-1] > 0))[0] + 1
    peaks = peaks[(seg[peaks] < 0.95) & (seg[peaks] > 0.2)]
    if peaks.size < 2:
        return fd, float("nan")
    delta = -np.polyfit(np.arange(peaks.size), np.log(seg[peaks]), 1)[0]
    zeta = delta / np.sqrt(4 * np.pi**2 + delta**2)
    return fd / np.sqrt(max(1 - zeta * zeta, 1e-12)), float(zeta)


def efdd(segments: tuple[np.ndarray, ...], fs: float, references: list[tuple[float, np.ndarray]],
         resolution_hz: float = 0.01, mac_threshold: float = 0.8) -> list[EfddMode | None]:
    """EFDD estimates near each reference (frequency Hz, shape); None where no bell could be traced."""
    nperseg = int(2 ** np.ceil(np.log2(fs / resolution_hz)))
    longest = max(s.shape[0] for s in segments)
    nperseg = min(nperseg, int(2 ** np.floor(np.log2(max(longest // 4, 8)))))
    f, g = spectral_matrix(segments, fs, nperseg)
    sval, svec = np.linalg.eigh(g)  # ascending; Hermitian, so these are the singular values/vectors
    out: list[EfddMode | None] = []
    for f0, ref in references:
        window = np.nonzero(np.abs(f - f0) <= 0.03 * f0)[0]
        if window.size == 0:
            out.append(None)
            continue
        macs = np.abs(np.einsum("i,kij->kj", np.conj(ref), svec)) ** 2
        macs /= np.sum(np.abs(ref) ** 2)
        pick = np.argmax(macs, axis=1)
        val = sval[np.arange(f.size), pick]
        vec = svec[np.arange(f.size), :, pick]
        k0 = int(window[np.argmax(val[window] * (macs[window, pick[window]] >= mac_threshold))])
        peak = vec[k0]
        bell = np.zeros(f.size)
        for step in (1, -1):
            k = k0
            while 0 <= k < f.size and mac(peak[None], vec[k][None])[0, 0] >= mac_threshold:
                bell[k] = val[k]
                k += step
        r = scipy.fft.irfft(bell)[: nperseg // 2]
        fn, zeta = _decay(r, fs)
        out.append(EfddMode(fn, zeta, peak) if np.isfinite(fn) else None)
    return out
