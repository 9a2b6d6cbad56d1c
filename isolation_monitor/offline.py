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
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from . import interrupts
from .core.errors import ConfigError, DataError, IsolationMonitorError
from .core.settings import RunSettings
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
    from .split import Splitting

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


def run_settings(config: PipelineConfig, rate_hz: float | None, recording: Recording) -> RunSettings:
    """A recording's window settings: `rate_hz`, or the rate its scan found."""
    return RunSettings(config.window_s, config.overlap, rate_hz or recording.bags[0].sample_rate_hz)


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
             on_progress: Callable[[int], None] | None = None, chunk_messages: int = 40_000
             ) -> Iterator[WindowResult]:
    """The windows of one recording (bags that continue each other, read as one stream), identified as they are
    done; `facts` is filled in meanwhile (storage, rate, duration, offset, messages, stream counts). Raises on bad
    input after yielding every window finished before. What a worker runs, and what a serial run streams."""
    from .core.oma.worker import single_threaded_blas
    from .io.bagread import ImuBag

    with ImuBag(paths, model.facility, side_topics=(SHAKER_RUNNING_TOPIC, SHAKER_PHASE_TOPIC),
                chunk_messages=chunk_messages) as bag:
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


@dataclass(frozen=True)
class Options:
    """How an offline run identifies and grades, validated once (`analyze`'s and `calibrate`'s options; the
    window settings are the `PipelineConfig`'s). `rate_hz` None: the rate the header stamps advance at;
    `reference` None: assessment only, else the diagnosis' reference ('auto', 'model', 'baseline'); `jobs` None:
    the cores for a large archive, else 1."""

    rate_hz: float | None = None
    shaker_policy: str = "tag"
    thresholds: Thresholds | None = None
    reference: str | None = None
    false_alarm_days: float = 365.0
    jobs: int | None = 1
    splitting: Splitting | None = None

    def __post_init__(self) -> None:
        from .core import limits
        from .core.monitor.service import diagnosis_config
        from .core.oma.shaker import SHAKER_POLICIES

        if self.rate_hz is not None:
            limits.RATE_HZ.check(self.rate_hz, "--rate")
        if self.shaker_policy not in SHAKER_POLICIES:
            raise ConfigError(f"--shaker-policy must be one of {', '.join(SHAKER_POLICIES)}, got "
                              f"{self.shaker_policy!r}")
        if self.jobs is not None and not (isinstance(self.jobs, int) and self.jobs >= 1):
            raise ConfigError(f"--jobs must be at least 1, got {self.jobs}")
        if self.reference is not None:
            diagnosis_config(self.reference, false_alarm_days=self.false_alarm_days)  # refused before reading


@dataclass(frozen=True)
class Hooks:
    """What a caller hears while the run goes on: each window graded, each recording started, each bag or
    recording left out (name, one line why); `progress` shows a bar on stderr."""

    on_window: Callable[[Graded], None] | None = None
    on_recording: Callable[[RecordingResult], None] | None = None
    on_skip: Callable[[str, str], None] | None = None
    progress: bool = False


