"""isolation-monitor analyze end to end: the bundled healthy bag (MCAP, and the same messages in sqlite3), a
simulated degraded bag, damage, Ctrl-C and every bad input."""

from __future__ import annotations

import dataclasses
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from faults import started, wait_for_line
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from test_bags_read import corrupt_mcap, random_sensor_data, write_imu_bag

from isolation_monitor.cli import main
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.faults import apply_structural, parse_fault
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.config import default_facility_path, load_facility, share_dir
from isolation_monitor.io.history import History
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.status_names import DIAGNOSIS_STATUS_NAME
from isolation_monitor.topics import absolute

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FACILITY_PATH = default_facility_path()
FACILITY = load_facility(FACILITY_PATH)
FS = 25.0  # the bundled bags' rate
DURATION_S = 900.0
WINDOW = ["--window", "600", "--overlap", "0.5"]  # simulated stamps start at 50 s: windows 50-650 s, 350-950 s
BUNDLED = share_dir() / "bags" / "healthy_baseline.mcap"


def write_sim_bag(path: Path, facility, *, storage: str = "mcap", seed: int = 3, duration_s: float = DURATION_S,
                  shaker_on_s: float | None = None, fs: float = FS) -> Path:
    """Simulated response of `facility` as Imu messages on its topics (bag time = stamp + 0.5 ms)."""
    model = RigidBodyModel.from_facility(facility)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    encoders = [ImuEncoder(s.name.lower()) for s in facility.sensors]
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = [writer.add_connection(absolute(s.topic), "sensor_msgs/msg/Imu", typestore=TYPESTORE)
                 for s in FACILITY.sensors]
        running = None
        if shaker_on_s is not None:
            running = writer.add_connection("/shaker/running", "std_msgs/msg/Bool", typestore=TYPESTORE)
            writer.write(running, int(50e9), bytes(TYPESTORE.serialize_cdr(
                TYPESTORE.types["std_msgs/msg/Bool"](data=False), "std_msgs/msg/Bool")))
        for chunk in Simulator(model, fs, seed=seed).chunks(duration_s, 60.0):
            t = chunk.t + 50.0
            raws = [e.encode_many(t, chunk.data[:, 3 * k:3 * k + 3]) for k, e in enumerate(encoders)]
            for i, ns in enumerate(np.round(t * 1e9 + 5e5).astype(np.int64).tolist()):
                for k, conn in enumerate(conns):
                    writer.write(conn, ns, raws[k][i])
            if running is not None and t[0] <= 50.0 + shaker_on_s < t[-1] + 1 / fs:
                writer.write(running, int((50.0 + shaker_on_s) * 1e9), bytes(TYPESTORE.serialize_cdr(
                    TYPESTORE.types["std_msgs/msg/Bool"](data=True), "std_msgs/msg/Bool")))
    return path


def degraded_facility():
    """Every spring 20 % softer along x: surge drops ~10 % (ERROR), yaw ~3 % (WARN), the rest < 0.1 %."""
    supports = [dataclasses.replace(s, stiffness=s.stiffness * np.array([0.8, 1.0, 1.0])) for s in FACILITY.supports]
    return FACILITY.with_supports(supports)


def copy_to_sqlite3(src: Path, dst: Path) -> Path:
    """The same raw messages, bag times and types in a sqlite3 bag."""
    with AnyReader([src]) as reader, Writer(dst, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=TYPESTORE) for c in reader.connections}
        for c, t, raw in reader.messages():
            writer.write(conns[c.id], t, raw)
    return dst


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("analyze")
    return {"mcap": BUNDLED, "sqlite3": copy_to_sqlite3(BUNDLED, root / "healthy_sqlite3"),
            "degraded": write_sim_bag(root / "degraded", degraded_facility(), seed=4, shaker_on_s=700.0),
            "root": root}


def run_cli(args, capsys) -> tuple[int, str, str]:
    code = main(["analyze", *args])
    out, err = capsys.readouterr()
    return code, out, err


def analyze_json(bag: Path, tmp_path: Path, capsys, *extra: str) -> dict:
    out = tmp_path / f"{bag.name}.json"
    code, _, err = run_cli([str(bag), *WINDOW, "--json", str(out), "--quiet", *extra], capsys)
    assert code == 0, err
    return json.loads(out.read_text())


def levels(window: dict) -> dict[str, str]:
    return {d["name"]: d["level"] for d in window["diagnostics"]}


@pytest.fixture(scope="module")
def healthy(bags):
    """The healthy MCAP bag analysed once with --json and --out (the module's tests share it)."""
    out, out_bag = bags["root"] / "healthy.json", bags["root"] / "healthy_results"
    assert main(["analyze", str(bags["mcap"]), *WINDOW, "--json", str(out), "--out", str(out_bag), "--quiet"]) == 0
    return json.loads(out.read_text()), out_bag


