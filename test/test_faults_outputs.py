"""Fault campaign v2, offline (docs/reliability.md, issue 24): histories that are not ours or hold other data with the
same stamps, failed history writes, output paths that collide, are devices or symlinks, a --rate the stamps deny,
silent sensors, empty and repeated input paths. Real bags (rosbags), real files, the command line in-process."""

from __future__ import annotations

import hashlib
import json
import resource
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest
from fault_bags import FACILITY, write_faulty_bag
from faults import ENV, command
from rosbags.rosbag2 import StoragePlugin

from isolation_monitor.cli import main
from isolation_monitor.io.history import History, HistoryError

FS = 25.0
WINDOW = ["--window", "300"]


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """450 s at 25 Hz: two 300 s windows."""
    return write_faulty_bag(tmp_path_factory.mktemp("out") / "bag", duration_s=450.0)


@pytest.fixture(scope="module")
def other_bag(tmp_path_factory):
    """Another recording (another seed) whose stamps are those of `bag`: sensors stamping time since boot."""
    return write_faulty_bag(tmp_path_factory.mktemp("other") / "bag", duration_s=450.0, seed=11)


@pytest.fixture(scope="module")
def db3_bag(tmp_path_factory):
    path = write_faulty_bag(tmp_path_factory.mktemp("db3") / "rec", duration_s=60.0, storage=StoragePlugin.SQLITE3)
    return next(path.glob("*.db3"))


def analyze(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["analyze", *map(str, args), "--quiet"])
    out, err = capsys.readouterr()
    return code, out, err


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def sidecars(path: Path) -> list[Path]:
    return [p for p in (path.with_name(path.name + s) for s in ("-journal", "-wal", "-shm")) if p.exists()]


# -- histories that are not ours ----------------------------------------------------------------------------------

def test_a_rosbag2_db3_given_as_history_is_refused_untouched(capsys, bag, db3_bag, tmp_path):
    before = digest(db3_bag)
    out = tmp_path / "r.json"
    code, _, err = analyze(capsys, bag, *WINDOW, "--history", db3_bag, "--json", out)
    assert code == 2 and "not a history of isolation_monitor" in err and "rosbag2 recording?" in err, err
    assert err.count("\n") == 1 and digest(db3_bag) == before and not sidecars(db3_bag)
    assert not out.exists()  # refused before the analysis


@pytest.mark.parametrize("kind", ["text", "other sqlite", "zeros", "folder", "/dev/null"])
def test_a_file_that_is_no_history_is_refused_before_anything_is_written(capsys, bag, tmp_path, kind):
    path = tmp_path / "h.sqlite"
    if kind == "text":
        path.write_text("window,start\n1,2\n" * 50)
    elif kind == "other sqlite":
        db = sqlite3.connect(path)
        db.execute("CREATE TABLE accounts (id INTEGER, name TEXT)")
        db.commit()
        db.close()
    elif kind == "zeros":
        path.write_bytes(bytes(8192))
    elif kind == "folder":
        path.mkdir()
    else:
        path = Path("/dev/null")
    before = None if path.is_dir() or kind == "/dev/null" else digest(path)
    code, _, err = analyze(capsys, bag, *WINDOW, "--history", path)
    assert code == 2 and err.count("\n") == 1, err
    assert ("not a history" in err or "cannot use as a history" in err or "not a file" in err
            or "not a regular file" in err), err
    if before is not None:
        assert digest(path) == before and not sidecars(path)
    if kind == "/dev/null":
        assert Path("/dev/null").is_char_device()


def test_a_history_of_another_facility_or_newer_schema_is_refused_without_a_write(tmp_path):
    path = tmp_path / "h.sqlite"
    History(path, FACILITY.name).close()
    before = digest(path)
    with pytest.raises(HistoryError, match="history of facility"):
        History(path, "another block")
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value = '9' WHERE key = 'schema'")
    db.commit()
    db.close()
    before = digest(path)
    with pytest.raises(HistoryError, match="history schema 9"):
        History(path, FACILITY.name)
    assert digest(path) == before and not sidecars(path)


