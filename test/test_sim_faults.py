"""Fault specs, structural faults (truth follows the model) and sensor/message faults seen in a written bag."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.excitation import Excitation
from isolation_monitor.core.sim.faults import (
    BridgeFault,
    FaultSpecError,
    MoveFault,
    PayloadFault,
    SensorFault,
    SupportFault,
    apply_structural,
    parse_fault,
    parse_faults,
)
from isolation_monitor.core.sim.simulate import SensorNoise, Simulator
from isolation_monitor.io.bagwrite import DEFAULT_START_NS, write_simulation
from isolation_monitor.io.config import default_facility_path, load_facility

FS = 50.0
DURATION = 60.0


@pytest.fixture(scope="module")
def facility():
    return load_facility(default_facility_path())


@pytest.fixture(scope="module")
def model(facility):
    return RigidBodyModel.from_facility(facility)


# ------------------------------------------------------------------------------------------------ parsing
def test_parse_examples(facility):
    f = parse_fault("S07:kz=0.6,cx=2", facility)
    assert isinstance(f, SupportFault)
    assert f.stiffness_scale == (1.0, 1.0, 0.6) and f.damping_scale == (2.0, 1.0, 1.0)
    b = parse_fault("bridge:at=S20,kz=2e7", facility)
    assert isinstance(b, BridgeFault) and b.stiffness == (0.0, 0.0, 2e7)
    np.testing.assert_array_equal(b.position, facility.support("S20").position)
    assert parse_fault("bridge:at=1/2/3,k=5e6", facility).stiffness == (5e6, 5e6, 5e6)
    p = parse_fault("payload:mass=2000,at=2/0/4.5,box=1/1/1", facility)
    assert isinstance(p, PayloadFault) and p.mass == 2000 and p.box == (1.0, 1.0, 1.0)
    m = parse_fault("move:body=slip_table,to=3.5/0/4.3", facility)
    assert isinstance(m, MoveFault) and m.offset == pytest.approx((7.0, 0.0, 0.0))
    s = parse_fault("A3:gain=0.8,axis=zx,from=10,to=20", facility)
    assert isinstance(s, SensorFault) and (s.kind, s.value, s.axes, s.start_s, s.end_s) == ("gain", 0.8, (0, 2),
                                                                                             10.0, 20.0)
    assert parse_fault("A1:dead", facility).end_s == math.inf
    assert parse_fault("A2:dropout=0.1,burst=2", facility).burst_s == 2.0


@pytest.mark.parametrize(("spec", "words"), [
    ("S07", "TARGET:ITEM"),
    ("S07:kq=2", "unknown item 'kq'"),
    ("S07:kz=-1", "non-negative"),
    ("S07:kz=abc", "not a number"),
    ("S99:kz=0.5", "unknown target 'S99'"),
    ("bridge:at=S20", "stiffness"),
    ("bridge:at=nowhere,k=1e6", "neither x/y/z"),
    ("bridge:at=1/2,k=1e6", "x/y/z"),
    ("payload:at=0/0/4", "missing mass"),
    ("move:body=piano,by=1/0/0", "not a body"),
    ("move:body=shaker", "exactly one of"),
    ("A3:gain=2,flip", "exactly one sensor fault kind"),
    ("A3:dead=1", "takes no value"),
    ("A3:dropout=1.5", "0 to 1"),
    ("A3:gain=0.9,axis=w", "axis must be"),
    ("A3:dead,from=20,to=10", "must be after"),
    ("A3:jitter=0.01,axis=z", "unknown item 'axis'"),
    ("A3:gain=1,,", "empty item"),
])
def test_bad_specs_give_one_line(facility, spec, words):
    with pytest.raises(FaultSpecError) as info:
        parse_fault(spec, facility)
    msg = str(info.value)
    assert words in msg and "\n" not in msg and spec in msg


# ------------------------------------------------------------------------------------------------ structural
def _modes_of(facility):
    return RigidBodyModel.from_facility(facility).damped_modes()


def _ring_frequency(sim_kwargs, model, k):
    """Frequency of the simulated free response started in mode k of `model` (AR(2) fit)."""
    a, _ = model.state_matrices()
    lam, vec = np.linalg.eig(a)
    target = model.damped_modes()[k]
    z = target.damping_ratio
    i = int(np.argmin(np.abs(lam - (-z + 1j * math.sqrt(1 - z * z)) * 2 * np.pi * target.frequency_hz)))
    x0 = np.real(vec[:, i] / vec[np.argmax(np.abs(vec[:6, i])), i]) * 1e-4
    sim = Simulator(model, 100.0, excitation=Excitation.none(), noise=SensorNoise(asd=0, anti_alias=False),
                    settle_s=0.0, initial_state=x0, **sim_kwargs)
    y = np.concatenate([c.data for c in sim.chunks(20.0, 20.0)])
    y = y - np.tile([0.0, 0.0, model.facility.gravity], len(model.facility.sensors))
    s = y[:, int(np.argmax(np.std(y, axis=0)))]
    coef, *_ = np.linalg.lstsq(np.column_stack([s[1:-1], s[:-2]]), s[2:], rcond=None)
    return abs(np.log(np.roots([1.0, -coef[0], -coef[1]])[0]) * 100.0) / (2 * np.pi)


@pytest.mark.parametrize("spec", ["S07:kz=0.6", "S01:k=0.3,c=0", "bridge:at=S20,kz=3e7",
                                  "payload:mass=20000,at=3/1/4.2", "move:body=shaker,by=1.5/0.5/0"])
def test_structural_fault_changes_truth_and_dynamics(facility, model, spec):
    fault = parse_fault(spec, facility)
    expected = _modes_of(apply_structural(facility, [fault]))
    sim = Simulator(model, FS, faults=[fault])
    got = [m.frequency_hz for m in sim.truth]
    np.testing.assert_allclose(got, [m.frequency_hz for m in expected], rtol=1e-12)
    nominal = np.array([m.frequency_hz for m in model.damped_modes()])
    change = np.abs(np.array(got) / nominal - 1)
    assert change.max() > 0.005, f"{spec} changes the modes by only {change.max():.2%}"
    k = int(np.argmax(change))
    # The faulted simulator's free response rings at the faulted frequency, not the nominal one.
    ring = _ring_frequency({}, sim.model, k)
    assert ring == pytest.approx(got[k], rel=1e-4)


def test_support_fault_scales_exactly(facility):
    faulted = apply_structural(facility, parse_faults(["S07:kz=0.6,cx=0.5", "S07:kz=0.5"], facility))
    s0, s1 = facility.support("S07"), faulted.support("S07")
    np.testing.assert_allclose(s1.stiffness, s0.stiffness * [1, 1, 0.3])
    np.testing.assert_allclose(s1.damping, s0.damping * [0.5, 1, 1])
    assert faulted.support("S08") == facility.support("S08")


def test_bridge_stiffens_and_payload_lowers(facility, model):
    nominal = [m.frequency_hz for m in model.damped_modes()]
    stiff = _modes_of(apply_structural(facility, [parse_fault("bridge:at=S01,k=5e7", facility)]))
    heavy = _modes_of(apply_structural(facility, [parse_fault("payload:mass=30000,at=0/0/4.2", facility)]))
    assert all(a.frequency_hz >= b - 1e-9 for a, b in zip(stiff, nominal, strict=True))
    assert all(a.frequency_hz <= b + 1e-9 for a, b in zip(heavy, nominal, strict=True))
    total = RigidBodyModel.from_facility(apply_structural(
        facility, [parse_fault("payload:mass=30000,at=0/0/4.2", facility)])).mass_properties.mass
    assert total == pytest.approx(model.mass_properties.mass + 30000)


# ------------------------------------------------------------------------------------------------ sensor faults
SENSOR_FAULTS = {
    "dead": "dead,from=10",
    "stuck": "stuck,from=20,to=40",
    "gain": "gain=0.7,axis=z",
    "flip": "flip,axis=x",
    "bias": "bias=0.003,axis=y",
    "drift": "drift=1e-4,from=10",
    "noise": "noise=1e-4",
    "clip": "clip=2e-4",
    "nan": "nan=0.05,burst=1",
    "dropout": "dropout=0.1",
    "dropburst": "dropout=0.2,burst=2",
    "jitter": "jitter=0.004",
    "offset": "offset=0.25",
    "reorder": "reorder=0.05",
}


@pytest.fixture(scope="module")
def fault_bag(tmp_path_factory, facility):
    """One bag: a facility with one sensor per fault (copies of A1..A4), plus the clean reference data."""
    base = facility.sensors
    sensors = tuple(dataclasses.replace(base[i % 4], name=f"F{i}_{k}", topic=f"/test/f{i}_{k}/imu")
                    for i, k in enumerate(SENSOR_FAULTS))
    fac = dataclasses.replace(facility, sensors=sensors)
    model = RigidBodyModel.from_facility(fac)
    specs = [f"{s.name}:{SENSOR_FAULTS[s.name.split('_', 1)[1]]}" for s in sensors]
    faults = parse_faults(specs, fac)
    clean = Simulator(model, FS, seed=4)
    ref = np.concatenate([c.data for c in clean.chunks(DURATION, 7.0)])
    path = tmp_path_factory.mktemp("faults") / "bag"
    write_simulation(Simulator(model, FS, seed=4, faults=faults), path, DURATION, chunk_s=7.0)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    got = {}
    with AnyReader([path], default_typestore=typestore) as reader:
        for s in sensors:
            conns = [c for c in reader.connections if c.topic == s.topic]
            log, stamp, xyz = [], [], []
            for conn, ts, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                log.append(ts)
                stamp.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
                a = msg.linear_acceleration
                xyz.append((a.x, a.y, a.z))
            got[s.name.split("_", 1)[1]] = (np.array(log), np.array(stamp), np.array(xyz))
    cols = {k: ref[:, 3 * i:3 * i + 3] for i, k in enumerate(SENSOR_FAULTS)}
    t = np.arange(ref.shape[0]) / FS
    return got, cols, t, fac


def _ns(t):
    return DEFAULT_START_NS + np.round(np.asarray(t) * 1e9).astype(np.int64)


def test_unfaulted_axes_and_times_are_untouched(fault_bag):
    got, ref, t, _ = fault_bag
    _, _, xyz = got["gain"]
    np.testing.assert_array_equal(xyz[:, :2], ref["gain"][:, :2])
    _, _, xyz = got["dead"]
    np.testing.assert_array_equal(xyz[t < 10], ref["dead"][t < 10])


def test_dead(fault_bag):
    got, _ref, t, _ = fault_bag
    xyz = got["dead"][2]
    assert np.all(xyz[t >= 10] == 0.0) and np.all(xyz[t < 10, 2] > 9)


def test_stuck(fault_bag):
    got, ref, t, _ = fault_bag
    xyz = got["stuck"][2]
    on = (t >= 20) & (t < 40)
    np.testing.assert_array_equal(xyz[on], np.broadcast_to(ref["stuck"][np.argmax(on)], (on.sum(), 3)))
    np.testing.assert_array_equal(xyz[~on], ref["stuck"][~on])


def test_gain_flip_bias(fault_bag):
    got, ref, _, _ = fault_bag
    np.testing.assert_allclose(got["gain"][2][:, 2], 0.7 * ref["gain"][:, 2], rtol=1e-15)
    np.testing.assert_array_equal(got["flip"][2][:, 0], -ref["flip"][:, 0])
    np.testing.assert_array_equal(got["flip"][2][:, 1:], ref["flip"][:, 1:])
    np.testing.assert_allclose(got["bias"][2][:, 1] - ref["bias"][:, 1], 0.003, rtol=1e-9)


def test_drift(fault_bag):
    got, ref, t, _ = fault_bag
    diff = got["drift"][2] - ref["drift"]
    np.testing.assert_allclose(diff[t >= 10], np.repeat((1e-4 * (t[t >= 10] - 10))[:, None], 3, 1), atol=1e-12)
    assert np.all(diff[t < 10] == 0)


def test_extra_noise(fault_bag):
    got, ref, _, _ = fault_bag
    extra = got["noise"][2] - ref["noise"]
    np.testing.assert_allclose(np.std(extra, axis=0), 1e-4 * math.sqrt(FS / 2), rtol=0.05)


def test_clip(fault_bag):
    got, ref, _, fac = fault_bag
    rest = np.array([0.0, 0.0, fac.gravity])
    dev = got["clip"][2] - rest
    assert np.abs(dev).max() <= 2e-4 + 1e-15
    clipped = np.abs(ref["clip"] - rest) > 2e-4
    assert clipped.mean() > 0.05  # the level really bites
    np.testing.assert_array_equal(got["clip"][2][~clipped], ref["clip"][~clipped])


def test_nan_bursts(fault_bag):
    got, ref, _t, _ = fault_bag
    xyz = got["nan"][2]
    bad = np.isnan(xyz).all(axis=1)
    assert np.isnan(xyz).any(axis=1).sum() == bad.sum()  # whole messages NaN
    assert 0.01 < bad.mean() < 0.15
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, bad.astype(int), 0])))[::2]
    assert runs.mean() > 10  # bursts, mean 1 s = 50 samples, not isolated samples
    np.testing.assert_array_equal(xyz[~bad], ref["nan"][~bad])


def test_dropouts(fault_bag):
    got, ref, t, _ = fault_bag
    for key, lo, hi in (("dropout", 0.06, 0.14), ("dropburst", 0.05, 0.4)):
        log, stamp, xyz = got[key]
        assert lo < 1 - log.size / t.size < hi
        kept = np.searchsorted(_ns(t), stamp)
        np.testing.assert_array_equal(_ns(t)[kept], stamp)
        np.testing.assert_array_equal(xyz, ref[key][kept])
    gaps = np.diff(got["dropburst"][1]) / 1e9
    assert gaps.max() > 0.5  # long gaps from bursts


def test_jitter_and_offset(fault_bag):
    got, _, t, _ = fault_bag
    log, stamp, _ = got["jitter"]
    np.testing.assert_array_equal(log, _ns(t))  # messages go out on time, the stamps jitter
    err = (stamp - log) / 1e9
    assert np.std(err) == pytest.approx(0.004, rel=0.1) and abs(np.mean(err)) < 5e-4
    log, stamp, _ = got["offset"]
    np.testing.assert_allclose((stamp - log) / 1e9, 0.25, atol=1e-9)


def test_reorder(fault_bag):
    got, ref, t, _ = fault_bag
    log, stamp, xyz = got["reorder"]
    assert log.size == t.size and np.all(np.diff(log) >= 0)
    back = np.diff(stamp) < 0
    assert 0.02 < back.mean() < 0.08  # header stamps go backwards at the swaps
    order = np.argsort(stamp, kind="stable")
    np.testing.assert_array_equal(stamp[order], _ns(t))  # every sample is there exactly once
    np.testing.assert_array_equal(xyz[order], ref["reorder"])  # values travel with their stamps


def test_sensor_faults_do_not_change_truth(model, facility):
    sim = Simulator(model, FS, faults=parse_faults(["A1:dead", "A2:jitter=0.01"], facility))
    assert [m.frequency_hz for m in sim.truth] == [m.frequency_hz for m in model.damped_modes()]


def test_faults_are_chunking_invariant(model, facility):
    faults = parse_faults(["A1:nan=0.1,burst=0.5", "A2:dropout=0.1,burst=0.3", "A3:reorder=0.1",
                           "A4:stuck,from=3"], facility)
    out = []
    for chunk in (0.5, 3.3):
        sim = Simulator(model, FS, seed=9, faults=faults)
        chunks = list(sim.chunks(12.0, chunk))
        data = np.concatenate([c.data for c in chunks])
        msgs = [np.concatenate([c.messages(s).stamp for c in chunks]) for s in range(4)]
        out.append((data, msgs))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    for a, b in zip(out[0][1], out[1][1], strict=True):
        np.testing.assert_array_equal(a, b)


def test_full_dropout_publishes_nothing(model, facility):
    sim = Simulator(model, FS, faults=parse_faults(["A2:dropout=1,from=2", "A3:nan=1,burst=1"], facility))
    chunk = sim.step(200)
    send_t, stamp, _ = chunk.messages(1)
    assert stamp.size == send_t.size == 100 and np.isnan(chunk.data[100:, 3:6]).all()
    assert np.isnan(chunk.data[:, 6:9]).all() and chunk.messages(2).stamp.size == 200


def test_fault_for_another_facility_is_refused(model):
    with pytest.raises(ConfigError, match="Z9"):
        Simulator(model, FS, faults=[SensorFault("Z9:dead", "Z9", "dead")])
