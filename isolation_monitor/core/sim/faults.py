"""Faults to inject into a simulation, written as short specs (one per `--fault`), combinable.

    SPEC   := TARGET ':' ITEM (',' ITEM)*          ITEM := KEY '=' VALUE | FLAG
    VALUE  := number | x/y/z (a point or vector, m) | a support, sensor or body name

Structural faults change the model, so the ground truth is the modes after them:
    S07:kz=0.6            support S07: scale stiffness (kx, ky, kz, or k = all) and damping (cx, cy, cz, c)
    bridge:at=S20,kz=2e7  extra stiffness (N/m; k = all axes) and damping (N·s/m) from a block point to ground
                          ("short circuit"); at = x/y/z in facility coordinates or a support or sensor name
    payload:mass=2000,at=2/0/4.5[,box=1/1/1]   a body added (kg, m; box gives its inertia, else a point mass)
    move:body=slip_table,by=7/0/0              a body moved by a vector, or to=x/y/z
Sensor faults (of a block or a floor sensor) change what a sensor reports; `axis=x|y|z|xy|...` (default
all), `from=S`, `to=S` (seconds) limit them:
    A3:dead               reads exactly 0           A3:stuck        holds the reading at onset
    A3:gain=0.8           scales the reading        A3:flip         polarity reversed
    A3:bias=0.002         adds m/s²                 A3:drift=1e-5   adds m/s² per second since onset
    A3:noise=2e-5         adds white noise, m/s²/√Hz
    A3:clip=5e-4          clips at ± m/s² about the rest reading (a saturating high-gain channel)
    A3:nan=0.01[,burst=2] NaN values for that fraction of samples (in bursts of mean length S if burst given)
Message faults act on the published messages (all three axes):
    A3:dropout=0.05[,burst=1]  messages missing (fraction of samples, optionally in bursts of mean length S;
                          dropout=1: the sensor publishes nothing)
    A3:jitter=0.002       header stamps jittered (Gaussian, σ in s)
    A3:offset=0.05        header stamps offset by S (a sensor clock error)
    A3:reorder=0.02       that fraction of messages go out after the next one (stamps out of order)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from ..errors import ConfigError
from ..model.facility import Body, Facility, Support

SUPPORT_KEYS = ("kx", "ky", "kz", "k", "cx", "cy", "cz", "c")
VALUE_KINDS = ("dead", "stuck", "gain", "flip", "bias", "drift", "noise", "clip", "nan")
MESSAGE_KINDS = ("dropout", "jitter", "offset", "reorder")
SENSOR_KINDS = VALUE_KINDS + MESSAGE_KINDS
_FLAGS = ("dead", "stuck", "flip")
_RESERVED = ("bridge", "payload", "move")


class FaultSpecError(ConfigError):
    """A fault spec cannot be understood or does not fit the facility."""

    def __init__(self, spec: str, message: str) -> None:
        super().__init__(f"fault {spec!r}: {message}")


@dataclass(frozen=True)
class SupportFault:
    """Support stiffness and damping scaled per support axis."""

    spec: str
    support: str
    stiffness_scale: tuple[float, float, float]
    damping_scale: tuple[float, float, float]


@dataclass(frozen=True)
class BridgeFault:
    """Extra spring/damper from a block point to the ground."""

    spec: str
    position: tuple[float, float, float]
    stiffness: tuple[float, float, float]
    damping: tuple[float, float, float]


@dataclass(frozen=True)
class PayloadFault:
    """A body added to the isolated mass."""

    spec: str
    mass: float
    position: tuple[float, float, float]
    box: tuple[float, float, float] | None


@dataclass(frozen=True)
class MoveFault:
    """A body of the facility moved by `offset`."""

    spec: str
    body: str
    offset: tuple[float, float, float]


@dataclass(frozen=True)
class SensorFault:
    """A fault of one sensor's output or messages, active for start_s <= t < end_s."""

    spec: str
    sensor: str
    kind: str
    value: float = 0.0
    axes: tuple[int, ...] = (0, 1, 2)
    start_s: float = 0.0
    end_s: float = math.inf
    burst_s: float = 0.0


