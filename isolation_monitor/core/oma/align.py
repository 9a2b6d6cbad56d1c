"""Stream alignment: per-sensor messages with irregular, out-of-order stamps and gaps -> uniform rows.

Each sample lands on the grid t = origin + k/fs nearest its header stamp. A row is released as soon as every
sensor has filled it (in order), or at the latest once a stamp `max_delay_s` newer has been seen; what is still
missing then is NaN, which is exactly the input `ModalPipeline.push` wants. Samples older than the released
rows are counted as late and dropped; a second sample in an occupied slot is counted as a duplicate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import limits
from ..errors import ConfigError, DataError


@dataclass(frozen=True)
class SensorChunk:
    """Messages of one sensor: header stamps (s) and specific force (n, 3) in m/s², in the sensor's axes."""

    sensor: int  # index into facility.all_sensors (block sensors, then floor sensors)
    stamps: np.ndarray
    xyz: np.ndarray


class StreamAligner:
    """Turns (sensor, stamps, xyz) messages into uniform rows (t, data) with NaN for missing samples."""

    def __init__(self, n_sensors: int, fs: float, *, max_delay_s: float = 1.0, origin_s: float = 0.0) -> None:
        if n_sensors < 1:
            raise ConfigError(f"n_sensors must be >= 1, got {n_sensors}")
        limits.RATE_HZ.check(fs, "fs")
        if not (np.isfinite(max_delay_s) and max_delay_s >= 0):
            raise ConfigError(f"max_delay_s must be >= 0 s, got {max_delay_s}")
        limits.check_buffer(2 * np.ceil(max_delay_s * fs) + 64, 3 * n_sensors,
                            f"the aligner's buffer for {max_delay_s:g} s of delay at {fs:g} Hz", "lower max_delay_s")
        self.n_sensors = n_sensors
        self.fs = float(fs)
        self.origin_s = float(origin_s)
        self._delay = int(np.ceil(max_delay_s * fs))
        self._cap = 2 * self._delay + 64
        self._buf = np.full((self._cap, 3 * n_sensors), np.nan)
        self._k0: int | None = None  # grid index of buffer row 0 (the first unreleased row)
        self._newest: int | None = None
        self._released_any = False
        self._queue: list[np.ndarray] = []
        self._queue_k: list[int] = []
        self.late = 0
        self.duplicates = 0

    def _release(self, r: int) -> None:
        """Move the first r buffered rows to the output queue."""
        if r <= 0:
            return
        assert self._k0 is not None  # rows are buffered only once the first sample has set the grid
        r_buf = min(r, self._cap)
        self._queue.append(self._buf[:r_buf].copy())
        if r > r_buf:
            self._queue.append(np.full((r - r_buf, self._buf.shape[1]), np.nan))
        self._queue_k.append(self._k0)
        self._buf[: self._cap - r_buf] = self._buf[r_buf:]
        self._buf[self._cap - r_buf:] = np.nan
        self._k0 += r
        self._released_any = True

    def add(self, sensor: int, stamps: np.ndarray, xyz: np.ndarray) -> None:
        """Take samples of one sensor: stamps (n,) seconds, xyz (n, 3) in the sensor's axes."""
        stamps = np.atleast_1d(np.asarray(stamps, float))
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        if not 0 <= sensor < self.n_sensors:
            raise DataError(f"sensor index {sensor} out of range 0..{self.n_sensors - 1}")
        if xyz.shape[0] != stamps.size:
            raise DataError(f"{stamps.size} stamps but {xyz.shape[0]} xyz samples for sensor {sensor}")
        ok = np.isfinite(stamps)
        if not ok.any():
            return
        ks = np.rint((stamps[ok] - self.origin_s) * self.fs).astype(np.int64)
        xyz = xyz[ok]
        if self._k0 is None:
            self._k0 = int(ks.min())
        elif not self._released_any and ks.min() < self._k0:
            shift = int(self._k0 - ks.min())
            if shift < self._cap:
                self._buf[shift:] = self._buf[:self._cap - shift].copy()
            self._buf[:shift] = np.nan
            self._k0 -= shift
        top = int(ks.max())
        self._newest = top if self._newest is None else max(self._newest, top)
        if top - self._k0 >= self._cap:
            self._release(top - self._k0 - self._cap + 1)
        rel = ks - self._k0
        late = rel < 0
        self.late += int(late.sum())
        rel, xyz = rel[~late], xyz[~late]
        cols = slice(3 * sensor, 3 * sensor + 3)
        taken = np.isfinite(self._buf[rel, cols]).any(axis=1)
        self.duplicates += int(taken.sum())
        self._buf[rel[~taken], cols] = xyz[~taken]

    def pop(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows ready so far: complete ones in order, and those older than the delay budget (NaN where missing)."""
        if self._k0 is not None and self._newest is not None:
            span = self._newest - self._k0 + 1
            complete = ~np.isnan(self._buf[:max(span, 0)]).any(axis=1)
            lead = int(np.argmin(complete)) if not complete.all() else complete.size
            self._release(max(lead, span - self._delay))
        return self._drain()

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """Release every row up to the newest stamp seen (end of a recording)."""
        if self._k0 is not None and self._newest is not None:
            self._release(self._newest - self._k0 + 1)
        return self._drain()

    def _drain(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._queue:
            return np.zeros(0), np.zeros((0, 3 * self.n_sensors))
        data = np.concatenate(self._queue)
        k = self._queue_k[0]
        self._queue, self._queue_k = [], []
        t = self.origin_s + (k + np.arange(data.shape[0])) / self.fs
        return t, data
