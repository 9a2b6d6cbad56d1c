"""Samples in, finished windows out: the one streaming front end of identification, for both drivers.

`WindowStream` holds what `analyze` and the modal_identifier node used to wire each on their own: the time rule
below, the `StreamAligner` (per-sensor messages in any order -> uniform rows), the `PipelineWorker`
(identification off the caller's thread) and the `ShakerLog` (tags and the shaker policy). The aligner is used
here only, so the time rules change in one place.

The time rule (header stamps are the one time base of every length and gap check):
- Each sensor's samples, in the order they arrived, are cut into pieces where its stamps jump by more than
  `JUMP_S` (forward or back). Pieces of all sensors that overlap in time form clusters.
- A cluster that continues the data so far (not beyond the newest placed stamp + JUMP_S, not entirely before the
  rows already released) is placed: samples older than the released rows are dropped as late, or as 'clock
  stepped back' when their own sensor had already delivered newer stamps.
- A cluster elsewhere counts only when at least QUORUM sensors agree on it: then it is a forward jump (a gap:
  bridged with missing rows when shorter than a window, else the pipeline restarts after it) or a step back of
  the clocks (its repeated stamps are dropped until they pass the released rows; a step of more than a window
  restarts the pipeline on the new time). A cluster of one sensor alone ahead is held until the others confirm
  it; it is dropped as a 'stamp jump' once that sensor's later samples are placed, or the data clock has moved
  `max_delay_s` + JUMP_S past it. So one wild stamp (+1 h, +10 years) costs one sample, a sensor whose clock is
  hours off loses its own samples only, and nothing ever allocates rows for a span no data fills.
Every sample dropped or set missing is counted per sensor and reason (`StreamCounts.samples_dropped`), and each
window carries those of its time span (`DataQuality.dropped`) and the jumps and steps as notes.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import threading
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from ..model.rigid_body import RigidBodyModel
from ..results import WindowResult
from ..settings import RunSettings
from ..timebase import JUMP_S, QUORUM  # the time rule's one home
from . import align
from .align import SensorChunk, StreamAligner
from .pipeline import PipelineConfig, pipeline_id
from .shaker import ShakerLog
from .worker import PipelineWorker

STAMP_NOT_FINITE = "stamp not finite"
STAMP_JUMP = "stamp jump"
LATE = "late"
CLOCK_BACK = "clock stepped back"
DUPLICATE = "duplicate stamp"
VALUE_NOT_FINITE = "value not finite"
VALUE_OUT_OF_RANGE = "value out of range"
DROP_REASONS = {
    STAMP_NOT_FINITE: "the header stamp is NaN or infinite",
    STAMP_JUMP: "the stamp lies away from every other sensor's data and no other sensor confirmed it",
    LATE: "arrived after its rows were released (more than max_delay_s of data time after the others)",
    CLOCK_BACK: "repeats stamps its sensor had already passed: the clock stepped back",
    DUPLICATE: "a second sample for an occupied slot of the sample grid (repeated stamp)",
    VALUE_NOT_FINITE: "the acceleration is NaN or infinite (set missing)",
    VALUE_OUT_OF_RANGE: "the acceleration is beyond the aligner's range (set missing)",
}


@dataclass(frozen=True)
class StreamCounts:
    """What a stream did with its input so far (for status displays and summaries)."""

    windows: int  # windows identified (assessed or not)
    skipped: int  # windows the shaker policy did not hand on
    dropped_rows: int  # rows dropped because identification could not keep up (max_backlog_s) or its worker died
    # twice on them (PipelineWorker.lost_rows)
    late_samples: int  # samples older than the rows already released (the aligner's delay budget was exceeded)
    duplicate_samples: int  # second samples in an occupied grid slot
    gaps: int  # forward jumps of the stamps longer than a window: the pipeline restarted after each
    pending_rows: int  # rows handed to identification and not yet identified
    jumps: int = 0  # forward jumps of the stamps of QUORUM sensors shorter than a window (missing rows)
    clock_steps: int = 0  # steps back of sensors' clocks (their repeated stamps dropped, or a restart)
    samples_dropped: tuple[tuple[str, str, int], ...] = ()  # (sensor, reason, samples) since the start
    missing_samples: tuple[tuple[str, int], ...] = ()  # per sensor: slots of released rows it never filled
    worker_restarts: int = 0  # identification workers that died and were started again on their unfinished rows

    def dropped_by_reason(self) -> dict[str, int]:
        """Samples dropped or set missing per reason (all sensors)."""
        out: Counter[str] = Counter()
        for _, reason, n in self.samples_dropped:
            out[reason] += n
        return dict(out)

    @property
    def total_dropped(self) -> int:
        return sum(n for _, _, n in self.samples_dropped)


@dataclass(eq=False)  # compared by identity (its arrays have no truth value)
class _Piece:
    """A run of one sensor's samples whose stamps follow each other without a jump."""

    sensor: int
    rank: int  # arrival order among this sensor's pieces of the current chunk; -1: held from an earlier one
    stamps: np.ndarray
    xyz: np.ndarray
    after: float = math.nan  # the last stamp of the sensor's previous piece in the same chunk
    since: float = math.nan  # the data clock when it was first held
    arrived: tuple[float, float] | None = None  # the data clock's span during the call that brought it

    @property
    def lo(self) -> float:
        return float(self.stamps.min())

    @property
    def hi(self) -> float:
        return float(self.stamps.max())


