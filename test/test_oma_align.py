"""StreamAligner: per-sensor messages in any order, with jitter, gaps, duplicates and late samples."""

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError, DataError
from isolation_monitor.core.oma.align import StreamAligner

FS = 200.0


def rows(n, n_sensors=4, seed=0):
    rng = np.random.default_rng(seed)
    t = 1000.0 + np.arange(n) / FS
    return t, rng.standard_normal((n, 3 * n_sensors))


def collect(aligner, parts):
    ts, ds = [], []
    for sensor, stamps, xyz in parts:
        aligner.add(sensor, stamps, xyz)
        t, d = aligner.pop()
        ts.append(t)
        ds.append(d)
    t, d = aligner.flush()
    return np.concatenate([*ts, t]), np.concatenate([*ds, d])


def messages(t, data, n_sensors=4, batch=10):
    return [(s, t[i:i + batch], data[i:i + batch, 3 * s:3 * s + 3])
            for i in range(0, t.size, batch) for s in range(n_sensors)]


def test_in_order_messages_give_back_the_rows_exactly():
    t, data = rows(2000)
    out_t, out = collect(StreamAligner(4, FS), messages(t, data))
    assert np.allclose(out_t, t, atol=1e-9)
    assert np.array_equal(out, data)


def test_shuffled_and_jittered_messages_land_on_the_same_rows():
    t, data = rows(2000, seed=1)
    rng = np.random.default_rng(2)
    parts = messages(t + rng.uniform(-0.3, 0.3, t.size) / FS, data)
    order = np.argsort(np.arange(len(parts)) + rng.uniform(0, 30, len(parts)))  # up to ~0.4 s out of order
    aligner = StreamAligner(4, FS, max_delay_s=1.0)
    out_t, out = collect(aligner, [parts[i] for i in order])
    assert aligner.late == 0 and aligner.duplicates == 0
    assert np.allclose(out_t, t, atol=1e-9)
    assert np.array_equal(out, data)


def test_missing_messages_become_nan_after_the_delay_budget():
    t, data = rows(1000, seed=3)
    parts = [p for p in messages(t, data) if not (p[0] == 2 and 300 <= p[1][0] * FS - 200000 < 400)]
    aligner = StreamAligner(4, FS, max_delay_s=0.5)
    aligner.add(*parts[0])
    released = 0
    for p in parts[1:]:
        aligner.add(*p)
        released += aligner.pop()[0].size
    assert released >= 1000 - 0.5 * FS - 10  # rows are not held back longer than the budget
    _out_t, out = collect(StreamAligner(4, FS, max_delay_s=0.5), parts)
    assert out.shape == data.shape
    assert np.isnan(out[300:400, 6:9]).all()
    assert not np.isnan(np.delete(out, np.s_[6:9], axis=1)).any()
    assert np.array_equal(out[:300], data[:300])


def test_late_and_duplicate_samples_are_counted_and_dropped():
    t, data = rows(800, seed=4)
    aligner = StreamAligner(4, FS, max_delay_s=0.2)
    parts = messages(t, data)
    collect(aligner, parts)
    aligner.add(0, t[:5], data[:5, :3])  # long released: late
    assert aligner.late == 5
    aligner2 = StreamAligner(4, FS)
    aligner2.add(1, t[:10], data[:10, 3:6])
    aligner2.add(1, t[5:10], 2 * data[5:10, 3:6])
    assert aligner2.duplicates == 5
    aligner2.add(0, t[:10], data[:10, :3])
    aligner2.add(2, t[:10], data[:10, 6:9])
    aligner2.add(3, t[:10], data[:10, 9:])
    _out_t, out = aligner2.pop()
    assert np.array_equal(out, data[:10])  # the first sample in a slot wins


def test_bad_arguments():
    with pytest.raises(ConfigError):
        StreamAligner(0, FS)
    with pytest.raises(ConfigError):
        StreamAligner(2, 0.0)
    aligner = StreamAligner(2, FS)
    with pytest.raises(DataError, match="sensor index"):
        aligner.add(2, [0.0], [[0, 0, 0]])
    with pytest.raises(DataError, match="stamps"):
        aligner.add(0, [0.0, 0.1], [[0, 0, 0]])
