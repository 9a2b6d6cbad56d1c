"""The offline driver: recordings (one bag, or an archive of them) -> `WindowStream` -> `MonitorService`.

The live nodes are the other driver of the same core objects: the modal_identifier streams through the same
`WindowStream` (aligner, gap rule, pipeline worker, shaker tags), the deviation_monitor grades with the same
`MonitorService` (assessment, diagnosis, effectiveness, history). Here an archive's bags are ordered by their
header stamps and grouped into recordings (`io.archive`), identified serially or on worker processes / a cluster,
and graded in time order, so a parallel run gives a serial run's results. `isolation-monitor analyze` and
`calibrate` are its command-line faces (commands/); benchmarks and tests call `analyze` directly.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import os
import socket
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from . import interrupts
from .core.errors import ConfigError, DataError, IsolationMonitorError
from .topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC, absolute

if TYPE_CHECKING:
    from .core.model.facility import Facility
    from .core.model.rigid_body import RigidBodyModel
    from .core.monitor.assess import Thresholds
    from .core.monitor.service import Graded, HistoryStore, MonitorService, Series
    from .core.oma.pipeline import PipelineConfig
    from .core.oma.stream import WindowStream
    from .core.results import WindowResult
    from .io.analysis import Analysis, RecordingResult
    from .io.archive import BagSpan, Done, Recording
    from .io.bagread import ImuBag

# Sensor messages an archive must hold before `--jobs`' default starts worker processes (a few seconds each, more
# on a loaded machine); below, one process identifies the recordings one after the other.
AUTO_PARALLEL_MESSAGES = 1_000_000
# a --rate further than this share from the rate the header stamps advance at is refused (the identifier's status
# warns at the same 5 %)
RATE_TOLERANCE = 0.05


def windows(bag: ImuBag, stream: WindowStream, *, offset_ns: int = 0,
            on_progress: Callable[[int], None] | None = None) -> Iterator[WindowResult]:
    """Stream the bag's sensor samples and shaker states (bag time less `offset_ns`) through `stream`, yielding each
    window as it is done. On a damaged bag every window whose data came before the damage is yielded, then the
    error is raised."""
    damage: IsolationMonitorError | None = None
    try:
        for chunk in bag.chunks():
            stream.add(chunk)
            for topic, ts, msg in bag.side_messages:
                t = (ts - offset_ns) * 1e-9
                if topic == absolute(SHAKER_RUNNING_TOPIC):
                    stream.set_running(t, bool(msg.data))  # type: ignore[attr-defined]
                else:
                    stream.set_phase(t, str(msg.data))  # type: ignore[attr-defined]
            bag.side_messages.clear()
            if on_progress is not None:
                on_progress(sum(len(c.stamps) for c in chunk))
            yield from stream.ready()
    except IsolationMonitorError as exc:  # a damaged bag: finish what was read before the damage
        damage = exc
    except BaseException:
        stream.abandon()
        raise
    try:
        yield from stream.finish()
    except BaseException:
        stream.abandon()
        raise
    if damage is not None:
        raise damage


def expected_windows(duration_s: float, config: PipelineConfig) -> int:
    """How many windows a recording of `duration_s` gives (the 'auto' reference counts them)."""
    step = config.window_s * (1.0 - config.overlap)
    return max(int((duration_s - config.window_s) // step) + 1, 0)


def open_stream(bag: ImuBag, model: RigidBodyModel, config: PipelineConfig, *, rate_hz: float | None = None,
                shaker_policy: str = "tag") -> tuple[WindowStream, float, int, float]:
    """Check an open bag against the facility and its length against a window, and set up the `WindowStream`
    its samples go through; returns the stream, the sample rate, the bag-time offset of the header stamps (ns) and
    the first stamp (s). `analyze` and `calibrate` read recordings through this."""
    from .core.oma.stream import WindowStream

    bag.check_describes(model.facility)
    silent = bag.silent_sensors()
    if len(model.facility.sensors) - len(silent) < 2:  # one triaxial sensor cannot observe six motions
        heard = [s.name for s in model.facility.sensors if s.name not in silent]
        raise DataError(f"{bag.path}: sensor(s) {', '.join(silent)} recorded no message (only "
                        f"{', '.join(heard) or 'none'} did): at least two sensors are needed for the six rigid-body "
                        f"modes")
    if bag.duration_s < config.window_s:
        raise DataError(f"{bag.path}: bag covers {bag.duration_s:.1f} s, shorter than one {config.window_s:g} s "
                        f"analysis window (use --window)")
    fs = bag.sample_rate()
    if rate_hz is not None and abs(rate_hz - fs) > RATE_TOLERANCE * fs:
        raise ConfigError(f"--rate {rate_hz:g} Hz disagrees with the {fs:g} Hz at which the header stamps of "
                          f"{bag.path} advance; leave --rate out (measured) or give {fs:g}")
    fs = rate_hz or fs
    log_ns, first_stamp_s = bag.first_message()
    # A chunk hands the aligner up to chunk_messages / n samples of each sensor at once (the live node: 0.1 s),
    # so its delay budget must span a chunk, or rows would be released before the other sensors filled them.
    stream = WindowStream(model, fs, config, kind="thread", max_pending=4, shaker_policy=shaker_policy,
                          max_delay_s=bag.chunk_messages / (bag.n_sensors * fs) + 1.0)
    return stream, fs, log_ns - round(first_stamp_s * 1e9), first_stamp_s


# -- identification of one recording (in this process or in a worker) -----------------------------------------------
def identify(paths: Sequence[Path], model: RigidBodyModel, config: PipelineConfig, facts: RecordingResult, *,
             rate_hz: float | None = None, shaker_policy: str = "tag",
             on_progress: Callable[[int], None] | None = None) -> Iterator[WindowResult]:
    """The windows of one recording (bags that continue each other, read as one stream), identified as they are
    done; `facts` is filled in meanwhile (storage, rate, duration, offset, messages, stream counts). Raises on bad
    input after yielding every window finished before. What a worker runs, and what a serial run streams."""
    from .core.oma.worker import single_threaded_blas
    from .io.bagread import ImuBag

    with ImuBag(paths, model.facility, side_topics=(SHAKER_RUNNING_TOPIC, SHAKER_PHASE_TOPIC)) as bag:
        facts.storage, facts.duration_s = bag.storage, bag.duration_s
        stream, facts.sample_rate_hz, facts.offset_ns, facts.first_stamp_s = open_stream(
            bag, model, config, rate_hz=rate_hz, shaker_policy=shaker_policy)

        def count(n: int) -> None:
            facts.messages += n
            if on_progress is not None:
                on_progress(n)

        with single_threaded_blas():
            try:
                yield from windows(bag, stream, offset_ns=facts.offset_ns, on_progress=count)
            finally:
                facts.stream = stream.counts
                facts.notes += bag.notes()


@dataclass(frozen=True)
class IdentifyTask:
    """What a worker needs to identify one recording (picklable: sent to worker processes or a Dask cluster)."""

    recording: Recording
    facility: Facility
    config: PipelineConfig
    rate_hz: float | None = None
    shaker_policy: str = "tag"


def identify_recording(task: IdentifyTask) -> tuple[RecordingResult, list[WindowResult]]:
    """A worker's job: every window of one recording, and its facts (with the error that ended it, if any: the
    windows before it are kept), how long it took and the worker's peak memory."""
    import resource
    import time

    from .core.model.rigid_body import RigidBodyModel
    from .io.analysis import RecordingResult

    wall, cpu = time.perf_counter(), time.process_time()
    facts = RecordingResult.of(task.recording)
    found: list[WindowResult] = []
    try:
        model = RigidBodyModel.from_facility(task.facility)
        found.extend(identify(task.recording.paths, model, task.config, facts, rate_hz=task.rate_hz,
                              shaker_policy=task.shaker_policy))
    except IsolationMonitorError as exc:
        facts.error = str(exc)
    facts.wall_s, facts.cpu_s = time.perf_counter() - wall, time.process_time() - cpu
    facts.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB
    facts.worker = f"{socket.gethostname()}:{os.getpid()}"
    return facts, found


