"""isolation-monitor analyze over an archive: bags and folders in the order of their header stamps, recordings
identified in worker processes (and on a real Dask LocalCluster) graded exactly as one process grades them, a bad
recording reported and skipped, the report's archive view, a rerun going on where the --history ends."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from faults import started, wait_for_line
from test_bags_read import random_sensor_data, write_imu_bag

from isolation_monitor.cli import main
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.faults import parse_faults
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.archive import find_bags, recordings, scan_bag
from isolation_monitor.io.bagwrite import DEFAULT_START_NS, write_simulation
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.history import History
from isolation_monitor.topics import absolute

FACILITY = load_facility(default_facility_path())
MODEL = RigidBodyModel.from_facility(FACILITY)
FS = 25.0
DAY_NS = 86_400 * 10**9
WINDOW = ["--window", "300", "--overlap", "0.5"]  # 3 windows in each 600 s recording


def simulate(path: Path, start_ns: int, duration_s: float, seed: int, fault: str | None = None) -> Path:
    sim = Simulator(MODEL, FS, seed=seed, faults=parse_faults([fault] if fault else [], FACILITY))
    write_simulation(sim, path, duration_s, start_ns=start_ns)
    return path


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """Three nights of 600 s, named against their time order: a folder with night 1 and night 2 (two continuing
    segments in a folder of their own) and a bag of the wrong sensors between them; night 3, with a bridge across
    S20 (+20 % of the x stiffness: frequency limits crossed in each 300 s window), given as a file."""
    root = tmp_path_factory.mktemp("archive")
    nights = root / "nights"
    nights.mkdir()
    simulate(nights / "z_first.mcap", DEFAULT_START_NS, 600.0, seed=1)
    segments = nights / "b_second"
    segments.mkdir()
    simulate(segments / "b_second_0000", DEFAULT_START_NS + DAY_NS, 300.0, seed=2)
    simulate(segments / "b_second_0001", DEFAULT_START_NS + DAY_NS + 300 * 10**9, 300.0, seed=3)
    third = simulate(root / "third.mcap", DEFAULT_START_NS + 2 * DAY_NS, 600.0, seed=5, fault="bridge:at=S20,kx=1e7")
    topics = [absolute(s.topic) for s in FACILITY.sensors]  # as bags store them
    wrong = {t: (s + 0.5 * DAY_NS * 1e-9 + DEFAULT_START_NS * 1e-9, x)
             for t, (s, x) in random_sensor_data(400.0, FS, topics=topics[:3]).items()}
    write_imu_bag(nights / "m_wrong_sensors", wrong)
    return {"root": root, "inputs": [str(third), str(nights)]}


def run(inputs, out: Path, capsys, *extra: str) -> tuple[int, dict, str, str]:
    code = main(["analyze", *inputs, *WINDOW, "--json", str(out), *extra])
    stdout, stderr = capsys.readouterr()
    return code, json.loads(out.read_text()), stdout, stderr


def without_workers(doc: dict) -> dict:
    """The document without what says where and how fast each recording was identified."""
    return {**doc, "recordings": [{k: v for k, v in r.items() if k != "identification"} for r in doc["recordings"]]}


def history_rows(path: Path) -> tuple[list, list]:
    with History(path, FACILITY.name) as h:
        return h.documents(), h.diagnoses()


@pytest.fixture(scope="module")
def serial(archive, tmp_path_factory):
    """The archive analysed by one process, one recording after the other (with a history and a report)."""
    out = tmp_path_factory.mktemp("serial")
    code = main(["analyze", *archive["inputs"], *WINDOW, "--jobs", "1", "--json", str(out / "a.json"), "--history",
                 str(out / "h.sqlite"), "--report", str(out / "report"), "--quiet"])
    return code, json.loads((out / "a.json").read_text()), out


def test_recordings_follow_the_stamps_and_continuing_bags_are_one(archive, serial):
    code, doc, _ = serial
    assert code == 2  # one bag could not be analysed: said, and the exit status says so
    names = [Path(r["name"].split(" ")[0]).name for r in doc["recordings"]]
    assert names == ["z_first.mcap", "b_second_0000", "third.mcap"]
    assert doc["recordings"][1]["bags"][1].endswith("b_second_0001") and len(doc["recordings"][1]["bags"]) == 2
    assert [r["windows"] for r in doc["recordings"]] == [3, 3, 3]
    starts = [w["start_s"] for w in doc["windows"]]
    assert starts == sorted(starts)
    second = starts[3:6]  # night 2: windows run across the boundary of its two segments, as in one bag
    assert second[1] - second[0] == pytest.approx(150.0, abs=0.1) and second[1] < starts[3] + 300.0 < second[2] + 300
    assert [b["bag"].endswith("m_wrong_sensors") for b in doc["skipped_bags"]] == [True]
    assert "missing sensor topics" in doc["skipped_bags"][0]["error"]
    assert doc["summary"]["recordings"] == 3 and doc["summary"]["bags_skipped"] == 1
    assert doc["summary"]["complete"] is False and "1 of 4 recordings" in doc["summary"]["error"]
    levels = [r["status"] for r in doc["recordings"]]
    assert levels[:2] == ["OK", "OK"] and levels[2] == "ERROR", levels  # bridged on night 3


def test_parallel_identification_grades_exactly_as_the_serial_run(archive, serial, tmp_path, capsys):
    _, alone, out = serial
    code, doc, _, err = run(archive["inputs"], tmp_path / "p.json", capsys, "--jobs", "2", "--history",
                            str(tmp_path / "h.sqlite"))
    assert code == 2
    lines = err.strip().splitlines()
    assert sum("skipped" in line and "m_wrong_sensors" in line for line in lines) == 1  # one line: which, why
    assert lines[-1].startswith("isolation-monitor analyze: error: 1 of 4 recordings")
    assert {r["identification"]["worker"] for r in doc["recordings"]} != set()  # identified in workers
    assert without_workers(doc) == without_workers(alone)  # window for window, diagnosis for diagnosis
    assert history_rows(tmp_path / "h.sqlite") == history_rows(out / "h.sqlite")


def test_the_report_shows_the_archive(serial):
    _, doc, out = serial
    page = (out / "report" / "index.html").read_text()
    assert "<h2>Archive: 3 recordings</h2>" in page
    strip = page.split("<h2>Archive")[1].split("</table>")[0]
    errors = sum(r["status"] == "ERROR" for r in doc["recordings"])
    assert strip.count("<td title=") == 3 and strip.count("#c62828") == errors >= 1  # one cell per recording
    assert "Frequency trend over the archive" in page


def test_identification_on_a_dask_local_cluster_grades_as_the_serial_run(archive, serial, tmp_path, capsys):
    distributed = pytest.importorskip("distributed", reason="the dask extra (isolation_monitor[dask]) is missing")
    _, alone, _ = serial
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        code, doc, _, _ = run(archive["inputs"], tmp_path / "d.json", capsys, "--scheduler", cluster.scheduler_address,
                              "--history", str(tmp_path / "h.sqlite"))
    assert code == 2
    assert len({r["identification"]["worker"] for r in doc["recordings"]}) >= 1
    assert without_workers(doc) == without_workers(alone)


def test_a_rerun_skips_the_recordings_already_in_the_history(archive, serial, tmp_path, capsys):
    """Run twice: the second run says once per recording that the history holds it, reads no sensor message and
    adds nothing; the bad bag is still reported."""
    _, _, out = serial
    shutil.copy(out / "h.sqlite", tmp_path / "h.sqlite")
    code, doc, _, err = run(archive["inputs"], tmp_path / "again.json", capsys, "--jobs", "2", "--history",
                            str(tmp_path / "h.sqlite"))
    assert code == 2 and "m_wrong_sensors" in err
    assert err.count("already in the history (3 windows") == 3
    assert doc["summary"]["recordings_in_history"] == 3 and len(doc["recordings_in_history"]) == 3
    assert doc["summary"]["messages_read"] == 0 and doc["windows"] == [] and doc["recordings"] == []
    assert history_rows(tmp_path / "h.sqlite") == history_rows(out / "h.sqlite")


def test_an_interrupted_run_resumes_to_the_history_of_one_uninterrupted_run(archive, serial, tmp_path):
    """SIGINT to the command half-way through night 2, then the same command again (on worker processes): the
    rerun skips night 1, adds only the windows night 2 still lacks, and the history holds the same rows as one
    uninterrupted run's."""
    _, _, out = serial
    history = tmp_path / "h.sqlite"
    command = [sys.executable, "-m", "isolation_monitor.cli", "analyze", *archive["inputs"], *WINDOW, "--history",
               str(history)]
    with started([*command, "--jobs", "1", "--json", str(tmp_path / "cut.json")]) as proc:
        # night 2's first window is in the history
        assert wait_for_line(proc.stdout, "recording 2/3", 120) is not None
        assert wait_for_line(proc.stdout, "window", 120) is not None
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    cut = len(history_rows(history)[0])
    assert 4 <= cut < 9
    again = subprocess.run([*command, "--jobs", "2", "--json", str(tmp_path / "rest.json")],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 2, again.stderr  # the bad bag, still
    # night 1 is in the history: the rerun's first recording is still the archive's second
    assert "recording 1/" not in again.stdout and f"recording {2 + (cut == 6)}/3" in again.stdout
    assert again.stderr.count("already in the history (") == 1 + (cut == 6)
    doc = json.loads((tmp_path / "rest.json").read_text())
    assert doc["summary"]["history_windows_added"] == 9 - cut
    assert history_rows(history) == history_rows(out / "h.sqlite")


def test_bags_are_grouped_by_their_stamps_not_their_names(tmp_path):
    """Segments that continue each other form one recording whatever their names; a gap longer than a window
    (the gap rule restarts the pipeline there anyway) starts the next."""
    data = random_sensor_data(30.0, 10.0, seed=1)
    folder = tmp_path / "day"
    folder.mkdir()
    for name, shift in (("c", 0.0), ("a", 30.0), ("b", 30.0 + 30.0 + 40.0)):  # b starts 40 s after a ends
        write_imu_bag(folder / name, {t: (s + shift, x) for t, (s, x) in data.items()})
    (tmp_path / "nested" / "deeper").mkdir(parents=True)
    shutil.copytree(folder / "c", tmp_path / "nested" / "deeper" / "c")
    paths = find_bags([folder, tmp_path / "nested", folder / "a"])
    assert [p.name for p in paths] == ["a", "b", "c", "c"]  # the folder's bags, then the nested one; once each
    spans = [scan_bag(p, FACILITY) for p in paths[:3]]
    assert [[b.path.name for b in r.bags] for r in recordings(spans, gap_s=60.0)] == [["c", "a", "b"]]
    assert [[b.path.name for b in r.bags] for r in recordings(spans, gap_s=30.0)] == [["c", "a"], ["b"]]
    assert np.isclose(recordings(spans, gap_s=30.0)[0].duration_s, 60.0 + 1e-4 * 3, atol=1e-3)
