"""Soak benchmark (issue 21): long healthy runs on generated facility families must never trip the interlock, and
the faults a real block suffers must still do so quickly.

Each family is a generated block (core/sim/generator.py) with a twist: the generator's classes (random, heavy
damping 8-22 %, close pairs 0.3-1 % and 1.5-3 % apart, three sensors, every sensor rotated), dampers at the four
corner supports only (non-proportional, as the seed paper's facility), an as-built block (support factors +-15 %
from its drawing) analysed with the as-built file `calibrate` made from its first healthy hour (bench_calibrate's
machinery), and shaker campaigns (log sweep 5-80 Hz, a sine dwell inside the analysis band, random 5-80 Hz). The
data are simulated at a low rate (25 Hz, 50 Hz for blocks whose modes reach above 5 Hz), cut into 600 s windows
with 50 % overlap (`ModalPipeline.push`, as the drivers do) and graded by the drivers' one grading chain
(`MonitorService`, learnt baseline as the deviation_monitor runs it).

Per family: `--baseline-hours` of healthy data (the baseline is learnt), then `--healthy-hours` more healthy data;
and, each continued from the learnt state (the pipeline restarted at the change, so every window counted holds
only changed data): one support losing 30 % of its stiffness on every axis, the same support losing 10 %, and a
bridge (20 % of the total horizontal stiffness from the block's +x end to the ground). Figures printed: healthy
windows, ERROR windows, windows with isolation_ok false, WARN share and causes; the 30 % loss and the bridge: the
window in which the interlock first falls; the 10 % loss: named top-1 within 4 h; CPU per window of identification
+ grading. Each family's figures so far go to `--out` (a folder) every hour of data, so a cut run keeps them.

    nice -n 10 .venv/bin/python benchmarks/bench_soak.py --jobs 2                 # 12 families x 48 h healthy
    .venv/bin/python benchmarks/bench_soak.py --quick                             # CI-sized (< 2 min)
    .venv/bin/python benchmarks/bench_soak.py --report out1 out2                  # figures of cut/earlier runs
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import copy
import json
import math
import multiprocessing
import sys
import tempfile
import time
import warnings
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from isolation_monitor.core.model.facility import Facility
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.results import Level
from isolation_monitor.core.sim.excitation import Shaker
from isolation_monitor.core.sim.faults import parse_faults
from isolation_monitor.core.sim.generator import GeneratedFacility, generate_facility
from isolation_monitor.core.sim.simulate import Simulator

HOUR = 3600.0
WINDOW_S = 600.0
STEP_S = 300.0


@dataclass(frozen=True)
class Family:
    name: str
    kind: str
    seed: int
    twist: str = ""  # "", "corner_dampers", "asbuilt", "sweep", "sine", "random_shaker"


FAMILIES = (
    Family("random", "random", 2100),
    Family("heavy damping", "heavy_damping", 2101),
    Family("close pair 0.3-1 %", "close_pair", 2102),
    Family("close damped 1.5-3 %", "close_damped", 2103),
    Family("three sensors", "three_sensors", 2104),
    Family("rotated sensors", "rotated_sensors", 2105),
    Family("corner dampers", "random", 2106, "corner_dampers"),
    Family("as-built +-15 %, calibrated file", "random", 2107, "asbuilt"),
    Family("shaker sweep 5-80 Hz", "random", 2108, "sweep"),
    Family("shaker sine dwell", "close_damped", 2109, "sine"),
    Family("shaker random 5-80 Hz", "heavy_damping", 2110, "random_shaker"),
    Family("random (2)", "random", 2111),
)


def _corner_dampers(fac: Facility) -> Facility:
    """All the block's damping moved to the four supports nearest its corners (the total kept per axis)."""
    sup = list(fac.supports)
    pos = np.array([s.position[:2] for s in sup])
    centre = pos.mean(axis=0)
    total = np.sum([s.damping for s in sup], axis=0)
    corners = set()
    for sx in (-1, 1):
        for sy in (-1, 1):
            score = (pos[:, 0] - centre[0]) * sx + (pos[:, 1] - centre[1]) * sy
            corners.add(int(np.argmax(score)))
    out = []
    for i, s in enumerate(sup):
        c = total / len(corners) if i in corners else np.zeros(3)
        out.append(replace(s, damping=np.asarray(c, float)))
    return fac.with_supports(out)


