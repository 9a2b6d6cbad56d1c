"""isolation-monitor analyze: identify the rigid-body modes in a recording, window by window, and grade them.

The bag is streamed (memory bounded whatever its length) through the very objects the live nodes use:
`StreamAligner` -> `ModalPipeline` -> `assess`. Whatever was finished is written even when the bag turns out to
be damaged part-way or the user presses Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..core.assess import Assessment
    from ..core.model import RigidBodyModel
    from ..core.results import WindowResult

HELP = "identify the rigid-body modes in a bag and compare them with the model (the main offline job)"
DESCRIPTION = """Identify the block's rigid-body modes in a rosbag2 recording (MCAP or sqlite3; a bag directory, a
single .mcap/.db3 file, or a folder of segments from 'isolation-monitor record') of the facility's accelerometer
topics (sensor_msgs/Imu), window by window, with the same pipeline the live nodes run, and compare them with the
model's predicted modes: frequency deviation (%), MAC on the sensor points, damping, and a status per mode.

Prints a table per window and a summary; --json, --out and --report write the same results as JSON, as ROS
messages in a results bag on the input's timeline, and as an HTML page with figures. Units: s, Hz, ratio."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory, .mcap/.db3 file, or folder of recorded segments")
    parser.add_argument("--facility", help="facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--window", type=float, metavar="S", help="analysis window length in seconds "
                        "(default: the pipeline's, 600 s)")
    parser.add_argument("--overlap", type=float, metavar="F", help="overlap of consecutive windows, 0 <= F < 1 "
                        "(default 0.5)")
    parser.add_argument("--json", metavar="FILE", help="write the results as JSON to FILE ('-' for stdout)")
    parser.add_argument("--out", metavar="RESULTS_BAG", help="write the results as ROS messages to this new bag "
                        "(MCAP): identified modes, /diagnostics, isolation_ok")
    parser.add_argument("--report", metavar="DIR", help="write an HTML report with figures to DIR/index.html")
    parser.add_argument("--shaker-policy", choices=("tag", "skip_running", "only_running"), default="tag",
                        help="windows and the shaker state recorded on /shaker/running: 'tag' assesses all (default), "
                        "'skip_running' only ambient ones, 'only_running' only those with the shaker on")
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
    error: str | None = None


SHAKER_RUNNING_TOPIC = "/shaker/running"
SHAKER_PHASE_TOPIC = "/shaker/phase"


def iter_windows(bag: Any, model: RigidBodyModel, config: Any, fs: float, *, offset_ns: int = 0,
                 shaker_policy: str = "tag", on_progress: Callable[[int], None] | None = None,
                 ) -> Iterator[tuple[WindowResult, Assessment]]:
    """Stream the bag through StreamAligner -> ModalPipeline -> assess (the live nodes' objects); shaker state
    recorded in the bag tags the windows as the identifier node does."""
    from dataclasses import replace

    from ..core.align import StreamAligner
    from ..core.assess import ShakerLog, assess
    from ..core.pipeline import ModalPipeline

    pipeline = ModalPipeline(model, fs, config)
    n = len(model.facility.sensors)
    # A chunk hands the aligner up to chunk_messages / n samples of each sensor at once (the live node: 0.1 s),
    # so its delay budget must span a chunk, or rows would be released before the other sensors filled them.
    aligner = StreamAligner(n, fs, max_delay_s=bag.chunk_messages / (n * fs) + 1.0)
    shaker = ShakerLog(shaker_policy)
    thresholds = getattr(config, "thresholds", None)

    def finished(t: Any, rows: Any) -> Iterator[tuple[WindowResult, Assessment]]:
        for window in pipeline.push(t, rows) if len(t) else ():
            tags = shaker.tags(window.start_s, window.end_s)
            if shaker.keep(tags):
                window = replace(window, tags=(*window.tags, *tags))
                yield window, assess(model, window, thresholds)

    for chunk in bag.chunks():
        for c in chunk:
            aligner.add(c.sensor, c.stamps, c.xyz)
        for topic, ts, msg in bag.side_messages:
            t = (ts - offset_ns) * 1e-9
            if topic == SHAKER_RUNNING_TOPIC:
                shaker.set_running(t, bool(msg.data))
            else:
                shaker.set_phase(t, str(msg.data))
        bag.side_messages.clear()
        if on_progress is not None:
            on_progress(sum(len(c.stamps) for c in chunk))
        yield from finished(*aligner.pop())
    yield from finished(*aligner.flush())


