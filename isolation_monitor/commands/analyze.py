"""isolation-monitor analyze: identify the rigid-body modes in a recording, window by window, and grade them.

The bag is streamed (memory bounded whatever its length) through the very objects the live nodes use:
`StreamAligner` -> `ModalPipeline` -> `assess` -> `Diagnoser`. Whatever was finished is written even when the bag
turns out to be damaged part-way or the user presses Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC, SIM_TRUTH_TOPIC

if TYPE_CHECKING:
    from ..core.model.facility import Facility
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.monitor.assess import Assessment, Thresholds
    from ..core.monitor.diagnosis import Diagnoser
    from ..core.oma.pipeline import PipelineConfig
    from ..core.results import WindowResult
    from ..io.bagread import ImuBag, SensorChunk
    from ..io.history import History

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


@dataclass
class Analysis:
    """What an analysis produced so far (kept when it stops early)."""

    facility: str
    bag: str
    records: list[tuple[WindowResult, Assessment]] = field(default_factory=list)
    sample_rate_hz: float = float("nan")
    duration_s: float = float("nan")
    storage: str = ""
    messages: int = 0
    offset_ns: int = 0
    first_stamp_s: float = 0.0
    error: str | None = None
    shown: tuple[WindowResult, Assessment] | None = None  # the window the report details, with stabilisation
    diagnoses: list[dict] = field(default_factory=list)  # `Diagnosis.to_dict()` per record (empty: not diagnosed)
    restored_windows: int = 0  # windows replayed from --history before this recording
    warnings: list[str] = field(default_factory=list)  # what the bag reader found odd but lost nothing over


_BLAS_THREAD_SYMBOLS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                        ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                        ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                        ("openblas_get_num_threads", "openblas_set_num_threads"))


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run OpenBLAS (numpy's and scipy's copies) on one thread meanwhile, then restore.

    The identification's matrices are small: on a 2-core machine OpenBLAS threads mostly spin, and they halved
    the analysis' speed (measured: 9.6 s -> 4.6 s wall, 6.3 s -> 3.0 s CPU for 20 min at 200 Hz). The cores are
    better spent reading the bag and identifying in parallel. A no-op where OpenBLAS is not found.
    """
    import ctypes

    restore = []
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line})
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in _BLAS_THREAD_SYMBOLS:
            if hasattr(lib, get) and hasattr(lib, set_):
                restore.append((getattr(lib, set_), int(getattr(lib, get)())))
                getattr(lib, set_)(1)
                break
    try:
        yield
    finally:
        for set_, n in restore:
            set_(n)


def iter_windows(bag: ImuBag, model: RigidBodyModel, config: PipelineConfig, fs: float, *, offset_ns: int = 0,
                 shaker_policy: str = "tag", thresholds: Thresholds | None = None,
                 on_progress: Callable[[int], None] | None = None) -> Iterator[tuple[WindowResult, Assessment]]:
    """Stream the bag through StreamAligner -> ModalPipeline -> assess (the live nodes' objects); shaker state
    recorded in the bag tags the windows as the identifier node does. On a damaged bag every window whose data
    came before the damage is yielded, then the error is raised."""
    from dataclasses import replace

    from ..core.errors import IsolationMonitorError
    from ..core.monitor.assess import assess
    from ..core.oma.align import StreamAligner
    from ..core.oma.shaker import ShakerLog
    from ..core.oma.worker import PipelineWorker

    n = bag.n_sensors  # the block sensors, and the floor sensors after them when the bag has any
    # A chunk hands the aligner up to chunk_messages / n samples of each sensor at once (the live node: 0.1 s),
    # so its delay budget must span a chunk, or rows would be released before the other sensors filled them.
    delay_s = bag.chunk_messages / (n * fs) + 1.0
    aligner = StreamAligner(n, fs, max_delay_s=delay_s)
    shaker = ShakerLog(shaker_policy)
    worker = PipelineWorker(model, fs, config, kind="thread", max_pending=4)
    newest = -math.inf

    def graded(windows: list[WindowResult]) -> Iterator[tuple[WindowResult, Assessment]]:
        for window in windows:
            tags = shaker.tags(window.start_s, window.end_s)
            if shaker.keep(tags):
                window = replace(window, tags=(*window.tags, *tags))
                yield window, assess(model, window, thresholds)

    damage: IsolationMonitorError | None = None
    try:
        for chunk in bag.chunks():
            for k, part in enumerate(split_at_gaps(chunk, newest, config.window_s)):
                if k:  # a gap longer than a window: no window spans it, and the aligner would fill it with NaN
                    worker.submit(*aligner.flush())
                    worker.reset()
                    aligner = StreamAligner(n, fs, max_delay_s=delay_s)
                for c in part:
                    aligner.add(c.sensor, c.stamps, c.xyz)
                    newest = max(newest, float(c.stamps.max()))
            for topic, ts, msg in bag.side_messages:
                t = (ts - offset_ns) * 1e-9
                if topic == SHAKER_RUNNING_TOPIC:
                    shaker.set_running(t, bool(msg.data))
                else:
                    shaker.set_phase(t, str(msg.data))
            bag.side_messages.clear()
            if on_progress is not None:
                on_progress(sum(len(c.stamps) for c in chunk))
            worker.submit(*aligner.pop())
            yield from graded(worker.ready())
        worker.submit(*aligner.flush())
    except IsolationMonitorError as exc:  # a damaged bag: finish what was read before the damage
        damage = exc
        worker.submit(*aligner.flush())
    except BaseException:
        worker.abandon()
        raise
    try:
        yield from graded(worker.finish())
    except BaseException:
        worker.abandon()
        raise
    if damage is not None:
        raise damage


