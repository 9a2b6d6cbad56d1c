"""Result types shared by identification, assessment, the ROS nodes and the offline analysis.

Shapes are in the generalised coordinates q = (u, v, w, θx, θy, θz) about the model's CG (m and rad);
times are seconds on the data's own clock (header stamps, or sim time).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np


class Level(IntEnum):
    """Diagnostic levels with diagnostic_msgs/DiagnosticStatus byte values."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class IdentifiedMode:
    """One mode identified from data, with 1-σ uncertainties."""

    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray  # (6,) real-normalised, unit norm on sensor-point translations is NOT implied
    frequency_std_hz: float = float("nan")
    damping_std: float = float("nan")
    mpc: float = float("nan")  # modal phase collinearity, 1 = real (classically damped) mode
    complex_shape: np.ndarray | None = None


@dataclass(frozen=True)
class ChannelQuality:
    """What preprocessing decided about one sensor in a window."""

    sensor: str
    used: bool
    reason: str = ""  # why not used, or a warning ("gain", "polarity", "residual") when used
    residual_ratio: float = float("nan")  # rms(non-rigid residual) / rms(signal) for this sensor
    gap_fraction: float = 0.0  # share of samples missing or filled


@dataclass(frozen=True)
class DataQuality:
    """Data-quality facts for one window."""

    channels: tuple[ChannelQuality, ...] = ()
    n_samples: int = 0
    fs_hz: float = float("nan")  # the input rate
    analysis_fs_hz: float = float("nan")  # the rate after decimation
    gaps: int = 0
    excitation_rms: float = float("nan")  # m/s², rms of the rigid-body acceleration
    observable: bool = True
    condition_number: float = float("nan")
    notes: tuple[str, ...] = ()
    # samples of the window's time span dropped or set missing before identification: (sensor, reason, samples);
    # the reasons are core/oma/stream.py's DROP_REASONS
    dropped: tuple[tuple[str, str, int], ...] = ()


@dataclass(frozen=True)
class Stabilisation:
    """Stabilisation-diagram data: every pole at every model order, and which were kept as stable."""

    orders: np.ndarray  # (n_poles,)
    frequency_hz: np.ndarray  # (n_poles,)
    damping_ratio: np.ndarray  # (n_poles,)
    stable: np.ndarray  # (n_poles,) bool
    singular_values: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class UnresolvedModes:
    """Predicted modes this window's data could not tell apart (or hardly saw): the stable poles near them formed
    one group showing fewer modes than the model predicts there. Grading does not count them as missing."""

    modes: tuple[int, ...]  # 1-based numbers of the predicted modes concerned
    frequency_hz: tuple[float, float]  # where the window's stable poles lie (lowest, highest)
    identified: int  # how many modes the window separated there
    reason: str  # one line, e.g. "modes 4, 5 (0.4 % apart) seen as one mode at 1.901 Hz"
    window_needed_s: float  # a window this long puts their frequencies' σ below a quarter of their spacing (Au law)


SIMULATED_TAG = "simulated"  # a window's tag when its data came from a simulation (the interlock refuses it)


@dataclass(frozen=True)
class WindowResult:
    """Everything identification produced for one analysis window."""

    start_s: float
    end_s: float
    modes: tuple[IdentifiedMode, ...]
    quality: DataQuality
    stabilisation: Stabilisation | None = None
    harmonics_hz: tuple[float, ...] = ()  # harmonic components found and kept out of the mode list
    tags: tuple[str, ...] = ()  # e.g. the shaker test phase during the window
    isolation: MeasuredIsolation | None = None  # floor-to-block ratio, when floor sensors were recorded
    step_s: float | None = None  # the stream's window step, window_s x (1 - overlap) (diagnosis calibration), s
    unresolved: tuple[UnresolvedModes, ...] = ()  # predicted modes this window could not separate
    pipeline_id: str = ""  # digest of the identification settings (rate, PipelineConfig): part of the history key


def window_step(window: WindowResult) -> float:
    """The step between the starts of consecutive windows of this window's stream (half its length if unknown):
    a stored window starting less than half a step from it holds the same data."""
    step = window.step_s
    length = window.end_s - window.start_s
    return float(step) if step is not None and 0 < step <= length else 0.5 * length


def independent_run(window: WindowResult) -> int:
    """Consecutive windows of this window's stream whose data span two window lengths, so that the first and
    the last share none (3 at 50 % overlap, 2 without overlap): one piece of evidence until then (issue 21)."""
    length = float(window.end_s - window.start_s)
    return int(np.ceil(1.0 + length / window_step(window) - 1e-9))


@dataclass(frozen=True)
class Status:
    """One diagnostic status (maps onto diagnostic_msgs/DiagnosticStatus)."""

    name: str
    level: Level
    message: str
    hardware_id: str
    values: dict[str, str]


@dataclass(frozen=True)
class MeasuredIsolation:
    """Floor-to-block acceleration ratio from data, per frequency (dB) and its power average over a band;
    `block_sensors` / `floor_sensors` name the sensors it was measured with (empty when not recorded)."""

    frequency_hz: np.ndarray
    ratio_db: np.ndarray  # (n_f,)
    band_hz: tuple[float, float]
    band_db: float
    block_sensors: tuple[str, ...] = ()
    floor_sensors: tuple[str, ...] = ()

    def in_band(self) -> tuple[np.ndarray, np.ndarray]:
        """(frequency Hz, ratio dB) of the spectral lines inside `band_hz`."""
        sel = (self.frequency_hz >= self.band_hz[0]) & (self.frequency_hz <= self.band_hz[1])
        return self.frequency_hz[sel], self.ratio_db[sel]

    def to_dict(self, spectrum: bool = False) -> dict[str, Any]:
        """JSON-ready, `band_db` exact (the effectiveness status grades it); with `spectrum`, the in-band lines as
        `frequency_hz` and `ratio_db` lists (rounded: for display)."""
        out = {"band_hz": list(self.band_hz), "band_db": float(self.band_db),
               "block_sensors": list(self.block_sensors), "floor_sensors": list(self.floor_sensors)}
        if spectrum:
            f, r = self.in_band()
            out.update(frequency_hz=[round(float(x), 4) for x in f], ratio_db=[round(float(x), 2) for x in r])
        return out

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> MeasuredIsolation:
        """Inverse of `to_dict(spectrum=True)` (KeyError/TypeError/ValueError on a malformed document)."""
        lo, hi = (float(x) for x in doc["band_hz"])
        return cls(np.asarray(doc.get("frequency_hz", ()), float), np.asarray(doc.get("ratio_db", ()), float),
                   (lo, hi), float(doc["band_db"]), tuple(doc.get("block_sensors", ())),
                   tuple(doc.get("floor_sensors", ())))
