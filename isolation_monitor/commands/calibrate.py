"""isolation-monitor calibrate: fit the model of a facility to measured modes and write its as-built file."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.errors import ConfigError

if TYPE_CHECKING:
    from ..core.model.calibrate import Calibration
    from ..core.model.measured import ModalData
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.oma.pipeline import PipelineConfig
    from ..core.results import WindowResult

HELP = "calibrate the model on commissioning recordings or a modal table; write the as-built facility file"
DESCRIPTION = """\
Model updating (Friswell & Mottershead): every real block differs from its drawings, and a monitor that compares
with the design model alarms on a healthy block and blames the wrong thing. This fits a few physical parameters
of the design model to measured modes and writes the as-built facility file, in the same schema, for every
other command and node to use (the design file is never changed).

RECORDING: one or more rosbag2 recordings of the healthy block (identified window by window with the pipeline
'analyze' runs; modes pooled over the windows with their σ), or one measured modal table (.yaml/.yml/.csv:
frequency_hz, optional frequency_std_hz, damping_ratio, mode, and shapes at the facility's sensors; see
docs/calibrate.md) from a commissioning test made with another tool.

Parameters (--parameters FILE, YAML; default: kx and ky factors of all supports, kz factors per quadrant of the
supports (one kz of all supports when the data have no mode shapes), one damping factor (when they have damping
ratios)): stiffness or damping factors per axis for supports 'all', 'each', 'lines',
'sides', 'ends', 'quadrants' or a list of names; a listed body's mass, centre, inertia; an unlisted point mass
(mass and position). Each has a prior: the design within a tolerance (default ±20 %, 'tolerance:').

The fit: σ-weighted frequency residuals, damping residuals (with damping factors) and shape residuals at the
sensors, modes paired by MAC, plus the prior; Gauss-Newton on the full eigenproblem with analytic
sensitivities. Printed: residual per mode before/after, each parameter with its 95 % interval and how much of
it the data determined, strong correlations, and one warning line per parameter set the data cannot tell apart.

Examples:
  isolation-monitor calibrate commissioning.mcap --facility design.yaml --out asbuilt.yaml --report calib/
  isolation-monitor calibrate table1.yaml --facility design.yaml --out asbuilt.yaml --parameters spec.yaml
  isolation-monitor analyze later.mcap --facility asbuilt.yaml
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="RECORDING",
                        help="rosbag2 recordings of the healthy block, or one modal table (.yaml/.yml/.csv)")
    parser.add_argument("--facility", help="the design facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--out", required=True, metavar="ASBUILT.yaml", help="the as-built facility file to write")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    parser.add_argument("--parameters", metavar="SPEC.yaml", help="what to calibrate (default: kx, ky of all supports, "
                        "kz per quadrant (all, without shapes), one damping factor (with damping ratios); see "
                        "docs/calibrate.md)")
    parser.add_argument("--json", metavar="FILE", help="write the calibration as JSON to FILE ('-' for stdout)")
    parser.add_argument("--report", metavar="DIR", help="write an HTML report with figures to DIR/index.html")
    parser.add_argument("--window", type=float, metavar="S", help="analysis window, s (default: the pipeline's, 600)")
    parser.add_argument("--overlap", type=float, metavar="F", help="overlap of windows, 0 <= F < 1 (default 0.5)")
    parser.add_argument("--rate", type=float, metavar="HZ", help="the sensors' sample rate (default: from the stamps)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def recording_windows(path: str, model: RigidBodyModel, config: PipelineConfig, rate_hz: float | None,
                      progress: bool) -> list[WindowResult]:
    """Every identified window of one recording, streamed as `analyze` streams it (same objects, same rules)."""
    from tqdm import tqdm

    from ..core.oma.worker import single_threaded_blas
    from ..io.bagread import ImuBag
    from ..offline import open_stream, windows
    from ..topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC

    with ImuBag(path, model.facility, side_topics=(SHAKER_RUNNING_TOPIC, SHAKER_PHASE_TOPIC)) as bag:
        stream, _, offset_ns, _ = open_stream(bag, model, config, rate_hz=rate_hz)
        with tqdm(total=bag.message_count, unit="msg", unit_scale=True, desc=f"identify {Path(path).name}",
                  disable=None if progress else True, leave=False, file=sys.stderr) as bar, single_threaded_blas():
            return list(windows(bag, stream, offset_ns=offset_ns, on_progress=bar.update))


def measured_modes(args: argparse.Namespace, model: RigidBodyModel, config: PipelineConfig) -> ModalData:
    """The modes to fit: a modal table's, or the recordings' windows pooled."""
    from ..core.errors import DataError
    from ..core.monitor.pooling import pool_windows
    from ..io.modal_table import is_table, read_modal_table

    tables = [r for r in args.recordings if is_table(r)]
    if tables:
        if len(args.recordings) > 1:
            raise ConfigError("give either one modal table or recordings (bags), not both or several tables")
        return read_modal_table(tables[0], model.facility)
    windows: list[WindowResult] = []
    for path in args.recordings:
        got = recording_windows(path, model, config, args.rate, not args.quiet)
        if not any(w.modes for w in got):
            raise DataError(f"{path}: no mode identified in its {len(got)} windows")
        windows += got
    return pool_windows(model, windows, config.overlap, source=args.recordings)


