"""Written bags read back by rosbags AnyReader: identical values, correct stamps, REP-145 fields, truth topic;
and the `simulate` command end to end."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability
from rosbags.typesys import Stores, get_typestore

from isolation_monitor.cli import main
from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.excitation import Excitation, Shaker
from isolation_monitor.core.sim.faults import apply_structural, parse_faults
from isolation_monitor.core.sim.simulate import SensorNoise, Simulator
from isolation_monitor.io.bagwrite import (
    DEFAULT_START_NS,
    TRUTH_TOPIC,
    ImuBagWriter,
    sidecar_path,
    write_simulation,
)
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.topics import absolute

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="module")
def facility(model):
    return model.facility


def _read(path):
    """Per topic: (log ns, stamp ns, frame ids, xyz, covariances); plus the truth string and its QoS."""
    out, truth, qos = {}, None, None
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        for conn, ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == TRUTH_TOPIC:
                truth = json.loads(msg.data)
                qos = conn.ext.offered_qos_profiles
                continue
            rec = out.setdefault(conn.topic, ([], [], [], [], []))
            rec[0].append(ts)
            rec[1].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
            rec[2].append(msg.header.frame_id)
            a = msg.linear_acceleration
            rec[3].append((a.x, a.y, a.z))
            rec[4].append((msg.orientation_covariance.copy(), msg.angular_velocity_covariance.copy(),
                           msg.linear_acceleration_covariance.copy(), msg.orientation.w))
    return out, truth, qos


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_reads_back_identical(tmp_path, model, facility, storage):
    fs, duration = 40.0, 30.0
    faults = parse_faults(["S07:kz=0.6"], facility)
    ref_sim = Simulator(model, fs, seed=7, faults=faults)
    ref = np.concatenate([c.data for c in ref_sim.chunks(duration, 5.0)])
    path = tmp_path / "bag"
    doc = write_simulation(Simulator(model, fs, seed=7, faults=faults), path, duration, storage=storage,
                           chunk_s=5.0)
    assert (path / "metadata.yaml").is_file()
    assert any(p.suffix == (".mcap" if storage == "mcap" else ".db3") for p in path.iterdir())
    topics, truth, qos = _read(path)
    t_ns = DEFAULT_START_NS + np.round(np.arange(ref.shape[0]) / fs * 1e9).astype(np.int64)
    noise_var = SensorNoise().asd ** 2 * fs / 2
    for k, sensor in enumerate(facility.sensors):
        log, stamp, frames, xyz, cov = topics[absolute(sensor.topic)]
        np.testing.assert_array_equal(np.array(xyz), ref[:, 3 * k:3 * k + 3])
        np.testing.assert_array_equal(stamp, t_ns)
        np.testing.assert_array_equal(log, t_ns)
        assert set(frames) == {sensor.name}
        ocov, avcov, lacov, w = cov[0]
        assert ocov[0] == -1 and avcov[0] == -1 and w == 1.0
        np.testing.assert_allclose(lacov.reshape(3, 3), np.eye(3) * noise_var)
    # Truth: modes after the fault, in the bag and in the sidecar, latched QoS.
    assert truth == doc == json.loads(sidecar_path(path).read_text())
    want = [m.frequency_hz for m in ref_sim.truth]
    assert [m["frequency_hz"] for m in truth["truth_modes"]] == pytest.approx(want, rel=1e-12)
    assert truth["fault_specs"] == ["S07:kz=0.6"]
    assert truth["nominal_modes"][2]["frequency_hz"] == pytest.approx(model.damped_modes()[2].frequency_hz)
    assert qos[0].durability == QosDurability.TRANSIENT_LOCAL


@pytest.mark.parametrize("spec", ["bridge:at=S20,kz=3e7", "payload:mass=20000,at=3/1/4.2",
                                  "move:body=shaker,by=1.5/0.5/0", "S01:k=0.3,c=0"])
def test_structural_fault_truth_in_bag(tmp_path, model, facility, spec):
    """The bag's truth is the faulted model's modes, and its data are that model's response."""
    faults = parse_faults([spec], facility)
    path = tmp_path / "bag.mcap"
    write_simulation(Simulator(model, 20.0, seed=3, faults=faults), path, 10.0)
    topics, truth, _ = _read(path)
    expected = RigidBodyModel.from_facility(apply_structural(facility, faults)).damped_modes()
    got = [m["frequency_hz"] for m in truth["truth_modes"]]
    assert got == pytest.approx([m.frequency_hz for m in expected], rel=1e-12)
    assert got != pytest.approx([m.frequency_hz for m in model.damped_modes()], rel=1e-3)
    ref = np.concatenate([c.data for c in Simulator(model, 20.0, seed=3, faults=faults).chunks(10.0, 10.0)])
    clean = np.concatenate([c.data for c in Simulator(model, 20.0, seed=3).chunks(10.0, 10.0)])
    np.testing.assert_array_equal(np.array(topics["/isolation_block/a1/imu"][3]), ref[:, :3])
    assert np.abs(ref - clean).max() > 1e-6


