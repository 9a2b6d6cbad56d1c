"""Fault campaign, recordings (docs/reliability.md): damaged, truncated, oddly timed and mislabelled bags. What can
be read is analysed; what is lost is one line with exit status 2; what is odd but lost nothing is a warning; never
a traceback. Real bags written with rosbags and with the package's own writer (zstd chunks)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from faults import ENV
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from isolation_monitor.cli import main
from isolation_monitor.core.sim.simulate import Simulator, simulate
from isolation_monitor.io.bagwrite import write_simulation
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.topics import absolute

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FACILITY = load_facility(default_facility_path())
TOPICS = [absolute(s.topic) for s in FACILITY.sensors]  # as bags store them
FS = 25.0
DURATION_S = 400.0
WINDOW = ["--window", "100", "--overlap", "0"]  # four windows in 400 s


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, DURATION_S, FS, seed=11)


@pytest.fixture(scope="module")
def zstd_bag(model, tmp_path_factory):
    """400 s at 25 Hz written by the package's writer (as `simulate` does): zstd-compressed chunks of ~1 MB."""
    path = tmp_path_factory.mktemp("zstd") / "rec.mcap"
    write_simulation(Simulator(model, FS, seed=12), path, DURATION_S)
    return path


def write_bag(path: Path, t: np.ndarray, data: np.ndarray, *, bag_time_scale: float = 1.0,
              frames: list[str] | None = None, storage: str = "mcap") -> Path:
    """Imu messages of the facility's four sensors: header stamps t + 1000 s, bag time (t * scale + 1000 s);
    frames[k]: sensor k's frame_id (default its name in lower case, as the simulator writes)."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    stamps = t + 1000.0
    log = np.round((t * bag_time_scale + 1000.0) * 1e9).astype(np.int64)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = [writer.add_connection(topic, "sensor_msgs/msg/Imu", typestore=TYPESTORE) for topic in TOPICS]
        raws = [ImuEncoder((frames or [s.name.lower() for s in FACILITY.sensors])[k]).encode_many(
            stamps, data[:, 3 * k:3 * k + 3]) for k in range(4)]
        for i, ns in enumerate(log.tolist()):
            for k, conn in enumerate(conns):
                writer.write(conn, ns, raws[k][i])
    return path


def analyze(bag: Path, capsys, *extra: str, json_out: Path | None = None) -> tuple[int, dict | None, str]:
    """`isolation-monitor analyze BAG` (in this process); exit status, the JSON document (if written), stderr."""
    json_out = json_out or bag.with_name(bag.name + ".json")
    code = main(["analyze", str(bag), *WINDOW, "--quiet", "--json", str(json_out), *extra])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, (json.loads(json_out.read_text()) if json_out.exists() else None), err


def mcap_records(path: Path) -> list[tuple[int, int, int]]:
    """(opcode, offset, length) of the records of an MCAP file's data section."""
    blob = path.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(blob) and blob[pos] != 0x0F:
        length = int.from_bytes(blob[pos + 1:pos + 9], "little")
        out.append((blob[pos], pos, length))
        pos += 9 + length
    return out


def copy_cut(src: Path, dst: Path, keep: float) -> Path:
    blob = src.read_bytes()
    dst.write_bytes(blob[:int(len(blob) * keep)])
    return dst


def test_nan_in_each_sensors_first_message_is_a_missing_sample_not_a_refused_bag(record, tmp_path, capsys):
    data = record.data.copy()
    data[0, :] = np.nan  # every sensor's first message: NaN (a driver's first read before the ADC settles)
    data[1, 4] = np.nan
    code, doc, err = analyze(write_bag(tmp_path / "nan", record.t, data), capsys)
    assert code == 0, err
    assert len(doc["windows"]) == 4 and doc["summary"]["complete"] is True
    assert "warning: A1: 1 message(s) with a NaN or infinite acceleration, counted as missing samples" in err
    assert "warning: A2: 2 message(s)" in err
    assert len(doc["summary"]["warnings"]) == 4


