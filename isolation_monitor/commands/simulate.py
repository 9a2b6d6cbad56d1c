"""isolation-monitor simulate: a simulated accelerometer recording (rosbag2) of a facility, with known truth."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..core.sim import faults as faults_module

HELP = "simulate the block's accelerometers into a rosbag2 bag (known modes, optional faults)"

DESCRIPTION = f"""\
Simulate the facility's accelerometers (exact integration of the 6-DOF model, paper Eq. 11) under ambient
ground motion and loads (default mix excites all six modes, block rms ~5e-4 m/s²), optionally a shaker, and
write a rosbag2 recording: sensor_msgs/Imu on each sensor's topic (and on each floor sensor's, when the
facility has floor_sensors; with a foundation the floor responds to the forces the springs transmit), plus the
ground truth (modes after faults, fault list, settings) as JSON on /isolation_monitor/sim_truth and in
BAG.truth.json beside the bag.

Faults (--fault, repeatable, combinable):
{faults_module.__doc__.split(chr(10), 2)[2]}
Examples:
  isolation-monitor simulate --duration 1200 --out healthy
  isolation-monitor simulate --duration 1200 --rate 25 --fault S07:kz=0.6 --out degraded
  isolation-monitor simulate --duration 600 --fault A3:dropout=0.05,burst=1 --fault A2:gain=0.8,axis=z --out f
  isolation-monitor simulate config/facilities/spacecraft_shaker_350t_floor.yaml --duration 600 --shaker random \\
      --shaker-force 5000 --shaker-start 330 --out shaker_test
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("facility", nargs="?", help="facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--duration", type=float, required=True, metavar="S", help="simulated time, seconds")
    parser.add_argument("--out", required=True, metavar="BAG",
                        help="output: a rosbag2 directory, or a single NAME.mcap / NAME.db3 file (must not exist)")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                        help="sample rate of the sensors, Hz (default 200; decimated via the anti-alias filter)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault, e.g. S07:kz=0.6 or A3:dead (see above); repeatable")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default=None,
                        help="bag storage (default: from the --out suffix, else mcap; mcap is zstd-compressed)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing bag at --out")
    parser.add_argument("--noise", type=float, default=1.0, metavar="UG",
                        help="sensor noise density, µg/√Hz (default 1)")
    parser.add_argument("--resolution", type=float, default=0.0, metavar="M_S2",
                        help="ADC resolution, m/s² per count (default 0: no quantisation)")
    parser.add_argument("--ambient-scale", type=float, default=1.0, metavar="X",
                        help="scale the default ground motion and ambient loads (default 1)")
    parser.add_argument("--shaker", choices=("off", "random", "sweep", "sine"), default="off",
                        help="shaker excitation at the shaker's position, vertical (default off)")
    parser.add_argument("--shaker-force", type=float, default=1000.0, metavar="N",
                        help="sine/sweep amplitude in N, or random ASD in N/√Hz (default 1000)")
    parser.add_argument("--shaker-frequency", type=float, default=10.0, metavar="HZ",
                        help="fixed-sine frequency, Hz (sweeps run 5 -> 2000 Hz at 2 oct/min)")
    parser.add_argument("--shaker-start", type=float, default=None, metavar="S",
                        help="switch the shaker on at this time, s (default: running all along)")
    parser.add_argument("--shaker-stop", type=float, default=None, metavar="S",
                        help="switch the shaker off at this time, s (default: never). The bag records "
                             "/shaker/running and /shaker/phase when the shaker is used")
    parser.add_argument("--start-time", type=float, default=None, metavar="EPOCH_S",
                        help="header stamp of the first sample, Unix seconds (default 2026-01-01T00:00:00Z)")
    parser.add_argument("--chunk", type=float, default=10.0, metavar="S", help="simulation chunk, s (default 10)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _positive(value: float, what: str) -> None:
    from ..core.errors import ConfigError

    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{what} must be a positive number, got {value!r}")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..core import limits
    from ..core.errors import ConfigError
    from ..core.model.rigid_body import RigidBodyModel
    from ..core.sim.excitation import AmbientLoad, Excitation, GroundMotion, Shaker
    from ..core.sim.faults import parse_faults
    from ..core.sim.simulate import MICRO_G, SensorNoise, Simulator
    from ..io.bagwrite import DEFAULT_START_NS, FILE_SUFFIXES, write_simulation
    from ..io.config import default_facility_path, load_facility

    _positive(args.duration, "--duration")
    _positive(args.rate, "--rate")
    limits.DURATION_S.check(args.duration, "--duration")
    limits.RATE_HZ.check(args.rate, "--rate")
    _positive(args.chunk, "--chunk")
    if not (math.isfinite(args.ambient_scale) and args.ambient_scale >= 0):
        raise ConfigError(f"--ambient-scale must be >= 0, got {args.ambient_scale!r}")
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise ConfigError(f"--noise must be >= 0 µg/√Hz, got {args.noise!r}")
    facility = load_facility(args.facility or default_facility_path())
    faults = parse_faults(args.fault, facility)
    model = RigidBodyModel.from_facility(facility)
    g0, a0 = GroundMotion(), AmbientLoad()
    sc = args.ambient_scale
    shaker = Shaker()
    if args.shaker != "off":
        _positive(args.shaker_force, "--shaker-force")
        _positive(args.shaker_frequency, "--shaker-frequency")
        shaker = Shaker(kind=args.shaker, amplitude_n=args.shaker_force, force_asd=args.shaker_force,
                        frequency_hz=args.shaker_frequency, start_s=args.shaker_start, stop_s=args.shaker_stop)
    excitation = Excitation(
        ground=GroundMotion(asd=tuple(sc * x for x in g0.asd), band_hz=g0.band_hz),
        ambient=AmbientLoad(force_asd=tuple(sc * x for x in a0.force_asd),
                            torque_asd=tuple(sc * x for x in a0.torque_asd), band_hz=a0.band_hz),
        shaker=shaker)
    noise = SensorNoise(asd=args.noise * MICRO_G, resolution=args.resolution)
    sim = Simulator(model, args.rate, excitation=excitation, noise=noise, seed=args.seed, faults=faults)
    storage = args.storage or FILE_SUFFIXES.get(Path(args.out).suffix, "mcap")
    start_ns = DEFAULT_START_NS if args.start_time is None else round(args.start_time * 1e9)
    if start_ns < 0:
        raise ConfigError(f"--start-time must not be before 1970, got {args.start_time!r}")
    with tqdm(total=args.duration, unit="s", desc="simulating", disable=args.quiet,
              bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]") as bar:
        doc = write_simulation(sim, args.out, args.duration, storage=storage, chunk_s=args.chunk,
                               start_ns=start_ns, force=args.force, progress=bar.update)
    floor = f" + {len(facility.floor_sensors)} floor sensors" if facility.floor_sensors else ""
    print(f"wrote {args.out}: {len(facility.sensors)} sensors{floor} x {round(args.duration * args.rate)} samples "
          f"at {args.rate:g} Hz ({storage})")
    for m in doc["truth_modes"]:
        print(f"  mode {m['index']}: {m['frequency_hz']:.4f} Hz  zeta {100 * m['damping_ratio']:.2f} %  "
              f"{m['label']}")
    return 0
