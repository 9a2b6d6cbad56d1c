"""Measured modal tables (YAML or CSV) for `calibrate`: modes found with another tool in a commissioning test.

YAML: `modes:` a list of {frequency_hz, and optionally frequency_std_hz, damping_ratio, damping_std, mode (the
design mode it is, 1-6), label, shape (3 values per sensor, x y z in each sensor's axes, in the facility's sensor
order or that of `sensors:`), shape_std}; optional top-level `facility` (checked against the design's name),
`sensors` and `source`. CSV: one row per mode, a header naming the same columns, shape columns named after the
sensors' axes (A1x, A1y, A1z, A2x, ...); lines starting with '#' are comments. docs/calibrate.md has examples.
"""

from __future__ import annotations

import csv
import math
import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.model.facility import Facility
from ..core.model.measured import CalibrationError, MeasuredMode, ModalData
from .config import load_yaml

TABLE_SUFFIXES = (".yaml", ".yml", ".csv")
DEFAULT_FREQUENCY_STD_PCT = 0.5  # a table without σ: its frequencies taken as known to 0.5 %
DEFAULT_SHAPE_STD = 0.05  # ... and its unit shapes to 0.05 per direction
DEFAULT_DAMPING_STD = 0.3  # ... and its damping ratios to 30 %
_MODE_KEYS = ("frequency_hz", "frequency_std_hz", "damping_ratio", "damping_std", "mode", "label", "shape",
              "shape_std")
_TOP_KEYS = ("facility", "source", "sensors", "modes")


def is_table(path: str | Path) -> bool:
    """Whether a RECORDING argument names a modal table (by its suffix) rather than a bag."""
    return Path(path).suffix.lower() in TABLE_SUFFIXES


def _fail(path: Path, where: str, message: str) -> CalibrationError:
    return CalibrationError(f"{path}: {where}: {message}" if where else f"{path}: {message}")