def _shaker(g: GeneratedFacility, twist: str, f_top: float) -> Shaker:
    """A shaker campaign's drive, sized to the block (force ~ 2e-4 g of its weight)."""
    mass = g.model.mass_properties.mass
    force = 2e-3 * mass
    p = g.facility.sensors[0].position
    pos = (float(p[0]), float(p[1]), float(p[2]))
    d = (0.3, 0.2, 0.93)
    if twist == "sweep":
        return Shaker("sweep", pos, d, amplitude_n=force, sweep_hz=(5.0, 80.0), sweep_oct_per_min=1.0)
    if twist == "sine":
        return Shaker("sine", pos, d, amplitude_n=force, frequency_hz=round(1.4 * f_top, 3))
    return Shaker("random", pos, d, force_asd=force / 10.0, band_hz=(5.0, 80.0))


@dataclass
class Setup:
    design: RigidBodyModel  # what the facility file says (the analysed model, unless calibrated)
    truth: RigidBodyModel  # the block as built
    fs: float
    excitation: object
    noise: object
    support: str  # the support the faults hit
    mapping: dict  # the design's plain mapping (its facility file)


def setup(fam: Family) -> Setup:
    g = generate_facility(fam.seed, fam.kind)
    fac = g.facility
    if fam.twist == "corner_dampers":
        fac = _corner_dampers(fac)
    design = RigidBodyModel.from_facility(fac)
    truth = design
    if fam.twist == "asbuilt":
        from isolation_monitor.core.model.parameters import parameter_set
        pset = parameter_set(fac)
        rng = np.random.default_rng(fam.seed)
        th = pset.design.copy()
        for i, p in enumerate(pset.parameters):
            if p.kind == "stiffness":
                th[i] = math.log1p(rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.15))
        truth = RigidBodyModel.from_facility(pset.apply(th))
    f_top = max(m.frequency_hz for m in truth.damped_modes())
    fs = 25.0 if 5.0 * f_top <= 25.0 else 50.0
    ex = g.excitation
    if fam.twist in ("sweep", "sine", "random_shaker"):
        ex = replace(ex, shaker=_shaker(g, fam.twist, max(m.frequency_hz for m in design.damped_modes())))
    # the support whose loss moves the modes most: the spring farthest from the centre of the supports (a damper
    # has no stiffness to lose: a "loss" there changes nothing and would count as a missed detection)
    springs = [s for s in fac.supports if np.any(np.asarray(s.stiffness) > 0)]
    pos = np.array([s.position[:2] for s in springs])
    far = int(np.argmax(np.linalg.norm(pos - pos.mean(axis=0), axis=1)))
    return Setup(design, truth, fs, ex, g.noise, springs[far].name, g.mapping)


class Runner:
    """Simulate -> identify -> grade, with CPU time of identification and grading kept apart from simulation."""

    def __init__(self, model: RigidBodyModel, s: Setup) -> None:
        self.model, self.s = model, s
        self.pipeline = ModalPipeline(model, s.fs, PipelineConfig(window_s=WINDOW_S, overlap=0.5))
        self.cpu_identify = self.cpu_grade = 0.0
        self.n = 0

    def windows(self, truth: RigidBodyModel, hours: float, seed: int, t0: float):
        sim = Simulator(truth, self.s.fs, excitation=self.s.excitation, noise=self.s.noise, seed=seed)
        self.pipeline.reset()
        for ch in sim.chunks(hours * HOUR, STEP_S):
            c = time.process_time()
            ws = self.pipeline.push(ch.t + t0, ch.data)
            self.cpu_identify += time.process_time() - c
            yield from ws

    def grade(self, service: MonitorService, window):
        c = time.process_time()
        g = service.grade(window)
        self.cpu_grade += time.process_time() - c
        self.n += 1
        return g


def _row(g, service: MonitorService | None = None) -> dict:
    worst = max(s.level for s in g.statuses)
    causes = [f"{s.name.split(': ', 1)[-1]}: {s.message}" for s in g.statuses if s.level == worst and worst > Level.OK]
    d = service.diagnoser if service is not None else None
    return {"t": g.window.end_s, "level": int(worst), "ok": bool(g.isolation_ok), "causes": causes[:4],
            "diag": g.diagnosis.kind if g.diagnosis else "none",
            "top": (g.diagnosis.supports[0].name if g.diagnosis and g.diagnosis.supports else ""),
            # the diagnosis' likelihood ratio (largest over its spans of >= 2 windows) against its false-alarm limit:
            # what the data give a detector at the product's false-alarm rate
            "glr": float(d.glr) if d is not None else None, "glr_limit": float(d.glr_limit) if d is not None else None,
            "coherent": bool(g.diagnosis.coherent) if g.diagnosis else False}


