"""isolation-monitor demo: the main job on the bundled defaults (what `make demo` runs).

Prints the reference facility's model against the paper's Table 1, then analyses the bundled healthy and
degraded recordings with the same pipeline the live nodes run, writing JSON and an HTML report for each.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "model the bundled reference facility and analyse its bundled recordings (writes reports to --out)"

BAGS = (("healthy_baseline", "a healthy 20-minute baseline"),
        ("degraded_S07", "the same facility with spring system S07 softened"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="where the JSON results and HTML reports go (default: out/demo)")


def run(args: argparse.Namespace) -> int:
    from ..io.config import default_facility_path, share_dir
    from . import analyze, model

    facility = str(default_facility_path())
    print("== the rigid-body model of the reference facility ==")
    model.run(argparse.Namespace(facility=facility, json=False))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, what in BAGS:
        bag = share_dir() / "bags" / f"{name}.mcap"
        print(f"\n== analyze {bag.name}: {what} ==")
        parser = argparse.ArgumentParser(prog="isolation-monitor analyze")
        analyze.add_arguments(parser)
        rc = analyze.run(parser.parse_args([str(bag), "--facility", facility, "--quiet",
                                            "--json", str(out / f"{name}.json"), "--report", str(out / name)]))
        if rc != 0:
            return rc
        print(f"   results: {out / name}.json, report: {out / name / 'index.html'}")
    return 0