def analyze(bag_path: str | Path, model: RigidBodyModel, config: Any, result: Analysis, *,
            on_window: Callable[[WindowResult, Assessment], None] | None = None, progress: bool = False,
            shaker_policy: str = "tag") -> Analysis:
    """Run the analysis into `result` (appending records as windows finish); raises on bad input after keeping
    every finished window in `result`."""
    from ..core.errors import DataError
    from ..io.bagread import ImuBag

    with ImuBag(bag_path, model.facility, side_topics=(SHAKER_RUNNING_TOPIC, SHAKER_PHASE_TOPIC)) as bag:
        result.storage, result.duration_s = bag.storage, bag.duration_s
        result.sample_rate_hz = fs = bag.sample_rate()
        if bag.duration_s < config.window_s:
            raise DataError(f"{bag_path}: bag covers {bag.duration_s:.1f} s, shorter than one {config.window_s:g} s "
                            f"analysis window (use --window)")
        result.offset_ns = bag.timeline_offset_ns()
        bar = _progress_bar(bag.message_count, progress)
        try:
            def count(n: int) -> None:
                result.messages += n
                bar.update(n)

            for window, assessment in iter_windows(bag, model, config, fs, offset_ns=result.offset_ns,
                                                   shaker_policy=shaker_policy, on_progress=count):
                result.records.append((window, assessment))
                if on_window is not None:
                    on_window(window, assessment)
        finally:
            bar.close()
    if not result.records:
        raise DataError(f"{bag_path}: no complete {config.window_s:g} s window in {result.duration_s:.1f} s of data "
                        f"(gaps?); use a shorter --window")
    return result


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
    return {"start_s": window.start_s, "end_s": window.end_s, "modes": modes, "diagnostics": diags}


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
    return {"windows": len(result.records), "status": max(iso, default=Level.STALE).name,
            "isolation_ok_windows": sum(a.isolation_ok for _, a in result.records),
            "isolation_ok": bool(result.records) and all(a.isolation_ok for _, a in result.records),
            "modes": modes, "sample_rate_hz": _num(result.sample_rate_hz), "duration_s": _num(result.duration_s),
            "storage": result.storage, "messages_read": result.messages, "complete": result.error is None,
            "error": result.error}


def _mode_level(assessment: Assessment, index: int) -> Any:
    from ..core.results import Level

    prefix = f"isolation_monitor: mode {index} "
    return next((s.level for s in assessment.statuses if s.name.startswith(prefix)), Level.OK)


def format_window(window: WindowResult, assessment: Assessment) -> str:
    """The per-window table: one row per predicted mode."""
    head = (f"window {window.start_s:9.1f} - {window.end_s:9.1f} s   isolation "
            f"{'OK' if assessment.isolation_ok else 'NOT OK'}")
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


def format_summary(s: dict, facility: str, bag: str) -> str:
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
    return "\n".join(lines)


def document(result: Analysis, model: RigidBodyModel) -> dict:
    """The --json document."""
    return {"facility": result.facility, "bag": result.bag,
            "windows": [window_json(w, a) for w, a in result.records], "summary": summary(result, model)}


def run(args: argparse.Namespace) -> int:
    from ..core.errors import ConfigError, IsolationMonitorError
    from ..core.model import RigidBodyModel
    from ..core.pipeline import PipelineConfig
    from ..io.config import default_facility_path, load_facility

    facility = load_facility(args.facility or default_facility_path())
    model = RigidBodyModel.from_facility(facility)
    overrides = {k: v for k, v in (("window_s", args.window), ("overlap", args.overlap)) if v is not None}
    config = PipelineConfig(**overrides)
    if args.out and Path(args.out).exists():
        raise ConfigError(f"{args.out}: results bag already exists; choose another --out or remove it")
    result = Analysis(facility=facility.name, bag=str(args.bag))
    out_bag = None
    tqdm_write = _tqdm_write()

    def on_window(window: WindowResult, assessment: Assessment) -> None:
        nonlocal out_bag
        if args.out:
            if out_bag is None:
                from ..io.results_bag import ResultsBag

                out_bag = ResultsBag(args.out, model, offset_ns=result.offset_ns)
            out_bag.write_window(window, assessment)
        if not args.quiet and args.json != "-":
            tqdm_write(format_window(window, assessment))

    failure: BaseException | None = None
    try:
        analyze(args.bag, model, config, result, on_window=on_window, progress=True,
                shaker_policy=args.shaker_policy)
    except IsolationMonitorError as exc:
        failure, result.error = exc, str(exc)
    except KeyboardInterrupt as exc:
        failure, result.error = exc, "interrupted"
    finally:
        if out_bag is not None:
            out_bag.close()
    if result.records or failure is None:
        _write_outputs(args, result, model)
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
        print(format_summary(doc["summary"], result.facility, result.bag))
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1), encoding="utf-8")
    if args.report and result.records:
        from ..io.report import write_report

        notes = [f"analysis stopped early: {result.error}"] if result.error else []
        page = write_report(args.report, result.records, model, bag=result.bag, summary=doc["summary"], notes=notes)
        if args.json != "-":
            print(f"report: {page}")