def run_family(fam: Family, baseline_h: float, healthy_h: float, fault_h: tuple[float, float, float],
               sim_seed: int = 0, progress: str | None = None) -> dict:
    """One family: the baseline, each fault continued from it, then the healthy soak (longest last); with
    `progress` (a file name) the figures so far are rewritten there every 12 windows, so a cut run keeps them."""
    warnings.filterwarnings("ignore")
    t_start = time.perf_counter()
    s = setup(fam)
    out: dict = {"family": fam.name, "kind": fam.kind, "seed": fam.seed, "fs": s.fs, "support": s.support,
                 "healthy": [], "done": False}
    model = s.design
    if fam.twist == "asbuilt":
        model = _calibrated(s, sim_seed)
        out["calibrated"] = True
    run = Runner(model, s)

    def save() -> None:
        out["cpu_identify_s"], out["cpu_grade_s"], out["windows"] = run.cpu_identify, run.cpu_grade, run.n
        out["wall_s"] = time.perf_counter() - t_start
        if progress:
            Path(progress).write_text(json.dumps(out), encoding="utf-8")

    service = MonitorService(model, diagnosis=diagnosis_config("baseline", window_step_s=STEP_S))
    # the baseline phase lasts `baseline_h` and then until the baseline is learnt (at most twice as long): 6 h of
    # 600 s windows at a 300 s step are 71 windows, one short of BaselineConfig.min_windows, and a baseline made
    # ready by the first faulted window (absorbed while not ready) would hide every change's first window
    out["baseline"], t_change = [], 0.0
    for w in run.windows(s.truth, 2 * baseline_h, 10 * sim_seed + 1, 0.0):
        out["baseline"].append(_row(run.grade(service, w)))
        t_change = float(w.end_s)
        ready = service.diagnoser is not None and service.diagnoser.baseline.ready
        if t_change >= baseline_h * HOUR and ready:
            break
    out["baseline_ready"] = bool(service.diagnoser is not None and service.diagnoser.baseline.ready)
    learnt = copy.deepcopy(service)
    fac = s.truth.facility
    sup = fac.support(s.support)
    k_tot = np.sum([np.diag(x.stiffness_matrix()) for x in fac.supports], axis=0)
    pts = np.array([x.position for x in fac.supports])
    end = (float(pts[:, 0].max()), float(pts[:, 1].mean()), float(pts[:, 2].mean()))
    faults = {"loss30": (f"{sup.name}:k=0.7", fault_h[0]), "loss10": (f"{sup.name}:k=0.9", fault_h[1]),
              "bridge": (f"bridge:at={end[0]:.4g}/{end[1]:.4g}/{end[2]:.4g},kx={0.2 * k_tot[0]:.6g}", fault_h[2])}
    for key, (spec, hours) in faults.items():
        if hours <= 0:
            continue
        faulted = RigidBodyModel.from_facility(_apply(fac, spec))
        svc = copy.deepcopy(learnt)
        out[key] = [_row(run.grade(svc, w), svc) for w in run.windows(faulted, hours, 10 * sim_seed + 3, t_change)]
        save()
    if healthy_h > 0:
        for w in run.windows(s.truth, healthy_h, 10 * sim_seed + 2, t_change):
            out["healthy"].append(_row(run.grade(service, w)))
            if len(out["healthy"]) % 12 == 0:
                save()
    out["done"] = True
    save()
    return out


def _apply(fac: Facility, spec: str) -> Facility:
    from isolation_monitor.core.sim.faults import apply_structural
    return apply_structural(fac, parse_faults([spec], fac))


