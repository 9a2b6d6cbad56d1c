"""Streaming bag reader: real MCAP and sqlite3 bags written with rosbags, fast decoding, damage and mismatches."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from isolation_monitor.io.bagread import BagError, ImuBag, bag_paths
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.topics import absolute

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FACILITY = load_facility(default_facility_path())


def write_imu_bag(path: Path, data: dict[str, tuple[np.ndarray, np.ndarray]], *, storage: str = "mcap",
                  frame_ids: dict[str, str] | None = None, log_offset_s: float = 0.0,
                  extra: dict[str, str] | None = None) -> Path:
    """A rosbag2 bag with Imu messages: topic -> (stamps s, xyz (n, 3)); bag time = stamp + log_offset_s."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    events = []
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        for topic, (stamps, xyz) in data.items():
            conn = writer.add_connection(topic, "sensor_msgs/msg/Imu", typestore=TYPESTORE)
            raws = ImuEncoder((frame_ids or {}).get(topic, topic.split("/")[2])).encode_many(stamps, xyz)
            log = np.round((np.asarray(stamps) + log_offset_s) * 1e9).astype(np.int64)
            events += [(int(t), k, conn, r) for k, (t, r) in enumerate(zip(log, raws, strict=True))]
        for topic, msgtype in (extra or {}).items():
            conn = writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            msg = TYPESTORE.types[msgtype]() if msgtype == "std_msgs/msg/Empty" else None
            if msg is not None:
                events.append((int(log_offset_s * 1e9), 0, conn, bytes(TYPESTORE.serialize_cdr(msg, msgtype))))
        for t, _, conn, raw in sorted(events, key=lambda e: (e[0], e[1])):
            writer.write(conn, t, raw)
    return path


def random_sensor_data(duration_s: float, fs: float, seed: int = 0, topics=None):
    """Known data for each facility topic: stamps on a uniform grid and gaussian accelerations around +g."""
    rng = np.random.default_rng(seed)
    n = round(duration_s * fs)
    out = {}
    for k, s in enumerate(topics or [absolute(s.topic) for s in FACILITY.sensors]):
        t = 100.0 + np.arange(n) / fs + 1e-4 * k
        xyz = rng.normal(0.0, 0.01, (n, 3)) + np.array([0.0, 0.0, 9.80665])
        out[s] = (t, xyz)
    return out


def read_all(path, facility=FACILITY, chunk_messages=40_000):
    """Concatenate everything a bag yields per sensor index (stamps, xyz) and the largest chunk size seen."""
    got: dict[int, list] = {}
    biggest = 0
    with ImuBag(path, facility, chunk_messages=chunk_messages) as bag:
        for chunk in bag.chunks():
            biggest = max(biggest, sum(len(c.stamps) for c in chunk))
            for c in chunk:
                got.setdefault(c.sensor, []).append((c.stamps, c.xyz))
        verified = bag.verified
    return {i: (np.concatenate([a for a, _ in v]), np.concatenate([b for _, b in v])) for i, v in got.items()}, \
        biggest, verified


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_is_exact_and_chunks_are_bounded(tmp_path, storage):
    data = random_sensor_data(20.0, 200.0, seed=1)
    bag = write_imu_bag(tmp_path / "bag", data, storage=storage)
    got, biggest, verified = read_all(bag, chunk_messages=1000)
    assert biggest <= 1000
    assert verified >= 4 * 16  # one deserialisation check per topic per chunk
    for i, s in enumerate(FACILITY.sensors):
        t, xyz = data[absolute(s.topic)]
        assert np.array_equal(got[i][1], xyz)
        assert np.allclose(got[i][0], t, atol=1e-9, rtol=0)
    with ImuBag(bag, FACILITY) as b:
        assert b.storage == storage
        assert b.message_count == 4 * 4000
        assert b.sample_rate() == pytest.approx(200.0, rel=1e-6)
        # header stamps (from the earliest first one to the median sensor's last one), plus one sample period
        assert b.duration_s == pytest.approx(20.0 + 1.5e-4, abs=1e-6)


