"""Samples in, finished windows out: the one streaming front end of identification, for both drivers.

`WindowStream` holds what `analyze` and the modal_identifier node used to wire each on their own: the
`StreamAligner` (per-sensor messages in any order -> uniform rows), the gap rule (a gap in the stamps longer than a
window flushes the rows before it and restarts the pipeline after it, so no window spans it and the aligner never
fills it with NaN rows), the `PipelineWorker` (identification off the caller's thread) and the `ShakerLog` (tags
and the shaker policy). The aligner is used here only, so its time rules change in one place.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..model.rigid_body import RigidBodyModel
from ..results import WindowResult
from .align import SensorChunk, StreamAligner
from .pipeline import PipelineConfig
from .shaker import ShakerLog
from .worker import PipelineWorker


@dataclass(frozen=True)
class StreamCounts:
    """What a stream did with its input so far (for status displays and summaries)."""

    windows: int  # windows identified (assessed or not)
    skipped: int  # windows the shaker policy did not hand on
    dropped_rows: int  # rows dropped because identification could not keep up (max_backlog_s) or its worker died
    # twice on them (PipelineWorker.lost_rows)
    late_samples: int  # samples older than the rows already released (the aligner's delay budget was exceeded)
    duplicate_samples: int  # second samples in an occupied grid slot
    gaps: int  # gaps longer than a window: the pipeline restarted after each
    pending_rows: int  # rows handed to identification and not yet identified
    worker_restarts: int = 0  # identification workers that died and were started again on their unfinished rows


def split_at_gaps(chunk: Sequence[SensorChunk], newest: float, gap_s: float) -> list[list[SensorChunk]]:
    """The chunk's data in pieces separated by gaps in the stamps longer than `gap_s` (also after `newest`, the
    latest stamp seen before); one piece when there is none. A piece may be empty (a gap right at the start)."""
    parts = [c.stamps[np.isfinite(c.stamps)] for c in chunk]
    stamps = np.unique(np.concatenate(parts + ([np.array([newest])] if math.isfinite(newest) else [])))
    jumps = np.flatnonzero(np.diff(stamps) > gap_s)
    if not jumps.size:
        return [list(chunk)]
    edges = [-math.inf, *(0.5 * (stamps[jumps] + stamps[jumps + 1])).tolist(), math.inf]
    pieces = []
    for lo, hi in itertools.pairwise(edges):
        masks = [(c, (c.stamps >= lo) & (c.stamps < hi)) for c in chunk]
        pieces.append([SensorChunk(c.sensor, c.stamps[m], c.xyz[m]) for c, m in masks if m.any()])
    return pieces


class WindowStream:
    """Per-sensor samples in, shaker-tagged windows out (those the shaker policy assesses).

    `kind` / `max_pending`: the `PipelineWorker`'s; `max_delay_s`: the aligner's delay budget (data time to wait
    for a late sensor); `max_backlog_s`: rows arriving while this much data waits for identification are dropped
    and counted (None: never drop, `submit` waits instead when `max_pending` is reached). `on_skipped` is called
    with each window the policy does not assess. `restart` (live use): a worker that died is started again on the
    rows it had not finished (`PipelineWorker`), so no window is lost. Use from one thread, except `set_running` /
    `set_phase` / `set_policy`, which any thread may call.
    """

    def __init__(self, model: RigidBodyModel, fs: float, config: PipelineConfig | None = None, *,
                 kind: str = "thread", max_pending: int = 0, max_delay_s: float = 1.0, shaker_policy: str = "tag",
                 max_backlog_s: float | None = None,
                 on_skipped: Callable[[WindowResult], None] | None = None, restart: bool = False) -> None:
        self.model = model
        self.fs = float(fs)
        self.config = config or PipelineConfig()
        self.step_s = self.config.window_s * (1.0 - self.config.overlap)  # between window starts
        self.kind = kind
        self.n_sensors = len(model.facility.all_sensors)  # block sensors, then floor sensors
        self.max_delay_s = float(max_delay_s)
        self._slice_s = (math.ceil(self.max_delay_s * self.fs) + 32) / self.fs  # < the aligner's buffer, in s
        self.max_backlog_rows = None if max_backlog_s is None else int(max_backlog_s * self.fs)
        self.on_skipped = on_skipped
        self._shaker = ShakerLog(shaker_policy)
        self._shaker_lock = threading.Lock()
        self._aligner = self._new_aligner()
        self._worker = PipelineWorker(model, self.fs, self.config, kind=kind, max_pending=max_pending,
                                      restart=restart)
        self.newest_s = -math.inf  # the newest finite stamp seen
        self._late = self._duplicates = 0  # of the aligners replaced at gaps
        self._windows = self._skipped = self._dropped = self._gaps = 0

    def _new_aligner(self) -> StreamAligner:
        return StreamAligner(self.n_sensors, self.fs, max_delay_s=self.max_delay_s)

    # -- input ---------------------------------------------------------------------------------------------
    def add(self, chunk: Iterable[SensorChunk]) -> None:
        """Take samples of any sensors (any order, gaps allowed) and hand the rows that are ready to identification."""
        chunk = [c for c in chunk if len(c.stamps)]
        if not chunk:
            return
        for k, part in enumerate(split_at_gaps(chunk, self.newest_s, self.config.window_s)):
            if k:  # a gap longer than a window: no window spans it, and the aligner would fill it with NaN
                self._submit(*self._aligner.flush())
                self._worker.reset()
                self._late += self._aligner.late
                self._duplicates += self._aligner.duplicates
                self._aligner = self._new_aligner()
                self._gaps += 1
            for piece in self._slices(part):
                for c in piece:
                    self._aligner.add(c.sensor, c.stamps, c.xyz)
                    finite = c.stamps[np.isfinite(c.stamps)]
                    if finite.size:
                        self.newest_s = max(self.newest_s, float(finite.max()))
                self._submit(*self._aligner.pop())

    def _slices(self, part: list[SensorChunk]) -> Iterator[list[SensorChunk]]:
        """`part` in spans of time the aligner's buffer holds whole (its delay budget and some), so that a chunk of
        any length gives the rows a stream of small ones gives; usually one span, as the drivers' chunks are short."""
        stamps = np.concatenate([c.stamps for c in part]) if part else np.zeros(0)
        stamps = stamps[np.isfinite(stamps)]
        if not stamps.size or float(stamps.max() - stamps.min()) < self._slice_s:
            yield part
            return
        edges = [*np.arange(float(stamps.min()), float(stamps.max()), self._slice_s)[1:].tolist(), math.inf]
        lo = -math.inf
        for hi in edges:
            piece = [SensorChunk(c.sensor, c.stamps[m], c.xyz[m])
                     for c in part if (m := ~(c.stamps >= hi) & ~(c.stamps < lo)).any()]  # NaN stamps: first
            lo = hi
            if piece:
                yield piece

    def _submit(self, t: np.ndarray, data: np.ndarray) -> None:
        if not len(t):
            return
        if self.max_backlog_rows is not None and self._worker.pending_rows + len(t) > self.max_backlog_rows:
            self._dropped += len(t)  # identification cannot keep up: drop, count, report
            return
        self._worker.submit(t, data)

    def set_running(self, t: float, running: bool) -> None:
        """The shaker started or stopped at data time `t` (s)."""
        with self._shaker_lock:
            self._shaker.set_running(t, running)

    def set_phase(self, t: float, phase: str) -> None:
        """The shaker test phase from data time `t` (s) on."""
        with self._shaker_lock:
            self._shaker.set_phase(t, phase)

    def set_policy(self, policy: str) -> None:
        """Which windows to hand on: 'tag' (all), 'skip_running' or 'only_running' (ConfigError otherwise)."""
        with self._shaker_lock:
            self._shaker = replace(self._shaker, policy=policy)

    @property
    def shaker(self) -> ShakerLog:
        return self._shaker

    # -- output --------------------------------------------------------------------------------------------
    def _tagged(self, windows: Iterable[WindowResult]) -> Iterator[WindowResult]:
        for w in windows:
            with self._shaker_lock:
                tags = self._shaker.tags(w.start_s, w.end_s)
                keep = self._shaker.keep(tags)
            w = replace(w, tags=(*w.tags, *tags), step_s=self.step_s)
            self._windows += 1
            if keep:
                yield w
            else:
                self._skipped += 1
                if self.on_skipped is not None:
                    self.on_skipped(w)

    def ready(self) -> list[WindowResult]:
        """Windows finished so far (does not wait); raises the first identification error (offline use)."""
        return list(self._tagged(self._worker.ready()))

    def poll(self) -> tuple[list[WindowResult], list[str]]:
        """Windows finished so far and the errors met meanwhile as one-line messages, never raising (live use). With
        `restart`, a worker that died (could not start, was killed) is started again on its unfinished rows, and
        one of the messages says so."""
        windows, errors = self._worker.poll()
        return list(self._tagged(windows)), errors

    def finish(self) -> Iterator[WindowResult]:
        """End of the input: release every row, then each remaining window as soon as it is done (raising)."""
        self._submit(*self._aligner.flush())
        yield from self._tagged(self._worker.finish())

    def abandon(self) -> None:
        """Stop at once (Ctrl-C, an error): queued rows are dropped and the worker joined."""
        self._worker.abandon()

    def close(self) -> None:
        """End the input and join the worker."""
        self._worker.close()

    @property
    def counts(self) -> StreamCounts:
        return StreamCounts(windows=self._windows, skipped=self._skipped,
                            dropped_rows=self._dropped + self._worker.lost_rows,
                            late_samples=self._late + self._aligner.late,
                            duplicate_samples=self._duplicates + self._aligner.duplicates, gaps=self._gaps,
                            pending_rows=self._worker.pending_rows, worker_restarts=self._worker.restarts)