def test_too_fast_excitation_is_refused(model):
    with pytest.raises(ConfigError, match="internal rate"):
        Simulator(model, 200.0, excitation=Excitation(shaker=Shaker(kind="sine", frequency_hz=1e5)))


def test_messages_interleaved_in_time_order(tmp_path, model):
    path = tmp_path / "bag"
    write_simulation(Simulator(model, 20.0, seed=1), path, 5.0, chunk_s=2.0)
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        stamps = [ts for _, ts, _ in reader.messages()]
    assert stamps == sorted(stamps) and len(stamps) == 4 * 100 + 1


def test_encoder_matches_rosbags_serialisation():
    imu = TYPESTORE.types["sensor_msgs/msg/Imu"]
    for frame in ("A1", "A12", "abc", "long_sensor_name"):
        enc = ImuEncoder(frame, 3e-10)
        stamps = np.array([DEFAULT_START_NS + 123_456_789, DEFAULT_START_NS + 2 * 10**9 + 5])
        xyz = np.array([[1e-4, -2e-4, 9.80665], [0.5, np.nan, -1.0]])
        buf = bytes(enc.encode(stamps, xyz))
        for i in range(2):
            raw = buf[i * enc.size:(i + 1) * enc.size]
            msg = TYPESTORE.deserialize_cdr(raw, "sensor_msgs/msg/Imu")
            assert msg.header.frame_id == frame
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamps[i]
            again = TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/Imu")
            assert bytes(again) == raw
            assert isinstance(msg, imu)


def test_failed_write_leaves_nothing(tmp_path, model, facility):
    path = tmp_path / "bag"
    with pytest.raises(RuntimeError), ImuBagWriter(path, facility) as bag:
        bag.write_chunk(Simulator(model, 20.0).step(10))
        raise RuntimeError("interrupted")
    assert not path.exists()


def test_overwrite_rules(tmp_path, model):
    path = tmp_path / "bag"
    write_simulation(Simulator(model, 20.0), path, 2.0)
    with pytest.raises(ConfigError, match="--force"):
        write_simulation(Simulator(model, 20.0), path, 2.0)
    write_simulation(Simulator(model, 20.0, seed=3), path, 3.0, force=True)
    assert json.loads(sidecar_path(path).read_text())["duration_s"] == 3.0
    other = tmp_path / "notabag"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a rosbag2 bag"):
        write_simulation(Simulator(model, 20.0), other, 2.0, force=True)
    assert (other / "precious.txt").exists()


