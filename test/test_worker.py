"""PipelineWorker (the one off-thread driver of ModalPipeline for analyze and the identifier node): same windows as
pushing the rows directly, in a thread and in a spawned process; resets, errors and shutdown."""

import time

import numpy as np
import pytest

from isolation_monitor.core.errors import DataError, IsolationMonitorError
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.oma.worker import PipelineWorker, single_threaded_blas
from isolation_monitor.core.sim.simulate import simulate

FS = 20.0
CONFIG = PipelineConfig(window_s=300.0, overlap=0.5)


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, 900.0, FS, seed=5)


def frequencies(windows):
    return [[m.frequency_hz for m in w.modes] for w in windows]


def chunks(record, n=7):
    return zip(np.array_split(record.t, n), np.array_split(record.data, n), strict=True)


@pytest.mark.parametrize("kind", ["thread", "process"])
def test_worker_gives_the_windows_of_a_direct_push(model, record, kind):
    with single_threaded_blas():  # as the worker runs it: OpenBLAS threads sum in another order
        direct = ModalPipeline(model, FS, CONFIG).push(record.t, record.data)
    worker = PipelineWorker(model, FS, CONFIG, kind=kind, max_pending=2)
    try:
        got = []
        for t, data in chunks(record):
            worker.submit(t, data)
            got += worker.ready()
        got += list(worker.finish())
    finally:
        worker.close()
    assert len(direct) == 5 and len(got) == len(direct)
    assert frequencies(got) == frequencies(direct)
    assert [w.start_s for w in got] == [w.start_s for w in direct]
    assert worker.pending_rows == 0 and not worker.alive


def test_reset_starts_a_fresh_pipeline(model, record):
    worker = PipelineWorker(model, FS, CONFIG)
    try:
        half = len(record.t) // 2
        worker.submit(record.t[:half], record.data[:half])  # 450 s: windows at 0 and 150 s
        worker.reset()
        worker.submit(record.t[half:], record.data[half:])  # a fresh start at 450 s, not the window at 300 s
        got = list(worker.finish())
    finally:
        worker.close()
    t0, t1 = record.t[0], record.t[half]
    assert [w.start_s for w in got] == pytest.approx([t0, t0 + 150, t1, t1 + 150])


def test_a_data_error_is_reported_and_identification_goes_on(model, record):
    worker = PipelineWorker(model, FS, CONFIG)
    windows, errors = [], []
    try:
        worker.submit(record.t[:10], record.data[:10, :5])  # wrong channel count
        worker.submit(record.t, record.data)
        deadline = time.monotonic() + 60
        while worker.pending_rows and time.monotonic() < deadline:
            time.sleep(0.05)
            w, e = worker.poll()
            windows, errors = windows + w, errors + e
    finally:
        worker.close()
    assert len(errors) == 1 and errors[0].startswith("expected data of shape (10, 12)")
    assert len(windows) == 5


def test_ready_raises_the_data_error(model, record):
    worker = PipelineWorker(model, FS, CONFIG)
    try:
        worker.submit(record.t[:10], record.data[:10, :5])
        with pytest.raises(DataError, match="expected data of shape"):
            list(worker.finish())
    finally:
        worker.close()


def test_abandon_drops_queued_rows_and_joins(model, record):
    worker = PipelineWorker(model, FS, CONFIG, max_pending=8)
    for t, data in chunks(record, 8):
        worker.submit(t, data)
    worker.abandon()
    assert not worker.alive


def test_unknown_kind_is_refused(model):
    with pytest.raises(IsolationMonitorError, match="worker must be one of"):
        PipelineWorker(model, FS, CONFIG, kind="fibre")


RSS_PROBE = """
import numpy as np
from isolation_monitor.core.oma.worker import reused_heap

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20

base = rss_mb()
with reused_heap():
    arrays = [np.ones(1 << 17) for _ in range(300)]  # 300 x 1 MiB, above glibc's fixed 128 KiB mmap threshold
    del arrays
    kept = rss_mb() - base
after = rss_mb() - base
print(f"{kept:.0f} {after:.0f}")
"""


def test_a_task_under_an_eager_trim_threshold_reuses_its_heap_and_trims_it_after():
    """Dask workers run with MALLOC_TRIM_THRESHOLD_=65536 (every large array mapped anew); within `reused_heap`
    freed arrays stay on the heap for reuse, and after it the memory is handed back as the cluster wants."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    out = subprocess.run([sys.executable, "-c", RSS_PROBE], env=env, capture_output=True, text=True, timeout=60,
                         check=True).stdout.split()
    kept, after = map(float, out)
    assert kept > 200  # freed, but kept for the next arrays
    assert after < 50  # trimmed once the task is done
