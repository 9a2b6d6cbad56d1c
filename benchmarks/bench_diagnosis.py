"""Diagnosis benchmark: detection and localisation of support faults, bridges, healthy false alarms, sensor faults.

Data: synthetic identified modes (`isolation_monitor.testing.synthetic_windows`) of the reference facility, i.e. the
faulted model's damped modes with identification noise: frequency 1-σ per mode from Au's law for a 600 s window
times 1.5 (clipped to 0.2-0.4 %), unit shapes 0.05 per direction, lag-1 correlation 0.5 (50 % overlap), 3 % of
modes missing, and an excitation level varying over the day that scales the scatter (0.7-1.4x).
Each seed: 6 h baseline learning + 24 h healthy monitoring, then the fault.

Two supports at once: the documented example (S01 and S02, the -x corner supports, at x0.2 on every axis) after
the same learning, and, with --generated N, N facilities of core/sim/generator.py (kinds in turn; synthetic modes
of their damped modes, 5 h learning, 1 h of fault): two supports x0.5 on all axes and on z, one support x0.6 on
all axes and x0.7 on z, a 3 % uniform payload, healthy.

With --sim the same questions are asked of simulated data run through the real identification: Simulator
(core/sim/simulate.py, fault specs of core/sim/faults.py) at 20 Hz -> ModalPipeline (600 s windows, 50 % overlap) ->
Diagnoser (as the drivers configure it, `diagnosis_config("baseline")`); the ambient excitation level is drawn
per seed (0.5-2x the default); seeds are independent and run in --jobs processes. Usage:
    python benchmarks/bench_diagnosis.py [--quick] [--seeds N] [--generated N]
        [--sim [--sim-seeds N] [--full-seeds N] [--healthy-h H] [--small-h H] [--jobs N]]
"""

from __future__ import annotations

import argparse
import copy
import itertools
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from isolation_monitor.core.model.facility import Support
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.diagnoser import Diagnoser
from isolation_monitor.core.monitor.localise import Localiser
from isolation_monitor.core.monitor.service import diagnosis_config
from isolation_monitor.core.monitor.trend import BaselineConfig
from isolation_monitor.core.oma.pipeline import ModalPipeline
from isolation_monitor.core.results import ChannelQuality, DataQuality, Level, WindowResult
from isolation_monitor.core.sim.excitation import AmbientLoad, Excitation, GroundMotion
from isolation_monitor.core.sim.faults import apply_structural, parse_faults
from isolation_monitor.core.sim.generator import KINDS, generate_facility
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.testing import scaled_support, synthetic_windows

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


def faulted(model: RigidBodyModel, specs: list[str]) -> RigidBodyModel:
    """The model after structural fault specs (core/sim/faults.py), e.g. ["S01:k=0.2", "S02:k=0.2"]."""
    return RigidBodyModel.from_facility(apply_structural(model.facility, parse_faults(specs, model.facility)))


def names_both(d, truth: set[str]) -> bool:
    """A two-support diagnosis naming exactly the true supports (or places the data cannot tell from them)."""
    named = {n for c in d.supports[:2] for n in (c.name, *c.equivalent)}
    return d.kind == "support" and len(d.supports) >= 2 and d.supports[0].probability == d.supports[1].probability \
        and truth <= named


def names_one(d, truth: str) -> bool:
    """A one-support diagnosis whose most probable support is the true one (or one the data cannot tell from it)."""
    two = len(d.supports) >= 2 and d.supports[0].probability == d.supports[1].probability
    return d.kind == "support" and not two and truth in (d.supports[0].name, *d.supports[0].equivalent)