# -- the archive: recordings in time order, identified anywhere, graded here ------------------------------------------
def _scan(paths: Sequence[Path], facility: Facility, executor: cf.Executor | None, ahead: int,
          on_skip: Callable[[str, str], None]) -> list[BagSpan]:
    """Where each bag's data lie; bags that cannot be read are reported (`on_skip(bag, why)`) and left out."""
    from .io.archive import in_order, scan_bag, scan_or_why

    if executor is None:
        spans = []
        for p in paths:
            try:
                spans.append(scan_bag(p, facility))
            except IsolationMonitorError as exc:
                if len(paths) == 1:
                    raise
                on_skip(str(p), str(exc))
        return spans
    spans = []
    for done in in_order(functools.partial(scan_or_why, facility=facility), paths, executor, ahead=4 * ahead):
        if done.error is None and not isinstance(done.result, str):
            spans.append(done.result)
        else:
            on_skip(str(paths[done.index]), done.result if done.error is None else _why(done.error))
    return spans


def _why(exc: BaseException) -> str:
    """One line for what stopped a recording: the user-facing message, or the exception's kind and text."""
    if isinstance(exc, IsolationMonitorError):
        return str(exc)
    from .io.bagread import describe_error

    return f"failed in its worker: {describe_error(exc)}"


