"""Shared by bench_identify and bench_breadth: healthy generated facilities (core/sim/generator.py) simulated,
identified window by window (ours, and PyOMA2 on the same windows when asked), graded through assessment and
diagnosis, and scored against issue 14's done-when figures.

A case is one facility seed and one simulation seed; a record of `duration_s` is cut into `window_s` windows
with 50 % overlap (`ModalPipeline.push`, as the drivers do). Runs go to worker processes (`--jobs`); each worker
pins BLAS to one thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import logging
import math
import multiprocessing
import sys
import time
import warnings
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from isolation_monitor.core.modal import mac_matrix as mac
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.oma.preprocess import decimation_factor, preprocess
from isolation_monitor.core.oma.ssi import ssi_cov
from isolation_monitor.core.results import Level
from isolation_monitor.core.sim.generator import generate_facility

FACILITY_SEED0 = 1000  # facility seeds FACILITY_SEED0, FACILITY_SEED0 + 1, ...; classes drawn from the seed
CLOSE = 0.03  # modes closer than this (relative) to another are graded on their group's shape subspace
FREQ_GATE = 0.05  # an identified mode further than this from a true one is not its match


@dataclass(frozen=True)
class Case:
    facility_seed: int
    sim_seed: int
    duration_s: float = 600.0
    window_s: float = 600.0
    pyoma: bool = False
    grade: bool = True
    kind: str | None = None  # forced generator class (None: drawn from the facility seed)
    ideal: bool = False  # also run the ideal-analyst reference (ideal_analyst)
    second: bool = False  # ... and the same reference on pLSCF poles (the second estimator family)


@dataclass(frozen=True)
class ModeRow:
    """One (window, true mode) pair and what a method made of it."""

    facility_seed: int
    sim_seed: int
    kind: str
    window: int
    mode: int
    f_hz: float
    zeta: float
    au_rel: float  # Au-law 1-σ of the frequency, relative: sqrt(ζ / (2π f T))
    nearest_rel: float  # distance to the nearest other mode, relative to f
    found: bool
    f_err: float = float("nan")  # relative
    z_err: float = float("nan")  # relative
    mac: float = float("nan")
    f_std_rel: float = float("nan")  # the method's own 1-σ of the frequency, relative
    unresolved: bool = False  # reported by the method as present but not separable in this window
    cmac: float = float("nan")  # MAC of the identified complex shape with the true complex shape (sensor channels)
    z_std_rel: float = float("nan")  # the method's own 1-σ of the damping ratio, relative to the true one
    swapped: bool = False  # the shape resembles another true mode's more than this one's (complex MAC)

    @property
    def resolvable(self) -> bool:
        """Au-law σ below a quarter of the distance to the nearest other mode."""
        return self.au_rel < 0.25 * self.nearest_rel

    @property
    def target(self) -> float:
        """Frequency RMS target: max(0.5 %, 2x Au) for ζ <= 10 %, 2 % above."""
        return max(0.005, 2 * self.au_rel) if self.zeta <= 0.10 else 0.02


@dataclass(frozen=True)
class WindowRow:
    facility_seed: int
    sim_seed: int
    kind: str
    window: int
    n_modes: int
    cpu_s: float
    pyoma_cpu_s: float = float("nan")
    graded: bool = False
    level: int = 0  # worst status level of the window (assessment with the diagnosis folded in)
    isolation_ok: bool = True
    diagnosis: str = "none"
    diagnosis_level: int = 0
    causes: tuple[str, ...] = ()  # the statuses at that worst level, with their messages
    n_unresolved: int = 0
    n_spurious: int = 0  # identified modes in the band matching no true one
    pyoma_spurious: int = 0


@dataclass
class CaseResult:
    case: Case
    describe: str
    ours: list[ModeRow] = field(default_factory=list)
    pyoma: list[ModeRow] = field(default_factory=list)
    ideal: list[ModeRow] = field(default_factory=list)  # the ideal analyst on the same SSI poles
    ideal_plscf: list[ModeRow] = field(default_factory=list)  # the ideal analyst on pLSCF poles of the same window
    windows: list[WindowRow] = field(default_factory=list)
    error: str = ""


def match(truth_f: np.ndarray, truth_shapes: np.ndarray, id_f: np.ndarray, id_shapes: np.ndarray) -> list[int]:
    """Per true mode the identified mode paired with it (one-to-one), or -1: within FREQ_GATE in frequency and
    MAC >= 0.5 on sensor-channel shapes (for a true mode within CLOSE of another: the share of the identified
    shape in the span of that close group's true shapes)."""
    n, k = truth_f.size, id_f.size
    if k == 0:
        return [-1] * n
    rel = np.abs(id_f[None, :] - truth_f[:, None]) / truth_f[:, None]
    plain = mac(truth_shapes, id_shapes)
    share = plain.copy()
    for i in range(n):
        group = [j for j in range(n) if abs(truth_f[j] / truth_f[i] - 1) < CLOSE]
        if len(group) > 1:
            basis, _ = np.linalg.qr(truth_shapes[group].T)
            proj = np.abs(np.conj(basis.T) @ id_shapes.T) ** 2
            share[i] = proj.sum(axis=0) / np.maximum(np.sum(np.abs(id_shapes) ** 2, axis=1), 1e-300)
    cost = rel / FREQ_GATE + (1 - plain)
    bad = (rel > FREQ_GATE) | (share < 0.5)
    cost = np.where(bad, 1e6, cost)
    rows, cols = linear_sum_assignment(cost)
    out = [-1] * n
    for r, c in zip(rows, cols, strict=True):
        if not bad[r, c]:
            out[r] = int(c)
    return out


def score(case: Case, kind: str, window: int, truth, h: np.ndarray, freqs, damps, shapes, t_s: float,
          unresolved: frozenset[int] = frozenset(), f_std=None, cshapes=None, z_std=None) -> list[ModeRow]:
    """ModeRows of one window of one method (shapes in sensor channels, complex or real; `cshapes`: the complex
    ones, scored against the true complex shapes, default `shapes`)."""
    tf = np.array([m.frequency_hz for m in truth])
    tz = np.array([m.damping_ratio for m in truth])
    ts = np.array([h @ m.shape for m in truth])
    idf = np.asarray(freqs, float)
    ids = np.array(shapes).reshape(idf.size, h.shape[0]) if idf.size else np.zeros((0, h.shape[0]))
    pair = match(tf, ts, idf, ids)
    tc = np.array([h @ m.complex_shape for m in truth])
    idc = np.array(cshapes if cshapes is not None else shapes, complex).reshape(idf.size, h.shape[0]) \
        if idf.size else np.zeros((0, h.shape[0]), complex)
    cm = mac(tc, idc) if idf.size else np.zeros((tf.size, 0))
    rows = []
    for i in range(tf.size):
        others = np.delete(tf, i)
        nearest = float(np.min(np.abs(others - tf[i])) / tf[i])
        au = math.sqrt(tz[i] / (2 * math.pi * tf[i] * t_s))
        j = pair[i]
        unres = i + 1 in unresolved  # the window reported this (predicted = true) mode unresolved
        if j < 0:
            rows.append(ModeRow(case.facility_seed, case.sim_seed, kind, window, i, tf[i], tz[i], au, nearest, False,
                                unresolved=unres))
            continue
        std = float(f_std[j]) / tf[i] if f_std is not None else float("nan")
        zstd = float(z_std[j]) / tz[i] if z_std is not None else float("nan")
        swapped = bool(np.any(np.delete(cm[:, j], i) > cm[i, j]))
        rows.append(ModeRow(case.facility_seed, case.sim_seed, kind, window, i, tf[i], tz[i], au, nearest, True,
                            idf[j] / tf[i] - 1, damps[j] / tz[i] - 1, float(mac(ts[i][None], ids[j][None])[0, 0]),
                            std, unres, float(cm[i, j]), zstd, swapped))
    return rows


IDEAL_MAC = 0.8  # the ideal analyst takes a pole for a true mode only with at least this MAC with its shape


def ideal_analyst(pipeline: ModalPipeline, data: np.ndarray, truth, family: str = "ssi") -> tuple[list, list, list]:
    """The reference an analyst who knows the truth reaches with our SSI (`family` 'ssi') or with pLSCF
    ('plscf', core/oma/plscf.py): the same window and preprocessing (for SSI the same Hankel matrix and model
    orders), but each true mode's poles picked by the truth (at every order the pole nearest its frequency,
    within FREQ_GATE and with MAC >= IDEAL_MAC with its complex shape), its estimate the median over the upper
    half of the orders where it was picked (at least 3). Returns (frequencies, damping, sensor shapes) of the
    modes so found."""
    cfg = pipeline.config
    prep = preprocess(data, pipeline.fs, pipeline.sensor_map, pipeline.sensor_names, pipeline.band_hz,
                      cfg.preprocess)
    if prep.rejected:
        return [], [], []
    band = (pipeline.low_hz, pipeline.flat_hz)
    if family == "plscf":
        from isolation_monitor.core.oma.plscf import plscf  # here: the script also runs older trees without it

        poles = plscf(prep.segments, prep.fs, band, pipeline.expected)
    else:
        poles = list(ssi_cov(prep.segments, prep.fs, band, pipeline.lowest_hz, cfg.ssi, pipeline.expected).poles)
    h = pipeline.sensor_map
    freqs, damps, shapes = [], [], []
    for m in truth:
        ref = np.r_[m.complex_shape[:3], m.complex_shape[3:] * prep.scale]
        picked = []
        for p in poles:
            if p.frequency.size == 0:
                continue
            d = np.abs(p.frequency / m.frequency_hz - 1)
            d[mac(ref, p.shapes)[0] < IDEAL_MAC] = np.inf
            j = int(np.argmin(d))
            if d[j] <= FREQ_GATE:
                picked.append((p.order, p.frequency[j], p.damping[j], p.shapes[j]))
        if len(picked) < 3:
            continue
        upper = [x for x in picked if x[0] >= np.median([x[0] for x in picked])]
        freqs.append(float(np.median([x[1] for x in upper])))
        damps.append(float(np.median([x[2] for x in upper])))
        s = upper[len(upper) // 2][3]
        shapes.append(h @ np.r_[s[:3], s[3:] / prep.scale])
    return freqs, damps, shapes


def run_pyoma(data: np.ndarray, fs: float, q: int, band: tuple[float, float], nch: int):
    """PyOMA2 1.x as in bench_identify: detrend, decimate by q, SSI-cov (20 block rows, orders 2..40 step 2),
    hierarchical clustering; returns (frequencies, damping, shapes in the channels, CPU seconds)."""
    from pyoma2.algorithms import SSI
    from pyoma2.algorithms.data.run_params import Clustering
    from pyoma2.setup import SingleSetup

    c0 = time.process_time()
    setup = SingleSetup(data.copy(), fs=fs)
    setup.detrend_data()
    setup.decimate_data(q=q)
    alg = SSI(name="ssicov", method="cov", br=20, ordmin=2, ordmax=40, step=2)
    setup.add_algorithms(alg)
    setup.run_all()
    alg.add_clustering(Clustering(name="auto", quick="hier_avg", freqlim=band))
    alg.run_all_clustering()
    dc = time.process_time() - c0
    cr = alg.result.clustering_results["auto"]
    fn = np.atleast_1d(cr.Fn) if cr.Fn is not None else np.zeros(0)
    xi = np.atleast_1d(cr.Xi) if cr.Xi is not None else np.zeros(0)
    phi = np.atleast_2d(cr.Phi) if cr.Phi is not None and fn.size else np.zeros((nch, 0))
    if phi.shape[0] != nch:
        phi = phi.T
    return list(fn), list(xi), [phi[:, j] for j in range(fn.size)], dc


def _grader(model: RigidBodyModel, config: PipelineConfig, n_windows: int):
    """The drivers' grading chain (MonitorService: assess, diagnosis, effectiveness), configured as `analyze`
    configures it for a recording of `n_windows` windows ('auto' reference)."""
    from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config

    step = config.window_s * (1.0 - config.overlap)
    service = MonitorService(model, diagnosis=diagnosis_config("auto", window_step_s=step,
                                                               expected_windows=n_windows))

    def grade(window):
        graded = service.grade(window)
        return graded.assessment, graded.diagnosis

    return grade


def run_case(case: Case) -> CaseResult:
    """Simulate, identify, compare with PyOMA2 and grade one case (runs in a worker process)."""
    warnings.filterwarnings("ignore")
    logging.disable(logging.WARNING)
    g = generate_facility(case.facility_seed, case.kind)
    out = CaseResult(case, g.describe())
    try:
        model, truth = g.model, g.truth
        config = PipelineConfig(window_s=case.window_s)
        pipeline = ModalPipeline(model, g.fs, config)
        h = pipeline.sensor_map
        rec = g.simulate(case.duration_s, seed=case.sim_seed)
        n_windows = max(int((case.duration_s - case.window_s) // (case.window_s * (1 - config.overlap))) + 1, 0)
        grade = _grader(model, config, n_windows) if case.grade else None
        q = decimation_factor(g.fs, pipeline.band_hz)
        hop = pipeline.hop_n
        for k in range(n_windows):
            rows = slice(k * hop, k * hop + pipeline.window_n)
            c0 = time.process_time()
            w = pipeline.identify(rec.t[rows], rec.data[rows])
            cpu = time.process_time() - c0
            unresolved = frozenset(k for u in w.unresolved for k in u.modes)
            out.ours += score(case, g.kind, k, truth, h, [m.frequency_hz for m in w.modes],
                              [m.damping_ratio for m in w.modes], [h @ m.shape for m in w.modes], case.window_s,
                              unresolved, [m.frequency_std_hz for m in w.modes],
                              [h @ m.complex_shape for m in w.modes], [m.damping_std for m in w.modes])
            if case.ideal:
                f, z, s = ideal_analyst(pipeline, rec.data[rows], truth)
                out.ideal += score(case, g.kind, k, truth, h, f, z, s, case.window_s)
            if case.second:
                f, z, s = ideal_analyst(pipeline, rec.data[rows], truth, "plscf")
                out.ideal_plscf += score(case, g.kind, k, truth, h, f, z, s, case.window_s)
            matched = sum(r.found for r in out.ours[-len(truth):])
            row = WindowRow(case.facility_seed, case.sim_seed, g.kind, k, len(w.modes), cpu,
                            n_unresolved=len(unresolved), n_spurious=len(w.modes) - matched)
            if case.pyoma:
                f, z, s, dc = run_pyoma(rec.data[rows], g.fs, q, (pipeline.low_hz, pipeline.flat_hz), h.shape[0])
                out.pyoma += score(case, g.kind, k, truth, h, f, z, s, case.window_s)
                matched = sum(r.found for r in out.pyoma[-len(truth):])
                row = replace(row, pyoma_cpu_s=dc, pyoma_spurious=len(f) - matched)
            if grade is not None:
                assessment, diagnosis = grade(w)
                worst = max(s.level for s in assessment.statuses)
                causes = tuple(f"{s.name.split(': ', 1)[-1]}: {s.message}" for s in assessment.statuses
                               if s.level == worst and worst > Level.OK)
                row = replace(row, graded=True, level=int(worst), isolation_ok=assessment.isolation_ok,
                              diagnosis=diagnosis.kind, diagnosis_level=int(diagnosis.level), causes=causes)
            out.windows.append(row)
    except Exception as exc:  # a crash on one facility is a finding to report, not the end of the run
        out.error = f"{type(exc).__name__}: {exc}"
    return out


def run_cases(cases: list[Case], jobs: int, progress: bool = True) -> list[CaseResult]:
    """Run the cases in `jobs` worker processes (1: in this process), in case order."""
    results: dict[int, CaseResult] = {}
    start = time.perf_counter()
    if jobs <= 1:
        for i, c in enumerate(cases):
            results[i] = run_case(c)
            _progress(progress, len(results), len(cases), start, results[i])
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures = {pool.submit(run_case, c): i for i, c in enumerate(cases)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                _progress(progress, len(results), len(cases), start, results[futures[fut]])
    return [results[i] for i in range(len(cases))]


def _progress(show: bool, done: int, total: int, start: float, r: CaseResult) -> None:
    if not show:
        return
    found = np.mean([m.found for m in r.ours]) if r.ours else float("nan")
    err = f" ERROR {r.error}" if r.error else ""
    print(f"[{done}/{total} {time.perf_counter() - start:5.0f} s] seed {r.case.facility_seed}/{r.case.sim_seed} "
          f"found {100 * found:3.0f} %  {r.describe}{err}", file=sys.stderr, flush=True)


def cases_for(n_facilities: int, n_seeds: int, duration_s: float, window_s: float, pyoma: bool,
              grade: bool, kinds: tuple[str, ...] | None = None, ideal: bool = False,
              second: bool = False) -> list[Case]:
    """Facility seeds FACILITY_SEED0 + i, classes drawn from the seed or (with `kinds`) cycling through them."""
    return [Case(FACILITY_SEED0 + i, s, duration_s, window_s, pyoma, grade,
                 None if kinds is None else kinds[i % len(kinds)], ideal, second)
            for i in range(n_facilities) for s in range(n_seeds)]


# ------------------------------------------------------------------------------------------------------------
def _pct(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{100 * x:.1f} %"


def identification_figures(name: str, rows: list[ModeRow]) -> list[str]:
    """The done-when identification figures of one method, one line each."""
    if not rows:
        return [f"{name}: no windows"]
    found = np.array([r.found for r in rows])
    res = np.array([r.resolvable for r in rows])
    lines = [f"--- {name}: {len(rows)} (window, mode) pairs, {res.sum()} of them resolvable (Au σ < 1/4 of the "
             f"distance to the nearest mode)"]
    lines.append(f"found where resolvable: {_pct(found[res].mean() if res.any() else np.nan)} (target >= 95 %); "
                 f"overall: {_pct(found.mean())} (target >= 90 %); unresolvable ones found: "
                 f"{_pct(found[~res].mean() if (~res).any() else np.nan)}")
    per_mode: dict[tuple[int, int], list[bool]] = {}
    for r in rows:
        if r.resolvable:
            per_mode.setdefault((r.facility_seed, r.mode), []).append(r.found)
    short = sum(1 for v in per_mode.values() if np.mean(v) < 0.95)
    lines.append(f"resolvable (facility, mode) found in < 95 % of their windows: {short} of {len(per_mode)}")
    missed = [r for r in rows if not r.found]
    lines.append(f"modes not found: {len(missed)}, of them reported unresolved by the window: "
                 f"{sum(r.unresolved for r in missed)}")
    light = [r for r in rows if r.found and r.zeta <= 0.10]
    heavy = [r for r in rows if r.found and r.zeta > 0.10]
    if light:
        norm = np.array([r.f_err / r.target for r in light])
        lines.append(f"f error, zeta <= 10 % ({len(light)} found): RMS {100 * _rms([r.f_err for r in light]):.2f} %, "
                     f"RMS of error / max(0.5 %, 2x Au) {_rms(norm):.2f} (target <= 1), |error| beyond its target "
                     f"in {_pct(np.mean(np.abs(norm) > 1))} (RMS target: 1 in 3 beyond it would be Gaussian)")
    if heavy:
        lines.append(f"f error, zeta > 10 % ({len(heavy)} found): RMS {100 * _rms([r.f_err for r in heavy]):.2f} % "
                     f"(target <= 2 %)")
    iso = [r.mac for r in rows if r.found and r.nearest_rel > CLOSE]
    if iso:
        a = np.array(iso)
        lines.append(f"MAC, modes > 3 % from any other ({a.size} found): >= 0.9 in {_pct(np.mean(a >= 0.9))}, "
                     f"median {np.median(a):.3f}, 5th percentile {np.percentile(a, 5):.3f}")
    zs = np.array([r.f_err / r.f_std_rel for r in rows if r.found and r.f_std_rel > 0])
    if zs.size:
        lines.append(f"95 % frequency intervals (±1.96 σ) hold the truth in {_pct(np.mean(np.abs(zs) <= 1.96))} of "
                     f"{zs.size} found modes")
    z = np.array([r.z_err for r in rows if r.found])
    lines.append(f"damping error RMS (relative) {_rms(z):.2f}, median |error| {np.median(np.abs(z)):.2f}")
    by_kind: dict[str, list[bool]] = {}
    for r in rows:
        by_kind.setdefault(r.kind, []).append(r.found)
    lines.append("found by class: " + ", ".join(f"{k} {_pct(np.mean(v))} ({len(v)})"
                                                for k, v in sorted(by_kind.items())))
    return lines


HEAVY = 0.10  # issue 22's high-damping class: modal damping above this
PAIR = 0.05  # issue 22's pairs: a mode closer than this (relative) to another


def issue22_figures(name: str, rows: list[ModeRow]) -> list[str]:
    """Issue 22's done-when figures of one method: at damping > 10 %, each (facility, mode)'s frequency RMS error
    against its own max(0.5 %, 2x Au σ), MAC with the true complex shape, damping error bias / RMS and the
    coverage of its 95 % intervals; for pair members (< 5 % apart, Au-resolvable), the share of windows with a
    complex MAC >= 0.95 per member, and swapped shapes."""
    lines = [f"--- {name}, issue 22"]
    heavy = [r for r in rows if r.zeta > HEAVY and r.resolvable]
    if heavy:
        per: dict[tuple[int, int], list[ModeRow]] = {}
        for r in heavy:
            per.setdefault((r.facility_seed, r.mode), []).append(r)
        miss = []
        for (fac, mode), rs in sorted(per.items()):
            got = [r for r in rs if r.found]
            target = max(0.005, 2 * float(np.mean([r.au_rel for r in rs])))
            if not got:
                miss.append(f"{fac}/{mode + 1} never found")
                continue
            e = np.array([r.f_err for r in got])
            if _rms(e) > target:
                miss.append(f"{fac}/{mode + 1} ({100 * rs[0].zeta:.0f} %, {rs[0].f_hz:.2f} Hz) rms "
                            f"{100 * _rms(e):.2f} % > {100 * target:.2f} % (bias {100 * e.mean():+.2f} %, "
                            f"sd {100 * e.std():.2f} %)")
        found = [r for r in heavy if r.found]
        norm = np.array([r.f_err / max(0.005, 2 * r.au_rel) for r in found])
        cm = np.array([r.cmac for r in found])
        z = np.array([r.z_err for r in found])
        zc = np.array([abs(r.z_err) / r.z_std_rel for r in found if r.z_std_rel > 0])
        fe = np.array([r.f_err for r in found])
        lines.append(f"zeta > 10 % ({len(heavy)} resolvable, {len(found)} found = {_pct(len(found) / len(heavy))}): "
                     f"f RMS {100 * _rms(fe):.2f} % (bias {100 * fe.mean():+.2f} %), RMS of error / own target "
                     f"{_rms(norm):.2f} (target <= 1); (facility, mode) over their target: {len(miss)} of "
                     f"{len(per)}")
        for m in miss[:10]:
            lines.append(f"  {m}")
        lines.append(f"zeta > 10 %: complex MAC >= 0.95 in {_pct(np.mean(cm >= 0.95))}, median {np.median(cm):.3f}, "
                     f"5th pct {np.percentile(cm, 5):.3f}; damping error RMS {_rms(z):.2f} (target <= 0.25), bias "
                     f"{z.mean():+.3f}; 95 % damping intervals hold the truth in "
                     f"{_pct(np.mean(zc <= 1.96) if zc.size else np.nan)}")
    pair = [r for r in rows if r.nearest_rel < PAIR and r.resolvable]
    if pair:
        per_m: dict[tuple[int, int, int], list[ModeRow]] = {}
        for r in pair:
            per_m.setdefault((r.facility_seed, r.sim_seed, r.mode), []).append(r)
        ok = {k: np.mean([r.found and r.cmac >= 0.95 for r in v]) for k, v in per_m.items()}
        good = sum(v >= 0.95 for v in ok.values())
        swapped = sum(r.swapped for r in pair)
        cm = np.array([r.cmac for r in pair if r.found])
        lines.append(f"pair members (< 5 % apart, Au-resolvable: {len(pair)} (window, mode)): complex MAC >= 0.95 in "
                     f"{_pct(np.mean([r.found and r.cmac >= 0.95 for r in pair]))} of windows; members with it in "
                     f">= 95 % of their windows: {good} of {len(ok)}; swapped shapes {swapped}; MAC median "
                     f"{np.median(cm) if cm.size else float('nan'):.3f}")
        for (fac, seed, mode), v in sorted(ok.items()):
            if v < 0.95:
                rs = per_m[(fac, seed, mode)]
                lines.append(f"  {fac}/{seed} mode {mode + 1} ({100 * rs[0].nearest_rel:.1f} % from its neighbour, "
                             f"zeta {100 * rs[0].zeta:.1f} %): {_pct(v)}, MAC "
                             + " ".join(f"{r.cmac:.2f}" if r.found else "-" for r in rs))
    unres = [r for r in rows if r.nearest_rel < PAIR and not r.resolvable]
    if unres:
        told = sum(r.unresolved for r in unres)
        lines.append(f"pair members the Au law cannot separate ({len(unres)} (window, mode)): reported not separable "
                     f"in {_pct(told / len(unres))}; found with complex MAC >= 0.95 "
                     f"{_pct(np.mean([r.found and r.cmac >= 0.95 for r in unres]))}; swapped shapes "
                     f"{sum(r.swapped for r in unres)}; neither reported nor MAC >= 0.95: "
                     f"{sum(not r.unresolved and not (r.found and r.cmac >= 0.95) for r in unres)}")
    return lines


def _found_resolvable(rows: list[ModeRow]) -> float:
    res = [r.found for r in rows if r.resolvable]
    return float(np.mean(res)) if res else float("nan")


def _rms(x) -> float:
    a = np.asarray(x, float)
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def grading_figures(windows: list[WindowRow]) -> list[str]:
    """The done-when grading figures: ERROR windows, interlock trips, diagnoses, WARN windows, and why."""
    graded = [w for w in windows if w.graded]
    n = len(graded)
    err = [w for w in graded if w.level >= Level.ERROR]
    warn = [w for w in graded if w.level == Level.WARN]
    trips = [w for w in graded if not w.isolation_ok]
    diag = [w for w in graded if w.diagnosis != "none"]
    lines = [f"--- grading (MonitorService: assessment + diagnosis, reference 'auto' as `analyze` picks it): "
             f"{n} windows",
             f"ERROR windows {len(err)} (target 0); interlock trips {len(trips)} (target 0); diagnoses other than "
             f"'none' {len(diag)} (target 0) {dict(Counter(w.diagnosis for w in diag))}; WARN windows {len(warn)} = "
             f"{_pct(len(warn) / max(n, 1))} (target <= 1 %)"]
    causes = Counter()
    for w in err + warn:
        for c in w.causes:
            causes[_cause(c)] += 1
    if causes:
        lines.append("causes: " + "; ".join(f"{k} x{v}" for k, v in causes.most_common(8)))
    for w in (err + warn)[:8]:  # where to look: facility, seed, window and the full messages
        lines.append(f"  facility {w.facility_seed} ({w.kind}) seed {w.sim_seed} window {w.window}: "
                     + " | ".join(w.causes))
    return lines


def _cause(text: str) -> str:
    """A status message reduced to its kind (numbers dropped) for counting."""
    name, _, msg = text.partition(": ")
    head = msg.split(" (")[0].split(";")[0]
    kind = "".join(ch for ch in head if not (ch.isdigit() or ch in ".+-%")).strip()
    return f"{name.split(' (')[0].rstrip('0123456789 ')}: {kind}"


def spurious_figures(windows: list[WindowRow], pyoma: bool = False) -> list[str]:
    """Identified modes that match no true mode, per window."""
    n = np.array([w.pyoma_spurious if pyoma else w.n_spurious for w in windows])
    who = "PyOMA2" if pyoma else "ours"
    return [f"{who}: modes matching no true one: {n.sum()} in {np.count_nonzero(n)} of {n.size} windows"]


def speed_figures(windows: list[WindowRow]) -> list[str]:
    ours = np.array([w.cpu_s for w in windows])
    theirs = np.array([w.pyoma_cpu_s for w in windows])
    lines = [f"time per window (CPU): ours median {1e3 * np.median(ours):.0f} ms (max {1e3 * ours.max():.0f} ms)"]
    if np.isfinite(theirs).any():
        lines[0] += (f"; PyOMA2 median {1e3 * np.nanmedian(theirs):.0f} ms; ratio of medians "
                     f"{np.nanmedian(theirs) / np.median(ours):.1f}x, median of per-window ratios "
                     f"{np.nanmedian(theirs / ours):.1f}x")
    return lines


def missed_resolvable(rows: list[ModeRow], most: int = 12) -> list[str]:
    """The resolvable (window, mode) pairs a method missed, to look at."""
    miss = [r for r in rows if r.resolvable and not r.found]
    out = [f"missed resolvable: {len(miss)}"]
    for r in miss[:most]:
        out.append(f"  facility {r.facility_seed} ({r.kind}) seed {r.sim_seed} window {r.window}: mode {r.mode + 1} "
                   f"{r.f_hz:.3f} Hz, zeta {100 * r.zeta:.1f} %, nearest {100 * r.nearest_rel:.2f} %, "
                   f"Au {100 * r.au_rel:.2f} %{' (reported unresolved)' if r.unresolved else ''}")
    return out


def report(results: list[CaseResult]) -> list[str]:
    """Every figure of a run of generated cases, as bench_identify and bench_breadth print them: identification
    (ours, and PyOMA2's when it ran alongside), spurious modes, grading, speed, the resolvable modes missed, and
    the cases that crashed."""
    ours = [r for res in results for r in res.ours]
    theirs = [r for res in results for r in res.pyoma]
    windows = [w for res in results for w in res.windows]
    lines = identification_figures("ours", ours) + issue22_figures("ours", ours) + spurious_figures(windows)
    ideal = [r for res in results for r in res.ideal]
    if ideal:
        lines += identification_figures("ideal analyst (our SSI poles, picked by the truth)", ideal)
        lines += issue22_figures("ideal analyst", ideal)
    second = [r for res in results for r in res.ideal_plscf]
    if second:
        lines += issue22_figures("ideal analyst on pLSCF poles (the second family)", second)
        lines.append(f"ideal analyst on pLSCF poles: found where resolvable {_pct(_found_resolvable(second))}")
        lines.append(f"gap to the ideal analyst, modes found where resolvable: "
                     f"{100 * (_found_resolvable(ideal) - _found_resolvable(ours)):+.1f} points (ours "
                     f"{_pct(_found_resolvable(ours))}, ideal {_pct(_found_resolvable(ideal))})")
    if theirs:
        lines += identification_figures("PyOMA2 (same windows)", theirs) + spurious_figures(windows, pyoma=True)
    lines += grading_figures(windows) + speed_figures(windows) + missed_resolvable(ours)
    return lines + [f"facility {res.case.facility_seed} seed {res.case.sim_seed}: {res.error}"
                    for res in results if res.error]
