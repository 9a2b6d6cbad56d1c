"""Measured modes for model updating from a recording: its identified windows pooled per mode.

Every window's modes are paired with the model's (`modal.pair_modes`), then again with the pooled estimate (so a
model that is off does not decide the pairing; modes the windows agree on but the design does not resemble are
clustered over windows), and averaged per mode: frequencies weighted by their reported σ (none more than a window
with the median σ), damping ratios, unit sensor-point shapes. A pooled 1-σ is the larger of what the windows report
and what their scatter shows, shrunk by the effective number of independent windows (overlapping windows share
data), with a floor for what identification cannot average away (its bias; docs/calibrate.md). Shape errors are far
from isotropic (close modes mix), so each mode's shape carries the whitening of its observed scatter
(`trend.shape_metric`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import DataError
from ..modal import PairingGates, align_signs, pair_modes, unit_rows, unit_shapes
from ..model.measured import FloatArray, MeasuredMode, ModalData
from ..model.rigid_body import RigidBodyModel
from ..results import IdentifiedMode, WindowResult
from .trend import shape_metric

Hit = tuple[IdentifiedMode, FloatArray]  # an identified mode and its unit shape at the sensors


@dataclass(frozen=True)
class PoolConfig:
    """How windows are pooled. Floors: identification's own bias (measured: SSI at 25 Hz reads 0.03-0.11 % high
    over 44 windows per mode), damping scatter that does not average away, and shape errors of a rigid-body fit."""

    frequency_floor_pct: float = 0.1
    damping_floor: float = 0.1  # relative to ζ
    shape_floor: float = 0.005
    window_shape_std: float = 0.07  # per direction, a window's unit shape, when too few windows show the scatter
    default_frequency_std_pct: float = 0.3  # a window's σ when identification reported none
    min_share: float = 0.25  # a mode found in fewer windows than this share (and than 2) is left out
    shape_eigen_floor: float = 0.5  # `trend.shape_metric`: no direction is trusted beyond 1/√0.5 of the mean scatter


def overlap_inflation(overlap: float) -> float:
    """Variance inflation of a mean over windows overlapping by `overlap`: Σ_k ρ_k with ρ_k = max(0, 1 − |k|(1 −
    overlap)), the share of data two windows k steps apart have in common."""
    step = 1.0 - overlap
    lags = np.arange(1, math.ceil(1.0 / max(step, 1e-9)) + 1)
    return float(1.0 + 2.0 * np.sum(np.maximum(0.0, 1.0 - lags * step)))


def pool_windows(model: RigidBodyModel, windows: Sequence[WindowResult], overlap: float = 0.5,
                 source: Sequence[str] = (), config: PoolConfig | None = None) -> ModalData:
    """The modes of `model` as seen over `windows` (identified with `model`'s sensor map), one per design mode
    found often enough; DataError when no window has a mode."""
    cfg = config or PoolConfig()
    h = model.sensor_map()
    design = model.damped_modes()
    f_ref = np.array([m.frequency_hz for m in design])
    u_ref = unit_shapes(np.array([m.shape for m in design]).T, h)
    per_window: list[tuple[list[IdentifiedMode], FloatArray]] = []
    for w in windows:
        modes = [m for m in w.modes if math.isfinite(m.frequency_hz) and m.frequency_hz > 0]
        if modes:
            per_window.append((modes, unit_shapes(np.array([np.real(m.shape) for m in modes]).T, h)))
    if not per_window:
        raise DataError(f"no mode identified in any of the {len(windows)} windows")
    loose, tight = PairingGates(max_deviation_pct=40.0, min_mac=0.5), PairingGates(max_deviation_pct=10.0, min_mac=0.5)
    hits, rest = _collect(per_window, f_ref, u_ref, loose)
    refs = [(float(np.median([m.frequency_hz for m, _ in found])), _mean_shape([u for _, u in found], u_ref[i]))
            for i, found in enumerate(hits) if found]
    # modes the design does not resemble (shapes changed beyond recognition) but the windows agree on
    for f, u in _clusters(rest, tight)[: len(design) - len(refs)]:
        refs.append((f, u))
    f_pool = np.array([f for f, _ in refs])
    u_pool = np.array([u for _, u in refs])
    hits, _ = _collect(per_window, f_pool, u_pool, tight)
    infl = overlap_inflation(overlap)
    basis = scipy.linalg.orth(h)  # rigid-body sensor shapes live in the sensor map's range
    out, notes = [], []
    need = max(2, math.ceil(cfg.min_share * len(windows))) if len(windows) > 1 else 1
    for i, found in enumerate(hits):
        if len(found) < need:
            notes.append(f"mode near {f_pool[i]:.3f} Hz found in only {len(found)} of {len(windows)} windows: left out")
            continue
        out.append(_pooled(found, u_pool[i], infl, basis, cfg))
    out.sort(key=lambda m: m.frequency_hz)
    if not out:
        raise DataError(f"no mode was identified in enough of the {len(windows)} windows to calibrate on")
    return ModalData(tuple(out), tuple(source), tuple(notes))


def _collect(per_window: Sequence[tuple[list[IdentifiedMode], FloatArray]], f_ref: FloatArray, u_ref: FloatArray,
             gates: PairingGates) -> tuple[list[list[Hit]], list[list[Hit]]]:
    """Per reference mode the (mode, unit shape) of each window paired with it; and per window the unpaired."""
    hits: list[list[Hit]] = [[] for _ in f_ref]
    rest: list[list[Hit]] = []
    for modes, shapes in per_window:
        pairs = pair_modes(f_ref, u_ref, [m.frequency_hz for m in modes], shapes, gates)
        for p in pairs:
            hits[p.reference].append((modes[p.identified], shapes[p.identified]))
        paired = {p.identified for p in pairs}
        rest.append([(m, u) for j, (m, u) in enumerate(zip(modes, shapes, strict=True)) if j not in paired])
    return hits, rest


def _clusters(rest: Sequence[Sequence[Hit]], gates: PairingGates) -> list[tuple[float, FloatArray]]:
    """Modes that recur over windows (each window's unpaired modes paired with a growing list of seeds), as
    (median frequency, mean shape), the most frequent first."""
    seeds: list[list[Hit]] = []
    for modes in rest:
        if not modes:
            continue
        if seeds:
            f_s = np.array([np.median([m.frequency_hz for m, _ in c]) for c in seeds])
            u_s = np.array([_mean_shape([u for _, u in c], c[0][1]) for c in seeds])
            pairs = pair_modes(f_s, u_s, [m.frequency_hz for m, _ in modes], np.array([u for _, u in modes]), gates)
        else:
            pairs = []
        for p in pairs:
            seeds[p.reference].append(modes[p.identified])
        paired = {p.identified for p in pairs}
        seeds += [[mu] for j, mu in enumerate(modes) if j not in paired]
    seeds.sort(key=len, reverse=True)
    return [(float(np.median([m.frequency_hz for m, _ in c])), _mean_shape([u for _, u in c], c[0][1]))
            for c in seeds if len(c) > 1]


def _mean_shape(shapes: Sequence[FloatArray], like: FloatArray) -> FloatArray:
    aligned = align_signs(np.array(shapes), like)
    out: FloatArray = unit_rows(aligned.mean(axis=0))[0]
    return out


def _pooled(found: Sequence[Hit], like: FloatArray, infl: float, basis: FloatArray, cfg: PoolConfig) -> MeasuredMode:
    """One mode's pooled estimate from its (identified mode, unit sensor shape) in each window."""
    n = len(found)
    f = np.array([m.frequency_hz for m, _ in found])
    sd = np.array([m.frequency_std_hz if math.isfinite(m.frequency_std_hz) and m.frequency_std_hz > 0
                   else cfg.default_frequency_std_pct / 100 * m.frequency_hz for m, _ in found])
    # No window counts more than a typical one: a window's σ is itself an estimate, and the windows whose σ came
    # out low would pull the mean their way (at 12-20 % damping by +1 % against 0.3 % for the plain mean).
    w = 1.0 / np.maximum(sd, np.median(sd)) ** 2
    fm = float(np.sum(w * f) / w.sum())
    f_sd = math.sqrt(infl / w.sum())
    if n >= 3:
        f_sd = max(f_sd, float(np.std(f, ddof=1)) * math.sqrt(infl / n))
    f_sd = max(f_sd, cfg.frequency_floor_pct / 100 * fm)
    zm, z_sd = _pooled_damping(found, infl, cfg)
    shapes = align_signs(np.array([u for _, u in found]), like)
    mean = unit_rows(shapes.mean(axis=0))[0]
    rank = basis.shape[1]
    if n >= 3:
        spread = float(np.sqrt(np.sum((shapes - mean) ** 2) / ((n - 1) * max(rank - 1, 1))))
    else:
        spread = cfg.window_shape_std
    u_sd = max(spread * math.sqrt(infl / n), cfg.shape_floor)
    metric = shape_metric(shapes - mean, mean, basis, spread, cfg.shape_eigen_floor, min_windows=rank + 1) \
        if n > rank and spread > 0 else None
    whitening = None if metric is None else metric / u_sd
    return MeasuredMode(fm, f_sd, zm, z_sd, mean, u_sd, n, shape_whitening=whitening)


def _pooled_damping(found: Sequence[Hit], infl: float, cfg: PoolConfig) -> tuple[float, float]:
    z = np.array([m.damping_ratio for m, _ in found])
    ok = np.isfinite(z)
    if not ok.any():
        return float("nan"), float("nan")
    zm = float(np.mean(z[ok]))
    zs = np.array([m.damping_std for m, _ in found])[ok]
    zs = zs[np.isfinite(zs) & (zs > 0)]
    z_sd = math.sqrt(infl / np.sum(1.0 / zs**2)) if zs.size else 0.0
    if ok.sum() >= 3:
        z_sd = max(z_sd, float(np.std(z[ok], ddof=1)) * math.sqrt(infl / ok.sum()))
    return zm, max(z_sd, cfg.damping_floor * abs(zm))


__all__ = ["PoolConfig", "overlap_inflation", "pool_windows"]
