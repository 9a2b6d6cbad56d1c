"""isolation-monitor analyze: identify the rigid-body modes in a recording, window by window, and grade them.

Arguments -> the bag streamed through `WindowStream` (the modal_identifier node's object: aligner, gap rule,
pipeline worker, shaker tags) -> `MonitorService` (the deviation_monitor node's: assessment, diagnosis,
effectiveness, history) -> text, JSON, results bag, report (io/analysis.py). Memory stays bounded whatever the
bag's length; whatever was finished is written even when the bag is damaged part-way or the user presses Ctrl-C.
The numerical modules load in `run` and `analyze` only, so the other subcommands start fast.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import functools
import json
import os
import socket
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from .. import interrupts
from ..core.errors import ConfigError, DataError, IsolationMonitorError
from ..topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC, absolute

if TYPE_CHECKING:
    from ..core.model.facility import Facility
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.monitor.assess import Thresholds
    from ..core.monitor.service import Graded, HistoryStore, MonitorService, Series
    from ..core.oma.pipeline import PipelineConfig
    from ..core.oma.stream import WindowStream
    from ..core.results import WindowResult
    from ..io.analysis import Analysis, RecordingResult
    from ..io.archive import BagSpan, Done, Recording
    from ..io.bagread import ImuBag

# Sensor messages an archive must hold before `--jobs`' default starts worker processes (a few seconds each, more
# on a loaded machine); below, one process identifies the recordings one after the other.
AUTO_PARALLEL_MESSAGES = 1_000_000
HELP = "identify the rigid-body modes in a bag and compare them with the model (the main offline job)"
DESCRIPTION = """Identify the block's rigid-body modes in a rosbag2 recording (MCAP or sqlite3; a bag directory, a
single .mcap/.db3 file, or a folder of segments from 'isolation-monitor record') of the facility's accelerometer
topics (sensor_msgs/Imu), window by window, with the same pipeline the live nodes run, and compare them with the
model's predicted modes: frequency deviation (%), MAC on the sensor points, damping, and a status per mode.
Then the diagnosis (the deviation_monitor node's): which support changed and by how much (%, 95 % interval,
probability), or a bridge, a payload change, a sensor fault, or none.

Reference of the diagnosis (--reference): a baseline learnt from the data needs 6 h of windows (72), which a
short recording does not have, so 'auto' (default) compares with the model itself when the recording (plus any
--history) holds fewer windows than that, and with the learnt baseline otherwise. 'model' suits a validated model
or simulated data; 'baseline' continuous monitoring (with --history, the baseline builds up over runs).

Prints a table per window and a summary; --json, --out and --report write the same results as JSON, as ROS
messages in a results bag on the input's timeline, and as an HTML page with figures. Units: s, Hz, ratio."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 directory, .mcap/.db3 file, folder of "
                        "recorded segments, or folder of such recordings (searched recursively); several give an "
                        "archive, analysed in the order of the data's own header stamps")
    parser.add_argument("--facility", help="facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--window", type=float, metavar="S", help="analysis window length in seconds "
                        "(default: the pipeline's, 600 s)")
    parser.add_argument("--overlap", type=float, metavar="F", help="overlap of consecutive windows, 0 <= F < 1 "
                        "(default 0.5)")
    parser.add_argument("--rate", type=float, metavar="HZ", help="the sensors' sample rate (default: from the "
                        "header stamps, snapped to a whole number of Hz)")
    parser.add_argument("--json", metavar="FILE", help="write the results as JSON to FILE ('-' for stdout)")
    parser.add_argument("--out", metavar="RESULTS_BAG", help="write the results as ROS messages to this new bag "
                        "(MCAP): identified modes, /diagnostics, isolation_ok")
    parser.add_argument("--report", metavar="DIR", help="write an HTML report with figures to DIR/index.html")
    parser.add_argument("--shaker-policy", choices=("tag", "skip_running", "only_running"), default="tag",
                        help="windows and the shaker state recorded on /shaker/running: 'tag' assesses all (default), "
                        "'skip_running' only ambient ones, 'only_running' only those with the shaker on")
    parser.add_argument("--threshold", action="append", default=[], metavar="NAME=VALUE",
                        help="change an assessment threshold, as the deviation_monitor node's parameter of the same "
                        "name, e.g. frequency_warn_pct=1.5 or missing_level=ERROR (repeatable)")
    parser.add_argument("--reference", choices=("auto", "model", "baseline"), default="auto",
                        help="what the diagnosis compares with: the model, a baseline learnt from the data (needs "
                        "72 windows, 6 h), or 'auto' (default): the model unless the recording plus --history holds "
                        "enough windows for the baseline")
    parser.add_argument("--history", metavar="FILE", help="SQLite file of past windows and diagnoses (created if "
                        "missing; one per facility): the diagnosis resumes its baseline and trend charts from it and "
                        "adds this run's windows (default: none, each run starts afresh); over an archive, "
                        "recordings it already holds whole are skipped, so an interrupted run goes on where it "
                        "stopped")
    parser.add_argument("--false-alarm-days", type=float, default=365.0, metavar="D", help="the diagnosis' alarm "
                        "limits allow one false alarm per D days of continuous windows (default 365)")
    parser.add_argument("--quiet", action="store_true", help="print only the summary, no per-window table")
    parser.add_argument("--jobs", type=int, metavar="N", help="identify up to N recordings of an archive at once, "
                        "each in its own worker process (default: the cores; 1: one after the other, here); the "
                        "grading stays in this process, in time order, so the results do not depend on N")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="identify the recordings on the Dask cluster whose "
                        "scheduler is at ADDRESS (tcp://host:8786; needs isolation_monitor[dask], the package on "
                        "the workers, and the bags at the same paths there); grading stays here")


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
    from ..core.oma.stream import WindowStream

    bag.check_describes(model.facility)
    if bag.duration_s < config.window_s:
        raise DataError(f"{bag.path}: bag covers {bag.duration_s:.1f} s, shorter than one {config.window_s:g} s "
                        f"analysis window (use --window)")
    fs = rate_hz or bag.sample_rate()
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
    from ..core.oma.worker import single_threaded_blas
    from ..io.bagread import ImuBag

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

    from ..core.model.rigid_body import RigidBodyModel
    from ..io.analysis import RecordingResult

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
    from ..io.archive import in_order, scan_bag, scan_or_why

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
    from ..io.bagread import describe_error

    return f"failed in its worker: {describe_error(exc)}"


