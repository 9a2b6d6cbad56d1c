"""The 6-DOF rigid-body isolation model (paper Eqs. 1-14), about the combined centre of gravity.

Generalised coordinates q = (u, v, w, θx, θy, θz): translations of the CG along x, y, z and small rotations
about x (roll), y (pitch) and z (yaw). A point at r (relative to the CG) moves by T(r) q with
T(r) = [I | -[r]×] (Eq. 2); each support adds Tᵀ k T to K (Eqs. 3-9) and Tᵀ c T to C.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from ..errors import ConfigError
from ..modal import mpc, positive_largest
from .facility import Facility, Sensor

DOF_NAMES = ("u", "v", "w", "theta_x", "theta_y", "theta_z")
MOTION_NAMES = ("surge", "sway", "heave", "roll", "pitch", "yaw")


def skew(r: np.ndarray) -> np.ndarray:
    """[r]×, so that skew(r) @ a == cross(r, a)."""
    x, y, z = r
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rigid_map(r: np.ndarray) -> np.ndarray:
    """3x6 map T(r) from q to the displacement of the point r (relative to the CG), Eq. 2."""
    return np.hstack([np.eye(3), -skew(np.asarray(r, float))])


def sensor_map(sensors: Sequence[Sensor], cg: np.ndarray) -> np.ndarray:
    """(3·n_sensors, 6) map from q̈ to the sensors' readings in their own axes (x, y, z per sensor)."""
    rows = [s.rotation.T @ rigid_map(s.position - cg) for s in sensors]
    return np.vstack(rows) if rows else np.zeros((0, 6))


@dataclass(frozen=True)
class MassProperties:
    """Total mass (kg), centre of gravity (m, facility frame) and inertia tensor about the CG (kg·m²)."""

    mass: float
    cg: np.ndarray
    inertia: np.ndarray

    @classmethod
    def from_bodies(cls, bodies: Sequence[Any]) -> MassProperties:
        """Combine parts with the parallel-axis theorem: J = Σ Jᵢ + mᵢ (dᵢ·dᵢ I − dᵢ dᵢᵀ)."""
        masses = np.array([b.mass for b in bodies])
        centers = np.array([b.center for b in bodies])
        mass = float(masses.sum())
        cg = masses @ centers / mass
        inertia = np.zeros((3, 3))
        for b in bodies:
            d = b.center - cg
            inertia += b.inertia + b.mass * (d @ d * np.eye(3) - np.outer(d, d))
        return cls(mass=mass, cg=cg, inertia=0.5 * (inertia + inertia.T))

    def matrix(self) -> np.ndarray:
        """Mass matrix M_G (Eq. 10)."""
        m = np.zeros((6, 6))
        m[:3, :3] = self.mass * np.eye(3)
        m[3:, 3:] = self.inertia
        return m


@dataclass(frozen=True)
class Mode:
    """One mode: natural frequency (Hz), damping ratio, real shape in q (mass-normalised for undamped modes)."""

    index: int
    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray
    label: str
    energy: np.ndarray  # modal kinetic-energy fraction per generalised coordinate (sums to 1)
    complex_shape: np.ndarray | None = None
    complexity: float = 0.0  # 1 − MPC of the mass-weighted complex shape: 0 for a real (classically damped) mode

    @property
    def damped_frequency_hz(self) -> float:
        """Frequency of the decaying oscillation, f·√(1 − ζ²) (= Im λ / 2π for a damped mode)."""
        return self.frequency_hz * float(np.sqrt(max(1.0 - self.damping_ratio**2, 0.0)))

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "frequency_hz": self.frequency_hz, "damping_ratio": self.damping_ratio,
                "label": self.label, "shape": [float(x) for x in self.shape],
                "energy": [float(x) for x in self.energy]}