Fault = SupportFault | BridgeFault | PayloadFault | MoveFault | SensorFault
STRUCTURAL = (SupportFault, BridgeFault, PayloadFault, MoveFault)


def _three(values: Iterable[float]) -> tuple[float, float, float]:
    """Three plain floats (a point or a per-axis value)."""
    x, y, z = (float(v) for v in values)
    return x, y, z


def fault_to_dict(fault: Fault) -> dict[str, Any]:
    """JSON-ready description (the spec plus its parsed fields)."""
    out: dict[str, Any] = {"type": type(fault).__name__}
    for k, v in fault.__dict__.items():
        out[k] = (list(v) if isinstance(v, tuple) else None if isinstance(v, float) and math.isinf(v) else v)
    return out


# --------------------------------------------------------------------------------------------------------
# Parsing

class _Spec:
    """One spec being parsed: its items as an ordered mapping, with errors naming the spec."""

    def __init__(self, spec: str) -> None:
        self.spec = spec
        if ":" not in spec:
            raise self.fail("expected TARGET:ITEM[,ITEM...], e.g. S07:kz=0.6 or A3:dead")
        target, _, rest = spec.partition(":")
        self.target = target.strip()
        self.items: dict[str, str | None] = {}
        for raw in rest.split(","):
            key, eq, value = raw.strip().partition("=")
            if not key:
                raise self.fail("empty item (two commas, or a comma at the end?)")
            if key in self.items:
                raise self.fail(f"{key!r} given twice")
            self.items[key] = value.strip() if eq else None

    def fail(self, message: str) -> FaultSpecError:
        return FaultSpecError(self.spec, message)

    def allow(self, keys: Sequence[str]) -> None:
        for k in self.items:
            if k not in keys:
                raise self.fail(f"unknown item {k!r}; expected {', '.join(keys)}")

    def number(self, key: str, *, positive: bool = False, nonnegative: bool = False,
               default: float | None = None) -> float:
        raw = self.items.get(key)
        if raw is None:
            if key in self.items:
                raise self.fail(f"{key} needs a value ({key}=NUMBER)")
            if default is None:
                raise self.fail(f"missing {key}=NUMBER")
            return default
        try:
            x = float(raw)
        except ValueError:
            raise self.fail(f"{key}={raw!r} is not a number") from None
        if not math.isfinite(x) or (positive and x <= 0) or (nonnegative and x < 0):
            kind = "positive" if positive else "non-negative" if nonnegative else "finite"
            raise self.fail(f"{key} must be {kind}, got {raw}")
        return x

    def vector(self, key: str) -> tuple[float, float, float]:
        raw = self.items.get(key) or ""
        parts = raw.split("/")
        try:
            vec = [float(p) for p in parts]
        except ValueError:
            vec = []
        if len(vec) != 3 or not all(math.isfinite(v) for v in vec):
            raise self.fail(f"{key} must be x/y/z in metres, got {raw!r}")
        return _three(vec)

    def point(self, key: str, facility: Facility) -> tuple[float, float, float]:
        """x/y/z, or the position of a named support or sensor."""
        raw = self.items.get(key)
        if raw is None:
            raise self.fail(f"missing {key}=x/y/z (or a support or sensor name)")
        places = [(s.name, s.position) for s in facility.supports] + [(s.name, s.position) for s in facility.sensors]
        for name, position in places:
            if name == raw:
                return _three(position)
        if "/" not in raw:
            raise self.fail(f"{key}={raw!r} is neither x/y/z nor a support or sensor name")
        return self.vector(key)


def _support_fault(p: _Spec) -> SupportFault:
    p.allow(SUPPORT_KEYS)
    if not p.items:
        raise p.fail(f"give at least one scale factor: {', '.join(SUPPORT_KEYS)}")
    k = [p.number("k", nonnegative=True, default=1.0)] * 3
    c = [p.number("c", nonnegative=True, default=1.0)] * 3
    for a, ax in enumerate("xyz"):
        k[a] *= p.number(f"k{ax}", nonnegative=True, default=1.0)
        c[a] *= p.number(f"c{ax}", nonnegative=True, default=1.0)
    return SupportFault(p.spec, p.target, _three(k), _three(c))


