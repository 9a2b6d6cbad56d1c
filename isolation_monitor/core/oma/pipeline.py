"""`ModalPipeline`: sliding windows of accelerometer rows -> identified rigid-body modes (`WindowResult`).

Per window: preprocessing and the rigid-body projection (core/oma/preprocess.py), SSI-cov with automatic pole
selection and jackknife uncertainties (core/oma/ssi.py), and an EFDD cross-check (core/oma/efdd.py). `push` takes rows
in any chunking and returns exactly the windows a single call with the whole record would return; it keeps at
most one window of rows in memory. The live node and the offline bag analysis both drive this object.

Rows may carry the facility's floor sensors after the block ones (the columns of `facility.all_sensors`): those
never enter the identification (a window's modes are bit-identical with or without them); each window's
floor-to-block ratio over the measurable part of the test band becomes `WindowResult.isolation`.
"""

from __future__ import annotations

import hashlib
import itertools
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import ConfigError, DataError
from ..modal import mac_matrix, mpc, positive_largest, subspace_share
from ..model.rigid_body import RigidBodyModel, complex_to_real
from ..results import DataQuality, IdentifiedMode, UnresolvedModes, WindowResult
from ..settings import RunSettings, check_window
from .align import MAX_ABS_ACCELERATION, clean_values
from .efdd import EfddConfig, efdd
from .isolation import isolation_band, window_isolation
from .preprocess import PreprocessConfig, decimation_factor, preprocess
from .ssi import PoleGroup, SsiConfig, SsiMode, SsiResult, ssi_cov
from .vetting import VettingConfig, vetted