def analyze(bags: str | Path | Sequence[str | Path], model: RigidBodyModel, config: PipelineConfig,
            options: Options | None = None, *, hooks: Hooks | None = None, history: HistoryStore | None = None,
            executor: cf.Executor | None = None, into: Analysis | None = None) -> Analysis:
    """Analyse one recording or an archive; returns the analysis (`into`, if given, is filled window by window,
    so a caller keeps what was graded when the run stops early or raises).

    The bags (and the bags in folders) are ordered by their header stamps and grouped into recordings
    (`io.archive`); each recording is identified on its own: here, streamed, with one job or one recording; else
    on `executor` (any `concurrent.futures.Executor`, e.g. a Dask cluster's) or on `options.jobs` worker
    processes. Either way one `MonitorService` grades every window here, in time order, so the results are those
    of a serial run, diagnosed too with a `reference` (resuming from and adding to `history` if given).

    One recording: bad input raises (after keeping every finished window). Several: a recording that cannot be
    read or identified is reported (`hooks.on_skip`), kept in `result.recordings` with its error, and the others
    go on; DataError at the end when no window at all was graded."""
    from .core.oma.worker import single_threaded_blas
    from .io.analysis import Analysis
    from .io.archive import find_bags, process_pool, stop
    from .split import Splitting

    options, hooks = options or Options(), hooks or Hooks()
    inputs = [bags] if isinstance(bags, (str, Path)) else list(bags)
    result = into if into is not None else Analysis(model.facility.name, ", ".join(map(str, inputs)))
    paths = find_bags(inputs)
    skip = hooks.on_skip or (lambda name, why: None)
    pool, own, bar, finished, service, single = executor, False, None, False, None, False
    try:
        archive = _archive(paths, model, config, options, history, executor, result, skip)
        single = archive.single
        jobs = _jobs(options.jobs, archive.recs)
        if executor is None and jobs > 1:
            pool, own = process_pool(jobs), True
        bar = tqdm(total=sum(r.messages for r in archive.recs), unit="msg", unit_scale=True, desc="analyze",
                   disable=None if hooks.progress else True, leave=False, file=sys.stderr)
        # on a pool the identification starts here, and the grading's set-up below runs while the workers do
        runs = _identified(archive.recs, model, config, options, pool, jobs, options.splitting or Splitting(),
                           bar.update)
        with single_threaded_blas():  # the diagnosis' set-up: small matrices (threads only contend for the cores)
            service = _service(model, options, archive, history, result)
        with single_threaded_blas():  # the grading's linear algebra: small matrices, as identification's
            for facts in _grade_in_order(runs, service, result, hooks, single, archive.resumes):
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


@dataclass
class _Archive:
    """The recordings to analyse, in time order, and what their grading builds on."""

    recs: list[Recording]
    single: bool  # one recording, every bag readable: bad input raises
    expected: int  # windows of the whole archive and of the history's same series before it
    step_s: float  # the window step (RunSettings): the diagnosis' false-alarm calibration
    series: Series  # the first recording's
    first_s: float
    resumes: dict[int, tuple[Series, float]]  # index of a recording to analyse: where the diagnosis resumes from


def _archive(paths: Sequence[Path], model: RigidBodyModel, config: PipelineConfig, options: Options,
             history: HistoryStore | None, executor: cf.Executor | None, result: Analysis,
             skip: Callable[[str, str], None]) -> _Archive:
    """Scan the bags (unreadable ones reported), group them into recordings and leave out those the history holds
    whole already (a rerun goes on where the history ends)."""
    from .io.archive import recordings

    failures: list[tuple[str, str]] = []

    def skipped(name: str, why: str) -> None:
        failures.append((name, why))
        skip(name, why)

    rate_hz = options.rate_hz
    recs = recordings(_scan(paths, model.facility, executor, options.jobs or 1, skipped), config.window_s)
    if not recs:
        raise DataError(f"none of the {len(paths)} bags can be analysed (see above)")
    result.skipped_bags, result.planned = list(failures), len(recs)
    series = recording_series(recs[0], model, config, rate_hz)
    # windows this run can build on: the archive's, and the history's of the same series before it (the whole
    # archive's, also on a rerun that skips recordings already in the history: the same diagnosis settings)
    expected = sum(run_settings(config, rate_hz, r).expected_windows(r.duration_s) for r in recs)
    expected += history.count(series, before_s=recs[0].first_s) if history else 0
    step_s = run_settings(config, rate_hz, recs[0]).step_s
    plan = _Archive(recs, len(recs) == 1 and not failures, expected, step_s, series, recs[0].first_s, {})
    if history is not None and len(recs) > 1:
        todo = _not_in_history(recs, history, model, config, options, result, skip)
        kept, n = {id(r) for r in todo}, 0
        for k, r in enumerate(recs):  # after a recording skipped, the diagnosis resumes from the history
            if id(r) in kept:
                if k and id(recs[k - 1]) not in kept:
                    plan.resumes[n] = (recording_series(r, model, config, rate_hz), r.first_s)
                n += 1
        plan.recs = todo
    return plan