def run_generated(n: int) -> None:
    """Two-support, one-support, payload and healthy cases on `n` generated facilities (synthetic modes)."""
    t0 = time.perf_counter()
    tally: dict[str, list[int]] = {}
    for i in range(n):
        g = generate_facility(500 + i, KINDS[i % len(KINDS)])
        model = RigidBodyModel.from_facility(g.facility)
        loc = Localiser(model)
        names = [s.name for s in g.facility.supports if np.all(s.stiffness > 0)]
        rng = np.random.default_rng(i)
        a, b = rng.choice(len(names), 2, replace=False)
        c = names[int(rng.integers(len(names)))]
        learnt = Diagnoser(model, replace(diagnosis_config("baseline"), baseline=BaselineConfig(min_windows=48)), loc)
        wr = np.random.default_rng(100 + i)
        for w in synthetic_windows(model, STEP_S * np.arange(1, 61), wr):
            learnt.update(w)
        heavier = RigidBodyModel(g.facility, model.mass_properties, model.M * 1.03, model.K, model.C)
        two = {names[a], names[b]}
        cases = [("two supports x0.5, all axes", faulted(model, [f"{names[a]}:k=0.5", f"{names[b]}:k=0.5"]), two),
                 ("two supports x0.5, z", faulted(model, [f"{names[a]}:kz=0.5", f"{names[b]}:kz=0.5"]), two),
                 ("one support x0.6, all axes", faulted(model, [f"{c}:k=0.6"]), {c}),
                 ("one support x0.7, z", faulted(model, [f"{c}:kz=0.7"]), {c}),
                 ("payload +3 % uniform", heavier, set()), ("healthy", model, set())]
        for label, truth_model, truth in cases:
            d = copy.deepcopy(learnt)
            d.localiser = loc
            out = [d.update(w) for w in synthetic_windows(truth_model, STEP_S * np.arange(61, 73), wr)]
            seen = label == "healthy" or any(x.kind != "none" for x in out)
            if label == "healthy":
                ok = all(x.kind == "none" for x in out)
            elif label.startswith("payload"):
                ok = out[-1].kind == "payload"
            else:
                ok = names_both(out[-1], truth) if len(truth) == 2 else names_one(out[-1], c)
            t = tally.setdefault(label, [0, 0, 0])
            t[0] += 1
            t[1] += seen
            t[2] += ok
    print(f"generated facilities ({n}, kinds {', '.join(KINDS[:min(n, len(KINDS))])}; 1 h after a learnt baseline):")
    for label, (total, seen, ok) in tally.items():
        what = "nothing diagnosed in" if label == "healthy" else f"detected {seen}/{total}, named"
        print(f"  {label}: {what} {ok}/{total}")
    print(f"  {time.perf_counter() - t0:.0f} s")


# -- --calibration: is the stated probability a frequency? ------------------------------------------------------
P_BINS = (0.0, 0.5, 0.7, 0.9, 0.99, 1.0000001)


def _members(d, localiser: Localiser) -> list[list[set[str]]]:
    """The stated hypothesis of a support diagnosis as sets of places per part: the leading fit's parts (each
    with the places the data cannot tell apart) and each alternative of the set ("S13 z", "S01 z + S02 z")."""
    lead = [c for c in d.supports if np.isfinite(c.set_probability)]
    out = [[{f"{n} {c.axis}" for n in (c.name, *c.equivalent)} for c in lead]]
    groups = {f"{g[0].name} {g[0].axis}": {f"{h.name} {h.axis}" for h in g} for g in localiser.groups}
    for alt in lead[0].alternatives if lead else ():
        out.append([groups.get(part, {part}) for part in alt.split(" + ")])
    return out


def hit(d, truth: tuple[str, tuple[str, ...]], localiser: Localiser) -> bool:
    """Whether the stated (leading) hypothesis holds the truth: the kind, and for supports every changed place
    and nothing else (one of the set's hypotheses); bridges by axis."""
    kind, places = truth
    if d.kind != kind:
        return False
    if kind == "support":
        return any(len(parts) == len(places) and all(any(p in part for part in parts) for p in places)
                   for parts in _members(d, localiser))
    if kind == "bridge":
        return bool(d.supports) and d.supports[0].axis == places[0]
    return True


def support_model(model: RigidBodyModel, changes: dict[tuple[str, str], float]) -> RigidBodyModel:
    """The model with the stiffness of (support, axis) scaled by the factor; axis 'xyz' scales all three."""
    out = model
    for (name, axis), factor in changes.items():
        for a in ("x", "y", "z") if axis == "xyz" else (axis,):
            out = scaled_support(out, name, a, factor)
    return out


