"""isolation-monitor analyze: identify the rigid-body modes in a recording, window by window, and grade them.

Arguments -> the offline driver (isolation_monitor/offline.py: the bags streamed through `WindowStream`, the
modal_identifier node's object, and graded by `MonitorService`, the deviation_monitor node's) -> text, JSON,
results bag, report (io/analysis.py). Memory stays bounded whatever the bag's length; whatever was finished is
written even when the bag is damaged part-way or the user presses Ctrl-C. The numerical modules load in `run`
only, so the other subcommands start fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from ..core.errors import ConfigError, DataError, IsolationMonitorError

if TYPE_CHECKING:
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.monitor.service import Graded
    from ..core.oma.pipeline import PipelineConfig
    from ..io.analysis import Analysis, RecordingResult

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


def _check_outputs(args: argparse.Namespace) -> None:
    """Every output checked before any reading (io/outputs.py), so a bad path fails at once, not after an hour:
    writable, a new path or a regular file, each its own (`--json X --out X`), none a recording or the history."""
    from ..io.outputs import check_outputs

    check_outputs((("--json", args.json), ("--out", args.out), ("--report", args.report),
                   ("--history", args.history)), inputs=args.bags)


def run(args: argparse.Namespace) -> int:
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.monitor.service import thresholds_from
    from ..core.oma.pipeline import PipelineConfig
    from ..core.settings import check_options
    from ..interrupts import describe
    from ..io.analysis import Analysis, format_recording, format_window, named
    from ..io.archive import dask_executor
    from ..io.config import default_facility_path, file_sha256, load_facility
    from ..io.history import History
    from ..io.outputs import check_inputs
    from ..io.results_bag import ResultsBag
    from ..offline import Hooks, Options, analyze

    check_inputs(args.bags)
    if args.facility == "":
        raise ConfigError("--facility: an empty path (an unset variable?); leave the option out for the bundled "
                          "reference facility")
    facility_file = args.facility or default_facility_path()
    facility = load_facility(facility_file)
    sha256 = file_sha256(facility_file)  # read now: the file the model came from, even if edited meanwhile
    model = RigidBodyModel.from_facility(facility)
    # the rules the nodes' parameters have (core/settings.py); the rate may still come from the recording
    check_options(args.window, args.overlap, args.rate, ("--window", "--overlap", "--rate"))
    overrides = {k: v for k, v in (("window_s", args.window), ("overlap", args.overlap)) if v is not None}
    config = PipelineConfig(**overrides)
    options = Options(rate_hz=args.rate, shaker_policy=args.shaker_policy,
                      thresholds=thresholds_from(args.threshold, option="--threshold"), reference=args.reference,
                      false_alarm_days=args.false_alarm_days, jobs=args.jobs)  # bad values: refused before reading
    if args.out and Path(args.out).exists():
        raise ConfigError(f"{args.out}: results bag already exists; choose another --out or remove it")
    _check_outputs(args)
    result = Analysis(facility=facility.name, bag=", ".join(args.bags), facility_file=str(facility_file),
                      facility_sha256=sha256)
    out_bag = None
    tables = not args.quiet and args.json != "-"

    def on_recording(recording: RecordingResult) -> None:
        if tables and result.planned > 1:  # an archive: say where each recording starts
            tqdm.write(format_recording(recording, result.position(recording), result.planned), file=sys.stdout)

    def on_window(graded: Graded) -> None:
        nonlocal out_bag
        rec = result.recordings[-1]  # the recording being graded
        if args.out:
            if out_bag is None:
                out_bag = ResultsBag(args.out, model)
            out_bag.write_window(graded.window, graded.assessment, offset_ns=rec.offset_ns)
        if tables:
            tqdm.write(format_window(graded, rec.first_stamp_s), file=sys.stdout)

    def on_skip(name: str, why: str) -> None:
        tqdm.write(f"isolation-monitor analyze: skipped {named(name, why)}", file=sys.stderr)

    failure: BaseException | None = None
    history = None
    executor, close = None, None
    try:
        if args.scheduler:
            executor, workers, close = dask_executor(args.scheduler)
            options = replace(options, jobs=args.jobs or workers)
        if args.history:
            history = History(args.history, facility.name)
        analyze(args.bags, model, config, options, history=history, executor=executor, into=result,
                hooks=Hooks(on_window=on_window, on_recording=on_recording, on_skip=on_skip, progress=True))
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
    if failure is None and result.history_failed:  # graded and in the outputs, but the history lacks them
        failure = DataError(f"{len(result.history_failed)} window(s) not stored in the history "
                            f"({result.history_failed[0]}); the other outputs hold them")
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
    from ..io.outputs import write_text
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
            write_text(args.json, json.dumps(doc, indent=1), "--json")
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
