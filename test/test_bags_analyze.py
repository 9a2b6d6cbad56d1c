"""isolation-monitor analyze end to end on simulated bags: healthy, degraded, both storages, every bad input."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from test_bags_read import corrupt_mcap, random_sensor_data, write_imu_bag

from isolation_monitor.cli import main
from isolation_monitor.core.model import RigidBodyModel
from isolation_monitor.core.simulate import Simulator
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.ros.imu_codec import ImuEncoder

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FACILITY_PATH = default_facility_path()
FACILITY = load_facility(FACILITY_PATH)
FS = 200.0  # the facility's rate (at 50 Hz the close surge/sway pair is resolved less reliably)
DURATION_S = 900.0
WINDOW = ["--window", "600", "--overlap", "0.5"]  # stamps start at 50 s: windows 50-650 s and 350-950 s


def write_sim_bag(path: Path, facility, *, storage: str = "mcap", seed: int = 3, duration_s: float = DURATION_S,
                  shaker_on_s: float | None = None, fs: float = FS) -> Path:
    """Simulated response of `facility` as Imu messages on its topics (bag time = stamp + 0.5 ms)."""
    model = RigidBodyModel.from_facility(facility)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    encoders = [ImuEncoder(s.name.lower()) for s in facility.sensors]
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = [writer.add_connection(s.topic, "sensor_msgs/msg/Imu", typestore=TYPESTORE)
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


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("analyze")
    return {"mcap": write_sim_bag(root / "healthy_mcap", FACILITY),
            "sqlite3": write_sim_bag(root / "healthy_sqlite3", FACILITY, storage="sqlite3"),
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
    bounds = [x for w in doc["windows"] for x in (w["start_s"], w["end_s"])]
    assert bounds == pytest.approx([50, 650, 350, 950], abs=0.05)
    for w in doc["windows"]:
        assert set(levels(w).values()) == {"OK"}, {k: v for k, v in levels(w).items() if v != "OK"}
        assert sorted(m["predicted_index"] for m in w["modes"] if m["predicted_index"]) == [1, 2, 3, 4, 5, 6]
        assert all(abs(m["deviation_pct"]) < 2 for m in w["modes"] if m["predicted_index"])
    assert doc["summary"]["isolation_ok"] is True and doc["summary"]["complete"] is True
    with AnyReader([out_bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/diagnostics"] == 2 and counts["/isolation_monitor/isolation_ok"] == 2
        times = [t for c, t, _ in reader.messages() if c.topic == "/isolation_monitor/isolation_ok"]
    assert times == [round((w["end_s"]) * 1e9) + 500_000 for w in doc["windows"]]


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
    assert len(list(report.glob("*.png"))) == 6


def test_damaged_bag_keeps_the_windows_before_the_damage(bags, tmp_path, capsys):
    (file,) = bags["mcap"].glob("*.mcap")
    bad = corrupt_mcap(file, tmp_path / "bad.mcap", 0.8)  # damage at ~770 s: after the window ending at 650 s
    out, results = tmp_path / "partial.json", tmp_path / "partial_bag"
    code, _, err = run_cli([str(bad), *WINDOW, "--json", str(out), "--out", str(results)], capsys)
    assert code == 2
    assert err.count("\n") == 1 and "bag is damaged after" in err and "OverflowError" in err
    doc = json.loads(out.read_text())
    assert len(doc["windows"]) == 1 and doc["summary"]["complete"] is False
    with AnyReader([results]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections}["/diagnostics"] == 1


@pytest.mark.parametrize("case", ["missing", "wrong_type", "other_facility", "empty", "truncated", "short"])
def test_bad_input_is_one_line_and_exit_2(case, tmp_path, capsys):
    topics = [s.topic for s in FACILITY.sensors]
    bag = tmp_path / "bag"
    expect = {"missing": r"missing sensor topics .*a4/imu \(A4\)", "wrong_type": r"has type std_msgs/msg/Empty",
              "other_facility": r"does not match this bag", "empty": r"empty bag",
              "truncated": r"cannot open bag", "short": r"shorter than one 600 s analysis window"}[case]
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