def _axis_values(p: _Spec, base: str) -> tuple[float, float, float]:
    v = [p.number(base, nonnegative=True, default=0.0)] * 3
    for a, ax in enumerate("xyz"):
        if f"{base}{ax}" in p.items:
            v[a] = p.number(f"{base}{ax}", nonnegative=True)
    return _three(v)


def _bridge(p: _Spec, facility: Facility) -> BridgeFault:
    p.allow(("at", *SUPPORT_KEYS))
    k, c = _axis_values(p, "k"), _axis_values(p, "c")
    if not any(k) and not any(c):
        raise p.fail("give the bridge's stiffness (k=N/m for all axes, or kx/ky/kz) or damping (c, cx, cy, cz)")
    return BridgeFault(p.spec, p.point("at", facility), k, c)


def _payload(p: _Spec, facility: Facility) -> PayloadFault:
    p.allow(("mass", "at", "box"))
    box = None
    if "box" in p.items:
        box = p.vector("box")
        if min(box) <= 0:
            raise p.fail("box sizes must be positive")
    return PayloadFault(p.spec, p.number("mass", positive=True), p.point("at", facility), box)


def _move(p: _Spec, facility: Facility) -> MoveFault:
    p.allow(("body", "by", "to"))
    name = p.items.get("body")
    bodies = {b.name: b for b in facility.bodies}
    if name not in bodies:
        raise p.fail(f"body={name or ''} is not a body of the facility; bodies are {', '.join(bodies)}")
    if ("by" in p.items) == ("to" in p.items):
        raise p.fail("give exactly one of by=dx/dy/dz or to=x/y/z")
    offset = p.vector("by") if "by" in p.items else _three(np.asarray(p.vector("to")) - bodies[name].center)
    return MoveFault(p.spec, name, offset)


def _sensor_fault(p: _Spec) -> SensorFault:
    kinds = [k for k in p.items if k in SENSOR_KINDS]
    if len(kinds) != 1:
        raise p.fail(f"give exactly one sensor fault kind: {', '.join(SENSOR_KINDS)}")
    kind = kinds[0]
    extra = ["from", "to"]
    if kind in VALUE_KINDS:
        extra.append("axis")
    if kind in ("nan", "dropout"):
        extra.append("burst")
    p.allow([kind, *extra])
    if kind in _FLAGS:
        if p.items[kind] is not None:
            raise p.fail(f"{kind} takes no value")
        value = 0.0
    elif kind in ("nan", "dropout", "reorder"):
        value = p.number(kind, nonnegative=True)
        if value > 1:
            raise p.fail(f"{kind} is a fraction of samples (0 to 1), got {value:g}")
    elif kind in ("noise", "clip", "jitter"):
        value = p.number(kind, positive=True)
    else:
        value = p.number(kind)
    axes: tuple[int, ...] = (0, 1, 2)
    if "axis" in p.items:
        raw = p.items["axis"] or ""
        if not raw or any(c not in "xyz" for c in raw) or len(set(raw)) != len(raw):
            raise p.fail(f"axis must be letters from xyz (e.g. z or xy), got {raw!r}")
        axes = tuple(sorted("xyz".index(c) for c in raw))
    start = p.number("from", nonnegative=True, default=0.0)
    end = p.number("to", positive=True, default=math.inf)
    if end <= start:
        raise p.fail(f"to={end:g} must be after from={start:g}")
    burst = p.number("burst", positive=True) if "burst" in p.items else 0.0
    return SensorFault(p.spec, p.target, kind, value, axes, start, end, burst)


def parse_fault(spec: str, facility: Facility) -> Fault:
    """Parse one spec against the facility (names must exist); FaultSpecError with one line otherwise."""
    p = _Spec(spec.strip())
    if p.target == "bridge":
        return _bridge(p, facility)
    if p.target == "payload":
        return _payload(p, facility)
    if p.target == "move":
        return _move(p, facility)
    is_support = p.target in facility.support_names
    is_sensor = p.target in facility.sensor_names or p.target in facility.floor_sensor_names
    if is_support and is_sensor:
        raise p.fail(f"{p.target!r} names both a support and a sensor")
    if is_support:
        return _support_fault(p)
    if is_sensor:
        return _sensor_fault(p)
    sensors = ", ".join(facility.sensor_names + facility.floor_sensor_names)
    raise p.fail(f"unknown target {p.target!r}; expected a support ({facility.support_names[0]}...), a sensor "
                 f"({sensors}) or one of {', '.join(_RESERVED)}")