def _jobs(jobs: int | None, recs: Sequence[Recording]) -> int:
    """`jobs`, or for None the cores once the recordings hold `AUTO_PARALLEL_MESSAGES` (workers take seconds to start:
    worth it for a large archive only)."""
    from .io.archive import default_jobs

    if jobs is None:
        return default_jobs() if sum(r.messages for r in recs) >= AUTO_PARALLEL_MESSAGES else 1
    return max(int(jobs), 1)


def _service(model: RigidBodyModel, options: Options, archive: _Archive, history: HistoryStore | None,
             result: Analysis) -> MonitorService:
    """The one grading service of the run, resumed from the history before the archive's first recording."""
    from .core.monitor.service import MonitorService, diagnosis_config

    diagnosis = None if options.reference is None else diagnosis_config(
        options.reference, false_alarm_days=options.false_alarm_days, window_step_s=archive.step_s,
        expected_windows=archive.expected)
    service = MonitorService(model, options.thresholds, diagnosis, history)
    result.thresholds = service.thresholds
    result.diagnosis_config = service.diagnoser.config if service.diagnoser is not None else None
    service.restore(archive.series, before_s=archive.first_s)
    return service


def _identified(recs: Sequence[Recording], model: RigidBodyModel, config: PipelineConfig, options: Options,
                pool: cf.Executor | None, jobs: int, splitting: Splitting,
                on_progress: Callable[[int], None]) -> Iterator[tuple[RecordingResult, Iterator[WindowResult]]]:
    """Each recording's facts and windows, in time order: streamed here without a pool (from the first one asked
    for), else in parts on it (the first parts submitted at once, so the workers start before the grading is set
    up)."""
    from .io.analysis import RecordingResult

    if pool is not None:
        return _in_parts(recs, model, config, options, pool, jobs, splitting, on_progress)

    def streamed() -> Iterator[tuple[RecordingResult, Iterator[WindowResult]]]:
        for rec in recs:
            facts = RecordingResult.of(rec)
            yield facts, identify(rec.paths, model, config, facts, rate_hz=options.rate_hz,
                                  shaker_policy=options.shaker_policy,
                                  on_progress=on_progress, chunk_messages=splitting.chunk_messages)

    return streamed()


def _in_parts(recs: Sequence[Recording], model: RigidBodyModel, config: PipelineConfig, options: Options,
              pool: cf.Executor, jobs: int, splitting: Splitting,
              on_progress: Callable[[int], None]) -> Iterator[tuple[RecordingResult, Iterator[WindowResult]]]:
    """Each recording cut into parts (`split.plan`), every part of the archive identified on `pool` with at most
    `jobs` + 1 in flight, each recording's windows handed on in time order once its boundaries check out."""
    from .io.analysis import RecordingResult
    from .io.archive import in_order
    from .split import PartResult, StreamPart, identify_part, plan, windows_in_order

    planned: list[list[StreamPart]] = []
    rate_hz, shaker_policy = options.rate_hz, options.shaker_policy

    def parts() -> Iterator[StreamPart]:
        for rec in recs:
            try:
                got = plan(rec, model.facility, config, rate_hz, shaker_policy, jobs, splitting)
            except IsolationMonitorError:  # the worker meets the same problem and reports it
                got = [StreamPart(rec, model.facility, config, rate_hz, shaker_policy, splitting.chunk_messages, 0,
                                  0, None, None)]
            planned.append(got)
            yield from got

    def outcome(done: Done) -> PartResult:
        if done.error is not None:
            return PartResult(error=_why(done.error))
        got: PartResult = done.result
        return got

    def run(spec: StreamPart) -> PartResult:
        try:
            got: PartResult = pool.submit(identify_part, spec).result()
        except Exception as exc:  # the worker died
            return PartResult(error=_why(exc))
        return got

    results = (outcome(d) for d in in_order(identify_part, parts(), pool, ahead=jobs + 1))  # submitted now

    def each() -> Iterator[tuple[RecordingResult, Iterator[WindowResult]]]:
        left = [0]  # results of the recording before that its windows did not need (an error ended it)
        for i, rec in enumerate(recs):
            for _ in range(left[0]):
                next(results)
            facts = RecordingResult.of(rec)
            first = next(results)  # the recording is planned once its first part has been submitted
            mine = planned[i]
            left[0] = len(mine) - 1

            def these(first: PartResult = first) -> Iterator[PartResult]:
                yield first
                while left[0]:
                    left[0] -= 1
                    yield next(results)

            yield facts, windows_in_order(mine, these(), run, facts, on_progress)

    return each()


