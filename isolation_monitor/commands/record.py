"""isolation-monitor record: write a facility's sensor topics to MCAP in closed segments (no `ros2 bag` needed)."""

from __future__ import annotations

import argparse

HELP = "record the facility's sensor topics to MCAP, in segments closed every N minutes"
DESCRIPTION = """Record the facility's accelerometer topics (sensor_msgs/Imu, raw CDR, no re-serialisation) into
OUT/OUT_0000/, OUT/OUT_0001/, ... Each segment is a complete rosbag2 MCAP bag closed after --segment-minutes, so a
crash or power cut loses at most the open segment (it has no metadata.yaml). Ctrl-C or SIGTERM closes it cleanly.
Analyse the whole recording with: isolation-monitor analyze OUT --facility FACILITY"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", help="output folder (created); segments are written inside it")
    parser.add_argument("--facility", help="facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--segment-minutes", type=float, default=10.0, metavar="MIN",
                        help="close the open segment after this many minutes (default 10)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--reliable", action="store_true",
                        help="subscribe RELIABLE (default BEST_EFFORT, which also receives reliable publishers)")
    parser.add_argument("--extra", action="store_true",
                        help="also record /shaker/running, /shaker/phase and /isolation_monitor/sim_truth")


def run(args: argparse.Namespace) -> int:
    from ..core.errors import ConfigError
    from ..io.config import default_facility_path, load_facility
    from ..ros.record import KNOWN_TOPICS, run_recorder
    from ..topics import absolute

    if args.segment_minutes <= 0:
        raise ConfigError(f"--segment-minutes must be positive, got {args.segment_minutes}")
    facility = load_facility(args.facility or default_facility_path())
    # floor sensors too, if any; bags store absolute names (a relative facility topic is the root namespace's)
    topics = {absolute(s.topic): "sensor_msgs/msg/Imu" for s in facility.all_sensors}
    if args.extra:
        topics.update(KNOWN_TOPICS)
    run_recorder(args.out, topics, segment_s=args.segment_minutes * 60.0, reliable=args.reliable,
                 duration_s=args.duration)
    return 0
