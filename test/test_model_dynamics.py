"""Damped modes, stiffness sensitivities, frequency responses and the frequency limit (Eq. 11)."""

from dataclasses import replace

import numpy as np
import pytest
from model_builders import TWO_PI, block_mapping, facility_of, frequencies, model_of, reference_mapping
from scipy.signal import argrelmax

from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.model.rigid_body import RigidBodyModel, complex_to_real

M = 8000.0


def _reference() -> RigidBodyModel:
    return model_of(reference_mapping())


def _scaled_damping(model: RigidBodyModel, factor: float) -> RigidBodyModel:
    f = model.facility
    return RigidBodyModel.from_facility(f.with_supports([replace(s, damping=s.damping * factor)
                                                         for s in f.supports]))


def test_damped_modes_tend_to_undamped_as_damping_vanishes():
    ref = _reference()
    undamped = ref.undamped_modes()
    zeta_full = np.array([m.damping_ratio for m in ref.damped_modes()])
    assert np.all(zeta_full > 0.01)
    previous = np.inf
    for eps in (1e-1, 1e-2, 1e-3, 1e-5):
        damped = _scaled_damping(ref, eps).damped_modes()
        assert len(damped) == 6
        err = np.max(np.abs(np.array([m.frequency_hz for m in damped]) / frequencies(ref) - 1))
        assert err < previous
        previous = err
        # light damping: ζ scales with the damping (C ∝ ε)
        np.testing.assert_allclose([m.damping_ratio / eps for m in damped], zeta_full, rtol=0.05 + 10 * eps)
        mac = mac_matrix([m.shape for m in damped], [m.shape for m in undamped], ref.M)
        assert np.min(np.diag(mac)) > 1 - 10 * eps
    assert previous < 1e-9


def test_heave_of_a_symmetric_block_is_a_damped_one_dof_oscillator():
    kz, zeta = 1.0e5, 0.2
    cz = zeta * 2 * np.sqrt(4 * kz * M) / 4  # ζ = Σc / (2 √(Σk M))
    model = model_of(block_mapping(stiffness=(2.0e5, 1.5e5, kz), damping=(0.0, 0.0, cz)))
    heave = [m for m in model.damped_modes() if m.label == "heave"]
    assert len(heave) == 1
    fn = np.sqrt(4 * kz / M) / TWO_PI
    assert heave[0].frequency_hz == pytest.approx(fn, rel=1e-12)
    assert heave[0].damping_ratio == pytest.approx(zeta, rel=1e-12)
    assert heave[0].damped_frequency_hz == pytest.approx(fn * np.sqrt(1 - zeta**2), rel=1e-12)
    np.testing.assert_allclose(np.abs(heave[0].shape[[0, 1, 3, 4, 5]]), 0, atol=1e-12)


def test_over_damped_motion_is_not_reported_as_a_mode():
    kz = 1.0e5
    cz = 3.0 * 2 * np.sqrt(4 * kz * M) / 4  # ζ = 3 on heave
    modes = model_of(block_mapping(stiffness=(2.0e5, 1.5e5, kz), damping=(0.0, 0.0, cz))).damped_modes()
    assert "heave" not in {m.label for m in modes}
    assert [m.index for m in modes] == list(range(1, len(modes) + 1))


def test_complex_to_real_recovers_a_real_shape_whatever_its_complex_scale():
    rng = np.random.default_rng(3)
    phi = rng.normal(size=6)
    for scale in (1.0, 1j, -0.3 + 2.0j, np.exp(2.5j)):
        out = complex_to_real(scale * phi)
        assert abs(out @ phi) / (np.linalg.norm(out) * np.linalg.norm(phi)) == pytest.approx(1.0, abs=1e-12)
        assert np.linalg.norm(out) == pytest.approx(abs(scale) * np.linalg.norm(phi), rel=1e-12)


def test_stiffness_sensitivities_match_central_differences():
    ref = _reference()
    analytic = ref.stiffness_sensitivities()
    supports = ref.facility.supports
    fd = np.zeros_like(analytic)
    h = 1e-4
    for n, s in enumerate(supports):
        for a in range(3):
            step = np.zeros(3)
            step[a] = h * s.stiffness[a]
            up = [replace(t, stiffness=t.stiffness + step) if i == n else t for i, t in enumerate(supports)]
            down = [replace(t, stiffness=t.stiffness - step) if i == n else t for i, t in enumerate(supports)]
            f_up = frequencies(RigidBodyModel.from_facility(ref.facility.with_supports(up)))
            f_down = frequencies(RigidBodyModel.from_facility(ref.facility.with_supports(down)))
            fd[:, n, a] = (f_up - f_down) / (2 * step[a])
    scale = np.abs(analytic).max(axis=(1, 2))[:, None, None]  # per mode
    assert np.max(np.abs(analytic - fd) / scale) < 1e-5


