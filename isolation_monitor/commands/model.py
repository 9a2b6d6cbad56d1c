"""isolation-monitor model: mass properties and the 6 predicted rigid-body modes of a facility."""

from __future__ import annotations

import argparse
import json
from typing import Any

HELP = "print a facility's mass properties and its 6 predicted rigid-body modes"
DESCRIPTION = """\
Print the mass, centre of gravity and inertia tensor (about the CG) of a facility file, and its 6 rigid-body
modes: undamped frequency (paper Eq. 14), natural frequency and damping ratio of the damped system (Eq. 11),
a label from the dominant kinetic energy (e.g. 'pitch+surge') and that energy share. The highest mode is
checked against requirements.max_frequency_hz, and the predicted force transmissibility into the foundation
(dB, worst direction over requirements.test_band_hz) against requirements.transmissibility_db; floor sensors and
a foundation, where the facility has them, are listed. For the bundled reference facility (name:
spacecraft-shaker-350t) the paper's Table 1 (test and math-model columns) is printed beside ours.

Units: kg, m, kg·m², Hz; damping ratios in % in the table and as ratios in --json.
--json prints {"mass_kg", "cg_m", "inertia_kgm2", "modes": [{"index", "frequency_hz", "damping_ratio",
"label", "shape", ...}], ...}: modes sorted by frequency, shape = (u, v, w, θx, θy, θz) about the CG (m, rad),
mass-normalised.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("facility", nargs="?",
                        help="facility YAML file (default: the bundled reference, the paper's 350 t shaker block)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")


def _summary(model: Any) -> dict[str, Any]:
    """Everything both outputs show, as plain Python values."""
    from ..core.modal import pair_modes
    from ..core.model.paper import REFERENCE_FACILITY_NAME, TABLE1, percent_difference
    from ..core.monitor.effectiveness import predicted_isolation

    facility = model.facility
    mp = model.mass_properties
    undamped = model.undamped_modes()
    damped = model.damped_modes()
    pairs = pair_modes([m.frequency_hz for m in undamped], [m.shape for m in undamped],
                       [m.frequency_hz for m in damped], [m.shape for m in damped], weight=model.M)
    partner = {p.identified: p.reference for p in pairs}
    modes = []
    for k, m in enumerate(damped):
        d = m.to_dict()
        d["damped_frequency_hz"] = m.damped_frequency_hz
        j = partner.get(k)
        d["undamped_frequency_hz"] = undamped[j].frequency_hz if j is not None else None
        modes.append(d)
    ok, top = model.frequency_limit_ok()
    out: dict[str, Any] = {
        "mass_kg": mp.mass, "cg_m": mp.cg.tolist(), "inertia_kgm2": mp.inertia.tolist(), "modes": modes,
        "facility": facility.name, "source": facility.source,
        "frequency_limit": {"max_frequency_hz": facility.requirements.max_frequency_hz,
                            "highest_mode_hz": top, "ok": ok},
        "predicted_isolation": predicted_isolation(model).to_dict(),
        "floor_sensors": [f.name for f in facility.floor_sensors],
        "foundation": None if facility.foundation is None else {
            "mass_kg": facility.foundation.mass,
            "natural_frequency_hz": facility.foundation.natural_frequency_hz.tolist(),
            "damping_ratio": facility.foundation.damping_ratio.tolist()},
    }
    if facility.name == REFERENCE_FACILITY_NAME:
        out["paper_table1"] = [
            {"mode": p.number, "paper_shape": p.shape, "test_hz": list(p.test_hz), "math_hz": p.math_hz,
             "ours_hz": u.frequency_hz, "ours_label": u.label,
             "ours_vs_math_pct": percent_difference(u.frequency_hz, p.math_hz),
             "ours_vs_test_pct": percent_difference(u.frequency_hz, p.test_mid_hz)}
            for p, u in zip(TABLE1, undamped, strict=True)]
    return out


def _print_tables(s: dict[str, Any], n_parts: tuple[int, int, int]) -> None:
    bodies, supports, sensors = n_parts
    print(f"facility {s['facility']}  ({s['source']})")
    print(f"  {bodies} bodies, {supports} supports, {sensors} sensors"
          + (f", floor sensors {', '.join(s['floor_sensors'])}" if s["floor_sensors"] else ""))
    if s["foundation"] is not None:
        fnd = s["foundation"]
        print(f"  foundation {fnd['mass_kg'] / 1000:.0f} t, natural frequency x/y/z "
              + "/".join(f"{f:.1f}" for f in fnd["natural_frequency_hz"]) + " Hz, damping ratio "
              + "/".join(f"{z:.2f}" for z in fnd["damping_ratio"]))
    print(f"  mass     {s['mass_kg']:.1f} kg")
    print("  CG       [" + ", ".join(f"{x:.4f}" for x in s["cg_m"]) + "] m (facility frame)")
    print("  inertia about the CG, facility axes (kg·m²):")
    for row in s["inertia_kgm2"]:
        print("    " + "  ".join(f"{x:12.5g}" for x in row))
    print()
    print("mode  f undamped  f natural  zeta    label               dominant energy")
    print("      Eq.14 (Hz) Eq.11 (Hz)  (%)")
    names = ("u", "v", "w", "θx", "θy", "θz")
    for m in s["modes"]:
        e = m["energy"]
        k = max(range(6), key=lambda i: e[i])
        fu = m["undamped_frequency_hz"]
        fu_text = f"{fu:10.4f}" if fu is not None else "         -"
        print(f"{m['index']:4d}  {fu_text}  {m['frequency_hz']:8.4f}  {100 * m['damping_ratio']:5.2f}   "
              f"{m['label']:<18}  {100 * e[k]:5.1f} % {names[k]}")
    lim = s["frequency_limit"]
    verdict = "OK" if lim["ok"] else "NOT MET"
    print(f"\nhighest mode {lim['highest_mode_hz']:.4f} Hz vs requirements.max_frequency_hz "
          f"{lim['max_frequency_hz']:g} Hz: {verdict}")
    iso = s["predicted_isolation"]
    above = "" if iso["meets_requirement"] or iso["met_above_hz"] is None else \
        f" (met above {iso['met_above_hz']:g} Hz)"
    print(f"force transmissibility into the foundation over {iso['band_hz'][0]:g}-{iso['band_hz'][1]:g} Hz: worst "
          f"{iso['worst_db']:.1f} dB at {iso['worst_frequency_hz']:g} Hz vs requirements.transmissibility_db "
          f"{iso['requirement_db']:g} dB: {'OK' if iso['meets_requirement'] else 'NOT MET'}{above}")
    print("  (a force ratio from the model; the requirement is a level on the floor 1 m from the block, measured "
          "by analyze where the facility has floor_sensors)")
    if "paper_table1" in s:
        print("\nseed paper, Table 1 (reference facility reconstructed from the paper's text):")
        print("mode  paper shape    test (Hz)   math (Hz)  ours (Hz)  ours-math  ours-test  our label")
        for r in s["paper_table1"]:
            lo, hi = r["test_hz"]
            test = f"{lo:.2f}" if lo == hi else f"{lo:.2f}-{hi:.2f}"
            print(f"{r['mode']:4d}  {r['paper_shape']:<13}  {test:>9}   {r['math_hz']:9.3f}  {r['ours_hz']:9.4f}  "
                  f"{r['ours_vs_math_pct']:+8.2f}%  {r['ours_vs_test_pct']:+8.2f}%  {r['ours_label']}")


def run(args: argparse.Namespace) -> int:
    from ..core.model.rigid_body import RigidBodyModel
    from ..io.config import default_facility_path, load_facility

    facility = load_facility(args.facility or default_facility_path())
    model = RigidBodyModel.from_facility(facility)
    summary = _summary(model)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_tables(summary, (len(facility.bodies), len(facility.supports), len(facility.sensors)))
    return 0
