"""Isolation effectiveness: predicted force transmissibility over the test band, and measured block-to-floor ratio.

Predicted: the total force the supports pass into the foundation per unit shaker force (model.force_transmissibility,
Eq. 11 in the frequency domain), per force direction, in dB, against `requirements.transmissibility_db` over
`requirements.test_band_hz`. Measured: the floor's acceleration relative to the block's, from Welch spectra of
the two records, in dB (negative = the floor moves less than the block = isolation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from .errors import DataError
from .model import RigidBodyModel


@dataclass(frozen=True)
class PredictedIsolation:
    """Force transmissibility |F_foundation| / |F_shaker| (dB) per frequency and force direction x, y, z."""

    frequency_hz: np.ndarray
    transmissibility_db: np.ndarray  # (n_f, 3)
    requirement_db: float
    band_hz: tuple[float, float]

    @property
    def worst_db(self) -> float:
        return float(self.transmissibility_db.max())

    @property
    def worst_frequency_hz(self) -> float:
        return float(self.frequency_hz[np.argmax(self.transmissibility_db.max(axis=1))])

    @property
    def meets_requirement(self) -> bool:
        return self.worst_db <= self.requirement_db

    @property
    def met_above_hz(self) -> float:
        """Lowest frequency of the band above which every direction meets the requirement (NaN: never)."""
        bad = np.nonzero(self.transmissibility_db.max(axis=1) > self.requirement_db)[0]
        if bad.size == 0:
            return float(self.frequency_hz[0])
        return float(self.frequency_hz[bad[-1] + 1]) if bad[-1] + 1 < self.frequency_hz.size else float("nan")

    def to_dict(self) -> dict:
        return {"requirement_db": self.requirement_db, "band_hz": list(self.band_hz),
                "worst_db": round(self.worst_db, 2), "worst_frequency_hz": round(self.worst_frequency_hz, 3),
                "meets_requirement": self.meets_requirement,
                "met_above_hz": None if np.isnan(self.met_above_hz) else round(self.met_above_hz, 3)}


def shaker_point(model: RigidBodyModel) -> np.ndarray:
    """Where the test force acts: the body named 'shaker' if there is one, else the combined CG."""
    for b in model.facility.bodies:
        if "shaker" in b.name.lower():
            return b.center.copy()
    return model.mass_properties.cg.copy()


def predicted_isolation(model: RigidBodyModel, point: np.ndarray | None = None, n_points: int = 400,
                        ) -> PredictedIsolation:
    """Force transmissibility over the facility's test band (log-spaced), force applied at `point`.

    Each direction's value is the norm of the foundation force vector per unit force along that direction.
    """
    req = model.facility.requirements
    lo, hi = req.test_band_hz
    f = np.geomspace(lo, hi, n_points)
    fr = model.force_transmissibility(f, shaker_point(model) if point is None else np.asarray(point, float))
    mag = np.linalg.norm(np.abs(fr.response), axis=1)  # (n_f, 3 inputs): |foundation force| per unit input
    return PredictedIsolation(f, 20 * np.log10(np.maximum(mag, 1e-300)), req.transmissibility_db,
                              (float(lo), float(hi)))


@dataclass(frozen=True)
class MeasuredIsolation:
    """Floor-to-block acceleration ratio from data, per frequency (dB) and its power average over a band."""

    frequency_hz: np.ndarray
    ratio_db: np.ndarray  # (n_f,)
    band_hz: tuple[float, float]
    band_db: float

    def to_dict(self) -> dict:
        return {"band_hz": list(self.band_hz), "band_db": round(self.band_db, 2)}


def measured_isolation(block: np.ndarray, floor: np.ndarray, fs: float, band_hz: tuple[float, float] | None = None,
                       segment_s: float | None = None) -> MeasuredIsolation:
    """Ratio (dB) of floor to block acceleration from records (samples, channels) sampled at `fs`.

    Spectra are Welch PSDs summed over channels (so any number of axes or sensors per side works); the band value
    is 10 log10 of the ratio of the powers integrated over `band_hz` (default: 5 Hz to 0.4 fs).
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
    f, pb = scipy.signal.welch(block, fs=fs, nperseg=nper, axis=0, detrend="linear")
    _, pf = scipy.signal.welch(floor, fs=fs, nperseg=nper, axis=0, detrend="linear")
    pb, pf = pb.sum(axis=1), pf.sum(axis=1)
    tiny = 1e-300
    ratio = 10 * np.log10(np.maximum(pf, tiny) / np.maximum(pb, tiny))
    sel = (f >= lo) & (f <= hi)
    if not np.any(sel):
        raise DataError(f"band {lo}-{hi} Hz holds no spectral line at this resolution; use longer records")
    band = 10 * np.log10(max(pf[sel].sum(), tiny) / max(pb[sel].sum(), tiny))
    return MeasuredIsolation(f, ratio, (float(lo), float(hi)), float(band))


def predicted_floor_ratio(model: RigidBodyModel, frequency_hz: np.ndarray, direction: np.ndarray | None = None,
                          point: np.ndarray | None = None) -> np.ndarray:
    """Floor-to-block acceleration ratio (dB) the model predicts for a shaker force along `direction` (default
    vertical) at `point` (default: shaker_point), what `measured_isolation(..., average=True)` measures with the
    ground still: mean over sensors of |a|² on the floor over the same on the block sensors. The floor responds
    through `facility.foundation` (its accelerance times the force the supports transmit); DataError without one.
    """
    fac = model.facility
    if fac.foundation is None:
        raise DataError(f"{fac.name}: no foundation in the facility, so the model predicts no floor motion "
                        f"(the floor is rigid ground)")
    if not fac.sensors:
        raise DataError(f"{fac.name}: no block sensors")
    f = np.atleast_1d(np.asarray(frequency_hz, float))
    d = np.array([0.0, 0.0, 1.0]) if direction is None else np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    at = shaker_point(model) if point is None else np.asarray(point, float)
    floor = fac.foundation.accelerance(f) * (model.force_transmissibility(f, at).response @ d)
    block = np.mean([np.sum(np.abs(model.accelerance(f, at, s.position).response @ d) ** 2, axis=1)
                     for s in fac.sensors], axis=0)
    return 10 * np.log10(np.sum(np.abs(floor) ** 2, axis=1) / np.maximum(block, 1e-300))
