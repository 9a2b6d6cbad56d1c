"""Validation of a facility description: `facility_from_mapping` turns a parsed file (plain dicts and lists) into
validated, immutable `Facility` objects and reports the first problem as a `FacilityError` naming the key path,
e.g. ``supports[3].stiffness``; `check_physics` then checks what needs the assembled model.
"""

from __future__ import annotations

import difflib
import math
import numbers
import reprlib
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from ...topics import absolute
from .. import limits as lim
from ..errors import FacilityError
from .facility import (
    STANDARD_GRAVITY,
    Body,
    CalibrationRecord,
    Facility,
    Foundation,
    Requirements,
    Sensor,
    Support,
    rotation_from_rpy,
)
from .rigid_body import RigidBodyModel, null_motions, sensor_map

_TOP_KEYS = ("name", "description", "calibration", "bodies", "supports", "sensors", "floor_sensors", "foundation",
             "requirements", "gravity")
_BODY_KEYS = ("name", "mass", "center", "box", "inertia", "cylinder", "orientation_deg", "note")
_SUPPORT_KEYS = ("name", "position", "stiffness", "damping", "orientation_deg", "note")
_SENSOR_KEYS = ("name", "topic", "position", "orientation_deg", "frame_id", "note")
_FOUNDATION_KEYS = ("mass", "stiffness", "damping_ratio", "note")
_CALIBRATION_KEYS = ("date", "design", "recordings", "model_frequency_std_pct", "note", "fit")
TOP_LEVEL = "top level"  # the key path reported for problems with the file as a whole


def _is_list(value: Any) -> bool:
    """A YAML list or a numpy array (facilities built in code), never a string."""
    return isinstance(value, Sequence | np.ndarray) and not isinstance(value, str | bytes)
_REQ_KEYS = ("max_frequency_hz", "transmissibility_db", "test_band_hz")