def _num(path: Path, value: Any, where: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise _fail(path, where, f"expected a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise _fail(path, where, f"expected a finite number, got {value!r}")
    x = float(value)
    if positive and x <= 0:
        raise _fail(path, where, f"must be positive, got {value!r}")
    if nonnegative and x < 0:
        raise _fail(path, where, f"must not be negative, got {value!r}")
    return x


def _sensor_order(path: Path, facility: Facility, names: Sequence[str] | None) -> list[int]:
    """Index into the facility's sensors of each sensor the table's shapes list, in the table's order."""
    known = list(facility.sensor_names)
    if names is None:
        return list(range(len(known)))
    names = [str(n) for n in names]
    if sorted(names) != sorted(known):
        raise _fail(path, "sensors", f"the table's shapes are at {len(names)} sensors ({', '.join(names)}), the "
                                     f"facility has {len(known)} ({', '.join(known)}): a table of another facility?")
    return [known.index(n) for n in names]


def _shape(path: Path, values: Sequence[Any], order: list[int], where: str) -> np.ndarray:
    n = 3 * len(order)
    if len(values) != n:
        raise _fail(path, where, f"{len(values)} shape values, expected {n} (x, y, z at each of the facility's "
                                 f"{len(order)} sensors)")
    raw = np.array([_num(path, v, f"{where}[{i}]") for i, v in enumerate(values)]).reshape(len(order), 3)
    shape = np.zeros((len(order), 3))
    shape[order] = raw
    flat = shape.ravel()
    norm = float(np.linalg.norm(flat))
    if norm == 0:
        raise _fail(path, where, "the shape is all zeros")
    return flat / norm


def _mode(path: Path, item: Mapping[str, Any], order: list[int], where: str, notes: set[str]) -> MeasuredMode:
    for k in item:
        if k not in _MODE_KEYS:
            raise _fail(path, f"{where}.{k}", f"unknown key {k!r}; valid keys: {', '.join(_MODE_KEYS)}")
    if item.get("frequency_hz") in (None, ""):
        raise _fail(path, where, "missing frequency_hz")
    f = _num(path, item["frequency_hz"], f"{where}.frequency_hz", positive=True)

    def opt(key: str, **kw: bool) -> float | None:
        v = item.get(key)
        return None if v in (None, "") else _num(path, v, f"{where}.{key}", **kw)

    f_sd = opt("frequency_std_hz", positive=True)
    if f_sd is None:
        notes.add(f"{path}: no frequency_std_hz given: {DEFAULT_FREQUENCY_STD_PCT:g} % assumed")
        f_sd = DEFAULT_FREQUENCY_STD_PCT / 100 * f
    zeta = opt("damping_ratio", nonnegative=True)
    z_sd = opt("damping_std", positive=True)
    if zeta is not None and z_sd is None:
        z_sd = DEFAULT_DAMPING_STD * max(zeta, 1e-3)
    shape = None
    shape_values = item.get("shape")
    if shape_values is not None and not (isinstance(shape_values, Sequence) and not isinstance(shape_values, str)):
        raise _fail(path, f"{where}.shape", f"expected a list of numbers, got {shape_values!r}")
    if shape_values:
        shape = _shape(path, shape_values, order, f"{where}.shape")
    s_sd = opt("shape_std", positive=True)
    if shape is not None and s_sd is None:
        notes.add(f"{path}: no shape_std given: {DEFAULT_SHAPE_STD:g} per direction assumed")
        s_sd = DEFAULT_SHAPE_STD
    number = opt("mode")
    if number is not None and (number != int(number) or not 1 <= number <= 6):
        raise _fail(path, f"{where}.mode", f"expected the design mode number 1-6, got {item['mode']!r}")
    return MeasuredMode(f, f_sd, float("nan") if zeta is None else zeta, float("nan") if z_sd is None else z_sd,
                        shape, float("nan") if s_sd is None else s_sd, 1,
                        None if number is None else int(number), str(item.get("label") or ""))


def _yaml_rows(path: Path, facility: Facility) -> tuple[list[Mapping[str, Any]], list[int], str]:
    doc = load_yaml(path, "modal table")
    if not isinstance(doc, Mapping) or "modes" not in doc:
        raise _fail(path, "top level", "expected a mapping with 'modes: [{frequency_hz: ...}, ...]'")
    for k in doc:
        if k not in _TOP_KEYS:
            raise _fail(path, str(k), f"unknown key {k!r}; valid keys: {', '.join(_TOP_KEYS)}")
    if "facility" in doc and str(doc["facility"]) != facility.name:
        raise _fail(path, "facility", f"the table is of facility {doc['facility']!r}, the design file describes "
                                      f"{facility.name!r} (wrong --facility?)")
    rows = doc["modes"]
    if not isinstance(rows, Sequence) or isinstance(rows, str) or not all(isinstance(r, Mapping) for r in rows):
        raise _fail(path, "modes", "expected a list of mappings such as {frequency_hz: 1.27}")
    names = doc.get("sensors")
    if names is not None and (not isinstance(names, Sequence) or isinstance(names, str)):
        raise _fail(path, "sensors", f"expected a list of sensor names, got {names!r}")
    what = f" ({doc['source']})" if doc.get("source") else ""
    return list(rows), _sensor_order(path, facility, names), f"{path}{what}"


def _csv_rows(path: Path, facility: Facility) -> tuple[list[Mapping[str, Any]], list[int], str]:
    try:
        with path.open(encoding="utf-8", newline="") as fh:
            lines = [line for line in fh if line.strip() and not line.lstrip().startswith("#")]
    except FileNotFoundError:
        raise _fail(path, "", "modal table not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(path, "", f"cannot read: {exc}") from None
    reader = csv.DictReader(lines, skipinitialspace=True)
    header = [h.strip() for h in (reader.fieldnames or [])]
    if "frequency_hz" not in header:
        raise _fail(path, "header", f"expected a column frequency_hz (and optionally {', '.join(_MODE_KEYS[1:-2])} "
                                    f"and shape columns A1x, A1y, ...), got {', '.join(header) or 'nothing'}")
    shape_cols = [h for h in header if h not in _MODE_KEYS]
    bad = [h for h in shape_cols if len(h) < 2 or h[-1] not in "xyz"]
    if bad:
        raise _fail(path, "header", f"unknown column {bad[0]!r}: use {', '.join(_MODE_KEYS[:-2])}, shape_std, or a "
                                    f"sensor axis such as {facility.sensor_names[0]}x")
    names = list(dict.fromkeys(h[:-1] for h in shape_cols))
    if shape_cols and [f"{n}{a}" for n in names for a in "xyz"] != shape_cols:
        raise _fail(path, "header", "shape columns must come as x, y, z of each sensor in turn: "
                                    + ", ".join(f"{n}x, {n}y, {n}z" for n in names))
    rows: list[Mapping[str, Any]] = []
    for k, raw in enumerate(reader, start=1):
        row: dict[str, Any] = {(key or "").strip(): (v.strip() if isinstance(v, str) else v)
                               for key, v in raw.items()}
        if None in raw:
            raise _fail(path, f"row {k}", "more values than header columns")
        shape = [row.pop(c) for c in shape_cols]
        if any(v not in (None, "") for v in shape):
            row["shape"] = ["nan" if v in (None, "") else v for v in shape]
        rows.append({key: v for key, v in row.items() if key})
    order = _sensor_order(path, facility, names) if shape_cols else list(range(len(facility.sensors)))
    return rows, order, str(path)


def read_modal_table(path: str | Path, facility: Facility) -> ModalData:
    """The measured modes of a YAML or CSV modal table for `facility`; CalibrationError (one line) when the
    table is malformed or describes other sensors."""
    p = Path(path)
    rows, order, source = (_csv_rows if p.suffix.lower() == ".csv" else _yaml_rows)(p, facility)
    if not rows:
        raise _fail(p, "modes", "the table lists no mode")
    notes: set[str] = set()
    modes = tuple(_mode(p, r, order, f"modes[{i}]", notes) for i, r in enumerate(rows))
    return ModalData(modes, (source,), tuple(sorted(notes)))
