"""Assessment of one identified window against the predicted modes: pairing, deviations, status levels.

Identified modes are paired one-to-one with predicted modes by the pairing of core/modal.py (the diagnosis
pairs the same way), on the shapes at the sensor points (these do not depend on where the CG is assumed to be).
Each predicted mode, each sensor and the isolation as a whole get a `Status` with a stable name, a level and
key-values whose keys carry their units; `isolation_ok` is what a shaker controller interlocks on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

from ...status_names import ISOLATION_STATUS_NAME, mode_status_name, sensor_status_name
from ..errors import ConfigError, DataError
from ..modal import PairingGates, close_groups, pair_modes, track_modes
from ..model.rigid_body import RigidBodyModel
from ..results import IdentifiedMode, Level, Status, UnresolvedModes, WindowResult
from .hypotheses import ModelFamily, payload_hypotheses, support_hypotheses

# Keys of a mode status' values that say why its mode has no partner in the window (the confirmation reads them)
WINDOW_NEEDED_KEY = "window needed (s)"  # a close group this window could not separate (OK: not missing)
IMPLAUSIBLE_KEY = "implausible candidates"  # the only candidates lie beyond any physical change's reach


@dataclass(frozen=True)
class Thresholds:
    """OK/WARN/ERROR limits. Percentages are of the predicted value; a limit of 0 disables that check."""

    frequency_warn_pct: float = 1.0  # |f_id − f_pred| / f_pred above which a mode is WARN
    frequency_error_pct: float = 5.0  # ... and ERROR
    frequency_sigma: float = 4.0  # ... provided the deviation is also this many 1-σ of the window's estimate; 0: off
    mac_warn: float = 0.8  # MAC below which a mode is WARN
    mac_error: float = 0.5  # ... and ERROR
    mac_window_s: float = 600.0  # ... in windows this long; a shorter window's 1 − MAC limits grow as this / T; 0: off
    damping_warn_pct: float = 100.0  # |ζ_id − ζ_pred| / ζ_pred above which a mode is WARN
    damping_error_pct: float = 0.0  # ... and ERROR (off by default: operational damping estimates scatter)
    damping_sigma: float = 4.0  # ... provided the change is also this many 1-σ of the window's estimate; 0: off
    missing_level: Level = Level.WARN  # level of a predicted mode with no identified partner
    pair_max_deviation_pct: float = 25.0  # modes further apart than this are never paired
    pair_min_mac: float = 0.3  # nor modes whose shapes agree less than this
    pair_group_span_pct: float = 3.0  # a close group's subspace MAC admits only within its span widened by this
    pair_range_margin_pct: float = 5.0  # a mode pairs only within its physically reachable range widened by this
    gap_warn_pct: float = 5.0  # share of a sensor's samples missing above which the sensor is WARN
    gap_error_pct: float = 50.0  # ... and ERROR (a sensor not used by identification is always ERROR)
    max_frequency_hz: float = 0.0  # an identified mode above this means a bridged isolation; 0: the facility's
    bridge_max_std_pct: float = 3.0  # ... if its frequency is known this well (1-σ, % of f); a vaguer one: WARN
    close_modes_pct: float = 3.0  # predicted modes closer than this (or overlapping) share a shape subspace; 0: off

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "missing_level":
                if value not in (Level.OK, Level.WARN, Level.ERROR):
                    raise ConfigError(f"missing_level must be OK, WARN or ERROR, got {value!r}")
                object.__setattr__(self, f.name, Level(value))
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"threshold {f.name} must be a finite number >= 0, got {value!r}")
        pairs = (("frequency_warn_pct", "frequency_error_pct"), ("gap_warn_pct", "gap_error_pct"),
                 ("damping_warn_pct", "damping_error_pct"))
        for warn, error in pairs:
            w, e = getattr(self, warn), getattr(self, error)
            if w > 0 and e > 0 and e < w:
                raise ConfigError(f"{error} ({e}) must not be below {warn} ({w})")
        if self.mac_warn > 1 or self.mac_error > 1 or self.pair_min_mac > 1:
            raise ConfigError("MAC thresholds (mac_warn, mac_error, pair_min_mac) must lie in [0, 1]")
        if self.mac_error > self.mac_warn:
            raise ConfigError(f"mac_error ({self.mac_error}) must not exceed mac_warn ({self.mac_warn})")

    @property
    def pairing(self) -> PairingGates:
        """The pairing gates these thresholds set (the diagnosis pairs with the same ones)."""
        return PairingGates(self.pair_max_deviation_pct, self.pair_min_mac, self.close_modes_pct,
                            self.pair_group_span_pct)


@dataclass(frozen=True)
class PredictedModes:
    """The predicted modes as assessment sees them: names, frequencies, damping and shapes at the sensors."""

    labels: tuple[str, ...]
    frequency_hz: np.ndarray  # (m,)
    damping_ratio: np.ndarray  # (m,)
    sensor_shapes: np.ndarray  # (m, 3 * n_sensors)
    sensor_names: tuple[str, ...]
    sensor_map: np.ndarray  # (3 * n_sensors, 6): maps an identified shape in q to the sensors
    max_frequency_hz: float
    hardware_id: str
    # the predictions' own 1-σ in % per mode (a calibrated model's fit, `model_fit.calibrated_std_pct`); None: the
    # design is compared with as it is drawn
    frequency_std_pct: np.ndarray | None = None
    # (m, 2) the frequencies each mode can physically reach (`reachable_range`); None: not bounded
    frequency_range_hz: np.ndarray | None = None

    @classmethod
    def from_model(cls, model: RigidBodyModel, bounded: bool = False) -> PredictedModes:
        """The model's modes; `bounded`: with their physically reachable ranges (`reachable_range`, ~ms per
        support), which the pairing then enforces."""
        modes = model.damped_modes()
        h = model.sensor_map()
        f = np.array([m.frequency_hz for m in modes])
        return cls(labels=tuple(m.label for m in modes), frequency_hz=f,
                   damping_ratio=np.array([m.damping_ratio for m in modes]),
                   sensor_shapes=np.array([h @ m.shape for m in modes]).reshape(len(modes), h.shape[0]),
                   sensor_names=model.facility.sensor_names, sensor_map=h,
                   max_frequency_hz=model.facility.requirements.max_frequency_hz,
                   hardware_id=model.facility.name,
                   frequency_range_hz=reachable_range(model, f) if bounded else None)

    def with_modes(self, frequency_hz: np.ndarray, damping_ratio: np.ndarray,
                   sensor_shapes: np.ndarray) -> PredictedModes:
        """The same names with new predicted values (a payload change); the mode count must not change.

        The new modes are matched to the old ones by shape (`track_modes`), so a name keeps meaning the same
        motion even when a payload change reorders two close modes by frequency.
        """
        f = np.asarray(frequency_hz, float)
        s = np.asarray(sensor_shapes, float)
        if f.shape != self.frequency_hz.shape or s.shape != self.sensor_shapes.shape:
            raise DataError(f"predicted modes changed shape: {f.shape[0]} modes x {s.shape[-1]} sensor columns, "
                            f"expected {self.frequency_hz.size} x {self.sensor_shapes.shape[1]}")
        order = track_modes(self.frequency_hz, self.sensor_shapes, f, s)
        rng = self.frequency_range_hz
        if rng is not None:  # the same relative reach about the new frequencies
            rng = rng * (f[order] / self.frequency_hz)[:, None]
        return replace(self, frequency_hz=f[order], damping_ratio=np.asarray(damping_ratio, float)[order],
                       sensor_shapes=s[order], frequency_range_hz=rng)


# A single physical change the range spans: one support's stiffness on one axis or on all, from a near-total loss
# to a slight stiffening (the support hypotheses' bounds), or a point mass added on the block top (the payload
# hypotheses' upper bound). Not spanned: a bridge (it is found above the frequency limit and by the diagnosis), a
# uniform mass change (it moves every mode alike, which a single mode's shift is not) and mass taken away (only a
# declared payload can leave: `update_predicted`). The diagnosis pairs within the same ranges (a pole beyond them
# is no evidence of anything); a bridge that moves a mode beyond them trips by its one coherent change or the
# frequency limit, and one within them is seen by the diagnosis.
def reachable_range(model: RigidBodyModel, frequency_hz: np.ndarray | None = None) -> np.ndarray:
    """(m, 2) lowest and highest frequency each of the model's damped modes (by frequency) reaches under one
    physical change of `hypotheses.support_hypotheses` or a point-mass payload, at their bounds (frequencies are
    monotonic in a stiffness or a mass), each mode tracked by its shape; the margin for the model's own error is
    added where the range is used (`Thresholds.pair_range_margin_pct`)."""
    fam = ModelFamily(model)
    f0 = fam.f0 if frequency_hz is None else np.asarray(frequency_hz, float)
    lo, hi = f0.copy(), f0.copy()
    hyps = support_hypotheses(model) + [h for h in payload_hypotheses(model) if h.name != "uniform"]
    for h in hyps:
        for theta in (h.bounds if h.family == "support" else (h.bounds[1],)):
            try:
                change = fam.predict(h.d_k, h.d_m, theta)
            except (np.linalg.LinAlgError, ValueError):
                continue
            f = f0 * (1.0 + change.frequency)
            ok = np.isfinite(f)
            # less stiffness or more mass only lowers a frequency, more stiffness only raises it (Rayleigh): a
            # tracked mode that seems to move the other way swapped with a neighbour and bounds nothing
            if theta < 0 or h.family == "payload":
                lo[ok] = np.minimum(lo[ok], f[ok])
            else:
                hi[ok] = np.maximum(hi[ok], f[ok])
    return np.column_stack([lo, hi])


@dataclass(frozen=True)
class Match:
    """A predicted mode and its identified partner (None when it has none)."""

    index: int  # 1-based predicted mode number
    label: str
    predicted_hz: float
    predicted_damping: float
    identified: IdentifiedMode | None = None
    deviation_pct: float = float("nan")  # 100 (f_id − f_pred) / f_pred
    mac: float = float("nan")
    damping_change_pct: float = float("nan")  # 100 (ζ_id − ζ_pred) / ζ_pred
    predicted_std_hz: float = 0.0  # the prediction's own 1-σ (a calibrated model's fit), 0 for a design


@dataclass(frozen=True)
class Assessment:
    """Everything one window's assessment produced."""

    matches: tuple[Match, ...]
    statuses: tuple[Status, ...]
    isolation_ok: bool
    unpaired: tuple[IdentifiedMode, ...] = ()


