"""Launch-free bringup: the chosen nodes in this process, on one executor in a background thread.

    with bringup(["model", "identifier", "monitor"], domain_id=42) as suite:
        suite.wait_until(lambda: suite.node("monitor").windows > 0, timeout_s=60)

Everything uses an explicit rclpy Context (never the global one) and is torn down in order on exit: the spin
thread stops and joins, each managed node goes through its shutdown transition (the monitor's interlock says
False, acknowledged), the executor and nodes are destroyed, the context is shut down. No thread exception, no
participant left behind, and it can be entered any number of times in one process.

Nodes start in `namespace` (a NodeSpec may name its own), so suites of several facilities share one graph; a suite
with a simulator in a namespace has `/clock` remapped into it, so its simulated time line reaches only its nodes.
Managed nodes are configured and activated unless their parameter `autostart` is set false (by a NodeSpec,
`parameters` or the params file; the parameter's own default is false: bringup drives its nodes itself).
"""

from __future__ import annotations

import importlib
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .core.errors import ConfigError

NODE_KINDS = ("simulator", "model", "identifier", "monitor", "probe", "markers")


_NODE_MODULES = {
    "simulator": ("simulator_node", "SimulatorNode"),
    "model": ("model_node", "RigidBodyModelNode"),
    "identifier": ("identifier_node", "ModalIdentifierNode"),
    "monitor": ("monitor_node", "DeviationMonitorNode"),
    "probe": ("probe", "Probe"),
    "markers": ("markers", "GeometryMarkers"),
}


def _node_class(kind: str) -> type:
    """The node class for a kind (imported lazily so `import isolation_monitor.bringup` stays cheap)."""
    if kind not in _NODE_MODULES:
        raise ConfigError(f"unknown node kind {kind!r}; choose from {', '.join(NODE_KINDS)}")
    module, name = _NODE_MODULES[kind]
    return getattr(importlib.import_module(f"isolation_monitor.ros.{module}"), name)


@dataclass(frozen=True)
class NodeSpec:
    """One node to start: its kind, its name (unique per graph) and parameter values."""

    kind: str
    name: str = ""
    parameters: Mapping[str, Any] = field(default_factory=dict)
    namespace: str | None = None  # None: the suite's


@dataclass
class Suite:
    """The running nodes, their context and executor."""

    context: Any
    executor: Any
    nodes: dict[str, Any]
    domain_id: int | None
    rounds: list[int] = field(default_factory=lambda: [0])  # spin rounds the executor's thread has begun

    def detach(self, node: Any, timeout_s: float = 5.0) -> None:
        """Take a node of the caller's off the executor, once the spin thread has begun a round without it: its
        publishers and subscriptions may then be destroyed (destroyed while in a wait set, rclpy raises
        InvalidHandle in the spin thread)."""
        self.executor.remove_node(node)
        begun = self.rounds[0]
        self.wait_until(lambda: self.rounds[0] >= begun + 2, timeout_s, poll_s=0.005)

    def node(self, kind_or_name: str) -> Any:
        """A node by its kind ('monitor': the first of that kind), its name or its fully qualified name."""
        if kind_or_name in self.nodes:
            return self.nodes[kind_or_name]
        for n in self.nodes.values():
            if kind_or_name in (n.get_name(), n.get_fully_qualified_name()):
                return n
        raise KeyError(f"no node {kind_or_name!r}; running: {', '.join(self.nodes)}")

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Poll `predicate` (the executor keeps spinning in its thread) until true or `timeout_s` passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll_s)
        return bool(predicate())


def _spin(executor: Any, stop: threading.Event, errors: list[BaseException], rounds: list[int]) -> None:
    from rclpy.executors import ExternalShutdownException

    while not stop.is_set():
        rounds[0] += 1
        try:
            executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            return
        except Exception as exc:  # a failing callback: keep spinning, re-raise in the caller's thread on exit
            errors.append(exc)


def clock_remap(namespace: str) -> list[str]:
    """Node arguments that move `/clock` into `namespace` (none for the root namespace)."""
    ns = namespace.rstrip("/")
    return ["--ros-args", "-r", f"/clock:={ns}/clock"] if ns else []