def parse_faults(specs: Sequence[str], facility: Facility) -> tuple[Fault, ...]:
    """Parse several specs, in order."""
    return tuple(parse_fault(s, facility) for s in specs)


# --------------------------------------------------------------------------------------------------------
# Structural faults

def apply_structural(facility: Facility, faults: Sequence[Fault]) -> Facility:
    """The facility after the structural faults (sensor faults are ignored here)."""
    supports = list(facility.supports)
    bodies = list(facility.bodies)
    for n, f in enumerate(faults):
        if isinstance(f, SupportFault):
            i = facility.support_names.index(f.support)
            s = supports[i]
            supports[i] = replace(s, stiffness=s.stiffness * np.asarray(f.stiffness_scale),
                                  damping=s.damping * np.asarray(f.damping_scale))
        elif isinstance(f, BridgeFault):
            supports.append(Support(name=f"bridge{n + 1}", position=np.asarray(f.position),
                                    stiffness=np.asarray(f.stiffness), damping=np.asarray(f.damping)))
        elif isinstance(f, PayloadFault):
            if f.box is None:
                inertia = np.zeros((3, 3))
            else:
                a, b, c = f.box
                inertia = f.mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
            bodies.append(Body(name=f"payload{n + 1}", mass=f.mass, center=np.asarray(f.position), inertia=inertia))
        elif isinstance(f, MoveFault):
            i = [b.name for b in bodies].index(f.body)
            bodies[i] = replace(bodies[i], center=bodies[i].center + np.asarray(f.offset))
    return facility.with_supports(supports).with_bodies(bodies)


# --------------------------------------------------------------------------------------------------------
# Sensor and message faults

class SensorMessages(NamedTuple):
    """One sensor's published messages in publication order: send times (s, non-decreasing), header stamps (s)
    and readings (m, 3). A named tuple, so `send_t, stamp, xyz = chunk.messages(i)` works."""

    send_t: np.ndarray
    stamp: np.ndarray
    xyz: np.ndarray


class _Bursts:
    """On/off process in time: bursts of exponential length (mean `mean_s`) covering `fraction` of the time,
    generated lazily so the result does not depend on how time is chunked."""

    def __init__(self, rng: np.random.Generator, fraction: float, mean_s: float) -> None:
        self.rng = rng
        self.mean_on = mean_s
        self.mean_off = mean_s * (1 - fraction) / fraction if fraction > 0 else math.inf
        self.always = fraction >= 1
        self.intervals: list[tuple[float, float]] = []
        self.cursor = 0.0

    def mask(self, t: np.ndarray) -> np.ndarray:
        out = np.full(t.shape, self.always)
        if not t.size or self.always or math.isinf(self.mean_off):
            return out
        while self.cursor <= t[-1]:
            start = self.cursor + self.rng.exponential(self.mean_off)
            end = start + self.rng.exponential(self.mean_on)
            self.intervals.append((start, end))
            self.cursor = end
        for a, b in self.intervals:
            out |= (t >= a) & (t < b)
        self.intervals = [(a, b) for a, b in self.intervals if b > t[-1]]
        return out


