"""Floor sensors in the simulator: the foundation response against the closed form, a rigid ground, chunking and
bit-identity of the block outputs, faults by floor sensor name."""

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.model.facility import STANDARD_GRAVITY
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.effectiveness import predicted_floor_ratio
from isolation_monitor.core.oma.isolation import measured_isolation
from isolation_monitor.core.sim.excitation import Excitation, GroundMotion, Shaker
from isolation_monitor.core.sim.faults import parse_faults
from isolation_monitor.core.sim.simulate import SensorNoise, Simulator, simulate
from isolation_monitor.io.config import load_facility, share_dir

FLOOR_FILE = share_dir() / "config" / "facilities" / "spacecraft_shaker_350t_floor.yaml"
FS = 100.0


@pytest.fixture(scope="module")
def floor_model() -> RigidBodyModel:
    return RigidBodyModel.from_facility(load_facility(FLOOR_FILE))


def _quiet(shaker: Shaker | None = None, ground: GroundMotion | None = None) -> Excitation:
    none = Excitation.none()
    return Excitation(ground=ground or none.ground, ambient=none.ambient, shaker=shaker or Shaker())


def test_floor_file_is_the_reference_model_plus_floor(floor_model, model):
    fac = floor_model.facility
    assert fac.floor_sensor_names == ("F1", "F2") and fac.foundation is not None
    np.testing.assert_array_equal(floor_model.K, model.K)
    np.testing.assert_array_equal(floor_model.M, model.M)
    assert [m.frequency_hz for m in floor_model.damped_modes()] == [m.frequency_hz for m in model.damped_modes()]
    assert fac.all_sensors[4:] == fac.floor_sensors and model.facility.floor_sensors == ()
    np.testing.assert_allclose(fac.foundation.natural_frequency_hz, [8.0, 8.0, 10.0], rtol=0.01)


@pytest.mark.parametrize("f0", [7.0, 10.0, 25.0])
def test_sine_test_floor_to_block_ratio_matches_model_frfs_times_foundation_accelerance(floor_model, f0):
    # One-way coupling: floor = foundation accelerance x force the supports transmit (model FRF), block = the
    # model's accelerance at the block sensors. With the default sensor noise, a 100 kN sine stands far above it.
    sim = Simulator(floor_model, FS, excitation=_quiet(Shaker(kind="sine", frequency_hz=f0, amplitude_n=1e5)),
                    seed=4)
    chunks = list(sim.chunks(40.0, 8.0))
    block = np.concatenate([c.data for c in chunks])[-3000:]
    floor = np.concatenate([c.floor for c in chunks])[-3000:]
    m = measured_isolation(block, floor, FS, band_hz=(f0 - 0.3, f0 + 0.3), segment_s=10.0, average=True)
    assert m.band_db == pytest.approx(predicted_floor_ratio(floor_model, [f0])[0], abs=1.0)
    assert m.band_db < floor_model.facility.requirements.transmissibility_db  # well isolated at 1 m


def test_rigid_ground_floor_reads_the_ground_input(floor_model):
    # No foundation, no shaker, a ground sine: the floor reads exactly the ground (plus g on z), so floor/block is
    # the inverse of the block's ground transmissibility.
    rigid = RigidBodyModel.from_facility(replace(floor_model.facility, foundation=None))
    f0, amp = 6.0, (0.0, 0.0, 2e-3)
    rec = simulate(rigid, 30.0, FS, excitation=_quiet(ground=GroundMotion(asd=(0, 0, 0), sine_hz=f0,
                                                                          sine_amplitude=amp)),
                   noise=SensorNoise(asd=0.0), seed=1)
    t = rec.t
    expected = amp[2] * np.sin(2 * np.pi * f0 * t)
    for s in range(2):
        np.testing.assert_allclose(rec.floor[:, 3 * s + 2] - STANDARD_GRAVITY, expected, atol=1e-3 * amp[2])
        np.testing.assert_allclose(rec.floor[:, 3 * s:3 * s + 2], 0.0, atol=1e-12)
    m = measured_isolation(rec.data[-2000:], rec.floor[-2000:], FS, band_hz=(f0 - 0.3, f0 + 0.3), segment_s=10.0,
                           average=True)
    tr = [np.sum(np.abs(rigid.ground_transmissibility([f0], s.position).response[0][:, 2]) ** 2)
          for s in rigid.facility.sensors]
    assert m.band_db == pytest.approx(-10 * np.log10(np.mean(tr)), abs=0.1)


def test_chunking_and_floor_faults_leave_block_outputs_bit_identical(floor_model, model):
    ex = Excitation(shaker=Shaker(kind="random", force_asd=2000.0, start_s=5.0))
    faults = parse_faults(["A2:gain=0.9", "F1:dropout=0.1", "F2:dead,axis=z"], floor_model.facility)
    runs = []
    for chunk_s in (0.37, 7.0):
        sim = Simulator(floor_model, FS, excitation=ex, seed=3, faults=faults)
        chunks = list(sim.chunks(20.0, chunk_s))
        runs.append((np.concatenate([c.data for c in chunks]), np.concatenate([c.floor for c in chunks]),
                     np.concatenate([c.messages(4).stamp for c in chunks])))
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    # the same block outputs as a facility without floor sensors (and without the floor faults)
    plain = Simulator(model, FS, excitation=ex, seed=3, faults=parse_faults(["A2:gain=0.9"], model.facility))
    np.testing.assert_array_equal(np.concatenate([c.data for c in plain.chunks(20.0, 7.0)]), runs[0][0])
    _, floor, f1_stamps = runs[0]
    assert np.all(floor[:, 5] == 0.0) and np.all(floor[:, 3:5] != 0.0)  # F2's z dead, its x, y alive
    assert 0.05 < np.isnan(floor[:, 0]).mean() < 0.15 and f1_stamps.size == np.isfinite(floor[:, 0]).sum()


def test_unknown_floor_fault_target_names_the_floor_sensors(floor_model):
    with pytest.raises(ValueError, match="F1, F2"):
        parse_faults(["F9:dead"], floor_model.facility)
