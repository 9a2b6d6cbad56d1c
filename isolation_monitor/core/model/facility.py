"""Facility description: rigid parts, spring/damper supports, accelerometers, the foundation and requirements.

Coordinates are facility-frame (right-handed, z up), SI units throughout: m, kg, kg·m², N/m, N·s/m.
The objects are immutable; `validate.facility_from_mapping` builds them from a parsed file and checks them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import FacilityError

STANDARD_GRAVITY = 9.80665  # m/s², the value REP-145 accelerometers report at rest


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) (REP-103 fixed-axis order), radians.

    Its columns are the rotated frame's axes expressed in the facility frame.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return np.asarray(rz @ ry @ rx)


@dataclass(frozen=True)
class Body:
    """A rigid part of the isolated mass; `inertia` is about the part's own centre, facility axes."""

    name: str
    mass: float
    center: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class Support:
    """A spring/damper system; stiffness and damping act along its own axes (`rotation` columns)."""

    name: str
    position: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def stiffness_matrix(self) -> np.ndarray:
        """3x3 translational stiffness in facility axes."""
        return np.asarray(self.rotation @ np.diag(self.stiffness) @ self.rotation.T)

    def damping_matrix(self) -> np.ndarray:
        """3x3 translational damping in facility axes."""
        return np.asarray(self.rotation @ np.diag(self.damping) @ self.rotation.T)


@dataclass(frozen=True)
class Sensor:
    """A triaxial accelerometer (on the block, or on the floor for `floor_sensors`); `rotation` columns are its
    x, y, z axes in facility axes; `frame_id` the header.frame_id its messages carry ("": not declared)."""

    name: str
    topic: str
    position: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    frame_id: str = ""


@dataclass(frozen=True)
class Foundation:
    """The seismic foundation the supports stand on, as a rigid mass on the soil: effective `mass` (kg), and
    `stiffness` (N/m) and `damping_ratio` per facility axis x, y, z. It moves in translation only."""

    mass: float
    stiffness: np.ndarray
    damping_ratio: np.ndarray

    @property
    def damping(self) -> np.ndarray:
        """Viscous damping per axis, N·s/m: c = 2 ζ √(k m)."""
        return np.asarray(2.0 * self.damping_ratio * np.sqrt(self.stiffness * self.mass), dtype=float)

    @property
    def natural_frequency_hz(self) -> np.ndarray:
        """Undamped natural frequency per axis, Hz."""
        return np.asarray(np.sqrt(self.stiffness / self.mass) / (2 * np.pi), dtype=float)

    def accelerance(self, frequency_hz: np.ndarray) -> np.ndarray:
        """Floor acceleration per unit force on the foundation, (n_f, 3) complex, m/s² per N, per axis."""
        w = 2 * np.pi * np.asarray(frequency_hz, float)[:, None]
        return np.asarray(-w * w / (self.stiffness - w * w * self.mass + 1j * w * self.damping))


@dataclass(frozen=True)
class Requirements:
    """Acceptance limits of the isolation system."""

    max_frequency_hz: float = 3.0
    transmissibility_db: float = -20.0
    test_band_hz: tuple[float, float] = (5.0, 2000.0)


@dataclass(frozen=True)
class CalibrationRecord:
    """Where a calibrated (as-built) facility file came from: when (`date`, ISO 8601 UTC), from which design file
    and which recordings or modal table (written by `isolation-monitor calibrate`, the file's `calibration` key)."""

    date: str
    design: str = ""
    recordings: tuple[str, ...] = ()
    note: str = ""
    frequency_std_pct: tuple[float, ...] = ()  # 1-σ of the calibrated model's frequencies, % (its modes in order)

    def describe(self) -> str:
        """One line for logs and reports: 'calibrated 2026-01-05T10:00:00Z from a.mcap, b.mcap (design d.yaml)'."""
        src = f" from {', '.join(self.recordings)}" if self.recordings else ""
        design = f" (design {self.design})" if self.design else ""
        return f"calibrated {self.date}{src}{design}"


@dataclass(frozen=True)
class Facility:
    """A complete, validated facility description."""

    name: str
    bodies: tuple[Body, ...]
    supports: tuple[Support, ...]
    sensors: tuple[Sensor, ...]
    requirements: Requirements = field(default_factory=Requirements)
    gravity: float = STANDARD_GRAVITY
    source: str = "<facility>"
    floor_sensors: tuple[Sensor, ...] = ()  # accelerometers on the floor next to the block (not on the block)
    foundation: Foundation | None = None  # None: a rigid ground (floor sensors read the ground motion only)
    calibration: CalibrationRecord | None = None  # set in an as-built file written by `calibrate`; None: design

    @property
    def model_kind(self) -> str:
        """'calibrated' for an as-built file from `calibrate`, else 'design'."""
        return "design" if self.calibration is None else "calibrated"

    def describe_model(self) -> str:
        """One line saying what the model is: 'design model (f.yaml)' or 'calibrated model: calibrated ... '."""
        if self.calibration is None:
            return f"design model ({self.source})"
        return f"calibrated model ({self.source}), {self.calibration.describe()}"

    def support(self, name: str) -> Support:
        """The support called `name` (FacilityError if there is none)."""
        for s in self.supports:
            if s.name == name:
                return s
        raise FacilityError(f"no support named {name!r}; supports are {', '.join(self.support_names)}",
                            source=self.source)

    @property
    def support_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.supports)

    @property
    def sensor_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sensors)

    @property
    def floor_sensor_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.floor_sensors)

    @property
    def all_sensors(self) -> tuple[Sensor, ...]:
        """Block sensors, then floor sensors: the order of the data columns when floor channels are carried."""
        return self.sensors + self.floor_sensors

    def with_supports(self, supports: Sequence[Support]) -> Facility:
        """A copy with other supports (used for fault injection and model updating)."""
        return replace(self, supports=tuple(supports))

    def with_bodies(self, bodies: Sequence[Body]) -> Facility:
        """A copy with other bodies (payload changes)."""
        return replace(self, bodies=tuple(bodies))

    def transformed(self, rotation: np.ndarray, offset: np.ndarray) -> Facility:
        """The same facility with every point mapped x -> R x + offset and every axis rotated by R (the
        foundation's per-axis properties stay on the facility axes)."""
        r = np.asarray(rotation, float)
        t = np.asarray(offset, float)
        bodies = tuple(replace(b, center=r @ b.center + t, inertia=r @ b.inertia @ r.T) for b in self.bodies)
        supports = tuple(replace(s, position=r @ s.position + t, rotation=r @ s.rotation) for s in self.supports)
        sensors, floor = (tuple(replace(s, position=r @ s.position + t, rotation=r @ s.rotation) for s in group)
                          for group in (self.sensors, self.floor_sensors))
        return replace(self, bodies=bodies, supports=supports, sensors=sensors, floor_sensors=floor)


# --------------------------------------------------------------------------------------------------------
# Parsing and validation of a plain mapping (from YAML or JSON)
