"""The `Diagnoser`: pairing, baseline, trend charts and likelihood ratio per window; localisation and the report."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg
import scipy.stats

from ..errors import ConfigError
from ..modal import Pair, PairingGates, align_signs, close_groups, pair_modes, track_modes, unit_shapes
from ..model.rigid_body import RigidBodyModel
from ..results import DataQuality, Level, WindowResult, independent_run, window_step
from .diagnosis import Diagnosis, SupportChange, SuspectSensor
from .effectiveness import predicted_isolation
from .hypotheses import FAMILIES
from .localise import Fit, Localiser, ModalObservation, ModalReference
from .trend import (
    Baseline,
    BaselineConfig,
    BaselineStatistics,
    TrendConfig,
    TrendMonitor,
    TrendStatus,
    excitation_factor,
)


@dataclass(frozen=True)
class DiagnosisConfig:
    """Settings of `Diagnoser`; every default suits 600 s windows with 50 % overlap."""

    trend: TrendConfig = field(default_factory=TrendConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    use_model_reference: bool = False  # compare with the model itself (validated model, simulation) not a baseline
    # 1-σ of the model's frequencies when it is the reference (0 in simulation): one for all modes, or one per mode
    # in the order of the model's damped modes (by frequency), as a calibration's fit gives them
    model_uncertainty_pct: float | tuple[float, ...] = 1.0
    model_tolerance_pct: float = 5.0  # a deviation from the model this large is a change even without a baseline
    default_frequency_std_pct: float = 0.3  # used when a mode comes without frequency_std_hz
    shape_std: float = 0.05  # 1-σ of a window's unit sensor-point shape per direction within the range of H ...
    shape_std_window_s: float = 600.0  # ... in windows this long (a shorter window's shapes scatter √(this/T) more)
    gross_z: float = 8.0  # one window this far from the baseline is a change at once (bridges)
    # One window's verdict stands alone (no overlapping window to confirm it) when at least this many modes lie
    # beyond `gross_z` and the stated change explains them all: χ²/dof at most `coherent_max_residual`
    coherent_modes: int = 2
    coherent_max_residual: float = 2.0
    pairing: PairingGates = field(default_factory=PairingGates)  # the assessment's (`Thresholds.pairing`)
    min_observed_mac: float = 0.5  # a paired mode whose MAC with its own reference shape is below this is unseen
    sensor_residual_limit: float = 0.25  # a sensor whose non-rigid residual ratio exceeds this is faulty ...
    sensor_residual_outlier: float = 3.0  # ... when it is also this many times the median of the others
    min_std_fraction: float = 0.5  # a window's σ is at least this fraction of the baseline's typical one
    min_shape_std_fraction: float = 0.1  # a window's shape σ is at least this fraction of `shape_std`
    absorb_glr_fraction: float = 0.5  # a window joins the baseline only while the GLR is below this x its limit
    error_change_pct: float = 20.0  # a support change at least this large is an ERROR, smaller ones WARN
    min_delta_chi2: float = 9.0  # χ² gain over "no change" below which the location is called uncertain
    # Hypotheses whose predictions lie within this χ² of the leader's are one stated set ("S11 z or S13 z"),
    # their probabilities summed (`Localiser.credible_set`)
    max_separation_chi2: float = 9.0
    max_windows: int = 144  # windows combined at most for one localisation (12 h)
    error_min_probability: float = 0.5  # a support change is an ERROR only when at least this probable (summed
    # over the hypotheses that contain that support)
    # Windows back to test with the likelihood ratio of frequencies and shapes; () = charts only; not 1
    # (docs/diagnosis.md, "Settings").
    glr_spans: tuple[int, ...] = (2, 4, 8, 16, 24, 48, 96, 144)
    glr_inflation: float = 1.25  # against a learnt baseline: the χ²₁ Bonferroni limit times this (measured)
    # Also test all the windows so far while they are fewer than the longest span: a recording that starts after
    # the change (the drivers turn it on against the model, for short recordings; service.diagnosis_config)
    glr_all_windows: bool = False
    families: tuple[str, ...] = FAMILIES

    def __post_init__(self) -> None:
        positive = ("model_tolerance_pct", "default_frequency_std_pct", "shape_std", "shape_std_window_s", "gross_z",
                    "max_separation_chi2", "coherent_modes", "coherent_max_residual",
                    "sensor_residual_limit", "sensor_residual_outlier", "error_change_pct", "glr_inflation")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"diagnosis {name} must be positive, got {getattr(self, name)}")
        for name in ("min_observed_mac", "min_std_fraction", "min_shape_std_fraction", "absorb_glr_fraction",
                     "error_min_probability"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"diagnosis {name} must be in [0, 1], got {getattr(self, name)}")
        if self.max_windows < 1:
            raise ConfigError(f"diagnosis max_windows must be >= 1, got {self.max_windows}")
        try:
            pct = np.atleast_1d(np.asarray(self.model_uncertainty_pct, dtype=float))
        except (TypeError, ValueError):
            pct = np.array([np.nan])
        if pct.ndim != 1 or pct.size == 0 or not np.all(np.isfinite(pct) & (pct >= 0)):
            raise ConfigError(f"diagnosis model_uncertainty_pct must be a number >= 0 or one per mode, got "
                              f"{self.model_uncertainty_pct!r}")
        unknown = set(self.families) - set(FAMILIES)
        if unknown or not self.families:
            raise ConfigError(f"diagnosis families must be some of {', '.join(FAMILIES)}, got {list(self.families)}")


@dataclass(frozen=True)
class WindowObservation:
    """What `Diagnoser.observe` made of one window: the paired observation, the charts (None before a baseline
    exists), whether the window alone is a gross change, and the accused sensors."""

    observation: ModalObservation
    trend: TrendStatus | None
    gross: bool
    sensors: tuple[SuspectSensor, ...]
    gross_modes: int = 0  # modes beyond `gross_z` σ of a learnt baseline (or of the charted model) in this window


# Two windows show one state while no mode's frequencies differ by more than this many σ (for independent
# Gaussian errors one state is split in about 1 of 10⁵ window pairs).
SAME_STATE_Z = 5.0


@dataclass(frozen=True)
class RecentWindow:
    """One charted window kept for localisation: its end time, observation and normalised deviations."""

    time_s: float
    observation: ModalObservation
    z: np.ndarray


def suspect_sensors(quality: DataQuality, residual_limit: float,
                    outlier: float = 3.0) -> tuple[SuspectSensor, ...]:
    """Sensors that preprocessing excluded or warned about, or (when none was excluded) whose rigid-body residual
    ratio stands out: above `residual_limit` and above `outlier` x the median of the others (a low excitation
    raises every sensor's ratio together; one bad sensor raises its own)."""
    out = []
    for ch in quality.channels:
        if not ch.used:
            out.append(SuspectSensor(ch.sensor, ch.reason or "excluded", True))
        elif ch.reason:
            out.append(SuspectSensor(ch.sensor, ch.reason, False))
    if out:
        return tuple(out)
    ratios = np.array([ch.residual_ratio for ch in quality.channels], float)
    for i, ch in enumerate(quality.channels):
        others = np.delete(ratios, i)
        others = others[np.isfinite(others)]
        r = ch.residual_ratio
        if np.isfinite(r) and r > residual_limit and (others.size == 0 or r > outlier * np.median(others)):
            out.append(SuspectSensor(ch.sensor, f"rigid-body residual {r:.2f}", False))
    return tuple(out)


def damped_reference(model: RigidBodyModel, f0: np.ndarray, s0: np.ndarray,
                     sensor_map: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The model's damped modes as the diagnosis' reference, in the order of the undamped modes `f0`, `s0` (unit
    sensor-point shapes) that the hypotheses' predictions are tracked to: frequencies |λ|/2π, unit shapes of the
    real-normalised complex modes (sign-aligned), per undamped mode the index of its damped mode, and the damping.

    Identification measures the damped modes. With non-proportional damping two close modes' shapes rotate within
    their pair (MAC 0.7 against the undamped ones for a 0.7 % pair at 3 % damping), which the undamped reference
    would read as a change."""
    damped = model.damped_modes()
    if len(damped) != f0.size:
        return f0, s0, np.arange(f0.size), np.zeros(f0.size)
    fd = np.array([m.frequency_hz for m in damped])
    sd = unit_shapes(np.array([m.shape for m in damped]).T, sensor_map)
    index = track_modes(f0, s0, fd, sd)
    return fd[index], align_signs(sd[index], s0), index, np.array([damped[i].damping_ratio for i in index])


def close_mode_metric(frequency_hz: np.ndarray, shapes: np.ndarray, basis: np.ndarray, close_pct: float,
                      damping_ratio: np.ndarray | None = None) -> np.ndarray:
    """Per mode, the directions (columns, within the range `basis` of the sensor map) in which its shape change
    is compared, weighted: all of them at weight 1 for a mode on its own; for modes closer than `close_pct` or
    overlapping (`core.modal.close_groups`), the group's span at weight min(1, |f_i − f_j| / (ζ_i f_i + ζ_j f_j))
    for the nearest partner j (how the group's shapes share their span is known only as well as the modes stand
    apart from their half-power bands: not at all for repeated modes, fairly for roll/heave 2.5 % apart at 2 %),
    and the rest at weight 1. Without damping the span is left out. Returns (modes, channels, rank)."""
    rank = basis.shape[1]
    z = np.zeros(frequency_hz.size) if damping_ratio is None else np.nan_to_num(np.asarray(damping_ratio, float))
    out = np.zeros((frequency_hz.size, basis.shape[0], rank))
    for i, g in enumerate(close_groups(frequency_hz, close_pct, damping_ratio)):
        if len(g) == 1:
            out[i] = basis
            continue
        coords = basis.T @ shapes[list(g)].T
        span, keep = scipy.linalg.orth(coords), scipy.linalg.null_space(coords.T)
        weight = 1.0
        for j in g:
            band = z[i] * frequency_hz[i] + z[j] * frequency_hz[j]
            if j != i:
                weight = min(weight, abs(frequency_hz[i] - frequency_hz[j]) / band if band > 0 else 0.0)
        cols = np.hstack([keep, weight * span])
        out[i, :, :cols.shape[1]] = basis @ cols
    return out


class Diagnoser:
    """Feed it every window; it keeps the baseline and charts and says what changed.

    `update(window)` → `Diagnosis`; `observe(window)` does the same bookkeeping without localising (used to
    replay stored history after a restart).
    """

    def __init__(self, model: RigidBodyModel, config: DiagnosisConfig | None = None,
                 localiser: Localiser | None = None, pair_range_hz: np.ndarray | None = None) -> None:
        self.model = model
        self.config = config or DiagnosisConfig()
        # The localiser depends only on the model: several diagnosers (or restarts) may share one.
        self.localiser = localiser or Localiser(model, families=self.config.families)
        fam = self.localiser.family
        self.n_modes = len(fam.f0)
        f0, s0, self.predicted_index, self.predicted_damping = damped_reference(model, fam.f0, fam.s0, fam.H)
        # `pair_range_hz` (damped modes by frequency, 2): the assessment's pairing range (`assess.pairing_range`),
        # kept relative to each mode's prediction so it follows a learnt baseline's frequencies. A pole no support
        # or payload change can reach is then no evidence here either (a heavily damped block's spurious pole 13 %
        # above its top mode was paired and read as a bridge, issue 21); a bridge beyond it trips by its coherent
        # change or the frequency limit (service).
        self.pair_range_rel: np.ndarray | None = None
        if pair_range_hz is not None:
            damped = np.array([m.frequency_hz for m in model.damped_modes()])
            rng = np.asarray(pair_range_hz, float).reshape(damped.size, 2)
            self.pair_range_rel = rng[self.predicted_index] / damped[self.predicted_index, None]
        # per mode, the consecutive windows (and the side) whose only candidate lay beyond that reach: a pole that
        # stays there over windows spanning two window lengths (no shared data) is what a real change (a bridge)
        # leaves, and is then seen (`persisted`: that run, for the verdict's window count)
        self._beyond_run = np.zeros(self.n_modes, int)
        self._beyond_side = np.zeros(self.n_modes)
        self._beyond_end = -np.inf
        self.persisted = 0
        # the model's close groups (each once; `close_groups` lists a group for each of its members)
        self._close_groups = sorted({g for g in close_groups(f0, self.config.pairing.close_modes_pct,
                                                              self.predicted_damping) if len(g) > 1})
        metric = close_mode_metric(f0, s0, self.localiser.basis, self.config.pairing.close_modes_pct,
                                   self.predicted_damping)
        self.model_reference = ModalReference(f0, f0 * self.model_uncertainty_pct / 100.0, s0,
                                              np.zeros(self.n_modes), "model", metric)
        corr = self.config.trend.window_correlation
        self.baseline = Baseline(self.n_modes, self.config.baseline, corr, self.localiser.rank, self.localiser.basis)
        self.trend = TrendMonitor(self.n_modes, self.config.trend)
        # The likelihood ratio gets the charts' false-alarm rate: χ²₁ tail, Bonferroni over hypothesis groups and
        # spans (and all the windows so far, `glr_all_windows`); against a learnt baseline times `glr_inflation`
        # (docs/diagnosis.md, "Limit").
        tests = len(self.localiser.groups) * max(len(self.config.glr_spans) + self.config.glr_all_windows, 1)
        p = self.config.trend.window_step_s / (self.config.trend.false_alarm_days * 86400.0) / tests
        self.glr_nominal = float(scipy.stats.chi2.isf(p, 1))
        self.glr_span = 0
        self.recent: deque[RecentWindow] = deque(maxlen=self.config.max_windows)
        self.status: TrendStatus | None = None
        self.glr = 0.0
        self.gross_run = 0  # consecutive windows (the latest included) that were each a gross change

    def rebaseline(self) -> None:
        """Accept the present state as the new normal (after a repair or an intended change): learn anew."""
        self.baseline.clear()
        self.trend.reset()
        self.recent.clear()
        self.status = None
        self.glr, self.glr_span = 0.0, 0
        self.gross_run = 0
        self._beyond_run[:] = 0
        self.persisted = 0

    @property
    def model_uncertainty_pct(self) -> np.ndarray:
        """Per reference mode, the model's frequency 1-σ in %: the configured value, or the per-mode values (given
        in the order of the damped modes) put in the reference's order; their largest for every mode when they
        cannot be put in it (a heavily damped model with fewer oscillating modes than undamped ones)."""
        pct = np.atleast_1d(np.asarray(self.config.model_uncertainty_pct, dtype=float))
        if pct.size != self.n_modes or len(self.model.damped_modes()) != self.n_modes:
            return np.full(self.n_modes, float(pct.max()))
        out: np.ndarray = pct[self.predicted_index]
        return out

    @property
    def glr_limit(self) -> float:
        """The likelihood-ratio detector's limit: nominal against the model, inflated against a learnt baseline."""
        learnt = not self.config.use_model_reference and self.baseline.ready
        return self.glr_nominal * (self.config.glr_inflation if learnt else 1.0)

    # -----------------------------------------------------------------------------------------------------
    def reference(self) -> tuple[ModalReference, np.ndarray]:
        """The current reference and the per-mode calibration of reported σ (1 for the model)."""
        if self.config.use_model_reference or not self.baseline.ready:
            return self.model_reference, np.ones(self.n_modes)
        st = self.baseline.statistics()
        # A mode never seen in the baseline falls back to the model.
        m = self.model_reference
        ok = np.isfinite(st.frequency_hz)
        shape = np.where(ok[:, None], st.shape, m.shape)
        metric = self._shape_metric(st, shape)
        # A close group the baseline never saw whole (a member never paired: it knew the group as fewer poles)
        # left how the group's shapes share their span unlearnt: the members' shapes are compared outside that span
        # only (a healthy block's close triple, known as one pole, resolved later with a mixed shape, MAC 0.93:
        # likelihood ratio 266 against a limit of 42, bench_soak).
        for g in self._close_groups:
            if not ok[list(g)].all():
                span = scipy.linalg.orth(m.shape[list(g)].T)
                for i in g:
                    metric[i] = metric[i] - span @ (span.T @ metric[i])
        ref = ModalReference(np.where(ok, st.frequency_hz, m.frequency_hz),
                             np.where(ok, st.frequency_std_hz, m.frequency_std_hz), shape,
                             np.where(ok, st.shape_std, 0.0), "baseline", metric)
        return ref, st.calibration

    def _shape_metric(self, st: BaselineStatistics, shape: np.ndarray) -> np.ndarray:
        """The baseline's shape whitening per mode; isotropic in the shape's tangent space where it has none."""
        basis = self.localiser.basis
        out = []
        for i, metric in enumerate(st.shape_metric):
            if metric is None:
                metric = basis @ scipy.linalg.null_space((basis.T @ shape[i])[None, :])
            out.append(metric)
        return np.array(out)

    def shape_std(self, frequency_std_hz: np.ndarray, duration_s: float | None = None) -> np.ndarray:
        """Per-mode σ of one window's unit shape: the baseline's observed scatter, scaled by how this window's
        reported frequency σ compares with the baseline's typical one (both follow the excitation); else the
        configured value, for windows shorter than `shape_std_window_s` times √(shape_std_window_s / duration)."""
        if self.config.use_model_reference or not self.baseline.ready:
            cfg = self.config
            longer = 1.0 if not duration_s or duration_s <= 0 else max(1.0, cfg.shape_std_window_s / duration_s)
            return np.full(self.n_modes, cfg.shape_std * np.sqrt(longer))
        st = self.baseline.statistics()
        sd = st.window_shape_std * excitation_factor(frequency_std_hz, st.reported_std_hz)
        least = self.config.min_shape_std_fraction * self.config.shape_std
        return np.where(np.isfinite(sd), np.maximum(sd, least), self.config.shape_std)

    def pair(self, window: WindowResult, ref: ModalReference) -> ModalObservation:
        """The window's modes paired with the reference modes by the assessment's pairing (`core.modal.pair_modes`
        with `config.pairing`); a pair whose own MAC is below `config.min_observed_mac` stays unseen, and so do
        the modes the window reports as not separated (`window.unresolved`): one mode standing for two would
        read as a change of both."""
        n, c = self.n_modes, self.localiser.family.H.shape[0]
        cfg = self.config
        f = np.full(n, np.nan)
        sd = np.full(n, np.nan)
        shapes = np.full((n, c), np.nan)
        modes = [m for m in window.modes if np.isfinite(m.frequency_hz) and m.frequency_hz > 0]
        unresolved = {int(np.nonzero(self.predicted_index == k - 1)[0][0]) for u in window.unresolved
                      for k in u.modes if 0 < k <= n}
        if modes:
            s = unit_shapes(np.array([np.real(m.shape) for m in modes]).T, self.localiser.family.H)
            fid = np.array([m.frequency_hz for m in modes])
            reach = None if self.pair_range_rel is None else self.pair_range_rel * ref.frequency_hz[:, None]
            pairs = [p for p in pair_modes(ref.frequency_hz, ref.shape, fid, s, cfg.pairing,
                                           ref_damping=self.predicted_damping, ref_range_hz=reach)
                     if p.mode_mac >= cfg.min_observed_mac and p.reference not in unresolved]
            if reach is not None:
                pairs += self._persistent_beyond(window, ref, fid, s, reach, pairs, unresolved)
            for p in pairs:
                i, j = p.reference, p.identified
                f[i] = fid[j]
                std = modes[j].frequency_std_hz
                sd[i] = std if np.isfinite(std) and std > 0 else fid[j] * cfg.default_frequency_std_pct / 100
                shapes[i] = align_signs(s[j], ref.shape[i])
        elif self.pair_range_rel is not None:
            self._beyond_run[:] = 0
            self.persisted = 0
        if not cfg.use_model_reference and self.baseline.ready:
            # No window is trusted to be much more precise than the baseline's typical one (docs/diagnosis.md).
            least = cfg.min_std_fraction * self.baseline.statistics().reported_std_hz
            sd = np.where(np.isfinite(least), np.maximum(sd, least), sd)
        return ModalObservation(f, sd, shapes, self.shape_std(sd, float(window.end_s - window.start_s)), 1)

    def _persistent_beyond(self, window: WindowResult, ref: ModalReference, fid: np.ndarray, s: np.ndarray,
                           reach: np.ndarray, pairs: list[Pair], unresolved: set[int]) -> list[Pair]:
        """The pairs, for modes left unpaired by the reach, with a candidate beyond it that has stayed on the same
        side in consecutive windows spanning at least two window lengths (3 windows at 50 % overlap); counts the
        runs (called once per window, by `pair`)."""
        cfg = self.config
        contiguous = float(window.end_s) - self._beyond_end <= 1.5 * window_step(window)
        self._beyond_end = float(window.end_s)
        paired = {p.reference for p in pairs}
        taken = {p.identified for p in pairs}
        side = np.zeros(self.n_modes)
        loose: dict[int, Pair] = {}
        for p in pair_modes(ref.frequency_hz, ref.shape, fid, s, cfg.pairing, ref_damping=self.predicted_damping):
            i = p.reference
            if i in paired or i in unresolved or p.identified in taken or p.mode_mac < cfg.min_observed_mac:
                continue
            if fid[p.identified] > reach[i, 1]:
                side[i] = 1.0
            elif fid[p.identified] < reach[i, 0]:
                side[i] = -1.0
            loose[i] = p
        same = contiguous & (side != 0) & (side == self._beyond_side)
        self._beyond_run = np.where(side == 0, 0, np.where(same, self._beyond_run + 1, 1))
        self._beyond_side = side
        kept = [loose[i] for i in loose if self._beyond_run[i] >= independent_run(window)]
        self.persisted = int(max((self._beyond_run[p.reference] for p in kept), default=0))
        return kept

    def combine(self, observations: Sequence[ModalObservation]) -> ModalObservation:
        """Average windows per mode (inverse-variance for frequencies), σ shrunk by the effective count."""
        f = np.array([o.frequency_hz for o in observations])
        sd = np.array([o.frequency_std_hz for o in observations])
        s = np.array([o.shape for o in observations])
        seen = np.isfinite(f)
        n = seen.sum(axis=0)
        infl = 1.0 + 2.0 * self.config.trend.window_correlation if len(observations) > 1 else 1.0
        w = np.where(seen, 1.0 / np.where(seen, sd, 1.0) ** 2, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            fm = np.sum(np.where(seen, f, 0.0) * w, axis=0) / w.sum(axis=0)
            fsd = np.sqrt(infl / w.sum(axis=0))
            sm = np.nansum(s, axis=0)
            sm /= np.linalg.norm(sm, axis=1, keepdims=True)
            ssd = np.sqrt(np.nanmean(np.array([o.shape_std for o in observations]) ** 2, axis=0) * infl
                          / np.maximum(n, 1))
        fm = np.where(n > 0, fm, np.nan)
        return ModalObservation(fm, np.where(n > 0, fsd, np.nan), np.where((n > 0)[:, None], sm, np.nan), ssd,
                                len(observations))

    # -----------------------------------------------------------------------------------------------------
    def observe(self, window: WindowResult) -> WindowObservation:
        """Bookkeeping for one window: pairing, sensor check, charts and baseline (no localisation). A window with
        an accused sensor still in use is not charted."""
        cfg = self.config
        suspects = suspect_sensors(window.quality, cfg.sensor_residual_limit, cfg.sensor_residual_outlier)
        ref, calib = self.reference()
        obs = self.pair(window, ref)
        t = float(window.end_s)
        if any(not f.excluded for f in suspects) or not window.quality.observable:
            return WindowObservation(obs, self.status, False, suspects)
        rel = obs.frequency_hz / ref.frequency_hz - 1.0
        charted = ref.source == "baseline" or cfg.use_model_reference
        if charted:
            sd = calib * obs.frequency_std_hz
            z = (obs.frequency_hz - ref.frequency_hz) / sd
            self.status = self.trend.update(t, z, ref.frequency_std_hz / sd)
            z_all = (obs.frequency_hz - ref.frequency_hz) / np.hypot(sd, ref.frequency_std_hz)
            gross_modes = int(np.sum(np.abs(np.nan_to_num(z_all)) > cfg.gross_z))
            gross = gross_modes > 0
        else:
            gross = bool(np.nanmax(np.abs(rel), initial=0.0) * 100 > cfg.model_tolerance_pct)
            gross_modes = 0
        z_now = self.status.z if charted and self.status is not None else np.full(self.n_modes, np.nan)
        self.recent.append(RecentWindow(t, obs, z_now))
        self.gross_run = self.gross_run + 1 if gross else 0
        glr = self._likelihood_ratio(ref) if charted else 0.0
        alarmed = gross or glr > self.glr_limit or (self.status is not None and self.status.any_alarm)
        if alarmed:
            self.baseline.discard_pending()
        elif not cfg.use_model_reference:
            was_ready = self.baseline.ready
            quiet = (self.status is None or not charted
                     or (self.status.quiet and glr < cfg.absorb_glr_fraction * self.glr_limit))
            self.baseline.add(t, obs.frequency_hz, obs.frequency_std_hz, obs.shape, absorb=quiet)
            if self.baseline.ready and not was_ready:
                self.trend.reset()
        return WindowObservation(obs, self.status if charted else None, gross, suspects, gross_modes)

    def _likelihood_ratio(self, ref: ModalReference) -> float:
        """Largest likelihood ratio of a change over the recent spans (and, with `glr_all_windows`, over all the
        windows so far while they are fewer than the longest span); remembers the span that gave it."""
        best, self.glr_span = 0.0, 0
        recent = [r.observation for r in self.recent]
        spans = [n for n in self.config.glr_spans if n <= len(recent)]
        if self.config.glr_all_windows and spans and spans[-1] < len(recent) < max(self.config.glr_spans):
            spans.append(len(recent))
        ratios = self.localiser.likelihood_ratios([self.combine(recent[-n:]) for n in spans], ref)
        for n, lr in zip(spans, ratios, strict=True):
            if lr > best:
                best, self.glr_span = lr, n
        self.glr = best
        return best

    def update(self, window: WindowResult) -> Diagnosis:
        """Process one window and diagnose: none, a support, a bridge, a payload change, or a sensor fault."""
        seen = self.observe(window)
        obs, status = seen.observation, seen.trend
        ref, calib = self.reference()
        fmax = max((m.frequency_hz for m in window.modes if np.isfinite(m.frequency_hz)), default=float("nan"))
        limit = self.model.facility.requirements.max_frequency_hz
        limit_ok = not (np.isfinite(fmax) and fmax >= limit)
        # What every diagnosis of this window reports, whatever it concludes.
        base = Diagnosis("none", Level.OK, "", float(window.end_s), reference=ref.source, max_frequency_hz=fmax,
                         frequency_limit_ok=limit_ok, n_windows=1,
                         deviation_pct=tuple(100 * (obs.frequency_hz / ref.frequency_hz - 1.0)),
                         z=tuple(status.z) if status is not None else tuple(np.full(self.n_modes, np.nan)),
                         alarm=tuple(bool(a) for a in status.alarm) if status is not None
                         else (False,) * self.n_modes)
        if seen.sensors:
            names = ", ".join(f"{f.name} ({f.reason})" for f in seen.sensors)
            level = Level.WARN if window.quality.observable else Level.ERROR
            return replace(base, kind="sensor", level=level, message=f"sensor fault, not a structural change: {names}",
                           sensors=seen.sensors, isolation_ok=limit_ok)
        charts = status is not None and status.any_alarm
        glr = self.glr_span > 0 and self.glr > self.glr_limit
        if not (seen.gross or charts or glr or not limit_ok):
            return replace(base, message="no change against the " + ref.source)
        if seen.gross:
            # A gross change is localised on the windows since it appeared (each of them gross).
            picked = list(self.recent)[-min(self.gross_run, len(self.recent)):]
        else:
            # The longer of the charts' change-point set and the likelihood ratio's best span.
            since = self._since_onset(status) if charts else []
            span = list(self.recent)[-self.glr_span:] if glr else []
            picked = max(since, span, key=len)
        picked = self._same_state(picked, calib)
        observations = [r.observation for r in picked] or [obs]
        onset = picked[0].time_s if picked else base.time_s
        return self._localise(self.combine(observations), ref,
                              replace(base, n_windows=max(len(observations), self.persisted), since_s=onset),
                              seen.gross_modes)

    def _same_state(self, run: list[RecentWindow], calib: np.ndarray) -> list[RecentWindow]:
        """The windows of `run` (oldest first, ending with the newest) back to the first that differs from the
        newest by more than `SAME_STATE_Z` σ in some mode: a second change (a bridge after a payload) is localised
        on its own windows, not mixed with the first's."""
        if not run:
            return []
        last = run[-1].observation
        kept = [run[-1]]
        for r in reversed(run[:-1]):
            o = r.observation
            sd = calib * np.hypot(o.frequency_std_hz, last.frequency_std_hz)
            with np.errstate(invalid="ignore", divide="ignore"):
                dz = np.abs(o.frequency_hz - last.frequency_hz) / sd
            if np.nanmax(np.where(np.isfinite(dz), dz, np.nan), initial=0.0) > SAME_STATE_Z:
                break
            kept.append(r)
        return kept[::-1]

    def _since_onset(self, status: TrendStatus | None) -> list[RecentWindow]:
        """The windows since the change: the most likely change point (a shift in the mean of the normalised
        deviations, all modes together) among the windows since the earliest alarmed chart's last zero."""
        if status is None or not status.any_alarm:
            return [self.recent[-1]]
        onset = np.nanmin(np.where(status.alarm, status.onset_s, np.nan), initial=np.inf)
        times = np.array([r.time_s for r in self.recent])
        start = int(np.searchsorted(times, onset))
        start = max(0, start - (len(times) - start) // 2)  # the CUSUM's last zero may be late or early
        z = np.nan_to_num(np.array([r.z for r in list(self.recent)[start:]]))
        if len(z) > 2:
            tail = np.cumsum(z[::-1], axis=0)[::-1]  # Σ_{t ≥ τ} z_t per mode
            n = np.arange(len(z), 0, -1)[:, None]
            tau = int(np.argmax(np.sum(tail**2 / n, axis=1)))
            start += tau
        return list(self.recent)[start:] or [self.recent[-1]]

    def _localise(self, obs: ModalObservation, ref: ModalReference, base: Diagnosis, gross_modes: int = 0) -> Diagnosis:
        """Fit every hypothesis (one-parameter changes and two supports together) to the combined observation and
        word the most probable change, naming the runner-up when it is not negligible. `gross_modes`: the modes
        of the newest window beyond `gross_z` (for `Diagnosis.coherent`)."""
        cfg = self.config
        fits = self.localiser.fit_all(obs, ref)
        dof = max(self.localiser.dof(obs), 1)
        null = self.localiser.null_chi2(obs, ref)
        if not fits:
            return replace(base, level=Level.WARN, message="change suspected but no mode could be paired")
        best = fits[0]
        kind = best.family
        # The stated hypothesis: the leader and those the data cannot tell from it, with their summed probability.
        members, set_p = self.localiser.credible_set(fits, obs, ref, cfg.max_separation_chi2)
        alternatives = tuple(self._short(m, family=False) for m in members[1:])
        lead = [replace(c, set_probability=set_p, alternatives=alternatives if i == 0 else ())
                for i, c in enumerate(self._changes(best))]
        if len(best.groups) > 1:
            changes = lead
        else:
            same = [f for f in fits[1:] if f.family == kind and len(f.groups) == 1]
            changes = lead + [c for f in same[:4] if f.probability >= 0.01 for c in self._changes(f)]
        residual = best.chi2 / dof
        named = {id(m) for m in members}
        rest = [f for f in fits[1:] if id(f) not in named and not set(best.groups) < set(f.groups)]
        runner = rest[0] if rest and rest[0].probability >= 0.05 else None
        others = f"; next {self._short(runner)} (p={runner.probability:.2f})" if runner is not None else ""
        top = changes[0]
        conclusive = null - best.chi2 >= cfg.min_delta_chi2 and best.identified
        payload = None
        if kind == "bridge":
            level = Level.ERROR
            alts = "".join(f" or {a}" for a in alternatives)
            message = (f"bridge {self._where(top)}{alts}: adds {self._amount(top)} of the total {top.axis} "
                       f"stiffness; isolation short-circuited")
        elif kind == "payload":
            level = Level.WARN
            payload, changes = top, []
            message = f"payload change ({top.name}): mass {self._amount(top)}; update the model's payload"
        else:
            # ERROR for a large change that is probable: of one support whichever hypothesis names it (its group's
            # probability summed over every fit that contains it, a single change and the pairs with it), or of
            # one of the places the data cannot tell apart (the stated set's probability: "S07 z or S05 z or
            # S09 z −52 %, p=0.74" is a large loss wherever among them). Only hypotheses the data pin down count
            # (an unidentified pair never trips the interlock).
            large = [abs(100 * float(t)) >= cfg.error_change_pct for t in best.theta]
            big = best.identified and ((any(large) and set_p >= cfg.error_min_probability) or any(
                ok and sum(f.probability for f in fits if k in f.groups and f.identified) >= cfg.error_min_probability
                for k, ok in zip(best.groups, large, strict=True)))
            level = Level.ERROR if big else Level.WARN
            alts = "".join(f" or {a}" for a in alternatives)
            if len(best.groups) > 1:
                parts = " and ".join(f"{self._where(c)} stiffness {self._amount(c)}" for c in changes)
                count = "two" if len(best.groups) == 2 else "three"
                message = f"{count} supports: {parts}{alts}, p={set_p:.2f}{others}"
            else:
                message = (f"support {self._where(top)}{alts} stiffness {self._amount(top)}, p={set_p:.2f}"
                           f"{others}")
        if kind != "support" and others:
            message += others
        if not conclusive:
            message = "change detected, location uncertain; best guess: " + message
        if not base.frequency_limit_ok:
            level = Level.ERROR
            message += f"; a mode at {base.max_frequency_hz:.2f} Hz is above the limit"
        isolation_ok = kind != "bridge" and base.frequency_limit_ok and level != Level.ERROR
        worst = predicted_isolation(self._updated_model(best)).worst_db
        # what a real change leaves in one window (issue 21): several modes far beyond the noise, all where the one
        # stated change puts them; a spurious pole moves one mode, two swapped close modes move opposite ways
        coherent = (not isolation_ok and kind in ("support", "bridge") and conclusive
                    and gross_modes >= cfg.coherent_modes and residual <= cfg.coherent_max_residual
                    and set_p >= cfg.error_min_probability)
        return replace(base, kind=kind, level=level, message=message, supports=tuple(changes), residual=residual,
                       null_residual=null / dof, payload=payload, isolation_ok=isolation_ok,
                       transmissibility_worst_db=worst, coherent=coherent)

    def _updated_model(self, fit: Fit) -> RigidBodyModel:
        """The model with the fit's change applied (for its predicted isolation)."""
        d_k = sum((float(t) * self.localiser.groups[k][0].d_k for k, t in zip(fit.groups, fit.theta, strict=True)),
                  np.zeros((6, 6)))
        d_m = sum((float(t) * self.localiser.groups[k][0].d_m for k, t in zip(fit.groups, fit.theta, strict=True)),
                  np.zeros((6, 6)))
        return replace(self.model, K=self.model.K + d_k, M=self.model.M + d_m)

    @staticmethod
    def _where(c: SupportChange) -> str:
        return f"{c.name} {c.axis}" + (f" (or {', '.join(c.equivalent)})" if c.equivalent else "")

    @staticmethod
    def _amount(c: SupportChange) -> str:
        return f"{c.change_pct:+.1f} % (95 %: {c.interval_pct[0]:+.1f} … {c.interval_pct[1]:+.1f} %)"

    def _short(self, f: Fit, family: bool = True) -> str:
        """A fit in a few words, for "next ..." and "or ..." (the family named unless a support or `family` off)."""
        parts = " + ".join(f"{self.localiser.groups[k][0].name} {self.localiser.groups[k][0].axis}" for k in f.groups)
        return parts if f.family == "support" or not family else f"{f.family} {parts}"

    def _changes(self, f: Fit) -> list[SupportChange]:
        """One entry per part of the fit (two for two supports together), each with the fit's probability."""
        out = []
        for i, k in enumerate(f.groups):
            g = self.localiser.groups[k]
            loc = g[0].location
            out.append(SupportChange(g[0].name, g[0].axis, 100 * float(f.theta[i]),
                                     (100 * float(f.interval[i, 0]), 100 * float(f.interval[i, 1])), f.probability,
                                     f.family, tuple(m.name for m in g[1:]),
                                     (float(loc[0]), float(loc[1]), float(loc[2]))))
        return out