def test_cli_simulate_writes_bag(tmp_path, capsys):
    out = tmp_path / "sim"
    rc = main(["simulate", "--duration", "20", "--rate", "25", "--out", str(out), "--fault", "S07:kz=0.6",
               "--fault", "A3:dropout=0.1", "--seed", "5", "--quiet", "--resolution", "1e-6"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "mode 6" in printed
    topics, truth, _ = _read(out)
    assert truth["fault_specs"] == ["S07:kz=0.6", "A3:dropout=0.1"] and truth["fs_hz"] == 25.0
    assert len(topics["/isolation_block/a1/imu"][0]) == 500
    assert 350 < len(topics["/isolation_block/a3/imu"][0]) < 490
    xyz = np.array(topics["/isolation_block/a1/imu"][3])
    np.testing.assert_allclose(xyz / 1e-6, np.round(xyz / 1e-6), atol=1e-6)  # quantised


@pytest.mark.parametrize(("argv", "words"), [
    (["--duration", "0"], "--duration"),
    (["--duration", "5", "--rate", "-1"], "--rate"),
    (["--duration", "5", "--fault", "S07:kz"], "kz needs a value"),
    (["--duration", "5", "--fault", "X9:dead"], "unknown target"),
    (["--duration", "5", "--noise", "-2"], "--noise"),
    (["/no/such/facility.yaml", "--duration", "5"], "not found"),
])
def test_cli_bad_input_one_line_exit_2(tmp_path, capsys, argv, words):
    rc = main(["simulate", *argv, "--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert words in err and err.count("\n") == 1 and err.startswith("isolation-monitor simulate: error:")
    assert not (tmp_path / "x").exists()


def test_cli_refuses_overwrite(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--duration", "2", "--rate", "20", "--out", str(out), "--quiet"]) == 0
    assert main(["simulate", "--duration", "2", "--rate", "20", "--out", str(out), "--quiet"]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["simulate", "--duration", "2", "--rate", "20", "--out", str(out), "--quiet", "--force"]) == 0


@pytest.mark.parametrize("name", ["rec.mcap", "rec.db3"])
def test_single_file_output(tmp_path, model, name):
    path = tmp_path / name
    storage = "mcap" if name.endswith(".mcap") else "sqlite3"
    doc = write_simulation(Simulator(model, 20.0, seed=2), path, 10.0, storage=storage)
    assert path.is_file() and sorted(p.name for p in tmp_path.iterdir()) == sorted([name, "rec.truth.json"])
    topics, truth, _ = _read(path)
    assert truth == doc and len(topics["/isolation_block/a2/imu"][0]) == 200
    with pytest.raises(ConfigError, match="needs --storage"):
        write_simulation(Simulator(model, 20.0), tmp_path / "x.db3", 1.0, storage="mcap")


def test_cli_infers_storage_from_suffix(tmp_path):
    out = tmp_path / "r.db3"
    assert main(["simulate", "--duration", "2", "--rate", "20", "--out", str(out), "--quiet"]) == 0
    assert out.is_file() and out.read_bytes()[:15] == b"SQLite format 3"


def test_shaker_state_topics_and_window(tmp_path, model):
    """A shaker run from 5 s to 12 s: /shaker/running and /shaker/phase switch at those times, and the sine's
    response is there only in between."""
    sh = Shaker(kind="sine", frequency_hz=7.0, amplitude_n=5000.0, start_s=5.0, stop_s=12.0)
    ex = Excitation(shaker=sh)
    path = tmp_path / "bag.mcap"
    write_simulation(Simulator(model, 50.0, excitation=ex, noise=SensorNoise(asd=0.0), seed=1), path, 20.0,
                     chunk_s=3.0)
    states, stamps = [], []
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        for conn, ts, raw in reader.messages():
            stamps.append(ts)
            if conn.topic in ("/shaker/running", "/shaker/phase"):
                states.append((conn.topic, (ts - DEFAULT_START_NS) / 1e9, reader.deserialize(raw, conn.msgtype).data))
    assert stamps == sorted(stamps)
    assert states == [("/shaker/running", 0.0, False), ("/shaker/phase", 0.0, "idle"),
                      ("/shaker/running", 5.0, True), ("/shaker/phase", 5.0, "sine 7 Hz"),
                      ("/shaker/running", 12.0, False), ("/shaker/phase", 12.0, "idle")]
    rec = np.concatenate([c.data for c in Simulator(model, 50.0, excitation=ex, noise=SensorNoise(asd=0.0),
                                                     seed=1).chunks(20.0, 3.0)])
    ref = np.concatenate([c.data for c in Simulator(model, 50.0, noise=SensorNoise(asd=0.0),
                                                     seed=1).chunks(20.0, 3.0)])
    diff = np.abs(rec - ref).max(axis=1)
    t = np.arange(diff.size) / 50.0
    assert diff[t < 4.5].max() < 1e-12 and diff[(t > 5.5) & (t < 12)].min() > 0
    assert diff[(t > 5.5) & (t < 12)].max() > 5 * diff[t > 16].max()  # the block rings down after the stop


@pytest.mark.parametrize(("storage", "compress", "names"), [("mcap", True, False), ("mcap", False, False),
                                                             ("mcap", True, True), ("sqlite3", False, True)])
def test_batched_writing_is_byte_identical(tmp_path, model, facility, storage, compress, names):
    """The batched paths write exactly the file rosbags' per-message writes give (several MCAP chunks, faults
    that drop and reorder messages, extra messages in between, messages of different sizes)."""
    if names:  # frame_ids of different lengths: messages of different sizes
        sensors = tuple(dataclasses.replace(s, name=s.name * (k + 1)) for k, s in enumerate(facility.sensors))
        facility = dataclasses.replace(facility, sensors=sensors)
        model = RigidBodyModel.from_facility(facility)
    faults = parse_faults([f"{s.name}:{spec}" for s, spec in zip(
        facility.sensors[1:], ("dropout=0.1", "reorder=0.05", "jitter=0.003"), strict=True)], facility)
    files = []
    for fast in (True, False):
        path = tmp_path / str(fast) / "bag"  # same name: the file embeds it in its metadata
        path.parent.mkdir()
        sim = Simulator(model, 100.0, seed=8, faults=faults)
        with ImuBagWriter(path, facility, storage=storage, compress=compress, fast=fast) as bag:
            assert (bag._batch is not None) == fast
            bag.add_shaker_topics()
            for k, chunk in enumerate(sim.chunks(60.0, 7.0)):
                bag.write_chunk(chunk, bag.shaker_messages(float(chunk.t[3]), k % 2 == 0, f"phase {k}"))
        files.append((path / f"{path.name}.{'mcap' if storage == 'mcap' else 'db3'}").read_bytes())
        assert (path / "metadata.yaml").read_text().count("message_count") >= 7
    assert len(files[0]) > 3 * 2**20 / (10 if compress else 1)  # several MCAP chunks
    assert files[0] == files[1]