def test_relative_sensitivities_sum_to_one_half_per_mode():
    # f ∝ √k when every stiffness scales together, so Σ (k/f) ∂f/∂k = 1/2 for every mode
    for model in (_reference(), model_of(block_mapping(z0=-0.6))):
        np.testing.assert_allclose(model.relative_sensitivities().sum(axis=(1, 2)), 0.5, rtol=1e-10)


def test_accelerance_peaks_at_the_damped_modes():
    k = np.array([5.0e5, 0.8e5, 1.0e5])
    beta = 1.0e-3  # stiffness-proportional damping: ζ = β ω / 2 ≈ 0.3-0.9 %
    model = model_of(block_mapping(stiffness=tuple(k), damping=tuple(beta * k), z0=-0.5))
    modes = model.damped_modes()
    fn = np.array([m.frequency_hz for m in modes])
    assert np.all(np.diff(fn) / fn[1:] > 0.15)  # well separated, so each gives its own peak
    grid = np.arange(0.5, 3.5, 2e-4)
    frf = model.accelerance(grid, force_point=[1.5, 0.7, 0.4], response_point=[-1.2, 0.5, 0.5])
    power = np.sum(np.abs(frf.response) ** 2, axis=(1, 2))
    peaks = grid[argrelmax(power)[0]]
    assert len(peaks) == 6
    np.testing.assert_allclose(peaks, fn, rtol=2e-3)


def test_ground_transmissibility_is_one_at_dc_and_falls_40_db_per_decade():
    ref = _reference()
    point = [0.0, 3.25, 4.0]  # on the block top, 1 m out from the flange edge line
    low = ref.ground_transmissibility(np.array([1e-4]), point).response[0]
    np.testing.assert_allclose(low, np.eye(3), atol=1e-6)
    undamped = _scaled_damping(ref, 0.0)
    db = undamped.ground_transmissibility(np.array([20.0, 200.0]), point).magnitude_db()
    for axis in range(3):
        assert db[1, axis, axis] - db[0, axis, axis] == pytest.approx(-40.0, abs=0.5)
    # with the dampers the decay at high frequency flattens towards −20 dB/decade, never steeper than −40
    damped = ref.ground_transmissibility(np.array([20.0, 200.0]), point).magnitude_db()
    slope = damped[1, 2, 2] - damped[0, 2, 2]
    assert -40.0 < slope < -20.0
    # isolation well beyond the test band's lower edge (5 Hz): below −20 dB
    assert ref.ground_transmissibility(np.array([10.0]), point).magnitude_db()[0, 2, 2] < -20.0


def test_force_into_foundation_is_the_applied_force_at_dc():
    ref = _reference()
    resp = ref.force_transmissibility(np.array([1e-4, 50.0]), [0.0, 0.0, 4.5]).response
    np.testing.assert_allclose(resp[0], np.eye(3), atol=1e-6)
    assert np.all(np.abs(np.diag(resp[1])) < 0.05)


def test_frequency_limit_check():
    ref = _reference()
    ok, top = ref.frequency_limit_ok()
    assert ok and top == pytest.approx(frequencies(ref).max())
    stiff = ref.facility.with_supports([replace(s, stiffness=4 * s.stiffness) for s in ref.facility.supports])
    ok4, top4 = RigidBodyModel.from_facility(stiff).frequency_limit_ok()
    assert not ok4 and top4 == pytest.approx(2 * top)
    low_limit = replace(ref.facility, requirements=replace(ref.facility.requirements, max_frequency_hz=2.0))
    assert RigidBodyModel.from_facility(low_limit).frequency_limit_ok() == (False, pytest.approx(top))


def test_model_without_sensors_still_builds_in_code():
    mapping = block_mapping()
    model = RigidBodyModel.from_facility(replace(facility_of(mapping), sensors=()))
    assert model.sensor_map().shape == (0, 6)
