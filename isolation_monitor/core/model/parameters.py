"""Updating parameters of a facility model: what `calibrate` may change, with the prior that keeps it physical.

A `ParameterSet` maps a vector θ onto a facility: stiffness and damping factors per axis for groups of supports
(θ = ln factor), the mass properties of a listed body (ln mass factor, centre offsets in m, ln inertia factor) and
an unlisted point mass (kg, and its position in m). θ = `prior_mean` is the design; `prior_std` is the prior's
1-σ (for a factor, ln(1 + tolerance)). `parameter_set(facility, spec)` builds one from a parsed `--parameters` file
(plain dicts and lists); docs/calibrate.md describes the keys.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from .facility import Body, Facility

AXES = "xyz"
GROUPINGS = ("all", "each", "lines", "sides", "ends", "quadrants")
KINDS = ("stiffness", "damping", "body", "unlisted_mass")
DEFAULT_TOLERANCE = 0.2  # a factor's prior 1-σ: ln(1.2), "the design within ±20 %"
DEFAULT_DAMPING_TOLERANCE = 0.5  # dampers are known less well than springs
UNLISTED_BODY_NAME = "unlisted_mass"
FloatArray = NDArray[np.float64]


class ParameterSpecError(ConfigError):
    """A --parameters file names something the facility has not, or has a bad value; names the entry."""

    def __init__(self, where: str, message: str) -> None:
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class Parameter:
    """One updating parameter. `kind`: 'stiffness' / 'damping' (factor on `axes` of the `targets` supports),
    'body_mass', 'body_inertia' (factor), 'body_center' (offset along `axes[0]`, m) of the body `targets[0]`,
    'unlisted_mass' (kg) or 'unlisted_position' (coordinate `axes[0]`, m)."""

    name: str
    kind: str
    targets: tuple[str, ...]
    axes: tuple[int, ...]
    prior_mean: float
    prior_std: float

    @property
    def is_factor(self) -> bool:
        """θ is the log of a factor on a design value."""
        return self.kind in ("stiffness", "damping", "body_mass", "body_inertia")

    @property
    def unit(self) -> str:
        return {"unlisted_mass": "kg", "unlisted_position": "m", "body_center": "m"}.get(self.kind, "")

    def value(self, theta: float) -> float:
        """The parameter in its own units: the factor for a factor, else θ itself."""
        return math.exp(theta) if self.is_factor else float(theta)


@dataclass(frozen=True)
class ParameterSet:
    """The parameters of one calibration, in order; `apply(θ)` gives the facility they describe."""

    facility: Facility
    parameters: tuple[Parameter, ...]
    unlisted_at: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the unlisted mass' position when not a parameter

    def __len__(self) -> int:
        return len(self.parameters)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def prior_mean(self) -> FloatArray:
        return np.array([p.prior_mean for p in self.parameters], float)

    @property
    def prior_std(self) -> FloatArray:
        return np.array([p.prior_std for p in self.parameters], float)

    @property
    def design(self) -> FloatArray:
        """θ of the design facility (no factor, no offset, no unlisted mass): the prior's mean."""
        return self.prior_mean

    def without(self, *kinds: str) -> ParameterSet:
        """The same set less the parameters of these kinds."""
        return replace(self, parameters=tuple(p for p in self.parameters if p.kind not in kinds))

    def has(self, kind: str) -> bool:
        return any(p.kind == kind for p in self.parameters)

    def apply(self, theta: Sequence[float] | FloatArray) -> Facility:
        """The facility with every parameter set to θ (the design at `design`)."""
        th = np.asarray(theta, float)
        if th.shape != (len(self.parameters),):
            raise ConfigError(f"expected {len(self.parameters)} parameter values, got shape {th.shape}")
        k_fac = {s.name: np.ones(3) for s in self.facility.supports}
        c_fac = {s.name: np.ones(3) for s in self.facility.supports}
        mass_fac: dict[str, float] = {}
        inertia_fac: dict[str, float] = {}
        offset: dict[str, FloatArray] = {}
        unlisted_mass, unlisted_pos = 0.0, np.array(self.unlisted_at, float)
        for p, t in zip(self.parameters, th, strict=True):
            if p.kind in ("stiffness", "damping"):
                table = k_fac if p.kind == "stiffness" else c_fac
                for name in p.targets:
                    for a in p.axes:
                        table[name][a] *= math.exp(t)
            elif p.kind == "body_mass":
                mass_fac[p.targets[0]] = mass_fac.get(p.targets[0], 1.0) * math.exp(t)
            elif p.kind == "body_inertia":
                inertia_fac[p.targets[0]] = inertia_fac.get(p.targets[0], 1.0) * math.exp(t)
            elif p.kind == "body_center":
                offset.setdefault(p.targets[0], np.zeros(3))[p.axes[0]] += t
            elif p.kind == "unlisted_mass":
                unlisted_mass = float(t)
            else:
                unlisted_pos[p.axes[0]] = t
        supports = [replace(s, stiffness=s.stiffness * k_fac[s.name], damping=s.damping * c_fac[s.name])
                    for s in self.facility.supports]
        bodies = []
        for b in self.facility.bodies:
            f_m, f_i = mass_fac.get(b.name, 1.0), inertia_fac.get(b.name, 1.0)
            bodies.append(replace(b, mass=b.mass * f_m, inertia=b.inertia * f_m * f_i,
                                  center=b.center + offset.get(b.name, np.zeros(3))))
        if self.has("unlisted_mass"):
            bodies.append(Body(UNLISTED_BODY_NAME, unlisted_mass, unlisted_pos.copy(), np.zeros((3, 3))))
        return replace(self.facility, supports=tuple(supports), bodies=tuple(bodies))


