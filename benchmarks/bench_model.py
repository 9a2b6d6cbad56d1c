"""Model benchmark: accuracy against the seed paper's Table 1 and the cost of each model operation.

Prints the reference facility's frequencies beside Table 1 (test and math columns, % differences) and median
wall times of loading, assembling, the eigen-solutions, a 1000-point FRF and the stiffness sensitivities.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from isolation_monitor.core.model.paper import TABLE1, percent_difference
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.io.config import default_facility_path, load_facility


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats (runs in a few seconds)")
    args = parser.parse_args()
    repeats = 5 if args.quick else 50

    path = default_facility_path()
    facility = load_facility(path)
    model = RigidBodyModel.from_facility(facility)
    undamped = model.undamped_modes()
    print("reference facility vs seed paper Table 1 (ours: undamped, Eq. 14)")
    print("mode  test Hz     math Hz  ours Hz   ours-math  ours-test  label")
    worst = 0.0
    for p, m in zip(TABLE1, undamped, strict=True):
        d_math = percent_difference(m.frequency_hz, p.math_hz)
        d_test = percent_difference(m.frequency_hz, p.test_mid_hz)
        worst = max(worst, abs(d_math))
        lo, hi = p.test_hz
        test = f"{lo:.2f}" if lo == hi else f"{lo:.2f}-{hi:.2f}"
        print(f"{p.number:4d}  {test:>9}  {p.math_hz:6.3f}  {m.frequency_hz:7.4f}  {d_math:+8.2f}%  {d_test:+8.2f}%  "
              f"{m.label}")
    print(f"largest |ours - math|: {worst:.2f} % (target < 3 %)")

    grid = np.linspace(0.1, 20.0, 1000)
    point = np.array([0.0, 3.25, 4.0])
    timings = {
        "load + validate facility file": lambda: load_facility(path),
        "assemble M, K, C": lambda: RigidBodyModel.from_facility(facility, check=False),
        "undamped modes (Eq. 14)": model.undamped_modes,
        "damped modes (state space)": model.damped_modes,
        "ground transmissibility, 1000 f": lambda: model.ground_transmissibility(grid, point),
        "stiffness sensitivities (6x20x3)": model.stiffness_sensitivities,
    }
    print(f"\nmedian wall time of {repeats} runs")
    for name, fn in timings.items():
        print(f"  {name:<34} {1e3 * median_seconds(fn, repeats):8.3f} ms")


if __name__ == "__main__":
    main()
