"""Stream alignment: per-sensor messages with irregular, out-of-order stamps and gaps -> uniform rows.

Each sample lands on the grid t = origin + k/fs nearest its header stamp. Rows are released by `pop` only: a row
as soon as it and every row before it are complete (every sensor filled it), and at the latest once the newest
stamp seen is `max_delay_s` of data time past it; what is still missing then is NaN, exactly the input
`ModalPipeline.push` wants. `add` never releases anything, so a batch of any size (a late pump, a bag chunk) is
aligned whole: only data time decides what is late, never a buffer size. A sample older than the released rows
is late, a second sample in an occupied slot a duplicate; both are dropped and counted per sensor. A value that is
not finite or beyond `max_abs` m/s² (no accelerometer on an isolated block reads that) is stored as missing and
counted, so it can never reach the identification's linear algebra.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import limits
from ..errors import ConfigError, DataError

MAX_ABS_ACCELERATION = 1.0e5  # m/s² (about 10 000 g): beyond any accelerometer's range on an isolation block
# what `StreamAligner.add` did with each sample
STORED, LATE, DUPLICATE, NOT_FINITE, OUT_OF_RANGE, NO_STAMP = range(6)


@dataclass(frozen=True)
class SensorChunk:
    """Messages of one sensor: header stamps (s) and specific force (n, 3) in m/s², in the sensor's axes."""

    sensor: int  # index into facility.all_sensors (block sensors, then floor sensors)
    stamps: np.ndarray
    xyz: np.ndarray


