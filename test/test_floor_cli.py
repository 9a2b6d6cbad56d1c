"""Floor sensors as a user meets them: facility mistakes as one line (exit 2), and a simulated MCAP bag with floor
topics and a shaker test through `analyze --json` and `--report`."""

import json

import pytest
import yaml
from rosbags.highlevel import AnyReader

from isolation_monitor.cli import main
from isolation_monitor.io.config import default_facility_path, load_yaml, share_dir
from isolation_monitor.status_names import EFFECTIVENESS_STATUS_NAME, ISOLATION_STATUS_NAME

FLOOR_FILE = share_dir() / "config" / "facilities" / "spacecraft_shaker_350t_floor.yaml"


def _floor_mapping() -> dict:
    return load_yaml(FLOOR_FILE)


def _with(change):
    def mutate():
        m = _floor_mapping()
        change(m)
        return m
    return mutate


BAD = {
    "floor name of a block sensor": (_with(lambda m: m["floor_sensors"][1].update(name="A3")),
                                     "floor_sensors[1].name", "name 'A3' is also that of sensors[2] (on the block)"),
    "floor topic of a block sensor": (_with(lambda m: m["floor_sensors"][0].update(topic="/isolation_block/a1/imu")),
                                      "floor_sensors[0].topic", "also that of sensors[0]"),
    "duplicate floor name": (_with(lambda m: m["floor_sensors"][1].update(name="F1")), "floor_sensors[1].name",
                             "duplicate name 'F1'"),
    "misspelt floor key": (_with(lambda m: m["floor_sensors"][0].update(positon=[0, 0, 0])),
                           "floor_sensors[0].positon", "did you mean 'position'?"),
    "misspelt top key": (_with(lambda m: m.update(floor_sensor=m.pop("floor_sensors"))), "floor_sensor",
                         "did you mean 'floor_sensors'?"),
    "overdamped foundation": (_with(lambda m: m["foundation"].update(damping_ratio=[0.2, 0.2, 1.5])),
                              "foundation.damping_ratio[2]", "must be below 1"),
    "foundation without mass": (_with(lambda m: m["foundation"].pop("mass")), "foundation",
                                "missing required key 'mass'"),
    "zero foundation stiffness": (_with(lambda m: m["foundation"].update(stiffness=[1e9, 0, 1e9])),
                                  "foundation.stiffness[1]", "must be positive"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_floor_facility_is_one_line_exit_2(case, tmp_path, capsys):
    mutate, key, problem = BAD[case]
    path = tmp_path / "f.yaml"
    path.write_text(yaml.safe_dump(mutate(), sort_keys=False), encoding="utf-8")
    assert main(["model", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"isolation-monitor model: error: {path}: {key}: ") and problem in err


def test_floor_keys_are_optional(tmp_path, capsys):
    m = _floor_mapping()
    del m["floor_sensors"], m["foundation"]
    path = tmp_path / "f.yaml"
    path.write_text(yaml.safe_dump(m, sort_keys=False), encoding="utf-8")
    assert main(["model", str(path), "--json"]) == 0
    mine = json.loads(capsys.readouterr().out)["modes"]
    assert main(["model", str(default_facility_path()), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["modes"] == mine


@pytest.fixture(scope="module")
def shaker_bag(tmp_path_factory):
    """8 min at 50 Hz: ambient, then a random shaker test from 250 s (not on a window edge)."""
    out = tmp_path_factory.mktemp("floor") / "run.mcap"
    assert main(["simulate", str(FLOOR_FILE), "--duration", "480", "--rate", "50", "--shaker", "random",
                 "--shaker-force", "5000", "--shaker-start", "250", "--out", str(out), "--quiet", "--seed", "2"]) == 0
    return out


def test_simulated_bag_carries_floor_imu_topics(shaker_bag):
    with AnyReader([shaker_bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/isolation_floor/f1/imu"] == counts["/isolation_floor/f2/imu"] == counts[
        "/isolation_block/a1/imu"] == 480 * 50


def test_analyze_json_reports_measured_and_predicted_effectiveness(shaker_bag, tmp_path, capsys):
    doc_path = tmp_path / "out.json"
    assert main(["analyze", str(shaker_bag), "--facility", str(FLOOR_FILE), "--window", "120", "--json",
                 str(doc_path), "--report", str(tmp_path / "rep"), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "effectiveness: predicted worst" in printed and "meets the requirement" in printed
    doc = json.loads(doc_path.read_text())
    eff = doc["effectiveness"]
    assert eff["requirement_db"] == -20.0 and eff["floor_sensors"] == ["F1", "F2"]
    assert eff["predicted"]["worst_frequency_hz"] == pytest.approx(5.0) and not eff["predicted"]["meets_requirement"]
    rows = eff["measured"]["windows"]
    assert len(rows) == len(doc["windows"]) == 7
    ambient = [r for r in rows if r["shaker"] == "ambient"]
    running = [r for r in rows if r["shaker"] == "running"]
    assert len(ambient) == 3 and len(running) == 4
    assert all(r["meets_requirement"] is None and r["band_db"] > -20 for r in ambient)
    assert all(r["meets_requirement"] is True and r["band_db"] < -30 for r in running)
    assert all(r["band_hz"] == [5.0, 20.0] for r in rows)
    summary = eff["measured"]["summary"]
    assert summary["meets_requirement"] is True and summary["shaker_windows"] == 4
    assert doc["windows"][-1]["isolation"]["floor_sensors"] == ["F1", "F2"]
    # each window carries the status the deviation_monitor publishes, just before the isolation status
    first, last = ([d for d in w["diagnostics"] if d["name"] == EFFECTIVENESS_STATUS_NAME]
                   for w in (doc["windows"][0], doc["windows"][-1]))
    assert first[0]["level"] == "OK" and "not graded" in first[0]["message"]
    assert last[0]["level"] == "OK" and "meets -20 dB" in last[0]["message"]
    assert doc["windows"][-1]["diagnostics"][-1]["name"] == ISOLATION_STATUS_NAME
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "Isolation effectiveness" in page and (tmp_path / "rep" / "effectiveness.png").is_file()


def test_same_bag_with_the_reference_facility_ignores_the_floor(shaker_bag, tmp_path, capsys):
    doc_path = tmp_path / "out.json"
    assert main(["analyze", str(shaker_bag), "--window", "120", "--json", str(doc_path), "--quiet"]) == 0
    doc = json.loads(doc_path.read_text())
    assert doc["effectiveness"]["measured"] is None and "isolation" not in doc["windows"][0]
    assert "not measured (no floor sensors" in capsys.readouterr().out


def test_moved_floor_sensor_does_not_match_the_bag(shaker_bag, tmp_path, capsys):
    m = _floor_mapping()
    m["floor_sensors"][0]["position"] = [6.5, 0.0, 4.0]
    path = tmp_path / "moved.yaml"
    path.write_text(yaml.safe_dump(m, sort_keys=False), encoding="utf-8")
    assert main(["analyze", str(shaker_bag), "--facility", str(path), "--window", "120", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sensors F1 at other positions" in err