@dataclass(frozen=True)
class PipelineConfig:
    """Window length and overlap, analysis band (from the model unless given) and the stage settings."""

    window_s: float = 600.0
    overlap: float = 0.5
    band_factor: float = 2.0  # analysis band edge = band_factor x the model's highest rigid-body mode
    band_hz: float | None = None  # explicit band edge (Hz) instead
    low_factor: float = 0.25  # modes below low_factor x the lowest model mode are not reported
    # modes of one pole group (close pairs) whose shapes span this share of the predicted shapes of as many
    # predicted modes there take, within that span, the predicted shapes' projections (prior_shapes)
    prior_share: float = 0.9
    cross_check: bool = True  # run EFDD next to SSI and note disagreements
    cross_check_tolerance: float = 0.05  # relative SSI-EFDD frequency difference that is noted (gross errors)
    efdd: EfddConfig = field(default_factory=EfddConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    ssi: SsiConfig = field(default_factory=SsiConfig)
    vetting: VettingConfig = field(default_factory=VettingConfig)  # spurious-pole tests (core/oma/vetting.py)

    def __post_init__(self) -> None:
        check_window(self.window_s, self.overlap)
        if not self.band_factor > 1:
            raise ConfigError(f"band_factor must be > 1, got {self.band_factor}")
        if self.band_hz is not None and not self.band_hz > 0:
            raise ConfigError(f"band_hz must be > 0 Hz, got {self.band_hz}")
        if not 0 <= self.prior_share <= 1:
            raise ConfigError(f"prior_share must be in [0, 1], got {self.prior_share}")
        if not 0 < self.low_factor < 1:
            raise ConfigError(f"low_factor must be in (0, 1), got {self.low_factor}")
        self.preprocess.validate()
        self.ssi.validate()
        self.efdd.validate()
        self.vetting.validate()


def pipeline_id(fs: float, config: PipelineConfig) -> str:
    """A short digest of what decides a window's identification (rate and every PipelineConfig value): windows
    with the same id are comparable; a changed setting gives another id (the history starts a new baseline)."""
    text = repr((round(float(fs), 9), config))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class ModalPipeline:
    """Identify the rigid-body modes of `model` from rows sampled at `fs` (see module docstring)."""

    def __init__(self, model: RigidBodyModel, fs: float, config: PipelineConfig = PipelineConfig()) -> None:
        # the rate, window and buffer, checked (core/settings.py) before anything is computed
        self.settings = RunSettings(config.window_s, config.overlap, fs, channels=3 * len(model.facility.all_sensors),
                                    labels=("window_s", "overlap", "fs"))
        self.model = model
        self.fs = float(fs)
        self.config = config
        modes = model.damped_modes()
        if not modes:
            raise ConfigError("the model has no oscillating rigid-body mode to identify")
        self.lowest_hz = min(m.frequency_hz for m in modes)
        self.predicted_hz = np.array([m.frequency_hz for m in modes])
        self.predicted_damping = np.array([m.damping_ratio for m in modes])
        self.predicted_shapes = np.array([np.asarray(m.complex_shape if m.complex_shape is not None else m.shape,
                                                     complex) for m in modes])
        self.expected = tuple((float(f), float(z)) for f, z in zip(self.predicted_hz, self.predicted_damping,
                                                                    strict=True))
        self.band_hz = config.band_hz or config.band_factor * max(m.frequency_hz for m in modes)
        self.low_hz = config.low_factor * self.lowest_hz
        # modes are looked for where the anti-alias low-pass is flat; it falls to zero at the band edge
        self.flat_hz = config.preprocess.flat_fraction * self.band_hz
        decimation_factor(self.fs, self.band_hz)  # a rate too low for the band is a ConfigError now, not later
        self.sensor_map = model.sensor_map()
        self.sensor_names = tuple(s.name for s in model.facility.sensors)
        self.n_channels = self.sensor_map.shape[0]
        self.floor_names = model.facility.floor_sensor_names
        self.n_floor_channels = 3 * len(self.floor_names)
        self.isolation_band = isolation_band(model.facility.requirements, self.fs)
        self.window_n = self.settings.window_n
        self.hop_n = self.settings.hop_n
        self._buf = np.empty((self.window_n, self.n_channels))
        self._tbuf = np.empty(self.window_n)
        self._fbuf = np.empty((self.window_n, self.n_floor_channels))
        self._fill = 0
        self._next_t: float | None = None

    # ------------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget buffered rows (e.g. after a long outage): the next row starts a new window."""
        self._fill = 0
        self._next_t = None

    def push(self, t: np.ndarray, data: np.ndarray) -> list[WindowResult]:
        """Append rows (t (n,), data (n, channels), NaN where missing); return the windows they complete.

        `data` holds the block sensors' channels, optionally followed by the floor sensors' (n_channels +
        n_floor_channels columns). A forward jump in t is filled with NaN rows (a gap); rows at or before the last
        one taken are dropped.
        """
        t = np.asarray(t, float).reshape(-1)
        data = np.asarray(data, float)
        widths = (self.n_channels, self.n_channels + self.n_floor_channels)
        if data.ndim != 2 or data.shape[0] != t.size or data.shape[1] not in widths:
            expected = " or ".join(f"({t.size}, {w})" for w in dict.fromkeys(widths))
            raise DataError(f"expected data of shape {expected}, got {data.shape}")
        if data.shape[1] != widths[1]:  # no floor columns given: the floor is missing
            data = np.hstack([data, np.full((t.size, self.n_floor_channels), np.nan)])
        out: list[WindowResult] = []
        if t.size == 0:
            return out
        step = np.diff(t) * self.fs
        breaks = np.nonzero(np.abs(step - 1.0) > 0.5)[0] + 1
        for a, b in zip(np.r_[0, breaks], np.r_[breaks, t.size], strict=True):
            out.extend(self._push_uniform(t[a:b], data[a:b]))
        return out

    def _push_uniform(self, t: np.ndarray, data: np.ndarray) -> list[WindowResult]:
        out: list[WindowResult] = []
        if self._next_t is not None:
            k = round((t[0] - self._next_t) * self.fs)
            if k < 0:
                t, data = t[-k:], data[-k:]
                if t.size == 0:
                    return out
            elif k >= self.window_n:
                self.reset()
            elif k > 0:
                gap_t = self._next_t + np.arange(k) / self.fs
                out.extend(self._append(gap_t, np.full((k, data.shape[1]), np.nan)))
        out.extend(self._append(t, data))
        self._next_t = float(t[-1]) + 1.0 / self.fs
        return out

    def _append(self, t: np.ndarray, data: np.ndarray) -> list[WindowResult]:
        out: list[WindowResult] = []
        i = 0
        while i < t.size:
            take = min(self.window_n - self._fill, t.size - i)
            self._buf[self._fill:self._fill + take] = data[i:i + take, :self.n_channels]
            self._fbuf[self._fill:self._fill + take] = data[i:i + take, self.n_channels:]
            self._tbuf[self._fill:self._fill + take] = t[i:i + take]
            self._fill += take
            i += take
            if self._fill == self.window_n:
                out.append(self.identify(self._tbuf, self._buf, self._fbuf if self.n_floor_channels else None))
                keep = self.window_n - self.hop_n
                self._buf[:keep] = self._buf[self.hop_n:].copy()
                self._fbuf[:keep] = self._fbuf[self.hop_n:].copy()
                self._tbuf[:keep] = self._tbuf[self.hop_n:].copy()
                self._fill = keep
        return out

    # ------------------------------------------------------------------------------------------------
    def identify(self, t: np.ndarray, data: np.ndarray, floor: np.ndarray | None = None) -> WindowResult:
        """Identify one window in one shot (what `push` calls for each completed window); `floor` (n, 3·n_floor)
        rows of the floor sensors, if any, give the window's measured isolation and nothing else."""
        t = np.asarray(t, float).reshape(-1)
        data = np.asarray(data, float)
        if data.ndim != 2 or data.shape != (t.size, self.n_channels):
            raise DataError(f"expected data of shape ({t.size}, {self.n_channels}), got {data.shape}")
        if t.size < 8:
            raise DataError(f"a window needs more than {t.size} samples")
        start, end = float(t[0]), float(t[-1]) + 1.0 / self.fs
        data, cleaned = _clean_rows(data, self.sensor_names)
        if floor is not None and self.n_floor_channels:
            floor, floor_cleaned = _clean_rows(np.asarray(floor, float), self.floor_names)
            cleaned += floor_cleaned
        try:
            prep = preprocess(data, self.fs, self.sensor_map, self.sensor_names, self.band_hz, self.config.preprocess)
        except (np.linalg.LinAlgError, FloatingPointError) as exc:
            quality = DataQuality(n_samples=t.size, fs_hz=self.fs, observable=False,
                                  notes=(*cleaned, f"rejected: preprocessing failed ({type(exc).__name__}: {exc})"))
            return WindowResult(start_s=start, end_s=end, modes=(), quality=quality)
        if cleaned:
            prep = replace(prep, quality=_with_notes(prep.quality, *cleaned))
        iso = None
        if floor is not None and self.n_floor_channels:
            used = [c.used for c in prep.quality.channels] if len(prep.quality.channels) == len(self.sensor_names) \
                else None
            iso = window_isolation(data, np.asarray(floor, float), self.fs, self.isolation_band, self.sensor_names,
                                   self.floor_names, used)
        if prep.rejected:
            return WindowResult(start_s=start, end_s=end, modes=(), quality=prep.quality, isolation=iso)
        try:
            ssi = ssi_cov(prep.segments, prep.fs, (self.low_hz, self.flat_hz), self.lowest_hz, self.config.ssi,
                          self.expected)
        except (DataError, np.linalg.LinAlgError, FloatingPointError) as exc:
            # a numerical failure on strange data is this window's problem, never the stream's (the worker lives on)
            why = str(exc) if isinstance(exc, DataError) else f"identification failed ({type(exc).__name__}: {exc})"
            quality = _with_notes(prep.quality, f"rejected: {why}")
            return WindowResult(start_s=start, end_s=end, modes=(), quality=quality, isolation=iso)
        kept, dropped = vetted(prep.segments, prep.fs, ssi.modes, len(ssi.poles), self.config.vetting)
        ssi = replace(ssi, modes=kept)  # a pole that fails the spurious-pole tests is no mode of this window
        duration_s = sum(seg.shape[0] for seg in prep.segments) / prep.fs
        unresolved, floors = unresolved_modes(ssi, self.predicted_hz, self.predicted_damping, duration_s)
        scaled = np.hstack([self.predicted_shapes[:, :3], self.predicted_shapes[:, 3:] * prep.scale])
        ssi = replace(ssi, modes=prior_shapes(ssi.modes, self.predicted_hz, scaled, self.config.prior_share))
        modes = tuple(self._mode(m.frequency_hz, m.damping_ratio, m.shape, prep.scale, m.mpc,
                                 max(m.frequency_std_hz, floors.get(j, 0.0)), m.damping_std)
                      for j, m in enumerate(ssi.modes))
        quality = _with_notes(prep.quality, *dropped) if dropped else prep.quality
        if self.config.cross_check and ssi.modes:
            quality = _with_notes(quality, *self._cross_check(prep.segments, prep.fs, ssi))
        return WindowResult(start_s=start, end_s=end, modes=modes, quality=quality,
                            stabilisation=ssi.stabilisation, harmonics_hz=ssi.harmonics_hz, isolation=iso,
                            unresolved=unresolved)

    def _mode(self, f: float, zeta: float, shape_scaled: np.ndarray, scale: float, mpc: float, f_std: float,
              z_std: float) -> IdentifiedMode:
        """Back to q units (m, rad), real-normalised; unit norm of the sensor-point translations, and the
        largest q component positive (the model's sign convention)."""
        cshape = np.array(shape_scaled, complex)
        cshape[3:] /= scale
        real = complex_to_real(cshape)
        real = positive_largest(real / max(float(np.linalg.norm(self.sensor_map @ real)), 1e-300))
        cshape = cshape / cshape[int(np.argmax(np.abs(cshape)))]
        return IdentifiedMode(frequency_hz=f, damping_ratio=zeta, shape=real, frequency_std_hz=f_std,
                              damping_std=z_std, mpc=mpc, complex_shape=cshape)

    def _cross_check(self, segments: tuple[np.ndarray, ...], fs: float, ssi: SsiResult) -> list[str]:
        """EFDD next to SSI: one note with the largest differences, one per mode that disagrees."""
        refs = [(m.frequency_hz, m.shape) for m in ssi.modes]
        est = efdd(segments, fs, refs, self.config.efdd)
        notes = []
        diffs = []
        for m, e in zip(ssi.modes, est, strict=True):
            if e is None:
                notes.append(f"efdd: no bell traced at {m.frequency_hz:.3f} Hz")
                continue
            df = e.frequency_hz / m.frequency_hz - 1
            diffs.append(abs(df))
            if abs(df) > self.config.cross_check_tolerance:
                notes.append(f"efdd disagrees at {m.frequency_hz:.3f} Hz: {e.frequency_hz:.3f} Hz")
        if diffs:
            notes.insert(0, f"efdd cross-check: max |df| {100 * max(diffs):.2f} %")
        return notes


# A predicted mode belongs to the nearest pole group within this share of the frequency (or the group's damping
# ratio, if larger) of the group's poles: model and block may differ by a few per cent.
UNRESOLVED_MARGIN = 0.03


def window_needed_s(f1: float, f2: float, damping: float) -> float:
    """The window for which the Au law, σ_f = f·√(ζ/(2π f T)), puts the σ of modes at f1 < f2 below a quarter of
    their spacing: T = 16 ζ f1 / (2π (f2 − f1)²)."""
    df = f2 - f1
    return 16.0 * max(damping, 1e-3) * f1 / (2 * np.pi * df * df) if df > 0 else float("inf")


def unresolved_modes(ssi: SsiResult, predicted_hz: np.ndarray, predicted_damping: np.ndarray,
                     duration_s: float) -> tuple[tuple[UnresolvedModes, ...], dict[int, float]]:
    """Predicted modes this window could not separate, and per identified mode (index into ssi.modes) the least
    1-σ its frequency has when it stands for one of them.

    Two reasons, from the data and from the window length: (1) each predicted mode goes to the nearest group of
    stable poles (within UNRESOLVED_MARGIN or the group's damping ratio); a group holding more predicted modes
    than it showed modes (or none: too few stable poles) gives a record; (2) predicted neighbours closer than 4
    Au-law σ of this window (`window_needed_s` > its length) cannot be told apart whatever the data show. An
    identified mode within the span of such modes may stand for either: its frequency is known to half that
    span at best."""
    f_pred = np.asarray(predicted_hz, float)
    z_pred = np.asarray(predicted_damping, float)
    owner: dict[int, list[int]] = {}
    for i, f in enumerate(f_pred):
        best, dist = None, np.inf
        for gi, g in enumerate(ssi.groups):
            lo, hi = g.frequency_hz
            d = max(lo / f - 1.0, f / hi - 1.0, 0.0)
            if d <= max(UNRESOLVED_MARGIN, g.damping_ratio) and d < dist:
                best, dist = gi, d
        if best is not None:
            owner.setdefault(best, []).append(i)
    records: list[UnresolvedModes] = []
    covered: set[int] = set()
    for gi, members in sorted(owner.items()):
        g = ssi.groups[gi]
        if len(members) > g.n_modes:
            found = sorted(m.frequency_hz for m in ssi.modes if m.group == gi)
            records.append(_unresolved_record(g, members, f_pred, found, duration_s))
            covered.update(members)
    for cluster in _au_clusters(f_pred, z_pred, duration_s):
        if set(cluster) <= covered:
            continue
        f = f_pred[cluster]
        lo, hi = float(f.min()), float(f.max())
        found = sorted(m.frequency_hz for m in ssi.modes
                       if lo * (1 - UNRESOLVED_MARGIN) <= m.frequency_hz <= hi * (1 + UNRESOLVED_MARGIN))
        k = int(np.argmin(np.diff(f) / f[:-1]))
        needed = window_needed_s(float(f[k]), float(f[k + 1]), float(max(z_pred[cluster[k]], z_pred[cluster[k + 1]])))
        names = ", ".join(str(i + 1) for i in cluster)
        seen = (", ".join(f"{x:.3f}" for x in found) + " Hz") if found else "none"
        records.append(UnresolvedModes(tuple(i + 1 for i in cluster), (lo, hi), len(found),
                                       f"modes {names} ({100 * (f[k + 1] / f[k] - 1):.1f} % apart in the model) "
                                       f"cannot be told apart in a {duration_s:.0f} s window: a window of "
                                       f"{needed:.0f} s or more separates them (Au law); identified here: {seen}",
                                       needed))
    floors: dict[int, float] = {}
    for r in records:
        f = f_pred[[k - 1 for k in r.modes]]
        if f.size < 2:
            continue
        lo, hi = float(f.min()), float(f.max())
        for j, m in enumerate(ssi.modes):
            if lo * (1 - UNRESOLVED_MARGIN) <= m.frequency_hz <= hi * (1 + UNRESOLVED_MARGIN):
                floors[j] = max(floors.get(j, 0.0), 0.5 * (hi - lo))
    return tuple(records), floors


def _au_clusters(f_pred: np.ndarray, z_pred: np.ndarray, duration_s: float) -> list[list[int]]:
    """Predicted modes chained by neighbours that a window of `duration_s` cannot tell apart (Au law)."""
    order = [int(i) for i in np.argsort(f_pred)]
    clusters: list[list[int]] = []
    run = [order[0]] if order else []
    for a, b in itertools.pairwise(order):
        if window_needed_s(float(f_pred[a]), float(f_pred[b]), float(max(z_pred[a], z_pred[b]))) > duration_s:
            run.append(b)
            continue
        if len(run) > 1:
            clusters.append(run)
        run = [b]
    if len(run) > 1:
        clusters.append(run)
    return clusters


def _unresolved_record(g: PoleGroup, members: list[int], predicted_hz: np.ndarray, found: list[float],
                       duration_s: float) -> UnresolvedModes:
    """The record of one group with more predicted modes than it showed: reason and the window needed."""
    names = ", ".join(str(i + 1) for i in members)
    f = np.sort(predicted_hz[members])
    lo, hi = g.frequency_hz
    if len(members) < 2:
        return UnresolvedModes(tuple(i + 1 for i in members), (lo, hi), 0,
                               f"mode {names}: stable poles near {lo:.3f}-{hi:.3f} Hz at only {100 * g.support:.0f} % "
                               f"of the model orders", float("nan"))
    spacing = np.diff(f) / f[:-1]
    k = int(np.argmin(spacing))
    zeta = max(g.damping_ratio, 1e-3)
    needed = window_needed_s(float(f[k]), float(f[k + 1]), zeta)
    seen = (f"seen as {len(found)} mode{'s' if len(found) != 1 else ''} at "
            + ", ".join(f"{x:.3f}" for x in found) + " Hz" if found else
            f"stable poles near {lo:.3f}-{hi:.3f} Hz at only {100 * g.support:.0f} % of the model orders")
    why = (f"a window of {needed:.0f} s or more separates them (Au law, damping {100 * zeta:.1f} %)"
           if needed > duration_s else "this window should separate them (Au law): weak excitation or noise")
    return UnresolvedModes(tuple(i + 1 for i in members), (lo, hi), len(found),
                           f"modes {names} ({100 * spacing[k]:.1f} % apart in the model) {seen}; {why}", needed)


def prior_shapes(modes: tuple[SsiMode, ...], predicted_hz: np.ndarray, predicted_shapes: np.ndarray,
                 min_share: float) -> tuple[SsiMode, ...]:
    """Close modes separated from one pole group, with the predicted subspace as prior: the data fix the span of
    the group's shapes well but their rotation within it poorly (the shapes of a pair 1-3 % apart mix from order
    to order). Where a group's k >= 2 modes match k predicted modes (each within UNRESOLVED_MARGIN or the group's
    damping of its frequency) whose shapes lie in the identified span (subspace share >= `min_share` each: the data
    confirm the subspace), each identified mode takes the projection onto that span of the predicted shape it
    resembles most (one-to-one on the MAC, never by order alone), so a pole never carries its neighbour's shape.
    A subspace the data do not confirm (a changed block) keeps the data's shapes. `predicted_shapes`: complex
    rows in the analysed (scaled) coordinates."""
    out = list(modes)
    for g in sorted({m.group for m in modes}):
        idx = [i for i, m in enumerate(modes) if m.group == g]
        if len(idx) < 2:
            continue
        lo = min(modes[i].frequency_hz for i in idx)
        hi = max(modes[i].frequency_hz for i in idx)
        margin = max(UNRESOLVED_MARGIN, float(np.median([modes[i].damping_ratio for i in idx])))
        pred = [j for j, f in enumerate(predicted_hz) if lo * (1 - margin) <= f <= hi * (1 + margin)]
        if len(pred) != len(idx):
            continue
        basis = np.array([modes[i].shape for i in idx])
        share = subspace_share(predicted_shapes[pred], basis)
        if np.min(share) < min_share:
            continue
        q, _ = np.linalg.qr(basis.T)
        proj = (q @ (np.conj(q.T) @ predicted_shapes[pred].T)).T  # the predicted shapes' projections, rows
        rows, cols = linear_sum_assignment(-mac_matrix(basis, proj))
        for r, c in zip(rows, cols, strict=True):
            m = modes[idx[r]]
            out[idx[r]] = replace(m, shape=proj[c], mpc=float(mpc(proj[c][None])[0]))
    return tuple(out)


def _clean_rows(data: np.ndarray, sensor_names: tuple[str, ...]) -> tuple[np.ndarray, list[str]]:
    """Rows with every value that is infinite or beyond MAX_ABS_ACCELERATION set missing (NaN), and a note per
    sensor that had any. The drivers' aligner already does this (and counts it); a direct caller gets the same
    protection: such a value would overflow the covariances and break the linear algebra."""
    worst = np.max(np.abs(data), initial=0.0, where=~np.isnan(data))
    if worst <= MAX_ABS_ACCELERATION:
        return data, []
    notes = []
    data = data.copy()
    for s, name in enumerate(sensor_names):
        cols = data[:, 3 * s:3 * s + 3]
        clean, nonfinite, out_of_range = clean_values(cols)
        n = int(nonfinite.sum() - np.isnan(cols).any(axis=1).sum() + out_of_range.sum())
        if n:
            data[:, 3 * s:3 * s + 3] = clean
            notes.append(f"{name}: {n} sample(s) infinite or beyond ±{MAX_ABS_ACCELERATION:g} m/s², set missing")
    return data, notes


def _with_notes(quality: DataQuality, *notes: str) -> DataQuality:
    """A copy of a DataQuality with notes appended."""
    return replace(quality, notes=quality.notes + tuple(notes))
