"""isolation-monitor analyze: identify the rigid-body modes in a recording, window by window, and grade them.

Arguments -> the bag streamed through `WindowStream` (the modal_identifier node's object: aligner, gap rule,
pipeline worker, shaker tags) -> `MonitorService` (the deviation_monitor node's: assessment, diagnosis,
effectiveness, history) -> text, JSON, results bag, report (io/analysis.py). Memory stays bounded whatever the
bag's length; whatever was finished is written even when the bag is damaged part-way or the user presses Ctrl-C.
The numerical modules load in `run` and `analyze` only, so the other subcommands start fast.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from ..core.errors import ConfigError, DataError, IsolationMonitorError
from ..topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC

if TYPE_CHECKING:
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.monitor.assess import Thresholds
    from ..core.monitor.service import Graded, HistoryStore
    from ..core.oma.pipeline import PipelineConfig
    from ..core.oma.stream import WindowStream
    from ..core.results import WindowResult
    from ..io.analysis import Analysis
    from ..io.bagread import ImuBag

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
    parser.add_argument("bag", help="rosbag2 directory, .mcap/.db3 file, or folder of recorded segments")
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
                        "adds this run's windows (default: none, each run starts afresh)")
    parser.add_argument("--false-alarm-days", type=float, default=365.0, metavar="D", help="the diagnosis' alarm "
                        "limits allow one false alarm per D days of continuous windows (default 365)")
    parser.add_argument("--quiet", action="store_true", help="print only the summary, no per-window table")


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
                if topic == SHAKER_RUNNING_TOPIC:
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


def analyze(bag_path: str | Path, model: RigidBodyModel, config: PipelineConfig, result: Analysis, *,
            on_window: Callable[[Graded], None] | None = None, progress: bool = False,
            shaker_policy: str = "tag", rate_hz: float | None = None, thresholds: Thresholds | None = None,
            reference: str | None = None, history: HistoryStore | None = None,
            false_alarm_days: float = 365.0) -> Analysis:
    """Run the analysis into `result` (appending records as windows finish); raises on bad input after keeping
    every finished window in `result`. With a `reference` ('auto', 'model', 'baseline') each window is also
    diagnosed (resuming from and adding to `history` if given; 'auto' picks the model when the recording plus the
    history hold too few windows to learn a baseline); None: assessment only."""
    from ..core.monitor.service import MonitorService, diagnosis_config, facility_digest
    from ..core.oma.pipeline import pipeline_id
    from ..core.oma.worker import single_threaded_blas
    from ..io.bagread import ImuBag

    with ImuBag(bag_path, model.facility, side_topics=(SHAKER_RUNNING_TOPIC, SHAKER_PHASE_TOPIC)) as bag:
        result.storage, result.duration_s = bag.storage, bag.duration_s
        stream, result.sample_rate_hz, result.offset_ns, result.first_stamp_s = open_stream(
            bag, model, config, rate_hz=rate_hz, shaker_policy=shaker_policy)
        series = (facility_digest(model.facility), pipeline_id(result.sample_rate_hz, config))
        # windows this run can build on: the recording's, and the history's of the same series before it
        before = history.count(series, before_s=result.first_stamp_s) if history else 0
        diagnosis = None if reference is None else diagnosis_config(
            reference, false_alarm_days=false_alarm_days, window_step_s=config.window_s * (1.0 - config.overlap),
            expected_windows=expected_windows(bag.duration_s, config) + before)
        service = MonitorService(model, thresholds, diagnosis, history)
        service.restore(series, before_s=result.first_stamp_s)
        bar = tqdm(total=bag.message_count, unit="msg", unit_scale=True, desc="analyze",
                   disable=None if progress else True, leave=False, file=sys.stderr)

        def count(n: int) -> None:
            result.messages += n
            bar.update(n)

        with single_threaded_blas():
            try:
                for window in windows(bag, stream, offset_ns=result.offset_ns, on_progress=count):
                    graded = service.grade(window)
                    for note in graded.notes:
                        tqdm.write(f"isolation-monitor analyze: warning: {note}", file=sys.stderr)
                    result.keep(graded)
                    if on_window is not None:
                        on_window(graded)
            finally:
                bar.close()
                result.stream = stream.counts
                result.restored_windows = service.restored
                result.history_added, result.history_known = service.history_added, service.history_known
                result.warnings = bag.notes()
    if not result.records:
        raise DataError(f"{bag_path}: no complete {config.window_s:g} s window in {result.duration_s:.1f} s of data "
                        f"(gaps?); use a shorter --window")
    return result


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
    from ..io.analysis import Analysis, format_window
    from ..io.config import default_facility_path, load_facility
    from ..io.history import History
    from ..io.results_bag import ResultsBag

    facility = load_facility(args.facility or default_facility_path())
    model = RigidBodyModel.from_facility(facility)
    for option, value, limit in (("--window", args.window, limits.WINDOW_S), ("--overlap", args.overlap,
                                 limits.OVERLAP), ("--rate", args.rate, limits.RATE_HZ)):
        if value is not None:
            limit.check(value, option)  # the ranges the nodes' parameters have (core/limits.py)
    overrides = {k: v for k, v in (("window_s", args.window), ("overlap", args.overlap)) if v is not None}
    config = PipelineConfig(**overrides)
    thresholds = thresholds_from(args.threshold, option="--threshold")
    diagnosis_config(args.reference, false_alarm_days=args.false_alarm_days)  # bad values: refused before reading
    if args.out and Path(args.out).exists():
        raise ConfigError(f"{args.out}: results bag already exists; choose another --out or remove it")
    _prepare_output_folders(args)
    result = Analysis(facility=facility.name, bag=str(args.bag))
    out_bag = None

    def on_window(graded: Graded) -> None:
        nonlocal out_bag
        if args.out:
            if out_bag is None:
                out_bag = ResultsBag(args.out, model, offset_ns=result.offset_ns)
            out_bag.write_window(graded.window, graded.assessment)
        if not args.quiet and args.json != "-":
            tqdm.write(format_window(graded, result.first_stamp_s), file=sys.stdout)

    failure: BaseException | None = None
    history = None
    try:
        if args.history:
            history = History(args.history, facility.name)
        analyze(args.bag, model, config, result, on_window=on_window, progress=True,
                shaker_policy=args.shaker_policy, rate_hz=args.rate, thresholds=thresholds,
                reference=args.reference, history=history, false_alarm_days=args.false_alarm_days)
    except IsolationMonitorError as exc:
        failure, result.error = exc, str(exc)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM from `timeout` (isolation_monitor.interrupts)
        failure, result.error = exc, describe(exc)
    finally:
        if out_bag is not None:
            out_bag.close()
        if history is not None:
            history.close()
    if result.records or failure is None:
        _write_outputs(args, result, model)
    for warning in result.warnings:
        print(f"isolation-monitor analyze: warning: {warning}", file=sys.stderr)
    if failure is not None:
        raise failure
    return 0


def _write_outputs(args: argparse.Namespace, result: Analysis, model: RigidBodyModel) -> None:
    from ..core.monitor.summary import summarise
    from ..io.analysis import document, format_data, format_effectiveness, format_history, format_summary
    from ..io.report import write_report

    doc = document(result, model)
    summary = summarise(model, result.records, result.diagnoses)
    last = result.diagnoses[-1] if result.diagnoses else None
    if args.json == "-":
        json.dump(doc, sys.stdout, indent=1)
        print()
    else:
        print(format_summary(summary, result.facility, result.bag, last))
        print(format_effectiveness(doc["effectiveness"]))
        if data := format_data(result.stream, result.sample_rate_hz):
            print(data)
        if args.history:
            print(format_history(result, args.history))
        print(f"model: {model.facility.describe_model()}")
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1), encoding="utf-8")
    if args.report and result.records:
        notes = [f"analysis stopped early: {result.error}"] if result.error else []
        page = write_report(args.report, result.records, model, bag=result.bag, summary=summary, notes=notes,
                            t0=result.first_stamp_s, shown=result.shown, diagnoses=result.diagnoses)
        if args.json != "-":
            print(f"report: {page}")
