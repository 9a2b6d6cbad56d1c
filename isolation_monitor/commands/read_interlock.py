"""isolation-monitor interlock: read the interlock as a shaker controller must (exit status 0 only when OK)."""

from __future__ import annotations

import argparse
import math
import sys
import time

from ..interlock_client import DEFAULT_DEADLINE_S, NOT_OK, OK, STALE

HELP = "print the interlock state (isolation_ok) and exit 0 only when OK (1 not OK, 3 stale / no monitor)"
DESCRIPTION = """\
Subscribe to the deviation_monitor's isolation_ok as the interlock contract says a consumer must (docs/DESIGN.md):
with its deadline and liveliness QoS, and OK only when a True arrived within the deadline from a live monitor.
Prints one line with the state, how old the last message is and the monitor's reason, then exits:

  0  OK        a fresh True
  1  NOT OK    a fresh False (the reason says why: an ERROR, stale windows, no sensor data, inactive, ...)
  3  STALE     no message within the deadline: the monitor is stopped, killed, unreachable or not yet discovered

  isolation-monitor interlock                      # the facility in the root namespace
  isolation-monitor interlock --namespace /lab1    # a facility whose nodes run in /lab1
  isolation-monitor interlock --watch              # one line per change until Ctrl-C
"""

EXIT = {OK: 0, NOT_OK: 1, STALE: 3}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--namespace", default="/", metavar="NS", help="namespace of the monitor (default: /)")
    parser.add_argument("--deadline", type=float, default=DEFAULT_DEADLINE_S, metavar="S",
                        help="the monitor's interlock_deadline_s (default %(default)g); a larger one never matches a "
                             "monitor promising less")
    parser.add_argument("--wait", type=float, default=6.0, metavar="S",
                        help="wait up to S seconds for the first message (discovery can take 3 s; default 6)")
    parser.add_argument("--watch", action="store_true", help="keep reading, one line per change, until Ctrl-C")
    parser.add_argument("--domain-id", type=int, default=None, metavar="N", help="ROS domain id (default: env)")


def _line(reading) -> str:
    age = "no message" if reading.age_s is None else f"last message {reading.age_s:.1f} s ago"
    return f"{reading.verdict:6s}  {age}: {reading.reason}"


def run(args: argparse.Namespace) -> int:
    from ..core.errors import ConfigError

    for name in ("deadline", "wait"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"--{name} must be a positive number of seconds, got {v!r}")
    from rclpy.node import Node

    from ..bringup import normalise_namespace
    from ..interlock_client import InterlockClient
    from ..ros.common import init_context, new_executor

    namespace = normalise_namespace(args.namespace)
    context = init_context(["isolation-monitor-interlock"], args.domain_id)
    node = None
    try:
        node = Node("isolation_monitor_interlock_reader", context=context, start_parameter_services=False)
        client = InterlockClient(node, namespace, deadline_s=args.deadline)
        executor = new_executor(context)
        executor.add_node(node)
        end = time.monotonic() + args.wait
        while client.messages == 0 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 1.5  # the reason comes with the next heartbeat (1 s by default)
        while client.messages and not client.has_reason and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        reading = client.reading()
        if reading.verdict == STALE and client.messages == 0:
            reading = type(reading)(STALE, f"{reading.reason}; waited {args.wait:g} s", None)
        print(_line(reading), flush=True)
        if args.watch:
            last = reading.verdict
            try:
                while True:
                    executor.spin_once(timeout_sec=0.1)
                    reading = client.reading()
                    if reading.verdict != last:
                        print(_line(reading), flush=True)
                        last = reading.verdict
            except KeyboardInterrupt:
                print("isolation-monitor interlock: stopped", file=sys.stderr)
        executor.shutdown()
        return EXIT[reading.verdict]
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
