"""Diagnosis benchmark: detection and localisation of support faults, bridges, healthy false alarms, sensor faults.

Data: synthetic identified modes (`core.diagnosis.synthetic_windows`) of the reference facility, i.e. the
faulted model's damped modes with identification noise: frequency 1-σ per mode from Au's law for a 600 s window
times 1.5 (clipped to 0.2-0.4 %), unit shapes 0.05 per direction, lag-1 correlation 0.5 (50 % overlap), 3 % of
modes missing, and an excitation level varying over the day that scales the scatter (0.7-1.4x).
Each seed: 6 h baseline learning + 24 h healthy monitoring, then the fault.

With --sim the same questions are asked of simulated data run through the real identification: Simulator
(core/simulate.py, fault specs of core/faults.py) at 20 Hz -> ModalPipeline (600 s windows, 50 % overlap) ->
Diagnoser; the ambient excitation level is drawn per seed (0.5-2x the default). Usage:
    python benchmarks/bench_diagnosis.py [--quick] [--seeds N] [--sim [--sim-seeds N] [--healthy-h H] [--small-h H]]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from isolation_monitor.core.diagnosis import Diagnoser, Localiser, scaled_support, synthetic_windows
from isolation_monitor.core.facility import Support
from isolation_monitor.core.faults import parse_faults
from isolation_monitor.core.model import RigidBodyModel
from isolation_monitor.core.pipeline import ModalPipeline
from isolation_monitor.core.results import ChannelQuality, DataQuality, Level, WindowResult
from isolation_monitor.core.simulate import AmbientLoad, Excitation, GroundMotion, Simulator
from isolation_monitor.io.config import default_facility_path, load_facility

STEP_S = 300.0


def noise_pct(model: RigidBodyModel, window_s: float = 600.0) -> np.ndarray:
    """Per-mode frequency 1-σ (%): 1.5 x Au's law √(ζ / (2π f T)), clipped to 0.2-0.4 %."""
    modes = model.damped_modes()
    au = np.array([np.sqrt(m.damping_ratio / (2 * np.pi * m.frequency_hz * window_s)) for m in modes])
    return np.clip(150 * au, 0.2, 0.4)