def clean_values(xyz: np.ndarray, max_abs: float = MAX_ABS_ACCELERATION) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xyz with bad samples set NaN, per-sample 'not finite' mask, per-sample 'out of range' mask): a sample is
    bad when any of its axes is NaN/infinite or beyond ±max_abs."""
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    finite = np.isfinite(xyz)
    nonfinite = ~finite.all(axis=1)
    with np.errstate(invalid="ignore"):
        out_of_range = ~nonfinite & (np.abs(xyz) > max_abs).any(axis=1)
    bad = nonfinite | out_of_range
    if bad.any():
        xyz = xyz.copy()
        xyz[bad] = np.nan
    return xyz, nonfinite, out_of_range


class StreamAligner:
    """Turns (sensor, stamps, xyz) messages into uniform rows (t, data) with NaN for missing samples.

    Per-sensor counters (arrays of n_sensors): `late_by_sensor`, `duplicates_by_sensor`, `nonfinite`,
    `out_of_range` (values stored as missing), `missing` (slots released without a sample); `late` and
    `duplicates` are their totals.
    """

    def __init__(self, n_sensors: int, fs: float, *, max_delay_s: float = 1.0, origin_s: float = 0.0,
                 max_abs: float = MAX_ABS_ACCELERATION, max_rows: int | None = None) -> None:
        if n_sensors < 1:
            raise ConfigError(f"n_sensors must be >= 1, got {n_sensors}")
        limits.RATE_HZ.check(fs, "fs")
        if not (np.isfinite(max_delay_s) and max_delay_s >= 0):
            raise ConfigError(f"max_delay_s must be a finite number >= 0 s, got {max_delay_s}")
        limits.check_buffer(np.ceil(max_delay_s * fs) + 64, 3 * n_sensors,
                            f"the aligner's buffer for {max_delay_s:g} s of delay at {fs:g} Hz", "lower max_delay_s")
        if not max_abs > 0:
            raise ConfigError(f"max_abs must be > 0 m/s², got {max_abs}")
        self.n_sensors = n_sensors
        self.fs = float(fs)
        self.origin_s = float(origin_s)
        self.max_abs = float(max_abs)
        # a guard (the stream restarts at gaps longer than a window long before): twice the buffer limit
        self.max_rows = int(max_rows or 2 * limits.MAX_BUFFER_BYTES // (8 * 3 * n_sensors))
        self._delay = int(np.ceil(max_delay_s * fs))
        self._cap = 256
        self._buf = np.full((self._cap, 3 * n_sensors), np.nan)
        self._filled = np.zeros((self._cap, n_sensors), bool)
        self._k0: int | None = None  # grid index of buffer row 0 (the first unreleased row)
        self._newest: int | None = None  # grid index of the newest sample placed
        self._released_any = False
        self._queue: list[np.ndarray] = []
        self._queue_k: list[int] = []
        self.late_by_sensor = np.zeros(n_sensors, np.int64)
        self.duplicates_by_sensor = np.zeros(n_sensors, np.int64)
        self.nonfinite = np.zeros(n_sensors, np.int64)
        self.out_of_range = np.zeros(n_sensors, np.int64)
        self.missing = np.zeros(n_sensors, np.int64)

    @property
    def late(self) -> int:
        return int(self.late_by_sensor.sum())

    @property
    def duplicates(self) -> int:
        return int(self.duplicates_by_sensor.sum())

    @property
    def released_until_s(self) -> float | None:
        """Time of the first row not yet released (samples before it are late); None before any row was released."""
        return None if self._k0 is None or not self._released_any else self.origin_s + self._k0 / self.fs

    @property
    def newest_s(self) -> float | None:
        """Grid time of the newest sample placed; None before any."""
        return None if self._newest is None else self.origin_s + self._newest / self.fs

    def state(self) -> tuple[bytes, ...]:
        """What decides the rows still to be released (for a digest): grid position, newest sample, whether any row
        was released, the unreleased rows' values and which slots are filled."""
        span = self._span()
        head = repr((self._k0, self._newest, self._released_any, self.origin_s, self._delay)).encode()
        return head, self._buf[:span].tobytes(), self._filled[:span].tobytes()

    def _grid(self, stamps: np.ndarray) -> np.ndarray:
        return np.asarray(np.rint((stamps - self.origin_s) * self.fs), dtype=np.int64)

    def _ensure(self, rows: int) -> None:
        """Room for `rows` buffered rows from k0 on."""
        if rows > self.max_rows:
            raise DataError(f"stamps spanning {rows / self.fs:.6g} s of unreleased data at {self.fs:g} Hz: "
                            f"refusing to buffer more than {self.max_rows} rows")
        if rows <= self._cap:
            return
        cap = max(rows, 2 * self._cap)
        buf = np.full((cap, self._buf.shape[1]), np.nan)
        filled = np.zeros((cap, self.n_sensors), bool)
        buf[:self._cap], filled[:self._cap] = self._buf, self._filled
        self._buf, self._filled, self._cap = buf, filled, cap

    def _release(self, r: int) -> None:
        """Move the first r buffered rows to the output queue (counting the slots no sample filled)."""
        if r <= 0:
            return
        assert self._k0 is not None  # rows are buffered only once the first sample has set the grid
        self._ensure(r)
        self._queue.append(self._buf[:r].copy())
        self.missing += r - self._filled[:r].sum(axis=0)
        self._queue_k.append(self._k0)
        used = max(self._span(), r)
        keep = used - r
        self._buf[:keep] = self._buf[r:used]
        self._buf[keep:used] = np.nan
        self._filled[:keep] = self._filled[r:used]
        self._filled[keep:used] = False
        self._k0 += r
        self._released_any = True

    def add(self, sensor: int, stamps: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """Take samples of one sensor: stamps (n,) seconds, xyz (n, 3) in the sensor's axes. Releases nothing.
        Returns what became of each sample (n,): STORED, LATE, DUPLICATE (dropped), NOT_FINITE, OUT_OF_RANGE
        (stored as missing) or NO_STAMP (a stamp that is not finite: dropped, not counted here)."""
        stamps = np.atleast_1d(np.asarray(stamps, float))
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        if not 0 <= sensor < self.n_sensors:
            raise DataError(f"sensor index {sensor} out of range 0..{self.n_sensors - 1}")
        if xyz.shape[0] != stamps.size:
            raise DataError(f"{stamps.size} stamps but {xyz.shape[0]} xyz samples for sensor {sensor}")
        codes = np.full(stamps.size, NO_STAMP, np.int8)
        ok = np.isfinite(stamps)
        if not ok.any():
            return codes
        idx = np.flatnonzero(ok)
        xyz, nonfinite, out_of_range = clean_values(xyz[ok], self.max_abs)
        ks = self._grid(stamps[ok])
        if self._k0 is None:
            self._k0 = int(ks.min())
        elif not self._released_any and ks.min() < self._k0:
            shift = int(self._k0 - ks.min())
            self._ensure(self._span() + shift)
            self._buf[shift:] = self._buf[:self._cap - shift].copy()
            self._buf[:shift] = np.nan
            self._filled[shift:] = self._filled[:self._cap - shift].copy()
            self._filled[:shift] = False
            self._k0 -= shift
        rel = ks - self._k0
        late = rel < 0
        codes[idx[late]] = LATE
        self.late_by_sensor[sensor] += int(late.sum())
        keep = ~late
        idx, rel, xyz, nonfinite, out_of_range = idx[keep], rel[keep], xyz[keep], nonfinite[keep], out_of_range[keep]
        if not rel.size:
            return codes
        top = int(rel.max())
        self._ensure(top + 1)
        self._newest = top + self._k0 if self._newest is None else max(self._newest, top + self._k0)
        # a second sample for one slot within this batch is a duplicate too: keep the first
        rel_u, first = np.unique(rel, return_index=True)
        taken = self._filled[rel_u, sensor]
        stored = first[~taken]
        codes[idx] = DUPLICATE
        codes[idx[stored]] = np.where(nonfinite[stored], NOT_FINITE, np.where(out_of_range[stored], OUT_OF_RANGE,
                                                                             STORED))
        self.duplicates_by_sensor[sensor] += rel.size - stored.size
        self.nonfinite[sensor] += int(nonfinite[stored].sum())
        self.out_of_range[sensor] += int(out_of_range[stored].sum())
        put = rel_u[~taken]
        self._buf[put, 3 * sensor:3 * sensor + 3] = xyz[stored]
        self._filled[put, sensor] = True
        return codes

    def _span(self) -> int:
        """Buffered rows from k0 up to the newest sample."""
        if self._k0 is None or self._newest is None:
            return 0
        return max(self._newest - self._k0 + 1, 0)

    def pop(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows ready so far: complete ones in order, and those `max_delay_s` older than the newest stamp (NaN where
        missing)."""
        span = self._span()
        if span:
            complete = self._filled[:span].all(axis=1)
            lead = int(np.argmin(complete)) if not complete.all() else span
            self._release(max(lead, span - self._delay))
        return self._drain()

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """Release every row up to the newest stamp seen (end of a recording, or before a jump in the stamps)."""
        self._release(self._span())
        return self._drain()

    def _drain(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._queue:
            return np.zeros(0), np.zeros((0, 3 * self.n_sensors))
        data = np.concatenate(self._queue)
        k = self._queue_k[0]
        self._queue, self._queue_k = [], []
        t = self.origin_s + (k + np.arange(data.shape[0])) / self.fs
        return t, data