def _level_above(value: float, warn: float, error: float) -> Level:
    if not math.isfinite(value):
        return Level.OK
    if error > 0 and value > error:
        return Level.ERROR
    if warn > 0 and value > warn:
        return Level.WARN
    return Level.OK


def _level_below(value: float, warn: float, error: float) -> Level:
    if not math.isfinite(value):
        return Level.OK
    if value < error:
        return Level.ERROR
    if value < warn:
        return Level.WARN
    return Level.OK


def _fmt(x: float, digits: int = 4) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.{digits}g}"


def _is_certain(m: IdentifiedMode, max_std_pct: float) -> bool:
    """Whether a mode's frequency is known well enough to act on (unknown uncertainty counts as known)."""
    std = m.frequency_std_hz
    return max_std_pct <= 0 or not math.isfinite(std) or 100.0 * std / m.frequency_hz <= max_std_pct


def _significant_level(change_pct: float, warn_pct: float, error_pct: float, reference: float, std: float,
                       sigma: float) -> Level:
    """Level of a relative change: beyond the % limits AND beyond `sigma` of the window's own 1-σ `std` (in the
    units of `reference`, of which the change is a percentage). The σ condition keeps one noisy window (a short
    one, a weakly excited mode) from alarming, while a precisely identified mode is flagged as soon as it leaves
    the % band."""
    level = _level_above(abs(change_pct), warn_pct, error_pct)
    buried = abs(change_pct) / 100.0 * reference < sigma * std
    if level > Level.OK and sigma > 0 and math.isfinite(std) and std > 0 and buried:
        return Level.OK
    return level