def recording_series(recording: Recording, model: RigidBodyModel, config: PipelineConfig,
                     rate_hz: float | None = None) -> Series:
    """The history series a recording's windows go to (facility values, identification settings and rate), known
    from its scan, before identifying it."""
    from .core.monitor.service import facility_digest
    from .core.oma.pipeline import pipeline_id

    return facility_digest(model.facility), pipeline_id(rate_hz or recording.bags[0].sample_rate_hz, config)


def _not_in_history(recs: list[Recording], history: HistoryStore, model: RigidBodyModel, config: PipelineConfig,
                    options: Options, result: Analysis, on_skip: Callable[[str, str], None]) -> list[Recording]:
    """The recordings the history does not hold whole yet (the others reported, one line each, and kept in
    `result.in_history`). Held whole: the stored windows of its series leave less than a window step less 1.5
    samples of its span uncovered (a complete run leaves at most a step less 2 samples at the tail, a run cut
    before a window at least a step less 1), and its first window, identified again, has the stored content
    (another recording whose stamps coincide, sensors stamping time since boot, is analysed, never skipped).
    Windows overlapping by half or more would hide a missing window inside; a run only ever stores a prefix of a
    recording, so none is missing."""
    from .io.analysis import RecordingResult

    todo = []
    for rec in recs:
        series = recording_series(rec, model, config, options.rate_hz)
        fs = options.rate_hz or rec.bags[0].sample_rate_hz
        step = run_settings(config, options.rate_hz, rec).step_s
        span = rec.last_s - rec.first_s
        uncovered = (1.0 - history.coverage(series, rec.first_s, rec.last_s)) * span
        if span > 0 and uncovered < step - 1.5 / fs and _same_content(rec, history, series, model, config, options):
            facts = RecordingResult.of(rec)
            facts.windows = history.count(series, before_s=rec.last_s) - history.count(
                series, before_s=rec.first_s - 0.5 * step)
            result.in_history.append(facts)
            on_skip(rec.name, f"already in the history ({facts.windows} windows of these facility values and "
                              f"settings)")
        else:
            todo.append(rec)
    return todo


def _same_content(rec: Recording, history: HistoryStore, series: Series, model: RigidBodyModel,
                  config: PipelineConfig, options: Options) -> bool:
    """Whether the recording's first window, identified again (its first window's data read, no more), is stored
    with the same content; a recording that cannot be read is not (the analysis then reports why)."""
    from .io.analysis import RecordingResult

    found = identify(rec.paths, model, config, RecordingResult.of(rec), rate_hz=options.rate_hz,
                     shaker_policy=options.shaker_policy)
    try:
        first = next(found, None)
    except IsolationMonitorError:
        return False
    finally:
        found.close()
    return first is not None and history.holds(first, series) is True


def _grade_in_order(runs: Iterable[tuple[RecordingResult, Iterator[WindowResult]]], service: MonitorService,
                    result: Analysis, hooks: Hooks, single: bool, resumes: dict[int, tuple[Series, float]] | None = None
                    ) -> Iterator[RecordingResult]:
    """Grade each recording's windows in turn with the one service; yields each recording when it is done. Before
    the recordings of `resumes` (their index: their series and first stamp) the diagnosis resumes from the history
    (the recording before was skipped: already in it)."""
    for i, (facts, found) in enumerate(runs):
        if resumes and i in resumes:
            service.restore(*resumes[i])
        result.start_recording(facts)
        if hooks.on_recording is not None:
            hooks.on_recording(facts)
        try:
            for window in found:
                graded = service.grade(window)
                for note in graded.notes:
                    tqdm.write(f"isolation-monitor analyze: warning: {note}", file=sys.stderr)
                with interrupts.deferred():  # a stop signal lands between windows: every output has the same ones
                    result.keep(graded)
                    if hooks.on_window is not None:
                        hooks.on_window(graded)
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
