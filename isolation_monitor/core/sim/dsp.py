"""Signal-processing pieces of the simulator: anti-alias FIR, excitation band filters, modal recursions."""

from __future__ import annotations

import math

import numpy as np
import scipy.signal

from ..errors import ConfigError


def design_anti_alias(fs: float, oversample: int) -> np.ndarray:
    """Linear-phase low-pass at the internal rate: flat (±0.1 %) to 0.4·fs, ≥ 60 dB down from 0.5·fs."""
    if oversample == 1:
        return np.ones(1)
    n = math.ceil(36 * oversample) | 1
    return np.asarray(scipy.signal.firwin(n, 0.45 * fs, fs=fs * oversample, window=("kaiser", 5.65)))


# A band filter with its state: second-order sections (k, 6) and the per-channel state (k, 2, channels).
Filter = tuple[np.ndarray, np.ndarray]


def band_filter(band: tuple[float, float] | None, fs_int: float, n_channels: int,
                low_order: int = 0) -> Filter | None:
    """Second-order Butterworth band-pass (or low-pass when band[0] == 0) at the internal rate, as SOS, with
    zero initial state per channel; None for white input or a band reaching beyond the internal Nyquist.
    `low_order` > 0: a high-pass of that order at band[0] followed by a second-order low-pass at band[1]."""
    if band is None:
        return None
    lo, hi = band
    nyq = 0.5 * fs_int
    hi = min(hi, 0.9 * nyq)
    if lo <= 0:
        sos = scipy.signal.butter(2, hi, btype="lowpass", fs=fs_int, output="sos")
    elif lo >= hi:
        raise ConfigError(f"excitation band {band} lies above the internal Nyquist frequency {nyq:g} Hz")
    elif low_order:
        sos = np.vstack([scipy.signal.butter(low_order, lo, btype="highpass", fs=fs_int, output="sos"),
                         scipy.signal.butter(2, hi, btype="lowpass", fs=fs_int, output="sos")])
    else:
        sos = scipy.signal.butter(2, (lo, hi), btype="bandpass", fs=fs_int, output="sos")
    return sos, np.zeros((sos.shape[0], 2, n_channels))


def tall(x: np.ndarray, m: np.ndarray) -> np.ndarray:
    """x @ m.T for a tall x (n, k) and a small m (j, k), single-threaded."""
    return np.asarray(np.einsum("nk,jk->nj", x, m))


def recursions(mu: np.ndarray, drive: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Modal recursions z[i+1] = mu z[i] + drive[i] (one column per mode) from `state` (updated in place to the
    state after the last step); returns the state seen by each step, z[0] = the state on entry."""
    z = np.empty_like(drive)
    for k, m in enumerate(mu):
        s, _ = scipy.signal.lfilter([1.0], [1.0, -m], drive[:, k], zi=[m * state[k]])
        z[0, k] = state[k]
        z[1:, k] = s[:-1]
        state[k] = s[-1]
    return z
