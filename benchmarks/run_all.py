"""Run every benchmarks/bench_*.py one after another and print their figures (quick mode by default).

`make bench` runs this; `--full` passes no --quick, so each benchmark runs at its documented full size.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--full", action="store_true", help="full-size runs (slow) instead of --quick")
    parser.add_argument("names", nargs="*", help="only these benchmarks, e.g. simulate identify")
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parent
    scripts = sorted(here.glob("bench_*.py"))
    if args.names:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in args.names]
    failed = []
    for script in scripts:
        cmd = [sys.executable, str(script)] + ([] if args.full else ["--quick"])
        print(f"\n=== {script.name} {'(full)' if args.full else '(quick)'} ===", flush=True)
        start = time.perf_counter()
        rc = subprocess.call(cmd, cwd=here.parent)
        print(f"--- {script.name}: exit {rc}, {time.perf_counter() - start:.1f} s wall", flush=True)
        if rc != 0:
            failed.append(script.name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