def test_corrupted_zstd_chunk_is_skipped_counted_and_the_rest_analysed(zstd_bag, tmp_path, capsys):
    chunks = [(pos, length) for op, pos, length in mcap_records(zstd_bag) if op == 0x06]
    assert len(chunks) >= 8
    blob = bytearray(zstd_bag.read_bytes())
    pos = chunks[len(chunks) // 2][0]
    # zeros over its zstd frame header, which zstd refuses whatever the data. Zeros in the middle of the
    # compressed data decoded without error in 1 of ~15 fresh-clone runs: the writer sets no chunk CRC and zstd no
    # frame checksum, so such damage shows only where the bytes cannot decode (that depends on the data's bits).
    data = pos + 9 + 8 + 8 + 8 + 4 + 4 + len("zstd") + 8  # op, length, times, size, crc, compression, records len
    assert blob[data:data + 4] == b"\x28\xb5\x2f\xfd"  # the zstd frame magic
    blob[data:data + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(blob))
    code, doc, err = analyze(bad, capsys)
    assert code == 2
    (line,) = err.splitlines()
    assert line.startswith("isolation-monitor analyze: error: ") and "1 damaged chunk(s) skipped" in line
    assert "ZstdError" in line and "the rest was read" in line
    lost = int(line.split("skipped, ")[1].split()[0])
    assert 0 < lost < 0.2 * 40_000
    assert doc["summary"]["complete"] is False and doc["summary"]["messages_read"] == 40_000 - lost
    assert len(doc["windows"]) == 4  # the chunk's ~30 s are a gap inside one window, not the end of the analysis


def test_mcap_cut_in_its_summary_is_read_whole_with_a_warning(zstd_bag, tmp_path, capsys):
    cut = copy_cut(zstd_bag, tmp_path / "cut.mcap", 0.9999)
    code, doc, err = analyze(cut, capsys)
    assert code == 0, err
    assert "warning: cut.mcap: summary section missing" in err and "all its messages were read" in err
    assert doc["summary"]["messages_read"] == 40_000 and len(doc["windows"]) == 4


def test_mcap_cut_in_half_is_analysed_up_to_the_cut_and_says_where_it_ends(zstd_bag, tmp_path, capsys):
    cut = copy_cut(zstd_bag, tmp_path / "cut.mcap", 0.5)
    code, doc, err = analyze(cut, capsys)
    assert code == 2
    (line,) = err.splitlines()
    assert "cut.mcap is cut short (no MCAP footer)" in line and "the part before the cut was read" in line
    read_s = float(line.split(" s after the first")[0].rsplit(", ", 1)[1])
    assert 150 < read_s < 250  # about half of the 400 s
    assert doc["summary"]["complete"] is False and len(doc["windows"]) == int((read_s + 1 / FS) // 100)
    assert doc["summary"]["duration_s"] == pytest.approx(read_s + 1 / FS, abs=0.05)


def test_mcap_cut_before_its_first_chunk_is_one_line_and_no_output(zstd_bag, tmp_path, capsys):
    cut = copy_cut(zstd_bag, tmp_path / "cut.mcap", 0.02)
    code, doc, err = analyze(cut, capsys)
    assert code == 2 and doc is None
    assert err.count("\n") == 1 and "cut short (no MCAP footer)" in err and "no complete message before the cut" in err


def test_folder_of_segments_with_a_cut_last_segment_analyses_all_that_is_readable(record, tmp_path, capsys):
    rec = tmp_path / "rec"
    rec.mkdir()
    half = len(record.t) // 2
    write_bag(rec / "rec_0000", record.t[:half], record.data[:half])
    second = write_bag(rec / "rec_0001", record.t[half:], record.data[half:])
    (file,) = second.glob("*.mcap")
    copy_cut(file, file, 0.6)  # the open segment of a recorder whose disk filled up
    code, doc, err = analyze(rec, capsys)
    assert code == 2 and "rec_0001.mcap is cut short" in err
    assert 2 <= len(doc["windows"]) <= 3 and doc["summary"]["messages_read"] > 20_000


def test_sqlite3_cut_short_is_one_line(record, tmp_path, capsys):
    bag = write_bag(tmp_path / "db", record.t, record.data, storage="sqlite3")
    (file,) = bag.glob("*.db3")
    cut = copy_cut(file, tmp_path / "cut.db3", 0.5)
    code, doc, err = analyze(cut, capsys)
    assert code == 2 and doc is None and err.count("\n") == 1 and "cut.db3: cannot open bag" in err


@pytest.mark.parametrize(("content", "expect"), [(b"", "seems to be empty"), (b"\x00" * 4096, "File magic"),
                                                 (b"PK\x03\x04" + bytes(600), "File magic")])
def test_empty_or_foreign_file_named_mcap_is_one_line(tmp_path, capsys, content, expect):
    bag = tmp_path / "x.mcap"
    bag.write_bytes(content)
    code, doc, err = analyze(bag, capsys)
    assert code == 2 and doc is None and err.count("\n") == 1 and expect in err


def test_bag_directory_with_a_garbage_metadata_yaml_is_read_from_its_file(record, tmp_path, capsys):
    bag = write_bag(tmp_path / "bag", record.t, record.data)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    code, doc, err = analyze(bag, capsys)
    assert code == 0 and len(doc["windows"]) == 4, err
    (line,) = err.splitlines()
    assert line.startswith("isolation-monitor analyze: warning: bag/metadata.yaml cannot be used (")
    assert line.endswith("read bag.mcap directly")


def test_recording_of_a_x60_replay_is_measured_by_its_header_stamps(record, tmp_path, capsys):
    """`replay --rate 60` recorded by `record`: 400 s of stamps arrive in 6.7 s of receive (bag) time."""
    code, doc, err = analyze(write_bag(tmp_path / "fast", record.t, record.data, bag_time_scale=1 / 60), capsys)
    assert code == 0, err
    assert doc["summary"]["duration_s"] == pytest.approx(DURATION_S, abs=1e-6) and len(doc["windows"]) == 4


def test_slow_replay_is_refused_by_its_stamps_not_by_its_long_bag_time(record, tmp_path, capsys):
    n = int(60 * FS)  # 60 s of stamps recorded over 240 s of bag time (replay --rate 0.25)
    code, doc, err = analyze(write_bag(tmp_path / "slow", record.t[:n], record.data[:n], bag_time_scale=4.0), capsys)
    assert code == 2 and doc is None
    assert "bag covers 60.0 s, shorter than one 100 s analysis window" in err


def test_sensor_carrying_another_sensors_frame_id_is_reported(record, tmp_path, capsys):
    bag = write_bag(tmp_path / "swapped", record.t, record.data, frames=["a3", "a2", "a1", "a4"])
    code, doc, err = analyze(bag, capsys)
    assert code == 0, err
    assert "warning: A1 (/isolation_block/a1/imu): carries frame_id 'a3', which is sensor A3's" in err
    assert "warning: A3 (/isolation_block/a3/imu): carries frame_id 'a1', which is sensor A1's" in err
    assert len(doc["windows"]) == 4


def test_frame_id_other_than_the_facility_declares_is_reported(record, tmp_path, capsys):
    text = default_facility_path().read_text().replace(
        "{name: A2, topic: isolation_block/a2/imu,", "{name: A2, topic: isolation_block/a2/imu, frame_id: a2_link,")
    facility = tmp_path / "declared.yaml"
    facility.write_text(text)
    bag = write_bag(tmp_path / "frames", record.t, record.data)  # A2's messages say 'a2'
    code, _doc, err = analyze(bag, capsys, "--facility", str(facility))
    assert code == 0, err
    n = len(record.t)
    assert f"warning: A2 (/isolation_block/a2/imu): frame_id 'a2' in {n} message(s), the facility says 'a2_link'" \
        in err
    assert err.count("warning:") == 1


def test_frame_id_changing_during_the_recording_is_reported(record, tmp_path, capsys):
    half = len(record.t) // 2
    rec = tmp_path / "rec"
    rec.mkdir()
    write_bag(rec / "rec_0000", record.t[:half], record.data[:half])
    write_bag(rec / "rec_0001", record.t[half:], record.data[half:], frames=["a1", "a2", "imu_link", "a4"])
    code, _, err = analyze(rec, capsys)
    assert code == 0, err
    assert f"A3 (/isolation_block/a3/imu): frame_id changes during the recording: 'a3' ({half}), 'imu_link'" in err


def test_damaged_bag_from_the_command_line_is_one_line_not_a_traceback(model, tmp_path):
    """The same zstd damage through the console script, as a user meets it (150 s: one window)."""
    bag = tmp_path / "short.mcap"
    write_simulation(Simulator(model, FS, seed=13), bag, 150.0)
    blob = bytearray(bag.read_bytes())
    _op, pos, _length = [r for r in mcap_records(bag) if r[0] == 0x06][2]
    blob[pos + 60:pos + 60 + 256] = b"\xff" * 256
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(blob))
    proc = subprocess.run([str(Path(sys.executable).parent / "isolation-monitor"), "analyze", str(bad), *WINDOW,
                           "--quiet"], capture_output=True, text=True, env=ENV, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1 and "damaged chunk(s) skipped" in proc.stderr