def _remote(done: Done, task: IdentifyTask) -> tuple[RecordingResult, Iterator[WindowResult]]:
    """A worker's outcome as the serial run has it: its facts and its windows (then the error that ended it)."""
    from ..io.analysis import RecordingResult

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
    from ..core.monitor.service import MonitorService, diagnosis_config
    from ..core.oma.worker import single_threaded_blas
    from ..io.analysis import RecordingResult
    from ..io.archive import default_jobs, find_bags, in_order, process_pool, recordings, stop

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
    from ..core.monitor.service import facility_digest
    from ..core.oma.pipeline import pipeline_id

    return facility_digest(model.facility), pipeline_id(rate_hz or recording.bags[0].sample_rate_hz, config)


def _not_in_history(recs: list[Recording], history: HistoryStore, model: RigidBodyModel, config: PipelineConfig,
                    rate_hz: float | None, result: Analysis, on_skip: Callable[[str, str], None]) -> list[Recording]:
    """The recordings the history does not hold whole yet (the others reported, one line each, and kept in
    `result.in_history`). Held whole: the stored windows of its series leave less than a window step less 1.5
    samples of its span uncovered (a complete run leaves at most a step less 2 samples at the tail, a run cut
    before a window at least a step less 1). Windows overlapping by half or more would hide a missing window inside;
    a run only ever stores a prefix of a recording, so none is missing."""
    from ..io.analysis import RecordingResult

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


def _prepare_output_folders(args: argparse.Namespace) -> None:
    """Create the folders the outputs go to before any reading, so a bad path fails at once, not after an hour."""
    folders = [("--report", Path(args.report))] if args.report else []
    folders += [(opt, Path(value).parent) for opt, value in (("--json", args.json), ("--out", args.out))
                if value and value != "-"]
    for opt, folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{opt}: cannot create folder {folder}: {exc.strerror or exc}") from None
        if not os.access(folder, os.W_OK):
            raise ConfigError(f"{opt}: folder {folder} is not writable")


