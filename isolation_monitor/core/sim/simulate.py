"""Exact discrete-time simulation of the isolation model (paper Eq. 11) and of the accelerometers on the block.

Eq. 11 in relative coordinates, x = (q, q̇) with q the block motion relative to the ground:
    M q̈ + C q̇ + K q = −M G a_g + F,   G = [I₃; 0] (uniform ground translation), F = generalised force.
Inputs u = (a_g, F) are held constant over each internal step h (zero-order hold), so
x[i+1] = e^{Ah} x[i] + (∫₀ʰ e^{As} ds) B u[i] is exact; it is evaluated in the eigenbasis of A, one first-order
recursion per mode, which streams with constant memory. The block's absolute acceleration is
q̈ + G a_g = M⁻¹ (F − K q − C q̇); each sensor reads its specific force R_sᵀ (a_point + g e_z) (REP-145: +g on z
at rest), plus white sensor noise. The internal rate is an integer multiple of the output rate; a linear-phase
FIR anti-alias filter (group delay compensated, as in delta-sigma accelerometers) runs before decimation.

Floor sensors (`facility.floor_sensors`) read the ground acceleration plus, with a `facility.foundation`, the
foundation's response to the force the supports pass into it, F_t = (K q + C q̇)[:3]:
    m_f d̈ + c_f ḋ + k_f d = F_t,   floor acceleration = a_g + d̈   (per facility axis).
The coupling is one-way: the foundation's motion d is not fed back into the block (valid while the foundation is
much heavier than the block). The foundation states join the same exact ZOH discretisation (its rows of the
augmented matrix exponential), so the floor is exact too; the block's outputs are computed exactly as without
floor sensors (bit-identical), and the floor noise and faults draw from their own random streams.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import ConfigError
from ..model.rigid_body import Mode, RigidBodyModel, rigid_map
from .faults import STRUCTURAL, Fault, SensorFault, SensorFaultInjector, SensorMessages, apply_structural

MICRO_G = 9.80665e-6  # m/s² per µg
MAX_INTERNAL_HZ = 100_000.0  # beyond this a chunk's internal arrays and the anti-alias filter get unwieldy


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
            # Up to the top and back down, with a continuous phase: a controller never jumps from the top
            # frequency back to the bottom one, and such a jump (a force step and a switched-on 5 Hz sine every
            # sweep) would kick the rigid-body modes far harder than the sweep itself does.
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
            return np.zeros_like(tau)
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


@dataclass(frozen=True)
class SensorNoise:
    """Accelerometer output model: white noise of `asd` (m/s²/√Hz; default 1 µg/√Hz, a seismic-grade piezo or
    force-balance sensor), optional linear-phase anti-alias filter, ADC `resolution` (m/s², 0 = none), and the
    gravity-tilt coupling (a tilted sensor sees g·θ on x/y; off by default because the model leaves it out)."""

    asd: float = 1.0 * MICRO_G
    anti_alias: bool = True
    resolution: float = 0.0
    tilt_coupling: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.asd) and self.asd >= 0):
            raise ConfigError(f"sensor noise asd must be >= 0 m/s²/√Hz, got {self.asd!r}")
        if not (math.isfinite(self.resolution) and self.resolution >= 0):
            raise ConfigError(f"sensor resolution must be >= 0 m/s², got {self.resolution!r}")


@dataclass(frozen=True)
class SimChunk:
    """A block of consecutive output samples: times t (n,), specific force data (n, 3·n_sensors) of the block
    sensors in each sensor's axes, sensor-major columns, NaN where a message is missing; `published` holds each
    sensor's messages (send time, header stamp, xyz) when message faults make them differ from the rows.
    `floor` (n, 3·n_floor_sensors) is the same for the facility's floor sensors (None when it has none), with
    `floor_published` likewise; `data` never holds floor channels."""

    t: np.ndarray
    data: np.ndarray
    published: tuple[SensorMessages, ...] | None = None
    floor: np.ndarray | None = None
    floor_published: tuple[SensorMessages, ...] | None = None

    @property
    def n_sensors(self) -> int:
        return self.data.shape[1] // 3

    @property
    def n_floor_sensors(self) -> int:
        return 0 if self.floor is None else self.floor.shape[1] // 3

    def messages(self, sensor: int) -> SensorMessages:
        """What sensor number `sensor` publishes in this chunk, in publication order; numbers from n_sensors on
        are the floor sensors (the order of `facility.all_sensors`)."""
        data, published, k = self.data, self.published, sensor
        if sensor >= self.n_sensors:
            data, published, k = self.floor, self.floor_published, sensor - self.n_sensors
        if published is not None:
            return published[k]
        return SensorMessages(self.t, self.t, data[:, 3 * k:3 * k + 3])


@dataclass(frozen=True)
class SimRecord:
    """A whole simulated record (for tests and short runs): t (n,), data (n, 3·n_sensors), ground truth modes,
    and the floor sensors' data (n, 3·n_floor_sensors) if the facility has any."""

    t: np.ndarray
    data: np.ndarray
    truth: list[Mode]
    fs: float
    floor: np.ndarray | None = None


