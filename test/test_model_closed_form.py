"""Closed-form checks of M, K and the undamped modes (Eqs. 2-10, 14) on a symmetric block."""

import numpy as np
import pytest
from model_builders import TWO_PI, block_mapping, facility_of, frequencies, model_of

from isolation_monitor.core.model.facility import Body
from isolation_monitor.core.model.rigid_body import (
    MassProperties,
    energy_fractions,
    mode_label,
    null_motions,
    rigid_map,
)

M, BOX = 8000.0, (4.0, 2.0, 1.0)
IXX, IYY, IZZ = (M / 12 * (BOX[1] ** 2 + BOX[2] ** 2), M / 12 * (BOX[0] ** 2 + BOX[2] ** 2),
                 M / 12 * (BOX[0] ** 2 + BOX[1] ** 2))
X0, Y0 = 1.8, 0.9


def harris_pair(k_t: float, kz: float, a_t: float, a_z: float, rho: float) -> tuple[float, float]:
    """Coupled translation-rocking pair of a block on 4 equal isolators (Harris' Shock and Vibration Handbook,
    ch. 'Vibration of a resiliently supported rigid body'), as (f_low, f_high) in Hz.

    (f/f_z)² = ½[(k_t/k_z)(1 + (a_z/ρ)²) + (a_t/ρ)²] ∓ ½√([...]² − 4 (k_t/k_z)(a_t/ρ)²), f_z the heave frequency.
    """
    fz = np.sqrt(4 * kz / M) / TWO_PI
    s = (k_t / kz) * (1 + (a_z / rho) ** 2) + (a_t / rho) ** 2
    root = np.sqrt(s * s - 4 * (k_t / kz) * (a_t / rho) ** 2)
    return fz * np.sqrt(0.5 * (s - root)), fz * np.sqrt(0.5 * (s + root))


@pytest.mark.parametrize("kx, ky", [(2.0e5, 2.0e5), (2.0e5, 1.5e5)])
def test_supports_at_cg_height_decouple_all_six_motions(kx, ky):
    kz = 1.0e5
    model = model_of(block_mapping(stiffness=(kx, ky, kz), z0=0.0))
    expected = {
        "heave": np.sqrt(4 * kz / M),
        "surge": np.sqrt(4 * kx / M),
        "sway": np.sqrt(4 * ky / M),
        "roll": np.sqrt(4 * kz * Y0**2 / IXX),
        "pitch": np.sqrt(4 * kz * X0**2 / IYY),
        "yaw": np.sqrt(4 * (kx * Y0**2 + ky * X0**2) / IZZ),  # = √(Σ k_h (x² + y²) / Izz) when kx = ky
    }
    np.testing.assert_allclose(frequencies(model), np.sort(list(expected.values())) / TWO_PI, rtol=1e-12)
    np.testing.assert_allclose(model.K, np.diag(np.diag(model.K)), atol=1e-6 * np.abs(model.K).max())
    if kx != ky:  # no repeated frequency, so every mode is one pure motion with its own name
        for mode in model.undamped_modes():
            assert mode.frequency_hz == pytest.approx(expected[mode.label] / TWO_PI, rel=1e-12)
            assert mode.energy.max() == pytest.approx(1.0, abs=1e-12)


def test_yaw_of_equal_horizontal_stiffness_matches_polar_formula():
    kh = 2.0e5
    model = model_of(block_mapping(stiffness=(kh, kh, 3.0e5)))
    yaw = [m for m in model.undamped_modes() if m.label == "yaw"]
    assert len(yaw) == 1
    assert yaw[0].frequency_hz == pytest.approx(np.sqrt(4 * kh * (X0**2 + Y0**2) / IZZ) / TWO_PI, rel=1e-12)


def test_supports_below_cg_give_harris_coupled_pairs():
    kx, ky, kz, z0 = 2.0e5, 1.5e5, 1.0e5, -0.8
    model = model_of(block_mapping(stiffness=(kx, ky, kz), z0=z0))
    pitch_pair = harris_pair(kx, kz, X0, z0, np.sqrt(IYY / M))
    roll_pair = harris_pair(ky, kz, Y0, z0, np.sqrt(IXX / M))
    heave = np.sqrt(4 * kz / M) / TWO_PI
    yaw = np.sqrt(4 * (kx * Y0**2 + ky * X0**2) / IZZ) / TWO_PI
    np.testing.assert_allclose(frequencies(model), np.sort([*pitch_pair, *roll_pair, heave, yaw]), rtol=1e-12)
    labels = {m.label for m in model.undamped_modes()}
    assert {"heave", "yaw"} <= labels
    coupled = [set(label.split("+")) for label in labels - {"heave", "yaw"}]
    assert sorted(map(sorted, coupled)) == [["pitch", "surge"]] * 2 + [["roll", "sway"]] * 2


