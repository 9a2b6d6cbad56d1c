"""Measured modes, the data of model updating (`calibrate`): from a modal table (io/modal_table.py) or pooled over
a recording's identified windows (core/monitor/pooling.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import DataError

FloatArray = NDArray[np.float64]


class CalibrationError(DataError):
    """The data cannot calibrate the model as asked (no matching mode, nothing identifiable, a bad table)."""


@dataclass(frozen=True)
class MeasuredMode:
    """One measured mode with its 1-σ: frequency (Hz), damping ratio and the unit shape at the facility's sensors
    ((3·n_sensors,), sensor axes; None when not measured) with its 1-σ per direction, or its `shape_whitening`
    W (3·n_sensors, k): a shape error d then counts ‖d W‖² in the χ² (anisotropic scatter; None: I/shape_std).
    `model_mode` (1-based, the design model's mode order) pairs it with a design mode explicitly; `label` is
    only shown."""

    frequency_hz: float
    frequency_std_hz: float
    damping_ratio: float = float("nan")
    damping_std: float = float("nan")
    shape: FloatArray | None = None
    shape_std: float = float("nan")
    n_windows: int = 1
    model_mode: int | None = None
    label: str = ""
    shape_whitening: FloatArray | None = None

    def whitening(self) -> FloatArray | None:
        """W with χ² contribution ‖d W‖² of a shape error d; None without a usable shape."""
        if self.shape is None:
            return None
        if self.shape_whitening is not None:
            return self.shape_whitening
        if not (np.isfinite(self.shape_std) and self.shape_std > 0):
            return None
        out: FloatArray = np.eye(self.shape.size) / self.shape_std
        return out


@dataclass(frozen=True)
class ModalData:
    """The measured modes a calibration fits, where they come from (recordings or a table file) and notes."""

    modes: tuple[MeasuredMode, ...]
    source: tuple[str, ...]
    notes: tuple[str, ...] = ()


__all__ = ["CalibrationError", "FloatArray", "MeasuredMode", "ModalData"]
