"""Fault campaign, the identification worker (docs/reliability.md): a spawned worker never outlives its parent, and
one that dies (SIGKILL, out of memory) is restarted on the rows it had not finished, so no window is lost; what
cannot be recovered is counted and reported. Real spawned processes, real nodes over DDS."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from faults import ENV, descendants, running, wait_gone
from test_worker import CONFIG, FS, chunks

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.oma.pipeline import ModalPipeline
from isolation_monitor.core.oma.worker import PipelineWorker
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.status_names import IDENTIFIER_STATUS_NAME


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, 900.0, FS, seed=5)  # as test_worker's: five 300 s windows


def starts(windows):
    return [round(w.start_s, 6) for w in windows]


def drain(worker, timeout_s=60.0):
    """Poll until every submitted row is identified; the windows and messages met."""
    windows, notes = [], []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        w, e = worker.poll()
        windows, notes = windows + w, notes + e
        if not worker.pending_rows and worker.alive:
            break
        time.sleep(0.05)
    return windows, notes


def test_killed_worker_is_restarted_on_its_unfinished_rows_and_no_window_is_lost(model, record):
    direct = ModalPipeline(model, FS, CONFIG).push(record.t, record.data)  # windows at 0, 150, ... 600 s
    worker = PipelineWorker(model, FS, CONFIG, kind="process", restart=True)
    parts = list(chunks(record, 9))
    try:
        got, notes = [], []
        for t, data in parts[:4]:  # 400 s: the window at 0 s is done, 250 s of rows wait in the pipeline
            worker.submit(t, data)
        w, e = drain(worker)
        got, notes = got + w, notes + e
        assert len(got) == 1
        os.kill(worker._runner.pid, signal.SIGKILL)
        worker._runner.join(10)
        for t, data in parts[4:]:
            worker.submit(t, data)
        w, e = drain(worker)
        got, notes = got + w, notes + e
    finally:
        worker.close()
    assert starts(got) == starts(direct)  # every window, as if nothing had happened
    assert [len(w.modes) for w in got] == [len(w.modes) for w in direct]
    assert worker.restarts == 1 and worker.lost_rows == 0
    (note,) = notes
    assert note.startswith("identification worker stopped (exit code -9); restarted (process, restart 1): ")
    assert "none lost" in note


def test_worker_dying_twice_on_the_same_rows_drops_them_counted_and_goes_on_in_a_thread(model, record):
    worker = PipelineWorker(model, FS, CONFIG, kind="process", restart=True)
    n = int(200 * FS)
    try:
        worker.submit(record.t[:n], record.data[:n])  # 200 s: no window yet
        for _ in range(2):
            os.kill(worker._runner.pid, signal.SIGKILL)
            worker._runner.join(10)
            _, notes = worker.poll()
        assert worker.kind == "thread" and worker.restarts == 2 and worker.lost_rows == n
        assert notes == [f"identification worker stopped (exit code -9); restarted (thread, restart 2): "
                         f"{n} rows (200.0 s) it died on dropped"]
        worker.submit(record.t[n:], record.data[n:])  # 700 s more: windows again, from the first row after
        windows, _ = drain(worker)
    finally:
        worker.close()
    assert starts(windows)[:2] == pytest.approx([record.t[n], record.t[n] + 150.0])


def test_spawned_worker_leaves_a_terminal_ctrl_c_to_its_parent(model, record, capfd):
    """Ctrl-C at a terminal signals the whole process group: the child, still importing, must neither print a
    traceback nor die; the parent decides (it closes the worker)."""
    worker = PipelineWorker(model, FS, CONFIG, kind="process")
    try:
        for _ in range(3):
            os.kill(worker._runner.pid, signal.SIGINT)
            time.sleep(0.3)
        n = int(300 * FS)
        worker.submit(record.t[:n], record.data[:n])
        windows = list(worker.finish())
    finally:
        worker.close()
    assert len(windows) == 1 and worker.exitcode == 0
    assert "Traceback" not in capfd.readouterr().err


def test_worker_exits_when_its_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(
        "from isolation_monitor.core.model.rigid_body import RigidBodyModel\n"
        "from isolation_monitor.core.oma.pipeline import PipelineConfig\n"
        "from isolation_monitor.core.oma.worker import PipelineWorker\n"
        "from isolation_monitor.io.config import default_facility_path, load_facility\n"
        "import time\n"
        "if __name__ == '__main__':\n"
        "    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))\n"
        "    worker = PipelineWorker(model, 20.0, PipelineConfig(), kind='process')\n"
        "    print(worker._runner.pid, flush=True)\n"
        "    time.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV, start_new_session=True)
    try:
        child = int(proc.stdout.readline())
        tree = descendants(proc.pid)
        assert child in tree and len(tree) == 2  # the worker and multiprocessing's resource tracker
        proc.kill()
        proc.wait(10)
        left = wait_gone(tree, 10)
    finally:
        for pid in descendants(proc.pid) | tree:
            if running(pid):
                os.kill(pid, signal.SIGKILL)
        proc.communicate(timeout=10)
    assert not left, left


def test_identifier_node_keeps_every_window_when_its_worker_is_killed():
    """modal_identifier with a spawned worker, fed by the simulator (x20, /clock): SIGKILL of the worker after
    two windows; the windows go on every 30 s of data without a gap, nothing is dropped, the status says it."""
    sim = {"rate_hz": FS, "speed": 20.0, "publish_clock": True, "sensor_reliable": True, "qos_depth": 1000}
    # x20, a new worker's start-up (~4 s wall) is 80 s of data: a backlog of 600 s holds it (at x1 the default does)
    ident = {"rate_hz": FS, "window_s": 60.0, "sensor_reliable": True, "qos_depth": 1000, "worker": "process",
             "max_backlog_s": 600.0}
    specs = [NodeSpec("simulator", parameters=sim), NodeSpec("identifier", parameters=ident), NodeSpec("probe")]
    with bringup(specs, use_sim_time=True, name_suffix="_faults_worker") as suite:
        identifier, probe = suite.node("identifier"), suite.node("probe")
        assert suite.wait_until(lambda: identifier.window_count >= 2, 60.0), identifier.errors
        os.kill(identifier.stream._worker._runner.pid, signal.SIGKILL)
        assert suite.wait_until(lambda: identifier.window_count >= 6, 60.0), identifier.errors
        windows = list(identifier.windows)
        status = None
        if suite.wait_until(lambda: probe.statuses.get(IDENTIFIER_STATUS_NAME) is not None
                            and probe.statuses[IDENTIFIER_STATUS_NAME].values.get("worker restarts") == "1", 5.0):
            status = probe.statuses[IDENTIFIER_STATUS_NAME]
        counts = identifier.stream.counts  # the stream goes with the node's cleanup
    assert np.allclose(np.diff([w.start_s for w in windows]), 30.0)
    assert counts.dropped_rows == 0 and counts.worker_restarts == 1
    assert status is not None and status.values["dropped samples"] == "0"
    assert any("restarted (process, restart 1)" in e and "none lost" in e for e in identifier.errors)