def frequency_level(m: Match, th: Thresholds) -> Level:
    """Level of a frequency deviation: beyond the % limits AND beyond frequency_sigma of its 1-σ: the window's,
    combined with the prediction's own where the model is a calibrated one (a deviation within what the fit
    knows the model to is no finding)."""
    std = m.identified.frequency_std_hz if m.identified is not None else float("nan")
    std = math.hypot(std, m.predicted_std_hz) if math.isfinite(std) else std
    return _significant_level(m.deviation_pct, th.frequency_warn_pct, th.frequency_error_pct, m.predicted_hz, std,
                              th.frequency_sigma)


def _damping_level(m: Match, th: Thresholds) -> Level:
    """Level of a damping change: beyond the % limits AND beyond damping_sigma of its own 1-σ (operational damping
    estimates scatter by tens of per cent, the more the shorter the window)."""
    std = m.identified.damping_std if m.identified is not None else float("nan")
    return _significant_level(m.damping_change_pct, th.damping_warn_pct, th.damping_error_pct, m.predicted_damping,
                              std, th.damping_sigma)


def _mac_level(m: Match, th: Thresholds, duration_s: float) -> Level:
    """Level of a MAC: below mac_warn / mac_error, whose distances from 1 widen by mac_window_s / T for a window
    shorter than mac_window_s (a shape's error variance, and so 1 − MAC, grows as 1/T)."""
    widen = max(1.0, th.mac_window_s / duration_s) if th.mac_window_s > 0 and duration_s > 0 else 1.0
    return _level_below(m.mac, 1.0 - (1.0 - th.mac_warn) * widen, 1.0 - (1.0 - th.mac_error) * widen)


