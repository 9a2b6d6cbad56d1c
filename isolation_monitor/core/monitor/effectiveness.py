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
from typing import Any

import numpy as np

from ...status_names import EFFECTIVENESS_STATUS_NAME, ISOLATION_STATUS_NAME
from ..errors import DataError
from ..model.rigid_body import RigidBodyModel
from ..oma.shaker import RUNNING_TAG
from ..results import Level, Status, WindowResult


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

    def to_dict(self) -> dict[str, Any]:
        return {"requirement_db": self.requirement_db, "band_hz": list(self.band_hz),
                "worst_db": round(self.worst_db, 2), "worst_frequency_hz": round(self.worst_frequency_hz, 3),
                "meets_requirement": self.meets_requirement,
                "met_above_hz": None if np.isnan(self.met_above_hz) else round(self.met_above_hz, 3)}


def shaker_point(model: RigidBodyModel) -> np.ndarray:
    """Where the test force acts: the body named 'shaker' if there is one, else the combined CG."""
    for b in model.facility.bodies:
        if "shaker" in b.name.lower():
            return np.asarray(b.center.copy())
    return np.asarray(model.mass_properties.cg.copy())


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


def predicted_floor_ratio(model: RigidBodyModel, frequency_hz: np.ndarray, direction: np.ndarray | None = None,
                          point: np.ndarray | None = None) -> np.ndarray:
    """Floor-to-block acceleration ratio (dB) the model predicts for a shaker force along `direction` (default
    vertical) at `point` (default: shaker_point), what `oma.isolation.measured_isolation(..., average=True)`
    measures with the ground still: mean over sensors of |a|² on the floor over the same on the block sensors. The
    floor responds through `facility.foundation` (its accelerance times the force the supports transmit);
    DataError without one.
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
    return np.asarray(10 * np.log10(np.sum(np.abs(floor) ** 2, axis=1) / np.maximum(block, 1e-300)))


def shaker_ran(window: WindowResult) -> bool:
    """Whether the shaker ran during the window (the tag the drivers add from /shaker/running)."""
    return RUNNING_TAG in window.tags


def meets_requirement(window: WindowResult, requirement_db: float) -> bool | None:
    """Measured band ratio at or below the requirement, judged only for a shaker-on window (None otherwise)."""
    if window.isolation is None or not shaker_ran(window):
        return None
    return window.isolation.band_db <= requirement_db


def db_text(value_db: float) -> str:
    """A level in dB as every output writes it (one decimal, from the value rounded as in `to_dict`), so the
    status, `analyze` and `isolation-monitor model` show the same figure."""
    return f"{round(value_db, 2):.1f}"


def effectiveness_status(model: RigidBodyModel, latest: WindowResult | None, tested: WindowResult | None,
                         hardware_id: str, predicted: PredictedIsolation | None = None) -> Status:
    """The `deviation_monitor: isolation effectiveness` status: WARN when the latest shaker-on window (`tested`)
    measured a band ratio above the requirement, else OK, saying whether the ratio is from a test, ambient only
    (`latest` without the shaker) or not measured; predicted worst transmissibility in the values."""
    fac = model.facility
    req = fac.requirements.transmissibility_db
    pred = predicted_isolation(model) if predicted is None else predicted
    values = {"requirement (dB)": f"{req:g}", "predicted worst (dB)": db_text(pred.worst_db),
              "predicted worst at (Hz)": f"{pred.worst_frequency_hz:.3g}",
              "floor sensors": ", ".join(fac.floor_sensor_names) or "none"}
    if not fac.floor_sensors:
        verdict = "OK" if pred.meets_requirement else "NOT MET"
        return Status(EFFECTIVENESS_STATUS_NAME, Level.OK, f"not measured (no floor sensors configured); the model "
                      f"predicts worst {db_text(pred.worst_db)} dB against {req:g} dB: {verdict}", hardware_id,
                      values)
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


def effectiveness_summary(model: RigidBodyModel, windows: Sequence[WindowResult]) -> dict[str, Any]:
    """The `analyze --json` "effectiveness" entry: predicted (from predicted_isolation), and measured per window
    (tagged with the shaker state) with a summary; `meets_requirement` only from shaker-on windows (None
    without any)."""
    fac = model.facility
    req = fac.requirements.transmissibility_db
    out: dict[str, Any] = {"requirement_db": req, "predicted": predicted_isolation(model).to_dict(),
                           "floor_sensors": list(fac.floor_sensor_names), "measured": None}
    if not fac.floor_sensors:
        return out
    rows: list[dict[str, Any]] = []
    tested: list[float] = []
    ambient: list[float] = []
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
