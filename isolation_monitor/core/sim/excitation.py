"""What drives the simulated block: ground motion, ambient loads on the block and the shaker (frozen, validated)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError


def _vec3(value: Sequence[float], what: str, *, nonnegative: bool = True) -> tuple[float, float, float]:
    arr = np.asarray(value, float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or (nonnegative and np.any(arr < 0)):
        raise ConfigError(f"{what} must be 3 finite{' non-negative' if nonnegative else ''} numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _band(band: tuple[float, float] | None, what: str) -> tuple[float, float] | None:
    if band is None:
        return None
    lo, hi = (float(b) for b in band)
    if not (0 <= lo < hi) or not math.isfinite(hi):
        raise ConfigError(f"{what} band must be (low, high) Hz with 0 <= low < high, got {band!r}")
    return (lo, hi)


@dataclass(frozen=True)
class GroundMotion:
    """Ground acceleration in facility x, y, z: random (one-sided ASD, m/s²/√Hz, white or band-limited to
    `band_hz`) plus an optional sine of `sine_hz` with amplitudes `sine_amplitude` (m/s²)."""

    asd: tuple[float, float, float] = (1.0e-6, 1.0e-6, 1.0e-6)
    band_hz: tuple[float, float] | None = (0.2, 20.0)
    sine_hz: float = 0.0
    sine_amplitude: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "asd", _vec3(self.asd, "ground asd"))
        amp = _vec3(self.sine_amplitude, "ground sine_amplitude", nonnegative=False)
        object.__setattr__(self, "sine_amplitude", amp)
        object.__setattr__(self, "band_hz", _band(self.band_hz, "ground"))
        if not (math.isfinite(self.sine_hz) and self.sine_hz >= 0):
            raise ConfigError(f"ground sine_hz must be >= 0, got {self.sine_hz!r}")


@dataclass(frozen=True)
class AmbientLoad:
    """Random forces (N/√Hz along x, y, z) and torques (N·m/√Hz about x, y, z) on the block at its CG, from
    machinery, people and air; band-limited to `band_hz` (None = white). The torques are what excite yaw."""

    force_asd: tuple[float, float, float] = (8.0, 8.0, 8.0)
    torque_asd: tuple[float, float, float] = (15.0, 20.0, 30.0)
    band_hz: tuple[float, float] | None = (0.2, 20.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "force_asd", _vec3(self.force_asd, "ambient force_asd"))
        object.__setattr__(self, "torque_asd", _vec3(self.torque_asd, "ambient torque_asd"))
        object.__setattr__(self, "band_hz", _band(self.band_hz, "ambient"))


SHAKER_KINDS = ("off", "random", "sweep", "sine")


@dataclass(frozen=True)
class Shaker:
    """Reaction force of the shaker on the block at `position` (default: the body named 'shaker', else the CG)
    along `direction` (unit vector, facility axes).

    kind 'random': band-limited random force with ASD `force_asd` (N/√Hz) over `band_hz` (its top clipped to
    0.9 × the internal Nyquist frequency: above the output band it would be filtered out anyway; 48 dB/octave
    below the lower edge, like a controller's drive, see SHAKER_EDGE_ORDER);
    'sweep': logarithmic sine sweep of amplitude `amplitude_n` from `sweep_hz[0]` to `sweep_hz[1]` and back at
    `sweep_oct_per_min`, repeating, phase-continuous; 'sine': fixed sine at `frequency_hz`. The shaker switches on at
    `start_s` (sweep phase 0 there; None = running all along, also through the settling time, so the response
    is in steady state at t = 0) and off at `stop_s` (None = never).
    """

    kind: str = "off"
    position: tuple[float, float, float] | None = None
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    force_asd: float = 100.0
    band_hz: tuple[float, float] | None = (5.0, 2000.0)
    amplitude_n: float = 1000.0
    frequency_hz: float = 10.0
    sweep_hz: tuple[float, float] = (5.0, 2000.0)
    sweep_oct_per_min: float = 2.0
    start_s: float | None = None
    stop_s: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in SHAKER_KINDS:
            raise ConfigError(f"shaker kind must be one of {', '.join(SHAKER_KINDS)}, got {self.kind!r}")
        d = np.asarray(_vec3(self.direction, "shaker direction", nonnegative=False))
        if np.linalg.norm(d) == 0:
            raise ConfigError("shaker direction must not be the zero vector")
        object.__setattr__(self, "direction", tuple(float(x) for x in d / np.linalg.norm(d)))
        if self.position is not None:
            object.__setattr__(self, "position", _vec3(self.position, "shaker position", nonnegative=False))
        object.__setattr__(self, "band_hz", _band(self.band_hz, "shaker"))
        lo, hi = self.sweep_hz
        if not (0 < lo < hi) or self.sweep_oct_per_min <= 0:
            raise ConfigError(f"shaker sweep needs 0 < start < stop Hz and a positive rate, got {self.sweep_hz!r}, "
                              f"{self.sweep_oct_per_min!r} oct/min")
        if self.force_asd < 0 or self.amplitude_n < 0 or self.frequency_hz <= 0:
            raise ConfigError("shaker force_asd and amplitude_n must be >= 0 and frequency_hz > 0")
        if self.start_s is not None and self.stop_s is not None and self.stop_s <= self.start_s:
            raise ConfigError(f"shaker stop_s {self.stop_s:g} must be after start_s {self.start_s:g}")

    def active(self, t: np.ndarray) -> np.ndarray:
        """Whether the shaker runs at times t."""
        t = np.asarray(t, float)
        on = np.full(t.shape, self.kind != "off")
        if self.start_s is not None:
            on &= t >= self.start_s
        if self.stop_s is not None:
            on &= t < self.stop_s
        return on

    def phase(self) -> str:
        """A short description of the test while running (what /shaker/phase says), e.g. 'sweep 5-2000 Hz'."""
        if self.kind == "sweep":
            return f"sweep {self.sweep_hz[0]:g}-{self.sweep_hz[1]:g} Hz at {self.sweep_oct_per_min:g} oct/min"
        if self.kind == "sine":
            return f"sine {self.frequency_hz:g} Hz"
        if self.kind == "random":
            band = f" {self.band_hz[0]:g}-{self.band_hz[1]:g} Hz" if self.band_hz else ""
            return f"random{band}"
        return "idle"

    def switches(self, duration_s: float) -> list[tuple[float, bool]]:
        """(time, running) at t = 0 and at every switch on or off within [0, duration_s)."""
        out = [(0.0, bool(self.active(np.array([0.0]))[0]))]
        for t in (self.start_s, self.stop_s):
            if t is not None and 0 < t < duration_s:
                out.append((float(t), bool(self.active(np.array([t]))[0])))
        return out

    def highest_frequency_hz(self) -> float:
        """The highest frequency this excitation puts in (0 when off)."""
        if self.kind == "sine":
            return self.frequency_hz
        if self.kind == "sweep":
            return self.sweep_hz[1]
        if self.kind == "random":
            return self.band_hz[1] if self.band_hz else 0.0
        return 0.0

    def force(self, t: np.ndarray) -> np.ndarray:
        """Deterministic force (N) at times t for 'sweep' and 'sine' (zeros otherwise and before start_s)."""
        tau = np.asarray(t, float) - (self.start_s or 0.0)
        if self.kind == "sine":
            out = self.amplitude_n * np.sin(2 * np.pi * self.frequency_hz * tau)
        elif self.kind == "sweep":
            # Up and back down with a continuous phase, as a controller sweeps: a jump back to the bottom would
            # kick the rigid-body modes far harder than the sweep itself does (docs/simulator.md).
            lo, hi = self.sweep_hz
            rate = self.sweep_oct_per_min / 60.0 * math.log(2.0)  # |d ln f / dt|
            leg = math.log(hi / lo) / rate
            up = 2 * np.pi * (hi - lo) / rate  # phase gained on one leg
            cycles = np.floor(tau / (2 * leg))
            r = tau - cycles * 2 * leg
            phase = np.where(r < leg, 2 * np.pi * lo / rate * np.expm1(rate * np.minimum(r, leg)),
                             up - 2 * np.pi * hi / rate * np.expm1(-rate * np.maximum(r - leg, 0.0)))
            out = self.amplitude_n * np.sin(phase + cycles * 2 * up)
        else:
            return np.zeros(tau.shape)
        return np.where(self.active(t), out, 0.0)


@dataclass(frozen=True)
class Excitation:
    """Everything that drives the block: ground motion, ambient loads and the shaker."""

    ground: GroundMotion = field(default_factory=GroundMotion)
    ambient: AmbientLoad = field(default_factory=AmbientLoad)
    shaker: Shaker = field(default_factory=Shaker)

    @classmethod
    def none(cls) -> Excitation:
        """No excitation at all (free response from an initial state, gravity checks)."""
        return cls(ground=GroundMotion(asd=(0, 0, 0)), ambient=AmbientLoad(force_asd=(0, 0, 0), torque_asd=(0, 0, 0)))


# Order of the shaker's random drive high-pass below the test band (48 dB/octave), a stand-in for a vibration
# controller's band edge (docs/simulator.md, "Shaker").
SHAKER_EDGE_ORDER = 8
