"""What every node shell shares: QoS profiles, declared-and-validated parameters, the lifecycle, the console main().

Parameters follow one pattern: each node lists `ParamSpec`s; they are declared in `__init__` with their
descriptions and ranges (what `ros2 param describe` shows), an on-set callback validates a candidate set (current
values plus the change) without side effects and refuses it with the `ConfigError` text as the reason, and a
post-set callback applies accepted changes.

Every shell is a managed node (`rclpy.lifecycle`): `configure` loads the facility and builds the core objects,
`activate` creates subscriptions, publishers and timers, `deactivate` destroys them, `cleanup` releases the core
objects. With the parameter `autostart` `start()` runs configure and activate at once; it is false by default
(REP-2003-style managed nodes: a launch file or lifecycle manager drives the transitions through the node's
lifecycle services), and `bringup` and `up`, which drive their nodes themselves, set it true unless told otherwise.
Nodes with a facility file also offer `~/reload_facility`
(std_srvs/Trigger): the file is checked, then the node is reconfigured (deactivate, cleanup, configure, activate).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import CallbackGroup
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterValueException, ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSCompatibility,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from .. import interrupts
from ..core.errors import ConfigError, IsolationMonitorError
from ..core.limits import Limit, topic_problem

# Model outputs and identified modes: a late joiner gets the last value.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /diagnostics as ros/diagnostics' updater publishes it.
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
# Shaker state subscriptions: reliable, volatile (matches volatile and transient-local publishers alike).
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


def interlock_qos(deadline_s: float) -> QoSProfile:
    """The interlock's QoS (docs/DESIGN.md): latched, with a deadline and an AUTOMATIC liveliness lease of
    `deadline_s`. A consumer requesting these matches only a publisher offering them (or stricter)."""
    lease = Duration(nanoseconds=round(deadline_s * 1e9))
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL, deadline=lease,
                      liveliness=LivelinessPolicy.AUTOMATIC, liveliness_lease_duration=lease)


def sensor_qos(reliable: bool = False, depth: int = 0) -> QoSProfile:
    """`qos_profile_sensor_data` (best effort, keep last 5), optionally RELIABLE and/or with another depth."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth or qos_profile_sensor_data.depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else qos_profile_sensor_data.reliability,
                      durability=qos_profile_sensor_data.durability)


def qos_mismatch(offered: QoSProfile, requested: QoSProfile) -> str:
    """Why a publisher offering `offered` never delivers to a subscription requesting `requested` (rcl's reason,
    e.g. a best-effort publisher against a reliable subscription), or "" where they match or may match."""
    compatibility, reason = qos_check_compatible(offered, requested)
    if compatibility != QoSCompatibility.ERROR:
        return ""
    text = reason.removeprefix("ERROR:").strip().rstrip(";").strip()
    return text or "incompatible QoS"