def _remote(done: Done, task: IdentifyTask) -> tuple[RecordingResult, Iterator[WindowResult]]:
    """A worker's outcome as the serial run has it: its facts and its windows (then the error that ended it)."""
    from .io.analysis import RecordingResult

    if done.error is not None:
        facts = RecordingResult.of(task.recording)
        facts.error = _why(done.error)
        found: list[WindowResult] = []
    else:
        facts, found = done.result

    def replay() -> Iterator[WindowResult]:
        yield from found
        if facts.error is not None:
            raise DataError(facts.error)

    return facts, replay()


def analyze(bags: str | Path | Sequence[str | Path], model: RigidBodyModel, config: PipelineConfig,
            result: Analysis, *, on_window: Callable[[Graded], None] | None = None,
            on_recording: Callable[[RecordingResult], None] | None = None,
            on_skip: Callable[[str, str], None] | None = None, progress: bool = False,
            shaker_policy: str = "tag", rate_hz: float | None = None, thresholds: Thresholds | None = None,
            reference: str | None = None, history: HistoryStore | None = None,
            false_alarm_days: float = 365.0, jobs: int | None = 1, executor: cf.Executor | None = None
            ) -> Analysis:
    """Run the analysis of one recording or an archive into `result` (appending records as windows are graded).

    The bags (and the bags in folders) are ordered by their header stamps and grouped into recordings
    (`io.archive`); each recording is identified on its own: here, streamed, when `jobs` is 1 or there is one
    recording; else on `executor` (any `concurrent.futures.Executor`, e.g. a Dask cluster's) or on `jobs` worker
    processes (None: the cores when the archive holds `AUTO_PARALLEL_MESSAGES` or more, else 1). Either way one
    `MonitorService` grades every window here, in time order, so the results are those of a serial run. With a
    `reference` ('auto', 'model', 'baseline') each window is also diagnosed (resuming from and adding to `history`
    if given; 'auto' picks the model when the archive plus the history hold too few windows to learn a baseline);
    None: assessment only.

    One recording: bad input raises (after keeping every finished window in `result`). Several: a recording that
    cannot be read or identified is reported (`on_skip(name, why)`, one line), kept in `result.recordings` with its
    error, and the others go on; DataError at the end when no window at all was graded."""
    from .core.monitor.service import MonitorService, diagnosis_config
    from .core.oma.worker import single_threaded_blas
    from .io.analysis import RecordingResult
    from .io.archive import default_jobs, find_bags, in_order, process_pool, recordings, stop

    inputs = [bags] if isinstance(bags, (str, Path)) else list(bags)
    paths = find_bags(inputs)
    skip = on_skip or (lambda name, why: None)
    pool, own, bar, finished, service = executor, False, None, False, None
    try:
        failures: list[tuple[str, str]] = []

        def skipped(name: str, why: str) -> None:
            failures.append((name, why))
            skip(name, why)

        spans = _scan(paths, model.facility, executor, jobs or 1, skipped)
        recs = recordings(spans, config.window_s)
        if not recs:
            raise DataError(f"none of the {len(paths)} bags can be analysed (see above)")
        result.skipped_bags, result.planned = list(failures), len(recs)
        single = len(recs) == 1 and not failures
        expected = sum(expected_windows(r.duration_s, config) for r in recs)
        series = recording_series(recs[0], model, config, rate_hz)
        # windows this run can build on: the archive's, and the history's of the same series before it (the whole
        # archive's, also on a rerun that skips recordings already in the history: the same diagnosis settings)
        first_s = recs[0].first_s
        before = history.count(series, before_s=first_s) if history else 0
        resumes: dict[int, tuple[Series, float]] = {}  # index of a recording to analyse: where to resume from
        if history is not None and len(recs) > 1:  # a rerun of an archive goes on where the history ends
            todo = _not_in_history(recs, history, model, config, rate_hz, result, skip)
            kept, n = {id(r) for r in todo}, 0
            for k, r in enumerate(recs):  # after a recording skipped, the diagnosis resumes from the history
                if id(r) in kept:
                    if k and id(recs[k - 1]) not in kept:
                        resumes[n] = (recording_series(r, model, config, rate_hz), r.first_s)
                    n += 1
            recs = todo
        if jobs is None:  # workers take seconds to start: worth it for a large archive only
            jobs = default_jobs() if sum(r.messages for r in recs) >= AUTO_PARALLEL_MESSAGES else 1
        if executor is None and jobs > 1 and len(recs) > 1:
            pool, own = process_pool(min(jobs, len(recs))), True
        diagnosis = None if reference is None else diagnosis_config(
            reference, false_alarm_days=false_alarm_days, window_step_s=config.window_s * (1.0 - config.overlap),
            expected_windows=expected + before)
        service = MonitorService(model, thresholds, diagnosis, history)
        result.thresholds = service.thresholds
        result.diagnosis_config = service.diagnoser.config if service.diagnoser is not None else None
        service.restore(series, before_s=first_s)
        bar = tqdm(total=sum(r.messages for r in recs), unit="msg", unit_scale=True, desc="analyze",
                   disable=None if progress else True, leave=False, file=sys.stderr)
        tasks = [IdentifyTask(r, model.facility, config, rate_hz, shaker_policy) for r in recs]
        if pool is None or len(recs) == 1:
            def serial() -> Iterator[tuple[RecordingResult, Iterator[WindowResult]]]:
                for task in tasks:
                    facts = RecordingResult.of(task.recording)
                    yield facts, identify(task.recording.paths, model, config, facts, rate_hz=rate_hz,
                                          shaker_policy=shaker_policy, on_progress=bar.update)
            runs = serial()
        else:
            ahead = jobs + 1  # the workers' tasks and one ready to start: results wait only for earlier ones
            runs = (_remote(done, tasks[done.index])
                    for done in in_order(identify_recording, tasks, pool, ahead=ahead,
                                         on_done=lambda i: bar.update(recs[i].messages)))
        with single_threaded_blas():  # the grading's linear algebra: small matrices, as identification's
            for facts in _grade_in_order(runs, service, result, on_window, on_recording, single, resumes):
                if facts.error is not None:
                    skip(facts.name, facts.error)
        finished = True
    finally:
        if bar is not None:
            bar.close()
        if service is not None:
            result.restored_windows = service.restored
            result.history_added, result.history_known = service.history_added, service.history_known
            result.history_failed = list(service.history_failed)
        if own and pool is not None:
            stop(pool, at_once=not finished)
    if not result.records and not (result.in_history and not result.recordings):
        where = inputs[0] if single else f"{len(result.recordings)} recordings"
        raise DataError(f"{where}: no complete {config.window_s:g} s window in {result.duration_s:.1f} s of data "
                        f"(gaps?); use a shorter --window")
    return result


