"""Model updating: fit a facility's `ParameterSet` to measured modes (Friswell & Mottershead's sensitivity method).

Objective (all terms whitened by their 1-σ, so the sum of squares is a χ²):
- frequency residuals (f_model − f_measured) / σ_f, f_model the damped natural frequency |λ|/2π of Eq. 11;
- damping residuals (ζ_model − ζ_measured) / σ_ζ, when damping factors are fitted;
- shape residuals (u_model − u_measured) / σ_u of the real-normalised unit shapes of the damped modes at the
  facility's sensors (what identification estimates);
- the prior (θ − θ_design) / τ that keeps every parameter within its stated tolerance of the design.
Measured modes are paired with the model's by MAC (`modal.track_modes`) at every evaluation, so close modes that
swap order keep their identity. The minimum is found by Gauss-Newton with a Levenberg-Marquardt trust region
(scipy `least_squares`) on analytic derivatives of the full (damped, state-space) eigenproblem: eigenvalues from
the left and right eigenvectors, shapes by the modal expansion over all 12 eigenvectors (complete, hence exact). The
covariance is the inverse Gauss-Newton Hessian, inflated by the Birge ratio χ²/dof when the fit is poorer than the
data's σ allow; docs/calibrate.md explains the choices.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from ..modal import PairingGates, align_signs, mac_matrix, pair_modes, track_modes
from .facility import Facility
from .measured import CalibrationError, ModalData
from .parameters import ParameterSet
from .rigid_body import RigidBodyModel, rigid_map

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationConfig:
    """Settings of `calibrate`. Defaults: see docs/calibrate.md."""

    max_iterations: int = 50
    screen_iterations: int = 6  # steps each start point gets before the two best are finished
    refits: int = 3  # re-pairings of measured with model modes after a fit
    pairing: PairingGates = field(default_factory=lambda: PairingGates(max_deviation_pct=40.0, min_mac=0.5))
    prior_share_limit: float = 0.5  # a parameter whose variance the data reduce by less than this is "prior-bound"
    correlation_limit: float = 0.9  # parameters correlated more than this cannot be told apart
    misfit_limit: float = 9.0  # χ²/dof after the fit above which the parameters do not explain the data
    # A calibrated mode further than this from its measurement (and beyond 3 σ of both) is reported as not fitted
    mode_fit_pct: float = 1.0


@dataclass(frozen=True)
class ModelModes:
    """The model's oscillating modes at one θ (sorted by |λ|), with what the derivatives need: the state-space
    eigenvalues λ, right eigenvectors X (12, n) and left ones Y (n, 12) with Y X = I, and the real-normalised unit
    sensor-point shapes (what identification estimates)."""

    model: RigidBodyModel
    lam: NDArray[np.complex128]
    right: NDArray[np.complex128]
    left: NDArray[np.complex128]
    all_lam: NDArray[np.complex128]  # every eigenvalue (12,), for the modal expansion
    all_right: NDArray[np.complex128]
    all_left: NDArray[np.complex128]
    shapes: FloatArray  # (n, 3·ns)

    @property
    def frequency_hz(self) -> FloatArray:
        """Natural frequency |λ|/2π (what `damped_modes` and identification report)."""
        out: FloatArray = np.abs(self.lam) / (2 * np.pi)
        return out

    @property
    def damping_ratio(self) -> FloatArray:
        out: FloatArray = -self.lam.real / np.abs(self.lam)
        return out

    @property
    def labels(self) -> list[str]:
        return [m.label for m in self.model.damped_modes()]


def real_unit(s: NDArray[np.complex128]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Real-normalised unit shapes of complex sensor shapes (rows): u = r/|r|, r = Re(s e^{-iα}), α = ½ arg(sᵀs)
    (the phase that makes the shape most real); returns u, α and |r|."""
    alpha = 0.5 * np.angle(np.sum(s * s, axis=1))
    r = np.real(s * np.exp(-1j * alpha)[:, None])
    norm = np.linalg.norm(r, axis=1)
    u = r / np.where(norm > 0, norm, 1.0)[:, None]
    flip = np.where(np.real(u[np.arange(len(u)), np.argmax(np.abs(u), axis=1)]) < 0, -1.0, 1.0)
    return u * flip[:, None], alpha, norm


