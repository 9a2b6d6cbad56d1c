"""Identification benchmark: ModalPipeline vs PyOMA2's automatic SSI-cov, on the reference facility and on
generated ones.

Reference facility: each seed is one 600 s window of the default simulation (ambient ground and force noise,
1 µg/√Hz sensors, 4 triaxial sensors at 200 Hz). Prints detection, spurious modes, frequency/damping errors
against their targets, MAC on sensor-point translations, 95 % interval coverage, time and peak memory per window,
and the same figures for PyOMA2 (benchmarks/requirements.txt) on the same windows in the same run.
Generated facilities (core/sim/generator.py, seeds 1000...; benchmarks/generated_runs.py): one 600 s window per
facility and simulation seed, ours and PyOMA2 on the same windows, issue 14's done-when figures for both and the
grading of our windows (bench_breadth runs the same cases without PyOMA2).

    nice -n 10 .venv/bin/python benchmarks/bench_identify.py --jobs 2   # 24 seeds + 30 facilities x 2 seeds
    .venv/bin/python benchmarks/bench_identify.py --quick               # 5 seeds + 6 facilities x 1 (< 2 min)

BLAS is pinned to one thread for both tools: the machine is shared, and multi-threaded BLAS on small
matrices only adds contention.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import logging
import sys
import time
import tracemalloc
import warnings
from dataclasses import dataclass, field

import numpy as np

from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.pipeline import ModalPipeline
from isolation_monitor.core.oma.preprocess import decimation_factor
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.io.config import default_facility_path, load_facility

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from generated_runs import cases_for, report, run_cases
from generated_runs import run_pyoma as pyoma_window

FS = 200.0
WINDOW_S = 600.0


@dataclass
class Tally:
    """Per-window outcomes of one method against the truth."""

    n_modes: int
    found_all: list[bool] = field(default_factory=list)
    spurious_free: list[bool] = field(default_factory=list)
    close_separated: list[bool] = field(default_factory=list)
    f_err: list[np.ndarray] = field(default_factory=list)
    z_err: list[np.ndarray] = field(default_factory=list)
    macs: list[np.ndarray] = field(default_factory=list)
    zscore: list[np.ndarray] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    cpu_seconds: list[float] = field(default_factory=list)

    def add(self, truth, h, freqs, damps, sensor_shapes, f_std, band, seconds, cpu):
        """Match identified modes to the true ones (±5 % in frequency, best MAC on sensor translations)."""
        fe, ze, mc, zs = (np.full(self.n_modes, np.nan) for _ in range(4))
        taken = set()
        for i, m in enumerate(truth):
            ref = h @ m.shape
            best = None
            for j, f in enumerate(freqs):
                if j in taken or abs(f / m.frequency_hz - 1) > 0.05:
                    continue
                c = mac_matrix(np.real(sensor_shapes[j])[None], ref[None])[0, 0]
                if c > 0.5 and (best is None or c > best[1]):
                    best = (j, c)
            if best is None:
                continue
            j, c = best
            taken.add(j)
            fe[i] = freqs[j] / m.frequency_hz - 1
            ze[i] = damps[j] / m.damping_ratio - 1
            mc[i] = c
            if f_std is not None:
                zs[i] = (freqs[j] - m.frequency_hz) / f_std[j]
        in_band = [j for j, f in enumerate(freqs) if band[0] <= f <= band[1]]
        self.found_all.append(bool(np.isfinite(fe).all()))
        self.spurious_free.append(all(j in taken for j in in_band))
        self.close_separated.append(bool(np.isfinite(fe[1]) and np.isfinite(fe[2])))
        self.f_err.append(fe)
        self.z_err.append(ze)
        self.macs.append(mc)
        self.zscore.append(zs)
        self.seconds.append(seconds)
        self.cpu_seconds.append(cpu)

    def rms(self, values):
        a = np.array(values)
        return np.sqrt(np.nanmean(a**2, axis=0))


def run_ours(pipeline, rec):
    t0, c0 = time.perf_counter(), time.process_time()
    w = pipeline.identify(rec.t, rec.data)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    h = pipeline.sensor_map
    return w, (dt, dc), ([m.frequency_hz for m in w.modes], [m.damping_ratio for m in w.modes],
                   [h @ m.shape for m in w.modes], np.array([m.frequency_std_hz for m in w.modes]))


def run_pyoma(rec, q, band):
    """PyOMA2 on one window (`generated_runs.run_pyoma`): ((wall s, CPU s), (frequencies, damping, shapes, None))."""
    t0 = time.perf_counter()
    f, z, s, dc = pyoma_window(rec.data, FS, q, band, rec.data.shape[1])
    return (time.perf_counter() - t0, dc), (f, z, s, None)


def peak_memory_mb(pipeline, rec):
    """Peak Python/numpy allocation while identifying one window (the input rows excluded)."""
    tracemalloc.start()
    pipeline.identify(rec.t, rec.data)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def fmt(a, pct=False):
    return " ".join(f"{100 * x:6.2f}" if pct else f"{x:6.3f}" for x in a)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 seeds, 6 generated facilities x 1 seed (< 2 min)")
    ap.add_argument("--seeds", type=int, default=None, help="reference-facility seeds (windows), default 24")
    ap.add_argument("--facilities", type=int, default=None, help="generated facilities (default 30; 0: none)")
    ap.add_argument("--facility-seeds", type=int, default=None, help="simulation seeds per generated facility (2)")
    ap.add_argument("--jobs", type=int, default=max(1, os.cpu_count() or 1), help="worker processes (generated)")
    ap.add_argument("--no-pyoma", action="store_true", help="skip the PyOMA2 comparison")
    args = ap.parse_args()
    n_seeds = 0 if args.seeds == 0 else args.seeds or (5 if args.quick else 24)
    if n_seeds:
        reference(args, n_seeds)
    n_fac = args.facilities if args.facilities is not None else (6 if args.quick else 30)
    if n_fac:
        generated(args, n_fac, args.facility_seeds or (1 if args.quick else 2))


def generated(args, n_fac: int, n_seeds: int) -> None:
    """Generated facilities, ours and PyOMA2 on the same 600 s windows (worker processes)."""
    pyoma = not args.no_pyoma
    if pyoma:
        try:
            import pyoma2  # noqa: F401
        except ImportError as exc:
            print(f"PyOMA2 not installed ({exc}); pip install -r benchmarks/requirements.txt")
            pyoma = False
    results = run_cases(cases_for(n_fac, n_seeds, WINDOW_S, WINDOW_S, pyoma=pyoma, grade=True), args.jobs)
    print(f"\n=== {n_fac} generated healthy facilities x {n_seeds} seeds, one {WINDOW_S:.0f} s window each")
    for line in report(results):
        print(line)


def reference(args, n_seeds: int) -> None:
    """The bundled reference facility, ours and PyOMA2 on the same windows (this process)."""
    warnings.filterwarnings("ignore")
    logging.disable(logging.WARNING)

    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    truth = model.damped_modes()
    pipeline = ModalPipeline(model, FS)
    band = (pipeline.low_hz, pipeline.band_hz)
    q = decimation_factor(FS, pipeline.band_hz)  # PyOMA2 gets the same analysis rate
    h = pipeline.sensor_map
    ours, theirs = Tally(len(truth)), Tally(len(truth))
    pyoma_error = ""
    if not args.no_pyoma:
        try:
            import pyoma2  # noqa: F401
        except ImportError as exc:
            pyoma_error = f"PyOMA2 not installed ({exc}); pip install -r benchmarks/requirements.txt"
    rec = None
    for seed in range(n_seeds):
        rec = simulate(model, WINDOW_S, FS, seed=1000 + seed)
        w, dt, est = run_ours(pipeline, rec)
        ours.add(truth, h, *est, band, *dt)
        if not args.no_pyoma and not pyoma_error:
            try:
                dt_p, est_p = run_pyoma(rec, q, band)
                theirs.add(truth, h, *est_p, band, *dt_p)
            except Exception as exc:  # a third-party failure is a finding to report, not a crash
                pyoma_error = f"PyOMA2 failed: {type(exc).__name__}: {exc}"
        print(f"seed {seed:3d}: ours {1e3 * dt[0]:6.1f} ms, {len(w.modes)} modes"
              + (f"; PyOMA2 {theirs.seconds[-1]:5.2f} s" if theirs.seconds and len(theirs.seconds) == seed + 1
                 else ""), flush=True)
    mem = peak_memory_mb(pipeline, rec)

    f = np.array([m.frequency_hz for m in truth])
    z = np.array([m.damping_ratio for m in truth])
    au = np.sqrt(z / (2 * np.pi * f * WINDOW_S))
    target = np.maximum(0.005, 2 * au)
    print(f"\n{n_seeds} windows of {WINDOW_S:.0f} s, 4 triaxial sensors at {FS:.0f} Hz, default excitation and noise")
    print("modes                 " + " ".join(f"{m.label[:6]:>6}" for m in truth))
    print("true f (Hz)           " + fmt(f))
    print("true zeta (%)         " + fmt(z, pct=True))
    print("target f RMS (%)      " + fmt(target, pct=True) + "   max(0.5 %, 2x Au)")
    for name, tal in (("ours", ours), ("PyOMA2", theirs)):
        if not tal.seconds:
            continue
        zs = np.array(tal.zscore)
        macs = np.array(tal.macs)
        print(f"--- {name}")
        print("f error RMS (%)       " + fmt(tal.rms(tal.f_err), pct=True))
        print("zeta error RMS (rel.) " + fmt(tal.rms(tal.z_err)) + "   target <= 0.300")
        print("MAC median            " + fmt(np.nanmedian(macs, axis=0)))
        print("MAC 5th percentile    " + fmt(np.nanpercentile(macs, 5, axis=0)))
        print("found per mode (%)    " + fmt(np.mean(np.isfinite(np.array(tal.f_err)), axis=0), pct=True))
        if np.isfinite(zs).any():
            cover = np.nanmean(np.where(np.isfinite(zs), np.abs(zs) <= 1.96, np.nan), axis=0)
            print("95 % interval cover   " + fmt(cover, pct=True)
                  + f"   pooled {100 * np.nanmean(np.abs(zs[np.isfinite(zs)]) <= 1.96):.1f} %")
        print(f"all 6 found: {100 * np.mean(tal.found_all):.1f} % of windows; no spurious mode in "
              f"{band[0]:.2f}-{band[1]:.2f} Hz: {100 * np.mean(tal.spurious_free):.1f} %; close pair "
              f"1.37/1.40 Hz separated: {100 * np.mean(tal.close_separated):.1f} %")
        print(f"time per window: median {1e3 * np.median(tal.seconds):.1f} ms wall (max "
              f"{1e3 * np.max(tal.seconds):.1f}), median {1e3 * np.median(tal.cpu_seconds):.1f} ms CPU")
    print(f"ours: peak memory per window {mem:.1f} MB (tracemalloc)")
    if theirs.seconds:
        ratio = np.median(theirs.seconds) / np.median(ours.seconds)
        ratio_cpu = np.median(theirs.cpu_seconds) / np.median(ours.cpu_seconds)
        worse = [m.label for m, a, b in zip(truth, ours.rms(ours.f_err), theirs.rms(theirs.f_err), strict=True)
                 if a > b]
        print(f"speed-up vs PyOMA2 (median/median): {ratio:.1f}x wall, {ratio_cpu:.1f}x CPU; modes where our f RMS "
              f"exceeds PyOMA2's: {', '.join(worse) or 'none'}")
    if pyoma_error:
        print(pyoma_error)


if __name__ == "__main__":
    main()