def test_single_file_and_folder_of_segments(tmp_path):
    data = random_sensor_data(10.0, 100.0, seed=2)
    first = {k: (t[:500], x[:500]) for k, (t, x) in data.items()}
    second = {k: (t[500:], x[500:]) for k, (t, x) in data.items()}
    seg = tmp_path / "rec"
    seg.mkdir()
    write_imu_bag(seg / "rec_0000", first)
    write_imu_bag(seg / "rec_0001", second, storage="sqlite3")
    assert [p.name for p in bag_paths(seg)] == ["rec_0000", "rec_0001"]
    got, _, _ = read_all(seg)
    for i, s in enumerate(FACILITY.sensors):
        assert np.array_equal(got[i][1], data[absolute(s.topic)][1])
    (file,) = (seg / "rec_0000").glob("*.mcap")
    got_file, _, _ = read_all(file)
    assert np.array_equal(got_file[0][1], first[absolute(FACILITY.sensors[0].topic)][1])


def test_frame_ids_of_varying_length_fall_back_to_deserialisation(tmp_path):
    data = random_sensor_data(2.0, 100.0, seed=3)
    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, (stamps, xyz) in data.items():
            conn = writer.add_connection(topic, "sensor_msgs/msg/Imu", typestore=TYPESTORE)
            for k in range(len(stamps)):
                raw = ImuEncoder("f" * (k % 13)).encode_many(stamps[k:k + 1], xyz[k:k + 1])[0]
                writer.write(conn, int(stamps[k] * 1e9), raw)
    got, _, _ = read_all(bag)
    for i, s in enumerate(FACILITY.sensors):
        assert np.array_equal(got[i][1], data[absolute(s.topic)][1])
        assert np.allclose(got[i][0], data[absolute(s.topic)][0], atol=1e-9, rtol=0)


def test_missing_topics_are_listed_against_the_facility(tmp_path):
    topics = [absolute(s.topic) for s in FACILITY.sensors]
    bag = write_imu_bag(tmp_path / "bag", random_sensor_data(1.0, 50.0, topics=topics[:2]))
    with pytest.raises(BagError, match=r"missing sensor topics .*a3/imu \(A3\), /isolation_block/a4/imu \(A4\)"):
        ImuBag(bag, FACILITY).__enter__()


def test_wrong_message_type(tmp_path):
    topics = [absolute(s.topic) for s in FACILITY.sensors]
    bag = write_imu_bag(tmp_path / "bag", random_sensor_data(1.0, 50.0, topics=topics[1:]),
                        extra={topics[0]: "std_msgs/msg/Empty"})
    with pytest.raises(BagError, match=r"a1/imu has type std_msgs/msg/Empty, expected sensor_msgs/msg/Imu"):
        ImuBag(bag, FACILITY).__enter__()


def test_facility_that_does_not_match_the_bag(tmp_path):
    bag = write_imu_bag(tmp_path / "bag", random_sensor_data(1.0, 50.0, topics=["/other/s1/imu", "/other/s2/imu"]))
    with pytest.raises(BagError, match=r"does not match this bag.*/other/s1/imu, /other/s2/imu.*wrong --facility"):
        ImuBag(bag, FACILITY).__enter__()


def test_empty_bag_and_not_a_bag(tmp_path):
    bag = write_imu_bag(tmp_path / "bag",
                        {absolute(s.topic): (np.zeros(0), np.zeros((0, 3))) for s in FACILITY.sensors})
    with pytest.raises(BagError, match="empty bag"):
        ImuBag(bag, FACILITY).__enter__()
    (tmp_path / "junk").mkdir()
    with pytest.raises(BagError, match="not a bag"):
        bag_paths(tmp_path / "junk")
    with pytest.raises(BagError, match="no such bag"):
        bag_paths(tmp_path / "nothing")