def split_at_gaps(chunk: list[SensorChunk], newest: float, gap_s: float) -> list[list[SensorChunk]]:
    """The chunk's data in pieces separated by gaps in the stamps longer than `gap_s` (also after `newest`, the
    latest stamp seen before); one piece when there is none. A piece may be empty (a gap right at the start)."""
    import itertools

    import numpy as np

    from ..io.bagread import SensorChunk

    stamps = np.unique(np.concatenate([c.stamps for c in chunk] + ([np.array([newest])] if math.isfinite(newest)
                                                                   else [])))
    jumps = np.flatnonzero(np.diff(stamps) > gap_s)
    if not jumps.size:
        return [chunk]
    edges = [-math.inf, *(0.5 * (stamps[jumps] + stamps[jumps + 1])).tolist(), math.inf]
    pieces = []
    for lo, hi in itertools.pairwise(edges):
        masks = [(c, (c.stamps >= lo) & (c.stamps < hi)) for c in chunk]
        pieces.append([SensorChunk(c.sensor, c.stamps[m], c.xyz[m]) for c, m in masks if m.any()])
    return pieces


def analyze(bag_path: str | Path, model: RigidBodyModel, config: PipelineConfig, result: Analysis, *,
            on_window: Callable[[WindowResult, Assessment, dict | None], None] | None = None, progress: bool = False,
            shaker_policy: str = "tag", rate_hz: float | None = None, thresholds: Thresholds | None = None,
            reference: str | None = None, history: History | None = None,
            false_alarm_days: float = 365.0) -> Analysis:
    """Run the analysis into `result` (appending records as windows finish); raises on bad input after keeping
    every finished window in `result`. With a `reference` ('auto', 'model', 'baseline') each window is also
    diagnosed (resuming from and adding to `history` if given); None: assessment only."""
    import scipy.linalg  # noqa: F401 - loads scipy's OpenBLAS before single_threaded_blas looks for it

    from ..core.errors import DataError
    from ..core.monitor.diagnose import with_diagnosis
    from ..core.monitor.effectiveness import EffectivenessTracker
    from ..io.bagread import ImuBag

    with ImuBag(bag_path, model.facility, side_topics=(SHAKER_RUNNING_TOPIC, SHAKER_PHASE_TOPIC)) as bag:
        check_self_description(bag, model.facility)
        result.storage, result.duration_s = bag.storage, bag.duration_s
        if bag.duration_s < config.window_s:
            raise DataError(f"{bag_path}: bag covers {bag.duration_s:.1f} s, shorter than one {config.window_s:g} s "
                            f"analysis window (use --window)")
        result.sample_rate_hz = fs = rate_hz or bag.sample_rate()
        log_ns, result.first_stamp_s = bag.first_message()
        result.offset_ns = log_ns - round(result.first_stamp_s * 1e9)
        diagnoser = None
        if reference is not None:
            diagnoser, result.restored_windows = make_diagnoser(model, config, reference, bag.duration_s, history,
                                                                false_alarm_days)
        bar = _progress_bar(bag.message_count, progress)
        effectiveness = EffectivenessTracker(model)  # the status the deviation_monitor publishes

        def count(n: int) -> None:
            result.messages += n
            bar.update(n)

        with single_threaded_blas():
            try:
                for window, assessment in iter_windows(bag, model, config, fs, offset_ns=result.offset_ns,
                                                       shaker_policy=shaker_policy, thresholds=thresholds,
                                                       on_progress=count):
                    diagnosis = None
                    if diagnoser is not None:
                        found = diagnoser.update(window)
                        if history is not None:
                            history.add(window, found)
                        assessment, diagnosis = with_diagnosis(assessment, found), found.to_dict()
                    effectiveness.update(window)
                    statuses = effectiveness.apply(assessment.statuses, assessment.statuses[-1].hardware_id)
                    assessment = replace(assessment, statuses=statuses)
                    keep(result, window, assessment, diagnosis)
                    if on_window is not None:
                        on_window(window, assessment, diagnosis)
            finally:
                bar.close()
                result.warnings = bag.notes()
    if not result.records:
        raise DataError(f"{bag_path}: no complete {config.window_s:g} s window in {result.duration_s:.1f} s of data "
                        f"(gaps?); use a shorter --window")
    return result


