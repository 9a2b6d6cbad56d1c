"""One continuous recording identified in parts (worker processes, a Dask LocalCluster) gives the serial run's
windows, diagnoses, counts and history rows: a real recording of two continuing MCAP files with a gap of missing
samples and a wild stamp inside, cut into parts whose boundaries are checked by the stream's state digest."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from fault_bags import TYPESTORE
from rosbags.rosbag2 import StoragePlugin, Writer

from isolation_monitor import offline, split
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.pipeline import PipelineConfig
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.analysis import Analysis, document
from isolation_monitor.io.archive import find_bags, recordings, scan_bag
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.history import History
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.topics import absolute

FACILITY = load_facility(default_facility_path())
MODEL = RigidBodyModel.from_facility(FACILITY)
FS = 25.0
T0 = 1000.0
CONFIG = PipelineConfig(window_s=120.0, overlap=0.5)
# chunks of 2000 messages (20 s of 4 sensors at 25 Hz), parts of at least 6 of them: a few parts per job
SPLIT = split.Splitting(chunk_messages=2000, min_chunks=6, parts_per_job=3, warmup_chunks=3)
GAP = (500.0, 530.0)  # no sensor sent anything: a gap of missing rows shorter than a window
WILD = 700.0  # A2's stamp at this time is an hour ahead: dropped as a 'stamp jump'


def write_recording(folder: Path, duration_s: float = 1200.0, split_at_s: float = 640.0) -> list[Path]:
    """A simulated recording in two continuing MCAP bags (rosbag2 split by size), with the gap and the wild stamp."""
    encoders = [ImuEncoder(s.name.lower()) for s in FACILITY.sensors]
    sim = next(iter(Simulator(MODEL, FS, seed=11).chunks(duration_s, duration_s)))
    t = sim.t + T0
    keep = ~((t >= T0 + GAP[0]) & (t < T0 + GAP[1]))
    paths = []
    for name, part in (("rec_0", t < T0 + split_at_s), ("rec_1", t >= T0 + split_at_s)):
        sel = part & keep
        path = folder / name
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns = [writer.add_connection(absolute(s.topic), "sensor_msgs/msg/Imu", typestore=TYPESTORE)
                     for s in FACILITY.sensors]
            raws = []
            for k in range(len(conns)):
                stamps = t[sel].copy()
                stamps[np.abs(stamps - (T0 + WILD)) < 1e-6] += 3600.0 if k == 1 else 0.0
                raws.append(encoders[k].encode_many(stamps, sim.data[sel, 3 * k:3 * k + 3]))
            for i, ns in enumerate(np.round(t[sel] * 1e9 + 5e5).astype(np.int64).tolist()):
                for k, conn in enumerate(conns):
                    writer.write(conn, ns + k, raws[k][i])
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("split"))


def analyse(paths, history: Path, jobs: int, executor=None, on_window=None) -> tuple[Analysis, dict]:
    result = Analysis(FACILITY.name, str(paths[0]))
    with History(history, FACILITY.name) as h:
        offline.analyze([str(p) for p in paths], MODEL, CONFIG,
                        offline.Options(reference="auto", jobs=jobs, splitting=SPLIT), history=h, executor=executor,
                        hooks=offline.Hooks(on_window=on_window), into=result)
    doc = document(result, MODEL)
    for r in doc.get("recordings", []):
        r.pop("identification", None)
    return result, json.loads(json.dumps(doc, default=str))


def rows(path: Path) -> tuple[list, list]:
    with History(path, FACILITY.name) as h:
        return h.documents(), h.diagnoses()


@pytest.fixture(scope="module")
def serial(recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    result, doc = analyse(recording, out / "h.sqlite", jobs=1)
    return result, doc, out / "h.sqlite"


def test_the_recording_has_its_gap_and_wild_stamp(serial):
    result, doc, _ = serial
    assert len(result.recordings) == 1 and len(result.recordings[0].bags) == 2  # one recording of two files
    counts = result.recordings[0].stream
    assert counts.jumps == 1 and counts.gaps == 0  # the gap: missing rows, no restart
    assert counts.dropped_by_reason().get("stamp jump") == 1
    assert len(doc["windows"]) >= 15


def test_every_part_boundary_checks_out_and_the_parts_give_the_serial_windows(recording, serial):
    """In this process, part by part: each part's entry digest equals the exit digest of the part before (no part
    had to run again), and the parts' windows are the serial run's, in order."""
    result, _, _ = serial
    rec = recordings([scan_bag(p, FACILITY) for p in find_bags([str(p) for p in recording])], CONFIG.window_s)[0]
    parts = split.plan(rec, FACILITY, CONFIG, None, "tag", 2, SPLIT)
    assert len(parts) == 6
    got = [split.identify_part(p) for p in parts]
    assert all(g.error is None and g.monotone for g in got)
    for before, after in itertools.pairwise(got):
        assert before.leave is not None and after.enter == before.leave
    starts = [w.start_s for g in got for w in g.windows]
    assert starts == [w.start_s for w, _ in result.records]


def test_worker_processes_grade_one_recording_exactly_as_the_serial_run(recording, serial, tmp_path):
    result, doc, history = serial
    parallel, pdoc = analyse(recording, tmp_path / "h.sqlite", jobs=2)
    assert pdoc == doc  # window for window, diagnosis for diagnosis, counts and notes
    assert parallel.recordings[0].stream == result.recordings[0].stream
    assert rows(tmp_path / "h.sqlite") == rows(history)  # history row for row


def test_a_part_that_does_not_check_out_runs_again_and_changes_nothing(recording, serial, tmp_path):
    """A warm-up too short for the stream to settle (one chunk, shorter than the aligner's delay): boundaries do not
    check out, parts run again from the part before, and the result is still the serial one."""
    _, doc, _ = serial
    global SPLIT
    keep, SPLIT = SPLIT, split.Splitting(chunk_messages=2000, min_chunks=6, parts_per_job=3, warmup_chunks=0)
    try:
        _, pdoc = analyse(recording, tmp_path / "h.sqlite", jobs=2)
    finally:
        SPLIT = keep
    assert pdoc == doc


def test_a_dask_local_cluster_grades_one_recording_as_the_serial_run_and_resumes(recording, serial, tmp_path):
    distributed = pytest.importorskip("distributed", reason="the dask extra (isolation_monitor[dask]) is missing")
    _, doc, history = serial
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        _, ddoc = analyse(recording, tmp_path / "h.sqlite", jobs=2, executor=client.get_executor())
        assert ddoc == doc
        assert rows(tmp_path / "h.sqlite") == rows(history)
        # a rerun over the same history (an interrupted run resumed): nothing added twice, the same rows
        analyse(recording, tmp_path / "h.sqlite", jobs=2, executor=client.get_executor())
        assert rows(tmp_path / "h.sqlite") == rows(history)


def test_a_run_in_parts_stopped_half_way_and_run_again_leaves_the_serial_history(recording, serial, tmp_path):
    """Ctrl-C while grading (the workers are ended at once), then the same command again: the history holds the
    uninterrupted run's rows, row for row (a window already stored is not added twice)."""
    _, _, history = serial
    seen = 0

    def stop_half_way(_graded: object) -> None:
        nonlocal seen
        seen += 1
        if seen == 8:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        analyse(recording, tmp_path / "h.sqlite", jobs=2, on_window=stop_half_way)
    assert 0 < len(rows(tmp_path / "h.sqlite")[0]) < len(rows(history)[0])
    analyse(recording, tmp_path / "h.sqlite", jobs=2)
    assert rows(tmp_path / "h.sqlite") == rows(history)