class PolledGroup(CallbackGroup):
    """Entities no executor ever waits on or runs: a thread of the node takes their messages itself
    (`take_all`). The identifier's sensor subscriptions: one executor pass per message costs more than the rest
    of the reception together (benchmarks/bench_ros.py --footprint)."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


def take_all(subscription: Any, limit: int = 100_000) -> list:
    """Every message waiting in a subscription (raw bytes for a raw one), oldest first, at most `limit`."""
    out = []
    with subscription.handle:
        take = subscription.handle.take_message
        while len(out) < limit:
            taken = take(subscription.msg_type, subscription.raw)
            if taken is None:
                break
            out.append(taken[0])
    return out


@dataclass(frozen=True)
class ParamSpec:
    """A node parameter: name, default (its type is the parameter's type; a `Parameter.Type` for a list that
    starts empty), what it means with units, and the range ROS enforces and `ros2 param describe` shows
    (`low`/`high`, both or neither; integers for an integer parameter). A `limit` (core/limits.py, shared with
    the CLI and the facility loader) gives the range instead, and the wording of a refused start-up value."""

    name: str
    default: Any
    description: str
    read_only: bool = False
    low: float | None = None
    high: float | None = None
    limit: Limit | None = None

    @property
    def bounds(self) -> tuple[float, float] | None:
        """The declared range (the limit's, else low/high), None without one."""
        if self.limit is not None:
            return self.limit.low, self.limit.high
        return None if self.low is None or self.high is None else (self.low, self.high)

    def refused(self, value: Any) -> str:
        """Why a start-up `value` was refused by the range, in the words of the rest of the suite."""
        why = self.limit.problem(value) if self.limit is not None else None
        low, high = self.bounds or (float("nan"), float("nan"))
        return f"{self.name} {why or f'must lie in [{low:g}, {high:g}], got {value!r}'}"

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.bounds is not None:
            low, high = self.bounds
            if isinstance(self.default, bool) or not isinstance(self.default, int | float):
                raise TypeError(f"{self.name}: a range needs a numeric parameter")
            if isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        return d


AUTOSTART = ParamSpec("autostart", False, "configure and activate at start-up; false (default): wait for a "
                      "lifecycle manager or launch file to drive the transitions (up and bringup drive them "
                      "themselves)", read_only=True)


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
    """Each named value is a ROS topic name, absolute or relative (the facility loader's rule, core/limits.py)."""
    for n in names:
        v = values[n]
        why = topic_problem(v)
        require(why is None, f"{n} {why}, got {v!r}")


def status_prefix(node: Node) -> str:
    """What the statuses of a namespaced node carry before their name on /diagnostics ('lab1/'; '' in the root
    namespace; `status_names.namespace_prefix`)."""
    from ..status_names import namespace_prefix

    return namespace_prefix(node.get_namespace())


class ShellNode(LifecycleNode):
    """A managed node whose parameters are declared from `PARAMS`, validated by `validate` and applied by `apply`;
    subclasses build in `configure`, `activate`, and release in `deactivate`, `cleanup`."""

    PARAMS: tuple[ParamSpec, ...] = ()

    def __init__(self, name: str, *, context: Context | None = None,
                 parameter_overrides: Sequence[Parameter] | None = None, **kwargs: Any) -> None:
        self.configured = False
        self.active = False
        self.error: str | None = None  # why the latest transition failed
        super().__init__(name, context=context, parameter_overrides=list(parameter_overrides or ()), **kwargs)
        self._order_overrides(context, kwargs.get("cli_args") or (), parameter_overrides or ())
        for spec in (*self.PARAMS, AUTOSTART):
            try:
                self.declare_parameter(spec.name, spec.default, spec.descriptor())
            except InvalidParameterValueException:  # an override outside the range: say so as the CLI does
                override = self._parameter_overrides.get(spec.name)  # rclpy's merged -p / overrides
                raise ConfigError(spec.refused(override.value if override else None)) from None
        self.validate(self.param_values())  # bad start-up values: ConfigError, the node is not created
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        if any(s.name == "facility_file" for s in self.PARAMS):
            self.create_service(Trigger, "~/reload_facility", self._on_reload)
        self._answer_every_lifecycle_request()

    def _answer_every_lifecycle_request(self) -> None:
        """rclpy's `~/change_state` raises RCLError out of the service callback on a transition the state does not
        allow (configure an active node, activate an unconfigured one): the caller gets no answer and the exception
        ends the executor's spin, so the node dies. Wrapped, such a request is answered `success: False` with a
        log line saying why, and the node goes on in its state."""
        service = getattr(self, "_service_change_state", None)
        if service is None:  # built without the lifecycle communication interface
            return
        inner = service.callback

        def answered(request: Any, response: Any) -> Any:
            before = self.lifecycle_state
            try:
                return inner(request, response)
            except rclpy_implementation.RCLError:
                what = request.transition.label or f"transition id {request.transition.id}"
                self.get_logger().warning(f"lifecycle request {what!r} refused: not a valid transition from the "
                                          f"state {before!r}; the node stays {self.lifecycle_state}")
                response.success = False
                return response

        service.callback = answered

    # -- parameters ----------------------------------------------------------------------------------------
    def _order_overrides(self, context: Context | None, cli_args: Sequence[str],
                         explicit: Sequence[Parameter]) -> None:
        """Replace rcl's merge of parameter files and `-p` values by their command-line order, the last mention
        winning (ros/paramfile.py says why); values passed from Python stay on top."""
        from .paramfile import context_args, ordered_overrides

        args = [*context_args(context), *cli_args]
        if not args:
            return
        given = {p.name for p in explicit}
        for name, value in ordered_overrides(args, self.get_fully_qualified_name()).items():
            if name in given or (isinstance(value, list) and not value):
                continue
            try:
                param = Parameter(name, value=value)
            except TypeError:  # a value ROS has no type for: rcl's own reading stands
                continue
            if name == "use_sim_time":  # declared by rclpy's Node itself, from rcl's merge
                self.set_parameters([param])
            self._parameter_overrides[name] = param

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
        """Put accepted run-time changes into effect (called only while configured)."""

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "use_sim_time" and self.configured and p.value != self.get_parameter("use_sim_time").value:
                why = (f"use_sim_time cannot change on a configured node (its timers, windows and statuses run on "
                       f"the other time base); clean it up first or restart it with use_sim_time:={p.value}")
                self.get_logger().warning(f"refused parameter change: {why}")
                return SetParametersResult(successful=False, reason=why)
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
        if changed and self.configured:
            self.apply(self.param_values(), changed)

    # -- lifecycle: what subclasses implement --------------------------------------------------------------
    def configure(self, values: Mapping[str, Any]) -> None:
        """Load the facility and build the core objects (ConfigError: the transition fails, nothing kept)."""

    def activate(self, values: Mapping[str, Any]) -> None:
        """Create subscriptions, publishers and timers."""

    def deactivate(self) -> None:
        """Destroy what `activate` created."""

    def cleanup(self) -> None:
        """Release what `configure` built (also called after a failed configure: must cope with half a build)."""

    # -- lifecycle: the transitions ------------------------------------------------------------------------
    def _transition(self, what: str, build: Callable[[Mapping[str, Any]], None], undo: Callable[[], None],
                    flag: str) -> TransitionCallbackReturn:
        """Run `build` with the parameter values; on a ConfigError undo what it half built and fail with the
        reason (kept in `error`), else set the state `flag`."""
        try:
            try:
                build(self.param_values())
            except BaseException:
                undo()
                raise
        except IsolationMonitorError as exc:
            self.error = str(exc)
            self.get_logger().error(f"{what} failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        setattr(self, flag, True)
        self.error = None
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("configure", self.configure, self.cleanup, "configured")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = self._transition("activate", self.activate, self.deactivate, "active")
        return super().on_activate(state) if result == TransitionCallbackReturn.SUCCESS else result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.configured = False
        self.cleanup()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().error(f"error in a transition from {state.label}: releasing everything")
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        if self.active:
            self.active = False
            self.deactivate()
        if self.configured:
            self.configured = False
            self.cleanup()

    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active' or 'finalized'."""
        return self._state_machine.current_state[1]

    def start(self) -> None:
        """Configure and activate if `autostart` (ConfigError with the reason when a transition fails)."""
        if not self.get_parameter("autostart").value:
            self.get_logger().info(f"unconfigured: waiting for a lifecycle manager (ros2 lifecycle set "
                                   f"{self.get_fully_qualified_name()} configure), or start with -p autostart:=true")
            return
        for what, trigger in (("configure", self.trigger_configure), ("activate", self.trigger_activate)):
            if trigger() != TransitionCallbackReturn.SUCCESS:
                raise ConfigError(f"{self.get_name()}: {what} failed: {self.error or 'see the log'}")

    def close(self) -> None:
        """Orderly end before the node is destroyed: the shutdown transition (outputs say so, e.g. the interlock
        False) unless already finalized. Idempotent. Stopped in the middle of a transition (a signal during
        configure), the state machine refuses a shutdown: then what was built is released directly."""
        if self.lifecycle_state != "finalized":
            try:
                self.trigger_shutdown()
            except rclpy_implementation.RCLError:
                self._release()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()
        # rclpy 7 leaves the lifecycle state machine holding the node handle: the node would stay in the graph
        self._state_machine.destroy_when_not_in_use()

    # -- services ------------------------------------------------------------------------------------------
    def _on_reload(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """~/reload_facility: check the facility file, then reconfigure (a bad file changes nothing)."""
        from .model_node import facility_from_param

        path = self.get_parameter("facility_file").value
        try:
            facility = facility_from_param(path)
        except IsolationMonitorError as exc:
            response.success, response.message = False, f"facility file refused, nothing changed: {exc}"
            return response
        if not self.configured:
            response.success = True
            response.message = f"{self.lifecycle_state}: the facility is loaded at configure"
            return response
        was_active = self.active
        steps = [self.trigger_deactivate] if was_active else []
        steps += [self.trigger_cleanup, self.trigger_configure] + ([self.trigger_activate] if was_active else [])
        for trigger in steps:
            if trigger() != TransitionCallbackReturn.SUCCESS:
                response.success = False
                response.message = f"reload failed in {trigger.__name__}: {self.error or 'see the log'}"
                return response
        response.success = True
        response.message = f"reloaded {facility.name} from {path or 'the bundled reference facility'}"
        self.get_logger().info(response.message)
        return response


def init_context(args: Sequence[str], domain_id: int | None = None) -> Context:
    """A fresh, initialised rclpy Context without rclpy's signal handlers (callers handle Ctrl-C themselves).

    A parameter file ROS cannot parse becomes a ConfigError naming it instead of an RCLError traceback.
    """

    context = Context()
    try:
        rclpy.init(args=list(args), context=context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as exc:
        detail = str(exc).split("Error:", 1)[-1].split(", at ")[0].strip()
        raise ConfigError(f"ROS arguments {' '.join(args[1:])!r} refused: {detail}") from None
    from .paramfile import remember_args

    remember_args(context, args)  # so the managed nodes apply files and -p values in the order given
    return context


def new_executor(context: Context) -> SingleThreadedExecutor:
    """A SingleThreadedExecutor built with stop signals held back: a Ctrl-C landing inside rclpy's constructor would
    leave a half-built executor whose `__del__` prints a traceback; here it is raised once the executor is whole."""
    with interrupts.deferred():
        return SingleThreadedExecutor(context=context)


def run_node(factory: Callable[..., Node], args: Sequence[str] | None = None) -> int:
    """Console-script body: init an explicit Context, build the node (and start it: configure, activate unless
    `autostart` is false), spin until Ctrl-C, end with the shutdown transition, shut down cleanly.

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
            start = getattr(node, "start", None)
            if start is not None:
                start()
        except (IsolationMonitorError, ParameterException) as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        executor = new_executor(context)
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
