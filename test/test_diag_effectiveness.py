"""Isolation effectiveness: predicted transmissibility against closed forms, measured ratios on known signals."""

import numpy as np
import pytest

from isolation_monitor.core.errors import DataError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.effectiveness import predicted_isolation, shaker_point
from isolation_monitor.core.monitor.localise import Localiser
from isolation_monitor.core.oma.isolation import measured_isolation


def test_vertical_transmissibility_follows_the_single_dof_law_far_above_resonance(model):
    # Force at the CG along z excites only heave (nearly): T = |k + iωc| / |k − ω²m + iωc|.
    p = predicted_isolation(model, point=model.mass_properties.cg)
    f = p.frequency_hz
    k, c, m = model.K[2, 2], model.C[2, 2], model.mass_properties.mass
    w = 2 * np.pi * f
    sdof = 20 * np.log10(np.abs(k + 1j * w * c) / np.abs(k - w * w * m + 1j * w * c))
    assert np.allclose(p.transmissibility_db[:, 2], sdof, atol=0.3)


def test_reference_facility_misses_minus_20_db_just_above_5_hz(model):
    p = predicted_isolation(model)
    assert p.band_hz == (5.0, 2000.0)
    assert not p.meets_requirement and p.worst_frequency_hz == pytest.approx(5.0)
    assert 5.0 < p.met_above_hz < 8.0
    assert np.all(np.diff(p.transmissibility_db.max(axis=1)) < 0)  # falls monotonically above the modes
    assert shaker_point(model)[2] == pytest.approx(5.0)


def test_a_bridge_worsens_the_predicted_isolation(model):
    loc = Localiser(model, families=("bridge",))
    bridge = next(g[0] for g in loc.groups if g[0].name.startswith("+x end") and g[0].axis == "x")
    bridged = RigidBodyModel(model.facility, model.mass_properties, model.M, model.K + 0.2 * bridge.d_k, model.C)
    assert predicted_isolation(bridged).worst_db > predicted_isolation(model).worst_db + 1.0


def test_measured_ratio_of_a_scaled_copy_is_its_gain():
    rng = np.random.default_rng(0)
    block = rng.standard_normal((20000, 3))
    floor = 0.1 * block + 1e-6 * rng.standard_normal((20000, 3))
    m = measured_isolation(block, floor, fs=200.0)
    assert m.band_db == pytest.approx(-20.0, abs=0.05)
    assert np.allclose(m.ratio_db[(m.frequency_hz > 5) & (m.frequency_hz < 80)], -20.0, atol=0.1)


def test_measured_ratio_sees_a_low_pass_floor():
    rng = np.random.default_rng(1)
    fs = 200.0
    block = rng.standard_normal(40000)
    # Floor = block through a first-order low-pass at 2 Hz: about -20 dB at 20 Hz.
    a = np.exp(-2 * np.pi * 2.0 / fs)
    floor = np.zeros_like(block)
    for i in range(1, block.size):
        floor[i] = a * floor[i - 1] + (1 - a) * block[i]
    m = measured_isolation(block, floor, fs, band_hz=(18.0, 22.0))
    assert m.band_db == pytest.approx(20 * np.log10(2.0 / 20.0), abs=1.5)


@pytest.mark.parametrize("block, floor, fs, message", [
    (np.zeros((100, 3)), np.zeros((90, 3)), 200.0, "differ in length"),
    (np.full((1000, 1), np.nan), np.zeros((1000, 1)), 200.0, "NaN"),
    (np.zeros((1000, 1)), np.zeros((1000, 1)), -1.0, "positive"),
])
def test_bad_records_are_refused(block, floor, fs, message):
    with pytest.raises(DataError, match=message):
        measured_isolation(block, floor, fs)
