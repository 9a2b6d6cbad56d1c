"""isolation-monitor demo: the main job on the bundled defaults (what `make demo` runs).

Prints the reference facility's model against the paper's Table 1, then analyses the bundled healthy and
degraded recordings, and a shaker test recorded with floor accelerometers (measured isolation), with the same
pipeline the live nodes run, writing JSON and an HTML report for each.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "model the bundled reference facility and analyse its bundled recordings (writes reports to --out)"

# (bag, what it shows, facility file, extra analyze arguments)
BAGS = (("healthy_baseline.mcap", "a healthy 20-minute baseline", "spacecraft_shaker_350t.yaml", ()),
        ("degraded_S07.mcap", "the same facility with spring system S07 softened", "spacecraft_shaker_350t.yaml", ()),
        ("shaker_run", "a 10-minute shaker test with floor accelerometers (measured isolation)",
         "spacecraft_shaker_350t_floor.yaml", ("--window", "300")))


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
    for bag_name, what, facility_file, extra in BAGS:
        bag = share_dir() / "bags" / bag_name
        name = Path(bag_name).stem
        print(f"\n== analyze {bag.name}: {what} ==")
        parser = argparse.ArgumentParser(prog="isolation-monitor analyze")
        analyze.add_arguments(parser)
        facility_path = str(default_facility_path().with_name(facility_file))
        argv = [str(bag), "--facility", facility_path, "--quiet", *extra,
                "--json", str(out / f"{name}.json"), "--report", str(out / name)]
        rc = analyze.run(parser.parse_args(argv))
        if rc != 0:
            return rc
        print(f"   results: {out / name}.json, report: {out / name / 'index.html'}")
    return 0
