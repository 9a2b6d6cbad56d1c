"""Builders shared by the model tests: a box on four corner supports, written or parsed (no tests here)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import yaml

from isolation_monitor.core.model.facility import Facility
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.model.validate import facility_from_mapping
from isolation_monitor.io.config import default_facility_path, load_yaml

TWO_PI = 2.0 * np.pi


def block_mapping(*, mass: float = 8000.0, box: tuple[float, float, float] = (4.0, 2.0, 1.0),
                  x0: float = 1.8, y0: float = 0.9, z0: float = 0.0,
                  stiffness: tuple[float, float, float] = (2.0e5, 1.5e5, 1.0e5),
                  damping: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict:
    """A solid box centred at the origin on 4 equal supports at (±x0, ±y0, z0), 3 sensors on its top corners."""
    half = [0.5 * float(b) for b in box]
    corners = [(sx, sy) for sx in (1, -1) for sy in (1, -1)]
    return {
        "name": "test-block",
        "bodies": [{"name": "block", "mass": mass, "center": [0.0, 0.0, 0.0], "box": list(box)}],
        "supports": [{"name": f"S{i + 1}", "position": [sx * x0, sy * y0, z0], "stiffness": list(stiffness),
                      "damping": list(damping)} for i, (sx, sy) in enumerate(corners)],
        "sensors": [{"name": f"A{i + 1}", "topic": f"/test/a{i + 1}/imu",
                     "position": [sx * half[0], sy * half[1], half[2]]}
                    for i, (sx, sy) in enumerate(corners[:3])],
        "requirements": {"max_frequency_hz": 3.0},
    }


def reference_mapping() -> dict:
    """The bundled reference facility as a plain mapping (a fresh copy each call)."""
    return copy.deepcopy(load_yaml(default_facility_path()))


def facility_of(mapping: dict) -> Facility:
    return facility_from_mapping(mapping, source="test")


def model_of(mapping: dict) -> RigidBodyModel:
    return RigidBodyModel.from_facility(facility_of(mapping))


def frequencies(model: RigidBodyModel) -> np.ndarray:
    return np.array([m.frequency_hz for m in model.undamped_modes()])


def write_yaml(directory: Path, mapping: object, name: str = "facility.yaml") -> Path:
    path = directory / name
    path.write_text(yaml.safe_dump(mapping, sort_keys=False), encoding="utf-8")
    return path
