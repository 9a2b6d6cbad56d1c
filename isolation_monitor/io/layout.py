"""Flat numeric layout of mode messages (`std_msgs/Float64MultiArray`); a whole window as JSON is io/schema.py.

A mode table is a 2-D array, one row per mode, one column per field, sent row-major in `data` with two labelled
dimensions so PlotJuggler/Foxglove (and `io/results_bag.py`) can find every number without this package:

    layout.dim[0]: label "mode",                size n_modes,  stride n_modes * n_fields
    layout.dim[1]: label "<f1>,<f2>,...,<fN>",  size n_fields, stride n_fields
    layout.data_offset: 0
    data[i * n_fields + j] = field j of mode i

Fields, in this order (predicted modes have no uncertainty columns):

    index                    1-based mode number (predicted: by frequency; identified: by frequency too)
    frequency_hz             natural frequency, Hz
    damping_ratio            viscous damping ratio (0.02 = 2 %)
    frequency_std_hz         1-sigma uncertainty of frequency_hz           (identified only)
    damping_std              1-sigma uncertainty of damping_ratio          (identified only)
    mpc                      modal phase collinearity, 1 = real mode       (identified only)
    q_u ... q_theta_z        shape in generalised coordinates about the model's CG (m, rad)
    <sensor>_x/_y/_z         shape at each sensor, in the sensor's own axes (what the MAC is computed on)

The sensor columns make the message self-contained: the shape at the sensors does not depend on where the CG
is, so a predicted and an identified table can be compared even when the payload moved the CG.

This module is pure Python/numpy (no rclpy): the nodes wrap `ModeTable.to_layout()` into a message, and results
bags written with rosbags use the same functions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..core.errors import DataError
from ..core.model.rigid_body import DOF_NAMES
from ..core.results import IdentifiedMode

MODE_DIM = "mode"
BASE_FIELDS = ("index", "frequency_hz", "damping_ratio")
UNCERTAINTY_FIELDS = ("frequency_std_hz", "damping_std", "mpc")
Q_FIELDS = tuple(f"q_{name}" for name in DOF_NAMES)


def sensor_fields(sensor_names: Sequence[str]) -> tuple[str, ...]:
    """Column names of the shape at the sensors: A1_x, A1_y, A1_z, A2_x, ..."""
    return tuple(f"{s}_{axis}" for s in sensor_names for axis in "xyz")


@dataclass(frozen=True)
class Dimension:
    """One `std_msgs/MultiArrayDimension` (label, size, stride)."""

    label: str
    size: int
    stride: int


@dataclass(frozen=True)
class ModeTable:
    """Modes as rows of named numeric fields; `labels` names the modes (not sent in the numeric message)."""

    fields: tuple[str, ...]
    values: np.ndarray  # (n_modes, n_fields)

    def __post_init__(self) -> None:
        v = np.asarray(self.values, float)
        if v.ndim != 2 or v.shape[1] != len(self.fields):
            raise DataError(f"mode table needs (n_modes, {len(self.fields)}) values, got shape {v.shape}")
        object.__setattr__(self, "values", v)

    @property
    def n_modes(self) -> int:
        return self.values.shape[0]

    def column(self, name: str) -> np.ndarray:
        """One field for every mode (DataError naming the available fields if absent)."""
        try:
            return self.values[:, self.fields.index(name)]
        except ValueError:
            raise DataError(f"mode table has no field {name!r}; fields are {', '.join(self.fields)}") from None

    def columns(self, names: Sequence[str]) -> np.ndarray:
        """Several fields as an (n_modes, len(names)) array."""
        return np.column_stack([self.column(n) for n in names]) if names else np.zeros((self.n_modes, 0))

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """The sensors whose shape columns the table carries, in column order."""
        names = [f[:-2] for f in self.fields if f.endswith("_x") and f not in Q_FIELDS]
        return tuple(n for n in names if all(f"{n}_{a}" in self.fields for a in "xyz"))

    def sensor_shapes(self) -> np.ndarray:
        """(n_modes, 3 * n_sensors) shapes at the sensors."""
        return self.columns(sensor_fields(self.sensor_names))

    def to_layout(self) -> tuple[list[Dimension], list[float]]:
        """The two labelled dimensions and the row-major data of the message."""
        n, m = self.values.shape
        dims = [Dimension(MODE_DIM, n, n * m), Dimension(",".join(self.fields), m, m)]
        return dims, self.values.ravel().tolist()

    @classmethod
    def from_layout(cls, dims: Sequence[Dimension], data: Sequence[float]) -> ModeTable:
        """Parse a message's layout and data back into a table (DataError on anything inconsistent)."""
        if len(dims) != 2 or dims[0].label != MODE_DIM:
            raise DataError(f"not a mode table: expected dims ['{MODE_DIM}', fields], got {[d.label for d in dims]}")
        fields = tuple(dims[1].label.split(",")) if dims[1].label else ()
        n, m = int(dims[0].size), int(dims[1].size)
        if len(fields) != m or len(data) != n * m:
            raise DataError(f"mode table layout inconsistent: {n} modes x {m} fields ({len(fields)} labels), "
                            f"{len(data)} values")
        return cls(fields, np.asarray(data, float).reshape(n, m))


def predicted_table(modes: Sequence, sensor_map: np.ndarray, sensor_names: Sequence[str]) -> ModeTable:
    """Table of predicted modes (`core.model.Mode`), with shapes at the sensors from `sensor_map` (3n x 6)."""
    fields = BASE_FIELDS + Q_FIELDS + sensor_fields(sensor_names)
    rows = [[m.index, m.frequency_hz, m.damping_ratio, *np.real(m.shape), *(sensor_map @ np.real(m.shape))]
            for m in modes]
    return ModeTable(fields, np.array(rows, float).reshape(len(rows), len(fields)))


def identified_table(modes: Sequence[IdentifiedMode], sensor_map: np.ndarray,
                     sensor_names: Sequence[str]) -> ModeTable:
    """Table of identified modes with their uncertainties, in order of frequency."""
    fields = BASE_FIELDS + UNCERTAINTY_FIELDS + Q_FIELDS + sensor_fields(sensor_names)
    ordered = sorted(modes, key=lambda m: m.frequency_hz)
    rows = [[i + 1, m.frequency_hz, m.damping_ratio, m.frequency_std_hz, m.damping_std, m.mpc,
             *np.real(m.shape), *(sensor_map @ np.real(m.shape))] for i, m in enumerate(ordered)]
    return ModeTable(fields, np.array(rows, float).reshape(len(rows), len(fields)))