def test_stiffness_matrix_matches_eq8_for_one_support():
    x, y, z, kx, ky, kz = 1.3, -0.7, 0.4, 3.0, 5.0, 7.0
    t = rigid_map(np.array([x, y, z]))
    eq8 = np.array([
        [kx, 0, 0, 0, z * kx, -y * kx],
        [0, ky, 0, -z * ky, 0, x * ky],
        [0, 0, kz, y * kz, -x * kz, 0],
        [0, -z * ky, y * kz, y * y * kz + z * z * ky, -x * y * kz, -x * z * ky],
        [z * kx, 0, -x * kz, -x * y * kz, x * x * kz + z * z * kx, -y * z * kx],
        [-y * kx, x * ky, 0, -x * z * ky, -y * z * kx, x * x * ky + y * y * kx],
    ])
    np.testing.assert_allclose(t.T @ np.diag([kx, ky, kz]) @ t, eq8, rtol=1e-14)
    # Eq. 2: a small rotation θ moves the point by θ × r
    theta = np.array([0.01, -0.02, 0.03])
    np.testing.assert_allclose(t @ np.r_[0, 0, 0, theta], np.cross(theta, [x, y, z]), rtol=1e-14)


def test_support_rotated_90_deg_about_z_equals_swapped_kx_ky():
    base = block_mapping(z0=-0.3)
    swapped = block_mapping(z0=-0.3)
    rotated = block_mapping(z0=-0.3)
    k = [3.1e5, 1.2e5, 0.9e5]
    swapped["supports"][1]["stiffness"] = [k[1], k[0], k[2]]
    rotated["supports"][1]["stiffness"] = k
    rotated["supports"][1]["orientation_deg"] = [0.0, 0.0, 90.0]
    base["supports"][1]["stiffness"] = k
    k_rot, k_swap, k_base = (model_of(m).K for m in (rotated, swapped, base))
    np.testing.assert_allclose(k_rot, k_swap, atol=1e-9 * np.abs(k_swap).max())
    assert not np.allclose(k_base, k_swap, atol=1e-3 * np.abs(k_swap).max())  # the rotation did matter


def test_parallel_axis_two_half_boxes_equal_one_box():
    one = MassProperties.from_bodies(facility_of(block_mapping()).bodies)
    half = M / 2 / 12 * np.diag([BOX[1] ** 2 + BOX[2] ** 2, 2.0**2 + BOX[2] ** 2, 2.0**2 + BOX[1] ** 2])
    two = MassProperties.from_bodies([Body("left", M / 2, np.array([-1.0, 0, 0]), half),
                                      Body("right", M / 2, np.array([1.0, 0, 0]), half)])
    assert two.mass == pytest.approx(one.mass)
    np.testing.assert_allclose(two.cg, one.cg, atol=1e-15)
    np.testing.assert_allclose(two.inertia, one.inertia, rtol=1e-13)
    np.testing.assert_allclose(one.inertia, np.diag([IXX, IYY, IZZ]), rtol=1e-13)


def test_parallel_axis_products_of_inertia_are_minus_sum_m_xz():
    m = 3.0
    bodies = [Body("a", m, np.array([1.0, 0.0, 1.0]), np.zeros((3, 3))),
              Body("b", m, np.array([-1.0, 0.0, -1.0]), np.zeros((3, 3))),
              Body("c", 2 * m, np.array([0.0, 2.0, 0.0]), np.zeros((3, 3)))]
    mp = MassProperties.from_bodies(bodies)
    np.testing.assert_allclose(mp.cg, [0.0, 1.0, 0.0])
    r = np.array([b.center for b in bodies]) - mp.cg
    w = np.array([b.mass for b in bodies])
    direct = sum(wi * (ri @ ri * np.eye(3) - np.outer(ri, ri)) for wi, ri in zip(w, r, strict=True))
    np.testing.assert_allclose(mp.inertia, direct, rtol=1e-14)
    assert mp.inertia[0, 2] == pytest.approx(-2 * m)  # −Σ m x z, the tensor convention of the issue


def test_box_orientation_rotates_its_inertia():
    plain = block_mapping(box=(2.0, 4.0, 1.0))
    turned = block_mapping(box=(4.0, 2.0, 1.0))
    turned["bodies"][0]["orientation_deg"] = [0.0, 0.0, 90.0]
    np.testing.assert_allclose(facility_of(turned).bodies[0].inertia, facility_of(plain).bodies[0].inertia,
                               atol=1e-9)


def test_energy_fractions_are_shares_even_with_products_of_inertia():
    j = np.array([[3.0, -1.2, 0.4], [-1.2, 2.5, -0.3], [0.4, -0.3, 4.0]])
    mass = np.zeros((6, 6))
    mass[:3, :3] = 10.0 * np.eye(3)
    mass[3:, 3:] = j
    rng = np.random.default_rng(7)
    for _ in range(20):
        phi = rng.normal(size=6)
        e = energy_fractions(phi, mass)
        assert np.all(e >= 0) and e.sum() == pytest.approx(1.0)
        total = phi @ mass @ phi
        assert e[:3].sum() == pytest.approx(10.0 * phi[:3] @ phi[:3] / total)  # translational share exact
        assert e[3:].sum() == pytest.approx(phi[3:] @ j @ phi[3:] / total)  # rotational share exact


def test_mode_label_names_dominant_motion_first():
    assert mode_label(np.array([0.3, 0, 0, 0, 0.7, 0])) == "pitch+surge"
    assert mode_label(np.array([0.05, 0, 0.9, 0, 0.05, 0])) == "heave"


def test_vertical_only_supports_leave_surge_sway_yaw_free():
    model_k = sum(rigid_map(np.array(p)).T @ np.diag([0, 0, 1e5]) @ rigid_map(np.array(p))
                  for p in [(1, 1, -0.5), (-1, 1, -0.5), (1, -1, -0.5), (-1, -1, -0.5)])
    assert sorted(null_motions(model_k)) == ["surge", "sway", "yaw"]