def _mode_status(m: Match, ref: PredictedModes, th: Thresholds, group: tuple[int, ...], duration_s: float,
                 unresolved: UnresolvedModes | None = None, implausible: str = "") -> Status:
    name = mode_status_name(m.index, m.label)
    values = {"predicted frequency (Hz)": _fmt(m.predicted_hz, 5),
              "predicted damping ratio": _fmt(m.predicted_damping, 3)}
    if len(group) > 1:
        values["MAC on the shapes of modes"] = ",".join(str(i + 1) for i in group)
    if m.identified is None:
        if unresolved is not None:  # the window could not tell it apart: not missing, and not a fault
            values[WINDOW_NEEDED_KEY] = _fmt(unresolved.window_needed_s, 3)
            return Status(name, Level.OK, f"not separated in this window: {unresolved.reason}", ref.hardware_id,
                          values)
        if implausible:  # a candidate no physical change explains: this window did not find the mode
            values[IMPLAUSIBLE_KEY] = implausible
            return Status(name, th.missing_level, f"not found in this window (predicted {m.predicted_hz:.4g} Hz; "
                          f"not paired: {implausible})", ref.hardware_id, values)
        return Status(name, th.missing_level, f"not identified (predicted {m.predicted_hz:.4g} Hz)",
                      ref.hardware_id, values)
    idm = m.identified
    values.update({"identified frequency (Hz)": _fmt(idm.frequency_hz, 5),
                   "frequency std (Hz)": _fmt(idm.frequency_std_hz, 3),
                   "frequency deviation (%)": _fmt(m.deviation_pct, 3), "MAC": _fmt(m.mac, 3),
                   "identified damping ratio": _fmt(idm.damping_ratio, 3),
                   "damping change (%)": _fmt(m.damping_change_pct, 3)})
    checks = [(frequency_level(m, th), f"frequency {m.deviation_pct:+.2f} % from predicted"),
              (_mac_level(m, th, duration_s), f"MAC {m.mac:.2f}"),
              (_damping_level(m, th), f"damping {m.damping_change_pct:+.0f} % from predicted")]
    level = max(level for level, _ in checks)
    problems = [text for lv, text in checks if lv == level and lv > Level.OK]
    summary = f"{idm.frequency_hz:.4g} Hz ({m.deviation_pct:+.2f} %), MAC {m.mac:.2f}"
    message = "; ".join(problems) + f" ({summary})" if problems else summary
    return Status(name, level, message, ref.hardware_id, values)


def _sensor_statuses(window: WindowResult, ref: PredictedModes, th: Thresholds) -> list[Status]:
    by_name = {c.sensor: c for c in window.quality.channels}
    out = []
    for sensor in ref.sensor_names:
        name = sensor_status_name(sensor)
        hw = f"{ref.hardware_id}/{sensor}"
        c = by_name.get(sensor)
        if c is None:
            out.append(Status(name, Level.WARN, "no data-quality record in the window", hw, {}))
            continue
        gap_pct = 100.0 * c.gap_fraction
        values = {"used": str(c.used).lower(), "missing samples (%)": _fmt(gap_pct, 3),
                  "residual ratio": _fmt(c.residual_ratio, 3)}
        if not c.used:
            level, message = Level.ERROR, f"not used: {c.reason or 'rejected'}"
        else:
            level = _level_above(gap_pct, th.gap_warn_pct, th.gap_error_pct)
            message = f"{gap_pct:.1f} % of samples missing" if level > Level.OK else "OK"
            if c.reason:
                level = max(level, Level.WARN)
                message = c.reason if message == "OK" else f"{message}; {c.reason}"
        drops = [(reason, n) for s, reason, n in window.quality.dropped if s == sensor]
        if drops:  # counted in the missing share already; said here with the reasons (core/oma/stream.py)
            values["samples dropped"] = str(sum(n for _, n in drops))
            values["samples dropped (reasons)"] = ", ".join(f"{reason} {n}" for reason, n in drops)
            message += f"; {values['samples dropped']} sample(s) dropped ({values['samples dropped (reasons)']})"
        out.append(Status(name, level, message, hw, values))
    return out


