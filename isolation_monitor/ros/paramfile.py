"""The bundled parameter file, written from the nodes' own declarations so it can never drift from them.

    python -m isolation_monitor.ros.paramfile > config/isolation_monitor.params.yaml

(test/test_ros_params.py checks that the shipped file is exactly this.)
"""

from __future__ import annotations

import sys
import textwrap
from typing import Any

from rclpy.parameter import Parameter

from .common import AUTOSTART, ParamSpec

HEADER = """\
# Parameters of the isolation_monitor nodes: every parameter, its default, its range and its meaning (SI units).
# Written by `python -m isolation_monitor.ros.paramfile` from the nodes' declarations.
# Use with `isolation-monitor up --params FILE`, `ros2 run isolation_monitor NODE --ros-args --params-file FILE`,
# the launch file (launch/isolation_monitor.launch.py), or bringup(params_file=FILE).
# Keys are `/**/<node name>`: they apply in any namespace (a plain `<node name>:` key would only match a node in
# the root namespace, and be silently ignored under `__ns:=/lab1`); `/**` applies to every node.
# Doubles must be written with a decimal point (3.0, not 3): ROS refuses an integer for a double parameter.
# Parameters marked (read-only) are fixed once the node runs; the others can be changed at run time
# (`ros2 param set`, or set_parameters), and are validated first: a bad value is refused with its reason.
# [low, high] is the range ROS enforces (`ros2 param describe` shows it).
"""
# typed lists start empty; the file shows an example, commented out
EXAMPLES = {"faults": '["S07:kz=0.6", "A3:dead"]', "mute": '["A3"]'}
USE_SIM_TIME = ParamSpec("use_sim_time", False, "follow /clock instead of the system clock (every node; the simulator "
                         "paces on the wall clock regardless and is the clock source when its publish_clock is true)")


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def _entry(spec: ParamSpec) -> list[str]:
    text = spec.description
    if spec.bounds is not None:
        text += " [{:g}, {:g}]".format(*spec.bounds)
    if spec.read_only:
        text += " (read-only)"
    lines = [f"    # {line}" for line in textwrap.wrap(text, 112)]
    if isinstance(spec.default, Parameter.Type):
        lines.append(f"    # {spec.name}: {EXAMPLES[spec.name]}   (empty by default)")
    else:
        lines.append(f"    {spec.name}: {_value(spec.default)}")
    return lines


def node_classes() -> tuple[type, ...]:
    from ..bringup import _node_class

    return tuple(_node_class(kind) for kind in ("model", "identifier", "monitor", "simulator"))


def render() -> str:
    """The parameter file: shared parameters under `/**`, then each node's under `/**/<name>`."""
    from .model_node import FACILITY_PARAM

    shared = (FACILITY_PARAM, USE_SIM_TIME, AUTOSTART)
    out = [HEADER, "/**:", "  ros__parameters:"]
    for spec in shared:
        out += _entry(spec)
    for cls in node_classes():
        out += ["", f"/**/{cls.DEFAULT_NAME}:", "  ros__parameters:"]
        for spec in cls.PARAMS:
            if spec.name not in {s.name for s in shared}:
                out += _entry(spec)
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
