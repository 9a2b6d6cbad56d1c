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
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import ConfigError
from ..model.rigid_body import Mode, RigidBodyModel, rigid_map
from .dsp import Filter, band_filter, design_anti_alias, recursions, tall
from .excitation import SHAKER_EDGE_ORDER, Excitation
from .faults import STRUCTURAL, Fault, SensorFault, SensorFaultInjector, SensorMessages, apply_structural
from .floor import FloorModel

MICRO_G = 9.80665e-6  # m/s² per µg
MAX_INTERNAL_HZ = 100_000.0  # beyond this a chunk's internal arrays and the anti-alias filter get unwieldy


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
        return int(self.data.shape[1] // 3)

    @property
    def n_floor_sensors(self) -> int:
        return 0 if self.floor is None else self.floor.shape[1] // 3

    def messages(self, sensor: int) -> SensorMessages:
        """What sensor number `sensor` publishes in this chunk, in publication order; numbers from n_sensors on
        are the floor sensors (the order of `facility.all_sensors`)."""
        data: np.ndarray | None = self.data
        published, k = self.published, sensor
        if sensor >= self.n_sensors:
            data, published, k = self.floor, self.floor_published, sensor - self.n_sensors
        if published is not None:
            return published[k]
        if data is None:
            raise IndexError(f"sensor {sensor} out of range: {self.n_sensors} block sensors and no floor sensors")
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
        self._taps = design_anti_alias(self.fs, self.oversample) if self.noise.anti_alias else np.ones(1)
        self._delay = (self._taps.size - 1) // 2
        self._gravity = self._gravity_vector()
        self._injector = SensorFaultInjector(self.faults, model.facility.sensor_names, self.fs, self._gravity,
                                             fault_seq)
        self._floor = FloorModel(self, floor_seq) if model.facility.floor_sensors else None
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
        self._ground_filter = band_filter(ex.ground.band_hz, fs_int, 3) if any(ex.ground.asd) else None
        self._ambient_filter = (band_filter(ex.ambient.band_hz, fs_int, 6)
                                if any(self._ambient_sigma) else None)
        sh = ex.shaker
        self._shaker_gen = rigid_map(self._shaker_point() - self.model.mass_properties.cg).T @ np.asarray(sh.direction)
        self._shaker_sigma = sh.force_asd * scale if sh.kind == "random" else 0.0
        self._shaker_filter = (band_filter(sh.band_hz, fs_int, 1, SHAKER_EDGE_ORDER)
                               if sh.kind == "random" else None)

    # ---------------------------------------------------------------------------------------------------
    @staticmethod
    def _filtered(rng: np.random.Generator, sigma: np.ndarray, filt: Filter | None,
                  n: int) -> tuple[np.ndarray, Filter | None]:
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
        w.real = tall(u, self._beta.real)
        w.imag = tall(u, self._beta.imag)
        z = recursions(self._mu, w, self._z)
        self._next_i += n
        block = tall(z.real, self._out.real) - tall(z.imag, self._out.imag) + tall(u_now, self._dy)
        floor = None if self._floor is None else self._floor.advance(z, u, u_now)
        return block, floor

    def _fir(self, buf: np.ndarray, start: int, n: int) -> np.ndarray:
        """Anti-alias filter and decimate: n output samples from internal-rate rows buf[start:]."""
        win = np.lib.stride_tricks.sliding_window_view(buf[start:], self._taps.size, axis=0)
        return np.asarray(np.einsum("jcl,l->jc", win[::self.oversample][:n], self._taps[::-1]))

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

        def band_gain(filt: Filter | None) -> np.ndarray:
            if filt is None:
                return np.ones(f.size)
            _, resp = scipy.signal.sosfreqz(filt[0], worN=f, fs=self.fs_internal)
            return np.asarray(np.abs(resp) ** 2)

        ground_bg = band_gain(band_filter(ex.ground.band_hz, self.fs_internal, 3))
        amb_bg = band_gain(band_filter(ex.ambient.band_hz, self.fs_internal, 6))
        sh_bg = (band_gain(band_filter(ex.shaker.band_hz, self.fs_internal, 1, SHAKER_EDGE_ORDER))
                 if ex.shaker.kind == "random" else np.zeros(f.size))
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


def simulate(model: RigidBodyModel, duration_s: float, fs: float = 200.0, excitation: Excitation | None = None,
             noise: SensorNoise | None = None, seed: int = 0, **kwargs: Any) -> SimRecord:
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


__all__ = ["MICRO_G", "SensorNoise", "SimChunk", "SimRecord", "Simulator", "auto_settle_s", "simulate"]
