"""Calibration benchmark: simulated as-built states of the reference facility and of generated facilities.

Each case: a design facility (the bundled reference, or `core/sim/generator.py`'s), the default parameters plus an
unlisted mass; the as-built truth has every factor off by 5-25 % either way (random signs) and an unlisted mass of
1-5 % of the total somewhere on the block top. Then, as a user would:
1. 1 h of healthy as-built data (Simulator at 25 Hz for the reference, 50 Hz for generated blocks; their
   excitation and noise) identified with the design model (ModalPipeline, 600 s windows, 50 % overlap), pooled
   (core/monitor/pooling.py) and calibrated (core/model/calibrate.py); the as-built file written and read back;
2. a second healthy hour (another seed; --healthy-hours) identified with the calibrated model and graded as
   `analyze` grades it (assessment, diagnosis against the model): windows with any WARN/ERROR status are counted;
3. an hour after one support lost 30 % of its vertical stiffness, graded the same way: is that support the
   diagnosis' top-1 in the last window?
Figures: calibrated frequencies vs truth (max error %), coverage of the factors' 95 % intervals, WARN/ERROR windows
on the healthy hour, the fault named top-1. --coverage-cases adds cases that only do step 1 (more intervals).
4. (not with --quick) continuous monitoring with the as-built file as the deviation_monitor runs it: a baseline
   learnt over 6 h of healthy data, then 2 h after the same support loss: named top-1 within 2 h?
    python benchmarks/bench_calibrate.py [--quick] [--reference N] [--generated N] [--coverage-cases N] [--jobs N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from isolation_monitor.core.modal import track_modes
from isolation_monitor.core.model.calibrate import calibrate, model_modes
from isolation_monitor.core.model.parameters import DEFAULT_SPEC, parameter_set
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.pooling import pool_windows
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config
from isolation_monitor.core.oma.pipeline import ModalPipeline
from isolation_monitor.core.results import Level, WindowResult
from isolation_monitor.core.sim.generator import generate_facility
from isolation_monitor.core.sim.simulate import Excitation, SensorNoise, Simulator
from isolation_monitor.io.asbuilt import write_asbuilt
from isolation_monitor.io.config import default_facility_path, load_facility

SPEC = {"parameters": [*DEFAULT_SPEC["parameters"], {"unlisted_mass": {}}]}
HOUR = 3600.0


@dataclass
class Case:
    label: str
    design_path: Path
    fs: float
    excitation: Excitation | None
    noise: SensorNoise | None


def make_case(kind: str, seed: int, folder: Path) -> Case:
    if kind == "reference":
        return Case(f"reference s{seed}", default_facility_path(), 25.0, None, None)
    gen = generate_facility(seed)
    path = folder / f"generated_{seed}.yaml"
    path.write_text(yaml.safe_dump(gen.mapping, sort_keys=False), encoding="utf-8")
    return Case(f"{gen.kind} s{seed} ({len(gen.facility.supports)} sup, {len(gen.facility.sensors)} sens)", path,
                min(50.0, gen.fs), gen.excitation, gen.noise)


def truth_theta(pset, rng: np.random.Generator) -> np.ndarray:
    th = pset.design.copy()
    total = sum(b.mass for b in pset.facility.bodies)
    for i, p in enumerate(pset.parameters):
        if p.is_factor:
            th[i] = np.log1p(rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.25))
        elif p.kind == "unlisted_mass":
            th[i] = rng.uniform(0.01, 0.05) * total
        elif p.kind == "unlisted_position" and p.axes[0] < 2:
            th[i] += rng.uniform(-0.6, 0.6) * p.prior_std
    return th


def identify(model: RigidBodyModel, truth: RigidBodyModel, case: Case, seed: int, hours: float = 1.0,
             t0: float = 0.0) -> list[WindowResult]:
    """`hours` of the true block (from time `t0`) identified with `model` (what a recording analysed with that
    file gives)."""
    sim = Simulator(truth, case.fs, excitation=case.excitation, noise=case.noise, seed=seed)
    pipe = ModalPipeline(model, case.fs)
    out: list[WindowResult] = []
    for ch in sim.chunks(hours * HOUR, 300.0):
        out += pipe.push(ch.t + t0, ch.data)
    return out


def named(d, support: str) -> bool:
    """The diagnosis names that support's vertical stiffness first."""
    return d is not None and d.kind == "support" and bool(d.supports) and d.supports[0].axis == "z" and (
        support == d.supports[0].name or support in d.supports[0].equivalent)