def calibration_cases(model: RigidBodyModel, localiser: Localiser, rng: np.random.Generator, n: int) -> list:
    """`n` seeded changes of one facility: (label, true model, truth, hours). Truth: (kind, places).

    Drawn as the localiser's prior says changes happen (docs/diagnosis.md, "The probability model"), so that a
    stated p can be checked as a frequency: of every ten, five one-support changes (-10...-50 %) and two of two
    supports (-20...-30 % each; the issue's case), their axes from `Localiser.axis_probability` (the second of a
    pair on the first's axis with probability `same_axis`), one bridge, one payload, one sensor fault."""
    sup = [s.name for s in model.facility.supports if np.all(s.stiffness > 0)]
    bridges = [g[0] for g in localiser.groups if g[0].family == "bridge"]
    group_of = {f"{h.name} {h.axis}": k for k, g in enumerate(localiser.groups) for h in g}
    axes = list(localiser.axis_probability)
    weights = np.array([localiser.axis_probability[a] for a in axes])

    def axis() -> str:
        return str(axes[int(rng.choice(len(axes), p=weights))])

    out = []
    for i in range(n):
        what = i % 10
        hours = float(rng.choice([0.5, 1.0, 2.0, 4.0]))
        if what < 5:  # one support
            name, ax = sup[int(rng.integers(len(sup)))], axis()
            f = 1 - rng.uniform(0.1, 0.5)
            out.append((f"one support {ax} {100 * (f - 1):+.0f} %", support_model(model, {(name, ax): f}),
                        ("support", (f"{name} {ax}",)), hours))
        elif what < 7:  # two supports, moderate; never two places the data cannot split (one group)
            while True:
                a, b = (sup[int(j)] for j in rng.choice(len(sup), 2, replace=False))
                xa = axis()
                xb = xa if rng.random() < localiser.same_axis else axis()
                if group_of.get(f"{a} {xa}") != group_of.get(f"{b} {xb}"):
                    break
            fa, fb = 1 - rng.uniform(0.2, 0.3, 2)
            label = "two supports z -20...-30 %" if xa == xb == "z" else "two supports other axes -20...-30 %"
            out.append((label, support_model(model, {(a, xa): fa, (b, xb): fb}),
                        ("support", (f"{a} {xa}", f"{b} {xb}")), hours))
        elif what == 7:
            h = bridges[int(rng.integers(len(bridges)))]
            frac = rng.uniform(0.1, 0.3)
            bridged_model = RigidBodyModel(model.facility, model.mass_properties, model.M, model.K + frac * h.d_k,
                                           model.C)
            out.append(("bridge 10-30 %", bridged_model, ("bridge", (h.axis,)), min(hours, 0.5)))
        elif what == 8:
            frac = rng.uniform(0.02, 0.05)
            heavier = RigidBodyModel(model.facility, model.mass_properties, model.M * (1 + frac), model.K, model.C)
            out.append(("payload +2...5 %", heavier, ("payload", ("uniform",)), hours))
        else:
            out.append(("sensor fault", model, ("sensor", ()), 0.5))
    return out


class RecordingLocaliser(Localiser):
    """The localiser, keeping the observation and reference of its last `fit_all`: the bench fits the true change
    to the same evidence to see whether any search could have led with it."""

    last: tuple | None = None

    def fit_all(self, obs, ref, *args, **kwargs):  # type: ignore[no-untyped-def]
        self.last = (obs, ref)
        return super().fit_all(obs, ref, *args, **kwargs)


def truth_margin(loc: RecordingLocaliser, places: tuple[str, ...]) -> float:
    """log evidence of the true several-support change, fitted to the evidence of the last localisation, minus
    that of the stated (most probable) hypothesis: below 0 the data with the stated prior prefer the stated one,
    and no search could have led with the truth; above 0 the search missed it. NaN without a localisation."""
    if loc.last is None:
        return float("nan")
    obs, ref = loc.last
    group_of = {f"{h.name} {h.axis}": k for k, g in enumerate(loc.groups) for h in g}
    data = loc.residuals(obs, ref)
    starts = [np.array(x) for x in itertools.product((-0.4, -0.25, -0.1), repeat=len(places))]
    true = loc._fit_parts(data, loc.dof(obs), tuple(group_of[p] for p in places), starts)
    fits = loc.fit_all(obs, ref)
    if true is None or not fits:
        return float("nan")
    return loc.log_evidence(true) - loc.log_evidence(fits[0])


