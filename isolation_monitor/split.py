"""One continuous recording identified in parts, on every core or a cluster, with the serial run's windows.

A part is a run of the recording's chunks (`ImuBag.read` numbers them: `chunk_messages` messages each, as the serial
run reads them). A worker reads its part itself (paths and chunk numbers travel, never samples), starting a few
chunks early (a warm-up: the time rule, the aligner and the shaker states settle), identifies the rows from the
part's first window start on (`WindowStream.accept_from`: a start of the serial run's window grid, at or after the
first row not yet released when its first chunk comes) and goes on past its last chunk until it has the last window
starting before the next part's cut (one window step before it: no window is identified twice). At each part
boundary both sides digest the stream's state (`WindowStream.state_digest`): the part before, which ran through
the boundary as the serial run does, and the part after, which started fresh. Equal digests and cut points mean
equal windows from the cut on; the client checks them in order and grades the windows in time order, so the result
is the serial one, window for window.
A boundary that does not check out (a stamp jump inside the warm-up, a shaker state set long before, a pipeline
restart that moved the window grid) is not trusted: that part runs again from the part before it (from its start,
its windows already graded left out), which costs time and never correctness. Counts (samples dropped, gaps,
jumps ...) are each part's differences between its boundaries, added up; what reading found odd or lost is added
into the client's own opening of the recording, which writes the notes and the loss line as the serial run does.
"""

from __future__ import annotations

import math
import os
import resource
import socket
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any

from .core.errors import DataError, IsolationMonitorError
from .topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC, absolute

if TYPE_CHECKING:
    from .core.model.facility import Facility
    from .core.oma.pipeline import PipelineConfig
    from .core.oma.stream import StreamCounts
    from .core.results import WindowResult
    from .io.analysis import RecordingResult
    from .io.archive import Recording

SIDE_TOPICS = (SHAKER_RUNNING_TOPIC, SHAKER_PHASE_TOPIC)


@dataclass(frozen=True)
class Splitting:
    """How recordings are cut into parts: chunk size (messages, the serial run's), the fewest and the most chunks in
    a part (the most bounds a worker's memory, its windows, whatever the recording's length: 256 chunks of 40 000
    messages are 14 h at 4 sensors x 50 Hz), parts per job (smaller parts balance the workers; each costs a warm-up
    and a tail of re-read chunks) and the warm-up (chunks read before a part's first one)."""

    chunk_messages: int = 40_000
    min_chunks: int = 12
    max_chunks: int = 256
    parts_per_job: int = 2  # 24 h in 1 GB files, --jobs 2 (bench_stream, before last_share): 4 per job 1.11x, 2 1.44x
    warmup_chunks: int = 2
    last_share: float = 0.25  # the last `jobs` parts' size against the others': the client grades the last part's
    # windows only once it is done, so a short last round shortens the time no worker is busy


@dataclass(frozen=True)
class StreamPart:
    """What a worker needs to identify one part of a recording (picklable)."""

    recording: Recording
    facility: Facility
    config: PipelineConfig
    rate_hz: float | None
    shaker_policy: str
    chunk_messages: int
    index: int  # the part's number in its recording
    read_from: int  # chunk number where reading starts (a warm-up before `begin`)
    begin: int | None  # chunk number at whose start the part's windows begin (None: the recording's start)
    end: int | None  # chunk number at whose start the next part begins (None: the recording's end)
    cut_k: int | None = None  # the first window start (grid index) when known; else the guess below decides it
    skip_windows: int = 0  # windows from the start that were graded already (a part run again)
    count_from: int | None = None  # chunk number its counts and tallies start from (default: `begin`)


@dataclass
class PartResult:
    """A part's windows and what the client checks and adds up."""

    windows: list[WindowResult] = field(default_factory=list)
    skipped: int = 0  # windows the shaker policy left out
    enter: tuple[str, int] | None = None  # (state digest, cut) at `begin`
    leave: tuple[str, int] | None = None  # (state digest, cut) at `end`, where the next part starts
    counts: StreamCounts | None = None  # the part's chunks' counts (differences at its boundaries)
    tallies: dict[str, Any] = field(default_factory=dict)  # what reading its chunks counted
    monotone: bool = True  # window starts only increased (a step back of the clocks restarting the pipeline: not)
    reached_end: bool = False
    facts: RecordingResult | None = None  # storage, rate, offset... (the worker's open of the recording)
    error: str | None = None
    wall_s: float = math.nan
    cpu_s: float = math.nan
    peak_rss_mb: float = math.nan
    worker: str = ""


