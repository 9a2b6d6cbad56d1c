"""Synthetic identified modes with known truth, for tests and benchmarks that need no identification run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..core.modal import unit_shapes
from ..core.model.rigid_body import RigidBodyModel
from ..core.monitor.hypotheses import AXES
from ..core.results import DataQuality, IdentifiedMode, WindowResult


def scaled_support(model: RigidBodyModel, name: str, axis: str, factor: float) -> RigidBodyModel:
    """The model with one support's stiffness on one axis multiplied by `factor`."""
    fac = model.facility
    fac.support(name)
    a = AXES.index(axis)
    supports = []
    for s in fac.supports:
        if s.name == name:
            k = s.stiffness.copy()
            k[a] *= factor
            s = replace(s, stiffness=k)
        supports.append(s)
    return RigidBodyModel.from_facility(fac.with_supports(supports))


def synthetic_windows(model: RigidBodyModel, times_s: np.ndarray, rng: np.random.Generator, *,
                      frequency_std_pct: float | np.ndarray = 0.3, shape_std: float = 0.05, correlation: float = 0.5,
                      p_missing: float = 0.03, level: np.ndarray | None = None, window_s: float = 600.0,
                      quality: DataQuality | None = None, mixing_std: float = 0.0,
                      close_pct: float = 3.0) -> list[WindowResult]:
    """Windows of identified modes of `model` (its damped modes) as identification would report them.

    Frequencies scatter with 1-σ `frequency_std_pct` (a scalar or one per mode, scaled per window by `level`,
    e.g. a varying excitation), unit sensor-point shapes with `shape_std` per direction in the range of the sensor
    map, both with lag-1 correlation `correlation` (≤ 0.5) between successive windows (overlap); a mode is missing
    with probability `p_missing`; the reported σ is the true one. `mixing_std` (rad, scaled by `level`) rotates
    the shapes of modes closer than `close_pct` within their shared plane by a random angle per window, as SSI
    mixes close modes: shape errors then lie mostly along the partner's shape, not evenly in every direction.
    """
    modes = model.damped_modes()
    h = model.sensor_map()
    hp = np.linalg.pinv(h)
    # Shape noise lives where a rigid-body projection puts it: in the range of H, `shape_std` per direction.
    proj = h @ hp
    n, c = len(modes), h.shape[0]
    f0 = np.array([m.frequency_hz for m in modes])
    s0 = unit_shapes(np.array([m.shape for m in modes]).T, h)
    scale = np.ones(len(times_s)) if level is None else np.asarray(level, float)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if abs(f0[j] / f0[i] - 1) * 100 < close_pct]
    # MA(1) noise: successive windows share data (lag-1 correlation), windows two steps apart do not.
    b = 1.0 if correlation >= 0.5 else (1 - np.sqrt(max(1 - 4 * correlation**2, 0.0))) / (2 * correlation or 1.0)
    norm = np.sqrt(1 + b * b)
    uf, us = rng.standard_normal(n), rng.standard_normal((n, c))
    out = []
    for k, t in enumerate(times_s):
        vf, vs = rng.standard_normal(n), rng.standard_normal((n, c))
        ef, es = (vf + b * uf) / norm, (vs + b * us) / norm
        uf, us = vf, vs
        sig = np.broadcast_to(np.asarray(frequency_std_pct, float), (n,)) / 100 * scale[k]
        mixed = s0.copy()
        for i, j in pairs:
            a = mixing_std * scale[k] * rng.standard_normal() if mixing_std > 0 else 0.0
            mixed[i], mixed[j] = np.cos(a) * s0[i] + np.sin(a) * s0[j], np.cos(a) * s0[j] - np.sin(a) * s0[i]
        ids = []
        for i in range(n):
            if rng.random() < p_missing:
                continue
            s = mixed[i] + shape_std * scale[k] * (proj @ es[i])
            f = f0[i] * (1 + sig[i] * ef[i])
            ids.append(IdentifiedMode(frequency_hz=float(f), damping_ratio=modes[i].damping_ratio, shape=hp @ s,
                                      frequency_std_hz=float(f * sig[i])))
        out.append(WindowResult(float(t) - window_s, float(t), tuple(ids), quality or DataQuality()))
    return out