def _pieces(sensor: int, stamps: np.ndarray, xyz: np.ndarray, jump_s: float) -> list[_Piece]:
    """The samples (finite stamps, arrival order) cut where consecutive stamps differ by more than `jump_s`."""
    cuts = np.flatnonzero(np.abs(np.diff(stamps)) > jump_s) + 1
    edges = [0, *cuts.tolist(), stamps.size]
    return [_Piece(sensor, k, stamps[a:b], xyz[a:b], after=float(stamps[a - 1]) if a else math.nan)
            for k, (a, b) in enumerate(itertools.pairwise(edges))]


def _clusters(pieces: list[_Piece], jump_s: float) -> list[list[_Piece]]:
    """Pieces grouped by overlap in time (within `jump_s`), in time order."""
    out: list[list[_Piece]] = []
    hi = -math.inf
    for p in sorted(pieces, key=lambda p: p.lo):
        if out and p.lo <= hi + jump_s:
            out[-1].append(p)
            hi = max(hi, p.hi)
        else:
            out.append([p])
            hi = p.hi
    return out


class WindowStream:
    """Per-sensor samples in, shaker-tagged windows out (those the shaker policy assesses).

    `kind` / `max_pending`: the `PipelineWorker`'s; `max_delay_s`: data time to wait for a late sensor before its
    samples count as missing; `max_backlog_s`: rows arriving while this much data waits for identification are
    dropped and counted (None: never drop, `submit` waits instead when `max_pending` is reached). `on_skipped` is
    called with each window the policy does not assess. `restart` (live use): a worker that died is started again on
    the rows it had not finished (`PipelineWorker`), so no window is lost. Use from one thread, except
    `set_running` / `set_phase` / `set_policy`, which any thread may call.
    """

    def __init__(self, model: RigidBodyModel, fs: float, config: PipelineConfig | None = None, *,
                 kind: str = "thread", max_pending: int = 0, max_delay_s: float = 1.0, shaker_policy: str = "tag",
                 max_backlog_s: float | None = None,
                 on_skipped: Callable[[WindowResult], None] | None = None, restart: bool = False) -> None:
        self.model = model
        self.fs = float(fs)
        self.config = config or PipelineConfig()
        settings = RunSettings(self.config.window_s, self.config.overlap, self.fs)
        self.step_s = settings.step_s  # between window starts
        self.pipeline_id = pipeline_id(self.fs, self.config)
        self.kind = kind
        self.sensor_names = tuple(s.name for s in model.facility.all_sensors)  # block, then floor sensors
        self.n_sensors = len(self.sensor_names)
        self.max_delay_s = float(max_delay_s)
        self.jump_s = max(JUMP_S, 10.0 / self.fs)
        self.quorum = min(QUORUM, self.n_sensors)
        self.max_backlog_rows = None if max_backlog_s is None else int(max_backlog_s * self.fs)
        self.on_skipped = on_skipped
        self._shaker = ShakerLog(shaker_policy)
        self._shaker_lock = threading.Lock()
        self._aligner = self._new_aligner()
        self._worker = PipelineWorker(model, self.fs, self.config, kind=kind, max_pending=max_pending,
                                      restart=restart)
        self.newest_s = -math.inf  # the data clock: the newest stamp placed (where an unstamped event goes)
        self._last = np.full(self.n_sensors, -math.inf)  # per sensor: its newest stamp placed
        self._held: list[_Piece] = []
        self._placed_rank = np.full(self.n_sensors, -2)
        self._drops: Counter[tuple[int, str]] = Counter()
        # (from, to data time, sensor, reason, samples): what each window's time span lost
        self._log: list[tuple[float, float, int, str, int]] = []
        self._placed_lo = math.inf
        self._events: list[tuple[float, str]] = []  # (data time, note) jumps and steps, for the windows
        self._missing = np.zeros(self.n_sensors, np.int64)  # of the aligners replaced at restarts
        # sensors whose stamps went back in this call of `add`: (by how much, from where on the time line)
        self._back: dict[int, tuple[float, float]] = {}
        self._stepping = False  # stamps went back in the previous call of `add` (one step spans several calls)
        self._windows = self._skipped = self._dropped = self._gaps = self._jumps = self._steps = 0
        self.restarts = 0  # times the pipeline and the time base restarted (gaps and steps longer than a window)
        self._accept_k: int | None = None  # rows before this grid index are not identified (until a restart)
        self.paused = False  # no row is identified at all (a part's warm-up), restarts or not
        self._origin_k: int | None = None  # grid index of the first row identified since the last restart
        self.hop_n = settings.hop_n  # rows between windows

    def _new_aligner(self) -> StreamAligner:
        return StreamAligner(self.n_sensors, self.fs, max_delay_s=self.max_delay_s)

    # -- input ---------------------------------------------------------------------------------------------
    def add(self, chunk: Iterable[SensorChunk]) -> None:
        """Take samples of any sensors (any order, gaps and bad stamps allowed; see the time rule) and hand the rows
        that are ready to identification."""
        pieces: list[_Piece] = []
        for c in chunk:
            stamps = np.atleast_1d(np.asarray(c.stamps, float))
            if not stamps.size:
                continue
            xyz = np.asarray(c.xyz, float).reshape(-1, 3)
            finite = np.isfinite(stamps)
            if not finite.all():
                self._drop(c.sensor, STAMP_NOT_FINITE, int((~finite).sum()), self.newest_s)
                stamps, xyz = stamps[finite], xyz[finite]
            if stamps.size:
                pieces += _pieces(c.sensor, stamps, xyz, self.jump_s)
        if not pieces and not self._held:
            return
        for p in self._held:
            p.rank = -1
        pieces, self._held = self._held + pieces, []
        self._placed_rank[:] = -2
        self._placed_lo = math.inf
        before = self.newest_s
        for cluster in sorted(_clusters(pieces, self.jump_s), key=lambda cl: (min(p.rank for p in cl),
                                                                              min(p.lo for p in cl))):
            self._decide(cluster)
        start = before if math.isfinite(before) else self._placed_lo
        for p in self._held:
            if p.arrived is None:
                p.arrived = (min(start, self.newest_s), self.newest_s)
        self._settle_held()
        self._count_step()
        self._submit(*self._aligner.pop())

    def _decide(self, cluster: list[_Piece]) -> None:
        """Place, hold or drop one cluster (the time rule in the module docstring)."""
        support = len({p.sensor for p in cluster})
        lo, hi = min(p.lo for p in cluster), max(p.hi for p in cluster)
        clock = self.newest_s
        if not math.isfinite(clock):  # nothing placed yet (or since a restart): QUORUM sensors start the time base
            if support >= self.quorum:
                self._place(cluster)
            else:
                self._hold(cluster)
            return
        floor = self._floor()
        window = self.config.window_s
        if hi >= floor and lo <= clock + self.jump_s:
            self._place(cluster)
        elif lo > clock + self.jump_s:
            if support < self.quorum:
                self._hold(cluster)
                return
            names, by = self._names(cluster), lo - clock - 1.0 / self.fs
            if lo - clock > window:  # a gap longer than a window: no window spans it
                self._restart()
                self._gaps += 1
                self._event(lo, f"stamps of {names} jumped {by:.6g} s forward: identification restarted")
            else:
                self._jumps += 1
                self._event(lo, f"stamps of {names} jumped {by:.6g} s forward: a gap of missing samples")
            self._place(cluster)
        else:  # entirely before the released rows
            back = [p for p in cluster if p.hi < self._last[p.sensor] + 0.5 / self.fs]
            if len({p.sensor for p in back}) >= self.quorum and clock - lo > window:
                self._steps += 1
                self._restart()
                self._event(lo, f"clocks of {self._names(back)} stepped back {clock + 1.0 / self.fs - lo:.6g} s: "
                            f"identification restarted on the new time; these windows' stamps repeat earlier ones")
                self._place(cluster)
                return
            for p in cluster:
                if p in back:  # counted where its sensor stood on the time line when its clock stepped back
                    self._stepped_back(p.sensor, self._last[p.sensor] + 1.0 / self.fs - p.lo)
                    self._drop(p.sensor, CLOCK_BACK, p.stamps.size, self._last[p.sensor])
                else:
                    self._drop(p.sensor, LATE if floor - p.hi <= window else STAMP_JUMP, p.stamps.size, clock)

    def _floor(self) -> float:
        """Time before which rows are released (samples before it can no longer be placed)."""
        until = self._aligner.released_until_s
        return -math.inf if until is None else until - 0.5 / self.fs

    def _place(self, cluster: list[_Piece]) -> None:
        """Hand the cluster's samples to the aligner; those it cannot place are dropped and counted."""
        floor = self._floor()
        for p in sorted(cluster, key=lambda p: p.rank):  # each sensor's pieces in the order they arrived
            s, stamps, xyz = p.sensor, p.stamps, p.xyz
            # stamps its own sensor had passed (behind the released rows, or by more than a jump): repeated
            passed = stamps < self._last[s] + 0.5 / self.fs
            back = (stamps < self._last[s] - self.jump_s) | ((stamps < floor) & passed)
            late = ~back & (stamps < floor)
            if back.any() or late.any():
                self._drop(s, CLOCK_BACK, int(back.sum()), self._last[s])
                self._drop(s, LATE, int(late.sum()), self.newest_s)
                if back.any():
                    self._stepped_back(s, self._last[s] + 1.0 / self.fs - float(stamps[back].min()))
                stamps, xyz = stamps[~(back | late)], xyz[~(back | late)]
            if not stamps.size:
                continue
            codes = self._aligner.add(s, stamps, xyz)
            for code, reason in ((align.DUPLICATE, DUPLICATE), (align.NOT_FINITE, VALUE_NOT_FINITE),
                                 (align.OUT_OF_RANGE, VALUE_OUT_OF_RANGE), (align.LATE, LATE)):
                hit = codes == code
                if hit.any():
                    self._drop_at(s, reason, stamps[hit])
            t = float(stamps.max())
            self._last[s] = max(self._last[s], t)
            self.newest_s = max(self.newest_s, t)
            self._placed_rank[s] = max(self._placed_rank[s], p.rank)
            self._placed_lo = min(self._placed_lo, float(stamps.min()))

    def _stepped_back(self, sensor: int, by_s: float) -> None:
        by, at = self._back.get(sensor, (0.0, math.inf))
        self._back[sensor] = (max(by, by_s), min(at, float(self._last[sensor])))

    def _count_step(self) -> None:
        """Stamps going back in consecutive calls of `add` are one step of the clocks: counted, and noted."""
        if self._back and not self._stepping:
            self._steps += 1
            names = ", ".join(self.sensor_names[s] for s in sorted(self._back))
            by = max(b for b, _ in self._back.values())
            self._event(min(a for _, a in self._back.values()), f"clock of {names} stepped back {by:.6g} s: "
                        f"samples with repeated stamps dropped until they pass the newest ones")
        self._stepping = bool(self._back)
        self._back = {}

    def _hold(self, cluster: list[_Piece]) -> None:
        for p in cluster:
            if math.isnan(p.since):
                p.since = self.newest_s
            self._held.append(p)

    def _settle_held(self) -> None:
        """Drop the held pieces their own sensor refuted (its later samples were placed) or nobody confirmed in
        time; keep the rest (bounded: at most the delay budget's worth of samples per sensor)."""
        horizon = self.max_delay_s + self.jump_s
        cap = int(4 * horizon * self.fs) + 1000
        kept: list[_Piece] = []
        size = Counter[int]()
        for p in reversed(self._held):  # newest first: the oldest go when a sensor holds too much
            refuted = self._placed_rank[p.sensor] > p.rank
            aged = math.isfinite(self.newest_s) and math.isfinite(p.since) and self.newest_s - p.since > horizon
            if refuted or aged or size[p.sensor] + p.stamps.size > cap:
                self._drop_held(p)
            else:
                size[p.sensor] += p.stamps.size
                kept.append(p)
        self._held = kept[::-1]

    def _drop_held(self, p: _Piece) -> None:
        """A held piece dropped as a stamp jump, counted where it arrived: right after its sensor's previous samples
        when they were placed, else spread over the data time during which it arrived."""
        if math.isfinite(p.after) and p.after <= self.newest_s + self.jump_s:
            self._drop(p.sensor, STAMP_JUMP, p.stamps.size, p.after)
        elif p.arrived is not None:
            self._drop(p.sensor, STAMP_JUMP, p.stamps.size, *p.arrived)
        else:
            self._drop(p.sensor, STAMP_JUMP, p.stamps.size, self.newest_s)

    def _restart(self) -> None:
        """Release every row, restart the pipeline and the time base (a gap or a step longer than a window)."""
        self._submit(*self._aligner.flush())
        self._worker.reset()
        self.restarts += 1
        self._accept_k = self._origin_k = None
        self._missing += self._aligner.missing
        self._aligner = self._new_aligner()
        self.newest_s = -math.inf
        self._last[:] = -math.inf
        self._back = {}

    def _names(self, pieces: Iterable[_Piece]) -> str:
        return ", ".join(self.sensor_names[s] for s in sorted({p.sensor for p in pieces}))

    def _drop(self, sensor: int, reason: str, n: int, t0: float, t1: float | None = None) -> None:
        """Count `n` samples of `sensor` dropped or set missing for `reason`, at data time `t0` (or spread over
        [t0, t1]), for the windows of that time."""
        if n <= 0:
            return
        self._drops[(sensor, reason)] += n
        t1 = t0 if t1 is None else t1
        if math.isfinite(t0) and math.isfinite(t1):
            self._log.append((t0, t1, sensor, reason, n))

    def _drop_at(self, sensor: int, reason: str, stamps: np.ndarray) -> None:
        """Count samples at their own stamps (in one-second bins)."""
        bins, counts = np.unique(np.floor(stamps), return_counts=True)
        for t, n in zip(bins.tolist(), counts.tolist(), strict=True):
            self._drop(sensor, reason, n, t)

    def _event(self, t: float, note: str) -> None:
        self._events.append((t, note))

    def _submit(self, t: np.ndarray, data: np.ndarray) -> None:
        if self.paused:
            return
        if len(t) and self._accept_k is not None:
            keep = np.rint(t * self.fs) >= self._accept_k
            t, data = t[keep], data[keep]
        if not len(t):
            return
        if self._origin_k is None:
            self._origin_k = round(float(t[0]) * self.fs)
        if self.max_backlog_rows is not None and self._worker.pending_rows + len(t) > self.max_backlog_rows:
            self._dropped += len(t)  # identification cannot keep up: drop, count, report
            self._event(float(t[0]), f"{len(t)} rows ({len(t) / self.fs:.1f} s) dropped: identification too slow")
            return
        self._worker.submit(t, data)

    # -- splitting one stream into parts identified apart --------------------------------------------------
    def accept_from(self, k: int) -> None:
        """Identify no row before grid index `k` (t = k / fs) until the next restart: the part of a recording that
        starts its windows there (`cut`); the rows before belong to the windows of the part before."""
        self._accept_k = int(k)

    def cut(self, phase_k: int | None = None) -> int | None:
        """Where the next part of this recording can start its windows: the first window start (grid index) of the
        current pipeline at or after the first row not yet released, `phase_k` being one of its window starts
        (default: its own first row). None while no row was released since the last restart, or without a phase."""
        until = self._aligner.released_until_s
        phase = self._origin_k if phase_k is None else int(phase_k)
        if until is None or phase is None or not math.isfinite(self.newest_s):
            return None
        first = round(until * self.fs)
        return phase + -((phase - first) // self.hop_n) * self.hop_n

    def state_digest(self, cut_k: int) -> str:
        """A digest of everything that decides the rows and the windows from `cut_k` on, given the same input from
        here: the time rule's state (held samples, each sensor's newest stamp, a step in progress), the aligner's
        unreleased rows, the drops and notes that windows from `cut_k` on will carry, the shaker states they see.
        Two streams with the same digest at the same input position give the same windows from `cut_k` on: how a
        part started a little earlier (a warm-up) is checked against the part before it, which ran through here."""
        t_cut = cut_k / self.fs
        h = hashlib.sha256()
        h.update(repr((self.newest_s, self._stepping, self.fs, self.max_delay_s, cut_k)).encode())
        h.update(self._last.tobytes())
        for p in self._held:
            h.update(repr((p.sensor, p.after, p.since, p.arrived)).encode())
            h.update(p.stamps.tobytes())
            h.update(p.xyz.tobytes())
        for part in self._aligner.state():
            h.update(part)
        h.update(repr([e for e in self._log if max(e[0], e[1]) >= t_cut]).encode())
        h.update(repr([e for e in self._events if e[0] >= t_cut]).encode())
        with self._shaker_lock:
            for log in (self._shaker.running, self._shaker.phase):
                before = [e for e in log if e[0] < t_cut][-1:]
                h.update(repr(before + [e for e in log if e[0] >= t_cut]).encode())
        return h.hexdigest()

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
    def _annotated(self, w: WindowResult) -> WindowResult:
        """The window with the samples dropped in its time span (per sensor and reason) and the jumps and steps
        of the stamps as notes; what no later window can cover is forgotten."""
        lo, hi = w.start_s, w.end_s
        counts: Counter[tuple[int, str]] = Counter()
        for t0, t1, sensor, reason, n in self._log:
            if t1 <= t0:
                counts[(sensor, reason)] += n if lo <= t0 < hi else 0
            else:
                counts[(sensor, reason)] += round(n * max(0.0, min(hi, t1) - max(lo, t0)) / (t1 - t0))
        counts = +counts
        notes = tuple(note for t, note in self._events if lo <= t < hi)
        dropped = tuple((self.sensor_names[s], reason, n) for (s, reason), n in sorted(counts.items()))
        keep_from = min(lo, self.newest_s - 2 * self.config.window_s) if math.isfinite(self.newest_s) else lo
        self._log = [e for e in self._log if e[1] >= keep_from]
        self._events = [e for e in self._events if e[0] >= keep_from]
        quality = replace(w.quality, dropped=(*w.quality.dropped, *dropped), notes=(*w.quality.notes, *notes))
        return replace(w, quality=quality, step_s=self.step_s, pipeline_id=self.pipeline_id)

    def _tagged(self, windows: Iterable[WindowResult]) -> Iterator[WindowResult]:
        for w in windows:
            with self._shaker_lock:
                tags = self._shaker.tags(w.start_s, w.end_s)
                keep = self._shaker.keep(tags)
            w = replace(self._annotated(w), tags=(*w.tags, *tags))
            self._windows += 1
            if keep:
                yield w
            else:
                self._skipped += 1
                if self.on_skipped is not None:
                    self.on_skipped(w)

    def ready(self) -> Iterator[WindowResult]:
        """Windows finished so far (does not wait); raises the first identification error (offline use). Taken one
        by one, so `on_skipped` sees a skipped window after the kept ones before it: the callers keep both in time
        order (a part's last window, the node's list)."""
        return self._tagged(self._worker.ready())

    def poll(self) -> tuple[Iterator[WindowResult], list[str]]:
        """Windows finished so far (taken one by one, as `ready`'s) and the errors met meanwhile as one-line
        messages, never raising (live use). With `restart`, a worker that died (could not start, was killed) is
        started again on its unfinished rows, and one of the messages says so."""
        windows, errors = self._worker.poll()
        return self._tagged(windows), errors

    def finish(self) -> Iterator[WindowResult]:
        """End of the input: samples still waiting for confirmation are dropped (counted), every row is released,
        then each remaining window comes as soon as it is done (raising)."""
        for p in self._held:
            self._drop_held(p)
        self._held = []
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
        drops = self._drops.copy()
        dropped = tuple((self.sensor_names[s], reason, n) for (s, reason), n in sorted(drops.items()) if n)
        by_reason = Counter[str]()
        for (_, reason), n in drops.items():
            by_reason[reason] += n
        missing = self._missing + self._aligner.missing
        return StreamCounts(windows=self._windows, skipped=self._skipped,
                            dropped_rows=self._dropped + self._worker.lost_rows,
                            late_samples=by_reason[LATE], duplicate_samples=by_reason[DUPLICATE], gaps=self._gaps,
                            pending_rows=self._worker.pending_rows, jumps=self._jumps, clock_steps=self._steps,
                            samples_dropped=dropped,
                            missing_samples=tuple((n, int(m)) for n, m in zip(self.sensor_names, missing,
                                                                             strict=True)),
                            worker_restarts=self._worker.restarts)
