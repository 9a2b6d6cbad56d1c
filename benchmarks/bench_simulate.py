"""Simulation speed: simulated seconds per wall-clock second for the reference facility (4 triaxial sensors).

Cases: 200 Hz ambient (data only), 200 Hz ambient with faults, 200 Hz shaker sweep to 2000 Hz (internal rate
8 kHz), 200 Hz written to an MCAP bag and to sqlite3, and the 25 Hz bundled-bag setting. Medians of several
runs; target ≥ 200x real time for the 200 Hz simulation.

    .venv/bin/python benchmarks/bench_simulate.py [--quick]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.excitation import Excitation, Shaker
from isolation_monitor.core.sim.faults import parse_faults
from isolation_monitor.core.sim.simulate import SensorNoise, Simulator
from isolation_monitor.io.bagwrite import write_simulation
from isolation_monitor.io.config import default_facility_path, load_facility

TARGET = 200.0


def _timed(fn, duration: float) -> tuple[float, float]:
    """(simulated s per wall s, per CPU s of this process): the CPU figure is steadier on a shared machine."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return duration / (time.perf_counter() - w0), duration / max(time.process_time() - c0, 1e-9)


def _data_only(make, duration: float) -> tuple[float, float]:
    sim = make()

    def run() -> None:
        for _ in sim.chunks(duration, 10.0):
            pass

    return _timed(run, duration)


def _to_bag(make, duration: float, storage: str) -> tuple[float, float]:
    tmp = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    try:
        sim = make()
        return _timed(lambda: write_simulation(sim, tmp / "bag", duration, storage=storage), duration)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="short runs (< 60 s in all)")
    args = parser.parse_args()
    runs = 3 if args.quick else 5
    dur = 120.0 if args.quick else 600.0
    bag_dur = 60.0 if args.quick else 300.0

    facility = load_facility(default_facility_path())
    model = RigidBodyModel.from_facility(facility)
    faults = parse_faults(["S07:kz=0.6", "A1:nan=0.01,burst=0.5", "A2:jitter=0.002", "A3:dropout=0.05",
                           "A4:gain=0.9"], facility)
    sweep = Excitation(shaker=Shaker(kind="sweep", amplitude_n=2000.0))
    cases = [
        ("ambient 200 Hz, data only", lambda: _data_only(lambda: Simulator(model, 200.0), dur)),
        ("ambient 200 Hz + 5 faults", lambda: _data_only(lambda: Simulator(model, 200.0, faults=faults), dur)),
        ("sweep 5-2000 Hz, 200 Hz out (8 kHz)",
         lambda: _data_only(lambda: Simulator(model, 200.0, excitation=sweep), dur / 4)),
        ("ambient 25 Hz, data only", lambda: _data_only(lambda: Simulator(model, 25.0), dur)),
        ("ambient 200 Hz -> MCAP bag", lambda: _to_bag(lambda: Simulator(model, 200.0), bag_dur, "mcap")),
        ("ambient 200 Hz -> sqlite3 bag", lambda: _to_bag(lambda: Simulator(model, 200.0), bag_dur, "sqlite3")),
        ("ambient 25 Hz, quantised -> MCAP (bundled bags)",
         lambda: _to_bag(lambda: Simulator(model, 25.0, noise=SensorNoise(resolution=2.0**-19)), 4 * bag_dur,
                         "mcap")),
    ]
    print(f"reference facility, {len(facility.sensors)} triaxial sensors; median of {runs} runs; "
          f"x = simulated s per wall s and per CPU s (target >= {TARGET:.0f}x at 200 Hz)")
    print(f"  {'case':48s} {'wall':>8s} {'(min-max)':>13s} {'CPU':>8s}")
    for name, fn in cases:
        results = [fn() for _ in range(runs)]
        wall = [r[0] for r in results]
        cpu = statistics.median(r[1] for r in results)
        print(f"  {name:48s} {statistics.median(wall):7.0f}x {min(wall):6.0f}-{max(wall):.0f}x {cpu:7.0f}x")


if __name__ == "__main__":
    main()
