"""Model updating (core/model/calibrate.py, parameters.py): exact derivatives, recovery of a known as-built state,
honest intervals, identifiability warnings and the refusals. Synthetic modal data only (fast)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.calibrate import (
    calibrate,
    matrix_derivatives,
    model_modes,
    sensitivities,
)
from isolation_monitor.core.model.measured import CalibrationError, MeasuredMode, ModalData
from isolation_monitor.core.model.parameters import ParameterSpecError, parameter_set
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.pooling import pool_windows
from isolation_monitor.testing.synthetic import synthetic_windows

MASS_SPEC = {"parameters": [{"stiffness": "all", "axes": ["x", "y"]}, {"stiffness": "quadrants", "axes": ["z"]},
                            {"damping": "all"}, {"unlisted_mass": {}}]}


def truth_theta(pset, rng: np.random.Generator, mass_kg: float = 0.0) -> np.ndarray:
    """Factors off by 5-25 % either way; optionally an unlisted mass somewhere on the block top."""
    th = pset.design.copy()
    for i, p in enumerate(pset.parameters):
        if p.is_factor:
            th[i] = np.log1p(rng.choice([-1, 1]) * rng.uniform(0.05, 0.25))
        elif p.kind == "unlisted_mass":
            th[i] = mass_kg
        elif p.kind == "unlisted_position" and p.axes[0] < 2:
            th[i] += rng.uniform(-0.6, 0.6) * p.prior_std
    return th


def measured(model: RigidBodyModel, rng: np.random.Generator | None = None, f_pct: float = 0.15,
             shape_std: float = 0.01, shapes: bool = True, damping: bool = True) -> ModalData:
    """The model's modes as measurements with 1-σ f_pct % and shape_std (noise drawn with rng, none without)."""
    mm = model_modes(model)
    out = []
    for f, z, u in zip(mm.frequency_hz, mm.damping_ratio, mm.shapes, strict=True):
        sf, sz = f * f_pct / 100, 0.1 * z
        if rng is not None:
            f, z = f + sf * rng.standard_normal(), z + sz * rng.standard_normal()
            u = u + shape_std * rng.standard_normal(u.size)
            u = u / np.linalg.norm(u)
        if not damping:
            z, sz = np.nan, np.nan
        out.append(MeasuredMode(float(f), sf, float(z), sz, u if shapes else None, shape_std if shapes else np.nan))
    return ModalData(tuple(out), ("synthetic",))


def test_sensitivities_are_the_exact_derivatives_of_the_damped_modes(model: RigidBodyModel) -> None:
    pset = parameter_set(model.facility, MASS_SPEC)
    theta = truth_theta(pset, np.random.default_rng(3), 12_000.0)
    mm = model_modes(RigidBodyModel.from_facility(pset.apply(theta)))
    sens = sensitivities(mm, matrix_derivatives(pset, theta))
    for j in range(len(pset)):
        h = np.zeros(len(pset))
        h[j] = 1e-4 * pset.prior_std[j]
        a = model_modes(RigidBodyModel.from_facility(pset.apply(theta + h)))
        b = model_modes(RigidBodyModel.from_facility(pset.apply(theta - h)))
        df = (a.frequency_hz - b.frequency_hz) / (2 * h[j])
        dz = (a.damping_ratio - b.damping_ratio) / (2 * h[j])
        sign = np.sign(np.sum(a.shapes * mm.shapes, axis=1))[:, None]
        du = (a.shapes * sign - b.shapes * np.sign(np.sum(b.shapes * mm.shapes, axis=1))[:, None]) / (2 * h[j])
        assert np.allclose(sens.frequency[:, j], df, rtol=1e-5, atol=1e-9 * np.abs(df).max())
        assert np.allclose(sens.damping[:, j], dz, rtol=1e-4, atol=1e-6 * max(np.abs(dz).max(), 1e-12))
        assert np.allclose(sens.shape[:, :, j], du, rtol=1e-4, atol=1e-5 * max(np.abs(du).max(), 1e-12))


def test_undamped_limit_matches_the_models_closed_form_stiffness_sensitivities(model: RigidBodyModel) -> None:
    """Without damping, ∂f/∂(ln k) of one support is k·φᵀ∂Kφ/(8π²f) (RigidBodyModel.stiffness_sensitivities)."""
    from dataclasses import replace

    fac = model.facility.with_supports([replace(s, damping=np.zeros(3)) for s in model.facility.supports])
    undamped = RigidBodyModel.from_facility(fac)
    pset = parameter_set(fac, {"parameters": [{"stiffness": ["S07"], "axes": ["x", "y", "z"]}]})
    sens = sensitivities(model_modes(undamped), matrix_derivatives(pset, pset.design))
    closed = undamped.stiffness_sensitivities()[:, fac.support_names.index("S07"), :] * fac.support("S07").stiffness
    assert np.allclose(sens.frequency, closed, rtol=1e-6, atol=1e-12)