def _calibrated(s: Setup, sim_seed: int) -> RigidBodyModel:
    """The as-built file `calibrate` makes from one healthy hour identified with the design (as a user would)."""
    import yaml

    from isolation_monitor.core.model.calibrate import calibrate
    from isolation_monitor.core.model.parameters import parameter_set
    from isolation_monitor.core.monitor.pooling import pool_windows
    from isolation_monitor.io.asbuilt import write_asbuilt
    from isolation_monitor.io.config import load_facility

    run = Runner(s.design, s)
    windows = list(run.windows(s.truth, 1.0, 10 * sim_seed + 9, -2 * HOUR))
    with tempfile.TemporaryDirectory() as tmp:
        design_path = Path(tmp) / "design.yaml"
        design_path.write_text(yaml.safe_dump(s.mapping, sort_keys=False), encoding="utf-8")
        design = load_facility(design_path)
        cal = calibrate(parameter_set(design), pool_windows(RigidBodyModel.from_facility(design), windows, 0.5,
                                                            source=["hour 0"]))
        loaded = write_asbuilt(Path(tmp) / "asbuilt.yaml", cal, design_path, ["hour 0"])
    return RigidBodyModel.from_facility(loaded)


# ---------------------------------------------------------------------------------------------------------------
def _first(rows: list[dict], pred) -> int | None:
    return next((i + 1 for i, r in enumerate(rows) if pred(r)), None)


