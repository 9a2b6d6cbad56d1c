"""The `isolation-monitor` command: one entry point, one module per subcommand.

Each module in `isolation_monitor.commands` defines HELP (one line), `add_arguments(parser)` and
`run(args) -> int`. User mistakes raise `IsolationMonitorError` and become one line on stderr, exit status 2.
SIGINT, SIGTERM and SIGHUP stop any command as Ctrl-C does (`interrupts`): one line, exit status 128 + signal.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from . import interrupts
from .core.errors import IsolationMonitorError

# Subcommand name -> module; the order is the order in --help.
COMMANDS: dict[str, str] = {
    "model": "isolation_monitor.commands.model",
    "simulate": "isolation_monitor.commands.simulate",
    "analyze": "isolation_monitor.commands.analyze",
    "calibrate": "isolation_monitor.commands.calibrate",
    "up": "isolation_monitor.commands.up",
    "interlock": "isolation_monitor.commands.read_interlock",
    "replay": "isolation_monitor.commands.replay",
    "record": "isolation_monitor.commands.record",
    "demo": "isolation_monitor.commands.demo",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="isolation-monitor",
        description="Model, simulate, identify and monitor the rigid-body modes of a spring-isolated test block.",
        epilog="Run 'isolation-monitor COMMAND --help' for a command's options. Units are SI throughout.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    previous = interrupts.install()  # first: a signal while the parser loads must not print a traceback either
    try:
        return _main(argv)
    finally:
        interrupts.restore(previous)  # main() called from Python (tests, scripts) leaves the handlers as they were


def _main(argv: Sequence[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt as exc:
        print(f"isolation-monitor: {interrupts.describe(exc)}", file=sys.stderr)
        return interrupts.exit_status(exc)
    try:
        return int(args._run(args) or 0)
    except IsolationMonitorError as exc:
        print(f"isolation-monitor {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`, which has stopped reading: not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail again
        return 0
    except OSError as exc:  # a path the user gave cannot be read or written
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"isolation-monitor {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM (`timeout`), SIGHUP: the command kept what it had finished
        print(f"isolation-monitor {args.command}: {interrupts.describe(exc)}", file=sys.stderr)
        return interrupts.exit_status(exc)


if __name__ == "__main__":
    sys.exit(main())