def make_diagnoser(model: RigidBodyModel, config: PipelineConfig, reference: str, duration_s: float,
                   history: History | None, false_alarm_days: float) -> tuple[Diagnoser, int]:
    """The Diagnoser the deviation_monitor node runs, set up for this recording ('auto' picks the model as reference
    when the recording plus the history hold too few windows to learn a baseline), resumed from `history`; and how
    many stored windows were replayed."""
    from ..core.monitor.diagnose import diagnosis_config
    from ..core.monitor.diagnosis import Diagnoser
    from ..io.history import restore

    step = config.window_s * (1.0 - config.overlap)
    expected = max(int((duration_s - config.window_s) // step) + 1, 0) + (len(history) if history else 0)
    diagnoser = Diagnoser(model, diagnosis_config(reference, false_alarm_days=false_alarm_days, window_step_s=step,
                                                  expected_windows=expected))
    return diagnoser, restore(diagnoser, history) if history is not None else 0


def keep(result: Analysis, window: WindowResult, assessment: Assessment, diagnosis: dict | None = None) -> None:
    """Record a window without its stabilisation data (memory stays small however long the bag), except for the
    one the report's single-window figures will show: the window pairing most modes, the latest on ties."""
    from dataclasses import replace

    from ..io.report import paired

    if result.shown is None or paired((window, assessment)) >= paired(result.shown):
        result.shown = (window, assessment)
    result.records.append((replace(window, stabilisation=None), assessment))
    if diagnosis is not None:
        result.diagnoses.append(diagnosis)


def check_self_description(bag: ImuBag, facility: Facility) -> None:
    """A bag that describes its facility (simulated bags carry /isolation_monitor/sim_truth) must describe this one:
    same name and sensor (and floor sensor) positions within 1 mm. Topic names alone are often generic."""
    import numpy as np

    from ..core.errors import DataError

    msg = bag.first_on(SIM_TRUTH_TOPIC)
    if msg is None:
        return
    try:
        doc = json.loads(msg.data)
        name = str(doc["facility"])
        positions = {str(s["name"]): np.asarray(s["position"], float)
                     for s in [*doc.get("sensors", []), *(doc.get("floor_sensors") or [])]}
    except (ValueError, KeyError, TypeError):
        return  # not a description this version understands: nothing to compare
    moved = [s.name for s in facility.all_sensors
             if s.name in positions and not np.allclose(positions[s.name], s.position, atol=1e-3)]
    if name != facility.name or moved:
        detail = f"sensors {', '.join(moved)} at other positions" if name == facility.name else f"facility {name!r}"
        raise DataError(f"{bag.path}: facility {facility.name!r} does not match this bag: its {SIM_TRUTH_TOPIC} "
                        f"describes {detail} (wrong --facility?)")


def parse_thresholds(items: list[str]) -> Thresholds:
    """Thresholds from NAME=VALUE strings (the deviation_monitor's parameter names); ConfigError on a bad one."""
    from dataclasses import fields, replace

    from ..core.errors import ConfigError
    from ..core.monitor.assess import Thresholds
    from ..core.results import Level

    names = [f.name for f in fields(Thresholds)]
    changes: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in names:
            raise ConfigError(f"--threshold {item!r}: expected NAME=VALUE with NAME one of {', '.join(names)}")
        try:
            changes[name] = Level[text.strip().upper()] if name == "missing_level" else float(text)
        except (KeyError, ValueError):
            raise ConfigError(f"--threshold {item!r}: {text!r} is not a valid value for {name}") from None
    return replace(Thresholds(), **changes)


def _progress_bar(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="msg", unit_scale=True, desc="analyze", disable=None if enabled else True,
                leave=False, file=sys.stderr)


# --- output -----------------------------------------------------------------------------------------------------
def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def window_json(window: WindowResult, assessment: Assessment) -> dict:
    """One window in the --json schema: identified modes with their pairing, and the diagnostics."""
    pairing = {id(m.identified): m for m in assessment.matches if m.identified is not None}
    modes = []
    for m in sorted(window.modes, key=lambda x: x.frequency_hz):
        p = pairing.get(id(m))
        modes.append({"frequency_hz": _num(m.frequency_hz), "frequency_std_hz": _num(m.frequency_std_hz),
                      "damping_ratio": _num(m.damping_ratio), "damping_std": _num(m.damping_std),
                      "shape": [float(x) for x in m.shape.real], "mac": _num(p.mac) if p else None,
                      "predicted_index": p.index if p else None, "deviation_pct": _num(p.deviation_pct) if p else None})
    diags = [{"name": s.name, "level": s.level.name, "message": s.message, "values": dict(s.values)}
             for s in assessment.statuses]
    out = {"start_s": window.start_s, "end_s": window.end_s, "modes": modes, "diagnostics": diags}
    if window.isolation is not None:
        out["isolation"] = window.isolation.to_dict()
    return out


def summary(result: Analysis, model: RigidBodyModel) -> dict:
    """Medians over windows per predicted mode, the worst levels, and how the run ended."""
    import numpy as np

    from ..core.results import Level

    modes = []
    for pm in model.damped_modes():
        hits = [a.matches[pm.index - 1] for _, a in result.records]
        found = [m for m in hits if m.identified is not None]
        levels = [_mode_level(a, pm.index) for _, a in result.records]

        def med(values: list[float]) -> float | None:
            return _num(float(np.median(values))) if values else None

        modes.append({"index": pm.index, "label": pm.label, "predicted_hz": pm.frequency_hz,
                      "predicted_damping": pm.damping_ratio,
                      "identified_hz": med([m.identified.frequency_hz for m in found]),
                      "deviation_pct": med([m.deviation_pct for m in found]), "mac": med([m.mac for m in found]),
                      "damping_ratio": med([m.identified.damping_ratio for m in found]),
                      "windows_found": len(found), "worst_level": max(levels, default=Level.OK).name})
    iso = [next(s.level for s in a.statuses if s.name == "isolation_monitor: isolation") for _, a in result.records]
    extra = {}
    if result.diagnoses:
        kinds = [d["kind"] for d in result.diagnoses]
        extra = {"diagnosis_kinds": {k: kinds.count(k) for k in dict.fromkeys(kinds)},
                 "diagnosis_reference": result.diagnoses[-1]["reference"],
                 "history_windows_restored": result.restored_windows}
    return {"windows": len(result.records), "status": max(iso, default=Level.STALE).name,
            "isolation_ok_windows": sum(a.isolation_ok for _, a in result.records),
            "isolation_ok": bool(result.records) and all(a.isolation_ok for _, a in result.records),
            "modes": modes, "sample_rate_hz": _num(result.sample_rate_hz), "duration_s": _num(result.duration_s),
            "storage": result.storage, "messages_read": result.messages, "complete": result.error is None,
            "error": result.error, "warnings": result.warnings, **extra}


def _mode_level(assessment: Assessment, index: int) -> Any:
    from ..core.results import Level

    prefix = f"isolation_monitor: mode {index} "
    return next((s.level for s in assessment.statuses if s.name.startswith(prefix)), Level.OK)


def format_window(window: WindowResult, assessment: Assessment, t0: float = 0.0) -> str:
    """The per-window table: one row per predicted mode; times in s from `t0` (the recording's first stamp)."""
    tags = f"  [{', '.join(window.tags)}]" if window.tags else ""
    start, end = (round(x - t0, 1) + 0.0 for x in (window.start_s, window.end_s))  # no '-0.0'
    floor = f"   floor/block {window.isolation.band_db:.1f} dB" if window.isolation is not None else ""
    head = (f"window {start:8.1f} - {end:8.1f} s   isolation "
            f"{'OK' if assessment.isolation_ok else 'NOT OK'}{floor}{tags}")
    lines = [head, f"  {'mode':<18} {'pred Hz':>8} {'ident Hz':>9} {'dev %':>7} {'MAC':>6} {'zeta %':>7}  status"]
    for m in assessment.matches:
        idm = m.identified
        f = f"{idm.frequency_hz:9.4f}" if idm else f"{'-':>9}"
        z = f"{100 * idm.damping_ratio:7.2f}" if idm else f"{'-':>7}"
        dev = f"{m.deviation_pct:+7.2f}" if idm else f"{'-':>7}"
        mac = f"{m.mac:6.3f}" if idm else f"{'-':>6}"
        lines.append(f"  {m.index} {m.label:<16} {m.predicted_hz:8.4f} {f} {dev} {mac} {z}  "
                     f"{_mode_level(assessment, m.index).name}")
    return "\n".join(lines)


def format_diagnosis(d: dict) -> str:
    """One line: the diagnosis' level, message and what it compared with."""
    return f"diagnosis: {d['level']} {d['message']} [against the {d['reference']}, {d['windows']} window(s)]"


def format_summary(s: dict, facility: str, bag: str, diagnosis: dict | None = None) -> str:
    lines = [f"summary: {facility}, {bag}: {s['windows']} windows, status {s['status']}, isolation OK in "
             f"{s['isolation_ok_windows']}/{s['windows']}",
             f"  {'mode':<18} {'pred Hz':>8} {'ident Hz':>9} {'dev %':>7} {'MAC':>6} {'zeta %':>7} {'found':>6}  worst"]
    for m in s["modes"]:
        def fmt(x: float | None, spec: str, width: int) -> str:
            return format(x, spec) if x is not None else "-".rjust(width)

        z = None if m["damping_ratio"] is None else 100 * m["damping_ratio"]
        lines.append(f"  {m['index']} {m['label']:<16} {m['predicted_hz']:8.4f} {fmt(m['identified_hz'], '9.4f', 9)} "
                     f"{fmt(m['deviation_pct'], '+7.2f', 7)} {fmt(m['mac'], '6.3f', 6)} {fmt(z, '7.2f', 7)} "
                     f"{m['windows_found']:>6}  {m['worst_level']}")
    if diagnosis is not None:
        kinds = ", ".join(f"{k} {n}" for k, n in s.get("diagnosis_kinds", {}).items())
        lines.append(format_diagnosis(diagnosis) + (f"; windows: {kinds}" if kinds else ""))
    return "\n".join(lines)


def format_effectiveness(e: dict) -> str:
    """One line: predicted worst transmissibility, and the measured floor/block ratio with its verdict."""
    p = e["predicted"]
    line = (f"effectiveness: predicted worst {p['worst_db']:.1f} dB at {p['worst_frequency_hz']:g} Hz "
            f"(requirement {e['requirement_db']:g} dB)")
    m = e["measured"]
    if m is None:
        return line + "; not measured (no floor sensors in the facility)"
    s = m["summary"]
    if s["shaker_windows"]:
        verdict = "meets" if s["meets_requirement"] else "MISSES"
        return (line + f"; measured floor/block with the shaker: median {s['shaker_band_db_median']:.1f} dB, worst "
                f"{s['shaker_band_db_worst']:.1f} dB in {s['shaker_windows']} window(s): {verdict} the requirement")
    if s["ambient_windows"]:
        return line + (f"; measured floor/block {s['ambient_band_db_median']:.1f} dB (median of "
                       f"{s['ambient_windows']} ambient windows, shaker off: not graded)")
    return line + "; not measured (no floor data in the recording)"


def document(result: Analysis, model: RigidBodyModel) -> dict:
    """The --json document; with a diagnosis per window (and the last one at the top) when diagnosed, and the
    isolation effectiveness (predicted, and measured where the facility has floor sensors)."""
    from ..core.monitor.effectiveness import effectiveness_summary

    windows = [window_json(w, a) for w, a in result.records]
    doc = {"facility": result.facility, "bag": result.bag, "windows": windows, "summary": summary(result, model),
           "effectiveness": effectiveness_summary(model, [w for w, _ in result.records])}
    if result.diagnoses:
        for w, d in zip(windows, result.diagnoses, strict=True):
            w["diagnosis"] = d
        doc["diagnosis"] = result.diagnoses[-1]
    return doc


def _prepare_output_folders(args: argparse.Namespace) -> None:
    """Create the folders the outputs go to before any reading, so a bad path fails at once, not after an hour."""
    from ..core.errors import ConfigError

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
    from ..core.errors import ConfigError, IsolationMonitorError
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.monitor.diagnose import diagnosis_config
    from ..core.oma.pipeline import PipelineConfig
    from ..io.config import default_facility_path, load_facility

    facility = load_facility(args.facility or default_facility_path())
    model = RigidBodyModel.from_facility(facility)
    overrides = {k: v for k, v in (("window_s", args.window), ("overlap", args.overlap)) if v is not None}
    config = PipelineConfig(**overrides)
    if args.rate is not None and not args.rate > 0:
        raise ConfigError(f"--rate must be a positive number of Hz, got {args.rate}")
    thresholds = parse_thresholds(args.threshold)
    diagnosis_config(args.reference, false_alarm_days=args.false_alarm_days)  # bad values: refused before reading
    if args.out and Path(args.out).exists():
        raise ConfigError(f"{args.out}: results bag already exists; choose another --out or remove it")
    _prepare_output_folders(args)
    result = Analysis(facility=facility.name, bag=str(args.bag))
    out_bag = None
    tqdm_write = _tqdm_write()

    def on_window(window: WindowResult, assessment: Assessment, diagnosis: dict | None) -> None:
        nonlocal out_bag
        if args.out:
            if out_bag is None:
                from ..io.results_bag import ResultsBag

                out_bag = ResultsBag(args.out, model, offset_ns=result.offset_ns)
            out_bag.write_window(window, assessment)
        if not args.quiet and args.json != "-":
            tqdm_write(format_window(window, assessment, result.first_stamp_s)
                       + (f"\n  {format_diagnosis(diagnosis)}" if diagnosis else ""))

    failure: BaseException | None = None
    history = None
    try:
        if args.history:
            from ..io.history import History

            history = History(args.history, facility.name)
        analyze(args.bag, model, config, result, on_window=on_window, progress=True,
                shaker_policy=args.shaker_policy, rate_hz=args.rate, thresholds=thresholds,
                reference=args.reference, history=history, false_alarm_days=args.false_alarm_days)
    except IsolationMonitorError as exc:
        failure, result.error = exc, str(exc)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM from `timeout` (isolation_monitor.interrupts)
        from ..interrupts import describe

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


def _tqdm_write() -> Callable[[str], None]:
    from tqdm import tqdm

    return lambda text: tqdm.write(text, file=sys.stdout)


def _write_outputs(args: argparse.Namespace, result: Analysis, model: RigidBodyModel) -> None:
    doc = document(result, model)
    if args.json == "-":
        json.dump(doc, sys.stdout, indent=1)
        print()
    else:
        print(format_summary(doc["summary"], result.facility, result.bag, doc.get("diagnosis")))
        print(format_effectiveness(doc["effectiveness"]))
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1), encoding="utf-8")
    if args.report and result.records:
        from ..io.report import write_report

        notes = [f"analysis stopped early: {result.error}"] if result.error else []
        page = write_report(args.report, result.records, model, bag=result.bag, summary=doc["summary"], notes=notes,
                            t0=result.first_stamp_s, shown=result.shown, diagnoses=result.diagnoses)
        if args.json != "-":
            print(f"report: {page}")
