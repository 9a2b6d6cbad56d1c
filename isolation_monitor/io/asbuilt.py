"""Writing the as-built facility file of a calibration: the design file's schema and layout, changed values only.

Every item keeps the design's keys (a box stays a box, an orientation stays); a changed value carries a comment with
its design value, the factor, the 95 % interval and the parameter it came from, and the file's `calibration` key
records when and from which recordings (so every command, node and report can say what model it runs). The file
is read back before it is kept: it must give the calibrated model.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.errors import ConfigError
from ..core.model.calibrate import Calibration
from ..core.model.facility import Body, Facility
from ..core.model.parameters import UNLISTED_BODY_NAME, Parameter
from ..core.model.rigid_body import RigidBodyModel
from .config import load_facility, load_yaml


def _r(x: float) -> float | int:
    """A value as written: 6 significant digits (integers stay integers)."""
    v = float(f"{float(x):.6g}")
    return int(v) if v.is_integer() and abs(v) < 1e15 else v


def _flow(item: Any) -> str:
    """One value as flow-style YAML on one line."""
    text = str(yaml.safe_dump(item, default_flow_style=True, sort_keys=False, width=1_000_000, allow_unicode=True))
    return text.removesuffix("\n...\n").strip()


def _block(key: str, value: Any) -> list[str]:
    """A top-level key as YAML block text."""
    text = yaml.safe_dump({key: value}, default_flow_style=False, sort_keys=False, width=120, allow_unicode=True)
    return str(text).rstrip().splitlines()


def _calibration_block(record: Mapping[str, Any]) -> list[str]:
    """The `calibration` key: provenance, then the fit's figures (one flow line per parameter)."""
    fit = record["fit"]
    lines = ["calibration:", f"  date: {_flow(record['date'])}", f"  design: {_flow(record['design'])}",
             f"  recordings: {_flow(record['recordings'])}",
             f"  model_frequency_std_pct: {_flow(record['model_frequency_std_pct'])}  # 1-σ of each calibrated mode",
             "  fit:"]
    lines += [f"    {k}: {_flow(v)}" for k, v in fit.items() if k != "parameters"]
    lines.append("    parameters:")
    lines += [f"      - {_flow(p)}" for p in fit["parameters"]]
    return lines


def _header(design_path: Path) -> list[str]:
    """The design file's leading comment block."""
    out = []
    for line in design_path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            out.append(line)
        elif line.strip():
            break
    return out


def _param_for(cal: Calibration, kind: str, target: str, axis: int | None) -> tuple[Parameter, int] | None:
    for i, p in enumerate(cal.parameter_set.parameters):
        if p.kind == kind and target in p.targets and (axis is None or axis in p.axes):
            return p, i
    return None


def _support_item(item: dict[str, Any], cal: Calibration, origin: str) -> tuple[dict[str, Any], str]:
    """A support's item with its changed stiffness / damping, and the comment: per parameter that changed it,
    the design value(s) x factor (95 % interval)."""
    name = str(item["name"])
    new, old = cal.facility.support(name), cal.design.support(name)
    notes = []
    for key, kind in (("stiffness", "stiffness"), ("damping", "damping")):
        a, b = getattr(new, key), getattr(old, key)
        if np.allclose(a, b, rtol=1e-9, atol=0):
            continue
        item[key] = [_r(x) for x in a]
        for i, p in enumerate(cal.parameter_set.parameters):
            if p.kind != kind or name not in p.targets:
                continue
            e = cal.parameters[i]
            design = "/".join(dict.fromkeys(f"{b[ax]:.4g}" for ax in p.axes))
            notes.append(f"{p.name} x {e.value:.4f} (95 %: {e.interval[0]:.4g}-{e.interval[1]:.4g}) on design "
                         f"{design}")
    return item, "; ".join(notes) + (f"; from {origin}" if notes else "")


def _estimate_note(cal: Calibration, kind: str, target: str, axis: int | None, design: str) -> str:
    found = _param_for(cal, kind, target, axis)
    if found is None:
        return ""
    p, i = found
    e = cal.parameters[i]
    unit = f" {p.unit}" if p.unit else ""
    what = f"x {e.value:.4f}" if p.is_factor else f"{e.value:+.4g}{unit}"
    return f"{p.name}: design {design} {what} (95 %: {e.interval[0]:.4g}-{e.interval[1]:.4g})"


def _body_item(item: dict[str, Any], cal: Calibration, rotation: np.ndarray,
               origin: str) -> tuple[dict[str, Any], str]:
    name = str(item["name"])
    new = next(b for b in cal.facility.bodies if b.name == name)
    old = next(b for b in cal.design.bodies if b.name == name)
    notes = []
    if not math.isclose(new.mass, old.mass, rel_tol=1e-9):
        item["mass"] = _r(new.mass)
        notes.append(_estimate_note(cal, "body_mass", name, None, f"{old.mass:.6g} kg"))
    if not np.allclose(new.center, old.center, rtol=0, atol=1e-9):
        item["center"] = [_r(x) for x in new.center]
        notes += [_estimate_note(cal, "body_center", name, a, f"{old.center[a]:.4g} m") for a in range(3)
                  if not math.isclose(new.center[a], old.center[a], abs_tol=1e-9)]
    scale = new.mass / old.mass
    if not np.allclose(new.inertia, old.inertia * scale, rtol=1e-9, atol=1e-9 * max(np.abs(new.inertia).max(), 1)):
        own = rotation.T @ new.inertia @ rotation  # back in the part's own axes, as the file gives it
        for key in ("box", "cylinder"):
            item.pop(key, None)
        item["inertia"] = [[_r(x) for x in row] for row in own]
        notes.append(_estimate_note(cal, "body_inertia", name, None, "inertia"))
    text = "; ".join(n for n in notes if n)
    return item, text + (f"; from {origin}" if text else "")


