"""isolation-monitor up: the whole node suite in one process, with a live one-screen diagnostics summary."""

from __future__ import annotations

import argparse
import math
import sys
import time

HELP = "run model, identifier and monitor nodes (optionally a simulator) in one process, showing diagnostics"
DESCRIPTION = """\
Start the rigid_body_model, modal_identifier and deviation_monitor nodes in this process (no ros2 launch needed)
and show the latest /diagnostics on one screen. Ctrl-C stops everything cleanly.

  isolation-monitor up                              # the bundled facility, real sensors on its topics
  isolation-monitor up --namespace /lab1 lab1.yaml  # a second facility beside the first, in its own namespace
  isolation-monitor up --simulate --speed 20 --rate 20 --window 240   # simulated (namespace /sim), 20x real time
  isolation-monitor up --simulate --speed 20 --rate 20 --window 240 --fault S01:k=0.2 --fault S02:k=0.2
  isolation-monitor up --use-sim-time               # follow /clock, e.g. from `isolation-monitor replay --clock`

Parameters of every node can be set with --params (a ROS parameter YAML such as
config/isolation_monitor.params.yaml). Units are SI: Hz, s.

A simulation runs in its own namespace (default /sim, never the root one), with its own /clock, so it cannot
reach the facility's real interlock; its outputs say "simulated".
"""

_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("facility", nargs="?", help="facility YAML file (default: the bundled 350 t reference)")
    parser.add_argument("--simulate", action="store_true", help="also run the simulator node (bench-top demo)")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="with --simulate: simulated seconds per wall second (default 1)")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="sensor rate, Hz (default: the identifier's parameter, 200 Hz)")
    parser.add_argument("--window", type=float, default=None, metavar="S",
                        help="identification window, s of data (default: the identifier's parameter, 600 s)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="with --simulate: inject a fault, e.g. S07:kz=0.6 (repeatable)")
    parser.add_argument("--params", metavar="FILE", help="ROS parameter YAML for the nodes")
    parser.add_argument("--use-sim-time", action="store_true",
                        help="follow /clock (with --simulate the simulator publishes it)")
    parser.add_argument("--domain-id", type=int, default=None, metavar="N", help="ROS domain id (default: env)")
    parser.add_argument("--namespace", default=None, metavar="NS",
                        help="ROS namespace of the nodes and their topics (default: / ; with --simulate: /sim)")
    parser.add_argument("--analyzers", metavar="FILE",
                        help="write diagnostic_aggregator analyzers for this namespace's statuses to FILE (for an "
                             "aggregator on a ROS install: its groups match only this namespace)")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S",
                        help="stop after this many wall seconds (default: run until Ctrl-C)")


def _check(args: argparse.Namespace) -> None:
    from ..core.errors import ConfigError
    from ..core.settings import check_options

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise ConfigError(f"--speed must be a positive number, got {args.speed!r}")
    # as the identifier's parameters (core/settings.py), which check them again with the overlap
    check_options(args.window, None, args.rate, ("--window", "--overlap", "--rate"))
    if not (math.isfinite(args.duration) and args.duration >= 0):
        raise ConfigError(f"--duration must be >= 0 s, got {args.duration!r}")
    if (args.fault or args.speed != 1.0) and not args.simulate:
        raise ConfigError("--speed and --fault need --simulate")
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ConfigError(f"--domain-id must lie in 0..232, got {args.domain_id}")
    if args.simulate and args.namespace is not None and not args.namespace.strip("/"):
        raise ConfigError("--simulate never runs in the root namespace (the facility's real topics): "
                          "give --namespace /something or leave the default /sim")


SIM_NAMESPACE = "/sim"


def namespace(args: argparse.Namespace) -> str:
    """Where `up` starts its nodes: --namespace, else /sim for a simulation and / otherwise."""
    if args.namespace is not None:
        return args.namespace
    return SIM_NAMESPACE if args.simulate else "/"


IN_PROCESS_MSG_RATE = 2000.0  # Imu msg/s one process carries from simulator to identifier without loss here


