"""The window JSON schema (docs/schema.md), defined once: the `/isolation_monitor/window` message, the history's
rows, and each window of `analyze --json` are documents of this schema, written and read only here.

A document holds the identification part (times, tags, modes with uncertainties and shapes, data quality, the
measured isolation) and, once graded, the grading part (per-mode pairing, the statuses, isolation_ok, the
diagnosis). Floats are written exactly (JSON round-trips a double); NaN and infinities become null and read back
as NaN. `schema_version` says which version wrote it; documents without it are version 1, whose keys version 2
kept.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from ..core.errors import DataError
from ..core.monitor.assess import Assessment
from ..core.monitor.diagnosis import Diagnosis
from ..core.results import (
    ChannelQuality,
    DataQuality,
    IdentifiedMode,
    MeasuredIsolation,
    Status,
    UnresolvedModes,
    WindowResult,
)

SCHEMA_VERSION = 2


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def _float(x: float | None) -> float:
    return float("nan") if x is None else float(x)


def status_to_dict(s: Status) -> dict[str, Any]:
    """One status as JSON: name, level name, message, hardware_id, values."""
    return {"name": s.name, "level": s.level.name, "message": s.message, "hardware_id": s.hardware_id,
            "values": dict(s.values)}


def window_to_dict(window: WindowResult, sensor_map: np.ndarray | None = None, *,
                   spectrum: bool = False) -> dict[str, Any]:
    """The identification part of a window document. With `sensor_map` (3·n_sensors, 6) each mode carries its
    shape at the sensors (`sensor_shape`), with `spectrum` the measured isolation its in-band lines; `isolation`
    is absent without floor data. Stabilisation data are not part of the schema."""
    q = window.quality
    modes = []
    for m in window.modes:
        shape = np.real(m.shape)
        mode = {"frequency_hz": _num(m.frequency_hz), "frequency_std_hz": _num(m.frequency_std_hz),
                "damping_ratio": _num(m.damping_ratio), "damping_std": _num(m.damping_std), "mpc": _num(m.mpc),
                "shape": [float(x) for x in shape]}
        if sensor_map is not None:
            mode["sensor_shape"] = [float(x) for x in sensor_map @ shape]
        modes.append(mode)
    doc: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION, "start_s": float(window.start_s), "end_s": float(window.end_s),
        "step_s": None if window.step_s is None else float(window.step_s), "pipeline_id": window.pipeline_id,
        "tags": list(window.tags),
        "harmonics_hz": [float(h) for h in window.harmonics_hz], "modes": modes,
        "quality": {
            "channels": [{"sensor": c.sensor, "used": c.used, "reason": c.reason,
                          "residual_ratio": _num(c.residual_ratio), "gap_fraction": float(c.gap_fraction)}
                         for c in q.channels],
            "n_samples": int(q.n_samples), "fs_hz": _num(q.fs_hz), "analysis_fs_hz": _num(q.analysis_fs_hz),
            "gaps": int(q.gaps), "excitation_rms": _num(q.excitation_rms), "observable": bool(q.observable),
            "condition_number": _num(q.condition_number), "notes": list(q.notes),
            "dropped": [{"sensor": sensor, "reason": reason, "samples": int(n)} for sensor, reason, n in q.dropped],
        },
    }
    if window.unresolved:
        doc["unresolved"] = [{"modes": list(u.modes), "frequency_hz": [float(x) for x in u.frequency_hz],
                              "identified": int(u.identified), "reason": u.reason,
                              "window_needed_s": _num(u.window_needed_s)} for u in window.unresolved]
    if window.isolation is not None:
        doc["isolation"] = window.isolation.to_dict(spectrum=spectrum)
    return doc


def window_from_dict(doc: dict[str, Any]) -> tuple[WindowResult, np.ndarray | None]:
    """The window of a document (any version up to SCHEMA_VERSION) and its (n_modes, 3·n_sensors) shapes at the
    sensors (None when the document has none); DataError on anything that is not a window document."""
    try:
        version = int(doc.get("schema_version", 1))
        if version > SCHEMA_VERSION:
            raise DataError(f"window document of schema version {version}; this version reads up to "
                            f"{SCHEMA_VERSION} (upgrade isolation_monitor)")
        q = doc["quality"]
        channels = tuple(ChannelQuality(sensor=str(c["sensor"]), used=bool(c["used"]), reason=c.get("reason", ""),
                                        residual_ratio=_float(c.get("residual_ratio")),
                                        gap_fraction=float(c.get("gap_fraction", 0.0))) for c in q["channels"])
        quality = DataQuality(channels=channels, n_samples=int(q["n_samples"]), fs_hz=_float(q.get("fs_hz")),
                              analysis_fs_hz=_float(q.get("analysis_fs_hz")), gaps=int(q.get("gaps", 0)),
                              excitation_rms=_float(q.get("excitation_rms")), observable=bool(q["observable"]),
                              condition_number=_float(q.get("condition_number")), notes=tuple(q.get("notes", ())),
                              dropped=tuple((str(d["sensor"]), str(d["reason"]), int(d["samples"]))
                                            for d in q.get("dropped", ())))
        modes = tuple(IdentifiedMode(frequency_hz=_float(m["frequency_hz"]), damping_ratio=_float(m["damping_ratio"]),
                                     shape=np.asarray(m["shape"], float),
                                     frequency_std_hz=_float(m.get("frequency_std_hz")),
                                     damping_std=_float(m.get("damping_std")), mpc=_float(m.get("mpc")))
                      for m in doc["modes"])
        with_shapes = bool(doc["modes"]) and all("sensor_shape" in m for m in doc["modes"])
        shapes = [m["sensor_shape"] for m in doc["modes"]] if with_shapes else None
        iso = doc.get("isolation")
        unresolved = tuple(UnresolvedModes(modes=tuple(int(i) for i in u["modes"]),
                                           frequency_hz=(float(u["frequency_hz"][0]), float(u["frequency_hz"][1])),
                                           identified=int(u["identified"]), reason=str(u["reason"]),
                                           window_needed_s=_float(u.get("window_needed_s")))
                           for u in doc.get("unresolved", ()))
        window = WindowResult(start_s=float(doc["start_s"]), end_s=float(doc["end_s"]), modes=modes,
                              quality=quality, harmonics_hz=tuple(float(h) for h in doc.get("harmonics_hz", ())),
                              tags=tuple(doc.get("tags", ())),
                              isolation=None if iso is None else MeasuredIsolation.from_dict(iso),
                              step_s=None if doc.get("step_s") is None else float(doc["step_s"]),
                              unresolved=unresolved,
                              pipeline_id=str(doc.get("pipeline_id") or ""))
        if shapes is None:
            return window, None
        width = len(shapes[0])
        return window, np.asarray(shapes, float).reshape(len(shapes), width)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"not a window document: {exc!r}") from None


def window_to_json(window: WindowResult, sensor_map: np.ndarray) -> str:
    """The `/isolation_monitor/window` message: the identification part with shapes at the sensors and the
    isolation spectrum, compact."""
    return json.dumps(window_to_dict(window, sensor_map, spectrum=True), separators=(",", ":"))


def window_from_json(text: str) -> tuple[WindowResult, np.ndarray | None]:
    """Parse a `/isolation_monitor/window` message: the window and its shapes at the sensors (None when it has
    none); DataError when the text is not a window document."""
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise DataError(f"not a window document: {exc}") from None
    if not isinstance(doc, dict):
        raise DataError("not a window document: not a JSON object")
    return window_from_dict(doc)


def graded_to_dict(window: WindowResult, assessment: Assessment, diagnosis: Diagnosis | None = None,
                   sensor_map: np.ndarray | None = None) -> dict[str, Any]:
    """A graded window document (each window of `analyze --json`): the identification part, each mode's pairing
    (`predicted_index`, `mac`, `deviation_pct`; null when unpaired), every status (`diagnostics`), `isolation_ok`,
    and the diagnosis when diagnosed."""
    doc = window_to_dict(window, sensor_map)
    pairing = {id(m.identified): m for m in assessment.matches if m.identified is not None}
    for mode_doc, mode in zip(doc["modes"], window.modes, strict=True):
        p = pairing.get(id(mode))
        mode_doc.update(mac=_num(p.mac) if p else None, predicted_index=p.index if p else None,
                        deviation_pct=_num(p.deviation_pct) if p else None)
    doc["diagnostics"] = [status_to_dict(s) for s in assessment.statuses]
    doc["isolation_ok"] = bool(assessment.isolation_ok)
    if diagnosis is not None:
        doc["diagnosis"] = diagnosis.to_dict()
    return doc
