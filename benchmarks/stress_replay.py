"""The replay-vs-analyze DDS test run again and again while other processes keep the CPUs busy (issue 12).

Each run is a fresh pytest process of test/test_bags_ros.py's replay test (a bag replayed over DDS into the live
modal_identifier must give the windows `analyze` gives); `--busy` plain Python loops run meanwhile, as other
work on a shared machine would. Prints each run's result and the count passed; exit status 1 if any failed.

    python benchmarks/stress_replay.py              # 20 runs, 2 busy processes
    python benchmarks/stress_replay.py --quick      # 3 runs
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TEST = "test/test_bags_ros.py::test_replay_into_the_live_identifier_gives_the_modes_analyze_gives"


def busy(parent: int) -> None:
    """Keep one CPU busy until terminated or the parent is gone."""
    x, n = 0, 0
    while True:
        x = (x * 1103515245 + 12345) % 2147483648
        n += 1
        if n % 1_000_000 == 0 and os.getppid() != parent:
            return


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="runs of the test (default 20)")
    parser.add_argument("--busy", type=int, default=2, help="busy processes meanwhile (default 2)")
    parser.add_argument("--quick", action="store_true", help="3 runs")
    parser.add_argument("--logs", type=Path, help="folder for the output of failed runs")
    args = parser.parse_args(argv)
    runs = 3 if args.quick else args.runs
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # the finally below stops the busy processes
    load = [mp.get_context("spawn").Process(target=busy, args=(os.getpid(),), daemon=True)
            for _ in range(args.busy)]
    for p in load:
        p.start()
    passed, times = 0, []
    try:
        for k in range(runs):
            env = {**os.environ, "ROS_DOMAIN_ID": str(150 + k % 50), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
            t0 = time.monotonic()
            proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", TEST], cwd=ROOT,
                                  env=env, capture_output=True, text=True, timeout=600)
            times.append(time.monotonic() - t0)
            ok = proc.returncode == 0
            passed += ok
            tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr[-200:]
            if not ok and args.logs is not None:
                args.logs.mkdir(parents=True, exist_ok=True)
                (args.logs / f"run{k + 1}.log").write_text(proc.stdout + proc.stderr, encoding="utf-8")
            print(f"run {k + 1:2d}/{runs}: {'pass' if ok else 'FAIL'} ({times[-1]:.0f} s) {'' if ok else tail}",
                  flush=True)
    finally:
        for p in load:
            p.terminate()
            p.join()
    times.sort()
    print(f"passed {passed}/{runs} with {args.busy} busy processes; median run {times[len(times) // 2]:.0f} s, "
          f"load average {os.getloadavg()[0]:.1f}")
    return 0 if passed == runs else 1


if __name__ == "__main__":
    sys.exit(main())