def energy_fractions(shape: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Kinetic-energy share of each generalised coordinate in a mode; non-negative, sums to 1.

    Translations get m·uᵢ² exactly. The rotational energy θᵀJθ is exact as a total; with a full inertia tensor
    its cross terms belong to no single axis, so it is shared over θx, θy, θz in proportion to Jᵢᵢθᵢ².
    """
    s = np.real(np.asarray(shape))
    m = np.asarray(mass, float)
    e = np.empty(6)
    e[:3] = np.diag(m)[:3] * s[:3] ** 2
    rot = s[3:] @ m[3:, 3:] @ s[3:]
    diag = np.diag(m)[3:] * s[3:] ** 2
    e[3:] = rot * diag / diag.sum() if diag.sum() > 0 else 0.0
    total = e.sum()
    return e / total if total > 0 else np.full(6, 1.0 / 6.0)


def mode_label(energy: np.ndarray, threshold: float = 0.2) -> str:
    """Name a mode by its dominant motions, e.g. 'pitch' or 'pitch+surge' (largest first)."""
    order = np.argsort(energy)[::-1]
    names = [MOTION_NAMES[order[0]]]
    names += [MOTION_NAMES[i] for i in order[1:] if energy[i] >= threshold]
    return "+".join(names)


def null_motions(a: np.ndarray, rtol: float = 1e-9) -> list[str]:
    """Names of the motions q with a·q ≈ 0 (a: any matrix over the 6 generalised coordinates).

    The null space is put in reduced form (pivoted QR), so e.g. vertical-only supports give exactly
    'surge', 'sway', 'yaw' rather than an arbitrary mix of them.
    """
    _, sv, vt = np.linalg.svd(np.asarray(a, float))
    sv = np.concatenate([sv, np.zeros(6 - sv.size)])
    null = vt.T[:, sv <= rtol * max(float(sv.max()), 1e-300)]
    if null.shape[1] == 0:
        return []
    _, _, piv = scipy.linalg.qr(null.T, pivoting=True)
    basis = null @ np.linalg.inv(null[piv[: null.shape[1]], :])
    return [mode_label(b**2 / np.sum(b**2), threshold=0.2) for b in basis.T]


def complex_to_real(shape: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
    """Real-normalise a complex shape: turn it to the phase that maximises its real part and keep that part.

    The phase is that of the principal axis of the components in the complex plane, so the result is
    independent of the shape's arbitrary complex scale; `weight` (e.g. the mass matrix) weights the components.
    """
    s = np.asarray(shape, complex)
    w = np.eye(s.size) if weight is None else np.asarray(weight, float)
    angle = 0.5 * np.angle(s @ w @ s)  # maximises Re(e^{-iα}s)ᵀ W Re(e^{-iα}s) over α
    return np.asarray(np.real(s * np.exp(-1j * angle)), dtype=float)


@dataclass(frozen=True)
class FrequencyResponse:
    """Complex frequency response H[f, out, in] over `frequency_hz`; `magnitude_db()` gives 20 log10 |H|."""

    frequency_hz: np.ndarray
    response: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def magnitude_db(self) -> np.ndarray:
        return np.asarray(20.0 * np.log10(np.maximum(np.abs(self.response), 1e-300)))


@dataclass(frozen=True)
class RigidBodyModel:
    """M, K, C about the CG for a facility; modes, frequency responses and stiffness sensitivities."""

    facility: Facility
    mass_properties: MassProperties
    M: np.ndarray
    K: np.ndarray
    C: np.ndarray

    @classmethod
    def from_facility(cls, facility: Facility, *, check: bool = True) -> RigidBodyModel:
        """Assemble the model; with `check`, refuse a facility whose supports leave a motion free."""
        mp = MassProperties.from_bodies(facility.bodies)
        K = np.zeros((6, 6))
        C = np.zeros((6, 6))
        for s in facility.supports:
            t = rigid_map(s.position - mp.cg)
            K += t.T @ s.stiffness_matrix() @ t
            C += t.T @ s.damping_matrix() @ t
        model = cls(facility=facility, mass_properties=mp, M=mp.matrix(), K=0.5 * (K + K.T), C=0.5 * (C + C.T))
        if check:
            free = model.unrestrained_motions()
            if free:
                raise ConfigError(f"{facility.source}: the supports leave {', '.join(free)} unrestrained "
                                  f"(singular stiffness matrix)")
        return model

    # ---------------------------------------------------------------------------------------------------
    def unrestrained_motions(self) -> list[str]:
        """Names of the motions the supports do not resist (empty when K is positive definite)."""
        return null_motions(self.K)

    def point_map(self, point: np.ndarray) -> np.ndarray:
        """3x6 map from q to the motion of a facility-frame point on the block."""
        return rigid_map(np.asarray(point, float) - self.mass_properties.cg)

    def sensor_map(self, sensors: Sequence[Sensor] | None = None) -> np.ndarray:
        """(3·n, 6) map from q̈ to sensor readings (the facility's sensors by default)."""
        return sensor_map(self.facility.sensors if sensors is None else sensors, self.mass_properties.cg)

    # ---------------------------------------------------------------------------------------------------
    def undamped_modes(self) -> list[Mode]:
        """Solve (K − ω² M) Q = 0 (Eq. 14); shapes are mass-normalised (Φᵀ M Φ = I), sorted by frequency."""
        w2, phi = scipy.linalg.eigh(self.K, self.M)
        modes: list[Mode] = []
        for i in np.argsort(w2):
            shape = positive_largest(phi[:, i])
            energy = energy_fractions(shape, self.M)
            modes.append(Mode(index=len(modes) + 1, frequency_hz=float(np.sqrt(max(w2[i], 0.0)) / (2 * np.pi)),
                              damping_ratio=0.0, shape=shape, label=mode_label(energy), energy=energy))
        return modes

    def state_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """First-order form of Eq. 11: x = (q, q̇), ẋ = A x + B (generalised force), B = [0; M⁻¹]."""
        minv = np.linalg.inv(self.M)
        a = np.block([[np.zeros((6, 6)), np.eye(6)], [-minv @ self.K, -minv @ self.C]])
        b = np.vstack([np.zeros((6, 6)), minv])
        return a, b

    def damped_modes(self) -> list[Mode]:
        """Complex modes of Eq. 11: natural frequency |λ|/2π, damping ratio −Re λ/|λ|, sorted by frequency.

        The state-space eigenproblem holds whatever the damper locations: with non-proportional damping (dampers
        at some supports only) the shapes are complex (`complex_shape`, largest component 1) and `complexity` is
        1 − MPC of the mass-weighted shape (Lᵀφ, M = L Lᵀ: coordinates of comparable energy). Over-damped (real)
        eigenvalues are not oscillating modes and are left out.
        """
        a, _ = self.state_matrices()
        lam, vec = np.linalg.eig(a)
        root = np.linalg.cholesky(self.M)
        keep = np.nonzero(lam.imag > 1e-9 * np.abs(lam).max())[0]
        keep = keep[np.argsort(np.abs(lam[keep]))]
        modes: list[Mode] = []
        for i in keep:
            cshape = vec[:6, i]
            cshape = cshape / cshape[np.argmax(np.abs(cshape))]
            shape = complex_to_real(cshape, self.M)
            shape = positive_largest(shape / np.sqrt(shape @ self.M @ shape))
            energy = energy_fractions(shape, self.M)
            modes.append(Mode(index=len(modes) + 1, frequency_hz=float(np.abs(lam[i]) / (2 * np.pi)),
                              damping_ratio=float(-lam[i].real / np.abs(lam[i])), shape=shape,
                              label=mode_label(energy), energy=energy, complex_shape=cshape,
                              complexity=float(1.0 - mpc(root.T @ cshape)[0])))
        return modes

    # ---------------------------------------------------------------------------------------------------
    def _receptance(self, omega: float) -> np.ndarray:
        return np.linalg.inv(self.K - omega * omega * self.M + 1j * omega * self.C)

    def accelerance(self, frequency_hz: np.ndarray, force_point: np.ndarray,
                    response_point: np.ndarray) -> FrequencyResponse:
        """Acceleration of `response_point` per unit force at `force_point` (m/s² per N), 3 outputs x 3 inputs.

        Eq. 11 with F_e = T(force point)ᵀ f and a still ground: q̈ = −ω² H F_e.
        """
        f = np.asarray(frequency_hz, float)
        tf = self.point_map(force_point)
        tr = self.point_map(response_point)
        out = np.empty((f.size, 3, 3), complex)
        for k, fk in enumerate(f):
            w = 2 * np.pi * fk
            out[k] = -w * w * tr @ self._receptance(w) @ tf.T
        return FrequencyResponse(f, out, ("force_x", "force_y", "force_z"), ("x", "y", "z"))

    def ground_transmissibility(self, frequency_hz: np.ndarray, point: np.ndarray) -> FrequencyResponse:
        """Absolute acceleration of a block point per unit ground acceleration, 3 outputs x 3 inputs.

        Eq. 11 with uniform ground translation: q (relative) = H (−M T_g a_g), absolute = q̈ + a_g.
        """
        f = np.asarray(frequency_hz, float)
        tp = self.point_map(point)
        g = np.vstack([np.eye(3), np.zeros((3, 3))])  # uniform ground translation in q
        out = np.empty((f.size, 3, 3), complex)
        for k, fk in enumerate(f):
            w = 2 * np.pi * fk
            q_rel = self._receptance(w) @ (-self.M @ g)
            out[k] = tp @ (-w * w * q_rel + g)
        return FrequencyResponse(f, out, ("ground_x", "ground_y", "ground_z"), ("x", "y", "z"))

    def force_transmissibility(self, frequency_hz: np.ndarray, point: np.ndarray) -> FrequencyResponse:
        """Total force into the foundation per unit force applied at `point` (3 x 3, dimensionless).

        The supports pass F_found = (K + iωC) q, q = H Tᵀ f; the foundation force is its translational part.
        """
        f = np.asarray(frequency_hz, float)
        tp = self.point_map(point)
        out = np.empty((f.size, 3, 3), complex)
        for k, fk in enumerate(f):
            w = 2 * np.pi * fk
            q = self._receptance(w) @ tp.T
            out[k] = ((self.K + 1j * w * self.C) @ q)[:3]
        return FrequencyResponse(f, out, ("force_x", "force_y", "force_z"), ("x", "y", "z"))

    # ---------------------------------------------------------------------------------------------------
    def stiffness_sensitivities(self) -> np.ndarray:
        """∂f_i/∂k_{n,a} in Hz per (N/m), shape (6 modes, n_supports, 3 support axes), from φᵢᵀ ∂K φᵢ.

        With mass-normalised φ, ∂(ω²)/∂k = φᵀ ∂K φ and ∂f/∂k = ∂(ω²)/∂k / (8π² f).
        """
        modes = self.undamped_modes()
        cg = self.mass_properties.cg
        out = np.zeros((len(modes), len(self.facility.supports), 3))
        for n, s in enumerate(self.facility.supports):
            t = rigid_map(s.position - cg)
            for a in range(3):
                e = t.T @ s.rotation[:, a]  # ∂K/∂k_a = (Tᵀ e_a)(Tᵀ e_a)ᵀ
                for i, m in enumerate(modes):
                    out[i, n, a] = (e @ m.shape) ** 2 / (8 * np.pi**2 * m.frequency_hz)
        return out

    def relative_sensitivities(self) -> np.ndarray:
        """(k/f) ∂f/∂k per mode, support and axis: the fractional frequency change per fractional stiffness
        change. For a mode, the entries over all supports and axes sum to 0.5 (f ∝ √k)."""
        sens = self.stiffness_sensitivities()
        freqs = np.array([m.frequency_hz for m in self.undamped_modes()])
        k = np.array([s.stiffness for s in self.facility.supports])
        return np.asarray(sens * k[None, :, :] / freqs[:, None, None])

    def frequency_limit_ok(self) -> tuple[bool, float]:
        """(highest rigid-body frequency below requirements.max_frequency_hz, that frequency in Hz)."""
        top = max(m.frequency_hz for m in self.undamped_modes())
        return top < self.facility.requirements.max_frequency_hz, top