def plan(recording: Recording, facility: Facility, config: PipelineConfig, rate_hz: float | None,
         shaker_policy: str, jobs: int, splitting: Splitting) -> list[StreamPart]:
    """The parts of one recording: one when it is short or not an indexed MCAP recording (read from its start)."""
    from .io.bagread import ImuBag

    size = splitting.chunk_messages
    with ImuBag(recording.paths, facility, chunk_messages=size, side_topics=SIDE_TOPICS) as bag:
        chunks = -(-bag.read_messages // size)
        seekable = bag.seekable
    n = max(1, min(jobs * splitting.parts_per_job, chunks // max(1, splitting.min_chunks)),
            -(-chunks // max(1, splitting.max_chunks))) if seekable else 1

    def part(i: int, begin: int | None, end: int | None) -> StreamPart:
        read_from = 0 if begin is None else max(0, begin - splitting.warmup_chunks)
        return StreamPart(recording, facility, config, rate_hz, shaker_policy, size, i, read_from, begin, end)

    edges = part_edges(chunks, n, jobs, splitting)
    return [part(i, edges[i] if i else None, edges[i + 1] if i + 1 < n else None) for i in range(n)]


def part_edges(chunks: int, n: int, jobs: int, splitting: Splitting) -> list[int]:
    """The chunk numbers where `n` parts of `chunks` chunks begin (and the end): equal parts, but for a last round
    of `jobs` parts `last_share` the others' size when there are more parts than jobs and every part stays within
    `min_chunks` ... `max_chunks`."""
    weights = [1.0] * n
    if n > jobs:
        weights[n - jobs:] = [splitting.last_share] * jobs
        big = chunks / sum(weights)
        if not (big <= splitting.max_chunks and big * splitting.last_share >= splitting.min_chunks):
            weights = [1.0] * n
    total, edges, seen = sum(weights), [0], 0.0
    for w in weights:
        seen += w
        edges.append(round(seen * chunks / total))
    return edges


def identify_part(part: StreamPart) -> PartResult:
    """A worker's job: the windows of one part of a recording (see the module docstring), its counts and tallies,
    the state digests at its boundaries, its cost and the worker's peak memory."""
    from .core.model.rigid_body import RigidBodyModel
    from .core.oma.worker import reused_heap, single_threaded_blas
    from .io.analysis import RecordingResult
    from .io.bagread import ImuBag
    from .offline import open_stream

    wall, cpu = time.perf_counter(), time.process_time()
    out = PartResult()
    facts = RecordingResult.of(part.recording)
    try:
        model = RigidBodyModel.from_facility(part.facility)
        with reused_heap(), ImuBag(part.recording.paths, model.facility, chunk_messages=part.chunk_messages,
                                   side_topics=SIDE_TOPICS) as bag, single_threaded_blas():
            facts.storage, facts.duration_s = bag.storage, bag.duration_s
            stream, fs, facts.offset_ns, facts.first_stamp_s = open_stream(
                bag, model, part.config, rate_hz=part.rate_hz, shaker_policy=part.shaker_policy)
            facts.sample_rate_hz = fs
            out.facts = facts
            _run(part, bag, stream, fs, facts.offset_ns, out)
            out.tallies = bag.tallies()
    except IsolationMonitorError as exc:
        out.error = str(exc)
    out.wall_s, out.cpu_s = time.perf_counter() - wall, time.process_time() - cpu
    out.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB
    out.worker = f"{socket.gethostname()}:{os.getpid()}"
    return out


def _run(part: StreamPart, bag: Any, stream: Any, fs: float, offset_ns: int, out: PartResult) -> None:
    """Stream the part's chunks (from its warm-up on) and keep its windows (see the module docstring)."""
    from .core.oma.stream import StreamCounts

    begin, end = part.begin, part.end
    count_from = part.count_from if part.count_from is not None else begin or 0
    counted = range(count_from, end if end is not None else 1 << 62)
    base = StreamCounts(0, 0, 0, 0, 0, 0, 0)
    top: StreamCounts | None = None
    cut_end: int | None = None
    last = -math.inf
    skip = part.skip_windows
    done = False

    def take(w: WindowResult, kept: bool) -> None:
        nonlocal last, done, skip
        if done:
            return
        k = round(w.start_s * fs)
        if k <= last:
            out.monotone = False
        last = k
        if cut_end is not None and k >= cut_end:
            done = True
            return
        if skip:
            skip -= 1
        elif kept:
            out.windows.append(w)
        else:
            out.skipped += 1
        # the next window would start at the next part's cut: stop reading now, before its rows are complete (it is
        # the next part's to identify)
        done = cut_end is not None and k + stream.hop_n >= cut_end

    stream.on_skipped = lambda w: take(w, False)
    phase = round(bag.stamp_span()[0] * fs)
    stream.paused = begin is not None  # the warm-up: no row is identified before the part's cut
    finished = False
    try:
        for i, chunk in enumerate(bag.read(part.read_from, counted), start=part.read_from):
            if begin is not None and i == begin:
                cut = part.cut_k if part.cut_k is not None else stream.cut(phase)
                if cut is None:
                    break  # nothing released yet: this part cannot start here (the client continues the one before)
                out.enter = (stream.state_digest(cut), cut)
                stream.paused = False
                stream.accept_from(cut)
            if i == count_from:
                base = stream.counts
            if end is not None and i == end:
                top = stream.counts
                cut_end = stream.cut()
                if cut_end is None:  # nothing released since a restart: the next part cannot start here
                    break
                out.leave = (stream.state_digest(cut_end), cut_end)
            stream.add(chunk)
            _side(bag, stream, offset_ns)
            for w in stream.ready():
                take(w, True)
            if done:
                break
        else:
            for w in stream.finish():
                take(w, True)
            finished = True
            out.reached_end = not done  # else the next part's windows came at the very end: it has them
    finally:
        if not finished:
            stream.abandon()
    if top is None:
        top = stream.counts
    out.counts = replace(difference(top, base, stream.sensor_names), windows=len(out.windows) + out.skipped,
                         skipped=out.skipped, pending_rows=0)


def _side(bag: Any, stream: Any, offset: int) -> None:
    """The shaker states read with the last chunk, on the data's time line (as `offline.windows` places them)."""
    for topic, ts, msg in bag.side_messages:
        t = (ts - offset) * 1e-9
        if topic == absolute(SHAKER_RUNNING_TOPIC):
            stream.set_running(t, bool(msg.data))
        else:
            stream.set_phase(t, str(msg.data))
    bag.side_messages.clear()


def difference(b: StreamCounts, a: StreamCounts, names: Sequence[str]) -> StreamCounts:
    """Counts `b` less the earlier counts `a` of the same stream."""
    return combine([b, a], names, sign=-1)


def combine(counts: Sequence[StreamCounts], names: Sequence[str], sign: int = 1) -> StreamCounts:
    """The first counts plus (`sign` 1) or less (-1) the others, in the serial stream's order of sensors and reasons."""
    from .core.oma.stream import StreamCounts

    order = {n: i for i, n in enumerate(names)}
    dropped: Counter[tuple[str, str]] = Counter()
    missing: Counter[str] = Counter()
    for j, c in enumerate(counts):
        f = 1 if j == 0 else sign
        for s, r, n in c.samples_dropped:
            dropped[s, r] += f * n
        for s, n in c.missing_samples:
            missing[s] += f * n
    keyed = {"samples_dropped": tuple((s, r, n) for (s, r), n in sorted(dropped.items(),
                                                                          key=lambda e: (order[e[0][0]], e[0][1]))
                                      if n),
             "missing_samples": tuple((s, missing[s]) for s in names)}
    values = {}
    for f_ in fields(StreamCounts):
        if f_.name in keyed:
            values[f_.name] = keyed[f_.name]
        else:
            values[f_.name] = getattr(counts[0], f_.name) + sign * sum(getattr(c, f_.name) for c in counts[1:])
    return StreamCounts(**values)


# -- the client: parts in order, boundaries checked, windows handed on in time order ---------------------------------
@dataclass
class _Trusted:
    """The last part run as the serial run runs it, and how it was run."""

    spec: StreamPart
    result: PartResult

    @property
    def taken(self) -> int:
        return self.spec.skip_windows + len(self.result.windows) + self.result.skipped


def windows_in_order(parts: Sequence[StreamPart], results: Iterator[PartResult],
                     run: Callable[[StreamPart], PartResult], facts: RecordingResult,
                     on_progress: Callable[[int], None] | None = None) -> Iterator[WindowResult]:
    """The recording's windows, part after part as `results` brings them (in order), each boundary checked: a
    part whose entry does not match the exit of the part before, or follows a part whose windows went back in time,
    is replaced by `run` of it again (at the trusted cut) or of a part continuing the last trusted one. Fills
    `facts` as the serial run does (the reading's notes and losses, the stream counts); raises what ended the
    recording after its windows."""
    from .io.bagread import BagError, ImuBag

    first = parts[0]
    names = tuple(s.name for s in first.facility.all_sensors)
    counts: list[StreamCounts] = []
    tallies: list[dict[str, Any]] = []
    trusted: _Trusted | None = None
    error: str | None = None
    for part, got in zip(parts, results, strict=False):
        if trusted is not None and trusted.result.reached_end:
            continue  # planned past the recording's end
        spec = part
        if trusted is not None and not _fits(got, trusted.result):
            spec, got = _again(part, got, trusted, run)
        if got.facts is not None and trusted is None:
            _set_facts(facts, got.facts)
        trusted = _Trusted(spec, got)
        _add_cost(facts, got)
        yield from got.windows
        if on_progress is not None:
            on_progress(got.tallies.get("messages_read", 0))
        if got.counts is not None:
            counts.append(got.counts)
        tallies.append(got.tallies)
        if got.error is not None:
            error = got.error
            break
    if counts:
        facts.stream = combine(counts, names)
    with ImuBag(first.recording.paths, first.facility, chunk_messages=first.chunk_messages,
                side_topics=SIDE_TOPICS) as bag:
        bag.sample_rate()  # the opening's own notes (clocks)
        for t in tallies:
            bag.add_tallies(t)
        facts.messages = bag.messages_read
        facts.notes += bag.notes()
        lost = bag.lost()
    if error is not None:
        raise DataError(error)
    if lost:
        raise BagError(f"{bag.path}: {lost}")


def _fits(got: PartResult, before: PartResult) -> bool:
    """Whether a part's start is where the part before left the stream (then its windows are the serial run's)."""
    return before.monotone and before.leave is not None and got.enter == before.leave


def _again(part: StreamPart, got: PartResult, trusted: _Trusted, run: Callable[[StreamPart], PartResult]
           ) -> tuple[StreamPart, PartResult]:
    """A part whose start did not check out: when only its cut differs (a restart moved the window grid), run it
    again at the trusted cut; else continue the last trusted part through the rest of the recording, its windows
    already graded left out and counting from where it stopped (the serial run, from there on)."""
    leave = trusted.result.leave
    if trusted.result.monotone and leave is not None and got.enter is not None and got.enter[1] != leave[1]:
        spec = replace(part, cut_k=leave[1])
        again = run(spec)
        if again.enter == leave:
            return spec, again
    before = trusted.spec
    spec = replace(before, index=part.index, end=None, count_from=before.end, skip_windows=trusted.taken,
                   cut_k=None if trusted.result.enter is None else trusted.result.enter[1])
    return spec, run(spec)


def _add_cost(facts: RecordingResult, got: PartResult) -> None:
    """The workers that identified the recording's parts, their time added up and the largest peak memory."""
    if not got.worker:
        return
    workers = [w for w in (facts.worker or "").split() if w]
    facts.worker = " ".join(dict.fromkeys([*workers, got.worker]))
    facts.wall_s = got.wall_s if math.isnan(facts.wall_s) else facts.wall_s + got.wall_s
    facts.cpu_s = got.cpu_s if math.isnan(facts.cpu_s) else facts.cpu_s + got.cpu_s
    facts.peak_rss_mb = got.peak_rss_mb if math.isnan(facts.peak_rss_mb) else max(facts.peak_rss_mb, got.peak_rss_mb)


def _set_facts(facts: RecordingResult, got: RecordingResult) -> None:
    facts.storage, facts.duration_s, facts.sample_rate_hz = got.storage, got.duration_s, got.sample_rate_hz
    facts.offset_ns, facts.first_stamp_s = got.offset_ns, got.first_stamp_s