def node_specs(args: argparse.Namespace) -> list:
    """The NodeSpecs `up` starts for these options."""
    from ..bringup import NodeSpec

    ident: dict = {}
    if args.rate:
        ident["rate_hz"] = args.rate
    if args.window:
        ident["window_s"] = args.window
    specs = []
    if args.simulate:
        sim = {"speed": args.speed, "publish_clock": bool(args.use_sim_time), "sensor_reliable": True,
               "qos_depth": 1000}
        if args.rate:
            sim["rate_hz"] = args.rate
        if args.fault:
            sim["faults"] = list(args.fault)
        specs.append(NodeSpec("simulator", parameters=sim))
        ident.update(sensor_reliable=True, qos_depth=1000)  # one process: best effort loses bursts
    monitor = {"accept_simulated": True} if args.simulate else {}
    specs += [NodeSpec("model"), NodeSpec("identifier", parameters=ident), NodeSpec("monitor", parameters=monitor),
              NodeSpec("markers"), NodeSpec("probe")]  # markers: the geometry for RViz / Foxglove
    return specs


def render(suite, started: float) -> list[str]:
    """The summary screen as lines."""
    probe = suite.node("probe")
    ok = probe.isolation_ok
    ident = suite.node("identifier")
    ns = ident.get_namespace()
    head = (f"isolation_monitor up{'' if ns == '/' else ' ' + ns}  {time.monotonic() - started:6.0f} s  "
            f"windows {ident.window_count}  isolation_ok {'-' if ok is None else str(ok).lower()}")
    if "simulator" in suite.nodes:
        sim = suite.node("simulator")
        head += f"  SIMULATED {sim.sim_time_s:.0f} s" + (f"  ({sim.refused})" if sim.refused else "")
    lines = [head, ""]
    for name, st in sorted(probe.statuses.items(), key=lambda kv: (not kv[0].endswith("isolation"), kv[0])):
        lines.append(f"{_LEVELS.get(int(st.level), '?'):5s}  {name:42s}  {st.message}"[:160])
    return lines


def run(args: argparse.Namespace) -> int:
    _check(args)
    from ..bringup import bringup

    params = {"facility_file": str(args.facility)} if args.facility else {}
    if args.analyzers:
        from ..ros.analyzers import write

        path = write(args.analyzers, [namespace(args)])
        print(f"isolation-monitor up: analyzers for {namespace(args)} written to {path} (ros2 run "
              f"diagnostic_aggregator aggregator_node --ros-args --params-file {path})", file=sys.stderr)
    tty = sys.stdout.isatty()
    if args.simulate:
        from ..io.config import default_facility_path, load_facility

        n = len(load_facility(args.facility or default_facility_path()).sensors)
        load = n * (args.rate or 200.0) * args.speed
        if load > IN_PROCESS_MSG_RATE:
            print(f"isolation-monitor up: warning: {load:.0f} Imu msg/s in one process is more than it carries "
                  f"without loss (about {IN_PROCESS_MSG_RATE:.0f}); lower --speed or --rate", file=sys.stderr)
    # Ctrl-C, SIGTERM and SIGHUP (isolation_monitor.interrupts, installed by the CLI) stop the suite cleanly at any
    # point, start-up included: bringup tears down whatever it had started.
    try:
        with bringup(node_specs(args), domain_id=args.domain_id, use_sim_time=args.use_sim_time,
                     params_file=args.params, parameters=params, namespace=namespace(args)) as suite:
            started = time.monotonic()
            last: list[str] = []
            while not args.duration or time.monotonic() - started < args.duration:
                lines = render(suite, started)
                if tty:
                    sys.stdout.write("\x1b[H\x1b[2J" + "\n".join(lines) + "\n")
                    sys.stdout.flush()
                elif lines[2:] != last[2:]:
                    print("\n".join(lines), flush=True)
                last = lines
                time.sleep(1.0)
    except KeyboardInterrupt:
        print("\nisolation-monitor up: stopping", file=sys.stderr)
    return 0
