"""The measured isolation of a window: floor-to-block acceleration ratio from the floor and block sensors' rows.

Identification measures it for each window (`ModalPipeline`), the effectiveness status grades it
(core/monitor/effectiveness.py); docs/floor.md explains the ratio and its band.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.signal

from ..errors import DataError
from ..model.facility import Requirements
from ..results import MeasuredIsolation

MAX_GAP_FRACTION = 0.05  # a channel missing more of a window than this is left out of the measured ratio
WINDOW_SEGMENT_S = 10.0  # Welch segments of a window's ratio: 0.1 Hz lines, and every part of the window counts


def measured_isolation(block: np.ndarray, floor: np.ndarray, fs: float, band_hz: tuple[float, float] | None = None,
                       segment_s: float | None = None, *, average: bool = False) -> MeasuredIsolation:
    """Ratio (dB) of floor to block acceleration from records (samples, channels) sampled at `fs`.

    Spectra are Welch PSDs summed over channels (so any number of axes or sensors per side works), or with
    `average` the mean over channels (so 4 block and 2 floor sensors compare like for like); the band value is
    10 log10 of the ratio of the powers integrated over `band_hz` (default: 5 Hz to 0.4 fs).
    """
    block = np.atleast_2d(np.asarray(block, float).T).T
    floor = np.atleast_2d(np.asarray(floor, float).T).T
    if fs <= 0 or not np.isfinite(fs):
        raise DataError(f"sampling rate must be positive, got {fs}")
    if block.shape[0] != floor.shape[0]:
        raise DataError(f"block and floor records differ in length ({block.shape[0]} vs {floor.shape[0]} samples)")
    if not (np.all(np.isfinite(block)) and np.all(np.isfinite(floor))):
        raise DataError("block or floor record contains NaN or inf; fill or cut gaps first")
    nper = int(min(block.shape[0], round((segment_s or max(4.0, 2048 / fs)) * fs)))
    if nper < 16:
        raise DataError(f"records too short for a spectrum ({block.shape[0]} samples)")
    lo, hi = band_hz if band_hz is not None else (5.0, 0.4 * fs)
    if not 0 <= lo < hi <= fs / 2:
        raise DataError(f"band {lo}-{hi} Hz must lie within 0-{fs / 2} Hz (half the sampling rate)")
    # Mean removed per segment: scipy's per-segment linear detrend costs 30x more (2.6 s vs 0.07 s for a 600 s
    # window of 12 channels at 200 Hz), and a residual trend leaks only into the lowest lines, far below the band.
    f, pb = scipy.signal.welch(block, fs=fs, nperseg=nper, axis=0, detrend="constant")
    _, pf = scipy.signal.welch(floor, fs=fs, nperseg=nper, axis=0, detrend="constant")
    pb, pf = (pb.mean(axis=1), pf.mean(axis=1)) if average else (pb.sum(axis=1), pf.sum(axis=1))
    tiny = 1e-300
    ratio = 10 * np.log10(np.maximum(pf, tiny) / np.maximum(pb, tiny))
    sel = (f >= lo) & (f <= hi)
    if not np.any(sel):
        raise DataError(f"band {lo}-{hi} Hz holds no spectral line at this resolution; use longer records")
    band = 10 * np.log10(max(pf[sel].sum(), tiny) / max(pb[sel].sum(), tiny))
    return MeasuredIsolation(f, ratio, (float(lo), float(hi)), float(band))


def isolation_band(requirements: Requirements, fs: float) -> tuple[float, float] | None:
    """The part of `requirements.test_band_hz` a record at `fs` can measure (up to 0.4 fs, below the sensors'
    anti-alias roll-off); None when none of it can."""
    lo, hi = requirements.test_band_hz
    hi = min(hi, 0.4 * fs)
    return (float(lo), float(hi)) if lo < hi else None


def _usable(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns missing at most MAX_GAP_FRACTION of their samples, gaps filled by linear interpolation, and the
    mask of the columns kept."""
    finite = np.isfinite(x)
    keep = finite.mean(axis=0) >= 1.0 - MAX_GAP_FRACTION
    out = x[:, keep].copy()
    idx = np.arange(x.shape[0])
    for c, ok in enumerate(finite[:, keep].T):
        if not ok.all():
            out[:, c] = np.interp(idx, idx[ok], out[ok, c])
    return out, keep


def window_isolation(block: np.ndarray, floor: np.ndarray, fs: float, band_hz: tuple[float, float] | None,
                     block_names: Sequence[str], floor_names: Sequence[str],
                     block_used: Sequence[bool] | None = None) -> MeasuredIsolation | None:
    """The measured ratio of one analysis window: block (n, 3·n_block) and floor (n, 3·n_floor) rows with NaN where
    samples are missing; sensors with more than 5 % missing, and block sensors the identification did not use
    (`block_used`, e.g. dead or flipped), are left out. Mean over channels per side, 10 s Welch segments (so a
    shaker test in the last part of a window counts whatever fs). None when not measurable."""
    if band_hz is None or block.shape[0] < 16:
        return None
    used = np.ones(len(block_names), bool) if block_used is None else np.asarray(block_used, bool)
    if used.any():
        block = block[:, np.repeat(used, 3)]
        block_names = [n for n, u in zip(block_names, used, strict=True) if u]
    b, kb = _usable(block)
    f, kf = _usable(floor)
    if not b.shape[1] or not f.shape[1]:
        return None
    names_b = tuple(n for i, n in enumerate(block_names) if kb[3 * i:3 * i + 3].any())
    names_f = tuple(n for i, n in enumerate(floor_names) if kf[3 * i:3 * i + 3].any())
    try:
        m = measured_isolation(b, f, fs, band_hz, segment_s=min(WINDOW_SEGMENT_S, b.shape[0] / (2 * fs)), average=True)
    except DataError:
        return None
    return MeasuredIsolation(m.frequency_hz, m.ratio_db, m.band_hz, m.band_db, names_b, names_f)
