"""What every node shell shares: QoS profiles, declared-and-validated parameters, the console-script main().

Parameters follow one pattern: each node lists `ParamSpec`s; they are declared in `__init__` with their
descriptions, an on-set callback validates a candidate set (current values plus the change) without side effects
and refuses it with the `ConfigError` text as the reason, and a post-set callback applies accepted changes.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.context import Context
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions

from .. import interrupts
from ..core.errors import ConfigError, IsolationMonitorError
from ..core.limits import Limit, topic_problem

# Model outputs, identified modes and the interlock: a late joiner gets the last value.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /diagnostics as ros/diagnostics' updater publishes it.
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
# Shaker state subscriptions: reliable, volatile (matches volatile and transient-local publishers alike).
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


def sensor_qos(reliable: bool = False, depth: int = 0) -> QoSProfile:
    """`qos_profile_sensor_data` (best effort, keep last 5), optionally RELIABLE and/or with another depth."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth or qos_profile_sensor_data.depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else qos_profile_sensor_data.reliability,
                      durability=qos_profile_sensor_data.durability)


@dataclass(frozen=True)
class ParamSpec:
    """A node parameter: name, default (its type is the parameter's type; a `Parameter.Type` for a list that
    starts empty) and what it means, with units."""

    name: str
    default: Any
    description: str
    read_only: bool = False


def require(condition: bool, message: str) -> None:
    """Raise ConfigError(message) unless condition holds (for validators)."""
    if not condition:
        raise ConfigError(message)


def positive(values: Mapping[str, Any], *names: str) -> None:
    for n in names:
        v = values[n]
        require(isinstance(v, int | float) and math.isfinite(v) and v > 0,
                f"{n} must be a finite number > 0, got {v!r}")


def nonnegative(values: Mapping[str, Any], *names: str) -> None:
    for n in names:
        v = values[n]
        require(isinstance(v, int | float) and math.isfinite(v) and v >= 0,
                f"{n} must be a finite number >= 0, got {v!r}")


def within(values: Mapping[str, Any], limit: Limit, *names: str) -> None:
    """Each named value lies in `limit`'s sane range (core/limits.py)."""
    for n in names:
        limit.check(values[n], n)


def topic_names(values: Mapping[str, Any], *names: str) -> None:
    """Each named value is a fully qualified ROS topic name (the facility loader's rule, core/limits.py)."""
    for n in names:
        v = values[n]
        why = topic_problem(v)
        require(why is None, f"{n} {why}, got {v!r}")


class ShellNode(Node):
    """A node whose parameters are declared from `PARAMS`, validated by `validate` and applied by `apply`."""

    PARAMS: tuple[ParamSpec, ...] = ()

    def __init__(self, name: str, *, context: Context | None = None,
                 parameter_overrides: Sequence[Parameter] | None = None, **kwargs: Any) -> None:
        super().__init__(name, context=context, parameter_overrides=list(parameter_overrides or ()), **kwargs)
        for spec in self.PARAMS:
            self.declare_parameter(spec.name, spec.default,
                                   ParameterDescriptor(description=spec.description, read_only=spec.read_only))
        self.validate(self.param_values())  # bad start-up values: ConfigError, the node is not created
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)

    def param_values(self, changes: Sequence[Parameter] = ()) -> dict[str, Any]:
        """Current values of this node's parameters, with `changes` applied on top."""
        values = {spec.name: self._value(spec) for spec in self.PARAMS}
        values.update({p.name: p.value for p in changes if p.name in values})
        return values

    def _value(self, spec: ParamSpec) -> Any:
        try:
            return self.get_parameter(spec.name).value
        except ParameterUninitializedException:  # a typed list declared without a value
            return []

    def validate(self, values: Mapping[str, Any]) -> None:
        """Raise ConfigError if `values` cannot be used. Must not change the node."""

    def apply(self, values: Mapping[str, Any], changed: set[str]) -> None:
        """Put accepted values into effect."""

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        mine = [p for p in params if p.name in {s.name for s in self.PARAMS}]
        if not mine:
            return SetParametersResult(successful=True)
        try:
            self.validate(self.param_values(mine))
        except IsolationMonitorError as exc:
            self.get_logger().warning(f"refused parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        changed = {p.name for p in params} & {s.name for s in self.PARAMS}
        if changed:
            self.apply(self.param_values(), changed)


def init_context(args: Sequence[str], domain_id: int | None = None) -> Context:
    """A fresh, initialised rclpy Context without rclpy's signal handlers (callers handle Ctrl-C themselves).

    A parameter file ROS cannot parse becomes a ConfigError naming it instead of an RCLError traceback.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation

    context = Context()
    try:
        rclpy.init(args=list(args), context=context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as exc:
        detail = str(exc).split("Error:", 1)[-1].split(", at ")[0].strip()
        raise ConfigError(f"ROS arguments {' '.join(args[1:])!r} refused: {detail}") from None
    return context


def run_node(factory: Callable[..., Node], args: Sequence[str] | None = None) -> int:
    """Console-script body: init an explicit Context, build the node, spin until stopped, shut down cleanly.

    A ConfigError while building (bad parameters, a facility file with a mistake) is one line and exit status 2.
    SIGINT, SIGTERM and SIGHUP stop the node at any point, start-up included, with exit status 0 and no traceback.
    """
    argv = list(sys.argv if args is None else args)
    name = argv[0].rsplit("/", 1)[-1] if argv else "node"
    # Signals become KeyboardInterrupt in this (the spinning) thread, even when the parent started us with SIGINT
    # ignored (background jobs of a non-interactive shell); rclpy's own handlers are not needed.
    previous = interrupts.install()
    try:
        return _run_node(factory, argv, name)
    except KeyboardInterrupt:  # during start-up or tear-down: stopping is what was asked for
        return 0
    finally:
        interrupts.restore(previous)


def _run_node(factory: Callable[..., Node], argv: list[str], name: str) -> int:
    try:
        context = init_context(argv)
    except ConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = factory(context=context)
        except (IsolationMonitorError, ParameterException) as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            while context.ok():  # short waits, so a signal's KeyboardInterrupt is raised promptly
                executor.spin_once(timeout_sec=0.2)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            executor.shutdown()
        return 0
    finally:
        try:
            if node is not None:
                node.destroy_node()
        finally:
            context.try_shutdown()
