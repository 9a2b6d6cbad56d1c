"""Parameter files: the bundled one, written from the nodes' own declarations so it can never drift from them, and
the order in which a node applies parameter files and `-p` values (what a user types last wins).

    python -m isolation_monitor.ros.paramfile > config/isolation_monitor.params.yaml

(test/test_ros_params.py checks that the shipped file is exactly this.)

Precedence. rcl merges every `--params-file` and `-p` of a command line into one table and then lets a node key
(`/**/rigid_body_model`) beat the wildcard `/**` under which `-p` values are filed, whatever their order: so
`--params-file F -p payload_mass_kg:=1000.0` read back F's value. The managed nodes do not rely on that: they
resolve their ROS arguments themselves (`ordered_overrides`), in the order given, the last mention of a
parameter winning; within one file a more specific key beats a less specific one (`/**` < `/**/name` <
`/ns/name`), as in rcl. Values passed from Python (`parameter_overrides`, bringup's `parameters`) come last.
"""

from __future__ import annotations

import re
import sys
import textwrap
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rclpy.parameter import Parameter

from ..core.errors import ConfigError
from .common import AUTOSTART, ParamSpec

HEADER = """\
# Parameters of the isolation_monitor nodes: every parameter, its default, its range and its meaning (SI units).
# Written by `python -m isolation_monitor.ros.paramfile` from the nodes' declarations.
# Use with `isolation-monitor up --params FILE`, `ros2 run isolation_monitor NODE --ros-args --params-file FILE`,
# the launch file (launch/isolation_monitor.launch.py), or bringup(params_file=FILE).
# Keys are `/**/<node name>`: they apply in any namespace (a plain `<node name>:` key would only match a node in
# the root namespace, and be silently ignored under `__ns:=/lab1`); `/**` applies to every node.
# Precedence: the nodes apply every --params-file and -p in the order given, the last mention winning (so
# `--params-file THIS_FILE -p payload_mass_kg:=1000.0` gives 1000.0); within one file a node key beats `/**`.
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
    # not pinned: up and bringup drive their nodes (autostart true), a launch file or lifecycle manager sets false
    out[-1] = f"    # {AUTOSTART.name}: {_value(AUTOSTART.default)}   (not pinned here: up and bringup set it true)"
    for cls in node_classes():
        out += ["", f"/**/{cls.DEFAULT_NAME}:", "  ros__parameters:"]
        for spec in cls.PARAMS:
            if spec.name not in {s.name for s in shared}:
                out += _entry(spec)
    return "\n".join(out) + "\n"


# -- precedence --------------------------------------------------------------------------------------------
# The ROS arguments each context was initialised with (rclpy does not keep them): init_context records them.
_CONTEXT_ARGS: weakref.WeakKeyDictionary[Any, tuple[str, ...]] = weakref.WeakKeyDictionary()


def remember_args(context: Any, args: Sequence[str]) -> None:
    """Keep the arguments `context` was initialised with, for `ordered_overrides`."""
    _CONTEXT_ARGS[context] = tuple(args)


def context_args(context: Any) -> tuple[str, ...]:
    """The arguments `context` was initialised with (empty when not created by `init_context`)."""
    return _CONTEXT_ARGS.get(context, ())


def ros_arguments(args: Sequence[str]) -> list[str]:
    """The tokens inside `--ros-args ... [--]` sections, in order."""
    out: list[str] = []
    inside = False
    for token in args:
        if token == "--ros-args":
            inside = True
        elif token == "--":
            inside = False
        elif inside:
            out.append(token)
    return out


def _key_pattern(key: str) -> re.Pattern[str]:
    """A parameter-file node key as a regex over fully qualified node names (rcl's rules: `*` one name token,
    `**` any number of them; a key without a leading `/` is in the root namespace)."""
    parts = []
    for token in key.strip("/").split("/"):
        if token == "**":
            parts.append(r"(/[^/]+)*")
        elif token == "*":
            parts.append(r"/[^/]+")
        else:
            parts.append("/" + re.escape(token))
    return re.compile("".join(parts) or "/")


def _specificity(key: str) -> tuple[int, int]:
    """Ordering of the keys of one file that match a node: wildcards first, then longer keys."""
    tokens = key.strip("/").split("/")
    return (-sum(t in ("*", "**") for t in tokens), len(tokens))


def _yaml_load(text: str) -> Any:
    """YAML as rcl reads parameter values: `1e9` is a double there (YAML 1.2), a string to PyYAML's 1.1 rules."""
    import re

    import yaml

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_implicit_resolver("tag:yaml.org,2002:float",
                                 re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
                                 list("-+0123456789"))
    return yaml.load(text, Loader=Loader)  # a SafeLoader subclass: no arbitrary objects


def file_values(path: str | Path, node_fqn: str) -> dict[str, Any]:
    """The parameter values a ROS parameter file gives the node `node_fqn`, its more specific keys winning."""
    import yaml

    try:
        doc = _yaml_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read parameter file: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: a parameter file maps node names to ros__parameters")
    matching = [k for k in doc if isinstance(k, str) and _key_pattern(k).fullmatch(node_fqn)]
    values: dict[str, Any] = {}
    for key in sorted(matching, key=_specificity):  # stable: file order among equals
        params = (doc[key] or {}).get("ros__parameters") if isinstance(doc[key], dict) else None
        values.update(_flatten(params or {}))
    return values


def _flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested parameter mappings as dotted names (rcl's convention)."""
    out: dict[str, Any] = {}
    for name, value in params.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out


def ordered_overrides(args: Sequence[str], node_fqn: str) -> dict[str, Any]:
    """Parameter values from `--params-file FILE` and `-p name:=value` in `args`, applied in the order given (the
    last mention wins) for the node `node_fqn`."""
    import yaml

    tokens = ros_arguments(args)
    values: dict[str, Any] = {}
    for i, token in enumerate(tokens[:-1]):
        value = tokens[i + 1]
        if token == "--params-file":
            values.update(file_values(value, node_fqn))
        elif token in ("-p", "--param") and ":=" in value:
            name, text = value.split(":=", 1)
            try:
                values[name] = _yaml_load(text) if text else ""
            except yaml.YAMLError:
                values[name] = text
    return values


if __name__ == "__main__":
    sys.stdout.write(render())