def model_modes(model: RigidBodyModel) -> ModelModes:
    """Eigen-decomposition of Eq. 11 in state space; overdamped (real) eigenvalues are no modes."""
    a, _ = model.state_matrices()
    ev, vec = np.linalg.eig(a)
    left = np.linalg.inv(vec)
    keep = np.flatnonzero(ev.imag > 1e-9 * np.abs(ev).max())
    keep = keep[np.argsort(np.abs(ev[keep]))]
    s = (model.sensor_map() @ vec[:6, keep]).T
    u, _, _ = real_unit(s)
    return ModelModes(model, ev[keep], vec[:, keep], left[keep], ev, vec, left, u)


def _matrices(pset: ParameterSet, theta: FloatArray) -> tuple[FloatArray, ...]:
    m = RigidBodyModel.from_facility(pset.apply(theta), check=False)
    return m.K, m.M, m.C, m.sensor_map()


def matrix_derivatives(pset: ParameterSet, theta: FloatArray) -> list[tuple[FloatArray, ...]]:
    """(∂K, ∂M, ∂C, ∂H) per parameter at θ. A stiffness or damping factor (θ = ln f) scales its supports' values
    along its axes: ∂K = Σ k (Tᵀe)(Tᵀe)ᵀ over them, exactly (Eqs. 3-9). Mass parameters also move the CG the
    model is written about, so theirs come from central differences of the assembled matrices (exact to rounding
    and O(h²))."""
    facility = pset.apply(theta)
    cg = RigidBodyModel.from_facility(facility, check=False).mass_properties.cg
    supports = {s.name: s for s in facility.supports}
    zero = np.zeros((6, 6))
    h0 = np.zeros((3 * len(facility.sensors), 6))
    out: list[tuple[FloatArray, ...]] = []
    for j, p in enumerate(pset.parameters):
        if p.kind in ("stiffness", "damping"):
            d = np.zeros((6, 6))
            for name in p.targets:
                sup = supports[name]
                t = rigid_map(sup.position - cg)
                values = sup.stiffness if p.kind == "stiffness" else sup.damping
                for a in p.axes:
                    e = t.T @ sup.rotation[:, a]
                    d += values[a] * np.outer(e, e)
            out.append((d, zero, zero, h0) if p.kind == "stiffness" else (zero, zero, d, h0))
            continue
        step = 1e-5 * max(float(pset.prior_std[j]), 1e-9)
        e = np.zeros(theta.size)
        e[j] = step
        plus, minus = _matrices(pset, theta + e), _matrices(pset, theta - e)
        out.append(tuple((p_ - q_) / (2 * step) for p_, q_ in zip(plus, minus, strict=True)))
    return out


@dataclass(frozen=True)
class Sensitivities:
    """∂f (Hz), ∂ζ and ∂u (unit sensor shapes) of the model modes per parameter: (m, n), (m, n), (m, 3·ns, n)."""

    frequency: FloatArray
    damping: FloatArray
    shape: FloatArray