def test_a_new_history_in_a_new_folder_is_created(capsys, bag, tmp_path):
    path = tmp_path / "new" / "deeper" / "h.sqlite"
    code, _, err = analyze(capsys, bag, *WINDOW, "--history", path)
    assert code == 0, err
    with History(path, FACILITY.name) as h:
        assert len(h) == 2


# -- history keyed by content ---------------------------------------------------------------------------------------

def test_another_recording_with_the_same_stamps_is_never_taken_for_stored_data(capsys, bag, other_bag, tmp_path):
    """Before: 'already in the history, 0 windows added', rc 0: its windows never reached the trend."""
    history, out = tmp_path / "h.sqlite", tmp_path / "r.json"
    assert analyze(capsys, bag, *WINDOW, "--history", history)[0] == 0
    code, _, err = analyze(capsys, other_bag, *WINDOW, "--history", history, "--json", out)
    assert code == 2 and "with other content" in err and "2 window(s) not stored in the history" in err, err
    doc = json.loads(out.read_text())
    assert len(doc["windows"]) == 2 and doc["summary"]["complete"] is False  # graded and written, said
    with History(history, FACILITY.name) as h:
        assert len(h) == 2  # the first recording's, untouched
    # the first recording again: the same content, quietly known
    code, outp, err = analyze(capsys, bag, *WINDOW, "--history", history)
    assert code == 0 and "0 windows added, 2 not added (already in the history" in outp, err


def test_an_archive_rerun_skips_only_recordings_whose_content_is_stored(capsys, bag, other_bag, tmp_path):
    """An archive (two recordings) into a history, then another archive whose first recording has the same stamps
    and other data: before, both were 'already in the history' (stamps only) and its windows never reached the
    trend. Now the recording's first window is identified again and compared: the other data is analysed (and
    refused by the history, said), the unchanged recording is skipped."""
    later = write_faulty_bag(tmp_path / "later", duration_s=450.0, seed=5, stamps=lambda k, t: t + 2000.0)
    history = tmp_path / "h.sqlite"
    code, _, err = analyze(capsys, bag, later, *WINDOW, "--history", history)
    assert code == 0, err
    code, _, err = analyze(capsys, bag, later, *WINDOW, "--history", history)
    assert code == 0 and err.count("already in the history") == 2, err  # the same archive: both skipped
    code, _, err = analyze(capsys, other_bag, later, *WINDOW, "--history", history)
    assert code == 2 and "with other content" in err and "2 window(s) not stored in the history" in err, err
    assert err.count("already in the history") == 1, err  # `later` only
    with History(history, FACILITY.name) as h:
        assert len(h) == 4  # the first archive's, untouched


def test_a_history_locked_by_another_writer_fails_the_run(bag, tmp_path):
    """A second writer holds the history's write lock for the whole run: each window waits sqlite's 5 s, is not
    stored, and the exit status says so (before: warnings, rc 0, windows lost)."""
    history = tmp_path / "h.sqlite"
    History(history, FACILITY.name).close()
    db = sqlite3.connect(history, isolation_level=None)
    db.execute("BEGIN IMMEDIATE")
    try:
        proc = subprocess.run(command("isolation-monitor", "analyze", str(bag), *WINDOW, "--history", str(history),
                                      "--quiet"), capture_output=True, text=True, env=ENV, timeout=180)
    finally:
        db.execute("ROLLBACK")
        db.close()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "database is locked" in proc.stderr and "not stored in the history" in proc.stderr


def _limit_file_size(limit: int):
    def set_limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG) instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return set_limit


def test_a_full_disk_while_writing_the_history_fails_the_run(bag, tmp_path):
    """Files may not grow past 40 kB (RLIMIT_FSIZE: what a full disk does to a write): the history's writes fail,
    the run's status is not 0 and says why (before: warnings, rc 0)."""
    history = tmp_path / "h.sqlite"
    History(history, FACILITY.name).close()  # 36 kB: opened fine, then its write-ahead log hits the limit
    proc = subprocess.run(command("isolation-monitor", "analyze", str(bag), *WINDOW, "--history", str(history),
                                  "--quiet"), capture_output=True, text=True, env=ENV, timeout=180,
                          preexec_fn=_limit_file_size(40_000))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "window(s) not stored in the history" in proc.stderr and "cannot store the window" in proc.stderr


