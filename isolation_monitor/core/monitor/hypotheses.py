"""Where did the isolation change? One-parameter nonlinear model updates ranked by likelihood.

Each hypothesis changes the model along one direction that is linear in its parameter θ:
K(θ) = K₀ + θ ΔK, M(θ) = M₀ + θ ΔM (a support's stiffness on one axis, a bridge spring at a point, added mass).
For each, the full eigenproblem is solved over θ (no linearisation), the predicted changes of the mode
frequencies and sensor-point mode shapes are compared with the observed changes against the reference, and the
best θ, its χ² profile interval and a posterior probability are reported. Hypotheses whose ΔK are identical
(e.g. the x-stiffness of supports on the same side, whose x position does not enter K) form one group: the data
cannot tell them apart, and the report lists them together.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg

from ..modal import align_signs, track_modes, unit_shapes
from ..model.rigid_body import RigidBodyModel, rigid_map

AXES = ("x", "y", "z")
ALL_AXES = "xyz"  # a support hypothesis scaling its stiffness on every axis at once
FAMILIES = ("support", "bridge", "payload")


class PredictedChange(NamedTuple):
    """What a model change does to the reference modes: relative frequency changes (n,) and unit sensor-point
    shape changes (n, 3·n_sensors)."""

    frequency: np.ndarray
    shape: np.ndarray


@dataclass(frozen=True)
class Hypothesis:
    """One direction of change: K(θ) = K₀ + θ ΔK, M(θ) = M₀ + θ ΔM, θ within `bounds`.

    For a support θ is the fractional stiffness change; for a bridge the bridge stiffness as a fraction of the
    total support stiffness along that axis; for a payload the added mass as a fraction of the total mass.
    """

    family: str
    name: str
    axis: str
    d_k: np.ndarray
    d_m: np.ndarray
    bounds: tuple[float, float]
    location: np.ndarray


class ModelFamily:
    """The reference model and the modal predictions of any K₀ + θ ΔK, M₀ + θ ΔM (damping unchanged), tracked to
    its modes.

    The modes are those identification measures: complex modes of Eq. 11, natural frequency |λ|/2π, shapes
    real-normalised (`RigidBodyModel.damped_modes`). With non-proportional damping (separate dampers, 5-20 %)
    they differ from the undamped modes, and so do their changes: close modes mix through the damping.
    """

    def __init__(self, model: RigidBodyModel) -> None:
        self.model = model
        self.H = model.sensor_map()
        self.K0 = model.K
        self.M0 = model.M
        self.C0 = model.C
        self._minv0 = np.linalg.inv(self.M0)
        self._damping0 = -self._minv0 @ self.C0
        f, phi = self.modes(self.K0, self.M0)
        self.f0 = f
        self.s0 = unit_shapes(phi, self.H)

    def modes(self, k: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Natural frequencies (6,) and real-normalised q-shapes (6, 6) (columns), by frequency; the undamped
        modes when the damping leaves fewer than six oscillating ones."""
        if np.any(self.C0):
            # Most hypotheses leave the mass alone: its inverse and the damping block are then the model's.
            same = np.array_equal(m, self.M0)
            minv = self._minv0 if same else np.linalg.inv(m)
            a = np.zeros((12, 12))
            a[:6, 6:] = np.eye(6)
            a[6:, :6] = -minv @ k
            a[6:, 6:] = self._damping0 if same else -minv @ self.C0
            lam, vec = np.linalg.eig(a)
            keep = np.nonzero(lam.imag > 1e-9 * np.abs(lam).max())[0]
            if keep.size == 6:
                keep = keep[np.argsort(np.abs(lam[keep]))]
                z = vec[:6, keep]
                # complex_to_real per column: the phase that maximises the mass-weighted real part.
                z = z * np.exp(-0.5j * np.angle(np.einsum("in,ij,jn->n", z, m, z)))[None, :]
                return np.abs(lam[keep]) / (2 * np.pi), np.real(z)
        w2, phi = scipy.linalg.eigh(k, m)
        return np.sqrt(np.maximum(w2, 0.0)) / (2 * np.pi), phi

    def predict(self, d_k: np.ndarray, d_m: np.ndarray, theta: float) -> PredictedChange:
        """The reference modes' changes at θ, tracked to their shapes."""
        f, phi = self.modes(self.K0 + theta * d_k, self.M0 + theta * d_m)
        s = unit_shapes(phi, self.H)
        # Track modes by shape (and frequency as a tie-breaker): close modes may swap order as θ grows.
        col = track_modes(self.f0, self.s0, f, s)
        s = align_signs(s[col], self.s0)
        return PredictedChange(f[col] / self.f0 - 1.0, s - self.s0)