def monitor(model: RigidBodyModel, truth: RigidBodyModel, faulted: RigidBodyModel, case: Case, seed: int,
            support: str) -> tuple[int, int, float | None]:
    """Continuous monitoring with the file (the deviation_monitor's service, a baseline learnt over 6 h): WARN/ERROR
    windows in the 6 h, windows, and the hours after the fault until `support` is named top-1 (None: not in 2 h)."""
    learn = identify(model, truth, case, seed + 2000, hours=6.0)
    fault = identify(model, faulted, case, seed + 3000, hours=2.0, t0=6 * HOUR)
    service = MonitorService(model, diagnosis=diagnosis_config("baseline"))
    bad = sum(any(s.level >= Level.WARN for s in service.grade(w).statuses) for w in learn)
    for w in fault:
        if named(service.grade(w).diagnosis, support):
            return bad, len(learn), (w.end_s - 6 * HOUR) / HOUR
    return bad, len(learn), None


def grade(model: RigidBodyModel, windows: list[WindowResult]) -> tuple[int, int, list]:
    """As `analyze` grades a 1 h recording (MonitorService, 'auto' reference: the model itself): windows with a
    WARN/ERROR status, those of them with more than a mode not identified, and the diagnoses."""
    service = MonitorService(model, diagnosis=diagnosis_config("auto", expected_windows=len(windows)))
    bad, not_missing, diagnoses = 0, 0, []
    for w in windows:
        graded = service.grade(w)
        alarms = [s for s in graded.statuses if s.level >= Level.WARN]
        bad += bool(alarms)
        not_missing += any(not s.message.startswith(("not identified", "deviations within")) for s in alarms)
        diagnoses.append(graded.diagnosis)
    return bad, not_missing, diagnoses


