"""Invariances: the file's origin and the orientation of the whole facility change no frequency."""

import numpy as np
import pytest
from model_builders import facility_of, frequencies, model_of, reference_mapping

from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.model.facility import rotation_from_rpy
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.model.validate import check_physics


def _shift(mapping: dict, offset: np.ndarray) -> dict:
    """Move the file's origin: translate every point of the mapping by `offset`."""
    for group, key in (("bodies", "center"), ("supports", "position"), ("sensors", "position")):
        for item in mapping[group]:
            item[key] = (np.asarray(item[key], float) + offset).tolist()
    return mapping


def test_moving_the_origin_changes_no_frequency_or_shape():
    ref = RigidBodyModel.from_facility(facility_of(reference_mapping()))
    moved = model_of(_shift(reference_mapping(), np.array([12.5, -40.0, 3.25])))
    np.testing.assert_allclose(frequencies(moved), frequencies(ref), rtol=1e-10)
    np.testing.assert_allclose(moved.mass_properties.cg - ref.mass_properties.cg, [12.5, -40.0, 3.25], atol=1e-9)
    for a, b in zip(ref.undamped_modes(), moved.undamped_modes(), strict=True):
        np.testing.assert_allclose(b.shape, a.shape, atol=1e-9 * np.abs(a.shape).max())
        assert b.label == a.label


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotating_the_whole_facility_changes_no_frequency(seed):
    rng = np.random.default_rng(seed)
    rot = rotation_from_rpy(*rng.uniform(-np.pi, np.pi, 3))
    ref_facility = facility_of(reference_mapping())
    turned = ref_facility.transformed(rot, rng.normal(scale=5.0, size=3))
    check_physics(turned)  # still a valid facility
    ref, model = RigidBodyModel.from_facility(ref_facility), RigidBodyModel.from_facility(turned)
    np.testing.assert_allclose(frequencies(model), frequencies(ref), rtol=1e-10)
    # the damped modes too (the damping matrix rotates with the supports)
    np.testing.assert_allclose([m.damping_ratio for m in model.damped_modes()],
                               [m.damping_ratio for m in ref.damped_modes()], rtol=1e-8)
    # each shape is the old one rotated: (u, θ) -> (R u, R θ)
    big = np.kron(np.eye(2), rot)
    for a, b in zip(ref.undamped_modes(), model.undamped_modes(), strict=True):
        assert mac_matrix([big @ a.shape], [b.shape], model.M)[0, 0] == pytest.approx(1.0, abs=1e-9)
        assert np.all(b.energy >= 0) and b.energy.sum() == pytest.approx(1.0)


def test_sensor_orientation_rotates_readings_not_the_model():
    mapping = reference_mapping()
    turned = reference_mapping()
    turned["sensors"][0]["orientation_deg"] = [0.0, 0.0, 90.0]  # A1 mounted with its x along facility y
    plain, rotated = model_of(mapping), model_of(turned)
    np.testing.assert_allclose(frequencies(rotated), frequencies(plain), rtol=1e-14)
    h0, h1 = plain.sensor_map(), rotated.sensor_map()
    np.testing.assert_allclose(h1[0], h0[1], atol=1e-12)  # its x reads facility +y
    np.testing.assert_allclose(h1[1], -h0[0], atol=1e-12)  # its y reads facility −x
    np.testing.assert_allclose(h1[3:], h0[3:], atol=1e-12)
