"""isolation-monitor replay: publish a recording with its original timing (no `ros2 bag` needed)."""

from __future__ import annotations

import argparse

HELP = "publish a bag with its original timing (raw CDR) and optionally /clock, so live nodes process it"
DESCRIPTION = """Publish every message of a rosbag2 recording (MCAP or sqlite3, a bag directory, a single file, or a
folder of recorded segments) at its bag time divided by --rate, as raw CDR without re-serialisation.
With --clock, /clock carries the bag time, so nodes started with use_sim_time:=true run on the recording's clock."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory, .mcap/.db3 file, or folder of segments")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1: real time)")
    parser.add_argument("--clock", action="store_true", help="publish /clock (rosgraph_msgs/Clock) at bag time")
    parser.add_argument("--clock-hz", type=float, default=100.0, help="/clock messages per bag second (default 100)")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics (default: all)")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    parser.add_argument("--wait", type=float, default=2.0, metavar="S",
                        help="wait up to S seconds for subscribers on every topic before starting (default 2)")


def run(args: argparse.Namespace) -> int:
    from ..core.errors import ConfigError
    from ..ros.replay import replay

    if not args.clock_hz > 0:
        raise ConfigError(f"--clock-hz must be positive, got {args.clock_hz}")
    replay(args.bag, rate=args.rate, clock=args.clock, topics=args.topics, loop=args.loop, wait_s=args.wait,
           clock_hz=args.clock_hz)
    return 0
