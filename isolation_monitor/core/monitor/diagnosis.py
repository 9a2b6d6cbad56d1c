"""What a diagnosis says: the localised changes, the sensors accused, and the `Diagnosis` itself (its JSON form)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..results import Level


@dataclass(frozen=True)
class SupportChange:
    """One localised change: a support's stiffness (%), a bridge's stiffness (% of the total along the axis) or
    a payload's mass (% of the total); `equivalent` lists places the data cannot tell apart from `name`."""

    name: str
    axis: str
    change_pct: float
    interval_pct: tuple[float, float]
    probability: float
    family: str = "support"
    equivalent: tuple[str, ...] = ()
    location: tuple[float, float, float] | None = None
    # The leading hypothesis only: the other hypotheses the data cannot tell from it ("S13 z": the stated
    # hypothesis is "this or those"), and the probability of that set (NaN: not the leading hypothesis)
    alternatives: tuple[str, ...] = ()
    set_probability: float = float("nan")

    @property
    def stated_probability(self) -> float:
        """The probability the diagnosis states for this change: its set's when it leads, else its own."""
        return self.set_probability if np.isfinite(self.set_probability) else self.probability

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "axis": self.axis, "change_pct": round(self.change_pct, 3),
                               "interval_pct": [round(self.interval_pct[0], 3), round(self.interval_pct[1], 3)],
                               "probability": round(self.probability, 4), "equivalent": list(self.equivalent)}
        if self.location is not None:
            out["location_m"] = [round(x, 3) for x in self.location]
        if self.alternatives:
            out["alternatives"] = list(self.alternatives)
        if np.isfinite(self.set_probability):
            out["set_probability"] = round(self.set_probability, 4)
        return out


@dataclass(frozen=True)
class SuspectSensor:
    """A sensor the data-quality facts accuse."""

    name: str
    reason: str
    excluded: bool

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "reason": self.reason, "excluded": self.excluded}


@dataclass(frozen=True)
class Diagnosis:
    """What changed, where, how sure; `to_dict()` is the `"diagnosis"` object of `analyze --json`."""

    kind: str  # "none" | "support" | "bridge" | "payload" | "sensor" | "model" (the model does not fit, model_fit.py)
    level: Level
    message: str
    time_s: float
    supports: tuple[SupportChange, ...] = ()
    residual: float = float("nan")  # χ²/dof of the best updated model
    null_residual: float = float("nan")  # χ²/dof of the unchanged model
    sensors: tuple[SuspectSensor, ...] = ()
    payload: SupportChange | None = None
    isolation_ok: bool = True
    frequency_limit_ok: bool = True
    max_frequency_hz: float = float("nan")
    reference: str = "model"
    n_windows: int = 0
    deviation_pct: tuple[float, ...] = ()  # per reference mode, this window against the reference (NaN unseen)
    z: tuple[float, ...] = ()
    alarm: tuple[bool, ...] = ()
    transmissibility_worst_db: float = float("nan")  # predicted worst force transmissibility of the updated model
    since_s: float = float("nan")  # end of the first window combined (the estimated change point lies in that
    # window): "since when" the diagnosed change holds; NaN for no change or a sensor fault
    coherent: bool = False  # the newest window alone shows the stated change far beyond the noise in several modes
    # (`Diagnoser._localise`): the verdict needs no overlapping window to confirm it (service._confirm_diagnosis)

    @property
    def probability(self) -> float:
        """The stated probability of the leading hypothesis (NaN when nothing structural is diagnosed)."""
        top = self.supports[0] if self.supports else self.payload
        return top.stated_probability if top is not None and self.kind in ("support", "bridge", "payload") \
            else float("nan")

    def to_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return round(float(x), 4) if np.isfinite(x) else None

        return {
            "kind": self.kind, "level": self.level.name, "message": self.message, "time_s": self.time_s,
            "supports": [s.to_dict() for s in self.supports],
            "residual": num(self.residual), "null_residual": num(self.null_residual),
            "sensors": [s.to_dict() for s in self.sensors],
            "payload": self.payload.to_dict() if self.payload else None,
            "isolation_ok": self.isolation_ok, "frequency_limit_ok": self.frequency_limit_ok,
            "max_frequency_hz": num(self.max_frequency_hz), "reference": self.reference, "windows": self.n_windows,
            "transmissibility_worst_db": num(self.transmissibility_worst_db), "since_s": num(self.since_s),
            "coherent": self.coherent,
            "modes": [{"index": i + 1, "deviation_pct": num(d), "z": num(z), "alarm": bool(a)}
                      for i, (d, z, a) in enumerate(zip(self.deviation_pct, self.z, self.alarm, strict=True))],
        }
