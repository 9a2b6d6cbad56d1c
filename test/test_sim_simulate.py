"""The simulator against closed-form results of the model: free decay, sine steady state, spectra, gravity."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.facility import rotation_from_rpy
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.excitation import AmbientLoad, Excitation, GroundMotion, Shaker
from isolation_monitor.core.sim.generator import generate_facility
from isolation_monitor.core.sim.simulate import SensorNoise, Simulator, simulate

QUIET = SensorNoise(asd=0.0, anti_alias=False)


def _dynamic(model: RigidBodyModel, data: np.ndarray) -> np.ndarray:
    g = np.concatenate([s.rotation.T @ [0.0, 0.0, model.facility.gravity] for s in model.facility.sensors])
    return data - g


@pytest.mark.parametrize("which", ["reference", "heavy non-proportional"])
def test_free_response_rings_at_damped_modes(model, which):
    """Started in one mode's state, every channel is one decaying sinusoid at that mode's f and ζ; also for a
    generated block with 8-22 % non-proportional damping, rotated sensors and products of inertia, whose
    complex modes (`damped_modes`) are the truth."""
    if which != "reference":
        model = generate_facility(4, "heavy_damping").model
    a, _ = model.state_matrices()
    lam, vec = np.linalg.eig(a)
    fs = 100.0
    for mode in model.damped_modes():
        i = int(np.argmin(np.abs(lam - (-mode.damping_ratio + 1j * np.sqrt(1 - mode.damping_ratio**2))
                                 * 2 * np.pi * mode.frequency_hz)))
        x0 = np.real(vec[:, i] / vec[np.argmax(np.abs(vec[:6, i])), i]) * 1e-4
        rec = simulate(model, 20.0, fs, excitation=Excitation.none(), noise=QUIET, settle_s=0.0, initial_state=x0)
        y = _dynamic(model, rec.data)
        ch = int(np.argmax(np.std(y, axis=0)))
        s = y[:, ch]
        # y[k+1] = a1 y[k] + a2 y[k-1] holds exactly for one sampled damped sinusoid.
        coef, *_ = np.linalg.lstsq(np.column_stack([s[1:-1], s[:-2]]), s[2:], rcond=None)
        mu = np.roots([1.0, -coef[0], -coef[1]])[0]
        lam_fit = np.log(mu) * fs
        f_fit = abs(lam_fit) / (2 * np.pi)
        z_fit = -lam_fit.real / abs(lam_fit)
        assert f_fit == pytest.approx(mode.frequency_hz, rel=1e-3)
        assert z_fit == pytest.approx(mode.damping_ratio, rel=1e-3)
        assert abs(s[0]) > 0 and np.std(s[-100:]) < np.std(s[:100])  # it really decays


def _sine_fit(t: np.ndarray, y: np.ndarray, f: float) -> np.ndarray:
    """Complex amplitude c (y ≈ Im(c e^{iωt})) per column, by least squares."""
    w = 2 * np.pi * f
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return coef[0] + 1j * coef[1]


@pytest.mark.parametrize("f", [0.8, 1.37, 1.9, 3.5])
def test_sine_ground_steady_state_matches_transmissibility(model, f):
    amp = np.array([1e-3, -5e-4, 8e-4])
    ex = Excitation.none()
    ex = dataclasses.replace(ex, ground=GroundMotion(asd=(0, 0, 0), sine_hz=f, sine_amplitude=tuple(amp)))
    rec = simulate(model, 30.0, 50.0, excitation=ex, noise=SensorNoise(asd=0.0), settle_s=150.0)
    y = _dynamic(model, rec.data)
    got = _sine_fit(rec.t, y, f)
    for k, sensor in enumerate(model.facility.sensors):
        frf = model.ground_transmissibility(np.array([f]), sensor.position).response[0]
        want = frf @ amp
        np.testing.assert_allclose(got[3 * k:3 * k + 3], want, rtol=0, atol=0.01 * np.abs(want).max())


@pytest.mark.parametrize(("f", "direction"), [(1.3, (0, 0, 1)), (2.0, (1, 0, 0)), (6.0, (0.6, 0.8, 0))])
def test_sine_force_steady_state_matches_receptance(model, f, direction):
    """Shaker sine at its position: sensor acceleration = −ω² S H Tᵀ d F with H = (K − ω²M + iωC)⁻¹."""
    sh = Shaker(kind="sine", frequency_hz=f, amplitude_n=2000.0, direction=direction)
    ex = dataclasses.replace(Excitation.none(), shaker=sh)
    sim = Simulator(model, 50.0, excitation=ex, noise=SensorNoise(asd=0.0), settle_s=150.0)
    chunks = list(sim.chunks(30.0, 7.0))
    t = np.concatenate([c.t for c in chunks])
    y = _dynamic(model, np.concatenate([c.data for c in chunks]))
    got = _sine_fit(t, y, f)
    w = 2 * np.pi * f
    h = np.linalg.inv(model.K - w * w * model.M + 1j * w * model.C)
    point = next(b.center for b in model.facility.bodies if b.name == "shaker")
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    want = -w * w * model.sensor_map() @ h @ model.point_map(point).T @ d * 2000.0
    np.testing.assert_allclose(got, want, rtol=0, atol=0.01 * np.abs(want).max())


def _band_power(f: np.ndarray, p: np.ndarray, lo: float, hi: float) -> np.ndarray:
    sel = (f >= lo) & (f < hi)
    return scipy.integrate.trapezoid(p[sel], f[sel], axis=0)


@pytest.mark.parametrize("white", [False, True])
def test_output_psd_matches_prediction(model, white):
    fs = 40.0
    ex = Excitation()
    if white:
        ex = Excitation(ground=GroundMotion(band_hz=None), ambient=AmbientLoad(band_hz=None))
    sim = Simulator(model, fs, excitation=ex, seed=3)
    data = np.concatenate([c.data for c in sim.chunks(1800.0, 60.0)])
    f, pxx = scipy.signal.welch(data, fs=fs, nperseg=4096, axis=0)
    fp = np.linspace(0.0, 20.0, 20001)
    pred = np.real(np.einsum("fii->fi", sim.output_psd(fp)))
    # Band powers around the modes scatter by about 6 % (1 σ) for 30 min of data; the broad bands far less.
    for lo, hi, tol in [(1.0, 1.32, 0.18), (1.32, 1.6, 0.18), (1.6, 2.05, 0.18), (2.05, 2.6, 0.18),
                        (2.6, 8.0, 0.05), (8.0, 15.0, 0.05)]:
        got = _band_power(f, pxx, lo, hi)
        want = _band_power(fp, pred, lo, hi)
        np.testing.assert_allclose(got, want, rtol=tol, err_msg=f"band {lo}-{hi} Hz")


def test_sensor_noise_floor_level(model):
    noise = SensorNoise(asd=3e-6)
    sim = Simulator(model, 200.0, excitation=Excitation.none(), noise=noise, settle_s=0.0, seed=5)
    data = np.concatenate([c.data for c in sim.chunks(200.0, 50.0)])
    f, pxx = scipy.signal.welch(data, fs=200.0, nperseg=1024, axis=0)
    band = (f > 1) & (f < 70)
    np.testing.assert_allclose(pxx[band].mean(axis=0), noise.asd**2, rtol=0.03)


def test_gravity_on_z_only_for_level_sensor(model):
    rec = simulate(model, 5.0, 100.0, excitation=Excitation.none(), noise=SensorNoise(asd=0.0))
    g = model.facility.gravity
    np.testing.assert_array_equal(rec.data[:, 2::3], g)
    np.testing.assert_array_equal(rec.data[:, 0::3], 0.0)
    np.testing.assert_array_equal(rec.data[:, 1::3], 0.0)


def test_gravity_of_rotated_sensor(model):
    fac = model.facility
    rot = rotation_from_rpy(0.3, -0.2, 1.1)
    sensors = (dataclasses.replace(fac.sensors[0], rotation=rot), *fac.sensors[1:])
    m2 = RigidBodyModel.from_facility(dataclasses.replace(fac, sensors=sensors))
    rec = simulate(m2, 2.0, 50.0, excitation=Excitation.none(), noise=SensorNoise(asd=0.0))
    np.testing.assert_allclose(rec.data[0, :3], rot.T @ [0, 0, fac.gravity], atol=1e-12)
    assert np.linalg.norm(rec.data[0, :3]) == pytest.approx(fac.gravity)


def test_chunk_size_does_not_change_results(model):
    ex = Excitation(shaker=Shaker(kind="random", force_asd=50.0))
    runs = []
    for chunk in (0.37, 7.0, 30.0):
        sim = Simulator(model, 100.0, excitation=ex, seed=11)
        runs.append(np.concatenate([c.data for c in sim.chunks(30.0, chunk)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])
    sim = Simulator(model, 100.0, excitation=ex, seed=11)
    steps = np.concatenate([sim.step(n).data for n in (1, 0, 250, 3, 2746)])
    np.testing.assert_array_equal(steps, runs[0])


def test_default_ambient_excites_all_six_modes(model):
    """Every mode stands out of the noise floor in the modal coordinates of the default ambient response."""
    sim = Simulator(model, 20.0, seed=2)
    data = np.concatenate([c.data for c in sim.chunks(1200.0, 100.0)])
    dyn = data - data.mean(axis=0)
    rms = np.sqrt(np.mean(dyn**2))
    assert 1e-4 < rms < 1e-3
    q = np.linalg.lstsq(model.sensor_map(), dyn.T, rcond=None)[0].T
    phi = np.array([m.shape for m in model.undamped_modes()]).T
    eta = np.linalg.solve(phi, q.T).T  # modal accelerations
    f, p = scipy.signal.welch(eta, fs=20.0, nperseg=2048, axis=0)
    for k, mode in enumerate(model.undamped_modes()):
        peak = p[np.argmin(np.abs(f - mode.frequency_hz)), k]
        floor = np.median(p[(f > 5) & (f < 8), k])
        assert peak > 100 * floor, f"mode {mode.label} peak/floor {peak / floor:.1f}"


def test_same_seed_same_data_other_seed_other_data(model):
    a = simulate(model, 10.0, 50.0, seed=1).data
    b = simulate(model, 10.0, 50.0, seed=1).data
    c = simulate(model, 10.0, 50.0, seed=2).data
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_resolution_quantises(model):
    rec = simulate(model, 5.0, 50.0, noise=SensorNoise(resolution=1e-5))
    steps = rec.data / 1e-5
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_sweep_force_frequency_rises_log():
    sh = Shaker(kind="sweep", sweep_hz=(5.0, 40.0), sweep_oct_per_min=60.0, amplitude_n=1.0)
    t = np.arange(0, 3.0, 1e-4)
    x = sh.force(t)
    # 60 oct/min = 1 oct/s: instantaneous frequency doubles each second; count zero crossings per second.
    crossings = [np.sum(np.diff(np.sign(x[(t >= a) & (t < a + 1)])) != 0) / 2 for a in (0, 1, 2)]
    expected = [5 / np.log(2), 10 / np.log(2), 20 / np.log(2)]
    np.testing.assert_allclose(crossings, expected, atol=1.0)


def test_sweep_turns_back_down_without_a_jump():
    """A repeated sweep runs back down (40 -> 5 Hz in 3 s here, then up again) with a continuous force: no step
    at the turns."""
    sh = Shaker(kind="sweep", sweep_hz=(5.0, 40.0), sweep_oct_per_min=60.0, amplitude_n=1.0)
    t = np.arange(0, 12.0, 1e-4)
    x = sh.force(t)
    crossings = [np.sum(np.diff(np.sign(x[(t >= a) & (t < a + 1)])) != 0) / 2 for a in (3, 4, 5, 6)]
    np.testing.assert_allclose(crossings, np.array([20, 10, 5, 5]) / np.log(2), atol=1.0)  # down, then up
    assert np.max(np.abs(np.diff(x))) < 2 * np.pi * 40.0 * 1e-4 * 1.01  # never faster than the top frequency allows


@pytest.mark.parametrize("kwargs", [dict(fs=0.0), dict(fs=100.0, oversample=0), dict(fs=100.0, settle_s=-1.0)])
def test_bad_parameters_raise_config_error(model, kwargs):
    with pytest.raises(ConfigError):
        Simulator(model, **kwargs)


def test_bad_excitation_raises_config_error():
    with pytest.raises(ConfigError):
        GroundMotion(asd=(1, 2))
    with pytest.raises(ConfigError):
        Shaker(kind="hammer")
    with pytest.raises(ConfigError):
        AmbientLoad(band_hz=(5.0, 1.0))


def test_tilt_coupling_adds_gravity_projection(model):
    """A block tilted by θ shows −g θy on x and +g θx on y of a level sensor, when tilt coupling is on."""
    x0 = np.zeros(12)
    x0[3], x0[4] = 2e-6, -3e-6
    runs = [simulate(model, 1.0, 100.0, excitation=Excitation.none(), settle_s=0.0, initial_state=x0,
                     noise=SensorNoise(asd=0.0, anti_alias=False, tilt_coupling=tilt)).data for tilt in (False, True)]
    diff = runs[1][0] - runs[0][0]
    g = model.facility.gravity
    np.testing.assert_allclose(diff, np.tile([g * 3e-6, g * 2e-6, 0.0], 4), rtol=1e-12, atol=1e-18)


def test_an_hour_streams_in_bounded_memory(model):
    """An hour of 4 sensors at 200 Hz (69 MB as one float array) needs no more memory than a minute."""
    import tracemalloc

    peaks = []
    for duration in (60.0, 3600.0):
        sim = Simulator(model, 200.0, seed=1)
        tracemalloc.start()
        try:
            n = sum(chunk.t.size for chunk in sim.chunks(duration, 10.0))
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        assert n == round(duration * 200)
    assert peaks[1] < 1.1 * peaks[0] + 1e6 and peaks[1] < 30e6, f"peaks {peaks}"