def _single_file(tmp_path, storage):
    bag = write_imu_bag(tmp_path / "bag", random_sensor_data(30.0, 200.0, seed=4), storage=storage)
    (file,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    return file


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_bag_is_read_up_to_its_cut_or_is_one_clear_error(tmp_path, storage):
    file = _single_file(tmp_path, storage)
    cut = tmp_path / f"cut{file.suffix}"
    cut.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    if storage == "sqlite3":  # a sqlite3 file cut in half has lost its table's pages: nothing to salvage
        with pytest.raises(BagError, match=r"cut\.db3: cannot open bag"):
            read_all(cut)
        return
    seen = 0
    with pytest.raises(BagError, match=r"cut\.mcap: cut\.mcap is cut short \(no MCAP footer\): its records are "
                       r"complete up to byte [\d,]+ of [\d,]+: the part before the cut was read \((\d+) messages, "
                       r"header stamps up to 1\d\d\.\d+ s, \d+\.\d s after the first\); the rest is lost") as info, \
            ImuBag(cut, FACILITY) as bag:
        for chunk in bag.chunks():
            seen += sum(len(c.stamps) for c in chunk)
    assert 0.4 * 24000 < seen < 0.6 * 24000 and f"({seen} messages" in str(info.value)


def corrupt_mcap(file: Path, out: Path, fraction: float) -> Path:
    """A copy of an MCAP file whose first message record after `fraction` of the file claims an impossible length
    (rosbags then raises OverflowError part-way through, after yielding the messages before it)."""
    blob = bytearray(file.read_bytes())
    record = b"\x05" + (2 + 4 + 8 + 8 + len(ImuEncoder("a1").encode_one(0, 0, 0, 0, 0))).to_bytes(8, "little")
    cut = next(m.start() for m in re.finditer(re.escape(record), bytes(blob)) if m.start() > fraction * len(blob))
    blob[cut + 1:cut + 9] = b"\xff" * 8
    out.write_bytes(bytes(blob))
    return out


def test_corrupt_chunk_inside_mcap_is_skipped_and_the_rest_read(tmp_path):
    bad = corrupt_mcap(_single_file(tmp_path, "mcap"), tmp_path / "bad.mcap", 0.5)
    seen = 0
    damaged = r"bad\.mcap: 1 damaged chunk\(s\) skipped, (\d+) messages lost between .*\(OverflowError.*the rest was "
    with pytest.raises(BagError, match=damaged) as info, ImuBag(bad, FACILITY, chunk_messages=2000) as bag:
        for chunk in bag.chunks():
            seen += sum(len(c.stamps) for c in chunk)
    assert "\n" not in str(info.value)
    lost = int(str(info.value).split("skipped, ")[1].split()[0])
    assert seen + lost == 24000 and 0 < lost < 0.2 * 24000  # one chunk of about 1 MB: the rest is read


def test_copied_bag_directory_without_metadata_opens_from_its_file(tmp_path):
    bag = write_imu_bag(tmp_path / "bag", random_sensor_data(1.0, 50.0))
    (bag / "metadata.yaml").unlink()
    got, _, _ = read_all(bag)
    assert len(got[0][0]) == 50
    shutil.rmtree(bag)


def test_a_sensor_on_another_clock_is_noted_and_the_timeline_taken_from_the_others(tmp_path):
    data = random_sensor_data(2.0, 50.0, seed=9)
    t, xyz = data[absolute(FACILITY.sensors[0].topic)]
    data[absolute(FACILITY.sensors[0].topic)] = (t + 1.7e9, xyz)  # A1 stamps Unix time, the others time since boot
    bag = write_imu_bag(tmp_path / "bag", data)
    with ImuBag(bag, FACILITY) as b:
        assert b.sample_rate() == 50.0
        assert b.first_message()[1] == pytest.approx(float(t[0]), abs=0.01)  # not A1's, though A1 comes first
        (note,) = b.clock_notes
        assert "A1 start +1.7e+09 s" in note and "not synchronised" in note