def _check_out(args: argparse.Namespace, design: Path) -> None:
    """Every output checked before any reading (io/outputs.py): writable, a new path or a regular file (a symlink's
    target is written), each its own, none the design file or a recording."""
    from ..io.outputs import check_outputs, target

    out = Path(args.out)
    if target(out) == target(design):
        raise ConfigError(f"--out {args.out}: that is the design file; the design is never changed")
    if out.exists() and not args.force:
        raise ConfigError(f"--out {args.out}: file exists; choose another name or add --force")
    check_outputs((("--out", args.out), ("--report", args.report), ("--json", args.json)),
                  inputs=[design, *args.recordings])


def format_calibration(cal: Calibration, data: ModalData) -> str:
    """The printed summary: modes before/after, parameters with intervals, correlations, fit, warnings."""
    import numpy as np

    lines = [f"calibration of {cal.facility.name} on {', '.join(data.source)}: {len(cal.residuals)} modes"
             + (f" pooled over windows ({min(m.n_windows for m in data.modes)}-{max(m.n_windows for m in data.modes)}"
                f" per mode)" if max(m.n_windows for m in data.modes) > 1 else ""),
             f"  {'mode':<22} {'measured Hz':>16} {'design Hz':>10} {'dev %':>7} {'calibrated Hz':>16} {'dev %':>7}"
             f" {'MAC des->cal':>13}"]
    for r in cal.residuals:
        mac = (f"{r.design_mac:5.3f}->{r.calibrated_mac:5.3f}" if np.isfinite(r.calibrated_mac) else "-")
        lines.append(f"  {r.index} {r.label:<20} {r.measured_hz:8.4f} ±{r.measured_std_hz:6.4f} {r.design_hz:10.4f} "
                     f"{r.design_deviation_pct:+7.2f} {r.calibrated_hz:8.4f} ±{r.calibrated_std_hz:6.4f} "
                     f"{r.calibrated_deviation_pct:+7.2f} "
                     f"{mac:>13}")
    lines.append(f"  {'parameter':<22} {'design':>10} {'calibrated':>11} {'95 % interval':>24} {'from data':>10}")
    for p, e in zip(cal.parameter_set.parameters, cal.parameters, strict=True):
        unit = f" {p.unit}" if p.unit else ""
        lines.append(f"  {e.name:<22} {e.design_value:10.4g} {e.value:11.4g} "
                     f"{f'{e.interval[0]:.4g} … {e.interval[1]:.4g}{unit}':>24} {100 * e.data_share:9.0f} %")
    n = len(cal.parameters)
    strong = [(abs(cal.correlation[i, j]), i, j) for i in range(n) for j in range(i + 1, n)
              if abs(cal.correlation[i, j]) >= 0.5]
    if strong:
        lines.append("  correlations |r| >= 0.5: " + ", ".join(
            f"{cal.parameters[i].name}~{cal.parameters[j].name} {cal.correlation[i, j]:+.2f}"
            for _, i, j in sorted(strong, reverse=True)[:8]))
    dof = max(cal.dof, 1)
    lines.append(f"  fit: chi2/dof {cal.chi2_design / dof:.3g} with the design -> {cal.birge:.3g} calibrated "
                 f"({cal.dof} degrees of freedom)")
    lines += [f"warning: {w}" for w in cal.warnings]
    return "\n".join(lines)


def document(cal: Calibration, data: ModalData, out: str) -> dict[str, Any]:
    doc = cal.to_dict()
    doc["out"] = out
    doc["measured_modes"] = [{"frequency_hz": m.frequency_hz, "frequency_std_hz": m.frequency_std_hz,
                              "damping_ratio": m.damping_ratio if m.damping_ratio == m.damping_ratio else None,
                              "n_windows": m.n_windows} for m in data.modes]
    return doc


def run(args: argparse.Namespace) -> int:
    from ..core.model.calibrate import calibrate
    from ..core.model.parameters import default_spec, parameter_set
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.oma.pipeline import PipelineConfig
    from ..core.settings import check_options
    from ..io.asbuilt import write_asbuilt
    from ..io.config import default_facility_path, load_facility, load_yaml
    from ..io.outputs import check_inputs, write_text

    check_inputs(args.recordings, "RECORDING")
    if args.facility == "":
        raise ConfigError("--facility: an empty path (an unset variable?); give the design facility file")
    design_path = Path(args.facility or default_facility_path())
    facility = load_facility(design_path)
    model = RigidBodyModel.from_facility(facility)
    spec = load_yaml(args.parameters, "parameters file") if args.parameters else None
    parameter_set(facility, spec, source=args.parameters or "default parameters")  # a bad file fails before reading
    check_options(args.window, args.overlap, args.rate, ("--window", "--overlap", "--rate"))  # core/settings.py
    overrides = {k: v for k, v in (("window_s", args.window), ("overlap", args.overlap)) if v is not None}
    config = PipelineConfig(**overrides)
    _check_out(args, design_path)
    data = measured_modes(args, model, config)
    if spec is None:  # the default fits what was measured
        spec = default_spec(shapes=any(m.shape is not None for m in data.modes),
                            damping=any(m.damping_ratio == m.damping_ratio for m in data.modes))
    pset = parameter_set(facility, spec, source=args.parameters or "default parameters")
    cal = calibrate(pset, data)
    loaded = write_asbuilt(args.out, cal, design_path, data.source)
    doc = document(cal, data, args.out)
    if args.json == "-":
        json.dump(doc, sys.stdout, indent=1)
        print()
    else:
        print(format_calibration(cal, data))
        print(f"wrote {args.out}: {loaded.describe_model()}")
        if args.json:
            write_text(args.json, json.dumps(doc, indent=1), "--json")
    if args.report:
        from ..io.calibration_report import write_calibration_report

        page = write_calibration_report(args.report, cal, data, args.out)
        if args.json != "-":
            print(f"report: {page}")
    return 0