def level(times: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Scatter multiplier following a daily excitation cycle plus window-to-window variation."""
    phase = rng.uniform(0, 2 * np.pi)
    return np.exp(0.25 * np.sin(2 * np.pi * times / 86400 + phase) + 0.1 * rng.standard_normal(times.size))


def bridged(model: RigidBodyModel, point: np.ndarray, axis: int, fraction: float) -> RigidBodyModel:
    """A ground spring at `point` adding `fraction` of the total support stiffness along `axis`."""
    fac = model.facility
    total = sum(s.stiffness_matrix()[axis, axis] for s in fac.supports)
    k = np.full(3, 1e-6)
    k[axis] = fraction * total
    bridge = Support("bridge", np.asarray(point, float), k, np.zeros(3))
    return RigidBodyModel.from_facility(fac.with_supports([*fac.supports, bridge]))


def run_seed(model: RigidBodyModel, faulty: RigidBodyModel, seed: int, fault_h: float, sigma: np.ndarray,
             target: tuple[str, str] | None) -> dict:
    rng = np.random.default_rng(seed)
    d = Diagnoser(model)
    n_learn, n_healthy, n_fault = int(6 * 3600 / STEP_S), int(24 * 3600 / STEP_S), int(fault_h * 3600 / STEP_S)
    t_h = STEP_S * np.arange(1, n_learn + n_healthy + 1)
    t_f = t_h[-1] + STEP_S * np.arange(1, n_fault + 1)
    healthy_alarms = 0
    for w in synthetic_windows(model, t_h, rng, frequency_std_pct=sigma, level=level(t_h, rng)):
        healthy_alarms += d.update(w).level != Level.OK
    out = {"healthy_alarms": healthy_alarms, "detect_s": None, "named_s": None, "last": None, "isolation_ok": True}
    for w in synthetic_windows(faulty, t_f, rng, frequency_std_pct=sigma, level=level(t_f, rng)):
        dg = d.update(w)
        dt = w.end_s - t_h[-1]
        if dg.level != Level.OK and out["detect_s"] is None:
            out["detect_s"] = dt
            out["isolation_ok"] = dg.isolation_ok
            out["first_kind"] = dg.kind
        hit = target is not None and dg.kind == "support" and (dg.supports[0].name, dg.supports[0].axis) == target
        if hit and out["named_s"] is None:
            out["named_s"] = dt
        out["last"] = dg
    return out


def sim_windows(model: RigidBodyModel, hours: float, seed: int, faults: tuple[str, ...] = (), t0: float = 0.0,
                scale: float = 1.0, fs: float = 20.0) -> list[WindowResult]:
    """Simulate `hours` of ambient data (optionally faulted) and identify it window by window."""
    exc = Excitation(ground=GroundMotion(asd=(1e-6 * scale,) * 3),
                     ambient=AmbientLoad(force_asd=(8.0 * scale,) * 3, torque_asd=(15 * scale, 20 * scale, 30 * scale)))
    sim = Simulator(model, fs=fs, excitation=exc, seed=seed, faults=parse_faults(list(faults), model.facility))
    pipe = ModalPipeline(model, fs)
    out: list[WindowResult] = []
    for ch in sim.chunks(hours * 3600.0, 300.0):
        out += pipe.push(ch.t + t0, ch.data)
    return out


def run_sim(model: RigidBodyModel, seeds: int, healthy_h: float, small_h: float) -> None:
    """Benchmark on simulated data through the identification pipeline."""
    t0 = time.perf_counter()
    loc = Localiser(model)
    learn_h = 6.0
    rows = {"25": [], "10": [], "bridge": [], "flip": [], "dead": []}
    healthy_bad = healthy_windows = 0
    for seed in range(seeds):
        scale = float(np.exp(np.random.default_rng(seed).uniform(np.log(0.5), np.log(2.0))))
        base = sim_windows(model, learn_h + healthy_h, 10 * seed, scale=scale)
        end = base[-1].end_s
        d0 = Diagnoser(model, localiser=loc)
        for w in base:
            r = d0.update(w)
            if w.end_s > learn_h * 3600:
                healthy_windows += 1
                healthy_bad += r.level != Level.OK
        for key, faults, hours in (("25", ("S07:kz=0.75",), 2.0), ("10", ("S07:kz=0.9",), small_h),
                                   ("bridge", ("bridge:at=4.4/0/2.5,kx=9.88e6",), 0.5),
                                   ("flip", ("A3:flip",), 1.0), ("dead", ("A3:dead",), 1.0)):
            if hours <= 0:
                continue
            d = Diagnoser(model, localiser=loc)
            for w in base:
                d.observe(w)
            after = sim_windows(model, hours, 10 * seed + 1, faults, t0=end, scale=scale)
            res = [(w.end_s - end, d.update(w)) for w in after]
            rows[key].append(res)
        print(f"  seed {seed}: excitation x{scale:.2f}, {time.perf_counter() - t0:.0f} s", flush=True)

    def first(res, pred):
        return next((t for t, r in res if pred(r)), np.inf) / 3600

    for key, label in (("25", "S07 kz x0.75"), ("10", "S07 kz x0.90")):
        if not rows[key]:
            continue
        det = np.array([first(r, lambda d: d.level != Level.OK) for r in rows[key]])
        named = np.array([first(r, lambda d: d.kind == "support" and (d.supports[0].name, d.supports[0].axis)
                                == ("S07", "z")) for r in rows[key]])
        last = [r[-1][1] for r in rows[key]]
        est = [d.supports[0].change_pct for d in last if d.kind == "support"] or [np.nan]
        print(f"SIM {label}: detected {np.mean(np.isfinite(det)) * 100:.0f} %, median {np.median(det):.2f} h "
              f"(max {np.max(det):.2f} h); named top-1 within 2 h {np.mean(named <= 2) * 100:.0f} %, "
              f"median {np.median(named):.2f} h; last estimate median {np.median(est):+.1f} %; "
              f"last top-1 {[d.supports[0].name if d.supports else d.kind for d in last]}")
    br = rows["bridge"]
    one = np.mean([r[0][1].kind == "bridge" and not r[0][1].isolation_ok for r in br])
    print(f"SIM bridge +20 % kx at +x end: bridge and isolation_ok false in the first window in {one * 100:.0f} % "
          f"of seeds; first messages: {br[0][0][1].message}")
    for key in ("flip", "dead"):
        kinds = sorted({d.kind for r in rows[key] for _, d in r})
        print(f"SIM sensor A3 {key}: kinds reported {kinds} over {sum(len(r) for r in rows[key])} windows")
    print(f"SIM healthy: {healthy_bad} of {healthy_windows} monitored windows at WARN/ERROR "
          f"({seeds} seeds x {healthy_h} h after {learn_h} h learning); {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="3 seeds and short fault periods (< 60 s)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default 20, quick 3)")
    ap.add_argument("--sim", action="store_true", help="also run on simulated data through the pipeline (slow)")
    ap.add_argument("--sim-seeds", type=int, default=4, help="seeds for --sim (default 4)")
    ap.add_argument("--healthy-h", type=float, default=4.0, help="monitored healthy hours per --sim seed")
    ap.add_argument("--small-h", type=float, default=4.0, help="hours of the 10 %% fault per --sim seed (0: skip)")
    args = ap.parse_args(argv)
    seeds = args.seeds or (3 if args.quick else 20)
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    if args.sim:
        run_sim(model, args.sim_seeds, args.healthy_h, args.small_h)
    sigma = noise_pct(model)
    print(f"synthetic identified modes; frequency 1-σ per mode {np.round(sigma, 3).tolist()} %, {seeds} seeds")
    t0 = time.perf_counter()
    healthy_total = 0
    for frac, hours in ((0.75, 2.0 if args.quick else 4.0), (0.90, 4.0 if args.quick else 24.0)):
        res = [run_seed(model, scaled_support(model, "S07", "z", frac), s, hours, sigma, ("S07", "z"))
               for s in range(seeds)]
        healthy_total += sum(r["healthy_alarms"] for r in res)
        det = np.array([r["detect_s"] if r["detect_s"] is not None else np.inf for r in res]) / 3600
        named = np.array([r["named_s"] if r["named_s"] is not None else np.inf for r in res]) / 3600
        last_top1 = np.mean([r["last"].kind == "support" and r["last"].supports[0].name == "S07" for r in res])
        print(f"S07 kz x{frac:.2f}: detected in {np.mean(np.isfinite(det)) * 100:.0f} % of seeds within {hours} h, "
              f"median {np.median(det):.2f} h (max {np.max(det):.2f} h); named top-1 within 2 h in "
              f"{np.mean(named <= 2.0) * 100:.0f} % of seeds, median time {np.median(named):.2f} h; "
              f"top-1 after {hours} h: {last_top1 * 100:.0f} %")
        tops = [r["last"].supports[0] for r in res if r["last"].kind == "support"]
        ch = [t.change_pct for t in tops] or [np.nan]
        truth = 100 * (frac - 1)
        cover = np.mean([t.interval_pct[0] <= truth <= t.interval_pct[1] for t in tops]) if tops else np.nan
        print(f"    estimated change after {hours} h: median {np.median(ch):+.1f} % (truth {truth:+.0f} %), "
              f"95 % interval holds the truth in {cover * 100:.0f} % of seeds")
    print(f"healthy: {healthy_total} windows at WARN/ERROR in {2 * seeds} x 30 h (6 h learning + 24 h monitored)")
    # Bridges: 20 % of one direction's total stiffness at the block's +x end, spring level, and at -y side top.
    for point, axis, label in (([4.4, 0.0, 2.5], 0, "x at +x end"), ([0.0, -2.2, 4.0], 1, "y at -y side")):
        res = [run_seed(model, bridged(model, np.array(point), axis, 0.2), 1000 + s, 0.25, sigma, None)
               for s in range(seeds)]
        within = np.mean([r["detect_s"] is not None and r["detect_s"] <= STEP_S for r in res])
        kinds = {r.get("first_kind") for r in res}
        iso = np.mean([not r["isolation_ok"] for r in res])
        print(f"bridge +20 % {label}: detected within one window in {within * 100:.0f} % of seeds, kinds {kinds}, "
              f"isolation_ok false in {iso * 100:.0f} %; named: {res[0]['last'].supports[0].name}")
    # Sensor faults: the identification flags a flipped (still used) or dead (excluded) sensor.
    for used, reason in ((True, "polarity"), (False, "dead")):
        q = DataQuality(channels=(ChannelQuality("A1", True), ChannelQuality("A2", True),
                                  ChannelQuality("A3", used, reason), ChannelQuality("A4", True)))
        kinds = []
        for s in range(seeds):
            rng = np.random.default_rng(2000 + s)
            d = Diagnoser(model)
            t = STEP_S * np.arange(1, 80)
            for w in synthetic_windows(model, t, rng, frequency_std_pct=sigma):
                d.update(w)
            # The faulty sensor distorts the shapes too (still used): scatter 4x larger.
            ws = synthetic_windows(model, t[-1] + STEP_S * np.arange(1, 13), rng, frequency_std_pct=sigma,
                                   shape_std=0.2 if used else 0.05, quality=q)
            kinds += [d.update(w).kind for w in ws]
        print(f"sensor A3 {reason}: kinds reported {sorted(set(kinds))} over {len(kinds)} windows")
    print(f"total {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