def sensitivities(mm: ModelModes, derivs: Sequence[tuple[FloatArray, ...]]) -> Sensitivities:
    """Analytic first-order sensitivities of the modes to each parameter, given ∂K, ∂M, ∂C, ∂H.

    With A = [0 I; −M⁻¹K −M⁻¹C], A xᵢ = λᵢ xᵢ and left eigenvectors yᵢ (Y X = I): ∂λᵢ = yᵢ ∂A xᵢ and, by the
    modal expansion over all 12 eigenvectors (complete, hence exact), ∂xᵢ = Σⱼ≠ᵢ xⱼ (yⱼ ∂A xᵢ) / (λᵢ − λⱼ) (the
    component along xᵢ only rescales it, which the normalisation removes). Sensor shape s = H x_q, so
    ∂s = ∂H x_q + H ∂x_q; its real-normalised unit shape u = r/|r|, r = Re(s e^{−iα}), α = ½ arg(sᵀs) gives
    ∂α = Im(sᵀ∂s / sᵀs), ∂r = Re((∂s − i ∂α s) e^{−iα}), ∂u = (I − u uᵀ) ∂r / |r|.
    """
    model = mm.model
    n_m, n_p = mm.lam.size, len(derivs)
    df = np.zeros((n_m, n_p))
    dz = np.zeros((n_m, n_p))
    h = model.sensor_map()
    du = np.zeros((n_m, h.shape[0], n_p))
    minv = np.linalg.inv(model.M)
    s = (h @ mm.right[:6]).T
    u, alpha, norm = real_unit(s)
    sign = np.sign(np.sum(u * np.real(s * np.exp(-1j * alpha)[:, None]), axis=1))
    phase = np.exp(-1j * alpha)
    gap = mm.lam[None, :] - mm.all_lam[:, None]  # [j, i] = λᵢ − λⱼ
    own = np.abs(gap) < 1e-12 * np.abs(mm.all_lam).max()
    mod = np.abs(mm.lam)
    for k, (dk, dm, dc, dh) in enumerate(derivs):
        dminv = -minv @ dm @ minv
        da = np.zeros((12, 12))
        da[6:, :6] = -(dminv @ model.K + minv @ dk)
        da[6:, 6:] = -(dminv @ model.C + minv @ dc)
        p = mm.all_left @ da @ mm.right  # [j, i] = yⱼ ∂A xᵢ
        dlam = np.einsum("ij,ji->i", mm.left, da @ mm.right)
        dmod = np.real(np.conj(mm.lam) * dlam) / mod
        df[:, k] = dmod / (2 * np.pi)
        dz[:, k] = -np.real(dlam) / mod + np.real(mm.lam) * dmod / mod**2
        coef = np.where(own, 0.0, p / np.where(own, 1.0, gap))
        dx = mm.all_right @ coef  # column i: ∂xᵢ
        ds = (dh @ mm.right[:6] + h @ dx[:6]).T
        dalpha = np.imag(np.sum(s * ds, axis=1) / np.sum(s * s, axis=1))
        dr = np.real((ds - 1j * dalpha[:, None] * s) * phase[:, None]) * sign[:, None]
        du[:, :, k] = (dr - u * np.sum(u * dr, axis=1, keepdims=True)) / norm[:, None]
    return Sensitivities(df, dz, du)


# --------------------------------------------------------------------------------------------------------
# The fit


@dataclass(frozen=True)
class ParameterEstimate:
    """A fitted parameter: θ and its 1-σ, the value in its own units (a factor, kg, m) with the 95 % interval,
    and how much of its prior uncertainty the data removed (0: none, the prior alone; 1: all)."""

    name: str
    kind: str
    theta: float
    std: float
    value: float
    interval: tuple[float, float]
    design_value: float
    data_share: float

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "kind": self.kind, "value": self.value, "interval_95": list(self.interval),
                "design_value": self.design_value, "theta": self.theta, "theta_std": self.std,
                "data_share": self.data_share}


@dataclass(frozen=True)
class ModeResidual:
    """One measured mode before (design) and after (calibrated): frequencies, normalised residuals and MAC."""

    index: int  # 1-based measured-mode number
    label: str  # the calibrated model's label of its partner
    measured_hz: float
    measured_std_hz: float
    design_hz: float
    calibrated_hz: float
    design_mac: float
    calibrated_mac: float
    measured_damping: float
    design_damping: float
    calibrated_damping: float
    calibrated_std_hz: float = float("nan")  # 1-σ of the calibrated frequency, from the fit's covariance

    @property
    def design_deviation_pct(self) -> float:
        return 100.0 * (self.design_hz / self.measured_hz - 1.0)

    @property
    def calibrated_deviation_pct(self) -> float:
        return 100.0 * (self.calibrated_hz / self.measured_hz - 1.0)

    def to_dict(self) -> dict[str, object]:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"index": self.index, "label": self.label, "measured_hz": self.measured_hz,
                "measured_std_hz": num(self.measured_std_hz), "design_hz": self.design_hz,
                "calibrated_hz": self.calibrated_hz, "calibrated_std_hz": num(self.calibrated_std_hz),
                "design_deviation_pct": self.design_deviation_pct,
                "calibrated_deviation_pct": self.calibrated_deviation_pct, "design_mac": num(self.design_mac),
                "calibrated_mac": num(self.calibrated_mac), "measured_damping": num(self.measured_damping),
                "design_damping": num(self.design_damping), "calibrated_damping": num(self.calibrated_damping)}