def test_healthy_bag_is_all_ok_and_results_bag_is_readable(healthy):
    doc, out_bag = healthy
    t0 = doc["windows"][0]["start_s"]
    bounds = [x - t0 for w in doc["windows"] for x in (w["start_s"], w["end_s"])]
    assert bounds == pytest.approx([0, 600, 300, 900, 600, 1200], abs=0.05)
    for w in doc["windows"]:
        assert set(levels(w).values()) == {"OK"}, {k: v for k, v in levels(w).items() if v != "OK"}
        assert sorted(m["predicted_index"] for m in w["modes"] if m["predicted_index"]) == [1, 2, 3, 4, 5, 6]
        assert all(abs(m["deviation_pct"]) < 2 for m in w["modes"] if m["predicted_index"])
    assert doc["summary"]["isolation_ok"] is True and doc["summary"]["complete"] is True
    # 3 windows are far too few for a learnt baseline: the diagnosis compares with the model, and finds nothing
    assert [w["diagnosis"]["kind"] for w in doc["windows"]] == ["none"] * 3
    assert doc["diagnosis"] == doc["windows"][-1]["diagnosis"] and doc["diagnosis"]["reference"] == "model"
    assert doc["diagnosis"]["isolation_ok"] is True and doc["diagnosis"]["supports"] == []
    assert [d["level"] for d in doc["windows"][-1]["diagnostics"] if d["name"] == DIAGNOSIS_STATUS_NAME] \
        == ["OK"]
    with AnyReader([out_bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/diagnostics"] == 3 and counts["/isolation_monitor/isolation_ok"] == 3
        times = [t for c, t, _ in reader.messages() if c.topic == "/isolation_monitor/isolation_ok"]
    with AnyReader([BUNDLED]) as reader:
        first = next(reader.messages(connections=[c for c in reader.connections if c.msgtype.endswith("Imu")]))
        stamp = reader.deserialize(first[2], first[0].msgtype).header.stamp
        offset = first[1] - (stamp.sec * 1_000_000_000 + stamp.nanosec)
        end = reader.end_time
    assert times == [round(w["end_s"] * 1e9) + offset for w in doc["windows"]]  # on the input's timeline
    assert times[-1] <= end + 1e9


def test_mcap_and_sqlite3_give_identical_results(bags, healthy, tmp_path, capsys):
    a = healthy[0]
    b = analyze_json(bags["sqlite3"], tmp_path, capsys)
    assert a["windows"] == b["windows"]
    assert a["summary"]["storage"] == "mcap" and b["summary"]["storage"] == "sqlite3"


def test_degraded_bag_flags_the_right_modes_and_writes_a_report(bags, tmp_path, capsys):
    report = tmp_path / "report"
    doc = analyze_json(bags["degraded"], tmp_path, capsys, "--report", str(report))
    s = {m["index"]: m for m in doc["summary"]["modes"]}
    assert s[4]["worst_level"] == "ERROR" and s[4]["deviation_pct"] == pytest.approx(-10.5, abs=1.5)
    for i in (1, 2, 3, 5):
        assert s[i]["worst_level"] == "OK", s[i]
    assert s[6]["deviation_pct"] == pytest.approx(-3.2, abs=1.0)
    assert doc["summary"]["isolation_ok"] is False
    tags = [w["diagnostics"][-1]["values"]["tags"] for w in doc["windows"]]
    assert tags == ["", "shaker_running"]  # the shaker went on at 750 s, inside the second window only
    assert (report / "index.html").stat().st_size > 10_000
    assert len(list(report.glob("*.png"))) == 7  # with the diagnosis' z trend
    assert "<h2>Diagnosis</h2>" in (report / "index.html").read_text()


def test_damaged_chunk_is_skipped_and_the_windows_around_it_kept(bags, tmp_path, capsys):
    (file,) = bags["degraded"].glob("*.mcap")
    bad = corrupt_mcap(file, tmp_path / "bad.mcap", 0.8)  # damage at ~770 s: after the window ending at 650 s
    out, results = tmp_path / "partial.json", tmp_path / "partial_bag"
    code, _, err = run_cli([str(bad), *WINDOW, "--json", str(out), "--out", str(results)], capsys)
    assert code == 2
    assert err.count("\n") == 1 and "1 damaged chunk(s) skipped" in err and "OverflowError" in err
    doc = json.loads(out.read_text())  # the chunk (~30 s) is skipped: the second window has a gap, not an end
    assert len(doc["windows"]) == 2 and doc["summary"]["complete"] is False
    with AnyReader([results]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections}["/diagnostics"] == 2


@pytest.mark.parametrize("case", ["missing", "wrong_type", "other_facility", "empty", "truncated", "short"])
def test_bad_input_is_one_line_and_exit_2(case, tmp_path, capsys):
    topics = [absolute(s.topic) for s in FACILITY.sensors]
    bag = tmp_path / "bag"
    expect = {"missing": r"missing sensor topics .*a4/imu \(A4\)", "wrong_type": r"has type std_msgs/msg/Empty",
              "other_facility": r"does not match this bag", "empty": r"empty bag",
              "truncated": r"cut short \(no MCAP footer\).*: no complete message before the cut",
              "short": r"shorter than one 600 s analysis window"}[case]
    if case == "missing":
        write_imu_bag(bag, random_sensor_data(1.0, 50.0, topics=topics[:3]))
    elif case == "wrong_type":
        write_imu_bag(bag, random_sensor_data(1.0, 50.0, topics=topics[:3]), extra={topics[3]: "std_msgs/msg/Empty"})
    elif case == "other_facility":
        write_imu_bag(bag, random_sensor_data(1.0, 50.0, topics=["/lab/s1/imu"]))
    elif case == "empty":
        write_imu_bag(bag, {t: (np.zeros(0), np.zeros((0, 3))) for t in topics})
    elif case == "truncated":
        write_imu_bag(bag, random_sensor_data(20.0, 50.0))
        (file,) = bag.glob("*.mcap")
        file.write_bytes(file.read_bytes()[:file.stat().st_size // 2])
    else:
        write_imu_bag(bag, random_sensor_data(300.0, 20.0))
    json_out = tmp_path / "r.json"
    code, _, err = run_cli([str(bag), *WINDOW, "--json", str(json_out)], capsys)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("isolation-monitor analyze: error: ")
    assert re.search(expect, err), err
    assert not json_out.exists()  # nothing was analysed, so nothing pretends to be a result


def test_command_line_user_sees_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "analyze", str(tmp_path / "nope")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "no such bag" in proc.stderr


def test_ctrl_c_keeps_the_finished_windows(bags, tmp_path):
    out = tmp_path / "interrupted.json"
    cmd = [sys.executable, "-m", "isolation_monitor.cli", "analyze", str(bags["mcap"]), "--window", "100",
           "--overlap", "0", "--json", str(out)]
    with started(cmd) as proc:
        assert wait_for_line(proc.stdout, "window", 60) is not None  # the first of twelve windows is done
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    doc = json.loads(out.read_text())
    assert 1 <= len(doc["windows"]) < 12
    assert doc["summary"]["complete"] is False and doc["summary"]["error"] == "interrupted"


def test_a_bag_describing_another_facility_is_refused(tmp_path, capsys):
    text = FACILITY_PATH.read_text()
    other = tmp_path / "other.yaml"
    other.write_text(text.replace("name: spacecraft-shaker-350t", "name: other-block"))
    moved = tmp_path / "moved.yaml"
    moved.write_text(text.replace("position: [4.4, 2.2, 4.0]", "position: [4.0, 2.2, 4.0]"))
    code, _, err = run_cli([str(BUNDLED), "--facility", str(other)], capsys)
    assert code == 2 and "describes facility 'spacecraft-shaker-350t'" in err and err.count("\n") == 1
    code, _, err = run_cli([str(BUNDLED), "--facility", str(moved)], capsys)
    assert code == 2 and "describes sensors A1 at other positions" in err


def test_bundled_degraded_bag_flags_roll_with_a_tighter_frequency_threshold(tmp_path, capsys):
    """S07 lost half its vertical stiffness: truth roll -1.57 %, pitch and heave -0.65 %, the rest unchanged."""
    out = tmp_path / "s07.json"
    bag = share_dir() / "bags" / "degraded_S07.mcap"
    code, _, err = run_cli([str(bag), "--json", str(out), "--quiet", "--threshold", "frequency_warn_pct=1.0"], capsys)
    assert code == 0, err
    modes = {m["index"]: m for m in json.loads(out.read_text())["summary"]["modes"]}
    assert modes[2]["worst_level"] == "WARN" and modes[2]["deviation_pct"] == pytest.approx(-1.57, abs=0.4)
    assert all(modes[i]["worst_level"] == "OK" for i in (4, 5, 6))
    diagnosis = json.loads(out.read_text())["diagnosis"]  # the truth: S07 z stiffness -50 %
    assert diagnosis["kind"] == "support" and diagnosis["level"] == "ERROR" and diagnosis["isolation_ok"] is False
    top = diagnosis["supports"][0]
    assert (top["name"], top["axis"]) == ("S07", "z") and top["change_pct"] == pytest.approx(-50, abs=15)
    assert top["interval_pct"][0] < -50 < top["interval_pct"][1]
    code, _, err = run_cli([str(bag), "--threshold", "frequency_warn_pct"], capsys)
    assert code == 2 and "expected NAME=VALUE" in err


def test_bundled_sensor_fault_bag_is_never_a_structural_change(tmp_path, capsys):
    doc = analyze_json(share_dir() / "bags" / "sensor_faults.mcap", tmp_path, capsys)
    kinds = {w["diagnosis"]["kind"] for w in doc["windows"]}
    assert kinds <= {"sensor", "none"} and "sensor" in kinds, kinds
    assert all(w["diagnosis"]["supports"] == [] for w in doc["windows"])
    assert {s["name"] for s in doc["diagnosis"]["sensors"]} == {"A4"}  # its x axis is flipped


def test_a_bridge_is_diagnosed_within_one_window_and_opens_the_interlock(tmp_path, capsys):
    bridge = parse_fault("bridge:at=S20,kx=1e7", FACILITY)  # +20 % of the total x stiffness
    bag = write_sim_bag(tmp_path / "bridge", apply_structural(FACILITY, [bridge]), seed=5, duration_s=660.0)
    doc = analyze_json(bag, tmp_path, capsys)
    assert len(doc["windows"]) == 1
    d = doc["diagnosis"]
    assert d["kind"] == "bridge" and d["level"] == "ERROR" and d["isolation_ok"] is False, d["message"]
    assert d["supports"][0]["axis"] == "x" and d["supports"][0]["change_pct"] == pytest.approx(20, abs=5)
    assert d["frequency_limit_ok"] is True  # no mode crossed the limit: only the diagnosis sees the bridge
    assert doc["summary"]["isolation_ok"] is False and doc["summary"]["status"] == "ERROR"


def test_history_carries_the_diagnosis_across_runs(tmp_path, capsys):
    history = tmp_path / "history.sqlite"
    first = analyze_json(BUNDLED, tmp_path, capsys, "--history", str(history))
    second = analyze_json(BUNDLED, tmp_path, capsys, "--history", str(history))  # the same recording again
    assert first["summary"]["history_windows_restored"] == 0 and first["summary"]["history_windows_added"] == 3
    assert second["summary"]["history_windows_restored"] == 0  # nothing stored lies before the recording
    assert second["summary"]["history_windows_added"] == 0 and second["summary"]["history_windows_already"] == 3
    assert second["diagnosis"] == first["diagnosis"]
    with History(history, FACILITY.name) as stored:
        assert len(stored) == 3 and [d["kind"] for d in stored.diagnoses()] == ["none"] * 3
    code, _, err = run_cli([str(BUNDLED), "--history", str(BUNDLED), "--quiet"], capsys)
    assert code == 2 and "history" in err and "Traceback" not in err


def test_a_recording_with_a_two_day_gap_is_analysed_on_both_sides(tmp_path, capsys):
    """Segments days apart in one folder: windows on both sides, and no two days of NaN rows in between."""
    folder = tmp_path / "rec"
    folder.mkdir()
    write_imu_bag(folder / "rec_0000", random_sensor_data(700.0, 10.0, seed=10))
    after = {t: (s + 2 * 86400.0, x) for t, (s, x) in random_sensor_data(700.0, 10.0, seed=11).items()}
    write_imu_bag(folder / "rec_0001", after)
    out = tmp_path / "gap.json"
    code, _, err = run_cli([str(folder), "--window", "600", "--overlap", "0", "--json", str(out), "--quiet"], capsys)
    assert code == 0, err
    starts = [w["start_s"] for w in json.loads(out.read_text())["windows"]]
    assert len(starts) == 2 and starts[1] - starts[0] == pytest.approx(2 * 86400.0, abs=1.0)


def test_two_softened_corner_supports_are_named_as_both(tmp_path, capsys):
    # The documented example (issue 13): both -x corner supports at x0.2 on every axis were called a payload.
    faults = [parse_fault(spec, FACILITY) for spec in ("S01:k=0.2", "S02:k=0.2")]
    bag = write_sim_bag(tmp_path / "corners", apply_structural(FACILITY, faults), seed=6, duration_s=660.0)
    doc = analyze_json(bag, tmp_path, capsys)
    d = doc["diagnosis"]
    assert d["kind"] == "support", d["message"]
    top = [s for s in d["supports"] if s["probability"] == d["supports"][0]["probability"]][:2]
    named = {n for s in top for n in (s["name"], *s["equivalent"])}
    assert len(top) == 2 and {"S01", "S02"} <= named, d["message"]
    assert all(s["change_pct"] < -50 and s["interval_pct"][1] > s["interval_pct"][0] for s in top)
    assert d["since_s"] == pytest.approx(doc["windows"][0]["end_s"], abs=1.0)  # one window: the change is in it