def pairing_range(ref: PredictedModes, th: Thresholds) -> np.ndarray | None:
    """The frequency interval each predicted mode may pair in: its reachable range widened by
    `pair_range_margin_pct` (a design's own error against the built block) and, for a calibrated model, by
    `frequency_sigma` of the fit's σ; None when unbounded."""
    if ref.frequency_range_hz is None:
        return None
    m = np.full(ref.frequency_hz.size, th.pair_range_margin_pct / 100.0)
    if ref.frequency_std_pct is not None:
        m = m + th.frequency_sigma * np.asarray(ref.frequency_std_pct, float) / 100.0
    rng = np.asarray(ref.frequency_range_hz, float)
    return np.column_stack([rng[:, 0] * (1.0 - m), rng[:, 1] * (1.0 + m)])


def _implausible(ref: PredictedModes, th: Thresholds, reach: np.ndarray, id_f: np.ndarray, id_shapes: np.ndarray,
                 pairs: dict[int, tuple[int, float]]) -> dict[int, str]:
    """Per unpaired predicted mode, the candidates the reachable range alone kept from pairing (one line), for
    the status: the mode was not found in this window, and why that pole is not it."""
    if id_f.size == 0:
        return {}
    free = [j for j in range(id_f.size) if j not in {j for j, _ in pairs.values()}]
    if not free:
        return {}
    loose = {p.reference: p.identified for p in pair_modes(ref.frequency_hz, ref.sensor_shapes, id_f[free],
                                                             id_shapes[free], th.pairing,
                                                             ref_damping=ref.damping_ratio)}
    out = {}
    for i, j in loose.items():
        if i in pairs:
            continue
        f = float(id_f[free[j]])
        out[i] = (f"pole at {f:.4g} Hz ({100 * (f / ref.frequency_hz[i] - 1):+.1f} %) outside the "
                  f"{reach[i, 0]:.4g}-{reach[i, 1]:.4g} Hz a physical change of the block can reach")
    return out


def assess(model: RigidBodyModel | PredictedModes, window: WindowResult, thresholds: Thresholds | None = None,
           identified_sensor_shapes: np.ndarray | None = None) -> Assessment:
    """Pair, grade and summarise one window. Shapes at the sensors default to `sensor_map @ shape`."""
    th = thresholds or Thresholds()
    ref = model if isinstance(model, PredictedModes) else PredictedModes.from_model(model)
    modes = tuple(window.modes)
    if identified_sensor_shapes is None:
        id_shapes = np.array([ref.sensor_map @ np.real(m.shape) for m in modes])
        id_shapes = id_shapes.reshape(len(modes), ref.sensor_map.shape[0])
    else:
        id_shapes = np.asarray(identified_sensor_shapes, float).reshape(len(modes), -1)
    if len(modes) and id_shapes.shape[1] != ref.sensor_shapes.shape[1]:
        raise DataError(f"identified shapes have {id_shapes.shape[1]} sensor columns, predicted "
                        f"{ref.sensor_shapes.shape[1]}")
    id_f = np.array([m.frequency_hz for m in modes])
    groups = close_groups(ref.frequency_hz, th.close_modes_pct, ref.damping_ratio)
    reach = pairing_range(ref, th)
    pairs = {p.reference: (p.identified, p.mac)
             for p in pair_modes(ref.frequency_hz, ref.sensor_shapes, id_f, id_shapes, th.pairing,
                                 ref_damping=ref.damping_ratio, ref_range_hz=reach)}
    matches = []
    for i, label in enumerate(ref.labels):
        fp, zp = float(ref.frequency_hz[i]), float(ref.damping_ratio[i])
        if i not in pairs:
            matches.append(Match(i + 1, label, fp, zp))
            continue
        j, mac = pairs[i]
        idm = modes[j]
        dz = 100.0 * (idm.damping_ratio - zp) / zp if zp > 0 else float("nan")
        std = 0.0 if ref.frequency_std_pct is None else float(ref.frequency_std_pct[i]) / 100.0 * fp
        matches.append(Match(i + 1, label, fp, zp, idm, 100.0 * (idm.frequency_hz - fp) / fp, mac, dz, std))
    paired = {j for j, _ in pairs.values()}
    unpaired = tuple(m for j, m in enumerate(modes) if j not in paired)

    unresolved = {k: u for u in window.unresolved for k in u.modes}
    duration = float(window.end_s - window.start_s)
    implausible = _implausible(ref, th, reach, id_f, id_shapes, pairs) if reach is not None else {}
    mode_statuses = [_mode_status(m, ref, th, groups[m.index - 1], duration, unresolved.get(m.index),
                                  implausible.get(m.index - 1, "")) for m in matches]
    iso = isolation_status(mode_statuses, modes, window, ref, th, len(pairs))
    statuses = (*mode_statuses, *_sensor_statuses(window, ref, th), iso)
    return Assessment(tuple(matches), statuses, isolation_ok=iso.level < Level.ERROR, unpaired=unpaired)


