"""Seeded generator of physical, randomised isolation facilities and the simulation settings that go with them.

Identification and grading must hold on blocks the project has never seen, so tests and benchmarks draw them
here instead of tuning to the bundled one. Each draw is a concrete block on springs: 50-1000 t of concrete
with 1-4 payload parts (offset, some rotated, so the inertia tensor has products of inertia), 4-40 spring
units at irregular positions (some rotated about z or tilted, horizontal and vertical stiffness differing),
viscous dampers in some units or as separate units (non-proportional damping, 1-20 % modal damping), 3-8
triaxial accelerometers (some rotated or on a side face), a sample rate of 50-1000 Hz, ambient forces and
torques on the block and ground motion, and sensor noise. `generate_facility(seed, kind)` returns a validated
`Facility` (built through `facility_from_mapping`, the same path as a YAML file) plus those settings and the
class label; `kind` forces a hard class for fixed-seed tests:

- 'random': everything drawn from the full ranges;
- 'heavy_damping': every mode 8-22 % damped (median 12-18 %), dampers as separate units;
- 'close_pair': two modes 0.3-1.0 % apart at 2-4 % damping;
- 'close_damped': two modes 1.5-3 % apart at 5-8 % damping;
- 'three_sensors': exactly three sensors;
- 'rotated_sensors': every sensor rotated, at least one on a side face;
- 'nonproportional': dampers in 2-4 spring units at the corners of the layout only (as on the seed paper's
  facility, whose four corner supports alone carry dampers), every mode 10-25 % damped: strongly
  non-proportional damping, complex mode shapes;
- 'near_pair': two modes 1-3 % apart at 2-6 % damping, dampers at 2-4 corner units only (non-proportional).

Excitation is drawn at physical levels (ground 0.3-3 µm/s²/√Hz, ambient force scaled with the mass, torque with
the size); a draw whose weakest mode would peak less than `MIN_MODAL_SNR_DB` above the sensor noise gets its
excitation raised to that floor: such a quiet site needs better sensors, and no identification can find a
mode that is not in the data. Pure numpy/scipy; the same seed and kind always give the same facility.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike

from ..errors import ConfigError
from ..model.facility import Facility
from ..model.rigid_body import Mode, RigidBodyModel, rigid_map
from ..model.validate import facility_from_mapping
from .excitation import AmbientLoad, Excitation, GroundMotion
from .simulate import SensorNoise, SimRecord, Simulator, simulate

KINDS = ("random", "heavy_damping", "close_pair", "close_damped", "three_sensors", "rotated_sensors",
         "nonproportional", "near_pair")
# When no kind is forced the class is drawn from the first six only, with these weights: a seed keeps the class
# (and so the facility) it always had; the later kinds are drawn by asking for them.
_DRAWN_KINDS = KINDS[:6]
_KIND_WEIGHTS = (0.4, 0.15, 0.15, 0.1, 0.1, 0.1)
SAMPLE_RATES_HZ = (50.0, 100.0, 125.0, 200.0, 250.0, 500.0, 1000.0)
_RATE_WEIGHTS = (0.15, 0.25, 0.1, 0.25, 0.1, 0.1, 0.05)
MIN_MODAL_SNR_DB = 15.0  # weakest mode's peak (mean over channels) above the sensor noise PSD
CONCRETE_DENSITY = 2400.0  # kg/m³
MAX_CONDITION = 100.0  # sensor layouts worse conditioned than this are redrawn (preprocess rejects 1000)
_ATTEMPTS = 60


@dataclass(frozen=True)
class GeneratedFacility:
    """A generated facility, the simulation settings that go with it, its class and the facts it was drawn to."""

    facility: Facility
    mapping: dict[str, Any]  # the plain mapping it was validated from (what a YAML file would hold)
    fs: float
    excitation: Excitation
    noise: SensorNoise
    kind: str
    seed: int
    closest_spacing_pct: float  # smallest relative distance between two adjacent modes, % of the lower one
    damping_range: tuple[float, float]  # smallest and largest modal damping ratio
    min_snr_db: float  # the weakest mode's peak above the sensor noise
    model: RigidBodyModel = field(repr=False, compare=False)

    @property
    def truth(self) -> list[Mode]:
        """The damped (complex) modes of the generated block: what identification should find."""
        return self.model.damped_modes()

    def simulator(self, seed: int = 0, **kwargs: Any) -> Simulator:
        """A streaming `Simulator` with this facility's rate, excitation and noise (keywords go to it)."""
        return Simulator(self.model, self.fs, excitation=self.excitation, noise=self.noise, seed=seed, **kwargs)

    def simulate(self, duration_s: float, seed: int = 0, **kwargs: Any) -> SimRecord:
        """A whole simulated record with this facility's settings."""
        return simulate(self.model, duration_s, self.fs, excitation=self.excitation, noise=self.noise, seed=seed,
                        **kwargs)

    def describe(self) -> str:
        """One line: name, mass, supports, sensors, rate, modes, damping, spacing, SNR."""
        f = self.facility
        freqs = [m.frequency_hz for m in self.truth]
        return (f"{f.name}: {self.model.mass_properties.mass / 1e3:.0f} t, {len(f.supports)} supports, "
                f"{len(f.sensors)} sensors, {self.fs:g} Hz, modes {min(freqs):.2f}-{max(freqs):.2f} Hz, "
                f"damping {100 * self.damping_range[0]:.1f}-{100 * self.damping_range[1]:.1f} %, closest "
                f"{self.closest_spacing_pct:.2f} %, weakest SNR {self.min_snr_db:.0f} dB")