@dataclass(frozen=True)
class Calibration:
    """Everything a calibration produced: the as-built facility, the estimates and how well they are known."""

    facility: Facility
    design: Facility
    parameter_set: ParameterSet
    parameters: tuple[ParameterEstimate, ...]
    covariance: FloatArray  # of θ, Birge-inflated
    correlation: FloatArray
    residuals: tuple[ModeResidual, ...]
    chi2_design: float
    chi2: float
    dof: int
    iterations: int
    warnings: tuple[str, ...]
    source: tuple[str, ...]
    frequency_std_hz: FloatArray  # 1-σ of the calibrated model's frequencies (its modes in order), from the fit

    @property
    def frequency_std_pct(self) -> FloatArray:
        """The calibrated frequencies' 1-σ in % of themselves, mode by mode."""
        f = model_modes(RigidBodyModel.from_facility(self.facility, check=False)).frequency_hz
        out: FloatArray = 100.0 * self.frequency_std_hz / f
        return out

    @property
    def birge(self) -> float:
        """χ²/dof of the fit (1: residuals as large as the data's σ say)."""
        return self.chi2 / max(self.dof, 1)

    def to_dict(self) -> dict[str, object]:
        return {"facility": self.facility.name, "design": self.design.source, "source": list(self.source),
                "parameters": [p.to_dict() for p in self.parameters],
                "correlation": np.round(self.correlation, 4).tolist(),
                "modes": [r.to_dict() for r in self.residuals], "chi2_design": self.chi2_design, "chi2": self.chi2,
                "model_frequency_std_pct": [float(x) for x in self.frequency_std_pct],
                "dof": self.dof, "chi2_per_dof": self.birge, "iterations": self.iterations,
                "warnings": list(self.warnings)}