def recording_series(recording: Recording, model: RigidBodyModel, config: PipelineConfig,
                     rate_hz: float | None = None) -> Series:
    """The history series a recording's windows go to (facility values, identification settings and rate), known
    from its scan, before identifying it."""
    from .core.monitor.service import facility_digest
    from .core.oma.pipeline import pipeline_id

    return facility_digest(model.facility), pipeline_id(rate_hz or recording.bags[0].sample_rate_hz, config)


def _not_in_history(recs: list[Recording], history: HistoryStore, model: RigidBodyModel, config: PipelineConfig,
                    rate_hz: float | None, result: Analysis, on_skip: Callable[[str, str], None]) -> list[Recording]:
    """The recordings the history does not hold whole yet (the others reported, one line each, and kept in
    `result.in_history`). Held whole: the stored windows of its series leave less than a window step less 1.5
    samples of its span uncovered (a complete run leaves at most a step less 2 samples at the tail, a run cut
    before a window at least a step less 1). Windows overlapping by half or more would hide a missing window inside;
    a run only ever stores a prefix of a recording, so none is missing."""
    from .io.analysis import RecordingResult

    step = config.window_s * (1.0 - config.overlap)
    todo = []
    for rec in recs:
        series = recording_series(rec, model, config, rate_hz)
        fs = rate_hz or rec.bags[0].sample_rate_hz
        span = rec.last_s - rec.first_s
        uncovered = (1.0 - history.coverage(series, rec.first_s, rec.last_s)) * span
        if span > 0 and uncovered < step - 1.5 / fs:
            facts = RecordingResult.of(rec)
            facts.windows = history.count(series, before_s=rec.last_s) - history.count(
                series, before_s=rec.first_s - 0.5 * step)
            result.in_history.append(facts)
            on_skip(rec.name, f"already in the history ({facts.windows} windows of these facility values and "
                              f"settings)")
        else:
            todo.append(rec)
    return todo