def _design_anti_alias(fs: float, oversample: int) -> np.ndarray:
    """Linear-phase low-pass at the internal rate: flat (±0.1 %) to 0.4·fs, ≥ 60 dB down from 0.5·fs."""
    if oversample == 1:
        return np.ones(1)
    n = math.ceil(36 * oversample) | 1
    return scipy.signal.firwin(n, 0.45 * fs, fs=fs * oversample, window=("kaiser", 5.65))


# A random vibration controller synthesises its drive from spectral lines inside the test profile only, so
# below the profile's lower edge the force is down by the line leakage, typically 60 dB or more within an
# octave. A second-order band edge (12 dB/octave) would instead leave a 5 Hz test driving the rigid-body modes
# at 1.2-2.2 Hz 20-30 dB harder than the ambient does; an 8th-order Butterworth high-pass (48 dB/octave,
# -3 dB at the edge, -48 dB one octave below) is a conservative stand-in for the controller's edge.
SHAKER_EDGE_ORDER = 8


def _band_filter(band: tuple[float, float] | None, fs_int: float, n_channels: int, low_order: int = 0):
    """Second-order Butterworth band-pass (or low-pass when band[0] == 0) at the internal rate, as SOS, with
    zero initial state per channel; None for white input or a band reaching beyond the internal Nyquist.
    `low_order` > 0: a high-pass of that order at band[0] followed by a second-order low-pass at band[1]."""
    if band is None:
        return None
    lo, hi = band
    nyq = 0.5 * fs_int
    hi = min(hi, 0.9 * nyq)
    if lo <= 0:
        sos = scipy.signal.butter(2, hi, btype="lowpass", fs=fs_int, output="sos")
    elif lo >= hi:
        raise ConfigError(f"excitation band {band} lies above the internal Nyquist frequency {nyq:g} Hz")
    elif low_order:
        sos = np.vstack([scipy.signal.butter(low_order, lo, btype="highpass", fs=fs_int, output="sos"),
                         scipy.signal.butter(2, hi, btype="lowpass", fs=fs_int, output="sos")])
    else:
        sos = scipy.signal.butter(2, (lo, hi), btype="bandpass", fs=fs_int, output="sos")
    return sos, np.zeros((sos.shape[0], 2, n_channels))


def _tall(x: np.ndarray, m: np.ndarray) -> np.ndarray:
    """x @ m.T for a tall x (n, k) and a small m (j, k), single-threaded."""
    return np.einsum("nk,jk->nj", x, m)


