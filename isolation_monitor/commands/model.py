"""isolation-monitor model: mass properties and the 6 predicted modes of a facility."""

from __future__ import annotations

import argparse
import json

HELP = "print a facility's mass properties and its 6 predicted rigid-body modes"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("facility", nargs="?", help="facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    from ..core.model import RigidBodyModel
    from ..io.config import default_facility_path, load_facility

    facility = load_facility(args.facility or default_facility_path())
    model = RigidBodyModel.from_facility(facility)
    mp = model.mass_properties
    modes = model.damped_modes()
    if args.json:
        print(json.dumps({
            "mass_kg": mp.mass, "cg_m": mp.cg.tolist(), "inertia_kgm2": mp.inertia.tolist(),
            "modes": [{"index": m.index, "frequency_hz": m.frequency_hz, "damping_ratio": m.damping_ratio,
                       "label": m.label, "shape": m.shape.tolist()} for m in modes],
        }, indent=2))
        return 0
    print(f"facility {facility.name}: mass {mp.mass:.0f} kg, CG {mp.cg.round(3).tolist()} m")
    for m in modes:
        print(f"  mode {m.index}: {m.frequency_hz:7.4f} Hz  zeta {m.damping_ratio * 100:5.2f} %  {m.label}")
    return 0