def test_exact_data_recover_a_known_as_built_state(model: RigidBodyModel) -> None:
    pset = parameter_set(model.facility, MASS_SPEC)
    theta = truth_theta(pset, np.random.default_rng(7), 15_000.0)
    truth = RigidBodyModel.from_facility(pset.apply(theta))
    cal = calibrate(pset, measured(truth))
    got = np.array([e.theta for e in cal.parameters])
    factors = [i for i, p in enumerate(pset.parameters) if p.is_factor and p.kind == "stiffness"]
    assert np.allclose(got[factors], theta[factors], atol=0.01)  # the prior pulls a little toward the design
    assert cal.parameters[pset.names.index("unlisted mass")].value == pytest.approx(15_000.0, rel=0.1)
    f_cal = model_modes(RigidBodyModel.from_facility(cal.facility)).frequency_hz
    assert np.allclose(f_cal, model_modes(truth).frequency_hz, rtol=1e-3)
    assert cal.birge < 1.0 < cal.chi2_design / cal.dof


def test_intervals_hold_the_truth_at_their_stated_rate(model: RigidBodyModel) -> None:
    """Noisy synthetic data at the stated σ: the 95 % intervals of the stiffness factors hold the truth in about
    95 % of cases (binomial range for 10 x 6 intervals)."""
    pset = parameter_set(model.facility)
    rng = np.random.default_rng(11)
    hits = []
    for _ in range(10):
        theta = truth_theta(pset, rng)
        cal = calibrate(pset, measured(RigidBodyModel.from_facility(pset.apply(theta)), rng))
        for i, (p, e) in enumerate(zip(pset.parameters, cal.parameters, strict=True)):
            if p.kind == "stiffness":
                hits.append(e.interval[0] <= p.value(theta[i]) <= e.interval[1])
    assert 0.85 <= np.mean(hits) <= 1.0


def test_frequencies_alone_cannot_split_a_symmetric_blocks_quadrants(model: RigidBodyModel) -> None:
    """The reference block is symmetric: an antisymmetric vertical-stiffness change moves no frequency at first
    order, so with frequencies only the quadrant factors are reported as inseparable and prior-bound."""
    pset = parameter_set(model.facility)
    cal = calibrate(pset, measured(model, shapes=False, damping=False))
    text = "\n".join(cal.warnings)
    assert "cannot tell apart" in text and "kz[" in text
    assert "determined by the prior" in text and "cxyz[all]" in text
    assert cal.parameters[0].data_share > 0.9  # kx[all] is fixed by the surge frequency


def test_nothing_identifiable_is_refused(model: RigidBodyModel) -> None:
    pset = parameter_set(model.facility, {"parameters": [{"damping": "all"}]})
    with pytest.raises(CalibrationError, match="determine none of the parameters"):
        calibrate(pset, measured(model, shapes=False, damping=False))


def test_modes_of_another_facility_are_refused(model: RigidBodyModel) -> None:
    other = ModalData(tuple(MeasuredMode(f, 0.01 * f) for f in (4.1, 5.0, 5.5, 7.2, 8.0, 9.3)), ("other",))
    with pytest.raises(CalibrationError, match="resemble a mode of the design model"):
        calibrate(parameter_set(model.facility), other)


def test_few_modes_give_a_partial_fit_with_warnings(model: RigidBodyModel) -> None:
    data = measured(model)
    cal = calibrate(parameter_set(model.facility), ModalData(data.modes[3:5], ("two modes",)))
    assert len(cal.residuals) == 2
    # The file says which modes it could not fit and how well it still knows them: each unmeasured mode with its
    # calibrated frequency and the 95 % interval the fit's covariance gives it (the truth, here the design itself,
    # inside it).
    line = next(w for w in cal.warnings if w.startswith("not measured, so not fitted"))
    fitted = model_modes(RigidBodyModel.from_facility(cal.facility)).frequency_hz
    truth = model_modes(model).frequency_hz
    for i in (0, 1, 2, 5):
        pct = 100 * 1.96 * cal.frequency_std_hz[i] / fitted[i]
        assert f"{i + 1} (" in line and f"{fitted[i]:.4f} Hz ± {pct:.2f} % (95 %)" in line
        assert abs(fitted[i] - truth[i]) <= 1.96 * cal.frequency_std_hz[i] + 1e-9 * truth[i]
    with pytest.raises(CalibrationError, match="no measured mode"):
        calibrate(parameter_set(model.facility), ModalData((), ("nothing",)))


def test_an_unlisted_mass_the_data_put_below_zero_is_left_out(model: RigidBodyModel) -> None:
    pset = parameter_set(model.facility, MASS_SPEC)
    cal = calibrate(pset, measured(model, np.random.default_rng(1)))  # the design's modes: no mass to find
    assert "unlisted mass" not in [e.name for e in cal.parameters]
    assert any("no unlisted mass found" in w for w in cal.warnings)
    assert "unlisted_mass" not in [b.name for b in cal.facility.bodies]


