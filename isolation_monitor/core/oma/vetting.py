"""Spurious-pole vetting: every pole SSI selected is tested before it may be paired with a predicted mode.

After the rigid-body projection every pole's shape lies in the 6-DOF space, so a noise or computational pole has
a high MAC with some predicted mode (or with a close group's subspace): a shape match alone never admits a pole
(issue 21). A pole is kept only with the evidence a mode of the block leaves in the window:
- physical damping: 0 < ζ <= `max_damping`;
- stability over orders: it appeared at `min_order_share` of the model orders SSI ran at;
- a second look at the same window: the output spectrum projected on the pole's shape, ψᴴ G(f) ψ / |ψ|² (the
  Welch spectral matrix, `efdd.spectral_matrix`), peaks within the pole's half-power band: a mode is a bell there,
  a spurious pole on the flank of another mode's bell (or in the noise) is not;
- share of the response energy: at that peak the pole's shape carries at least `min_energy_share` of the
  spectrum's trace, and stands at least `min_snr` times above the spectral matrix's weakest direction there (the
  noise: a pole in a direction no mode excites is noise only).
A pole that fails is dropped from the window's modes with a note naming the test: the predicted mode it might
have paired with is then "not identified" in that window (its missing level), never graded as a shift.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .efdd import spectral_matrix
from .ssi import SsiMode


@dataclass(frozen=True)
class VettingConfig:
    """The tests a pole must pass (see module docstring); `enabled` False keeps every pole."""

    enabled: bool = True
    max_damping: float = 0.3
    min_order_share: float = 0.2  # healthy windows of 11 generated families: genuine poles at >= 0.25
    resolution_hz: float = 0.01  # spectral line spacing wanted (shortened to fit the longest segment)
    band_floor: float = 0.01  # the half-power band searched is at least ± this share of the frequency
    look_factor: float = 3.0  # the peak must beat the spectrum's edges of a band this many half-bands wide
    min_energy_share: float = 0.05
    min_snr: float = 5.0  # healthy windows of 11 generated families: genuine poles at >= 22

    def validate(self) -> None:
        """Raise ConfigError naming the first value that cannot work."""
        if not (0 < self.max_damping <= 1 and 0 <= self.min_order_share <= 1 and 0 <= self.min_energy_share <= 1):
            raise ConfigError("vetting: max_damping in (0, 1], min_order_share and min_energy_share in [0, 1]")
        if not (self.resolution_hz > 0 and self.band_floor > 0 and self.look_factor > 1):
            raise ConfigError("vetting: resolution_hz and band_floor must be > 0 and look_factor > 1")


@dataclass(frozen=True)
class PoleVerdict:
    """What vetting found of one pole: kept or not, the failed tests (one phrase each) and the figures."""

    frequency_hz: float
    kept: bool
    failed: tuple[str, ...]
    order_share: float
    peak_hz: float  # where the projected spectrum peaks in the pole's band (nan: at the band's edge, no peak)
    energy_share: float
    snr: float  # the projected spectrum at the peak over the noise (the spectral matrix's weakest direction)


def _spectrum(segments: Sequence[np.ndarray], fs: float, resolution_hz: float) -> tuple[np.ndarray, np.ndarray]:
    nperseg = int(2 ** np.ceil(np.log2(fs / resolution_hz)))
    longest = max(s.shape[0] for s in segments)
    nperseg = min(nperseg, int(2 ** np.floor(np.log2(max(longest // 4, 8)))))
    return spectral_matrix(tuple(segments), fs, nperseg)


def _second_look(f: np.ndarray, g: np.ndarray, mode: SsiMode, cfg: VettingConfig) -> tuple[float, float, float]:
    """(peak frequency, energy share, peak over noise) of the spectrum projected on the pole's shape within its
    half-power band; the peak is nan when the projection is not a local maximum above the look band's edges (no
    bell of its own); the noise is the spectral matrix's smallest eigenvalue at the peak."""
    psi = np.asarray(mode.shape, complex)
    norm = float(np.real(np.vdot(psi, psi)))
    if not norm > 0 or f.size < 3:
        return float("nan"), 0.0, 0.0
    df = float(f[1] - f[0])
    half = max(float(mode.damping_ratio), cfg.band_floor) * mode.frequency_hz + 1.5 * df
    look = np.nonzero(np.abs(f - mode.frequency_hz) <= cfg.look_factor * half)[0]
    if look.size < 3:
        return float("nan"), 0.0, 0.0
    gl = g[look]
    proj = np.real(np.einsum("i,fij,j->f", np.conj(psi), gl, psi)) / norm
    trace = np.real(np.einsum("fii->f", gl))
    inner = np.abs(f[look] - mode.frequency_hz) <= half
    k = int(np.argmax(np.where(inner, proj, -np.inf)))
    edges = max(float(proj[0]), float(proj[-1]))
    share = float(proj[k] / trace[k]) if trace[k] > 0 else 0.0
    floor = float(np.linalg.eigvalsh(gl[k])[0])  # the spectrum's weakest direction there: the noise, at most
    snr = float(proj[k] / floor) if floor > 0 else float("inf")
    peaked = proj[k] > edges and 0 < k < look.size - 1 and proj[k] >= proj[k - 1] and proj[k] >= proj[k + 1]
    return (float(f[look][k]) if peaked else float("nan")), share, snr


def vet_poles(segments: Sequence[np.ndarray], fs: float, modes: Sequence[SsiMode], n_orders: int,
              config: VettingConfig = VettingConfig()) -> list[PoleVerdict]:
    """One verdict per mode (same order): `segments` the analysed (n_k, nch) rows at `fs` the modes were
    identified from, `n_orders` the model orders SSI ran at."""
    if not modes:
        return []
    f, g = _spectrum(segments, fs, config.resolution_hz)
    out = []
    for m in modes:
        failed = []
        if not 0 < m.damping_ratio <= config.max_damping:
            failed.append(f"damping {m.damping_ratio:.3f} not physical")
        share = m.n_orders / n_orders if n_orders > 0 else 1.0
        if share < config.min_order_share:
            failed.append(f"stable at {m.n_orders} of {n_orders} orders")
        peak, energy, snr = _second_look(f, g, m, config)
        if not np.isfinite(peak):
            failed.append("no spectral peak of its shape in its band")
        if energy < config.min_energy_share:
            failed.append(f"{100 * energy:.0f} % of the response energy at its frequency")
        if snr < config.min_snr:
            failed.append(f"its spectrum only {snr:.1f} x the noise")
        out.append(PoleVerdict(float(m.frequency_hz), not failed, tuple(failed), float(share), peak, energy, snr))
    return out


def vetted(segments: Sequence[np.ndarray], fs: float, modes: Sequence[SsiMode], n_orders: int,
           config: VettingConfig = VettingConfig()) -> tuple[tuple[SsiMode, ...], list[str]]:
    """The modes that pass `vet_poles`, and one note per dropped pole ("vetting: pole at f Hz dropped: why")."""
    if not config.enabled:
        return tuple(modes), []
    verdicts = vet_poles(segments, fs, modes, n_orders, config)
    keep = tuple(m for m, v in zip(modes, verdicts, strict=True) if v.kept)
    notes = [f"vetting: pole at {v.frequency_hz:.4g} Hz dropped: {'; '.join(v.failed)}" for v in verdicts
             if not v.kept]
    return keep, notes


__all__ = ["PoleVerdict", "VettingConfig", "vet_poles", "vetted"]