class SensorFaultInjector:
    """Applies sensor and message faults to successive output chunks (stateful: stuck values, bursts, held-back
    messages), deterministic for a seed whatever the chunking. It serves the sensors `names` (the data columns,
    in order: the block sensors, or the floor sensors) and ignores faults of other sensors."""

    def __init__(self, faults: Sequence[Fault], names: Sequence[str], fs: float, rest: np.ndarray,
                 seed: np.random.SeedSequence) -> None:
        self.names = tuple(names)
        self.faults = tuple(f for f in faults if isinstance(f, SensorFault) and f.sensor in self.names)
        self.fs = fs
        self.rest = np.asarray(rest, float)
        seqs = seed.spawn(len(self.faults))
        self._rng = [np.random.default_rng(s) for s in seqs]
        self._bursts = [_Bursts(r, f.value, f.burst_s) if f.kind in ("nan", "dropout") and f.burst_s > 0 else None
                        for f, r in zip(self.faults, self._rng, strict=True)]
        self._stuck: list[np.ndarray | None] = [None] * len(self.faults)
        self._held: list[tuple[float, np.ndarray] | None] = [None] * len(self.names)  # reorder carry-over

    @property
    def active(self) -> bool:
        return bool(self.faults)

    def _window(self, f: SensorFault, t: np.ndarray) -> np.ndarray:
        return (t >= f.start_s) & (t < f.end_s)

    def apply(self, t: np.ndarray, data: np.ndarray, resolution: float = 0.0,
              ) -> tuple[np.ndarray, tuple[SensorMessages, ...]]:
        """Faulted data (n, 3·n_sensors; NaN where a message is missing) and each sensor's published messages.

        Value faults act on the analogue reading, then the ADC quantises to `resolution` (m/s², 0 = none),
        then message faults decide what is published and with which stamp."""
        data = data.copy()
        n = t.size
        present = np.ones((n, len(self.names)), bool)
        stamps = np.repeat(t[:, None], len(self.names), axis=1)
        reorder = [np.zeros(n, bool) for _ in self.names]
        for k, f in enumerate(self.faults):
            s = self.names.index(f.sensor)
            cols = [3 * s + a for a in f.axes]
            on = self._window(f, t)
            rng = self._rng[k]
            block = data[:, cols]
            if f.kind == "dead":
                block[on] = 0.0
            elif f.kind == "stuck":
                if on.any():
                    if self._stuck[k] is None:
                        self._stuck[k] = block[np.argmax(on)].copy()
                    block[on] = self._stuck[k]
            elif f.kind == "gain":
                block[on] *= f.value
            elif f.kind == "flip":
                block[on] *= -1.0
            elif f.kind == "bias":
                block[on] += f.value
            elif f.kind == "drift":
                block[on] += f.value * (t[on] - f.start_s)[:, None]
            elif f.kind == "noise":
                draw = rng.standard_normal(block.shape) * (f.value * math.sqrt(self.fs / 2))
                block[on] += draw[on]
            elif f.kind == "clip":
                rest = self.rest[cols]
                block[on] = np.clip(block[on], rest - f.value, rest + f.value)
            elif f.kind in ("nan", "dropout"):
                bursts = self._bursts[k]
                hit = bursts.mask(t) if bursts is not None else rng.random(n) < f.value
                hit &= on
                if f.kind == "nan":
                    block[hit] = np.nan
                else:
                    present[hit, s] = False
            elif f.kind == "jitter":
                draw = rng.standard_normal(n) * f.value
                stamps[on, s] += draw[on]
            elif f.kind == "offset":
                stamps[on, s] += f.value
            elif f.kind == "reorder":
                late = rng.random(n) < f.value
                reorder[s] |= late & on
            data[:, cols] = block
        if resolution > 0:
            data = np.round(data / resolution) * resolution
        published = tuple(self._publish(s, t, stamps[:, s], data[:, 3 * s:3 * s + 3], present[:, s], reorder[s])
                          for s in range(len(self.names)))
        for s in range(len(self.names)):
            data[~present[:, s], 3 * s:3 * s + 3] = np.nan
        return data, published

    def _publish(self, s: int, t: np.ndarray, stamp: np.ndarray, xyz: np.ndarray, present: np.ndarray,
                 delay: np.ndarray) -> SensorMessages:
        """Messages in send order; a delayed message goes out right after the next present one (possibly in the
        next chunk)."""
        if not delay.any() and self._held[s] is None:
            return SensorMessages(t[present], stamp[present], xyz[present])
        send, stamps, rows = [], [], []
        held = self._held[s]
        for j in np.nonzero(present)[0]:
            send.append(t[j])
            stamps.append(stamp[j])
            rows.append(xyz[j])
            if held is not None:
                send.append(t[j])
                stamps.append(held[0])
                rows.append(held[1])
                held = None
                continue
            if delay[j]:
                held = (stamp[j], xyz[j].copy())
                send.pop()
                stamps.pop()
                rows.pop()
        self._held[s] = held
        return SensorMessages(np.asarray(send, float), np.asarray(stamps, float),
                              np.asarray(rows, float).reshape(-1, 3))