def support_hypotheses(model: RigidBodyModel, bounds: tuple[float, float] = (-0.95, 0.1)) -> list[Hypothesis]:
    """A stiffness change of one support on one of its own axes, or on all of them together (axis `ALL_AXES`:
    a spring package that lost some of its springs or aged scales every direction alike); θ = Δk/k."""
    cg = model.mass_properties.cg
    out = []
    for s in model.facility.supports:
        t = rigid_map(s.position - cg)
        parts = []
        for a in range(3):
            if s.stiffness[a] <= 0:
                continue
            e = t.T @ s.rotation[:, a]
            parts.append(s.stiffness[a] * np.outer(e, e))
            out.append(Hypothesis("support", s.name, AXES[a], parts[-1], np.zeros((6, 6)), bounds, s.position.copy()))
        if len(parts) > 1:
            out.append(Hypothesis("support", s.name, ALL_AXES, np.sum(parts, axis=0), np.zeros((6, 6)), bounds,
                                  s.position.copy()))
    return out


def bridge_points(model: RigidBodyModel) -> list[tuple[str, np.ndarray]]:
    """Candidate contact points of a bridge: every support and the middles and corners of the block's faces at
    the supports' height and at the top (the bounding box of the supports and sensors)."""
    f = model.facility
    pts = np.array([s.position for s in f.supports] + [s.position for s in f.sensors])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid = 0.5 * (lo + hi)
    zs = sorted({float(np.mean([s.position[2] for s in f.supports])), float(hi[2])})
    out = [(f"at {s.name}", s.position.copy()) for s in f.supports]
    for z in zs:
        level = "top" if z == hi[2] and len(zs) > 1 else "spring level"
        for label, x, y in (("+x end", hi[0], mid[1]), ("-x end", lo[0], mid[1]), ("+y side", mid[0], hi[1]),
                            ("-y side", mid[0], lo[1]), ("+x+y corner", hi[0], hi[1]), ("+x-y corner", hi[0], lo[1]),
                            ("-x+y corner", lo[0], hi[1]), ("-x-y corner", lo[0], lo[1])):
            out.append((f"{label}, {level}", np.array([x, y, z])))
    return out


def bridge_hypotheses(model: RigidBodyModel, bounds: tuple[float, float] = (0.0, 3.0)) -> list[Hypothesis]:
    """A spring between a block point and the ground along a facility axis (θ = k_bridge / Σ k along it)."""
    cg = model.mass_properties.cg
    total = np.sum([np.diag(s.stiffness_matrix()) for s in model.facility.supports], axis=0)
    out = []
    for name, p in bridge_points(model):
        t = rigid_map(p - cg)
        for a in range(3):
            e = t[a]
            out.append(Hypothesis("bridge", name, AXES[a], total[a] * np.outer(e, e), np.zeros((6, 6)), bounds, p))
    return out


def payload_hypotheses(model: RigidBodyModel, bounds: tuple[float, float] = (-0.3, 0.5),
                       point_bounds: tuple[float, float] = (-0.1, 0.3)) -> list[Hypothesis]:
    """Mass scaled uniformly (all frequencies shift together) or a point mass added on the block top."""
    mp = model.mass_properties
    f = model.facility
    top = max(s.position[2] for s in f.sensors) if f.sensors else mp.cg[2]
    xs = [s.position[0] for s in f.sensors] or [mp.cg[0]]
    # Uniform scaling M(θ) = M₀ (1 + θ): indistinguishable from all springs softening together.
    out = [Hypothesis("payload", "uniform", "mass", np.zeros((6, 6)), model.M.copy(), bounds, mp.cg.copy())]
    for label, x in (("top centre", mp.cg[0]), ("top +x end", max(xs)), ("top -x end", min(xs))):
        p = np.array([x, mp.cg[1], top])
        t = rigid_map(p - mp.cg)
        out.append(Hypothesis("payload", label, "mass", np.zeros((6, 6)), mp.mass * t.T @ t, point_bounds, p))
    return out


def group_hypotheses(hyps: Sequence[Hypothesis]) -> list[list[Hypothesis]]:
    """Group hypotheses of a family whose ΔK, ΔM and bounds coincide: no modal data can separate them."""
    groups: list[list[Hypothesis]] = []
    for h in hyps:
        for g in groups:
            r = g[0]
            scale = max(np.abs(r.d_k).max(), np.abs(r.d_m).max(), 1e-300)
            if (r.family == h.family and r.axis == h.axis and r.bounds == h.bounds
                    and np.allclose(r.d_k, h.d_k, rtol=0, atol=1e-9 * scale)
                    and np.allclose(r.d_m, h.d_m, rtol=0, atol=1e-9 * scale)):
                g.append(h)
                break
        else:
            groups.append([h])
    return groups