@contextmanager
def bringup(nodes: Sequence[str | NodeSpec], *, domain_id: int | None = None, use_sim_time: bool = False,
            params_file: str | Path | None = None, parameters: Mapping[str, Any] | None = None,
            name_suffix: str = "", namespace: str = "/") -> Iterator[Suite]:
    """Start `nodes` (kinds or NodeSpecs) in this process; yield the Suite; tear everything down on exit.

    `parameters` apply to every node that declares them (e.g. facility_file); a NodeSpec's own parameters win;
    `params_file` is a ROS parameter YAML (`/**/<node>` or `/**` keys work in any namespace); `name_suffix` makes
    node names unique; `namespace` is where the nodes live (a NodeSpec's own wins).
    """
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter

    from .ros.common import init_context, new_executor
    from .ros.paramfile import ordered_overrides

    specs = [n if isinstance(n, NodeSpec) else NodeSpec(n) for n in nodes]
    classes = [_node_class(s.kind) for s in specs]
    spaces = [normalise_namespace(s.namespace or namespace) for s in specs]
    simulated = {ns for spec, ns in zip(specs, spaces, strict=True) if spec.kind == "simulator"}
    args = ["bringup"]
    if params_file is not None:
        if not Path(params_file).is_file():
            raise ConfigError(f"{params_file}: parameter file not found")
        args += ["--ros-args", "--params-file", str(params_file)]
    # No rclpy signal handlers: Ctrl-C stays a KeyboardInterrupt in the caller's thread, which tears down in order.
    context = init_context(args, domain_id)
    created: dict[str, Any] = {}
    executor = None
    thread = None
    stop = threading.Event()
    errors: list[BaseException] = []
    try:
        executor = new_executor(context)
        for spec, cls, ns in zip(specs, classes, spaces, strict=True):
            declared = {p.name for p in cls.PARAMS} | ({"autostart"} if hasattr(cls, "start") else set())
            values = {k: v for k, v in (parameters or {}).items() if k in declared}
            values.update(spec.parameters)
            name = (spec.name or cls.DEFAULT_NAME) + name_suffix
            if hasattr(cls, "start") and "autostart" not in values \
                    and "autostart" not in ordered_overrides(args, f"{ns.rstrip('/')}/{name}"):
                values["autostart"] = True  # bringup drives its nodes itself (the parameter's default is false)
            # an empty list has no element type for ROS to infer; the typed default is empty anyway
            overrides = [Parameter(k, value=v) for k, v in values.items() if not (isinstance(v, list) and not v)]
            if use_sim_time and spec.kind not in ("simulator", "probe"):
                overrides.append(Parameter("use_sim_time", value=True))
            node_args = clock_remap(ns) if ns in simulated else []
            try:
                node = cls(name, context=context, parameter_overrides=overrides, namespace=ns, cli_args=node_args)
            except ParameterException as exc:  # e.g. an integer given for a double parameter
                raise ConfigError(f"node {name}: {exc}") from None
            created[spec.kind if spec.kind not in created else node.get_fully_qualified_name()] = node
            start = getattr(node, "start", None)
            if start is not None:
                start()  # configure and activate (unless autostart is false); ConfigError when refused
            executor.add_node(node)
        suite = Suite(context, executor, created, domain_id)
        thread = threading.Thread(target=_spin, args=(executor, stop, errors, suite.rounds),
                                  name="isolation_monitor-spin", daemon=True)
        thread.start()
        yield suite
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=10.0)
        for node in created.values():
            close = getattr(node, "close", None)
            if close is not None:
                close()
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)
        for node in created.values():
            node.destroy_node()
        context.try_shutdown()
    if errors:
        raise errors[0]


def normalise_namespace(ns: str) -> str:
    """A namespace as ROS wants it: absolute, no trailing slash ('/' for the root); ConfigError when invalid."""
    from .core.limits import topic_problem

    ns = "/" + ns.strip("/")
    if ns != "/" and (problem := topic_problem(ns)):
        raise ConfigError(f"namespace {ns!r} is not valid: it {problem}")
    return ns
