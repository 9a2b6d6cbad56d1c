"""Modal math shared by the model, identification, assessment and diagnosis: the one home of the MAC, unit
sensor-point shapes, the sign convention, close-mode groups and the pairing of identified with reference modes.

One rule for degenerate shapes everywhere: a zero shape agrees with nothing (its MAC with any shape is 0), stays
zero when made unit, and so is never paired. docs/identification.md ("Pairing") explains the choice of gates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from .errors import ConfigError

FloatArray = NDArray[np.float64]

_FORBIDDEN = 1e6  # assignment cost of a pair the gates forbid


def mac_matrix(a: ArrayLike, b: ArrayLike, weight: ArrayLike | None = None) -> FloatArray:
    """MAC |aᵢᴴ W bⱼ|² / ((aᵢᴴ W aᵢ)(bⱼᴴ W bⱼ)) between every row of `a` and every row of `b` (real or complex;
    W = I by default); 0 where either shape is zero."""
    am = np.atleast_2d(np.asarray(a))
    bm = np.atleast_2d(np.asarray(b))
    if weight is None:
        num = np.abs(np.conj(am) @ bm.T) ** 2
        den = np.outer(np.sum(np.abs(am) ** 2, axis=1), np.sum(np.abs(bm) ** 2, axis=1))
    else:
        w = np.asarray(weight, float)
        num = np.abs(np.conj(am) @ w @ bm.T) ** 2
        den = np.outer(np.real(np.einsum("ij,jk,ik->i", np.conj(am), w, am)),
                       np.real(np.einsum("ij,jk,ik->i", np.conj(bm), w, bm)))
    with np.errstate(invalid="ignore", divide="ignore"):
        out: FloatArray = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    return out


def mpc(shapes: ArrayLike) -> FloatArray:
    """Modal phase collinearity of each row of a complex (m, n) array (or of one vector): 1 for a real
    (mono-phase, classically damped) shape, towards 0 for a shape whose components move with spread phases."""
    s = np.atleast_2d(np.asarray(shapes, complex))
    re, im = s.real, s.imag
    sxx = np.sum(re * re, axis=1)
    syy = np.sum(im * im, axis=1)
    sxy = np.sum(re * im, axis=1)
    root = np.sqrt((sxx - syy) ** 2 + 4 * sxy * sxy)
    out: FloatArray = (root / np.maximum(sxx + syy, 1e-300)) ** 2
    return out


def positive_largest(rows: ArrayLike) -> NDArray[np.generic]:
    """The sign convention of a mode shape (whose sign is arbitrary): each row (or a single vector) flipped so
    that its largest-magnitude component has a non-negative real part."""
    s = np.asarray(rows)
    flat = np.atleast_2d(s)
    idx = np.argmax(np.abs(flat), axis=1)
    sign = np.where(np.real(flat[np.arange(flat.shape[0]), idx]) >= 0, 1.0, -1.0)
    out = flat * sign[:, None]
    return np.asarray(out.reshape(s.shape))


def unit_rows(rows: ArrayLike) -> FloatArray:
    """Each row divided by its norm; zero rows stay zero."""
    s = np.atleast_2d(np.asarray(rows, float))
    norm = np.linalg.norm(s, axis=1, keepdims=True)
    out: FloatArray = np.divide(s, norm, out=np.zeros_like(s), where=norm > 0)
    return out


def unit_shapes(model_shapes: ArrayLike, sensor_map: ArrayLike) -> FloatArray:
    """Sensor-point translation vectors (rows) of q-shapes (columns, (6, n)), unit norm, largest component
    positive."""
    s = (np.asarray(sensor_map, float) @ np.asarray(model_shapes, float)).T
    out: FloatArray = positive_largest(unit_rows(s)).astype(float)
    return out


def align_signs(shapes: ArrayLike, to: ArrayLike) -> FloatArray:
    """Flip each row of `shapes` so its dot product with the same row of `to` (or with `to` itself, one vector)
    is non-negative; a row orthogonal to its partner keeps its sign."""
    s = np.asarray(shapes, float)
    dot = np.sum(s * np.asarray(to, float), axis=-1)
    out: FloatArray = s * np.where(dot < 0, -1.0, 1.0)[..., None]
    return out


def close_groups(frequency_hz: ArrayLike, close_pct: float,
                 damping_ratio: ArrayLike | None = None) -> list[tuple[int, ...]]:
    """For each mode, the modes (itself included) chained to it by neighbours less than `close_pct` apart or, with
    `damping_ratio`, whose half-power bands overlap (f₂ − f₁ < ζ₁f₁ + ζ₂f₂: heavily damped modes); `close_pct`
    0 groups nothing.

    Nearly repeated or overlapping modes (surge/sway of a symmetric block; two modes at 15 % damping 5 % apart)
    are identified as any mix of their shapes; only the subspace they span is meaningful.
    """
    f = np.asarray(frequency_hz, float)
    z = np.zeros(f.size) if damping_ratio is None else np.nan_to_num(np.asarray(damping_ratio, float))
    order = np.argsort(f)
    groups: list[list[int]] = []
    for i in order:
        j = groups[-1][-1] if groups else -1
        near = j >= 0 and close_pct > 0 and 100.0 * (f[i] - f[j]) / f[j] < close_pct
        overlap = j >= 0 and close_pct > 0 and f[i] - f[j] < z[i] * f[i] + z[j] * f[j]
        if near or overlap:
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    out: list[tuple[int, ...]] = [()] * f.size
    for g in groups:
        for i in g:
            out[i] = tuple(sorted(g))
    return out


def subspace_share(shapes: ArrayLike, basis: ArrayLike) -> FloatArray:
    """Share of each row of `shapes` (m, n) lying in the span of the rows of `basis` (k, n), real or complex; 0 for a
    zero shape. With one basis row it is the MAC."""
    s = np.atleast_2d(np.asarray(shapes))
    q, _ = np.linalg.qr(np.atleast_2d(np.asarray(basis)).T)
    norm = np.sum(np.abs(s) ** 2, axis=1)
    proj = np.sum(np.abs(np.conj(q.T) @ s.T) ** 2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out: FloatArray = np.where(norm > 0, proj / np.where(norm > 0, norm, 1.0), 0.0)
    return out


def subspace_mac(ref_shapes: ArrayLike, groups: list[tuple[int, ...]], shapes: ArrayLike) -> FloatArray:
    """(n_ref, n) share of each shape lying in the span of reference mode i's group (real shapes); 0 for a zero
    shape. For a mode alone in its group this is exactly the MAC."""
    ref = np.atleast_2d(np.asarray(ref_shapes, float))
    ids = np.atleast_2d(np.asarray(shapes, float))
    out = np.zeros((ref.shape[0], ids.shape[0]))
    for i, g in enumerate(groups):
        out[i] = subspace_share(ids, ref[list(g)])
    return out


@dataclass(frozen=True)
class PairingGates:
    """When an identified mode may be paired with a reference mode at all: within `max_deviation_pct` of its
    frequency and with a MAC of at least `min_mac`, taken on the shape subspace of reference modes closer than
    `close_modes_pct` (0: every mode on its own shape).

    `group_span_pct` > 0: a subspace MAC alone never admits a candidate. One whose MAC with the mode's own shape
    is below `min_mac` pairs only when its frequency lies within the close group's span widened by this share:
    after the rigid-body projection every pole's shape lies in the 6-DOF space, so a noise pole far from the group
    has a high share in its subspace too (issue 21). 0 (the default for calibration and pooling): off."""

    max_deviation_pct: float = 25.0
    min_mac: float = 0.3
    close_modes_pct: float = 3.0
    group_span_pct: float = 0.0

    def __post_init__(self) -> None:
        for name in ("max_deviation_pct", "close_modes_pct", "group_span_pct"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"pairing {name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(self.min_mac, int | float) and 0 <= self.min_mac <= 1):
            raise ConfigError(f"pairing min_mac must be in [0, 1], got {self.min_mac!r}")


@dataclass(frozen=True)
class Pair:
    """Reference mode `reference` paired with candidate `identified` (indices); `mac` is the gating MAC (on the
    close group's subspace), `mode_mac` the MAC with the reference mode's own shape."""

    reference: int
    identified: int
    mac: float
    mode_mac: float


def pair_modes(ref_frequency_hz: ArrayLike, ref_shapes: ArrayLike, frequency_hz: ArrayLike, shapes: ArrayLike,
               gates: PairingGates = PairingGates(), weight: ArrayLike | None = None,
               ref_damping: ArrayLike | None = None, ref_range_hz: ArrayLike | None = None) -> list[Pair]:
    """The one pairing of candidate modes with reference modes: one-to-one, minimising Σ |Δf|/f / gate +
    (1 − MAC) / (1 − min_mac), never across the gates. Shapes are real rows; `weight` (e.g. the mass matrix) is
    the inner product the MAC is taken in; `ref_damping` lets overlapping reference modes share their subspace
    (`close_groups`); `ref_range_hz` (n_ref, 2), when given, is the frequency interval each reference mode can
    physically reach (`core.monitor.assess.reachable_range`): a candidate outside it is no pairing."""
    ref_f = np.asarray(ref_frequency_hz, float).reshape(-1)
    f = np.asarray(frequency_hz, float).reshape(-1)
    if ref_f.size == 0 or f.size == 0:
        return []
    ref_s = np.atleast_2d(np.asarray(ref_shapes, float))
    s = np.atleast_2d(np.asarray(shapes, float))
    if weight is not None:
        chol = scipy.linalg.cholesky(np.asarray(weight, float), lower=True)
        ref_s, s = ref_s @ chol, s @ chol  # aᵀ W b = (Lᵀa)ᵀ(Lᵀb)
    plain = mac_matrix(ref_s, s)
    groups = close_groups(ref_f, gates.close_modes_pct, ref_damping)
    grouped = not all(len(g) == 1 for g in groups)
    mac = subspace_mac(ref_s, groups, s) if grouped else plain
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(f[None, :] - ref_f[:, None]) / ref_f[:, None]
    gate_f = max(gates.max_deviation_pct / 100.0, 1e-12)
    # the plain MAC orders partners inside a close group when the shapes are clean; the group's MAC gates
    cost = rel / gate_f + (1.0 - plain) / max(1.0 - gates.min_mac, 1e-12)
    forbidden = (rel > gate_f) | (mac < gates.min_mac) | ~np.isfinite(cost)
    if grouped and gates.group_span_pct > 0:
        widen = gates.group_span_pct / 100.0
        lo = np.array([ref_f[list(g)].min() for g in groups]) * (1.0 - widen)
        hi = np.array([ref_f[list(g)].max() for g in groups]) * (1.0 + widen)
        outside = (f[None, :] < lo[:, None]) | (f[None, :] > hi[:, None])
        forbidden |= (plain < gates.min_mac) & outside
    if ref_range_hz is not None:
        rng = np.asarray(ref_range_hz, float).reshape(ref_f.size, 2)
        forbidden |= (f[None, :] < rng[:, :1]) | (f[None, :] > rng[:, 1:])
    rows, cols = linear_sum_assignment(np.where(forbidden, _FORBIDDEN, cost))
    return [Pair(int(i), int(j), float(mac[i, j]), float(plain[i, j]))
            for i, j in zip(rows, cols, strict=True) if not forbidden[i, j]]


def track_modes(ref_frequency_hz: ArrayLike, ref_shapes: ArrayLike, frequency_hz: ArrayLike, shapes: ArrayLike,
                frequency_weight: float = 0.1) -> NDArray[np.intp]:
    """For a model changed continuously (a hypothesis, a payload), which of its new modes (columns) continues
    each reference mode: a complete one-to-one assignment on (1 − MAC) + `frequency_weight` |ln f / f_ref|, so
    close modes that swap order keep their shapes. Returns the candidate index per reference mode."""
    ref_f = np.asarray(ref_frequency_hz, float).reshape(-1)
    f = np.asarray(frequency_hz, float).reshape(-1)
    cost = 1.0 - mac_matrix(ref_shapes, shapes)
    if frequency_weight:
        cost = cost + frequency_weight * np.abs(np.log(f[None, :] / ref_f[:, None]))
    _, col = linear_sum_assignment(cost)
    out: NDArray[np.intp] = col
    return out


__all__ = ["FloatArray", "Pair", "PairingGates", "align_signs", "close_groups", "mac_matrix", "mpc", "pair_modes",
           "positive_largest", "subspace_mac", "subspace_share", "track_modes", "unit_rows", "unit_shapes"]
