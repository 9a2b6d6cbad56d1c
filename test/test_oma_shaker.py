"""Identification while the shaker runs (operational excitation): known-truth simulations of the reference facility
with a random test and sine dwells above the rigid-body band, and a sine inside it reported as a harmonic."""

import numpy as np
import pytest

from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.oma.pipeline import ModalPipeline
from isolation_monitor.core.sim.excitation import Excitation, Shaker
from isolation_monitor.core.sim.simulate import Simulator, simulate


def assert_all_six(model, result, truth):
    """The tolerances of the ambient known-truth test (test_oma_pipeline)."""
    h = model.sensor_map()
    assert len(result.modes) == 6, [round(m.frequency_hz, 3) for m in result.modes]
    for m in truth:
        near = [md for md in result.modes if abs(md.frequency_hz / m.frequency_hz - 1) < 0.015]
        assert near, f"mode {m.label} at {m.frequency_hz:.3f} Hz not found"
        md = max(near, key=lambda x: mac_matrix((h @ x.shape)[None], (h @ m.shape)[None])[0, 0])
        assert abs(md.damping_ratio / m.damping_ratio - 1) < 0.6, m.label
        assert mac_matrix((h @ md.shape)[None], (h @ m.shape)[None])[0, 0] > (0.7 if m.label in ("surge", "sway")
                                                                         else 0.95), m.label


@pytest.mark.parametrize("fs, seed", [(25.0, 1), (200.0, 5)])
def test_random_shaker_test_above_the_band_leaves_all_six_modes(model, fs, seed):
    """5 kN/√Hz over 5-2000 Hz puts 40-60 dB more response above the band than the modes have in it."""
    exc = Excitation(shaker=Shaker(kind="random", force_asd=5000.0))
    rec = simulate(model, 600.0, fs, excitation=exc, seed=seed)
    result = ModalPipeline(model, fs).identify(rec.t, rec.data)
    assert_all_six(model, result, rec.truth)
    assert result.harmonics_hz == ()


@pytest.mark.parametrize("frequency_hz", [5.0, 10.0])
def test_sine_dwell_above_the_band_leaves_all_six_modes(model, frequency_hz):
    exc = Excitation(shaker=Shaker(kind="sine", frequency_hz=frequency_hz, amplitude_n=1.0e5))
    rec = simulate(model, 600.0, 200.0, excitation=exc, seed=6)
    result = ModalPipeline(model, 200.0).identify(rec.t, rec.data)
    assert_all_six(model, result, rec.truth)


def test_sine_inside_the_band_is_a_harmonic_not_a_mode(model):
    exc = Excitation(shaker=Shaker(kind="sine", frequency_hz=2.8, amplitude_n=500.0))
    rec = simulate(model, 600.0, 25.0, excitation=exc, seed=7)
    result = ModalPipeline(model, 25.0).identify(rec.t, rec.data)
    assert any(abs(h - 2.8) < 0.01 for h in result.harmonics_hz)
    assert all(abs(m.frequency_hz - 2.8) > 0.05 for m in result.modes)
    assert_all_six(model, result, rec.truth)


def test_random_shaker_force_rolls_off_steeply_below_its_band(model):
    """Like a controller's drive: at the modes the 5 Hz test adds less than 1 % to the ambient response power,
    while at 10 Hz it dominates."""
    f = np.array([1.25, 1.40, 2.19, 10.0])
    shaker = Simulator(model, 25.0, excitation=Excitation(shaker=Shaker(kind="random", force_asd=5000.0)))
    ambient = Simulator(model, 25.0)
    ratio = np.real(np.einsum("fii->f", shaker.output_psd(f)) / np.einsum("fii->f", ambient.output_psd(f)))
    assert np.all(ratio[:3] < 1.01) and ratio[3] > 1e3
