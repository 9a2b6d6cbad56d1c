"""Breadth benchmark: identification and grading on healthy generated facilities (core/sim/generator.py).

Facility seeds 1000, 1001, ... (classes drawn from the seed: random, heavy damping, close pairs, three sensors,
rotated sensors), each simulated with its own rate, excitation and noise for a few simulation seeds; records cut
into windows (50 % overlap) identified by `ModalPipeline` and graded by assessment + diagnosis as `analyze`
grades a recording. Prints issue 14's done-when figures: modes found where the Au law says they are resolvable
and overall, frequency errors against max(0.5 %, 2x Au) (2 % above 10 % damping), MAC of well-separated
modes, and ERROR / interlock / diagnosis / WARN windows on these healthy blocks; and the same figures for an
ideal analyst (the same SSI poles picked by the truth), so the gap to it is one number; with --second also the
ideal analyst on pLSCF poles (core/oma/plscf.py, the other estimator family) of the same windows. Issue 22's
figures (per family): at damping > 10 % each mode's frequency RMS against its own max(0.5 %, 2x Au), the MAC
with the true complex shape, damping bias / RMS / interval coverage; pair members' shape MAC >= 0.95 share where
the Au law resolves them, "not separable" reports where it does not, and swapped shapes.

    nice -n 10 .venv/bin/python benchmarks/bench_breadth.py --jobs 2           # 30 facilities x 2 seeds x 1800 s
    .venv/bin/python benchmarks/bench_breadth.py --quick                       # 8 x 1 (< 2 min)
    .venv/bin/python benchmarks/bench_breadth.py --duration 200 --window 60    # short windows on short records
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from generated_runs import cases_for, report, run_cases

from isolation_monitor.core.sim.generator import KINDS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8 facilities x 1 seed (< 2 min)")
    ap.add_argument("--facilities", type=int, default=None, help="number of generated facilities (default 30)")
    ap.add_argument("--seeds", type=int, default=None, help="simulation seeds per facility (default 2)")
    ap.add_argument("--duration", type=float, default=None,
                    help="record length per case, s (default 1800: 5 windows; --quick 600)")
    ap.add_argument("--window", type=float, default=600.0, help="analysis window, s (default 600)")
    ap.add_argument("--kinds", default=None,
                    help="comma-separated generator classes to cycle through (e.g. nonproportional,near_pair; "
                         "'all': every class); default: drawn from the seed")
    ap.add_argument("--second", action="store_true",
                    help="also run the ideal analyst on pLSCF poles of the same windows (the second estimator "
                         "family): where both families' ideal analysts miss a target, one window's data cannot meet it")
    ap.add_argument("--no-ideal", action="store_true", help="skip the ideal-analyst reference")
    ap.add_argument("--dump", default=None, help="write every (window, mode) row of ours and the ideal analysts "
                    "to this JSON file")
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 1)), help="worker processes")
    args = ap.parse_args()
    n_fac = args.facilities or (8 if args.quick else 30)
    n_seeds = args.seeds or (1 if args.quick else 2)
    duration = args.duration or (600.0 if args.quick else 1800.0)
    kinds = None if args.kinds is None else KINDS if args.kinds == "all" else tuple(args.kinds.split(","))
    cases = cases_for(n_fac, n_seeds, duration, args.window, pyoma=False, grade=True, kinds=kinds,
                      ideal=not args.no_ideal, second=args.second)
    results = run_cases(cases, args.jobs)
    windows = sum(len(res.windows) for res in results)
    print(f"\n{n_fac} generated healthy facilities x {n_seeds} seeds, {duration:g} s records, "
          f"{args.window:g} s windows (50 % overlap): {windows} windows")
    for line in report(results):
        print(line)
    if args.dump:
        with open(args.dump, "w") as fh:
            json.dump({who: [asdict(r) for res in results for r in getattr(res, who)]
                       for who in ("ours", "ideal", "ideal_plscf")}, fh)


if __name__ == "__main__":
    main()