def isolation_status(mode_statuses: Sequence[Status], modes: Sequence[IdentifiedMode], window: WindowResult,
                     ref: PredictedModes, th: Thresholds, n_paired: int) -> Status:
    """The isolation status of a window from its mode statuses and identified modes: ERROR for a certain mode
    above the frequency limit (a bridge) or a mode status at ERROR, WARN for an uncertain one above it, a
    warning-range deviation or sensors that do not observe all six motions."""
    limit = th.max_frequency_hz or ref.max_frequency_hz
    above = sorted((m for m in modes if m.frequency_hz > limit), key=lambda m: m.frequency_hz)
    certain = [m for m in above if _is_certain(m, th.bridge_max_std_pct)]
    level = max((s.level for s in mode_statuses), default=Level.OK)
    if certain:
        level = Level.ERROR
        message = (f"mode at {certain[-1].frequency_hz:.3g} Hz above the {limit:.3g} Hz limit: "
                   f"isolation bridged or blocked")
    elif above:
        level = max(level, Level.WARN)
        message = (f"uncertain mode at {above[-1].frequency_hz:.3g} Hz (± {above[-1].frequency_std_hz:.2g} Hz) "
                   f"above the {limit:.3g} Hz limit: watch the next windows")
    elif level == Level.ERROR:
        message = "a mode deviates beyond the error limit: " + ", ".join(
            s.name.split(": ", 1)[1] for s in mode_statuses if s.level == Level.ERROR)
    elif level == Level.WARN:
        message = "deviations within warning range: " + ", ".join(
            s.name.split(": ", 1)[1] for s in mode_statuses if s.level == Level.WARN)
    else:
        message = "all modes as predicted"
    if not window.quality.observable:
        level = max(level, Level.WARN)
        message += "; sensors do not observe all 6 motions"
    top = max((m.frequency_hz for m in modes), default=float("nan"))
    return Status(ISOLATION_STATUS_NAME, level, message, ref.hardware_id, {
        "highest identified frequency (Hz)": _fmt(top, 5), "frequency limit (Hz)": _fmt(limit, 4),
        "modes identified": str(len(modes)), "modes paired": str(n_paired),
        "window start (s)": f"{window.start_s:.3f}", "window end (s)": f"{window.end_s:.3f}",
        "tags": ",".join(window.tags)})


def stale_statuses(ref: PredictedModes, reason: str, previous: Sequence[Status] = ()) -> tuple[Status, ...]:
    """Every status at STALE (data stopped), keeping the last values so a display still shows them."""
    last = {s.name: s for s in previous}
    names = [(mode_status_name(i + 1, label), ref.hardware_id) for i, label in enumerate(ref.labels)]
    names += [(sensor_status_name(s), f"{ref.hardware_id}/{s}") for s in ref.sensor_names]
    names.append((ISOLATION_STATUS_NAME, ref.hardware_id))
    out = []
    for name, hw in names:
        old = last.get(name)
        out.append(Status(name, Level.STALE, reason, hw, dict(old.values) if old else {}))
    return tuple(out)