def calibration_facility(index: int, n_cases: int, model_reference: bool, first_seed: int = 700) -> list[dict]:
    """The cases of one facility (the reference one for index 0, else a generated one): a baseline learnt from
    4 h of synthetic windows (or the model itself as reference), then each change for its hours; the last
    window's diagnosis against its truth."""
    if index == 0:
        model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
        label = "reference"
    else:
        g = generate_facility(first_seed + index, KINDS[index % len(KINDS)])
        model = RigidBodyModel.from_facility(g.facility)
        label = f"gen {first_seed + index} {g.kind} ({len(g.facility.supports)} sup)"
    loc = RecordingLocaliser(model)
    sigma = noise_pct(model)
    cfg = (replace(diagnosis_config("model"), model_uncertainty_pct=0.0) if model_reference
           else replace(diagnosis_config("baseline"), baseline=BaselineConfig(min_windows=48)))
    wr = np.random.default_rng(9000 + index + 13 * (first_seed - 700))
    learnt = Diagnoser(model, cfg, loc)
    t_learn = STEP_S * np.arange(1, 1 if model_reference else 49)
    for w in synthetic_windows(model, t_learn, wr, frequency_std_pct=sigma):
        learnt.observe(w)
    rows = []
    for k, (what, truth_model, truth, hours) in enumerate(calibration_cases(model, loc, wr, n_cases)):
        rng = np.random.default_rng(10_000 * index + k + 1_000_000 * (first_seed - 700))
        d = copy.deepcopy(learnt)
        d.localiser = loc
        t = (t_learn[-1] if t_learn.size else 0.0) + STEP_S * np.arange(1, int(hours * 3600 / STEP_S) + 1)
        quality = None
        if truth[0] == "sensor":
            names = [s.name for s in model.facility.sensors]
            bad = names[int(rng.integers(len(names)))]
            quality = DataQuality(channels=tuple(ChannelQuality(n, n != bad, "dead" if n == bad else "")
                                                 for n in names))
        ws = synthetic_windows(truth_model, t, rng, frequency_std_pct=sigma, quality=quality or DataQuality())
        for w in ws[:-1]:
            d.observe(w)
        loc.last = None
        cpu = time.process_time()
        dg = d.update(ws[-1])
        cpu = time.process_time() - cpu
        single_big = (truth[0] == "support" and len(truth[1]) == 2 and dg.kind == "support"
                      and len([c for c in dg.supports if np.isfinite(c.set_probability)]) == 1
                      and dg.supports[0].change_pct < -80)
        rows.append({"facility": label, "case": what, "p": dg.probability, "hit": hit(dg, truth, loc),
                     "kind": dg.kind, "detected": dg.kind != "none", "single_big": single_big,
                     "top_set": hit(dg, truth, loc) or any(
                         truth[0] == "support" and len(truth[1]) == 1 and truth[1][0] in
                         {f"{n} {c.axis}" for n in (c.name, *c.equivalent)} for c in dg.supports[:3]),
                     "message": dg.message, "cpu": cpu, "unlisted": loc.unlisted_probability if loc.last else 0.0,
                     "truth_margin": truth_margin(loc, truth[1]) if truth[0] == "support" and len(truth[1]) == 2
                     else float("nan")})
    return rows


