"""One window's gross change, explained by one physical change of the block (issue 21).

An ERROR that trips the interlock needs the evidence a real change leaves. Over two overlapping windows that is
persistence (`interlock_rule.Confirmation`); within one window it is a shift far beyond the noise that the model
family explains as a whole: every mode seen where one harmful change (a bridge, or a support losing at least
`min_loss` of its stiffness) puts it, in frequency and in shape, while "nothing changed" is far off (a χ² gain
of `min_gain`) and the change shows besides the moved frequency (another mode or the shapes). A lone
spurious pole is no such evidence: no single change moves one mode by that much and leaves the others and its
own shape as they were.

The window's modes are paired with the predicted ones loosely here (no reachable range, no group span: a
bridged mode lies beyond what a support change reaches, and its shape may leave its close group's span), then the
`Localiser`'s hypotheses (core/monitor/localise.py) are fitted against the model as reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.stats

from ..modal import PairingGates, align_signs, mac_matrix, pair_modes, unit_shapes
from ..results import WindowResult
from .assess import PredictedModes, Thresholds
from .localise import Localiser, ModalObservation, ModalReference

LOOSE = PairingGates(max_deviation_pct=25.0, min_mac=0.5, close_modes_pct=0.0, group_span_pct=0.0)


@dataclass(frozen=True)
class CoherenceRule:
    """When one window alone is a gross, physically coherent change (module docstring)."""

    model_std_pct: float = 1.0  # the model's own 1-σ per mode (a calibrated fit's, when larger)
    shape_std: float = 0.07  # a unit shape's σ per direction against the model (service.MODEL_REFERENCE_SHAPE_STD)
    # the change's χ² gain over "nothing changed" at least this (one parameter): ~6 σ, a chance of ~2e-9 per
    # hypothesis and window, so ~150 hypotheses over a year of 5-minute windows (~1e5) rarely see one by chance
    min_gain: float = 36.0
    shape_slack: float = 0.05  # a moved mode's MAC with the change's shape may fall this below the unchanged one's
    max_mode_sigma: float = 3.0  # every seen mode's frequency within this many σ of the change's prediction
    fit_probability: float = 0.999  # the change's χ² within this quantile of its degrees of freedom
    min_probability: float = 0.5  # the change the most probable of the hypotheses
    min_loss: float = 0.2  # a support change counts when it loses at least this share of its stiffness
    # another mode shifted this many σ (as the change predicts) corroborates it, or the shapes' χ² gain of the
    # change over "nothing changed" above its square
    corroborate_sigma: float = 3.0


@dataclass(frozen=True)
class OneChange:
    """The single change that explains a window: its family, where, axis, θ and a one-line message."""

    family: str
    name: str
    axis: str
    theta: float
    message: str


def _observation(window: WindowResult, ref: PredictedModes, loc: Localiser,
                 thresholds: Thresholds) -> tuple[ModalObservation, np.ndarray] | None:
    """The window's modes paired loosely, as the localiser takes them, and each paired mode's deviation (%)."""
    modes = [m for m in window.modes if np.isfinite(m.frequency_hz) and m.frequency_hz > 0]
    if not modes:
        return None
    h = loc.family.H
    s = unit_shapes(np.array([np.real(m.shape) for m in modes]).T, h)
    fid = np.array([m.frequency_hz for m in modes])
    ref_shape = loc.family.s0
    n = ref.frequency_hz.size
    f, sd = np.full(n, np.nan), np.full(n, np.nan)
    shapes = np.full((n, h.shape[0]), np.nan)
    for p in pair_modes(ref.frequency_hz, ref_shape, fid, s, LOOSE):
        i, j = p.reference, p.identified
        std = modes[j].frequency_std_hz
        if not (np.isfinite(std) and std > 0) or 100 * std / fid[j] > thresholds.bridge_max_std_pct:
            continue  # an uncertain pole is no gross evidence
        f[i], sd[i] = fid[j], std
        shapes[i] = align_signs(s[j], ref_shape[i])
    dev = 100.0 * (f / ref.frequency_hz - 1.0)
    return ModalObservation(f, sd, shapes, np.zeros(n), 1), dev


def one_change(window: WindowResult, ref: PredictedModes, thresholds: Thresholds, loc: Localiser,
               rule: CoherenceRule = CoherenceRule()) -> OneChange | None:
    """The harmful single change that explains this window's gross shift (None: no such evidence)."""
    fam = loc.family
    if fam.f0.shape != ref.frequency_hz.shape or not np.allclose(fam.f0, ref.frequency_hz, rtol=1e-6):
        return None  # predictions changed since (a payload update): the family describes another block
    got = _observation(window, ref, loc, thresholds)
    if got is None:
        return None
    obs, dev = got
    seen = np.isfinite(obs.frequency_hz)
    n = ref.frequency_hz.size
    if seen.sum() < max(n - 1, 1):
        return None
    limit = thresholds.frequency_error_pct
    if not (limit > 0 and np.nanmax(np.abs(dev)) > limit):
        return None  # nothing beyond the error limit: no gross change to explain
    std_pct = np.full(n, rule.model_std_pct)
    if ref.frequency_std_pct is not None:
        std_pct = np.maximum(std_pct, np.asarray(ref.frequency_std_pct, float))
    mref = ModalReference(ref.frequency_hz, std_pct / 100.0 * ref.frequency_hz, fam.s0, np.full(n, rule.shape_std))
    null = loc.null_chi2(obs, mref)
    if null < rule.min_gain:
        return None
    fits = [f for f in loc.fit_all(obs, mref) if f.identified]
    if not fits:
        return None
    best = fits[0]
    if len(best.groups) != 1 or best.probability < rule.min_probability:
        return None
    theta = float(best.theta[0])
    harmful = (best.family == "bridge" and theta > 0) or (best.family == "support" and theta <= -rule.min_loss)
    if not harmful:
        return None
    dof = max(loc.dof(obs) - 1, 1)
    if best.chi2 > scipy.stats.chi2.ppf(rule.fit_probability, dof) or null - best.chi2 < rule.min_gain:
        return None
    # every seen mode where the change puts it, and the moved modes' shapes changed as it says
    h = loc.groups[best.groups[0]][0]
    pred = fam.predict(h.d_k, h.d_m, theta)
    f_pred = ref.frequency_hz * (1.0 + pred.frequency)
    s_pred = fam.s0 + pred.shape
    sig = np.hypot(obs.frequency_std_hz, mref.frequency_std_hz)
    if np.nanmax(np.abs(obs.frequency_hz - f_pred)[seen] / sig[seen]) > rule.max_mode_sigma:
        return None
    moved = seen & (np.abs(dev) > limit)
    mac_new = np.array([mac_matrix(obs.shape[i][None], s_pred[i][None])[0, 0] if seen[i] else np.nan
                        for i in range(n)])
    mac_old = np.array([mac_matrix(obs.shape[i][None], fam.s0[i][None])[0, 0] if seen[i] else np.nan
                        for i in range(n)])
    if np.any(mac_new[moved] < mac_old[moved] - rule.shape_slack):
        return None  # a moved mode's shape is further from what the change says than from the unchanged one
    # corroborated: besides the moved mode's frequency, the change shows elsewhere as it predicts: another mode
    # shifted beyond the noise the same way, or the shapes changed beyond their noise towards the prediction (a
    # lone pole off its mode, the others and its shape as they were, is never enough)
    z_obs = (obs.frequency_hz - ref.frequency_hz) / sig
    z_pred = (f_pred - ref.frequency_hz) / sig
    others = seen & ~moved & (np.abs(z_obs) > rule.corroborate_sigma) & (np.abs(z_pred) > rule.corroborate_sigma) \
        & (np.sign(z_obs) == np.sign(z_pred))
    d_old = np.sum((obs.shape - fam.s0)[seen] ** 2, axis=1)
    d_new = np.sum((obs.shape - s_pred)[seen] ** 2, axis=1)
    shape_gain = float(np.sum(d_old - d_new)) / rule.shape_std**2  # the shapes' χ² gain of the change over none
    if not (np.any(others) or shape_gain > rule.corroborate_sigma**2):
        return None
    where = " or ".join(loc.groups[best.groups[0]][k].name for k in range(min(3, len(loc.groups[best.groups[0]]))))
    if best.family == "bridge":
        what = f"bridge {where} {h.axis}: +{100 * theta:.0f} % of the total {h.axis} stiffness"
    else:
        what = f"support {where} {h.axis} stiffness {100 * theta:+.0f} %"
    moved_txt = ", ".join(f"mode {i + 1} {dev[i]:+.1f} %" for i in np.nonzero(moved)[0])
    return OneChange(best.family, h.name, h.axis, theta,
                     f"one physical change explains this window ({moved_txt}): {what} (p={best.probability:.2f})")


__all__ = ["CoherenceRule", "OneChange", "one_change"]