class _Parser:
    """Walks the mapping keeping the key path, so every error says exactly where it is."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> FacilityError:
        return FacilityError(message, source=self.source, key=key)

    def mapping(self, value: Any, key: str, allowed: Sequence[str], required: Sequence[str]) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            got = "an empty file" if value is None and key == TOP_LEVEL else f"a {_kind(value)}"
            raise self.fail(key, f"expected a mapping of keys ({', '.join(required) or 'key: value'}), got {got}")
        for k in value:
            if k not in allowed:
                near = difflib.get_close_matches(str(k), allowed, n=1, cutoff=0.5)
                hint = f"; did you mean {near[0]!r}?" if near else f"; valid keys: {', '.join(allowed)}"
                raise self.fail(f"{key}.{k}" if key != TOP_LEVEL else str(k), f"unknown key {str(k)!r}{hint}")
        for k in required:
            if k not in value:
                raise self.fail(key, f"missing required key {k!r}")
        return value

    def number(self, value: Any, key: str, *, positive: bool = False, nonnegative: bool = False,
               limit: lim.Limit | None = None) -> float:
        """A finite real number, optionally > 0 / >= 0, and within `limit` (core/limits.py: sane physical ranges,
        so nothing downstream overflows)."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise self.fail(key, f"expected a number, got {_show(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(key, f"expected a finite number, got {_show(value)}")
        if positive and x <= 0:
            raise self.fail(key, f"must be positive, got {_show(value)}")
        if nonnegative and x < 0:
            raise self.fail(key, f"must not be negative, got {_show(value)}")
        if limit is not None and (why := limit.problem(x)):
            raise self.fail(key, why)
        return x

    def vector(self, value: Any, key: str, n: int = 3, *, positive: bool = False,
               nonnegative: bool = False, limit: lim.Limit | None = None) -> np.ndarray:
        if not _is_list(value) or len(value) != n:
            raise self.fail(key, f"expected a list of {n} numbers, got {_show(value)}")
        return np.array([self.number(v, f"{key}[{i}]", positive=positive, nonnegative=nonnegative, limit=limit)
                         for i, v in enumerate(value)])

    def matrix3(self, value: Any, key: str, limit: lim.Limit | None = None) -> np.ndarray:
        if not _is_list(value) or len(value) != 3 or any(not _is_list(row) or len(row) != 3 for row in value):
            raise self.fail(key, f"expected a 3x3 list of lists [[Ixx, Ixy, Ixz], [..], [..]], got {_show(value)}")
        return np.array([[self.number(v, f"{key}[{i}][{j}]", limit=limit) for j, v in enumerate(row)]
                         for i, row in enumerate(value)])

    def name(self, value: Any, key: str, max_chars: int = lim.MAX_NAME_CHARS) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(key, f"expected a non-empty name, got {_show(value)}")
        if len(value) > max_chars:
            raise self.fail(key, f"is {len(value)} characters long; at most {max_chars} are allowed")
        return value

    def sequence(self, value: Any, key: str) -> Sequence[Any]:
        if not _is_list(value):
            raise self.fail(key, f"expected a list, got a {_kind(value)}")
        out: Sequence[Any] = value
        return out

    def rotation(self, item: Mapping[str, Any], key: str) -> np.ndarray:
        if "orientation_deg" not in item:
            return np.eye(3)
        rpy = np.radians(self.vector(item["orientation_deg"], f"{key}.orientation_deg", limit=lim.ANGLE_DEG))
        return rotation_from_rpy(*rpy)


def _kind(value: Any) -> str:
    """A user's word for a parsed value's type."""
    if isinstance(value, Mapping):
        return "mapping"
    if _is_list(value):
        return "list"
    return "null" if value is None else type(value).__name__


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxstring, _REPR.maxother = 3, 6, 6, 40, 40


def _show(value: Any, limit: int = 60) -> str:
    """A value for an error message, cut short so the message stays one readable line. Built with bounded
    depth and length: a YAML alias can make a 6 kB file a list of 10^8 numbers (its full repr took 23 s)."""
    text = _REPR.repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_inertia(p: _Parser, inertia: np.ndarray, key: str) -> None:
    scale = max(float(np.max(np.abs(inertia))), 1e-300)
    if not np.allclose(inertia, inertia.T, rtol=0, atol=1e-9 * scale):
        raise p.fail(key, "inertia tensor is not symmetric (Ixy must equal Iyx etc.)")
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] <= 0:
        raise p.fail(key, f"inertia tensor is not positive definite (principal moments {eig.round(3).tolist()})")
    # A real body's principal moments satisfy the triangle inequality (I1 <= I2 + I3).
    if eig[2] > eig[0] + eig[1] + 1e-9 * scale:
        raise p.fail(key, f"principal moments {eig.round(3).tolist()} violate I3 <= I1 + I2: no real body has them")


def _body(p: _Parser, item: Any, key: str) -> Body:
    item = p.mapping(item, key, _BODY_KEYS, ("name", "mass", "center"))
    name = p.name(item["name"], f"{key}.name")
    mass = p.number(item["mass"], f"{key}.mass", positive=True, limit=lim.BODY_MASS_KG)
    center = p.vector(item["center"], f"{key}.center", limit=lim.POSITION_M)
    given = [k for k in ("box", "inertia", "cylinder") if k in item]
    if len(given) > 1:
        raise p.fail(key, f"give only one of box, inertia, cylinder (got {', '.join(given)})")
    if "box" in item:
        a, b, c = p.vector(item["box"], f"{key}.box", positive=True, limit=lim.LENGTH_M)
        inertia = mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    elif "cylinder" in item:
        cyl = p.mapping(item["cylinder"], f"{key}.cylinder", ("radius", "height"), ("radius", "height"))
        r = p.number(cyl["radius"], f"{key}.cylinder.radius", positive=True, limit=lim.LENGTH_M)
        h = p.number(cyl["height"], f"{key}.cylinder.height", positive=True, limit=lim.LENGTH_M)
        ixx = mass * (3 * r * r + h * h) / 12.0
        inertia = np.diag([ixx, ixx, mass * r * r / 2.0])
    elif "inertia" in item:
        inertia = p.matrix3(item["inertia"], f"{key}.inertia", limit=lim.INERTIA_KGM2)
        _check_inertia(p, inertia, f"{key}.inertia")
    else:
        inertia = np.zeros((3, 3))  # a point mass
    rot = p.rotation(item, key)  # body axes -> facility axes; the shapes above are given in body axes
    return Body(name=name, mass=mass, center=center, inertia=rot @ inertia @ rot.T)


def _support(p: _Parser, item: Any, key: str) -> Support:
    item = p.mapping(item, key, _SUPPORT_KEYS, ("name", "position", "stiffness"))
    name = p.name(item["name"], f"{key}.name")
    position = p.vector(item["position"], f"{key}.position", limit=lim.POSITION_M)
    stiffness = p.vector(item["stiffness"], f"{key}.stiffness", nonnegative=True, limit=lim.STIFFNESS_N_PER_M)
    damping = (p.vector(item["damping"], f"{key}.damping", nonnegative=True, limit=lim.DAMPING_NS_PER_M)
               if "damping" in item else np.zeros(3))
    return Support(name=name, position=position, stiffness=stiffness, damping=damping,
                   rotation=p.rotation(item, key))


def _sensor(p: _Parser, item: Any, key: str) -> Sensor:
    item = p.mapping(item, key, _SENSOR_KEYS, ("name", "topic", "position"))
    name = p.name(item["name"], f"{key}.name")
    topic = p.name(item["topic"], f"{key}.topic", max_chars=10 * lim.MAX_TOPIC_CHARS)
    if why := lim.topic_problem(topic):  # a name ROS refuses would only fail later, in the node
        raise p.fail(f"{key}.topic", f"topic {why}, got {topic!r}")
    frame_id = p.name(item["frame_id"], f"{key}.frame_id") if "frame_id" in item else ""
    return Sensor(name=name, topic=topic, position=p.vector(item["position"], f"{key}.position", limit=lim.POSITION_M),
                  rotation=p.rotation(item, key), frame_id=frame_id)


def _requirements(p: _Parser, item: Any) -> Requirements:
    item = p.mapping(item, "requirements", _REQ_KEYS, ())
    req = Requirements()
    if "max_frequency_hz" in item:
        req = replace(req, max_frequency_hz=p.number(item["max_frequency_hz"], "requirements.max_frequency_hz",
                                                     positive=True, limit=lim.FREQUENCY_HZ))
    if "transmissibility_db" in item:
        req = replace(req, transmissibility_db=p.number(item["transmissibility_db"],
                                                        "requirements.transmissibility_db", limit=lim.LEVEL_DB))
    if "test_band_hz" in item:
        lo, hi = p.vector(item["test_band_hz"], "requirements.test_band_hz", 2, positive=True, limit=lim.FREQUENCY_HZ)
        if hi <= lo:
            raise p.fail("requirements.test_band_hz", f"upper edge {hi} must exceed lower edge {lo}")
        req = replace(req, test_band_hz=(lo, hi))
    return req


def _foundation(p: _Parser, item: Any) -> Foundation:
    item = p.mapping(item, "foundation", _FOUNDATION_KEYS, ("mass", "stiffness"))
    mass = p.number(item["mass"], "foundation.mass", positive=True, limit=lim.FOUNDATION_MASS_KG)
    stiffness = p.vector(item["stiffness"], "foundation.stiffness", positive=True,
                         limit=lim.FOUNDATION_STIFFNESS_N_PER_M)
    zeta = (p.vector(item["damping_ratio"], "foundation.damping_ratio", nonnegative=True)
            if "damping_ratio" in item else np.zeros(3))
    for a, z in enumerate(zeta):
        if z >= 1:
            raise p.fail(f"foundation.damping_ratio[{a}]", f"must be below 1 (an oscillating foundation), got {z:g}")
    return Foundation(mass=mass, stiffness=stiffness, damping_ratio=zeta)


def _calibration(p: _Parser, item: Any) -> CalibrationRecord:
    """The provenance of an as-built file and how well its frequencies are known; `fit` (the calibration's
    figures) is kept for people, not read."""
    item = p.mapping(item, "calibration", _CALIBRATION_KEYS, ("date",))
    text = {}
    for key in ("date", "design", "note"):
        value = item.get(key, "")
        if not isinstance(value, str):
            raise p.fail(f"calibration.{key}", f"expected text, got {_show(value)}")
        text[key] = value
    recordings = item.get("recordings", [])
    if not _is_list(recordings) or not all(isinstance(r, str) for r in recordings):
        raise p.fail("calibration.recordings", f"expected a list of file names, got {_show(recordings)}")
    std = item.get("model_frequency_std_pct", [])
    if not _is_list(std):
        raise p.fail("calibration.model_frequency_std_pct", f"expected a list of numbers, got {_show(std)}")
    pct = tuple(p.number(v, f"calibration.model_frequency_std_pct[{i}]", nonnegative=True) for i, v in enumerate(std))
    return CalibrationRecord(text["date"], text["design"], tuple(recordings), text["note"], pct)


def _unique(p: _Parser, names: Sequence[str], key: str, what: str = "name") -> None:
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in seen:
            raise p.fail(f"{key}[{i}].{what}", f"duplicate {what} {n!r} (also {key}[{seen[n]}])")
        seen[n] = i


def _distinct(p: _Parser, sensors: Sequence[Sensor], floor: Sequence[Sensor]) -> None:
    """A floor sensor shares neither name nor topic with a block sensor (data and topics are keyed by both)."""
    for what, key in (("name", lambda s: s.name), ("topic", lambda s: absolute(s.topic))):  # a/b is /a/b
        block = {key(s): i for i, s in enumerate(sensors)}
        for i, s in enumerate(floor):
            if key(s) in block:
                raise p.fail(f"floor_sensors[{i}].{what}", f"{what} {getattr(s, what)!r} is also that of "
                                                           f"sensors[{block[key(s)]}] (on the block)")


_MAX_ITEMS = {"bodies": lim.MAX_PARTS, "supports": lim.MAX_PARTS, "sensors": lim.MAX_SENSORS,
              "floor_sensors": lim.MAX_SENSORS}


def _counted(p: _Parser, data: Mapping[str, Any], key: str) -> Sequence[Any]:
    """The list `data[key]`, refused before it is walked if it is longer than its limit (a YAML alias can make
    a short file a list of millions)."""
    raw = p.sequence(data[key], key)
    if len(raw) > _MAX_ITEMS[key]:
        raise p.fail(key, f"{len(raw)} entries; at most {_MAX_ITEMS[key]} are allowed")
    return raw


def _items(p: _Parser, data: Mapping[str, Any], key: str, parse: Any) -> tuple[Any, ...]:
    """Parse the non-empty list `data[key]` item by item, then check its names are unique."""
    raw = _counted(p, data, key)
    if len(raw) == 0:
        raise p.fail(key, "at least one entry is needed, got an empty list")
    items = tuple(parse(p, item, f"{key}[{i}]") for i, item in enumerate(raw))
    _unique(p, [x.name for x in items], key)
    return items


def facility_from_mapping(data: Any, source: str = "<facility>") -> Facility:
    """Validate a parsed facility file and build the `Facility`; raises `FacilityError` on the first problem.

    Checks go in file order (name, bodies, supports, sensors, floor_sensors, requirements, gravity, foundation,
    calibration),
    each list item by item, then the checks that need the whole model (inertia, unrestrained motions,
    observability).
    """
    p = _Parser(source)
    data = p.mapping(data, TOP_LEVEL, _TOP_KEYS, ("name", "bodies", "supports", "sensors"))
    name = p.name(data["name"], "name")
    if "description" in data and not isinstance(data["description"], str):
        raise p.fail("description", f"expected text, got a {_kind(data['description'])}")
    bodies = _items(p, data, "bodies", _body)
    supports = _items(p, data, "supports", _support)
    sensors = _items(p, data, "sensors", _sensor)
    _unique(p, [absolute(s.topic) for s in sensors], "sensors", "topic")
    floor: tuple[Sensor, ...] = ()
    if "floor_sensors" in data:
        raw = _counted(p, data, "floor_sensors")
        floor = tuple(_sensor(p, item, f"floor_sensors[{i}]") for i, item in enumerate(raw))
        _unique(p, [s.name for s in floor], "floor_sensors")
        _unique(p, [absolute(s.topic) for s in floor], "floor_sensors", "topic")
        _distinct(p, sensors, floor)
    facility = Facility(
        name=name,
        bodies=bodies,
        supports=supports,
        sensors=sensors,
        requirements=_requirements(p, data.get("requirements", {})),
        gravity=(p.number(data["gravity"], "gravity", positive=True, limit=lim.GRAVITY_M_S2) if "gravity" in data
                 else STANDARD_GRAVITY),
        source=source,
        floor_sensors=floor,
        foundation=_foundation(p, data["foundation"]) if "foundation" in data else None,
        calibration=_calibration(p, data["calibration"]) if "calibration" in data else None,
    )
    check_physics(facility)
    return facility


def check_physics(facility: Facility) -> None:
    """Checks that need the assembled model: total inertia, restrained rigid-body motions, observability."""

    p = _Parser(facility.source)
    model = RigidBodyModel.from_facility(facility, check=False)
    jeig = np.linalg.eigvalsh(model.mass_properties.inertia)
    if jeig[0] <= 1e-12 * max(jeig[-1], 1e-300):
        raise p.fail("bodies", "the parts have no rotational inertia about some axis (all point masses on a line?)")
    free = null_motions(model.K)
    if free:
        raise p.fail("supports", f"the supports leave {len(free)} rigid-body motion(s) unrestrained "
                                 f"({', '.join(free)}): the stiffness matrix is singular; add stiffness that "
                                 f"resists them")
    out = [m.frequency_hz for m in model.undamped_modes() if lim.MODE_FREQUENCY_HZ.problem(m.frequency_hz)]
    if out:
        raise p.fail("supports", f"the model predicts a rigid-body mode at {out[0]:.4g} Hz, outside "
                                 f"{lim.MODE_FREQUENCY_HZ.text()}: check the units (kg, m, N/m, N·s/m)")
    h = sensor_map(facility.sensors, model.mass_properties.cg)
    blind = null_motions(h)
    if blind:
        why = ("rotations about the one sensor's position are invisible" if len(facility.sensors) == 1 else
               "rotations about the line through the sensors are invisible")
        raise p.fail("sensors", f"the sensors observe only {6 - len(blind)} of the 6 rigid-body motions ({why}); "
                                f"use at least 3 triaxial sensors not on one line")