def run_case(kind: str, seed: int, full: bool, baseline: bool = False, healthy_h: float = 1.0) -> dict:
    rng = np.random.default_rng(1000 + seed)
    with tempfile.TemporaryDirectory() as tmp:
        case = make_case(kind, seed, Path(tmp))
        design = load_facility(case.design_path)
        design_model = RigidBodyModel.from_facility(design)
        pset = parameter_set(design, SPEC)
        theta = truth_theta(pset, rng)
        truth_fac = pset.apply(theta)
        truth = RigidBodyModel.from_facility(truth_fac)
        t0 = time.perf_counter()
        data = pool_windows(design_model, identify(design_model, truth, case, seed), 0.5, source=["hour 1"])
        t_id = time.perf_counter() - t0
        t0 = time.perf_counter()
        cal = calibrate(pset, data)
        t_cal = time.perf_counter() - t0
        loaded = write_asbuilt(Path(tmp) / "asbuilt.yaml", cal, case.design_path, ["hour 1"])
        calibrated = RigidBodyModel.from_facility(loaded)
    mt, mc, md = model_modes(truth), model_modes(calibrated), model_modes(design_model)
    tracked = track_modes(mt.frequency_hz, mt.shapes, mc.frequency_hz, mc.shapes)
    err_cal = np.abs(mc.frequency_hz[tracked] / mt.frequency_hz - 1) * 100
    f_held = [bool(e <= 1.96 * sd) for e, sd in zip(err_cal, cal.frequency_std_pct[tracked], strict=True)]
    err_design = np.abs(md.frequency_hz[track_modes(mt.frequency_hz, mt.shapes, md.frequency_hz, md.shapes)]
                        / mt.frequency_hz - 1) * 100
    measured = [i for i, f in enumerate(mc.frequency_hz[track_modes(mt.frequency_hz, mt.shapes, mc.frequency_hz,
                                                                    mc.shapes)])
                if any(abs(r.calibrated_hz - f) < 1e-5 * f for r in cal.residuals)]
    hold, mass_hold = [], []
    by_name = {e.name: e for e in cal.parameters}
    for i, p in enumerate(pset.parameters):
        e = by_name.get(p.name)
        if e is None:
            continue
        ok = e.interval[0] <= p.value(theta[i]) <= e.interval[1]
        (hold if p.is_factor else mass_hold).append(ok)
    out = {"case": case.label, "modes": len(data.modes), "design_err_pct": float(err_design.max()),
           "cal_err_pct": float(err_cal.max()), "cal_err_measured_pct": float(err_cal[measured].max()),
           "hold": hold, "mass_hold": mass_hold, "f_held": f_held, "birge": cal.birge, "t_identify": t_id,
           "t_calibrate": t_cal,
           "warnings": len(cal.warnings), "mass_kept": "unlisted mass" in by_name}
    if not full:
        return out
    healthy_bad, healthy_model, healthy = grade(calibrated, identify(calibrated, truth, case, seed + 500, healthy_h))
    design_bad, _, _ = grade(design_model, identify(design_model, truth, case, seed + 500, healthy_h))
    truth_bad, _, _ = grade(truth, identify(truth, truth, case, seed + 500, healthy_h))
    supports = [s for s in truth_fac.supports if s.stiffness[2] > 0]
    kz = np.array([s.stiffness[2] for s in supports])
    pick = supports[int(rng.choice(np.flatnonzero(kz >= np.median(kz))))] if kind != "reference" else \
        truth_fac.support("S07")
    k = pick.stiffness.copy()
    k[2] *= 0.7
    faulted = RigidBodyModel.from_facility(truth_fac.with_supports(
        [replace(s, stiffness=k) if s.name == pick.name else s for s in truth_fac.supports]))
    fault_bad, _, diagnoses = grade(calibrated, identify(calibrated, faulted, case, seed + 900))
    last = diagnoses[-1]
    out.update(healthy_bad=healthy_bad, healthy_model=healthy_model, truth_bad=truth_bad,
               healthy_windows=len(healthy), design_bad=design_bad, fault=pick.name,
               fault_named=named(last, pick.name), fault_diagnosis=last.message, fault_alarmed=fault_bad)
    if baseline:
        learn_bad, learn_windows, named_h = monitor(calibrated, truth, faulted, case, seed, pick.name)
        out.update(learn_bad=learn_bad, learn_windows=learn_windows, named_h=named_h)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1 reference and 1 generated case (about a minute)")
    ap.add_argument("--reference", type=int, default=4, help="reference-facility cases with all steps (default 4)")
    ap.add_argument("--generated", type=int, default=8, help="generated-facility cases with all steps (default 8)")
    ap.add_argument("--coverage-cases", type=int, default=12, help="extra cases, calibration only (default 12)")
    ap.add_argument("--jobs", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--no-continuous", action="store_true", help="skip the 6 h baseline + 2 h fault runs")
    ap.add_argument("--healthy-hours", type=float, default=1.0,
                    help="length of the second healthy recording graded with the calibrated file (default 1 h)")
    args = ap.parse_args(argv)
    if args.quick:
        args.reference, args.generated, args.coverage_cases = 1, 1, 0
    cont = not (args.quick or args.no_continuous)
    h = args.healthy_hours
    jobs = [("reference", s, True, cont, h) for s in range(args.reference)]
    jobs += [("generated", 100 + s, True, cont, h) for s in range(args.generated)]
    jobs += [("reference" if s % 3 == 0 else "generated", 200 + s, False, False, h)
             for s in range(args.coverage_cases)]
    start = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(run_case, *zip(*jobs, strict=True)))
    else:
        rows = [run_case(*j) for j in jobs]
    for r in rows:
        extra = ""
        if "healthy_bad" in r:
            extra = (f"  healthy WARN/ERROR {r['healthy_bad']}/{r['healthy_windows']} ({r['healthy_model']} beyond a "
                     f"missed mode; true model {r['truth_bad']}, design file {r['design_bad']}); {r['fault']} kz -30 "
                     f"% top-1 "
                     f"{'yes' if r['fault_named'] else 'NO: ' + r['fault_diagnosis']}")
        if r.get("learn_windows"):
            h = r["named_h"]
            extra += (f"; continuous (6 h baseline): WARN/ERROR {r['learn_bad']}/{r['learn_windows']}, named "
                      + (f"after {h:.2f} h" if h is not None else "NOT within 2 h"))
        print(f"{r['case']:<40} modes {r['modes']}  design err {r['design_err_pct']:5.2f} %  calibrated err "
              f"{r['cal_err_pct']:5.3f} % ({r['cal_err_measured_pct']:5.3f} % measured modes)  factors held "
              f"{sum(r['hold'])}/{len(r['hold'])}  mass/position held "
              f"{sum(r['mass_hold'])}/{len(r['mass_hold'])}  chi2/dof {r['birge']:.2f}{extra}")
    hold = [h for r in rows for h in r["hold"]]
    mass = [h for r in rows for h in r["mass_hold"]]
    full = [r for r in rows if "healthy_bad" in r]
    err = [r["cal_err_pct"] for r in rows]
    print(f"\nsummary over {len(rows)} cases ({time.perf_counter() - start:.0f} s wall):")
    err_m = [r["cal_err_measured_pct"] for r in rows]
    five = [r["cal_err_pct"] for r in rows if r["modes"] >= 5]
    print(f"  calibrated frequencies vs as-built truth (max over modes): median {np.nanmedian(err):.3f} %, worst "
          f"{np.nanmax(err):.3f} %; worst over the modes measured {np.nanmax(err_m):.3f} %; worst of the "
          f"{len(five)} cases with 5-6 modes identified {max(five, default=float('nan')):.3f} % (design file: median "
          f"{np.median([r['design_err_pct'] for r in rows]):.2f} %)")
    f_held = [h for r in rows for h in r["f_held"]]
    print(f"  calibrated frequencies' 95 % intervals (the fit's own) hold the as-built truth: {sum(f_held)} of "
          f"{len(f_held)} modes ({100 * np.mean(f_held):.1f} %)")
    print(f"  factors' 95 % intervals hold the truth: {100 * np.mean(hold):.1f} % of {len(hold)}; unlisted mass and "
          f"position: {100 * np.mean(mass) if mass else float('nan'):.1f} % of {len(mass)}")
    if full:
        n = sum(r["healthy_windows"] for r in full)
        print(f"  second healthy recording ({args.healthy_hours:g} h) with the calibrated file: "
              f"{sum(r['healthy_bad'] for r in full)} WARN/ERROR "
              f"windows of {n}, {sum(r['healthy_model'] for r in full)} for more than a mode identification missed "
              f"(the true model's own file: {sum(r['truth_bad'] for r in full)}; the design file: "
              f"{sum(r['design_bad'] for r in full)})")
        print(f"  30 % kz loss of one support named top-1 on the calibrated model, 1 h recording against the model: "
              f"{sum(r['fault_named'] for r in full)}/{len(full)}")
        cont = [r for r in full if r.get("learn_windows")]
        if cont:
            hours = [r["named_h"] for r in cont if r["named_h"] is not None]
            print(f"  ... continuous monitoring with the calibrated file (6 h baseline): named within 2 h "
                  f"{len(hours)}/{len(cont)} (median {np.median(hours) if hours else float('nan'):.2f} h); "
                  f"WARN/ERROR windows in the 6 h {sum(r['learn_bad'] for r in cont)} of "
                  f"{sum(r['learn_windows'] for r in cont)}")
    print(f"  median time per case: identification of 1 h {np.median([r['t_identify'] for r in rows]):.1f} s, "
          f"calibration {np.median([r['t_calibrate'] for r in rows]):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