def run_calibration(n_facilities: int, n_cases: int, jobs: int, model_reference: bool,
                    first_seed: int = 700) -> list[dict]:
    """Reliability of the stated probability over seeded cases on the reference and generated facilities."""
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(jobs, 1)) as pool:
        parts = list(pool.map(calibration_facility, range(n_facilities), [n_cases] * n_facilities,
                              [model_reference] * n_facilities, [first_seed] * n_facilities))
    rows = [r for part in parts for r in part]
    ref = "the model (exact, no uncertainty)" if model_reference else "a learnt baseline (4 h)"
    print(f"\ncalibration of the stated probability: {len(rows)} cases on {n_facilities} facilities against {ref}, "
          f"{time.perf_counter() - t0:.0f} s")
    stated = [r for r in rows if np.isfinite(r["p"])]
    print("| stated p of the leading hypothesis | cases | mean stated p | hit rate | hit - p |")
    print("| --- | --- | --- | --- | --- |")
    for lo, hi in itertools.pairwise(P_BINS):
        b = [r for r in stated if lo <= r["p"] < hi]
        if b:
            mp, hr = np.mean([r["p"] for r in b]), np.mean([r["hit"] for r in b])
            print(f"| {lo:.2f}-{min(hi, 1.0):.2f} | {len(b)} | {mp:.3f} | {hr:.3f} | {100 * (hr - mp):+.1f} points |")
    print("| case | cases | detected | top-1 (stated set) right | top-3 holds truth | mean stated p |")
    print("| --- | --- | --- | --- | --- | --- |")
    for case in sorted({r["case"].split(" -")[0].split(" +")[0] for r in rows}):
        b = [r for r in rows if r["case"].split(" -")[0].split(" +")[0] == case]
        ps = [r["p"] for r in b if np.isfinite(r["p"])]
        print(f"| {case} | {len(b)} | {np.mean([r['detected'] for r in b]):.2f} | {np.mean([r['hit'] for r in b]):.2f} "
              f"| {np.mean([r['top_set'] for r in b]):.2f} | {np.mean(ps) if ps else float('nan'):.2f} |")
    for r in rows:
        if not r["hit"] and np.isfinite(r["p"]):
            print(f"  wrong: {r['facility']}, {r['case']}: p={r['p']:.2f} {r['message'][:200]}")
    two = [r for r in rows if r["case"].startswith("two supports")]
    zz = [r for r in two if r["case"].startswith("two supports z")]
    print(f"two supports -20...-30 %: the pair leads in {sum(r['hit'] for r in two)}/{len(two)} (both z: "
          f"{sum(r['hit'] for r in zz)}/{len(zz)}); a single support beyond -80 % leads in "
          f"{sum(r['single_big'] for r in two)}")
    missed = [r for r in two if not r["hit"] and r["detected"]]
    print(f"  of the {len(two) - sum(r['hit'] for r in two)} others: {sum(not r['detected'] for r in two)} not "
          f"detected; "
          f"the true pair, fitted to the same evidence, less probable than the stated hypothesis in "
          f"{sum(r['truth_margin'] <= 0 for r in missed)} (the data with the stated prior prefer it: no search could "
          f"lead with the truth), more probable in {sum(r['truth_margin'] > 0 for r in missed)} (missed by the "
          f"search)")
    high = [r for r in stated if r["p"] >= 0.9]
    if high:
        print(f"stated p >= 0.9: right {np.mean([r['hit'] for r in high]):.3f} of {len(high)}")
    cpu = [r["cpu"] for r in rows]
    print(f"CPU of the diagnosing window (localisation included): median {1e3 * np.median(cpu):.0f} ms, max"
          f" {1e3 * max(r['cpu'] for r in rows):.0f} ms")
    return rows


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


SIM_SEED0 = 100  # simulation seeds used here start past those the GLR inflation was calibrated on (0-70)