# -- output paths ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [
    ["--json", "{t}/x", "--out", "{t}/x"],
    ["--json", "{t}/x", "--history", "{t}/x"],
    ["--out", "{t}/x", "--history", "{t}/x"],
    ["--json", "{t}/x", "--report", "{t}/x"],
    ["--json", "{t}/link", "--out", "{t}/x"],  # the link points at x
    ["--json", "{mcap}"],
])
def test_colliding_outputs_are_refused_before_the_analysis(capsys, bag, tmp_path, argv):
    """Before: `--json X --out X` was found only at the end, the results lost."""
    mcap = next(bag.glob("*.mcap"))
    (tmp_path / "link").symlink_to(tmp_path / "x")
    argv = [a.replace("{t}", str(tmp_path)).replace("{mcap}", str(mcap)) for a in argv]
    before = digest(mcap)
    t0 = time.monotonic()
    code, _, err = analyze(capsys, mcap, *WINDOW, *argv)
    assert code == 2 and err.count("\n") == 1, err
    assert "the same file as" in err or "would overwrite the input" in err, err
    assert time.monotonic() - t0 < 5.0  # refused before any reading
    assert digest(mcap) == before and not (tmp_path / "x").is_file()


def test_json_to_dev_full_is_refused_by_name_before_the_analysis(capsys, bag):
    code, _, err = analyze(capsys, bag, *WINDOW, "--json", "/dev/full")
    assert code == 2 and "--json /dev/full" in err and "character device" in err and err.count("\n") == 1, err


def test_json_onto_a_symlink_writes_its_target_and_keeps_the_link(capsys, bag, tmp_path):
    target = tmp_path / "data" / "result.json"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "latest.json"
    link.symlink_to(target)
    code, _, err = analyze(capsys, bag, *WINDOW, "--json", link)
    assert code == 0, err
    assert link.is_symlink() and json.loads(target.read_text())["windows"]
    assert [p.name for p in target.parent.iterdir()] == ["result.json"]  # no temporary file left


def test_json_onto_an_existing_folder_is_refused(capsys, bag, tmp_path):
    code, _, err = analyze(capsys, bag, *WINDOW, "--json", tmp_path)
    assert code == 2 and "is a folder, not a file" in err, err


