"""Statistics over graded windows: per predicted mode the medians and the worst status, the run's worst level.

What `analyze` prints and writes as its summary (JSON, text, HTML report all read these typed values).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ...status_names import ISOLATION_STATUS_NAME, MODE_STATUS_PREFIX
from ..model.rigid_body import RigidBodyModel
from ..results import Level, WindowResult
from .assess import Assessment
from .diagnosis import Diagnosis

Record = tuple[WindowResult, Assessment]


def paired(record: Record) -> int:
    """How many predicted modes a window paired (the report details the window pairing most, latest on ties)."""
    return sum(m.identified is not None for m in record[1].matches)


def mode_level(assessment: Assessment, index: int) -> Level:
    """The level of predicted mode `index`'s status (1-based) in a graded window (OK when absent)."""
    prefix = f"{MODE_STATUS_PREFIX}{index} "
    return next((s.level for s in assessment.statuses if s.name.startswith(prefix)), Level.OK)


def isolation_level(assessment: Assessment) -> Level:
    """The level of the window's `deviation_monitor: isolation` status."""
    return next(s.level for s in assessment.statuses if s.name == ISOLATION_STATUS_NAME)


def _median(values: Sequence[float]) -> float | None:
    if not values:
        return None
    m = float(np.median(values))
    return m if math.isfinite(m) else None


@dataclass(frozen=True)
class ModeSummary:
    """One predicted mode over the windows: medians over the windows that identified it (None: none did)."""

    index: int
    label: str
    predicted_hz: float
    predicted_damping: float
    identified_hz: float | None
    deviation_pct: float | None
    mac: float | None
    damping_ratio: float | None
    windows_found: int
    worst_level: Level


@dataclass(frozen=True)
class GradingSummary:
    """The windows of a run: how many, the worst isolation level (STALE without any), how many were OK for the
    interlock, each predicted mode, and how the windows were diagnosed (empty when not diagnosed)."""

    windows: int
    status: Level
    isolation_ok_windows: int
    isolation_ok: bool
    modes: tuple[ModeSummary, ...]
    diagnosis_kinds: dict[str, int] = field(default_factory=dict)
    diagnosis_reference: str | None = None
    ungraded_windows: int = 0  # windows that could not be graded (isolation status STALE, not OK)


def summarise(model: RigidBodyModel, records: Sequence[Record],
              diagnoses: Sequence[Diagnosis] = ()) -> GradingSummary:
    """The summary of graded windows (`records`) and their diagnoses."""
    modes = []
    for pm in model.damped_modes():
        hits = [a.matches[pm.index - 1] for _, a in records]
        found = [m for m in hits if m.identified is not None]
        modes.append(ModeSummary(
            index=pm.index, label=pm.label, predicted_hz=pm.frequency_hz, predicted_damping=pm.damping_ratio,
            identified_hz=_median([m.identified.frequency_hz for m in found if m.identified is not None]),
            deviation_pct=_median([m.deviation_pct for m in found]), mac=_median([m.mac for m in found]),
            damping_ratio=_median([m.identified.damping_ratio for m in found if m.identified is not None]),
            windows_found=len(found),
            worst_level=max((mode_level(a, pm.index) for _, a in records), default=Level.OK)))
    kinds = [d.kind for d in diagnoses]
    return GradingSummary(
        windows=len(records), status=max((isolation_level(a) for _, a in records), default=Level.STALE),
        isolation_ok_windows=sum(a.isolation_ok for _, a in records),
        isolation_ok=bool(records) and all(a.isolation_ok for _, a in records), modes=tuple(modes),
        diagnosis_kinds={k: kinds.count(k) for k in dict.fromkeys(kinds)},
        diagnosis_reference=diagnoses[-1].reference if diagnoses else None,
        ungraded_windows=sum(isolation_level(a) == Level.STALE for _, a in records))