def sim_seed(seed: int, healthy_h: float, small_h: float, full: bool) -> dict:
    """One seed of the --sim benchmark (independent of every other: safe to run in parallel): 6 h learning,
    `healthy_h` monitored healthy hours, then each fault continued from the learnt state."""
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    loc = Localiser(model)
    cfg = diagnosis_config("baseline")
    learn_h = 6.0
    scale = float(np.exp(np.random.default_rng(seed).uniform(np.log(0.5), np.log(2.0))))
    base = sim_windows(model, learn_h + (healthy_h if full else 0.0), 10 * seed, scale=scale)
    end = base[-1].end_s
    d0 = Diagnoser(model, cfg, loc)
    healthy, glr = [], [0.0]
    for w in base:
        bad = d0.update(w).level != Level.OK
        if w.end_s > learn_h * 3600:
            healthy.append(bad)
            glr.append(d0.glr)
    faults = [("25", ("S07:kz=0.75",), 2.0)]
    if full:
        faults += [("10", ("S07:kz=0.9",), small_h), ("bridge", ("bridge:at=4.4/0/2.5,kx=9.88e6",), 0.5),
                   ("flip", ("A3:flip",), 1.0), ("dead", ("A3:dead",), 1.0)]
    out: dict = {"seed": seed, "scale": scale, "healthy_bad": int(sum(healthy)), "healthy_n": len(healthy),
                 "glr_limit": d0.glr_limit}
    for key, spec, hours in faults:
        if hours <= 0:
            continue
        d = Diagnoser(model, cfg, loc)
        for w in base:
            d.observe(w)
        after = sim_windows(model, hours, 10 * seed + 1, spec, t0=end, scale=scale)
        out[key] = [((w.end_s - end) / 3600, d.update(w)) for w in after]
    out["healthy_glr_max"] = max(glr)
    return out