def _grade_in_order(runs: Iterable[tuple[RecordingResult, Iterator[WindowResult]]], service: MonitorService,
                    result: Analysis, on_window: Callable[[Graded], None] | None,
                    on_recording: Callable[[RecordingResult], None] | None,
                    single: bool, resumes: dict[int, tuple[Series, float]] | None = None
                    ) -> Iterator[RecordingResult]:
    """Grade each recording's windows in turn with the one service; yields each recording when it is done. Before
    the recordings of `resumes` (their index: their series and first stamp) the diagnosis resumes from the history
    (the recording before was skipped: already in it)."""
    for i, (facts, found) in enumerate(runs):
        if resumes and i in resumes:
            service.restore(*resumes[i])
        result.start_recording(facts)
        if on_recording is not None:
            on_recording(facts)
        try:
            for window in found:
                graded = service.grade(window)
                for note in graded.notes:
                    tqdm.write(f"isolation-monitor analyze: warning: {note}", file=sys.stderr)
                with interrupts.deferred():  # a stop signal lands between windows: every output has the same ones
                    result.keep(graded)
                    if on_window is not None:
                        on_window(graded)
        except IsolationMonitorError as exc:
            if single:
                raise
            facts.error = str(exc)
        except Exception as exc:  # anything a recording's identification raised must not lose the other recordings
            if single:
                raise
            facts.error = _why(exc)
        except BaseException:  # Ctrl-C: this recording stops here
            facts.error = "interrupted"
            raise
        finally:
            # a stop raised here (not inside the identification) must still join its worker thread at once: a
            # thread left inside native FFT/LAPACK code aborts the interpreter at exit
            close = getattr(found, "close", None)
            if close is not None:
                close()
            result.end_recording(facts)
        yield facts
