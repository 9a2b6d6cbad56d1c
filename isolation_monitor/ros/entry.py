"""Console-script entry points of the nodes: stop signals are handled before the heavy imports start.

Importing a node module (numpy, scipy, rclpy and the message packages) takes about a second; a Ctrl-C meanwhile
would print an import traceback. Here the handlers go in first, then the node module is imported and run.
"""

from __future__ import annotations

import importlib
import sys

from .. import interrupts


def _main(module: str) -> int:
    previous = interrupts.install()
    try:
        return int(importlib.import_module(f"isolation_monitor.ros.{module}").main() or 0)
    except KeyboardInterrupt:  # stopped while still importing: nothing to tear down
        return 0
    finally:
        interrupts.restore(previous)


def rigid_body_model() -> int:
    return _main("model_node")


def modal_identifier() -> int:
    return _main("identifier_node")


def deviation_monitor() -> int:
    return _main("monitor_node")


def simulator() -> int:
    return _main("simulator_node")


if __name__ == "__main__":
    sys.exit(_main(sys.argv.pop(1)))
