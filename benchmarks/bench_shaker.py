"""Identification during shaker tests: known-truth simulations of the reference facility with the shaker running.

The monitor runs alongside shaker control, so windows with a random test, a sine dwell or a sine sweep above
the rigid-body band (1.25-2.19 Hz) are normal operation. Each condition is one 600 s window of the default
ambient simulation plus the shaker (vertical, at the shaker's position), at 25 Hz (the bundled bags) and
200 Hz, over a few seeds. Prints per condition and rate: the share of the 6 modes found (within 1.5 % in
frequency and MAC on sensor translations > 0.95, > 0.7 for the close surge/sway pair: the tolerances of the
ambient tests), the frequency error RMS per mode, identified modes matching no true one ("spur": a spurious
pole or a true mode whose shape missed the MAC bound) and the harmonics reported.

    .venv/bin/python benchmarks/bench_shaker.py            # 5 seeds
    .venv/bin/python benchmarks/bench_shaker.py --quick    # 2 seeds, the sweep rows at 200 Hz only (< 60 s)
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import time

import numpy as np

from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.pipeline import ModalPipeline
from isolation_monitor.core.sim.excitation import Excitation, Shaker
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.io.config import default_facility_path, load_facility

WINDOW_S = 600.0
RATES = (25.0, 200.0)
CONDITIONS = {
    "ambient": Shaker(),
    # a zero-force sweep: the simulator oversamples to 4x a deterministic input's top frequency, so this has the
    # sweep's internal rate and the same ambient and noise draws: the sweep row's like-for-like reference
    "ambient, 2 kHz internal rate": Shaker(kind="sweep", amplitude_n=0.0),
    "random 5 kN/rtHz 5-2000 Hz": Shaker(kind="random", force_asd=5000.0),
    "sine 5 Hz 100 kN": Shaker(kind="sine", frequency_hz=5.0, amplitude_n=1.0e5),
    "sine 7 Hz 100 kN": Shaker(kind="sine", frequency_hz=7.0, amplitude_n=1.0e5),
    "sine 10 Hz 100 kN": Shaker(kind="sine", frequency_hz=10.0, amplitude_n=1.0e5),
    "sweep 5-2000 Hz 10 kN 2 oct/min": Shaker(kind="sweep", amplitude_n=1.0e4),
}


def matches(model: RigidBodyModel, modes, truth) -> tuple[np.ndarray, int]:
    """Per true mode the relative frequency error of its match (NaN if missed); and the unmatched modes."""
    h = model.sensor_map()
    err = np.full(len(truth), np.nan)
    taken: set[int] = set()
    for i, m in enumerate(truth):
        need = 0.7 if m.label in ("surge", "sway") else 0.95
        best = None
        for j, md in enumerate(modes):
            if j in taken or abs(md.frequency_hz / m.frequency_hz - 1) >= 0.015:
                continue
            c = mac_matrix((h @ md.shape)[None], (h @ m.shape)[None])[0, 0]
            if c > need and (best is None or c > best[1]):
                best = (j, c)
        if best is not None:
            taken.add(best[0])
            err[i] = modes[best[0]].frequency_hz / m.frequency_hz - 1
    return err, len(modes) - len(taken)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="2 seeds instead of 5, sweep rows at 200 Hz only (< 60 s)")
    args = parser.parse_args()
    seeds = range(2 if args.quick else 5)
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    truth = model.damped_modes()
    labels = [m.label for m in truth]
    print(f"{len(seeds)} seeds x {WINDOW_S:.0f} s windows per condition; default ambient + shaker (vertical)")
    print(f"{'condition':34s} {'fs':>5s} {'found':>6s} {'spur':>4s}  f error RMS (%) "
          + " ".join(f"{x:>6s}" for x in labels) + "  missed (windows)  harmonics (Hz)")
    t_start = time.perf_counter()
    cpu = []
    for name, shaker in CONDITIONS.items():
        for fs in RATES:
            if args.quick and shaker.kind == "sweep" and fs != RATES[-1]:
                continue  # simulating a 2 kHz sweep takes a 8 kHz internal rate: the slowest rows
            pipe = ModalPipeline(model, fs)
            errs, spur, harm = [], 0, []
            for seed in seeds:
                rec = simulate(model, WINDOW_S, fs, excitation=Excitation(shaker=shaker), seed=100 + seed)
                t0 = time.process_time()
                res = pipe.identify(rec.t, rec.data)
                cpu.append(time.process_time() - t0)
                e, s = matches(model, res.modes, truth)
                errs.append(e)
                spur += s
                harm += [round(h, 2) for h in res.harmonics_hz]
            e = np.array(errs)
            found = np.isfinite(e).mean()
            rms = [100 * np.sqrt(np.nanmean(c ** 2)) if np.isfinite(c).any() else np.nan for c in e.T]
            missed = " ".join(f"{lab}:{n}" for lab, n in zip(labels, (~np.isfinite(e)).sum(axis=0), strict=True) if n)
            print(f"{name:34s} {fs:5.0f} {100 * found:5.0f}% {spur:4d}  {'':15s} "
                  + " ".join(f"{r:6.2f}" for r in rms) + f"  {missed or '-':16s}  {sorted(set(harm)) or '-'}",
                  flush=True)
    print(f"identification: median {1000 * np.median(cpu):.1f} ms CPU per window; "
          f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