@dataclass
class _Problem:
    """The whitened residual vector r(θ) and its Jacobian, with the measured-to-model pairing at each θ."""

    pset: ParameterSet
    data: ModalData
    targets: FloatArray  # (n_meas, 3·ns) shape each measured mode is tracked by (its own, or its design partner's)
    use_damping: bool
    cache: dict[bytes, tuple[ModelModes, NDArray[np.intp]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        modes = self.data.modes
        self.f = np.array([m.frequency_hz for m in modes])
        self.sf = np.array([m.frequency_std_hz for m in modes])
        self.z = np.array([m.damping_ratio for m in modes])
        self.sz = np.array([m.damping_std for m in modes])
        self.has_z = self.use_damping & np.isfinite(self.z) & np.isfinite(self.sz) & (self.sz > 0)
        self.whiten = [m.whitening() for m in modes]
        self.has_s = np.array([w is not None for w in self.whiten])
        self.u = np.array([m.shape if m.shape is not None else np.zeros(self.targets.shape[1]) for m in modes])
        self.tau = self.pset.prior_std
        self.theta0 = self.pset.prior_mean

    def modes_at(self, theta: FloatArray) -> tuple[ModelModes, NDArray[np.intp]]:
        key = np.asarray(theta, float).tobytes()
        if key not in self.cache:
            if len(self.cache) > 64:
                self.cache.clear()
            mm = model_modes(RigidBodyModel.from_facility(self.pset.apply(theta), check=False))
            idx = track_modes(self.f, self.targets, mm.frequency_hz, mm.shapes)
            self.cache[key] = (mm, idx)
        return self.cache[key]

    def residual(self, theta: FloatArray) -> FloatArray:
        mm, idx = self.modes_at(theta)
        parts = [(mm.frequency_hz[idx] - self.f) / self.sf]
        if self.has_z.any():
            parts.append(((mm.damping_ratio[idx] - self.z) / self.sz)[self.has_z])
        if self.has_s.any():
            d = align_signs(mm.shapes[idx], self.u) - self.u
            parts += [d[k] @ w for k, w in enumerate(self.whiten) if w is not None]
        parts.append((np.asarray(theta) - self.theta0) / self.tau)
        out: FloatArray = np.concatenate(parts)
        return out

    def jacobian(self, theta: FloatArray) -> FloatArray:
        theta = np.asarray(theta, float)
        mm, idx = self.modes_at(theta)
        sens = sensitivities(mm, matrix_derivatives(self.pset, theta))
        rows = [sens.frequency[idx] / self.sf[:, None]]
        if self.has_z.any():
            rows.append((sens.damping[idx] / self.sz[:, None])[self.has_z])
        if self.has_s.any():
            sign = np.where(np.sum(mm.shapes[idx] * self.u, axis=1) < 0, -1.0, 1.0)
            du = sens.shape[idx] * sign[:, None, None]
            rows += [w.T @ du[k] for k, w in enumerate(self.whiten) if w is not None]
        rows.append(np.diag(1.0 / self.tau))
        out: FloatArray = np.vstack(rows)
        return out

    def n_data(self) -> int:
        """Independent data: a frequency (and damping) per mode, rank(H) − 1 directions of each unit shape."""
        rank = int(np.linalg.matrix_rank(RigidBodyModel.from_facility(self.pset.facility, check=False).sensor_map()))
        return int(self.f.size + self.has_z.sum() + self.has_s.sum() * (rank - 1))


def initial_pairing(design: ModelModes, data: ModalData, gates: PairingGates) -> list[int | None]:
    """Design mode (0-based) of each measured mode: explicit `model_mode`, else by MAC and frequency when every
    mode has a shape, else by frequency order; None: it resembles no design mode."""
    modes = data.modes
    f_design = design.frequency_hz
    out: list[int | None] = [None if m.model_mode is None else m.model_mode - 1 for m in modes]
    free = [k for k, m in enumerate(modes) if m.model_mode is None]
    taken = {i for i in out if i is not None}
    left = [i for i in range(design.lam.size) if i not in taken]
    if not free or not left:
        return out
    if all(modes[k].shape is not None for k in free):
        shapes = np.array([modes[k].shape for k in free])
        for p in pair_modes(f_design[left], design.shapes[left], [modes[k].frequency_hz for k in free], shapes,
                            gates):
            out[free[p.identified]] = left[p.reference]
        return out
    cost = np.abs(np.log(np.array([modes[k].frequency_hz for k in free])[:, None] / f_design[left][None, :]))
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    for r, c in zip(rows, cols, strict=True):
        if cost[r, c] <= math.log1p(gates.max_deviation_pct / 100.0):
            out[free[r]] = left[c]
    return out


def calibrate(pset: ParameterSet, data: ModalData, config: CalibrationConfig | None = None) -> Calibration:
    """Fit `pset` to the measured modes; CalibrationError when no mode pairs or the data determine nothing.

    An unlisted mass the data put at or below zero is no finding: it is left out and the rest refitted, with a
    warning. One above zero whose 95 % interval still reaches zero is kept, with a warning that it is not
    significant: leaving it out would make the stiffness factors absorb it (measured in bench_calibrate: 3 of 18
    as-built blocks then missed the 1 % frequency target, up to 1.6 %)."""
    cal = _calibrate(pset, data, config)
    if not pset.has("unlisted_mass"):
        return cal
    m = next(e for e in cal.parameters if e.kind == "unlisted_mass")
    if m.interval[0] > 0:
        return cal
    if m.value > 0:
        note = (f"unlisted mass {m.value:+.4g} kg is not significant (95 %: {m.interval[0]:+.4g} … "
                f"{m.interval[1]:+.4g} kg): kept at its best estimate so the other parameters need not absorb it")
        return replace(cal, warnings=(*cal.warnings, note))
    reduced = pset.without("unlisted_mass", "unlisted_position")
    if not len(reduced):
        raise CalibrationError(f"the data show no unlisted mass (fit {m.value:+.4g} kg, 95 %: {m.interval[0]:+.4g} … "
                               f"{m.interval[1]:+.4g} kg) and no other parameter was asked for")
    rest = _calibrate(reduced, data, config)
    note = (f"no unlisted mass found (fit {m.value:+.4g} kg, 95 %: {m.interval[0]:+.4g} … {m.interval[1]:+.4g} kg): "
            f"left out, the other parameters refitted")
    return replace(rest, warnings=(*rest.warnings, note))


def _calibrate(pset: ParameterSet, data: ModalData, config: CalibrationConfig | None) -> Calibration:
    cfg = config or CalibrationConfig()
    design_model = RigidBodyModel.from_facility(pset.facility)
    design = model_modes(design_model)
    if not data.modes:
        raise CalibrationError("no measured mode to calibrate on")
    if len(data.modes) > 6:
        raise CalibrationError(f"{len(data.modes)} measured modes: a rigid block has 6; give each mode once")
    partner = initial_pairing(design, data, cfg.pairing)
    n_paired = sum(p is not None for p in partner)
    if 2 * n_paired < len(data.modes) or n_paired == 0:
        raise CalibrationError(f"only {n_paired} of the {len(data.modes)} measured modes resemble a mode of the "
                               f"design model {pset.facility.name!r} (frequency within "
                               f"{cfg.pairing.max_deviation_pct:g} %, MAC at least {cfg.pairing.min_mac:g}): is this "
                               f"data from that facility?")
    warnings = list(data.notes)
    # modes with a shape are paired by MAC at every step of the fit; those without need a design partner
    kept = [k for k, (m, p) in enumerate(zip(data.modes, partner, strict=True)) if m.shape is not None or p is not None]
    if len(kept) < len(data.modes):
        lost = ", ".join(f"{data.modes[k].frequency_hz:.3f} Hz" for k in range(len(data.modes)) if k not in kept)
        warnings.append(f"measured modes at {lost} resemble no design mode and are left out")
    used = ModalData(tuple(data.modes[k] for k in kept), data.source)
    targets = np.array([m.shape if m.shape is not None else design.shapes[partner[k]]
                        for k, m in zip(kept, used.modes, strict=True)])
    problem = _Problem(pset, used, targets, use_damping=pset.has("damping"))
    theta0 = pset.design
    r0 = problem.residual(theta0)
    lower = np.where([p.is_factor for p in pset.parameters], math.log(0.1), -np.inf)
    upper = np.where([p.is_factor for p in pset.parameters], math.log(10.0), np.inf)
    for i, p in enumerate(pset.parameters):
        if p.kind == "unlisted_mass":
            lower[i] = -0.2 * sum(b.mass for b in pset.facility.bodies)
    starts = start_points(pset)
    iterations = 0
    if len(starts) > 2:  # screen the starts with a few steps each, then finish the two most promising
        screened = []
        for start in starts:
            problem.targets = targets
            problem.cache.clear()
            theta, nfev = _fit(problem, start, (lower, upper), cfg, max_nfev=cfg.screen_iterations)
            iterations += nfev
            r = problem.residual(theta)
            screened.append((float(r @ r), theta))
        starts = [t for _, t in sorted(screened, key=lambda c: c[0])[:2]]
    best: tuple[float, FloatArray, FloatArray] | None = None
    for start in starts:
        problem.targets = targets
        problem.cache.clear()
        theta, nfev = _fit(problem, start, (lower, upper), cfg)
        iterations += nfev
        r = problem.residual(theta)
        if best is None or float(r @ r) < best[0]:
            best = (float(r @ r), theta, problem.targets)
    assert best is not None
    _, theta, problem.targets = best
    problem.cache.clear()
    return _result(problem, design, theta, r0, iterations, warnings, cfg)


def start_points(pset: ParameterSet) -> list[FloatArray]:
    """Where the fit starts: the design; with an unlisted mass (its effect is bilinear in mass and position, so
    the χ² has several minima) also a 3 x 3 grid of positions across the prior, at half the prior's mass."""
    out = [pset.design]
    kinds = [p.kind for p in pset.parameters]
    if "unlisted_mass" not in kinds:
        return out
    m = kinds.index("unlisted_mass")
    axes = {p.axes[0]: i for i, p in enumerate(pset.parameters) if p.kind == "unlisted_position"}
    xs = [axes[a] for a in (0, 1) if a in axes]
    grid = [(-0.7, 0.0, 0.7)] * len(xs)
    for offsets in np.array(np.meshgrid(*grid)).reshape(len(xs), -1).T if xs else [np.zeros(0)]:
        t = pset.design.copy()
        t[m] = 0.5 * pset.prior_std[m]
        for i, o in zip(xs, offsets, strict=True):
            t[i] += o * pset.prior_std[i]
        out.append(t)
    return out


def _fit(problem: _Problem, start: FloatArray, bounds: tuple[FloatArray, FloatArray],
         cfg: CalibrationConfig, max_nfev: int | None = None) -> tuple[FloatArray, int]:
    """Trust-region Gauss-Newton from `start`; then the measured modes without a shape are re-paired with the
    fitted model and the fit repeated while that changes the pairing. Returns θ and the evaluations used."""
    theta, nfev = start, 0
    for _ in range(max(cfg.refits, 1) if max_nfev is None else 1):
        fit = scipy.optimize.least_squares(problem.residual, theta, jac=problem.jacobian, bounds=bounds,
                                           method="trf", x_scale=problem.tau,
                                           max_nfev=max_nfev or cfg.max_iterations,
                                           xtol=1e-8, ftol=1e-10, gtol=1e-8)
        nfev += int(fit.nfev)
        theta = fit.x
        mm, idx = problem.modes_at(theta)
        problem.targets = np.array([m.shape if m.shape is not None else mm.shapes[i]
                                    for m, i in zip(problem.data.modes, idx, strict=True)])
        problem.cache.clear()
        if np.array_equal(problem.modes_at(theta)[1], idx):
            break
    return theta, nfev


def _result(problem: _Problem, design: ModelModes, theta: FloatArray, r0: FloatArray, iterations: int,
            warnings: list[str], cfg: CalibrationConfig) -> Calibration:
    pset = problem.pset
    n_p = len(pset)
    r = problem.residual(theta)
    jac = problem.jacobian(theta)
    chi2, chi2_0 = float(r @ r), float(r0 @ r0)
    dof = max(problem.n_data(), 1)
    data_j = jac[:-n_p]
    info = data_j.T @ data_j
    prior = np.diag(1.0 / problem.tau**2)
    cov_raw = np.linalg.pinv(info + prior)
    birge = max(1.0, chi2 / dof)
    cov = cov_raw * birge
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    corr = np.nan_to_num(corr)
    share = np.clip(1.0 - np.diag(cov_raw) / problem.tau**2, 0.0, 1.0)
    estimates = []
    for p, t, s, sh in zip(pset.parameters, theta, sd, share, strict=True):
        lo, hi = t - 1.96 * s, t + 1.96 * s
        estimates.append(ParameterEstimate(p.name, p.kind, float(t), float(s), p.value(float(t)),
                                           (p.value(float(lo)), p.value(float(hi))), p.value(p.prior_mean),
                                           float(sh)))
    warnings += identifiability_warnings(estimates, corr, cfg)
    if not any(e.data_share >= cfg.prior_share_limit for e in estimates):
        raise CalibrationError("the data determine none of the parameters (" + ", ".join(pset.names) + "): each stays "
                               "within its prior; measure more modes (shapes) or choose other parameters")
    if chi2 / dof > cfg.misfit_limit:
        warnings.append(f"the calibrated model still misses the data (χ²/dof {chi2 / dof:.1f}): these parameters "
                        f"cannot explain the measured modes (another facility, a mode misidentified, or a change "
                        f"the --parameters do not cover); intervals are widened by √{chi2 / dof:.1f}")
    mm, idx = problem.modes_at(theta)
    sens = sensitivities(mm, matrix_derivatives(pset, theta)).frequency
    f_sd = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", sens, cov, sens), 0.0))
    d_idx = track_modes(problem.f, problem.targets, design.frequency_hz, design.shapes)
    residuals = []
    for k, m in enumerate(problem.data.modes):
        i, j = int(idx[k]), int(d_idx[k])
        mac_c = float(mac_matrix(mm.shapes[i], m.shape)[0, 0]) if m.shape is not None else float("nan")
        mac_d = float(mac_matrix(design.shapes[j], m.shape)[0, 0]) if m.shape is not None else float("nan")
        residuals.append(ModeResidual(k + 1, mm.labels[i], m.frequency_hz, m.frequency_std_hz,
                                      float(design.frequency_hz[j]), float(mm.frequency_hz[i]), mac_d, mac_c,
                                      m.damping_ratio, float(design.damping_ratio[j]),
                                      float(mm.damping_ratio[i]), float(f_sd[i])))
    warnings += unfitted_modes(residuals, cfg.mode_fit_pct)
    unseen = sorted(set(range(mm.lam.size)) - {int(i) for i in idx})
    if unseen:
        warnings.append(unmeasured_modes(mm, unseen, f_sd))
    return Calibration(pset.apply(theta), pset.facility, pset, tuple(estimates), cov, corr, tuple(residuals), chi2_0,
                       chi2, dof, iterations, tuple(warnings), problem.data.source, f_sd)


def unmeasured_modes(mm: ModelModes, unseen: Sequence[int], frequency_std_hz: FloatArray) -> str:
    """The line of the as-built file on the model's modes no measured mode fitted: each one's calibrated frequency
    with the 95 % interval the fit's covariance gives it (`frequency_std_hz`, its modes in order). Nothing ties
    them to a measurement: they follow from the parameters the measured modes fix, and what only they depend on
    stays near the design."""
    parts = []
    for i in unseen:
        f, sd = float(mm.frequency_hz[i]), float(frequency_std_hz[i])
        parts.append(f"{i + 1} ({mm.labels[i]}) {f:.4f} Hz ± {100 * 1.96 * sd / f:.2f} % (95 %)")
    return ("not measured, so not fitted: model mode " + ", ".join(parts) + "; they follow from the parameters "
            "the measured modes fix (the interval from the fit's covariance), and what only they depend on stays "
            "near the design: measure them (a longer or better-excited recording) to fit them")


def unfitted_modes(residuals: Sequence[ModeResidual], limit_pct: float) -> list[str]:
    """One line per measured mode the calibrated model still misses by more than `limit_pct` and by more than
    3 σ of the measurement and the fit together: the as-built file says which modes it could not fit and why."""
    out = []
    for r in residuals:
        dev = 100 * (r.calibrated_hz / r.measured_hz - 1)
        sd = float(np.hypot(r.measured_std_hz, np.nan_to_num(r.calibrated_std_hz)))
        if abs(dev) > limit_pct and abs(r.calibrated_hz - r.measured_hz) > 3 * sd:
            out.append(f"mode {r.index} ({r.label}) not fitted: calibrated {r.calibrated_hz:.4f} Hz, measured "
                       f"{r.measured_hz:.4f} Hz ({dev:+.2f} %, {abs(r.calibrated_hz - r.measured_hz) / sd:.0f} σ): "
                       f"the parameters cannot move it there without missing the other modes (a change they do "
                       f"not cover, e.g. another support group's stiffness or a mass elsewhere, or a mode "
                       f"misidentified)")
    return out


def identifiability_warnings(estimates: Sequence[ParameterEstimate], corr: FloatArray,
                             cfg: CalibrationConfig) -> list[str]:
    """One line per set of parameters the data cannot tell apart (correlated beyond the limit), and one listing
    those the data hardly inform (their interval is the prior's)."""
    n = len(estimates)
    out = []
    strong = np.abs(corr) >= cfg.correlation_limit
    np.fill_diagonal(strong, False)
    seen: set[int] = set()
    for i in range(n):
        if i in seen or not strong[i].any():
            continue
        group, todo = {i}, [i]
        while todo:
            k = todo.pop()
            for j in np.flatnonzero(strong[k]):
                if int(j) not in group:
                    group.add(int(j))
                    todo.append(int(j))
        seen |= group
        members = sorted(group)
        pairs = [(a, b) for a in members for b in members if a < b and strong[a, b]]
        worst = max(pairs, key=lambda ab: abs(corr[ab]))
        out.append(f"cannot tell apart {', '.join(estimates[k].name for k in members)} (correlation "
                   f"{corr[worst]:+.2f} between {estimates[worst[0]].name} and {estimates[worst[1]].name}): the data "
                   f"fix a combination of them, the prior splits it")
    weak = [e for e in estimates if e.data_share < cfg.prior_share_limit]
    if weak:
        out.append("determined by the prior, not the data: " + ", ".join(
            f"{e.name} ({100 * e.data_share:.0f} % from the data)" for e in weak))
    return out


__all__ = ["Calibration", "CalibrationConfig", "ModeResidual", "ModelModes", "ParameterEstimate", "Sensitivities",
           "calibrate", "identifiability_warnings", "initial_pairing", "matrix_derivatives", "model_modes",
           "real_unit", "sensitivities", "start_points", "unmeasured_modes"]
