"""WindowStream (the drivers' one streaming front end): same rows -> same windows whatever the chunking, the gap
rule, shaker tags and policy, the backlog limit and the counters."""

from __future__ import annotations

import numpy as np
import pytest

from isolation_monitor.core.oma.align import SensorChunk
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.oma.shaker import RUNNING_TAG
from isolation_monitor.core.oma.stream import WindowStream
from isolation_monitor.core.oma.worker import single_threaded_blas
from isolation_monitor.core.sim.simulate import simulate

FS = 20.0
CONFIG = PipelineConfig(window_s=300.0, overlap=0.5)


@pytest.fixture(scope="module")
def record(model):
    return simulate(model, 900.0, FS, seed=5)


def sensor_chunks(t, data, sizes, rng=None):
    """The rows as per-sensor batches of `sizes` samples (each batch's sensors in a shuffled order)."""
    n_sensors = data.shape[1] // 3
    a = 0
    for n in sizes:
        order = rng.permutation(n_sensors) if rng is not None else range(n_sensors)
        yield [SensorChunk(int(s), t[a:a + n], data[a:a + n, 3 * s:3 * s + 3]) for s in order]
        a += n


def run(stream, chunks):
    out = []
    try:
        for chunk in chunks:
            stream.add(chunk)
            out += stream.ready()
        out += list(stream.finish())
    finally:
        stream.close()
    return out


def key(windows):
    return [(w.start_s, w.end_s, tuple(m.frequency_hz for m in w.modes)) for w in windows]


def test_same_rows_give_the_same_windows_whatever_the_chunking(model, record):
    with single_threaded_blas():  # as the stream's worker runs it
        direct = ModalPipeline(model, FS, CONFIG).push(record.t, record.data)
    n = record.t.size
    rng = np.random.default_rng(0)
    bag_like = run(WindowStream(model, FS, CONFIG, max_pending=4, max_delay_s=3.0),
                   sensor_chunks(record.t, record.data, [n // 3, n // 3, n - 2 * (n // 3)]))  # 300 s at once
    live_like = run(WindowStream(model, FS, CONFIG, max_delay_s=1.0),
                    sensor_chunks(record.t, record.data, [2] * (n // 2), rng))  # 0.1 s, sensors in any order
    assert len(direct) == 5 and sum(len(w.modes) for w in direct) >= 25
    assert key(bag_like) == key(live_like) == key(direct)


def test_a_gap_longer_than_a_window_restarts_the_pipeline(model, record):
    t = np.concatenate([record.t[:9000], record.t[9000:] + 3600.0])  # an hour without data after 450 s
    stream = WindowStream(model, FS, CONFIG)
    got = run(stream, sensor_chunks(t, record.data, [200] * (t.size // 200)))
    t0, t1 = t[0], t[9000]
    assert [w.start_s for w in got] == pytest.approx([t0, t0 + 150, t1, t1 + 150])  # no window spans the gap
    assert all(w.quality.gaps == 0 for w in got)  # and none is filled with an hour of NaN rows
    counts = stream.counts
    assert (counts.gaps, counts.windows, counts.late_samples, counts.dropped_rows) == (1, 4, 0, 0)


def test_shaker_tags_and_policy(model, record):
    skipped = []
    stream = WindowStream(model, FS, CONFIG, shaker_policy="skip_running", on_skipped=skipped.append)
    stream.set_running(float(record.t[0]) + 400.0, True)  # during windows 2 and 3 (150-450 s, 300-600 s)
    stream.set_running(float(record.t[0]) + 500.0, False)
    got = run(stream, sensor_chunks(record.t, record.data, [1000] * 18))
    assert [w.start_s - record.t[0] for w in got] == pytest.approx([0, 600])
    assert [w.start_s - record.t[0] for w in skipped] == pytest.approx([150, 300, 450])
    assert all(RUNNING_TAG in w.tags for w in skipped) and not any(RUNNING_TAG in w.tags for w in got)
    assert stream.counts.skipped == 3 and stream.counts.windows == 5
    stream.set_policy("tag")
    assert stream.shaker.policy == "tag"


def test_windows_kept_and_skipped_come_in_time_order_when_finished_together(model, record):
    """Both windows done before the caller asks (a loaded machine): the kept and the skipped ones reach the caller
    in time order, through `ready`'s windows and `on_skipped` alike (a part's last window depends on it)."""
    import time

    seen = []
    stream = WindowStream(model, FS, CONFIG, shaker_policy="skip_running", on_skipped=seen.append)
    t0 = float(record.t[0])
    stream.set_running(t0 + 400.0, True)  # windows 2 and 3 (150-450 s, 300-600 s) skipped
    stream.set_running(t0 + 500.0, False)
    try:
        end = round(610.0 * FS)  # rows releasing windows 1-3 (0-300, 150-450, 300-600 s)
        stream.add([SensorChunk(s, record.t[:end], record.data[:end, 3 * s:3 * s + 3]) for s in range(4)])
        # let the worker finish all three before asking (< 1 s here; the order must hold however many are done)
        time.sleep(3.0)
        for w in stream.ready():
            seen.append(w)
    finally:
        stream.close()
    assert [w.start_s - t0 for w in seen] == pytest.approx([0, 150, 300])


def test_rows_beyond_the_backlog_are_dropped_and_counted(model, record):
    stream = WindowStream(model, FS, CONFIG, max_backlog_s=10.0)
    try:
        stream.add([SensorChunk(s, record.t, record.data[:, 3 * s:3 * s + 3]) for s in range(4)])
        counts = stream.counts  # 900 s at once: what exceeds 10 s of backlog is dropped
        assert counts.dropped_rows + counts.pending_rows == record.t.size and counts.pending_rows <= 10 * FS
        windows, errors = stream.poll()
        assert list(windows) == [] and errors == []
    finally:
        stream.close()
