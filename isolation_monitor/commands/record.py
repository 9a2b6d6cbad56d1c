"""isolation-monitor record: write a facility's sensor topics (and the suite's) to MCAP in closed segments."""

from __future__ import annotations

import argparse

HELP = "record the facility's sensor topics (and the suite's outputs) to MCAP, in segments closed every N minutes"
DESCRIPTION = """Record topics (raw CDR, no re-serialisation) into OUT/OUT_0000/, OUT/OUT_0001/, ... Each segment is a
complete rosbag2 MCAP bag closed after --segment-minutes, so a crash or power cut loses at most the open segment
(it has no metadata.yaml). Ctrl-C or SIGTERM closes it cleanly.

By default the facility's accelerometer topics (sensor_msgs/Imu) in --namespace; --extra adds the suite's own
topics (/diagnostics, isolation_ok, predicted and identified modes, window, sim_truth, shaker); --topics and
--regex record what they name instead of the sensors. Each topic is subscribed once a publisher appears, with the
QoS its publishers offer (a latched topic's last message arrives), and the offered QoS is stored in the bag so
`replay` offers it again. Exit status 2 when no selected topic has a publisher within --match-timeout.

  isolation-monitor record rec --namespace /sim --extra --duration 60    # beside `up --simulate`
  isolation-monitor record rec --regex '/lab1/.*'                        # everything of one facility

Analyse the recording with: isolation-monitor analyze OUT --facility FACILITY"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", help="output folder (created); segments are written inside it")
    parser.add_argument("--facility", help="facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--namespace", default="/", metavar="NS",
                        help="namespace the suite runs in: relative topic names resolve there (default /; "
                             "`up --simulate` uses /sim)")
    parser.add_argument("--topics", nargs="+", default=[], metavar="TOPIC",
                        help="record these topics (relative names resolve in --namespace) instead of the sensors")
    parser.add_argument("--regex", action="append", default=[], metavar="RE",
                        help="record every topic whose full name matches RE (repeatable), instead of the sensors")
    parser.add_argument("--extra", action="store_true",
                        help="also record the suite's topics: /diagnostics, isolation_monitor/isolation_ok, "
                             "predicted_modes, identified_modes, window, sim_truth, shaker/running, shaker/phase")
    parser.add_argument("--segment-minutes", type=float, default=10.0, metavar="MIN",
                        help="close the open segment after this many minutes (default 10)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--match-timeout", type=float, default=10.0, metavar="S",
                        help="exit 2 when no selected topic has a publisher within S seconds (default 10)")
    parser.add_argument("--reliable", action="store_true",
                        help="subscribe RELIABLE whatever the publishers offer (default: RELIABLE when every "
                             "publisher of the topic is, else BEST_EFFORT)")


def run(args: argparse.Namespace) -> int:
    import math

    from ..bringup import normalise_namespace
    from ..core.errors import ConfigError
    from ..io.config import default_facility_path, load_facility
    from ..ros.record import run_recorder, selection

    if not (math.isfinite(args.segment_minutes) and args.segment_minutes > 0):
        raise ConfigError(f"--segment-minutes must be positive, got {args.segment_minutes}")
    if not (math.isfinite(args.match_timeout) and args.match_timeout > 0):
        raise ConfigError(f"--match-timeout must be positive, got {args.match_timeout}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    facility = load_facility(args.facility or default_facility_path())
    # floor sensors too, if any; bags store absolute names
    sel = selection([s.topic for s in facility.all_sensors], namespace=normalise_namespace(args.namespace),
                    extra=args.extra, topics=args.topics, regex=args.regex)
    run_recorder(args.out, sel, segment_s=args.segment_minutes * 60.0, reliable=args.reliable,
                 duration_s=args.duration, match_timeout_s=args.match_timeout)
    return 0