def test_an_unlisted_mass_above_zero_but_not_significant_is_kept_and_said_so(model: RigidBodyModel) -> None:
    """Leaving it out would bias the stiffness factors; the warning says plainly that it is no finding. The
    design block has no unlisted mass, so noise puts the fit above zero but not significantly in some seeds
    (which ones depends on rounding): every such seed keeps it and says so."""
    pset = parameter_set(model.facility, MASS_SPEC)
    kept = 0
    for seed in range(2, 8):
        cal = calibrate(pset, measured(model, np.random.default_rng(seed)))
        masses = [e for e in cal.parameters if e.kind == "unlisted_mass"]
        if not masses or not masses[0].value > 0 >= masses[0].interval[0]:
            continue
        kept += 1
        assert any("is not significant" in w and "kept at its best estimate" in w for w in cal.warnings)
        assert "unlisted_mass" in [b.name for b in cal.facility.bodies]
        if kept == 2:
            break
    assert kept >= 1


@pytest.mark.parametrize(("spec", "message"), [
    ({"parameters": [{"stiffness": ["S99"]}]}, "no support named 'S99'"),
    ({"parameters": [{"stiffness": "all", "axis": ["z"]}]}, "unknown key 'axis'"),
    ({"parameters": [{"stiffness": "all"}, {"stiffness": ["S01"], "axes": ["z"]}]}, "both change S01's stiffness"),
    ({"parameters": [{"stiffness": "all", "axes": ["xw"]}]}, "axis 'xw'"),
    ({"parameters": [{"body": "hull"}]}, "no body named 'hull'"),
    ({"parameters": []}, "non-empty list"),
    ({"parameters": [{"stiffness": "all", "tolerance": -1}]}, "must be positive"),
])
def test_bad_parameter_specs_name_the_entry(model: RigidBodyModel, spec: dict, message: str) -> None:
    with pytest.raises(ParameterSpecError, match=message) as info:
        parameter_set(model.facility, spec, source="spec.yaml")
    assert str(info.value).startswith("spec.yaml") and "\n" not in str(info.value)
    assert isinstance(info.value, ConfigError)


def test_parameter_groups(model: RigidBodyModel) -> None:
    names = parameter_set(model.facility, {"parameters": [{"stiffness": "lines", "axes": ["z"]},
                                                          {"stiffness": "sides", "axes": ["xy"]}]}).names
    assert len([n for n in names if n.startswith("kz[x=")]) == 10  # the paper's 10 lines of 2
    assert "kxy[+y]" in names and "kxy[-y]" in names
    pset = parameter_set(model.facility, {"parameters": [{"body": "shaker", "properties": ["mass", "center"]}]})
    fac = pset.apply(np.array([np.log(1.1), 0.0, 0.0, 0.5]))
    shaker = next(b for b in fac.bodies if b.name == "shaker")
    assert shaker.mass == pytest.approx(44_000.0) and shaker.center[2] == pytest.approx(5.5)


def test_windows_reporting_a_small_sigma_do_not_pull_the_pooled_frequency(model: RigidBodyModel) -> None:
    """At 12-20 % damping SSI's reported σ follows its damping estimate, so a window reading high also reports a
    small σ; inverse-variance weights then biased the pooled frequency by +1 % (bench_calibrate, rotated_sensors
    s201). No window counts more than a typical one: the bias stays below half of that."""
    f0 = np.array([m.frequency_hz for m in model.damped_modes()])
    bias = []
    for seed in range(5):
        windows = synthetic_windows(model, 300.0 * np.arange(2, 13), np.random.default_rng(seed),
                                    frequency_std_pct=1.0, p_missing=0.0)
        windows = [replace(w, modes=tuple(replace(m, frequency_std_hz=m.frequency_std_hz * float(
            np.exp(-1.5 * (m.frequency_hz / f0[i] - 1) / 0.01))) for i, m in enumerate(w.modes))) for w in windows]
        pooled = pool_windows(model, windows, 0.5)
        bias += [m.frequency_hz / f - 1 for m, f in zip(pooled.modes, f0, strict=True)]
    assert float(np.mean(bias)) * 100 < 0.6  # inverse-variance weights: 1.2 %


def test_each_calibrated_frequency_comes_with_its_sigma_and_it_holds_the_truth(model: RigidBodyModel) -> None:
    """The fit's σ per mode (what the monitor then trusts the model to) is the one `frequency_std_hz` gives,
    printed with each mode, and the truth lies within 3 of it."""
    truth = model_modes(model).frequency_hz
    cal = calibrate(parameter_set(model.facility), measured(model, np.random.default_rng(7)))
    fitted = model_modes(RigidBodyModel.from_facility(cal.facility)).frequency_hz
    for r in cal.residuals:
        i = int(np.argmin(np.abs(fitted - r.calibrated_hz)))
        assert r.calibrated_std_hz == pytest.approx(cal.frequency_std_hz[i]) and r.calibrated_std_hz > 0
        assert abs(r.calibrated_hz - truth[i]) < 3 * r.calibrated_std_hz
        assert r.to_dict()["calibrated_std_hz"] == pytest.approx(r.calibrated_std_hz)