# --------------------------------------------------------------------------------------------------------
# Building a ParameterSet from a parsed --parameters file


def _number(value: Any, where: str, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise ParameterSpecError(where, f"expected a finite number, got {value!r}")
    if positive and float(value) <= 0:
        raise ParameterSpecError(where, f"must be positive, got {value!r}")
    return float(value)


def _vector(value: Any, where: str, *, positive: bool) -> FloatArray:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 3:
        raise ParameterSpecError(where, f"expected a list of 3 numbers, got {value!r}")
    return np.array([_number(v, f"{where}[{i}]", positive=positive) for i, v in enumerate(value)])


def _axes(value: Any, where: str, default: Sequence[str]) -> list[tuple[int, ...]]:
    """`axes: [x, y, z]` (a factor each) or `[xy, z]` (x and y share one factor)."""
    items = default if value is None else value
    if isinstance(items, str):
        items = [items]
    if not isinstance(items, Sequence) or not items:
        raise ParameterSpecError(where, f"expected a list of axes such as [x, y, z] or [xy, z], got {value!r}")
    out = []
    seen: set[int] = set()
    for item in items:
        text = str(item).lower()
        if not text or any(c not in AXES for c in text) or len(set(text)) != len(text):
            raise ParameterSpecError(where, f"axis {item!r}: use x, y, z or a combination such as xy or xyz")
        idx = tuple(AXES.index(c) for c in text)
        if seen & set(idx):
            raise ParameterSpecError(where, f"axis {item!r} is listed twice")
        seen |= set(idx)
        out.append(idx)
    return out


def _groups(facility: Facility, value: Any, where: str) -> list[tuple[str, tuple[str, ...]]]:
    """Named groups of supports: a grouping word or an explicit list of support names."""
    supports = facility.supports
    if isinstance(value, Sequence) and not isinstance(value, str):
        names = [str(v) for v in value]
        known = set(facility.support_names)
        for n in names:
            if n not in known:
                raise ParameterSpecError(where, f"no support named {n!r}; supports are "
                                                f"{', '.join(facility.support_names)}")
        if not names:
            raise ParameterSpecError(where, "the list of supports is empty")
        return [(",".join(names) if len(names) <= 3 else f"{names[0]}..{names[-1]}", tuple(names))]
    if value not in GROUPINGS:
        raise ParameterSpecError(where, f"expected one of {', '.join(GROUPINGS)} or a list of support names, "
                                        f"got {value!r}")
    if value == "all":
        return [("all", facility.support_names)]
    if value == "each":
        return [(s.name, (s.name,)) for s in supports]
    pos = np.array([s.position for s in supports])
    centre = _support_centre(facility)
    if value == "lines":  # supports sharing an x coordinate (the paper's "10 lines of 2")
        keys = np.round(pos[:, 0], 3)
        return [(f"x={k:+.3g}", tuple(s.name for s, kk in zip(supports, keys, strict=True) if kk == k))
                for k in sorted(set(keys.tolist()))]
    sx = np.where(pos[:, 0] >= centre[0], "+x", "-x")
    sy = np.where(pos[:, 1] >= centre[1], "+y", "-y")
    key = {"sides": sy, "ends": sx, "quadrants": np.char.add(sx, sy)}[str(value)]
    out = [(str(k), tuple(s.name for s, kk in zip(supports, key, strict=True) if kk == k))
           for k in sorted(set(key.tolist()))]
    if len(out) < 2:
        raise ParameterSpecError(where, f"the supports do not split into {value}: all lie on one side")
    return out


def _support_centre(facility: Facility) -> FloatArray:
    """Middle of the supports' footprint (what 'sides', 'ends', 'quadrants' split at)."""
    pos = np.array([s.position for s in facility.supports])
    out: FloatArray = 0.5 * (pos.min(axis=0) + pos.max(axis=0))
    return out


def _tolerance(entry: Mapping[str, Any], where: str, default: float) -> float:
    tol = _number(entry.get("tolerance", default), f"{where}.tolerance")
    return tol


def _support_parameters(facility: Facility, entry: Mapping[str, Any], kind: str, where: str,
                        default_tol: float) -> list[Parameter]:
    allowed = {kind, "axes", "tolerance"}
    _refuse_unknown(entry, allowed, where)
    default_axes = ["x", "y", "z"] if kind == "stiffness" else ["xyz"]
    tol = _tolerance(entry, where, default_tol)
    letter = "k" if kind == "stiffness" else "c"
    out = []
    for label, members in _groups(facility, entry[kind], f"{where}.{kind}"):
        for axes in _axes(entry.get("axes"), f"{where}.axes", default_axes):
            values = np.array([getattr(facility.support(n), kind) for n in members])[:, list(axes)]
            if not np.any(values > 0):
                continue  # nothing to scale (e.g. the damping of supports without dampers)
            name = f"{letter}{''.join(AXES[a] for a in axes)}[{label}]"
            out.append(Parameter(name, kind, members, axes, 0.0, math.log1p(tol)))
    if not out:
        raise ParameterSpecError(where, f"the selected supports have no {kind} on those axes to scale")
    return out


def _body_parameters(facility: Facility, entry: Mapping[str, Any], where: str, default_tol: float) -> list[Parameter]:
    _refuse_unknown(entry, {"body", "properties", "tolerance", "center_tolerance"}, where)
    name = str(entry["body"])
    if name not in {b.name for b in facility.bodies}:
        raise ParameterSpecError(f"{where}.body", f"no body named {name!r}; bodies are "
                                                  f"{', '.join(b.name for b in facility.bodies)}")
    props = entry.get("properties", ["mass"])
    props = [props] if isinstance(props, str) else list(props)
    tol = _tolerance(entry, where, default_tol)
    out = []
    for prop in props:
        if prop == "mass":
            out.append(Parameter(f"{name} mass", "body_mass", (name,), (), 0.0, math.log1p(tol)))
        elif prop == "inertia":
            out.append(Parameter(f"{name} inertia", "body_inertia", (name,), (), 0.0, math.log1p(tol)))
        elif prop == "center":
            ctol = _vector(entry.get("center_tolerance", [0.5, 0.5, 0.5]), f"{where}.center_tolerance",
                           positive=True)
            out += [Parameter(f"{name} {AXES[a]}", "body_center", (name,), (a,), 0.0, float(ctol[a]))
                    for a in range(3)]
        else:
            raise ParameterSpecError(f"{where}.properties", f"unknown property {prop!r}; use mass, inertia, center")
    return out


def _unlisted_parameters(facility: Facility, entry: Mapping[str, Any], where: str,
                         default_tol: float) -> tuple[list[Parameter], FloatArray]:
    """The unlisted point mass (kg) and, unless `fix_position`, its position; and the position it starts at."""
    _refuse_unknown(entry, {"unlisted_mass", "position", "position_tolerance", "mass_tolerance_kg", "fix_position"},
                    where)
    total = sum(b.mass for b in facility.bodies)
    sigma_m = _number(entry.get("mass_tolerance_kg", default_tol * total), f"{where}.mass_tolerance_kg")
    pos = np.array([s.position for s in facility.supports] + [s.position for s in facility.sensors])
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    centre = 0.5 * (lo + hi)
    guess = np.array([centre[0], centre[1], hi[2]])  # by default on top of the block, anywhere on it
    mean = _vector(entry["position"], f"{where}.position", positive=False) if "position" in entry else guess
    spread = np.maximum(0.5 * (hi - lo), 0.5)
    spread[2] = 1.0
    std = (_vector(entry["position_tolerance"], f"{where}.position_tolerance", positive=True)
           if "position_tolerance" in entry else spread)
    out = [Parameter("unlisted mass", "unlisted_mass", (UNLISTED_BODY_NAME,), (), 0.0, sigma_m)]
    fixed = entry.get("fix_position", False)
    if not isinstance(fixed, bool):
        raise ParameterSpecError(f"{where}.fix_position", f"expected true or false, got {fixed!r}")
    if not fixed:
        out += [Parameter(f"unlisted {AXES[a]}", "unlisted_position", (UNLISTED_BODY_NAME,), (a,), float(mean[a]),
                          float(std[a])) for a in range(3)]
    if any(b.name == UNLISTED_BODY_NAME for b in facility.bodies):
        raise ParameterSpecError(where, f"the facility already has a body named {UNLISTED_BODY_NAME!r} (calibrated "
                                        f"before?): calibrate its mass with 'body: {UNLISTED_BODY_NAME}' instead")
    return out, mean


def _refuse_unknown(entry: Mapping[str, Any], allowed: set[str], where: str) -> None:
    for k in entry:
        if k not in allowed:
            raise ParameterSpecError(f"{where}.{k}", f"unknown key {k!r}; valid here: {', '.join(sorted(allowed))}")


DEFAULT_SPEC: dict[str, Any] = {
    "parameters": [
        {"stiffness": "all", "axes": ["x", "y"]},
        {"stiffness": "quadrants", "axes": ["z"]},
        {"damping": "all"},
    ],
}


def default_spec(shapes: bool = True, damping: bool = True) -> dict[str, Any]:
    """The default parameters for what was measured, chosen by what such data can identify: kx, ky of all supports,
    kz per quadrant and an unlisted mass with its position on the block top when mode shapes were (how the
    vertical stiffness and the mass are spread shows in the shapes; `calibrate` leaves the mass out again when the
    data put it at or below zero), one kz of all supports when only frequencies were (a mass and a stiffness then
    change the frequencies alike); one damping factor when damping ratios were."""
    items: list[dict[str, Any]] = ([{"stiffness": "all", "axes": ["x", "y"]}, {"stiffness": "quadrants", "axes": ["z"]},
                                    {"unlisted_mass": {}}]
                                   if shapes else [{"stiffness": "all", "axes": ["x", "y", "z"]}])
    if damping:
        items.append({"damping": "all"})
    return {"parameters": items}


def parameter_set(facility: Facility, spec: Any = None, source: str = "--parameters") -> ParameterSet:
    """Parse a --parameters mapping into the facility's `ParameterSet`; None: `DEFAULT_SPEC` (the stiffness and
    damping factors alone; `calibrate` the command fits `default_spec(...)` of what was measured, which adds the
    unlisted mass when shapes were)."""
    spec = DEFAULT_SPEC if spec is None else spec
    if not isinstance(spec, Mapping):
        raise ParameterSpecError(source, f"expected a mapping with 'parameters: [...]', got {type(spec).__name__}")
    _refuse_unknown(spec, {"parameters", "tolerance", "damping_tolerance"}, source)
    tol = _number(spec.get("tolerance", DEFAULT_TOLERANCE), f"{source}: tolerance")
    dtol = _number(spec.get("damping_tolerance", max(tol, DEFAULT_DAMPING_TOLERANCE)), f"{source}: damping_tolerance")
    items = spec.get("parameters")
    if not isinstance(items, Sequence) or isinstance(items, str) or not items:
        raise ParameterSpecError(f"{source}: parameters", "expected a non-empty list of parameter entries")
    out: list[Parameter] = []
    unlisted_at = np.zeros(3)
    for i, entry in enumerate(items):
        where = f"{source}: parameters[{i}]"
        if not isinstance(entry, Mapping):
            raise ParameterSpecError(where, f"expected a mapping such as {{stiffness: all, axes: [z]}}, got {entry!r}")
        kinds = [k for k in KINDS if k in entry]
        if len(kinds) != 1:
            got = ", ".join(kinds) or "none"
            raise ParameterSpecError(where, f"give exactly one of {', '.join(KINDS)} (got {got})")
        kind = kinds[0]
        if kind in ("stiffness", "damping"):
            out += _support_parameters(facility, entry, kind, where, tol if kind == "stiffness" else dtol)
        elif kind == "body":
            out += _body_parameters(facility, entry, where, tol)
        else:
            params, unlisted_at = _unlisted_parameters(facility, entry, where, tol)
            out += params
    _check_overlap(out, source)
    at = (float(unlisted_at[0]), float(unlisted_at[1]), float(unlisted_at[2]))
    return ParameterSet(facility, tuple(out), at)


def _check_overlap(params: Sequence[Parameter], source: str) -> None:
    """No two parameters may scale the same value (their product would be all the data could see)."""
    seen: dict[tuple[str, str, int], str] = {}
    for p in params:
        keys = ([(p.kind, t, a) for t in p.targets for a in p.axes] if p.kind in ("stiffness", "damping")
                else [(p.kind, p.targets[0], p.axes[0] if p.axes else -1)])
        for key in keys:
            if key in seen:
                raise ParameterSpecError(source, f"{p.name} and {seen[key]} both change {key[1]}'s {p.kind}"
                                                 + (f" along {AXES[key[2]]}" if key[2] >= 0 else "")
                                                 + ": give each value to one parameter only")
            seen[key] = p.name
        if p.kind == "unlisted_mass" and any(q.kind == "unlisted_mass" and q is not p for q in params):
            raise ParameterSpecError(source, "only one unlisted_mass entry is allowed")
