"""Isolation effectiveness: predicted force transmissibility over the test band, and measured block-to-floor ratio.

Predicted: the total force the supports pass into the foundation per unit shaker force (model.force_transmissibility,
Eq. 11 in the frequency domain), per force direction, in dB, against `requirements.transmissibility_db` over
`requirements.test_band_hz`. Measured: the floor's acceleration relative to the block's, from Welch spectra of
the two records, in dB (negative = the floor moves less than the block = isolation): the paper's second
requirement, "isolation better than −20 dB at 1 m from the test system", read at floor sensors 1 m from the block.
A measured ratio judges the isolation only while the shaker runs; without it the floor and the block move with the
ambient ground and the ratio says nothing about the isolation of the test forces (reported, never graded).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.signal

from ...status_names import EFFECTIVENESS_STATUS_NAME, ISOLATION_STATUS_NAME
from ..errors import DataError
from ..model.facility import Requirements
from ..model.rigid_body import RigidBodyModel
from ..oma.shaker import RUNNING_TAG
from ..results import Level, MeasuredIsolation, Status, WindowResult

MAX_GAP_FRACTION = 0.05  # a channel missing more of a window than this is left out of the measured ratio
WINDOW_SEGMENT_S = 10.0  # Welch segments of a window's ratio: 0.1 Hz lines, and every part of the window counts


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


def shaker_ran(window: WindowResult) -> bool:
    """Whether the shaker ran during the window (the tag the drivers add from /shaker/running)."""
    return RUNNING_TAG in window.tags


def meets_requirement(window: WindowResult, requirement_db: float) -> bool | None:
    """Measured band ratio at or below the requirement, judged only for a shaker-on window (None otherwise)."""
    if window.isolation is None or not shaker_ran(window):
        return None
    return window.isolation.band_db <= requirement_db


def effectiveness_status(model: RigidBodyModel, latest: WindowResult | None, tested: WindowResult | None,
                         hardware_id: str, predicted: PredictedIsolation | None = None) -> Status:
    """The `isolation_monitor: isolation effectiveness` status: WARN when the latest shaker-on window (`tested`)
    measured a band ratio above the requirement, else OK, saying whether the ratio is from a test, ambient only
    (`latest` without the shaker) or not measured; predicted worst transmissibility in the values."""
    fac = model.facility
    req = fac.requirements.transmissibility_db
    pred = predicted_isolation(model) if predicted is None else predicted
    values = {"requirement (dB)": f"{req:g}", "predicted worst (dB)": f"{pred.worst_db:.1f}",
              "predicted worst at (Hz)": f"{pred.worst_frequency_hz:.3g}",
              "floor sensors": ", ".join(fac.floor_sensor_names) or "none"}
    if not fac.floor_sensors:
        return Status(EFFECTIVENESS_STATUS_NAME, Level.OK, f"not measured (no floor sensors configured); predicted "
                      f"worst {pred.worst_db:.1f} dB", hardware_id, values)
    level, parts = Level.OK, []
    if tested is not None and tested.isolation is not None:
        iso = tested.isolation
        ok = iso.band_db <= req
        values.update({"measured (dB)": f"{iso.band_db:.1f}", "measured band (Hz)": _band_text(iso.band_hz),
                       "measured window end (s)": f"{tested.end_s:.1f}"})
        level = Level.OK if ok else Level.WARN
        parts.append(f"shaker test: floor/block {iso.band_db:.1f} dB over {_band_text(iso.band_hz)} Hz, "
                     f"{'meets' if ok else 'misses'} {req:g} dB")
    if latest is not None and latest is not tested and latest.isolation is not None and not shaker_ran(latest):
        values["ambient (dB)"] = f"{latest.isolation.band_db:.1f}"
        parts.append(f"latest window ambient (shaker off): {latest.isolation.band_db:.1f} dB, not graded")
    if not parts:
        parts.append("not measured yet (no window with floor data)" if latest is None or latest.isolation is None
                     else "ambient only so far (shaker off): not graded")
    return Status(EFFECTIVENESS_STATUS_NAME, level, "; ".join(parts), hardware_id, values)


def with_effectiveness(statuses: Sequence[Status], status: Status) -> tuple[Status, ...]:
    """`statuses` with `status` as the effectiveness status (replacing an older one), just before the isolation
    status, which stays last."""
    rest = [s for s in statuses if s.name != EFFECTIVENESS_STATUS_NAME]
    if rest and rest[-1].name == ISOLATION_STATUS_NAME:
        return (*rest[:-1], status, rest[-1])
    return (*rest, status)


class EffectivenessTracker:
    """The effectiveness status over a stream of windows, for both drivers (analyze and the deviation_monitor):
    remembers the latest window and the latest shaker-on one with a measured isolation."""

    def __init__(self, model: RigidBodyModel) -> None:
        self.model = model
        self.predicted = predicted_isolation(model)
        self.latest: WindowResult | None = None
        self.tested: WindowResult | None = None

    def update(self, window: WindowResult) -> None:
        self.latest = window
        if window.isolation is not None and shaker_ran(window):
            self.tested = window

    def apply(self, statuses: Sequence[Status], hardware_id: str, stale: str | None = None) -> tuple[Status, ...]:
        """`statuses` with the current effectiveness status before the isolation status (`stale`: STALE, with the
        reason and the last message)."""
        st = effectiveness_status(self.model, self.latest, self.tested, hardware_id, self.predicted)
        if stale is not None:
            st = replace(st, level=Level.STALE, message=f"{stale}; last: {st.message}")
        return with_effectiveness(statuses, st)


def _band_text(band: tuple[float, float]) -> str:
    return f"{band[0]:g}-{band[1]:g}"


def effectiveness_summary(model: RigidBodyModel, windows: Sequence[WindowResult]) -> dict:
    """The `analyze --json` "effectiveness" entry: predicted (from predicted_isolation), and measured per window
    (tagged with the shaker state) with a summary; `meets_requirement` only from shaker-on windows (None
    without any)."""
    fac = model.facility
    req = fac.requirements.transmissibility_db
    out: dict = {"requirement_db": req, "predicted": predicted_isolation(model).to_dict(),
                 "floor_sensors": list(fac.floor_sensor_names), "measured": None}
    if not fac.floor_sensors:
        return out
    rows, tested, ambient = [], [], []
    for w in windows:
        if w.isolation is None:
            rows.append({"start_s": w.start_s, "end_s": w.end_s, "shaker": _state(w), "band_db": None,
                         "meets_requirement": None})
            continue
        (tested if shaker_ran(w) else ambient).append(w.isolation.band_db)
        rows.append({"start_s": w.start_s, "end_s": w.end_s, "shaker": _state(w), **w.isolation.to_dict(),
                     "meets_requirement": meets_requirement(w, req)})
    summary = {"windows_measured": len(tested) + len(ambient), "shaker_windows": len(tested),
               "ambient_windows": len(ambient), "shaker_band_db_median": _median(tested),
               "shaker_band_db_worst": round(max(tested), 2) if tested else None,
               "ambient_band_db_median": _median(ambient),
               "meets_requirement": (max(tested) <= req) if tested else None}
    out["measured"] = {"windows": rows, "summary": summary}
    return out


def _state(w: WindowResult) -> str:
    return "running" if shaker_ran(w) else "ambient"


def _median(values: Sequence[float]) -> float | None:
    return round(float(np.median(values)), 2) if values else None
