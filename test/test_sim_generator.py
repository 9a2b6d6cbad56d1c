"""The facility generator: valid, physical facilities in the stated ranges; classes hit their targets; seeded."""

import numpy as np
import pytest
import yaml

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.generator import (
    KINDS,
    MIN_MODAL_SNR_DB,
    SAMPLE_RATES_HZ,
    closest_spacing,
    generate_facilities,
    generate_facility,
)
from isolation_monitor.io.config import load_facility


@pytest.fixture(scope="module")
def drawn():
    """30 facilities with the class drawn from the seed (what benchmarks use)."""
    return generate_facilities(30, first_seed=500)


def test_drawn_facilities_lie_in_the_stated_ranges(drawn):
    kinds = set()
    for g in drawn:
        f, m = g.facility, g.model
        kinds.add(g.kind)
        assert 50e3 <= m.mass_properties.mass <= 1000e3
        assert 4 <= len(f.supports) <= 40 and 3 <= len(f.sensors) <= 8
        assert g.fs in SAMPLE_RATES_HZ
        modes = g.truth
        assert len(modes) == 6
        z = np.array([md.damping_ratio for md in modes])
        assert z.min() >= 0.005 and z.max() <= 0.22
        top = max(md.frequency_hz for md in modes)
        assert top < f.requirements.max_frequency_hz and g.fs >= 5 * top
        assert g.min_snr_db >= MIN_MODAL_SNR_DB - 1e-6
        assert g.closest_spacing_pct == pytest.approx(100 * closest_spacing([md.frequency_hz for md in modes]))
    assert len(kinds) >= 4
    # irregular, physical blocks: products of inertia, rotated supports and sensors, separate dampers somewhere
    inertia = np.array([g.model.mass_properties.inertia for g in drawn])
    assert np.max(np.abs(inertia[:, 0, 1]) / inertia[:, 0, 0]) > 0.02
    assert any(not np.allclose(s.rotation, np.eye(3)) for g in drawn for s in g.facility.supports)
    assert any(not np.allclose(s.rotation, np.eye(3)) for g in drawn for s in g.facility.sensors)
    assert any(np.all(s.stiffness == 0) and np.any(s.damping > 0) for g in drawn for s in g.facility.supports)
    assert min(len(g.facility.sensors) for g in drawn) == 3


def test_damping_is_not_proportional(drawn):
    """Dampers placed apart from the springs: C is no combination of M and K, so C M⁻¹ K ≠ K M⁻¹ C."""
    skew = []
    for g in drawn:
        m = g.model
        minv = np.linalg.inv(m.M)
        skew.append(np.linalg.norm(m.C @ minv @ m.K - m.K @ minv @ m.C) / np.linalg.norm(m.C @ minv @ m.K))
    assert np.median(skew) > 0.05


@pytest.mark.parametrize("kind", KINDS)
def test_each_class_hits_its_targets(kind):
    for seed in (1, 2):
        g = generate_facility(seed, kind)
        assert g.kind == kind and g.facility.name == f"generated-{kind.replace('_', '-')}-{seed}"
        z = np.array([m.damping_ratio for m in g.truth])
        f = np.array([m.frequency_hz for m in g.truth])
        if kind == "heavy_damping":
            assert z.min() >= 0.08 and 0.11 <= np.median(z) <= 0.19
        if kind in ("close_pair", "close_damped"):
            lo, hi, z_lo, z_hi = (0.3, 1.0, 0.014, 0.056) if kind == "close_pair" else (1.5, 3.0, 0.035, 0.112)
            assert lo * 0.99 <= g.closest_spacing_pct <= hi * 1.01
            i = int(np.argmin(np.diff(f) / f[:-1]))
            assert z_lo <= z[i] <= z_hi and z_lo <= z[i + 1] <= z_hi
        if kind == "nonproportional":  # dampers at a few corner supports only: every mode 10-25 %, complex
            assert z.min() >= 0.10 and z.max() <= 0.25
            damped = [s for s in g.facility.supports if np.any(s.damping > 0)]
            assert 2 <= len(damped) <= 4 < len(g.facility.supports)
            assert max(m.complexity for m in g.truth) > 1e-3
        if kind == "near_pair":
            assert 0.99 <= g.closest_spacing_pct <= 3.03
            i = int(np.argmin(np.diff(f) / f[:-1]))
            assert 0.014 <= z[i] <= 0.07 and 0.014 <= z[i + 1] <= 0.07
        if kind == "three_sensors":
            assert len(g.facility.sensors) == 3
        if kind == "rotated_sensors":
            rots = [s.rotation for s in g.facility.sensors]
            assert all(not np.allclose(r, np.eye(3)) for r in rots)
            assert any(abs(r[2, 2]) < 0.2 for r in rots)  # a sensor on a side face: its z lies horizontal


def test_complexity_is_zero_for_proportional_damping_only():
    """The damped modes' complexity index: 0 when C is a combination of M and K (real modes), and clearly above
    it with dampers at the corners only; the state-space modes keep their complex shapes."""
    g = generate_facility(1, "nonproportional")
    m = g.model
    proportional = RigidBodyModel(m.facility, m.mass_properties, m.M, m.K, 0.01 * m.K + 0.2 * m.M)
    assert max(md.complexity for md in proportional.damped_modes()) < 1e-9
    assert max(md.complexity for md in m.damped_modes()) > 1e-3
    assert all(md.complex_shape is not None and np.iscomplexobj(md.complex_shape) for md in m.damped_modes())


def test_drawn_classes_ignore_the_later_kinds():
    """A seed without a kind draws from the first six classes only, so adding a class never changes the
    facility an existing seed gives (other tests and benchmarks rely on them)."""
    assert {generate_facility(s).kind for s in range(40)} <= set(KINDS[:6])


def test_same_seed_same_facility_other_seed_other_facility():
    a, b, c = generate_facility(7, "close_pair"), generate_facility(7, "close_pair"), generate_facility(8, "close_pair")
    assert a.mapping == b.mapping and a.fs == b.fs and a.excitation == b.excitation and a.noise == b.noise
    assert a.mapping != c.mapping
    assert generate_facility(7).mapping == generate_facility(7).mapping


def test_mapping_is_a_facility_file(tmp_path):
    """What the generator validated is a facility file every command reads, giving the same model."""
    g = generate_facility(3, "heavy_damping")
    path = tmp_path / "facility.yaml"
    path.write_text(yaml.safe_dump(g.mapping, sort_keys=False))
    model = RigidBodyModel.from_facility(load_facility(path))
    np.testing.assert_allclose(model.K, g.model.K, rtol=1e-12)
    np.testing.assert_allclose(model.C, g.model.C, rtol=1e-12)
    np.testing.assert_allclose(model.M, g.model.M, rtol=1e-12)


def test_unknown_kind_is_a_config_error():
    with pytest.raises(ConfigError, match="kind must be one of"):
        generate_facility(0, "floppy")