def run(args: argparse.Namespace) -> int:
    from ..core import limits
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.monitor.service import diagnosis_config, thresholds_from
    from ..core.oma.pipeline import PipelineConfig
    from ..interrupts import describe
    from ..io.analysis import Analysis, format_recording, format_window, named
    from ..io.archive import dask_executor
    from ..io.config import default_facility_path, file_sha256, load_facility
    from ..io.history import History
    from ..io.results_bag import ResultsBag

    facility_file = args.facility or default_facility_path()
    facility = load_facility(facility_file)
    sha256 = file_sha256(facility_file)  # read now: the file the model came from, even if edited meanwhile
    model = RigidBodyModel.from_facility(facility)
    for option, value, limit in (("--window", args.window, limits.WINDOW_S), ("--overlap", args.overlap,
                                 limits.OVERLAP), ("--rate", args.rate, limits.RATE_HZ)):
        if value is not None:
            limit.check(value, option)  # the ranges the nodes' parameters have (core/limits.py)
    overrides = {k: v for k, v in (("window_s", args.window), ("overlap", args.overlap)) if v is not None}
    config = PipelineConfig(**overrides)
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    thresholds = thresholds_from(args.threshold, option="--threshold")
    diagnosis_config(args.reference, false_alarm_days=args.false_alarm_days)  # bad values: refused before reading
    if args.out and Path(args.out).exists():
        raise ConfigError(f"{args.out}: results bag already exists; choose another --out or remove it")
    _prepare_output_folders(args)
    result = Analysis(facility=facility.name, bag=", ".join(args.bags), facility_file=str(facility_file),
                      facility_sha256=sha256)
    out_bag = None
    tables = not args.quiet and args.json != "-"

    def on_recording(recording: RecordingResult) -> None:
        if tables and result.planned > 1:  # an archive: say where each recording starts
            tqdm.write(format_recording(recording, result.position(recording), result.planned), file=sys.stdout)

    def on_window(graded: Graded) -> None:
        nonlocal out_bag
        rec = result.current
        if args.out:
            if out_bag is None:
                out_bag = ResultsBag(args.out, model, offset_ns=result.offset_ns)
            out_bag.write_window(graded.window, graded.assessment, offset_ns=rec.offset_ns if rec else None)
        if tables:
            tqdm.write(format_window(graded, rec.first_stamp_s if rec else result.first_stamp_s), file=sys.stdout)

    def on_skip(name: str, why: str) -> None:
        tqdm.write(f"isolation-monitor analyze: skipped {named(name, why)}", file=sys.stderr)

    failure: BaseException | None = None
    history = None
    executor, close = None, None
    try:
        jobs = args.jobs
        if args.scheduler:
            executor, workers, close = dask_executor(args.scheduler)
            jobs = args.jobs or workers
        if args.history:
            history = History(args.history, facility.name)
        analyze(args.bags, model, config, result, on_window=on_window, on_recording=on_recording,
                on_skip=on_skip, progress=True, shaker_policy=args.shaker_policy, rate_hz=args.rate,
                thresholds=thresholds, reference=args.reference, history=history,
                false_alarm_days=args.false_alarm_days, jobs=jobs, executor=executor)
    except IsolationMonitorError as exc:
        failure, result.error = exc, str(exc)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM from `timeout` (isolation_monitor.interrupts)
        failure, result.error = exc, describe(exc)
    finally:
        if out_bag is not None:
            out_bag.close()
        if history is not None:
            history.close()
        if close is not None:
            close()
    if failure is None and result.failed:  # an archive with bad recordings: the others are all there
        n, total = len(result.failed), len(result.recordings) + len(result.in_history) + len(result.skipped_bags)
        failure = DataError(f"{n} of {total} recordings could not be analysed whole (listed above); "
                            f"the results hold the others")
        result.error = str(failure)
    if result.records or result.in_history or failure is None:
        _write_outputs(args, result, model, config)
    for warning in result.warnings:
        print(f"isolation-monitor analyze: warning: {warning}", file=sys.stderr)
    if failure is not None:
        raise failure
    return 0


def _write_outputs(args: argparse.Namespace, result: Analysis, model: RigidBodyModel, config: PipelineConfig,
                   ) -> None:
    from ..core.monitor.summary import summarise
    from ..io.analysis import (
        document,
        format_archive,
        format_data,
        format_effectiveness,
        format_history,
        format_summary,
    )
    from ..io.report import write_report

    doc = document(result, model)
    summary = summarise(model, result.records, result.diagnoses)
    last = result.diagnoses[-1] if result.diagnoses else None
    if args.json == "-":
        json.dump(doc, sys.stdout, indent=1)
        print()
    else:
        if result.records:  # else a rerun with nothing new: its archive lines say so
            print(format_summary(summary, result.facility, result.bag, last))
            print(format_effectiveness(doc["effectiveness"]))
        if data := format_data(result.stream, result.sample_rate_hz):
            print(data)
        if result.planned > 1 or result.skipped_bags:
            print(format_archive(result))
        if args.history:
            print(format_history(result, args.history))
        print(f"model: {model.facility.describe_model()}")
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1), encoding="utf-8")
    if args.report and result.records:
        notes = [f"analysis stopped early: {result.error}"] if result.error else []
        settings = [("window (s)", f"{config.window_s:g}"), ("overlap", f"{config.overlap:g}"),
                    ("sample rate (Hz)", f"{result.sample_rate_hz:g}"), ("shaker policy", args.shaker_policy),
                    ("diagnosis reference (asked)", args.reference),
                    ("history", args.history or "none")]
        page = write_report(args.report, result.records, model, bag=result.bag, summary=summary, notes=notes,
                            t0=result.first_stamp_s, shown=result.shown, diagnoses=result.diagnoses,
                            thresholds=result.thresholds, diagnosis_config=result.diagnosis_config,
                            facility_file=result.facility_file, facility_sha256=result.facility_sha256,
                            settings=settings, recordings=result.recordings)
        if args.json != "-":
            print(f"report: {page}")