def test_a_json_that_cannot_be_written_leaves_the_old_file_whole(bag, tmp_path):
    """The JSON is written to a temporary file and renamed: a write that fails part-way (files limited to 20 kB)
    leaves the previous JSON as it was, and says which file."""
    out = tmp_path / "r.json"
    out.write_text('{"old": true}')
    proc = subprocess.run(command("isolation-monitor", "analyze", str(bag), *WINDOW, "--json", str(out), "--quiet"),
                          capture_output=True, text=True, env=ENV, timeout=180, preexec_fn=_limit_file_size(20_000))
    assert proc.returncode == 2 and f"--json {out}: cannot write" in proc.stderr, proc.stderr
    assert json.loads(out.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


# -- calibrate's outputs ------------------------------------------------------------------------------------------

def test_calibrate_out_onto_a_symlink_writes_its_target(tmp_path, bag):
    target = tmp_path / "asbuilt" / "block.yaml"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "current.yaml"
    link.symlink_to(target)
    proc = subprocess.run(command("isolation-monitor", "calibrate", str(bag), *WINDOW, "--out", str(link), "--force",
                                  "--quiet"), capture_output=True, text=True, env=ENV, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert link.is_symlink() and "calibrated" in target.read_text().lower()


@pytest.mark.parametrize("argv", [
    ["--out", "/dev/full", "--force"],
    ["--out", "{tmp}/a.yaml", "--json", "{tmp}/a.yaml"],
    ["--out", "{tmp}/a.yaml", "--report", "{tmp}/notes.txt"],
])
def test_calibrate_refuses_a_device_or_colliding_outputs_before_reading(capsys, tmp_path, bag, argv):
    (tmp_path / "notes.txt").write_text("a file where the report folder should go")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    t0 = time.monotonic()
    code = main(["calibrate", str(bag), *WINDOW, *argv, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "character device" in err or "the same file as" in err or "exists and is not a folder" in err, err
    assert time.monotonic() - t0 < 5.0 and not (tmp_path / "a.yaml").exists()
    assert Path("/dev/full").is_char_device()


# -- inputs -------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [["analyze", ""], ["analyze", "  "], ["calibrate", "", "--out", "x.yaml"],
                                  ["analyze", "BAG", "--facility", ""]])
def test_an_empty_path_is_refused_not_read_as_the_current_folder(capsys, tmp_path, bag, argv, monkeypatch):
    argv = [str(bag) if a == "BAG" else a for a in argv]
    monkeypatch.chdir(tmp_path)
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and "an empty path (an unset variable?)" in err and err.count("\n") == 1, err


@pytest.mark.parametrize("spelling", ["same", "dot", "symlink"])
def test_the_same_bag_twice_is_refused(capsys, tmp_path, bag, spelling):
    second = {"same": str(bag), "dot": f"{bag.parent}/./{bag.name}"}.get(spelling)
    if spelling == "symlink":
        (tmp_path / "alias").symlink_to(bag)
        second = str(tmp_path / "alias")
    for cmd in (["analyze", str(bag), second, "--quiet"], ["calibrate", str(bag), second, "--out",
                                                            str(tmp_path / "a.yaml")]):
        code = main(cmd)
        err = capsys.readouterr().err
        assert code == 2 and "given twice" in err and "each recording counts once" in err, err


# -- the rate -------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("rate", ["50", "10", "26.5", "23"])
def test_a_rate_the_stamps_deny_is_refused(capsys, bag, rate):
    """Before: --rate 50 on this 25 Hz bag graded OK with every channel half gaps; --rate 10 dropped 72 000
    samples as duplicate stamps, OK. Beyond 5 % of the stamps' rate: one line, exit 2."""
    code, _, err = analyze(capsys, bag, *WINDOW, "--rate", rate)
    assert code == 2 and err.count("\n") == 1, err
    assert f"--rate {float(rate):g} Hz disagrees with the 25 Hz" in err


def test_a_rate_within_the_tolerance_is_used(capsys, bag, tmp_path):
    out = tmp_path / "r.json"
    code, _, err = analyze(capsys, bag, *WINDOW, "--rate", "25.5", "--json", out)
    assert code == 0, err
    assert json.loads(out.read_text())["summary"]["sample_rate_hz"] == 25.5


# -- silent sensors -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mute", [(1, 2, 3), (0, 1, 2, 3)])
def test_one_sensor_of_four_is_named_with_the_silent_ones(capsys, tmp_path, mute):
    """Before: 'no complete 100 s window in 400.0 s of data (gaps?); use a shorter --window'."""
    bag = write_faulty_bag(tmp_path / "mute", duration_s=400.0, mute=mute)
    silent = ", ".join(FACILITY.sensors[i].name for i in mute)
    for cmd in (["analyze", str(bag), "--window", "100", "--quiet"],
                ["calibrate", str(bag), "--window", "100", "--out", str(tmp_path / "a.yaml"), "--quiet"]):
        code = main(cmd)
        err = capsys.readouterr().err
        assert code == 2, err
        if len(mute) < 4:
            assert f"sensor(s) {silent} recorded no message (only A1 did)" in err, err
        else:
            assert "no messages on the facility's sensor topics" in err or "recorded no message" in err, err


def test_a_silent_sensor_beside_three_good_ones_is_a_warning_and_the_others_identify(capsys, tmp_path):
    bag = write_faulty_bag(tmp_path / "mute", duration_s=450.0, mute=(2,))
    code, _, err = analyze(capsys, bag, *WINDOW, "--json", tmp_path / "r.json")
    assert code == 0, err
    assert "A3: no message in the recording (silent sensor(s))" in err
    assert len(json.loads((tmp_path / "r.json").read_text())["windows"]) == 2


def test_a_wrong_message_type_on_a_sensor_topic_is_named(capsys, tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / "wrong"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for s in FACILITY.sensors:
            typ = "std_msgs/msg/String" if s.name == "A4" else "sensor_msgs/msg/Imu"
            w.add_connection("/" + s.topic.lstrip("/"), typ, typestore=ts)
    code = main(["analyze", str(path), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "has type std_msgs/msg/String, expected sensor_msgs/msg/Imu" in err, err