def run_sim(seeds: int, full_seeds: int, healthy_h: float, small_h: float, jobs: int) -> None:
    """Benchmark on simulated data through the identification pipeline; seeds in `jobs` processes."""
    t0 = time.perf_counter()
    ids = [SIM_SEED0 + s for s in range(seeds)]
    with ProcessPoolExecutor(max_workers=max(jobs, 1)) as pool:
        futures = [pool.submit(sim_seed, s, healthy_h, small_h, i < full_seeds) for i, s in enumerate(ids)]
        res = []
        for f in futures:
            res.append(f.result())
            r = res[-1]
            print(f"  seed {r['seed']}: excitation x{r['scale']:.2f}, healthy {r['healthy_bad']}/{r['healthy_n']} "
                  f"windows WARN/ERROR, {time.perf_counter() - t0:.0f} s", flush=True)

    def first(rows, pred) -> float:
        return next((t for t, d in rows if pred(d)), np.inf)

    def named(d) -> bool:
        return d.kind == "support" and (d.supports[0].name, d.supports[0].axis) == ("S07", "z")

    table = []
    for key, label, hours in (("25", "S07 kz -25 %", 2.0), ("10", "S07 kz -10 %", small_h)):
        rows = [r[key] for r in res if key in r]
        if not rows:
            continue
        det = np.array([first(x, lambda d: d.level != Level.OK) for x in rows])
        nam = np.array([first(x, named) for x in rows])
        last = [x[-1][1] for x in rows]
        est = [d.supports[0].change_pct for d in last if named(d)] or [np.nan]
        ok = np.isfinite(det)
        line = (f"detected {ok.sum()}/{len(rows)} within {hours:g} h (median {np.median(det):.2f} h, max "
                f"{np.max(det):.2f} h); named top-1 within 2 h {np.sum(nam <= 2)}/{len(rows)} (median "
                f"{np.median(nam):.2f} h), within {hours:g} h {np.sum(np.isfinite(nam))}/{len(rows)}; "
                f"S07 z estimate after {hours:g} h median {np.median(est):+.1f} %")
        print(f"SIM {label}: {line}; last top-1 {[d.supports[0].name if d.supports else d.kind for d in last]}")
        table.append((label, line))
    br = [r["bridge"] for r in res if "bridge" in r]
    if br:
        one = sum(x[0][1].kind == "bridge" and not x[0][1].isolation_ok for x in br)
        line = f"bridge and isolation_ok false in the first window {one}/{len(br)}"
        print(f"SIM bridge +20 % kx at +x end: {line}; first message: {br[0][0][1].message}")
        table.append(("bridge +20 % kx at +x end", line))
    for key in ("flip", "dead"):
        rows = [r[key] for r in res if key in r]
        if rows:
            kinds = sorted({d.kind for x in rows for _, d in x})
            line = f"kinds reported {kinds} over {sum(len(x) for x in rows)} windows"
            print(f"SIM sensor A3 {key}: {line}")
            table.append((f"sensor A3 {key}", line))
    full = [r for r in res if r["healthy_n"]]
    bad, n = sum(r["healthy_bad"] for r in full), sum(r["healthy_n"] for r in full)
    scales = [r["scale"] for r in full]
    line = (f"{bad} of {n} monitored windows WARN/ERROR ({len(full)} seeds x {healthy_h:g} h after 6 h learning, "
            f"excitation x{min(scales, default=np.nan):.2f}-{max(scales, default=np.nan):.2f}); likelihood ratio "
            f"max {max((r['healthy_glr_max'] for r in full), default=np.nan):.1f} (limit {res[0]['glr_limit']:.1f})")
    print(f"SIM healthy: {line}; {time.perf_counter() - t0:.0f} s")
    table.append(("healthy", line))
    print(f"\n| bench_diagnosis --sim ({seeds} seeds, {full_seeds} with the long runs; 20 Hz, 600 s) | figure |")
    print("| --- | --- |")
    for label, text in table:
        print(f"| {label} | {text} |")
    print()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="3 seeds and short fault periods (< 60 s)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default 20, quick 3)")
    ap.add_argument("--sim", action="store_true", help="also run on simulated data through the pipeline (slow)")
    ap.add_argument("--sim-seeds", type=int, default=10, help="seeds for --sim's 25 %% case (default 10)")
    ap.add_argument("--full-seeds", type=int, default=4,
                    help="of those, seeds that also run healthy monitoring, the 10 %% case, bridge and sensor faults")
    ap.add_argument("--healthy-h", type=float, default=24.0, help="monitored healthy hours per full --sim seed")
    ap.add_argument("--small-h", type=float, default=12.0, help="hours of the 10 %% fault per full seed (0: skip)")
    ap.add_argument("--jobs", type=int, default=2, help="processes for --sim (default 2; the seeds are independent)")
    ap.add_argument("--generated", type=int, default=0, metavar="N",
                    help="also run two-support, one-support, payload and healthy cases on N generated facilities")
    ap.add_argument("--calibration", action="store_true",
                    help="only the reliability of the stated probability: seeded changes on the reference and "
                         "generated facilities (synthetic windows), stated p in bins against the hit rate")
    ap.add_argument("--facilities", type=int, default=None,
                    help="facilities for --calibration (default 12, quick 4; the first is the reference)")
    ap.add_argument("--cases", type=int, default=None, help="cases per facility for --calibration (default 27, "
                                                             "quick 16)")
    ap.add_argument("--first-seed", type=int, default=700,
                    help="--calibration's generated facilities are generate_facility(first_seed + i) and its noise "
                         "seeds follow it: another value is a hold-out set (default 700)")
    ap.add_argument("--model-reference", action="store_true",
                    help="--calibration against the model itself instead of a learnt baseline")
    args = ap.parse_args(argv)
    if args.calibration:
        n_fac = args.facilities or (4 if args.quick else 12)
        n_cases = args.cases or (16 if args.quick else 27)
        run_calibration(n_fac, n_cases, args.jobs, args.model_reference, args.first_seed)
        return 0
    seeds = args.seeds or (3 if args.quick else 20)
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    if args.sim:
        run_sim(args.sim_seeds, min(args.full_seeds, args.sim_seeds), args.healthy_h, args.small_h, args.jobs)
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
    # Two supports at once: the documented two-corner example, every axis of S01 and S02 at x0.2.
    corners = faulted(model, ["S01:k=0.2", "S02:k=0.2"])
    res = [run_seed(model, corners, 3000 + s, 2.0 if args.quick else 4.0, sigma, None) for s in range(seeds)]
    both = [names_both(r["last"], {"S01", "S02"}) for r in res]
    print(f"two corner supports S01 + S02 x0.2 (all axes): detected in the first window in "
          f"{np.mean([r['detect_s'] is not None and r['detect_s'] <= STEP_S for r in res]) * 100:.0f} % of seeds, "
          f"named as both at the end in {np.mean(both) * 100:.0f} %; last: {res[0]['last'].message}")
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
    if args.generated:
        run_generated(args.generated)
    print(f"total {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