def _recursions(mu: np.ndarray, drive: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Modal recursions z[i+1] = mu z[i] + drive[i] (one column per mode) from `state` (updated in place to the
    state after the last step); returns the state seen by each step, z[0] = the state on entry."""
    z = np.empty_like(drive)
    for k, m in enumerate(mu):
        s, _ = scipy.signal.lfilter([1.0], [1.0, -m], drive[:, k], zi=[m * state[k]])
        z[0, k] = state[k]
        z[1:, k] = s[:-1]
        state[k] = s[-1]
    return z


def auto_settle_s(model: RigidBodyModel, decay: float = 3.0, cap_s: float = 300.0) -> float:
    """Time for the slowest-decaying mode to lose `decay` time constants (start-up transient gone)."""
    rates = [2 * np.pi * m.frequency_hz * m.damping_ratio for m in model.damped_modes()]
    rates = [r for r in rates if r > 0]
    return min(cap_s, decay / min(rates)) if rates else 0.0


class Simulator:
    """Streams accelerometer data of a facility model chunk by chunk (constant memory, chunking-invariant).

    `chunks(duration_s, chunk_s)` for whole runs; `step(n)` returns the next n output samples (for a timer-driven
    node). `oversample` is the internal-rate multiple (auto: ≥ 4 and ≥ 4× the highest deterministic excitation
    frequency / fs); `settle_s` simulates that long before t = 0 (auto: 3 time constants of the slowest mode);
    `initial_state` (12,) = (q, q̇) at the start of the internal simulation. `faults` (see core/sim/faults.py):
    structural ones change the simulated model (`model`, `truth`), the others act on the outputs.
    """

    def __init__(self, model: RigidBodyModel, fs: float = 200.0, excitation: Excitation | None = None,
                 noise: SensorNoise | None = None, seed: int | np.random.SeedSequence = 0, *,
                 oversample: int | None = None, settle_s: float | None = None,
                 initial_state: np.ndarray | None = None, faults: Sequence[Fault] = ()) -> None:
        if not (math.isfinite(fs) and fs > 0):
            raise ConfigError(f"sample rate must be a positive number of Hz, got {fs!r}")
        self.nominal_model = model
        self.faults = tuple(faults)
        unknown = sorted({f.sensor for f in self.faults if isinstance(f, SensorFault)}
                         - set(model.facility.sensor_names) - set(model.facility.floor_sensor_names))
        if unknown:
            raise ConfigError(f"faults name sensors the facility does not have: {', '.join(unknown)}")
        if any(isinstance(f, STRUCTURAL) for f in self.faults):
            model = RigidBodyModel.from_facility(apply_structural(model.facility, self.faults))
        self.model = model
        self.fs = float(fs)
        self.excitation = Excitation() if excitation is None else excitation
        self.noise = SensorNoise() if noise is None else noise
        n_s = len(model.facility.sensors)
        if n_s == 0:
            raise ConfigError("the facility has no sensors to simulate")
        if oversample is None:
            f_hi = max(self.excitation.shaker.highest_frequency_hz() if self.excitation.shaker.kind != "random"
                       else 0.0, self.excitation.ground.sine_hz)
            oversample = max(4, math.ceil(4 * f_hi / self.fs))
        if int(oversample) != oversample or oversample < 1:
            raise ConfigError(f"oversample must be a positive integer, got {oversample!r}")
        self.oversample = int(oversample)
        self.fs_internal = self.fs * self.oversample
        if self.fs_internal > MAX_INTERNAL_HZ:
            raise ConfigError(f"internal rate {self.fs_internal:g} Hz (output {self.fs:g} Hz x {self.oversample}) "
                              f"exceeds {MAX_INTERNAL_HZ:g} Hz; lower the excitation frequency or the output rate")
        self.settle_s = auto_settle_s(model) if settle_s is None else float(settle_s)
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ConfigError(f"settle time must be >= 0 s, got {settle_s!r}")

        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
        self.seed = seq.entropy
        g_seq, a_seq, s_seq, n_seq, fault_seq = seq.spawn(5)
        self._rng_ground = np.random.default_rng(g_seq)
        self._rng_ambient = np.random.default_rng(a_seq)
        self._rng_shaker = np.random.default_rng(s_seq)
        self._rng_noise = np.random.default_rng(n_seq)
        floor_seq = seq.spawn(1)[0]  # spawned after the others, so block outputs do not depend on the floor

        self._setup_dynamics(initial_state)
        self._setup_inputs()
        self._taps = _design_anti_alias(self.fs, self.oversample) if self.noise.anti_alias else np.ones(1)
        self._delay = (self._taps.size - 1) // 2
        self._gravity = self._gravity_vector()
        self._injector = SensorFaultInjector(self.faults, model.facility.sensor_names, self.fs, self._gravity,
                                             fault_seq)
        self._floor = _FloorModel(self, floor_seq) if model.facility.floor_sensors else None
        # Internal simulation starts `settle + delay` samples before t = 0; `_next_i` is the next internal index.
        self._next_i = -round(self.settle_s * self.fs_internal) - self._delay
        self._ybuf = np.zeros((0, 3 * n_s))  # internal-rate samples not yet consumed by the FIR
        self._fbuf = np.zeros((0, 3 * len(model.facility.floor_sensors)))  # the same for the floor sensors
        self._buf_start = self._next_i
        self._next_j = 0  # next output sample index

    # ---------------------------------------------------------------------------------------------------
    @property
    def truth(self) -> list[Mode]:
        """The damped modes of the simulated system."""
        return self.model.damped_modes()

    @property
    def time(self) -> float:
        """Time (s) of the next output sample."""
        return self._next_j / self.fs

    @property
    def n_channels(self) -> int:
        return 3 * len(self.model.facility.sensors)

    def _shaker_point(self) -> np.ndarray:
        sh = self.excitation.shaker
        if sh.position is not None:
            return np.asarray(sh.position)
        for b in self.model.facility.bodies:
            if b.name == "shaker":
                return b.center
        return self.model.mass_properties.cg

    def _setup_dynamics(self, initial_state: np.ndarray | None) -> None:
        """ZOH discretisation via the matrix exponential, then the eigenbasis for per-mode recursions."""
        m = self.model
        a, b_force = m.state_matrices()
        g = np.vstack([np.eye(3), np.zeros((3, 3))])
        b = np.hstack([np.vstack([np.zeros((6, 3)), -g]), b_force])  # inputs (a_g xyz, F generalised 6)
        h = 1.0 / self.fs_internal
        aug = np.zeros((21, 21))
        aug[:12, :12] = a * h
        aug[:12, 12:] = b * h
        phi = scipy.linalg.expm(aug)
        ad, bd = phi[:12, :12], phi[:12, 12:]
        minv = np.linalg.inv(m.M)
        s = m.sensor_map()
        cy = s @ minv @ np.hstack([-m.K, -m.C])  # absolute acceleration from the state
        if self.noise.tilt_coupling:
            cy = cy + self._tilt_rows()
        dy = np.hstack([np.zeros((s.shape[0], 3)), s @ minv])
        lam, vec = np.linalg.eig(a)
        if np.linalg.cond(vec) > 1e8:
            raise ConfigError("the model's state matrix is (nearly) defective (critically damped modes); "
                              "change the damping slightly")
        vinv = np.linalg.inv(vec)
        mu = np.diag(vinv @ ad @ vec)  # = exp(λh)
        tol = 1e-9 * np.abs(lam).max()
        keep = lam.imag >= -tol  # one of each conjugate pair plus real eigenvalues
        weight = np.where(lam.imag > tol, 2.0, 1.0)[keep]
        self._mu = mu[keep]
        self._beta = (vinv @ bd)[keep]  # (modes, 9)
        self._out = (cy @ vec)[:, keep] * weight  # y = Re(out z) + dy u
        self._dy = dy
        x0 = np.zeros(12) if initial_state is None else np.asarray(initial_state, float)
        if x0.shape != (12,):
            raise ConfigError(f"initial_state must be 12 numbers (q, q̇), got shape {x0.shape}")
        self._z = (vinv @ x0)[keep].astype(complex)
        self._state_out = vec[:, keep] * weight  # x = Re(state_out z): the real state (q, q̇) for the floor model
        self._aug_inputs = (a, b, h)

    def _tilt_rows(self) -> np.ndarray:
        """Rows adding −g (θ × e_z) in each sensor's axes: a block tilted by θ shows gravity on x and y."""
        gz = self.model.facility.gravity
        rows = []
        for sen in self.model.facility.sensors:
            t = np.zeros((3, 12))
            t[0, 4] = -gz  # −g θy on facility x
            t[1, 3] = gz  # +g θx on facility y
            rows.append(sen.rotation.T @ t)
        return np.vstack(rows)

    def _gravity_vector(self) -> np.ndarray:
        gz = self.model.facility.gravity
        return np.concatenate([s.rotation.T @ np.array([0.0, 0.0, gz]) for s in self.model.facility.sensors])

    def _setup_inputs(self) -> None:
        ex = self.excitation
        fs_int = self.fs_internal
        scale = math.sqrt(fs_int / 2.0)  # white ZOH sequence of one-sided PSD S has variance S fs/2
        self._ground_sigma = np.asarray(ex.ground.asd) * scale
        self._ambient_sigma = np.concatenate([ex.ambient.force_asd, ex.ambient.torque_asd]) * scale
        self._ground_filter = _band_filter(ex.ground.band_hz, fs_int, 3) if any(ex.ground.asd) else None
        self._ambient_filter = (_band_filter(ex.ambient.band_hz, fs_int, 6)
                                if any(self._ambient_sigma) else None)
        sh = ex.shaker
        self._shaker_gen = rigid_map(self._shaker_point() - self.model.mass_properties.cg).T @ np.asarray(sh.direction)
        self._shaker_sigma = sh.force_asd * scale if sh.kind == "random" else 0.0
        self._shaker_filter = (_band_filter(sh.band_hz, fs_int, 1, SHAKER_EDGE_ORDER)
                               if sh.kind == "random" else None)

    # ---------------------------------------------------------------------------------------------------
    @staticmethod
    def _filtered(rng: np.random.Generator, sigma: np.ndarray, filt, n: int) -> tuple[np.ndarray, object]:
        x = rng.standard_normal((n, sigma.size)) * sigma
        if filt is None:
            return x, None
        sos, zi = filt
        y, zf = scipy.signal.sosfilt(sos, x, axis=0, zi=zi)
        return y, (sos, zf)

    def _inputs(self, i0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Inputs (n, 9) = (ground xyz m/s², generalised force 6) for internal steps i0 … i0+n−1: the values held
        over each step (deterministic parts sampled mid-step, so the hold adds no half-step delay) and the values
        at the step's start (for the direct force-to-acceleration path)."""
        held = np.zeros((n, 9))
        ex = self.excitation
        h = 1.0 / self.fs_internal
        t0 = (i0 + np.arange(n)) * h
        tmid = t0 + 0.5 * h
        if self._ground_filter is not None or any(self._ground_sigma):
            g, self._ground_filter = self._filtered(self._rng_ground, self._ground_sigma, self._ground_filter, n)
            held[:, :3] += g
        if any(self._ambient_sigma):
            f, self._ambient_filter = self._filtered(self._rng_ambient, self._ambient_sigma, self._ambient_filter, n)
            held[:, 3:] += f
        sh = ex.shaker
        if sh.kind == "random" and self._shaker_sigma > 0:
            f, self._shaker_filter = self._filtered(self._rng_shaker, np.array([self._shaker_sigma]),
                                                    self._shaker_filter, n)
            f = np.where(sh.active(tmid), f[:, 0], 0.0)
            held[:, 3:] += f[:, None] * self._shaker_gen
        start = held.copy()
        for u, tt in ((held, tmid), (start, t0)):
            if ex.ground.sine_hz > 0 and any(ex.ground.sine_amplitude):
                u[:, :3] += np.sin(2 * np.pi * ex.ground.sine_hz * tt)[:, None] * np.asarray(ex.ground.sine_amplitude)
            if sh.kind in ("sweep", "sine"):
                u[:, 3:] += sh.force(tt)[:, None] * self._shaker_gen
        return held, start

    def _advance_internal(self, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Simulate n internal steps; returns the block accelerations at the sensors (n, 3·n_sensors) and the
        floor accelerations at the floor sensors (n, 3·n_floor_sensors; None without floor sensors)."""
        u, u_now = self._inputs(self._next_i, n)
        # Complex drive of each modal recursion. Products of tall, thin matrices go through einsum, not BLAS:
        # multithreaded BLAS on such shapes is up to 10x slower on a busy machine.
        w = np.empty((n, self._mu.size), complex)
        w.real = _tall(u, self._beta.real)
        w.imag = _tall(u, self._beta.imag)
        z = _recursions(self._mu, w, self._z)
        self._next_i += n
        block = _tall(z.real, self._out.real) - _tall(z.imag, self._out.imag) + _tall(u_now, self._dy)
        floor = None if self._floor is None else self._floor.advance(z, u, u_now)
        return block, floor

    def _fir(self, buf: np.ndarray, start: int, n: int) -> np.ndarray:
        """Anti-alias filter and decimate: n output samples from internal-rate rows buf[start:]."""
        win = np.lib.stride_tricks.sliding_window_view(buf[start:], self._taps.size, axis=0)
        return np.einsum("jcl,l->jc", win[::self.oversample][:n], self._taps[::-1])

    def step(self, n: int) -> SimChunk:
        """The next n output samples (n ≥ 0)."""
        if n < 0:
            raise ConfigError(f"number of samples must be >= 0, got {n}")
        j = self._next_j + np.arange(n)
        floor_dyn = np.zeros((0, self._fbuf.shape[1]))
        if n:
            need_last = (j[-1]) * self.oversample + self._delay  # last internal index the FIR needs
            m = need_last + 1 - self._next_i
            if m > 0:
                block, floor = self._advance_internal(m)
                self._ybuf = np.concatenate([self._ybuf, block])
                if floor is not None:
                    self._fbuf = np.concatenate([self._fbuf, floor])
            start = j[0] * self.oversample - self._delay - self._buf_start
            dyn = self._fir(self._ybuf, start, n)
            if self._floor is not None:
                floor_dyn = self._fir(self._fbuf, start, n)
            drop = (j[-1] + 1) * self.oversample - self._delay - self._buf_start
            self._ybuf = self._ybuf[drop:]
            self._fbuf = self._fbuf[drop:]
            self._buf_start += drop
        else:
            dyn = np.zeros((0, self.n_channels))
        self._next_j += n
        floor_data, floor_published = (self._floor.outputs(j / self.fs, floor_dyn) if self._floor is not None
                                       else (None, None))
        data = dyn + self._gravity
        if self.noise.asd > 0:
            data = data + self._rng_noise.standard_normal(data.shape) * (self.noise.asd * math.sqrt(self.fs / 2))
        t = j / self.fs
        if self._injector.active:
            data, published = self._injector.apply(t, data, self.noise.resolution)
            return SimChunk(t=t, data=data, published=published, floor=floor_data, floor_published=floor_published)
        if self.noise.resolution > 0:
            data = np.round(data / self.noise.resolution) * self.noise.resolution
        return SimChunk(t=t, data=data, floor=floor_data, floor_published=floor_published)

    def chunks(self, duration_s: float, chunk_s: float = 10.0) -> Iterator[SimChunk]:
        """Yield chunks of `chunk_s` (the last one shorter) until `duration_s` of output has been produced."""
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ConfigError(f"duration must be >= 0 s, got {duration_s!r}")
        per = round(chunk_s * self.fs)
        if per < 1:
            raise ConfigError(f"chunk of {chunk_s!r} s holds no sample at {self.fs:g} Hz")
        total = round(duration_s * self.fs)
        done = 0
        while done < total:
            n = min(per, total - done)
            yield self.step(n)
            done += n

    def output_psd(self, frequency_hz: np.ndarray) -> np.ndarray:
        """Predicted one-sided cross-spectral matrix (n_f, 3n, 3n) of the output, (m/s²)²/Hz, from the model's
        FRFs, the input spectra (band filters, ZOH) and the sensor noise; deterministic inputs and aliasing are
        left out."""
        f = np.asarray(frequency_hz, float)
        m = self.model
        s = m.sensor_map()
        minv = np.linalg.inv(m.M)
        ex = self.excitation
        h = 1.0 / self.fs_internal
        zoh = np.sinc(f * h) ** 2
        g = np.vstack([np.eye(3), np.zeros((3, 3))])
        out = np.zeros((f.size, self.n_channels, self.n_channels), complex)

        def band_gain(filt) -> np.ndarray:
            if filt is None:
                return np.ones(f.size)
            _, resp = scipy.signal.sosfreqz(filt[0], worN=f, fs=self.fs_internal)
            return np.abs(resp) ** 2

        ground_bg = band_gain(_band_filter(ex.ground.band_hz, self.fs_internal, 3))
        amb_bg = band_gain(_band_filter(ex.ambient.band_hz, self.fs_internal, 6))
        sh_bg = (band_gain(_band_filter(ex.shaker.band_hz, self.fs_internal, 1, SHAKER_EDGE_ORDER))
                 if ex.shaker.kind == "random" else 0)
        _, aa = scipy.signal.freqz(self._taps, worN=f, fs=self.fs_internal)
        aa = aa * np.exp(2j * np.pi * f * self._delay * h)  # delay compensated
        for k, fk in enumerate(f):
            w = 2 * np.pi * fk
            hq = np.linalg.inv(m.K - w * w * m.M + 1j * w * m.C)
            # absolute acceleration q̈ + G a_g = M⁻¹(F − (K + iωC) q) with q = H (F − M G a_g)
            kc = minv @ (m.K + 1j * w * m.C) @ hq
            a_f = s @ (minv - kc)
            a_g = s @ (kc @ m.M @ g)
            sg = np.diag(np.square(ex.ground.asd)) * ground_bg[k]
            sf = np.diag(np.square(np.concatenate([ex.ambient.force_asd, ex.ambient.torque_asd]))) * amb_bg[k]
            if ex.shaker.kind == "random":
                sf = sf + np.outer(self._shaker_gen, self._shaker_gen) * ex.shaker.force_asd ** 2 * sh_bg[k]
            spec = a_g @ sg @ a_g.conj().T + a_f @ sf @ a_f.conj().T
            out[k] = spec * zoh[k] * np.abs(aa[k]) ** 2
        out += np.eye(self.n_channels) * self.noise.asd ** 2
        return out


class _FloorModel:
    """The floor sensors of a `Simulator`: foundation dynamics driven by the support forces (one-way coupled, see
    the module docstring), the sensors' own axes, gravity, noise and faults. Streams with its own state."""

    def __init__(self, sim: Simulator, seed: np.random.SeedSequence) -> None:
        fac = sim.model.facility
        self.fs = sim.fs
        self.noise = sim.noise
        self.rot = np.vstack([s.rotation.T for s in fac.floor_sensors])  # (3 n_f, 3) facility -> sensor axes
        self.rest = self.rot @ np.array([0.0, 0.0, fac.gravity])
        noise_seq, fault_seq = seed.spawn(2)
        self._rng_noise = np.random.default_rng(noise_seq)
        self._injector = SensorFaultInjector(sim.faults, fac.floor_sensor_names, sim.fs, self.rest, fault_seq)
        self.foundation = fac.foundation
        if self.foundation is not None:
            self._setup(sim)

    def _setup(self, sim: Simulator) -> None:
        """Exact ZOH rows of the foundation in the augmented system (block x, foundation x_f, inputs u), and its
        per-axis modal basis (eigenvectors [1, λ] of each axis' 2x2 system, so equal axes never mix)."""
        fd, m = self.foundation, sim.model
        a, b, h = sim._aug_inputs
        kt = np.hstack([m.K[:3], m.C[:3]])  # (3, 12): force into the foundation from the block state
        a_f = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.diag(fd.stiffness), -np.diag(fd.damping)]]) / np.r_[
            np.ones(3), np.full(3, fd.mass)][:, None]
        b_f = np.vstack([np.zeros((3, 3)), np.eye(3) / fd.mass])
        n_u = b.shape[1]
        aug = np.zeros((18 + n_u, 18 + n_u))
        aug[:12, :12] = a * h
        aug[:12, 18:] = b * h
        aug[12:18, :12] = b_f @ kt * h
        aug[12:18, 12:18] = a_f * h
        phi = scipy.linalg.expm(aug)
        w = np.sqrt(fd.stiffness / fd.mass)
        lam = -fd.damping_ratio * w + 1j * w * np.sqrt(1.0 - fd.damping_ratio ** 2)
        vec = np.zeros((6, 6), complex)
        for ax in range(3):
            vec[ax, 2 * ax] = vec[ax, 2 * ax + 1] = 1.0
            vec[3 + ax, 2 * ax], vec[3 + ax, 2 * ax + 1] = lam[ax], np.conj(lam[ax])
        vinv = np.linalg.inv(vec)[0::2]  # rows of the kept (+iω) modes
        self._mu = np.exp(lam * h)
        self._from_state = vinv @ phi[12:18, :12]  # (3, 12) modal drive per real block state
        self._from_input = vinv @ phi[12:18, 18:]  # (3, n_u) modal drive per held input
        self._out = (np.hstack([np.diag(fd.stiffness), np.diag(fd.damping)]) / fd.mass) @ vec[:, 0::2] * 2.0
        self._force = kt / fd.mass  # (3, 12)
        self._state_out = sim._state_out
        self._y = np.zeros(3, complex)

    def advance(self, z: np.ndarray, u: np.ndarray, u_now: np.ndarray) -> np.ndarray:
        """Floor accelerations at the floor sensors (n, 3 n_f), sensor axes, for internal steps whose block modal
        states are z (n, modes), held inputs u and step-start inputs u_now (n, 9)."""
        acc = u_now[:, :3].copy()  # the ground
        if self.foundation is not None:
            so = self._state_out
            x = _tall(z.real, so.real) - _tall(z.imag, so.imag)  # (n, 12) real block state
            drive = np.empty((x.shape[0], 3), complex)
            drive.real = _tall(x, self._from_state.real) + _tall(u, self._from_input.real)
            drive.imag = _tall(x, self._from_state.imag) + _tall(u, self._from_input.imag)
            y = _recursions(self._mu, drive, self._y)
            acc += _tall(x, self._force) - (_tall(y.real, self._out.real) - _tall(y.imag, self._out.imag))
        return _tall(acc, self.rot)

    def outputs(self, t: np.ndarray, dyn: np.ndarray) -> tuple[np.ndarray, tuple[SensorMessages, ...] | None]:
        """Specific force of the floor sensors at output times t from the filtered accelerations `dyn`: gravity,
        noise, faults and ADC resolution, as for the block sensors."""
        data = dyn + self.rest
        if self.noise.asd > 0:
            data = data + self._rng_noise.standard_normal(data.shape) * (self.noise.asd * math.sqrt(self.fs / 2))
        if self._injector.active:
            return self._injector.apply(t, data, self.noise.resolution)
        if self.noise.resolution > 0:
            data = np.round(data / self.noise.resolution) * self.noise.resolution
        return data, None


def simulate(model: RigidBodyModel, duration_s: float, fs: float = 200.0, excitation: Excitation | None = None,
             noise: SensorNoise | None = None, seed: int = 0, **kwargs) -> SimRecord:
    """Simulate a whole record in memory (tests, short runs); keyword arguments go to `Simulator`."""
    sim = Simulator(model, fs, excitation=excitation, noise=noise, seed=seed, **kwargs)
    parts = list(sim.chunks(duration_s, chunk_s=max(1.0, min(60.0, duration_s))))
    t = np.concatenate([p.t for p in parts]) if parts else np.zeros(0)
    data = np.concatenate([p.data for p in parts]) if parts else np.zeros((0, sim.n_channels))
    floor = None
    if model.facility.floor_sensors:
        floor = (np.concatenate([p.floor for p in parts]) if parts
                 else np.zeros((0, 3 * len(model.facility.floor_sensors))))
    return SimRecord(t=t, data=data, truth=sim.truth, fs=sim.fs, floor=floor)


__all__ = ["MICRO_G", "AmbientLoad", "Excitation", "GroundMotion", "SensorNoise", "Shaker", "SimChunk",
           "SimRecord", "Simulator", "auto_settle_s", "simulate"]