def report(results: list[dict], fault_h: tuple[float, float, float]) -> list[str]:
    healthy = [r for res in results for r in res["healthy"]]
    n = len(healthy)
    err = [r for r in healthy if r["level"] >= Level.ERROR]
    trips = [r for r in healthy if not r["ok"]]
    warn = [r for r in healthy if r["level"] == Level.WARN]
    hours = n * STEP_S / HOUR
    unlearnt = [res["family"] for res in results if not res.get("baseline_ready", True)]
    lines = [f"families {len(results)}; healthy windows after the baseline {n} (= {hours:.1f} h of data at a "
             f"{STEP_S:g} s step); baseline windows {sum(len(res['baseline']) for res in results)}; baseline not "
             f"learnt (graded against the model): {unlearnt}",
             f"HEALTHY: ERROR windows {len(err)} (target 0); isolation_ok false {len(trips)} (target 0); WARN "
             f"{len(warn)} = {100 * len(warn) / max(n, 1):.2f} % (target <= 1 %)"]
    causes = Counter()
    for r in err + warn + trips:
        for c in r["causes"]:
            causes["".join(ch for ch in c.split(" (")[0] if not (ch.isdigit() or ch in ".+-%"))] += 1
    if causes:
        lines.append("  causes: " + "; ".join(f"{k} x{v}" for k, v in causes.most_common(8)))
    for res in results:
        h = res["healthy"]
        bad = [r for r in h if r["level"] >= Level.WARN or not r["ok"]]
        lines.append(f"  {res['family']} (seed {res['seed']}, {res['fs']:g} Hz): {len(h)} windows, ERROR "
                     f"{sum(r['level'] >= Level.ERROR for r in h)}, trips {sum(not r['ok'] for r in h)}, WARN "
                     f"{sum(r['level'] == Level.WARN for r in h)}"
                     + (f"; first: {bad[0]['causes'][:2]}" if bad else ""))
    for key, label, limit in (("loss30", "30 % support loss", 2), ("bridge", "bridge", 1)):
        got = [_first(res[key], lambda r: not r["ok"]) for res in results if key in res]
        if got:
            within = sum(g is not None and g <= limit for g in got)
            lines.append(f"{label}: isolation_ok false within {limit} window(s) in {within}/{len(got)} = "
                         f"{100 * within / len(got):.0f} % (first trip window per family: {got})")
    # what the data allow: a verdict on two overlapping windows waits for a third (they share half their data, and
    # an artifact there shows in both), so a trip within 2 windows needs window 1 or 2 to carry it alone (gross,
    # coherent, or the assessment's); the likelihood ratio over its limit by window 2 says whether the data hold
    # the change at all by then
    rows = [res["loss30"] for res in results if "loss30" in res and res.get("baseline_ready", True)]
    if rows and all("glr" in r for rr in rows for r in rr):  # only against a learnt baseline (no ratio without)
        held = [any((r["glr"] or 0) > (r["glr_limit"] or math.inf) for r in rr[:2]) for rr in rows]
        lines.append(f"30 % support loss: likelihood ratio over its limit by window 2 in {sum(held)}/{len(rows)} "
                     f"families with a learnt baseline (windows 1-2 per family, ratio / limit: "
                     f"{[[round(r['glr'] / r['glr_limit'], 2) for r in rr[:2]] for rr in rows]})")
    got = [(_first(res["loss10"], lambda r, s=res["support"]: r["top"] == s), len(res["loss10"]))
           for res in results if "loss10" in res]
    if got:
        limit = round(4 * HOUR / STEP_S) - 1  # windows wholly in the first 4 h after the change
        named = sum(g is not None and g <= limit for g, _ in got)
        lines.append(f"10 % support loss: named top-1 within 4 h in {named}/{len(got)} = "
                     f"{100 * named / len(got):.0f} % (first window named per family: {[g for g, _ in got]})")
    ident = sum(res["cpu_identify_s"] for res in results)
    grade = sum(res["cpu_grade_s"] for res in results)
    nw = sum(res["windows"] for res in results)
    lines.append(f"CPU per window: identification {1e3 * ident / max(nw, 1):.0f} ms + grading "
                 f"{1e3 * grade / max(nw, 1):.0f} ms = {1e3 * (ident + grade) / max(nw, 1):.0f} ms over {nw} windows")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="CI-sized: 10 families, 1 h baseline + 1 h healthy, faults 0.5/0 /0.5 h (< 2 min on 2 cores)")
    ap.add_argument("--families", type=int, default=None, help="first N families (default all)")
    ap.add_argument("--baseline-hours", type=float, default=None, help="healthy hours the baseline learns (6)")
    ap.add_argument("--healthy-hours", type=float, default=None, help="healthy hours monitored after it (48)")
    ap.add_argument("--fault-hours", type=float, nargs=3, default=None, metavar=("LOSS30", "LOSS10", "BRIDGE"),
                    help="hours after each fault (1 4.5 0.5)")
    ap.add_argument("--seed", type=int, default=0,
                    help="simulation seed (noise and excitation of every run; another seed, other data)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder: each family's figures so far (rewritten every hour of data), a cut run keeps them")
    ap.add_argument("--report", type=Path, nargs="+", default=None,
                    help="only print the figures of --out folders (several: their runs together)")
    args = ap.parse_args(argv)
    if args.report:
        results = [json.loads(p.read_text(encoding="utf-8")) for d in args.report for p in sorted(d.glob("*.json"))]
        print(f"bench_soak report of {', '.join(map(str, args.report))}: {len(results)} family runs, "
              f"{sum(r['done'] for r in results)} complete")
        for line in report(results, (0.0, 0.0, 0.0)):
            print(line)
        return 0
    fams = list(FAMILIES[:10] if args.quick else FAMILIES)[:args.families]
    baseline_h = args.baseline_hours if args.baseline_hours is not None else (1.0 if args.quick else 6.0)
    healthy_h = args.healthy_hours if args.healthy_hours is not None else (1.0 if args.quick else 48.0)
    fault_h = tuple(args.fault_hours) if args.fault_hours else ((0.5, 0.0, 0.5) if args.quick else (1.0, 4.5, 0.5))
    if args.quick:
        fams = [f for f in fams if f.twist != "asbuilt"]  # calibration alone takes minutes
    t0 = time.perf_counter()
    results: list[dict] = []
    ctx = multiprocessing.get_context("spawn")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs), mp_context=ctx) as pool:
        futs = {pool.submit(run_family, f, baseline_h, healthy_h, fault_h, args.seed,
                            str(args.out / f"{f.seed}.json") if args.out else None): f for f in fams}
        for fut in as_completed(futs):
            try:
                res = fut.result()
            except Exception as exc:  # one family's crash is a finding, the others go on
                print(f"{futs[fut].name}: FAILED {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
                continue
            results.append(res)
            h = res["healthy"]
            print(f"[{time.perf_counter() - t0:6.0f} s] {res['family']}: {len(h)} healthy windows, ERROR "
                  f"{sum(r['level'] >= Level.ERROR for r in h)}, trips {sum(not r['ok'] for r in h)}",
                  file=sys.stderr, flush=True)
    print(f"\nbench_soak: {len(results)} families, baseline {baseline_h:g} h, healthy {healthy_h:g} h, faults "
          f"{fault_h} h, seed {args.seed}, {time.perf_counter() - t0:.0f} s wall, load {os.getloadavg()[0]:.1f}")
    for line in report(results, fault_h):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