def _unlisted_item(cal: Calibration, body: Body, origin: str) -> tuple[dict[str, Any], str]:
    notes = []
    for kind, axis, label in (("unlisted_mass", None, "mass"), ("unlisted_position", 0, "x"),
                              ("unlisted_position", 1, "y"), ("unlisted_position", 2, "z")):
        found = _param_for(cal, kind, UNLISTED_BODY_NAME, axis)
        if found is not None:
            e = cal.parameters[found[1]]
            notes.append(f"{label} {e.value:.4g} (95 %: {e.interval[0]:.4g}-{e.interval[1]:.4g})")
    item = {"name": UNLISTED_BODY_NAME, "mass": _r(body.mass), "center": [_r(x) for x in body.center],
            "note": "not in the design: found by calibration"}
    return item, "unlisted mass, kg and m: " + ", ".join(notes) + f"; from {origin}"


def _rotation(item: Mapping[str, Any]) -> np.ndarray:
    from ..core.model.facility import rotation_from_rpy

    rpy = item.get("orientation_deg")
    return np.eye(3) if rpy is None else rotation_from_rpy(*np.radians(np.asarray(rpy, float)))


def asbuilt_text(cal: Calibration, design_path: str | Path, recordings: Sequence[str], date: str) -> str:
    """The as-built facility file's text (see module docstring)."""
    path = Path(design_path)
    raw = load_yaml(path, "facility file")
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{path}: not a facility file")
    fit = {"chi2_per_dof_design": _r(cal.chi2_design / max(cal.dof, 1)), "chi2_per_dof": _r(cal.birge),
           "dof": cal.dof,
           "parameters": [{"name": e.name, "value": _r(e.value), "interval_95": [_r(e.interval[0]),
                                                                                 _r(e.interval[1])],
                           "design": _r(e.design_value), "from_data": _r(e.data_share)} for e in cal.parameters]}
    record = {"date": date, "design": str(path), "recordings": [str(r) for r in recordings],
              "model_frequency_std_pct": [_r(x) for x in cal.frequency_std_pct], "fit": fit}
    lines = [f"# As-built model of {cal.facility.name}, written by `isolation-monitor calibrate` on {date}",
             f"# from {', '.join(str(r) for r in recordings)}; design file {path}.",
             f"# Fit: chi2/dof {cal.chi2_design / max(cal.dof, 1):.3g} with the design -> {cal.birge:.3g} calibrated "
             f"({cal.dof} degrees of freedom). Values that differ from the design",
             "# carry a comment: design value x factor (95 % interval, the calibrated parameter).",
             *(f"# warning: {w}" for w in cal.warnings)]
    header = _header(path)
    if header:
        lines += ["#", "# --- the design file's notes (they describe the design values) ---", *header]
    body_by_name = {b.name: b for b in cal.facility.bodies}
    origin = " + ".join(Path(r.split(" (")[0]).name for r in recordings)
    for key, value in raw.items():
        if key == "calibration":
            continue
        if key in ("name", "description"):
            lines += _block(str(key), value)
            if key == "name":
                lines += _calibration_block(record)
            continue
        if key in ("bodies", "supports") and isinstance(value, Sequence):
            lines.append(f"{key}:")
            for item in value:
                item = dict(item)
                if key == "supports":
                    item, note = _support_item(item, cal, origin)
                else:
                    item, note = _body_item(item, cal, _rotation(item), origin)
                lines.append(f"  - {_flow(item)}" + (f"  # {note}" if note else ""))
            if key == "bodies" and UNLISTED_BODY_NAME in body_by_name:
                item, note = _unlisted_item(cal, body_by_name[UNLISTED_BODY_NAME], origin)
                lines.append(f"  - {_flow(item)}  # {note}")
            continue
        if key in ("sensors", "floor_sensors") and isinstance(value, Sequence):
            lines.append(f"{key}:")
            lines += [f"  - {_flow(dict(item))}" for item in value]
            continue
        lines += _block(str(key), value)
    return "\n".join(lines) + "\n"


def write_asbuilt(out: str | Path, cal: Calibration, design_path: str | Path, recordings: Sequence[str],
                  date: str | None = None) -> Facility:
    """Write the as-built file to `out` (never over the design file); read it back and check it gives the
    calibrated model (frequencies within 1e-5); returns the facility as loaded."""
    out_path, design = Path(os.path.realpath(out)), Path(design_path)  # a symlink: its target is written
    if out_path.exists() and not out_path.is_file():
        raise ConfigError(f"--out {out}: not a regular file; give a file path")
    if out_path.resolve() == design.resolve():
        raise ConfigError(f"--out {out}: that is the design file; the design is never changed, choose another name")
    stamp = date or datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    text = asbuilt_text(cal, design, recordings, stamp)
    tmp = out_path.with_name(out_path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    try:
        loaded = load_facility(tmp)
        f_new = np.array([m.frequency_hz for m in RigidBodyModel.from_facility(loaded).damped_modes()])
        f_cal = np.array([m.frequency_hz for m in RigidBodyModel.from_facility(cal.facility).damped_modes()])
        if f_new.shape != f_cal.shape or not np.allclose(f_new, f_cal, rtol=1e-5):
            raise RuntimeError(f"{out}: the written file does not reproduce the calibrated model")  # a bug
        tmp.replace(out_path)
    finally:
        tmp.unlink(missing_ok=True)
    return load_facility(out_path)