def generate_facility(seed: int, kind: str | None = None) -> GeneratedFacility:
    """A physical random facility for `seed`; `kind` (one of KINDS) forces a class, None draws it from the seed."""
    if kind is not None and kind not in KINDS:
        raise ConfigError(f"facility kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if kind is None:
        kind = str(np.random.default_rng(seed).choice(_DRAWN_KINDS, p=_KIND_WEIGHTS))
    rng = np.random.default_rng([int(seed), KINDS.index(kind)])
    for _ in range(_ATTEMPTS):
        got = _attempt(rng, kind, int(seed))
        if got is not None:
            return got
    raise RuntimeError(f"no {kind} facility found for seed {seed} in {_ATTEMPTS} attempts")  # a generator bug


def generate_facilities(n: int, first_seed: int = 0, kinds: tuple[str, ...] | None = None) -> list[GeneratedFacility]:
    """`n` facilities from consecutive seeds; with `kinds`, cycling through those classes."""
    return [generate_facility(first_seed + i, None if kinds is None else kinds[i % len(kinds)]) for i in range(n)]


# ----------------------------------------------------------------------------------------------------------
def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _r(x: ArrayLike, digits: int = 4) -> list[float] | float:
    """Plain floats (a YAML-ready mapping), rounded to keep files readable."""
    a = np.asarray(x, float)
    if a.ndim == 0:
        return float(f"{float(a):.{digits + 2}g}")
    return [float(f"{float(v):.{digits + 2}g}") for v in a.ravel()]


@dataclass
class _Block:
    lx: float
    ly: float
    height: float
    mass: float
    bodies: list[dict[str, Any]]
    spring_z: float


def _block(rng: np.random.Generator) -> _Block:
    """Concrete block (one box, or a web with a wider flange on top) plus offset, partly rotated payload."""
    total = _loguniform(rng, 50e3, 1000e3)
    block_mass = total * rng.uniform(0.7, 0.92)
    volume = block_mass / CONCRETE_DENSITY
    ax, ay = rng.uniform(1.5, 4.0), rng.uniform(1.0, 2.5)  # length and width over height
    height = (volume / (ax * ay)) ** (1.0 / 3.0)
    lx, ly = ax * height, ay * height
    bodies: list[dict[str, Any]] = []
    if rng.random() < 0.4:  # T-section: a narrower web below, the flange on top carries the springs
        web_h, web_w = height * rng.uniform(0.5, 0.7), ly * rng.uniform(0.5, 0.7)
        web_v = lx * web_w * web_h
        flange_h = (volume - web_v) / (lx * ly)
        if flange_h < 0.3:
            return _block(rng)
        bodies.append({"name": "web", "mass": _r(block_mass * web_v / volume), "center": _r([0, 0, web_h / 2]),
                       "box": _r([lx, web_w, web_h])})
        bodies.append({"name": "flange", "mass": _r(block_mass * (1 - web_v / volume)),
                       "center": _r([0, 0, web_h + flange_h / 2]), "box": _r([lx, ly, flange_h])})
        height = web_h + flange_h
        spring_z = web_h + rng.uniform(-0.05, 0.05)  # under the flange
    else:
        bodies.append({"name": "block", "mass": _r(block_mass), "center": _r([0, 0, height / 2]),
                       "box": _r([lx, ly, height])})
        spring_z = height * rng.choice([0.0, rng.uniform(0.2, 0.7)])  # underneath, or on brackets
    payload = total - block_mass
    n_parts = int(rng.integers(1, 5))
    shares = rng.dirichlet(np.full(n_parts, 2.0))
    names = ("shaker", "slip_table", "fixture", "base_plate")
    for k in range(n_parts):
        m = payload * shares[k]
        size = (m / rng.uniform(2000.0, 7800.0)) ** (1.0 / 3.0) * rng.uniform(0.7, 1.4, 3)
        center = [rng.uniform(-0.35, 0.35) * lx, rng.uniform(-0.3, 0.3) * ly, height + size[2] / 2 + rng.uniform(0, 1)]
        body = {"name": names[k], "mass": _r(m), "center": _r(center), "box": _r(size)}
        if rng.random() < 0.6:
            body["orientation_deg"] = _r([rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(0, 90)])
        bodies.append(body)
    return _Block(lx=lx, ly=ly, height=height, mass=total, bodies=bodies, spring_z=float(spring_z))


def _layout(rng: np.random.Generator, n: int, lx: float, ly: float) -> np.ndarray:
    """(n, 2) irregular x, y positions of n spring units under a footprint lx x ly."""
    hx, hy = 0.5 * lx * rng.uniform(0.75, 0.95), 0.5 * ly * rng.uniform(0.7, 0.95)
    kind = rng.choice(["lines", "perimeter", "grid", "scatter"]) if n >= 6 else "perimeter"
    if kind == "lines":
        left = n // 2
        xs = np.concatenate([np.sort(rng.uniform(-hx, hx, left)), np.sort(rng.uniform(-hx, hx, n - left))])
        xs[[0, left - 1, left, n - 1]] = [-hx, hx, -hx, hx]  # the lines span the block
        ys = np.concatenate([np.full(left, -hy), np.full(n - left, hy)])
        pts = np.column_stack([xs, ys])
    elif kind == "perimeter":
        per = 4 * (hx + hy)
        s = (rng.uniform(0, 1) + np.arange(n) / n + rng.uniform(-0.3, 0.3, n) / n) % 1.0 * per
        pts = np.array([_on_perimeter(v, hx, hy) for v in s])
    elif kind == "grid":
        cols = max(2, round(math.sqrt(n * hx / hy)))
        rows = max(2, math.ceil(n / cols))
        gx, gy = np.meshgrid(np.linspace(-hx, hx, cols), np.linspace(-hy, hy, rows))
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        pts = pts[np.sort(rng.choice(len(pts), size=min(n, len(pts)), replace=False))]
        if len(pts) < n:
            pts = np.vstack([pts, np.column_stack([rng.uniform(-hx, hx, n - len(pts)),
                                                   rng.uniform(-hy, hy, n - len(pts))])])
    else:
        pts = np.column_stack([rng.uniform(-hx, hx, n), rng.uniform(-hy, hy, n)])
    pts = pts + rng.normal(0, 0.04, pts.shape) * [lx, ly]
    return np.asarray(np.clip(pts, [-0.5 * lx, -0.5 * ly], [0.5 * lx, 0.5 * ly]))


def _on_perimeter(s: float, hx: float, hy: float) -> tuple[float, float]:
    """Point at arc length s along the rectangle ±hx, ±hy (counter-clockwise from (-hx, -hy))."""
    for (x0, y0), (dx, dy), length in (((-hx, -hy), (1, 0), 2 * hx), ((hx, -hy), (0, 1), 2 * hy),
                                       ((hx, hy), (-1, 0), 2 * hx), ((-hx, hy), (0, -1), 2 * hy)):
        if s <= length:
            return x0 + dx * s, y0 + dy * s
        s -= length
    return -hx, -hy


def _supports(rng: np.random.Generator, block: _Block, kind: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Spring units (stiffness for a drawn heave frequency) and damper placements (unit damping, scaled later)."""
    if kind in _CORNER_DAMPED:
        return _corner_damped(rng, block, kind)
    separate = kind == "heavy_damping" or rng.random() < 0.5
    n_separate = int(rng.integers(4, 9)) if separate else 0
    n = int(rng.integers(4, 41 - n_separate))  # 4-40 units in all
    pts = _layout(rng, n, block.lx, block.ly)
    f_heave = rng.uniform(1.0, 3.0)
    kv_total = block.mass * (2 * math.pi * f_heave) ** 2
    weights = rng.lognormal(0.0, 0.15, n)
    kv = kv_total * weights / weights.sum()
    h_ratio = rng.uniform(0.4, 2.0)
    p_rot = 0.1 if kind == "close_pair" else rng.uniform(0.2, 1.0)
    aniso = 0.03 if kind == "close_pair" else 0.15
    springs = []
    for i in range(n):
        kh = kv[i] * h_ratio
        kx, ky = kh * rng.uniform(1 - aniso, 1 + aniso, 2)
        unit = {"name": f"S{i + 1:02d}", "position": _r([pts[i, 0], pts[i, 1], block.spring_z + rng.normal(0, 0.02)]),
                "stiffness": _r([kx, ky, kv[i]])}
        if rng.random() < p_rot:
            tilt = 3.0 if rng.random() < 0.3 else 0.0
            unit["orientation_deg"] = _r([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(0, 360)])
        springs.append(unit)
    n_d = n_separate or int(rng.integers(2, max(3, n // 2) + 1))
    dampers = []
    ratio = rng.uniform(0.5, 1.5)  # horizontal / vertical damping of a damper
    if separate:  # separate viscous damper units, e.g. near the corners and mid-sides
        dpts = _layout(rng, n_d, block.lx, block.ly)
        for j in range(n_d):
            c = rng.uniform(0.6, 1.4)
            dampers.append({"name": f"D{j + 1:02d}", "position": _r([dpts[j, 0], dpts[j, 1], block.spring_z]),
                            "stiffness": [0.0, 0.0, 0.0],
                            "damping": [c * ratio * rng.uniform(0.8, 1.2), c * ratio * rng.uniform(0.8, 1.2), c]})
    else:  # dampers inside some spring units
        for i in rng.choice(n, size=min(n_d, n), replace=False):
            c = rng.uniform(0.6, 1.4)
            springs[i]["damping"] = [c * ratio, c * ratio, c]
    return springs, dampers


_CORNER_DAMPED = ("nonproportional", "near_pair")


def _corner_damped(rng: np.random.Generator, block: _Block,
                   kind: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Spring units as for the other kinds, dampers (horizontal and vertical damping drawn apart) inside the 2-4
    units nearest the footprint's corners only: damping far from proportional."""
    n = int(rng.integers(4, 25))
    pts = _layout(rng, n, block.lx, block.ly)
    f_heave = rng.uniform(1.0, 3.0)
    kv = block.mass * (2 * math.pi * f_heave) ** 2 * rng.dirichlet(np.full(n, 30.0))
    h_ratio = rng.uniform(0.4, 2.0)
    aniso = 0.03 if kind == "near_pair" else 0.15
    springs = []
    for i in range(n):
        kx, ky = kv[i] * h_ratio * rng.uniform(1 - aniso, 1 + aniso, 2)
        unit = {"name": f"S{i + 1:02d}", "position": _r([pts[i, 0], pts[i, 1], block.spring_z + rng.normal(0, 0.02)]),
                "stiffness": _r([kx, ky, kv[i]])}
        if rng.random() < 0.3:
            unit["orientation_deg"] = _r([0.0, 0.0, rng.uniform(0, 360)])
        springs.append(unit)
    corners = [(sx * block.lx, sy * block.ly) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    nearest = list(dict.fromkeys(int(np.argmin(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy))) for cx, cy in corners))
    n_d = min(int(rng.integers(2, 5)), len(nearest))
    ratio = _loguniform(rng, 0.3, 3.0)  # horizontal / vertical damping of a damper
    for i in rng.permutation(nearest)[:n_d]:
        c = rng.uniform(0.6, 1.4)
        springs[int(i)]["damping"] = [c * ratio * rng.uniform(0.8, 1.2), c * ratio * rng.uniform(0.8, 1.2), c]
    return springs, []


def _sensors(rng: np.random.Generator, block: _Block, kind: str) -> list[dict[str, Any]]:
    """3-8 triaxial sensors on the top and sides, some rotated (all for 'rotated_sensors')."""
    n = 3 if kind == "three_sensors" else int(rng.integers(3, 9))
    hx, hy, top = 0.5 * block.lx, 0.5 * block.ly, block.height
    inset = rng.uniform(0.05, 0.2)
    corners = [(sx * hx * (1 - inset), sy * hy * (1 - inset)) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    chosen: list[tuple[np.ndarray, str]] = []
    for c in rng.permutation(4)[: min(n, 4)]:
        chosen.append((np.array([*corners[c], top]), "top"))
    while len(chosen) < n:
        if rng.random() < 0.5:  # on a side face, half way up
            face = int(rng.integers(4))
            x = rng.uniform(-hx, hx) if face in (2, 3) else (hx if face == 0 else -hx)
            y = rng.uniform(-hy, hy) if face in (0, 1) else (hy if face == 2 else -hy)
            chosen.append((np.array([x, y, top * rng.uniform(0.4, 0.9)]), "side"))
        else:
            chosen.append((np.array([rng.uniform(-hx, hx), rng.uniform(-hy, hy), top]), "top"))
    if kind == "rotated_sensors" and not any(where == "side" for _, where in chosen):
        p, _ = chosen[-1]
        chosen[-1] = (np.array([hx, p[1], top * 0.7]), "side")
    out = []
    p_rot = 1.0 if kind == "rotated_sensors" else 0.3
    for i, (p, where) in enumerate(chosen):
        s = {"name": f"A{i + 1}", "topic": f"/isolation_block/a{i + 1}/imu", "position": _r(p)}
        if where == "side":  # sensor z along the outward normal of its face, then any roll about it
            if abs(abs(p[0]) - hx) < 1e-9:
                s["orientation_deg"] = _r([rng.uniform(0, 360), 90.0 * np.sign(p[0]), 0.0])
            else:
                s["orientation_deg"] = _r([-90.0 * np.sign(p[1]), 0.0, rng.uniform(0, 360)])
        elif rng.random() < p_rot:
            yaw = rng.uniform(0, 360) if rng.random() < 0.5 else 90.0 * rng.integers(1, 4)
            roll = 180.0 if rng.random() < 0.15 else rng.uniform(-5, 5)
            s["orientation_deg"] = _r([roll, rng.uniform(-5, 5), yaw])
        out.append(s)
    return out


def _mapping(name: str, block: _Block, springs: list[dict[str, Any]], dampers: list[dict[str, Any]],
             sensors: list[dict[str, Any]], c_scale: float, top_hz: float, limit_factor: float) -> dict[str, Any]:
    supports = [dict(s) for s in springs]
    for s in supports:
        if "damping" in s:
            s["damping"] = _r(np.asarray(s["damping"]) * c_scale)
    for d in dampers:
        supports.append({**d, "damping": _r(np.asarray(d["damping"]) * c_scale)})
    limit = math.ceil(10 * top_hz * limit_factor) / 10
    return {"name": name, "description": "generated by isolation_monitor.core.sim.generator",
            "bodies": block.bodies, "supports": supports, "sensors": sensors,
            "requirements": {"max_frequency_hz": limit, "transmissibility_db": -20.0,
                             "test_band_hz": [max(5.0, 2 * limit), 2000.0]}}


def _modal(m: np.ndarray, k: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequencies (Hz, ascending) and damping ratios of the oscillating modes of M, K, C."""
    minv = np.linalg.inv(m)
    a = np.block([[np.zeros((6, 6)), np.eye(6)], [-minv @ k, -minv @ c]])
    lam = np.linalg.eigvals(a)
    lam = lam[lam.imag > 1e-9 * np.abs(lam).max()]
    lam = lam[np.argsort(np.abs(lam))]
    return np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)


def _axis_stiffness(model: RigidBodyModel) -> np.ndarray:
    """(3, 6, 6): the stiffness matrix split by the supports' own axes, K = Σ_a K_a (to scale one axis fast)."""
    out = np.zeros((3, 6, 6))
    cg = model.mass_properties.cg
    for s in model.facility.supports:
        t = rigid_map(s.position - cg)
        for a in range(3):
            e = t.T @ s.rotation[:, a]
            out[a] += s.stiffness[a] * np.outer(e, e)
    return out


def _scale_damping(m: np.ndarray, k: np.ndarray, c1: np.ndarray, target: float) -> float | None:
    """Damper scale that puts the median modal damping at `target` (None if the model loses a mode)."""
    scale = 1.0
    for _ in range(8):
        f, z = _modal(m, k, scale * c1)
        if f.size < 6 or not np.all(z > 0):
            return None
        med = float(np.median(z))
        if abs(med / target - 1) < 0.01:
            break
        scale *= target / med
    return scale


def closest_spacing(frequency_hz: np.ndarray) -> float:
    """Smallest (f_{i+1} − f_i) / f_i over adjacent modes, as a fraction."""
    f = np.sort(np.asarray(frequency_hz, float))
    return float(np.min(np.diff(f) / f[:-1])) if f.size > 1 else float("inf")


_KNOBS = ((0,), (1,), (0, 1), (2,))  # the spring axes scaled together to bring two modes close


def _tune_spacing(m: np.ndarray, k_axes: np.ndarray, c: np.ndarray, target: float) -> np.ndarray | None:
    """Per spring axis, the stiffness factor (all units alike; local x, y, both, or z) that puts two modes
    `target` apart; the crossing nearest the drawn stiffness wins. None if no knob reaches the target."""
    best = None
    grid = np.exp(np.linspace(-0.5, 0.5, 41))
    for axes in _KNOBS:
        def gap(s: float, axes: tuple[int, ...] = axes) -> float:
            factors = np.ones(3)
            factors[list(axes)] = s
            f, _ = _modal(m, np.einsum("a,aij->ij", factors, k_axes), c)
            return closest_spacing(f) - target if f.size == 6 else 1.0

        g = np.array([gap(s) for s in grid])
        for i in np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]:
            s = scipy.optimize.brentq(gap, grid[i], grid[i + 1], xtol=1e-7)
            if best is None or abs(math.log(s)) < abs(math.log(best[0])):
                best = (s, axes)
    if best is None:
        return None
    factors = np.ones(3)
    factors[list(best[1])] = best[0]
    return factors


def sensor_condition(model: RigidBodyModel) -> float:
    """Condition number of the sensor map with rotations scaled by the sensors' RMS lever arm about the CG."""
    h = model.sensor_map()
    arm = np.array([s.position for s in model.facility.sensors]) - model.mass_properties.cg
    lever = float(np.sqrt(np.mean(np.sum(arm * arm, axis=1)))) or 1.0
    return float(np.linalg.cond(np.hstack([h[:, :3], h[:, 3:] / lever])))


def modal_snr_db(model: RigidBodyModel, excitation: Excitation, noise: SensorNoise) -> np.ndarray:
    """Per damped mode, its response PSD at resonance (mean over the sensor channels) over the sensor noise PSD,
    dB: |C φ_r|²/n · (ψ_rᵀ B S_u B ψ_r*) / (Re λ_r)² from the complex modal decomposition of Eq. 11."""
    a, b_force = model.state_matrices()
    g = np.vstack([np.eye(3), np.zeros((3, 3))])
    b = np.hstack([np.vstack([np.zeros((6, 3)), -g]), b_force])
    s = model.sensor_map()
    cy = s @ np.linalg.inv(model.M) @ np.hstack([-model.K, -model.C])
    su = np.diag(np.square(np.concatenate([excitation.ground.asd, excitation.ambient.force_asd,
                                           excitation.ambient.torque_asd])))
    lam, vec = np.linalg.eig(a)
    vinv = np.linalg.inv(vec)
    out = []
    for r in np.argsort(np.abs(lam)):
        if lam[r].imag <= 1e-9 * np.abs(lam).max():
            continue
        c, bb = cy @ vec[:, r], vinv[r] @ b
        peak = np.sum(np.abs(c) ** 2) / c.size * float(np.real(bb @ su @ bb.conj())) / lam[r].real ** 2
        out.append(10 * math.log10(max(peak, 1e-300) / max(noise.asd, 1e-300) ** 2))
    return np.array(out)


def _excitation(rng: np.random.Generator, block: _Block) -> tuple[Excitation, SensorNoise]:
    g0 = _loguniform(rng, 0.3e-6, 3e-6)
    ground = GroundMotion(asd=(g0 * rng.uniform(0.7, 1.3), g0 * rng.uniform(0.7, 1.3), g0 * rng.uniform(0.5, 1.5)))
    f0 = 8.0 * block.mass / 350e3 * _loguniform(rng, 0.3, 3.0)
    size = math.sqrt(block.lx * block.ly)
    force = _three(f0 * rng.uniform(0.6, 1.4) for _ in range(3))
    torque = _three(f0 * size * rng.uniform(0.2, 0.6) for _ in range(3))
    return (Excitation(ground=ground, ambient=AmbientLoad(force_asd=force, torque_asd=torque)),
            SensorNoise(asd=_loguniform(rng, 0.3, 2.0) * 9.80665e-6))


def _three(values: Iterable[float]) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def _raised(ex: Excitation, factor: float) -> Excitation:
    """The same excitation with every amplitude spectral density times `factor`."""
    g, a = ex.ground, ex.ambient
    return Excitation(ground=GroundMotion(asd=_three(factor * x for x in g.asd), band_hz=g.band_hz),
                      ambient=AmbientLoad(force_asd=_three(factor * x for x in a.force_asd),
                                          torque_asd=_three(factor * x for x in a.torque_asd), band_hz=a.band_hz),
                      shaker=ex.shaker)


_DAMPING = {"heavy_damping": (0.12, 0.18), "close_pair": (0.02, 0.04), "close_damped": (0.05, 0.08),
            "nonproportional": (0.13, 0.19), "near_pair": (0.02, 0.05)}
_SPACING = {"close_pair": (0.003, 0.010), "close_damped": (0.015, 0.030), "near_pair": (0.010, 0.030)}
_DAMPING_SPAN = {"nonproportional": (0.10, 0.25)}  # every mode's damping within this span


def _attempt(rng: np.random.Generator, kind: str, seed: int) -> GeneratedFacility | None:
    """One draw; None when it misses its class targets or is unphysical (the caller draws again)."""
    block = _block(rng)
    springs, dampers = _supports(rng, block, kind)
    sensors = _sensors(rng, block, kind)
    limit_factor = rng.uniform(1.2, 1.5)
    name = f"generated-{kind.replace('_', '-')}-{seed}"
    band = _DAMPING.get(kind)
    target = rng.uniform(*band) if band is not None else _loguniform(rng, 0.01, 0.15)
    try:
        base = RigidBodyModel.from_facility(facility_from_mapping(_mapping(name, block, springs, dampers, sensors,
                                                                           1.0, 10.0, 1.0)))
    except ValueError:
        return None
    k_axes = _axis_stiffness(base)
    c_scale = _scale_damping(base.M, base.K, base.C, target)
    if c_scale is None:
        return None
    factors = np.ones(3)
    if kind in _SPACING:
        tuned = _tune_spacing(base.M, k_axes, c_scale * base.C, rng.uniform(*_SPACING[kind]))
        if tuned is None:
            return None
        factors = tuned
        springs = [{**u, "stiffness": _r(np.asarray(u["stiffness"]) * factors)} for u in springs]
    f, z = _modal(base.M, np.einsum("a,aij->ij", factors, k_axes), c_scale * base.C)
    if f.size != 6 or f.min() < 0.5 or f.max() > 8.0:
        return None
    z_lo, z_hi = _DAMPING_SPAN.get(kind, (0.08 if kind == "heavy_damping" else 0.005, 0.22))
    if z.min() < z_lo or z.max() > z_hi:
        return None
    spacing = closest_spacing(f)
    if kind in _SPACING and not _SPACING[kind][0] * 0.99 <= spacing <= _SPACING[kind][1] * 1.01:
        return None
    if kind in ("close_pair", "close_damped", "near_pair") and band is not None:
        lo, hi = band
        pair = int(np.argmin(np.diff(f) / f[:-1]))
        if not (lo * 0.7 <= z[pair:pair + 2].min() and z[pair:pair + 2].max() <= hi * 1.4):
            return None
    mapping = _mapping(name, block, springs, dampers, sensors, c_scale, float(f.max()), limit_factor)
    try:
        facility = facility_from_mapping(mapping, source=f"<{name}>")
    except ValueError:
        return None
    model = RigidBodyModel.from_facility(facility)
    if sensor_condition(model) > MAX_CONDITION:
        return None
    f_final = np.array([md.frequency_hz for md in model.damped_modes()])
    z_final = np.array([md.damping_ratio for md in model.damped_modes()])
    spacing = closest_spacing(f_final)  # the mapping rounds to 6 digits; report what the facility has
    fs = float(rng.choice(SAMPLE_RATES_HZ, p=_RATE_WEIGHTS))
    if fs < 5.0 * f.max():  # the analysis band (2x the top mode) needs fs >= 2x band, with margin
        fs = next(r for r in SAMPLE_RATES_HZ if r >= 5.0 * f.max())
    excitation, noise = _excitation(rng, block)
    snr = modal_snr_db(model, excitation, noise)
    if snr.min() < MIN_MODAL_SNR_DB:
        excitation = _raised(excitation, 10 ** ((MIN_MODAL_SNR_DB - snr.min()) / 20))
        snr = modal_snr_db(model, excitation, noise)
    return GeneratedFacility(facility=facility, mapping=mapping, fs=fs, excitation=excitation, noise=noise, kind=kind,
                             seed=seed, closest_spacing_pct=100 * spacing,
                             damping_range=(float(z_final.min()), float(z_final.max())), min_snr_db=float(snr.min()),
                             model=model)


__all__ = ["KINDS", "MIN_MODAL_SNR_DB", "SAMPLE_RATES_HZ", "GeneratedFacility", "closest_spacing",
           "generate_facilities", "generate_facility", "modal_snr_db"]
