"""Floor sensors of a simulation: the foundation driven by the support forces (one-way coupled), sensor axes,
gravity, noise and faults (see core/sim/simulate.py for the coupling)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg

from ..model.facility import Foundation
from .dsp import recursions, tall
from .faults import SensorFaultInjector, SensorMessages

if TYPE_CHECKING:
    from .simulate import Simulator


class FloorModel:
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
            self._setup(sim, self.foundation)

    def _setup(self, sim: Simulator, fd: Foundation) -> None:
        """Exact ZOH rows of the foundation in the augmented system (block x, foundation x_f, inputs u), and its
        per-axis modal basis (eigenvectors [1, λ] of each axis' 2x2 system, so equal axes never mix)."""
        m = sim.model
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
            x = tall(z.real, so.real) - tall(z.imag, so.imag)  # (n, 12) real block state
            drive = np.empty((x.shape[0], 3), complex)
            drive.real = tall(x, self._from_state.real) + tall(u, self._from_input.real)
            drive.imag = tall(x, self._from_state.imag) + tall(u, self._from_input.imag)
            y = recursions(self._mu, drive, self._y)
            acc += tall(x, self._force) - (tall(y.real, self._out.real) - tall(y.imag, self._out.imag))
        return tall(acc, self.rot)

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
