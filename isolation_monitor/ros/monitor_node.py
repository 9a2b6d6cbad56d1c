"""deviation_monitor: grades and diagnoses each identified window; /diagnostics and the isolation_ok interlock.

Subscribes to the identifier's window documents (io/schema.py) and the model's predicted modes, and grades each
window with core.monitor.service.MonitorService, the object `analyze` runs (assessment; diagnosis: which support
changed, a bridge, a payload change, a sensor fault; effectiveness; history). Publishes a DiagnosticArray every
`diagnostics_period_s` (node clock, so sim time works). The `deviation_monitor: isolation effectiveness` status
grades the measured floor-to-block ratio of the latest shaker-on window against the requirement.

The interlock (docs/DESIGN.md, the contract): `isolation_ok` every `interlock_period_s` on the steady clock and at
once on a change, with a deadline and liveliness lease of `interlock_deadline_s`; true only while active, graded
OK and not stale (`MonitorService.interlock`), with sensor data flowing (the identifier's status, within
`input_timeout_s`) and not simulated (unless `accept_simulated`), else false with the reason in the
`deviation_monitor: interlock` status that accompanies every message. False once more before any orderly end.
Services: `~/rebaseline` (accept the present state as the new normal) and `~/reload_facility`.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger

from ..core.errors import IsolationMonitorError
from ..core.limits import PERIOD_S
from ..core.model.rigid_body import RigidBodyModel
from ..core.monitor.assess import Thresholds
from ..core.monitor.diagnosis import Diagnosis
from ..core.monitor.interlock_rule import InterlockState, combine, input_condition, not_ok
from ..core.monitor.service import MonitorService, diagnosis_config, thresholds_from
from ..core.results import SIMULATED_TAG, Level, Status
from ..interlock_client import DEFAULT_DEADLINE_S
from ..io.history import HistoryFile
from ..io.schema import window_from_json
from ..status_names import (
    DATA_AGE_KEY,
    DEADLINE_KEY,
    DUPLICATE_NODES_KEY,
    IDENTIFIER_STATUS_NAME,
    INTERLOCK_STATUS_NAME,
    ISOLATION_OK_KEY,
    MONITOR_NODE,
    PERIOD_KEY,
    REASON_KEY,
    SIMULATED_KEY,
)
from ..topics import CLOCK_TOPIC, DIAGNOSTICS_TOPIC, ISOLATION_OK_TOPIC, PREDICTED_TOPIC, WINDOW_TOPIC
from .common import (
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    ParamSpec,
    ShellNode,
    interlock_qos,
    positive,
    require,
    run_node,
    sensor_qos,
    status_prefix,
    topic_names,
    within,
)
from .convert import diagnostic_array, msg_to_table
from .model_node import FACILITY_PARAM, facility_from_param

_THRESHOLD_HELP = {
    "frequency_warn_pct": "frequency deviation |f_id - f_pred| / f_pred above which a mode is WARN, %",
    "frequency_error_pct": "frequency deviation above which a mode is ERROR, %",
    "frequency_sigma": "a frequency deviation counts only if it is also this many 1-sigma of the window's own "
                       "estimate (0: off)",
    "mac_warn": "MAC (on sensor-point shapes) below which a mode is WARN",
    "mac_error": "MAC below which a mode is ERROR",
    "mac_window_s": "the MAC limits hold for windows this long; a shorter window's 1 - MAC limits grow as this / "
                    "its length (its shapes scatter more), s (0: fixed limits)",
    "damping_warn_pct": "damping change |z_id - z_pred| / z_pred above which a mode is WARN, % (0: off)",
    "damping_error_pct": "damping change above which a mode is ERROR, % (0: off)",
    "damping_sigma": "a damping change counts only if it is also this many 1-sigma of the window's own estimate "
                     "(0: off)",
    "missing_level": "level of a predicted mode not identified in a window: OK, WARN or ERROR",
    "pair_max_deviation_pct": "identified and predicted modes further apart than this are never paired, %",
    "pair_min_mac": "identified and predicted modes whose MAC is below this are never paired",
    "pair_group_span_pct": "a pole whose own-shape MAC is below pair_min_mac pairs with a close group's mode only "
                           "within the group's frequency span widened by this, % (0: the subspace MAC alone admits)",
    "pair_range_margin_pct": "a pole pairs with a mode only within the frequencies one physical change of the "
                             "block can reach, widened by this (the model's own error), %",
    "gap_warn_pct": "share of a sensor's samples missing above which the sensor is WARN, %",
    "gap_error_pct": "share of a sensor's samples missing above which the sensor is ERROR, % (a sensor "
                     "rejected by identification is always ERROR)",
    "max_frequency_hz": "an identified mode above this means a bridged isolation, Hz (0: the facility's limit)",
    "close_modes_pct": "predicted modes closer than this are graded on the shape subspace they span (their "
                       "identified shapes may mix), % (0: off)",
    "bridge_max_std_pct": "a mode above max_frequency_hz is ERROR only if its frequency uncertainty (1-sigma) "
                          "is at most this, % (a vaguer one: WARN; 0: always ERROR)",
}


# The ranges ROS enforces (and `ros2 param describe` shows); the relations between thresholds are checked by
# core Thresholds (e.g. mac_error <= mac_warn).
_THRESHOLD_RANGE = {
    "frequency_warn_pct": (0.0, 100.0), "frequency_error_pct": (0.0, 100.0), "frequency_sigma": (0.0, 100.0),
    "mac_warn": (0.0, 1.0), "mac_error": (0.0, 1.0), "damping_warn_pct": (0.0, 10000.0),
    "damping_error_pct": (0.0, 10000.0), "pair_max_deviation_pct": (0.0, 100.0), "pair_min_mac": (0.0, 1.0),
    "pair_group_span_pct": (0.0, 100.0), "pair_range_margin_pct": (0.0, 100.0),
    "gap_warn_pct": (0.0, 100.0), "gap_error_pct": (0.0, 100.0), "max_frequency_hz": (0.0, 10000.0),
    "close_modes_pct": (0.0, 100.0), "bridge_max_std_pct": (0.0, 100.0),
}


def _threshold_specs() -> tuple[ParamSpec, ...]:
    defaults = Thresholds()
    out = []
    for f in fields(Thresholds):
        value = getattr(defaults, f.name)
        default = value.name if isinstance(value, Level) else float(value)
        low, high = _THRESHOLD_RANGE.get(f.name, (None, None))
        out.append(ParamSpec(f.name, default, _THRESHOLD_HELP[f.name], low=low, high=high))
    return tuple(out)


class DeviationMonitorNode(ShellNode):
    """Thin shell around core MonitorService: windows in, statuses and the interlock out."""

    DEFAULT_NAME = MONITOR_NODE
    PARAMS = (
        FACILITY_PARAM,
        *_threshold_specs(),
        ParamSpec("stale_timeout_s", 900.0, "no window for this long (node clock) turns every status STALE, s",
                  limit=PERIOD_S),
        ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics publication (node clock), s",
                  limit=PERIOD_S),
        ParamSpec("interlock_period_s", 1.0, "period of the isolation_ok heartbeat (steady clock), s", low=0.05,
                  high=60.0, read_only=True),
        ParamSpec("interlock_deadline_s", DEFAULT_DEADLINE_S, "isolation_ok QoS deadline and liveliness lease: "
                  "consumers treat the interlock as not OK when no message came for this long, s (at least 2 "
                  "periods)", low=0.1,
                  high=600.0, read_only=True),
        ParamSpec("input_timeout_s", 2.0, "the interlock is false when the identifier's status or its newest "
                  "sensor sample is older than this, s (0: not watched, for a monitor fed windows only)", low=0.0,
                  high=3600.0),
        ParamSpec("accept_simulated", False, "whether windows of simulated data may set the interlock true (a "
                  "simulation's own monitor); false: they make it false"),
        ParamSpec("hardware_id", "", "hardware_id of the statuses; empty: the facility name"),
        ParamSpec("diagnosis_reference", "baseline", "what the diagnosis compares with: 'baseline' (learnt from "
                  "the first 6 h of windows, for continuous monitoring) or 'model' (the model itself: a validated "
                  "model, simulation)"),
        ParamSpec("false_alarm_days", 365.0, "the diagnosis' alarm limits allow one false alarm per this many "
                  "days of windows, days", low=0.001, high=1e6),
        ParamSpec("history_file", "", "SQLite file of windows and diagnoses (created if missing, one per "
                  "facility): the diagnosis resumes its baseline and charts from it after a restart; empty: none",
                  read_only=True),
        ParamSpec("window_topic", WINDOW_TOPIC, "identified windows (std_msgs/String JSON)", read_only=True),
        ParamSpec("predicted_topic", PREDICTED_TOPIC, "predicted modes (Float64MultiArray)", read_only=True),
        ParamSpec("isolation_ok_topic", ISOLATION_OK_TOPIC, "interlock output (std_msgs/Bool, periodic, with "
                  "deadline and liveliness)", read_only=True),
        ParamSpec("diagnostics_topic", DIAGNOSTICS_TOPIC, "diagnostics output, and the identifier's status input",
                  read_only=True),
    )

    def __init__(self, name: str | None = None, **kwargs: Any) -> None:
        self.service: MonitorService | None = None
        self._ok_pub = self._diag_pub = self._heartbeat_timer = self._diag_timer = None
        self._subs: list = []
        self._state = not_ok("not configured")
        self._published: bool | None = None
        self._ending: str | None = None
        self._graph = InterlockState(True, "")
        self._duplicates: tuple[str, ...] = ()
        self.windows = 0
        self.diagnosis: Diagnosis | None = None  # the latest
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        super().__init__(name or self.DEFAULT_NAME, **kwargs)
        self.create_service(Trigger, "~/rebaseline", self._on_rebaseline)

    # -- parameters ----------------------------------------------------------------------------------------
    def validate(self, values: Mapping[str, Any]) -> None:
        thresholds_from(values)
        positive(values, "stale_timeout_s", "diagnostics_period_s", "interlock_period_s", "interlock_deadline_s")
        # a timer's period counts int64 ns
        within(values, PERIOD_S, "stale_timeout_s", "diagnostics_period_s", "interlock_period_s",
               "interlock_deadline_s")
        require(values["interlock_deadline_s"] >= 2 * values["interlock_period_s"],
                f"interlock_deadline_s ({values['interlock_deadline_s']:g} s) must be at least twice "
                f"interlock_period_s ({values['interlock_period_s']:g} s): one late heartbeat would trip it")
        topic_names(values, "window_topic", "predicted_topic", "isolation_ok_topic", "diagnostics_topic")
        facility_from_param(values["facility_file"])
        require(values["diagnosis_reference"] in ("baseline", "model"),
                f"diagnosis_reference must be 'baseline' or 'model', got {values['diagnosis_reference']!r}")
        diagnosis_config(values["diagnosis_reference"], false_alarm_days=values["false_alarm_days"])

    def apply(self, values: Mapping[str, Any], changed: set[str]) -> None:
        self.stale_timeout = Duration(seconds=values["stale_timeout_s"])
        self.input_timeout_s = float(values["input_timeout_s"])
        self.accept_simulated = bool(values["accept_simulated"])
        diagnosis = diagnosis_config(values["diagnosis_reference"], false_alarm_days=values["false_alarm_days"])
        if "facility_file" in changed:
            self._build_service(values, starting=False)
        else:
            self.service.thresholds = thresholds_from(values)
            if "hardware_id" in changed:
                self.service.set_hardware_id(values["hardware_id"])
            if changed & {"diagnosis_reference", "false_alarm_days"}:
                self.service.set_diagnosis(diagnosis)
                self._restore(starting=False)
        if changed & {"facility_file", "hardware_id"}:
            self._fresh = False  # nothing graded against this facility yet: the service says so
        if "diagnostics_period_s" in changed and self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(values["diagnostics_period_s"], self._tick)
        self._update_interlock()

    def _build_service(self, values: Mapping[str, Any], starting: bool) -> None:
        model = RigidBodyModel.from_facility(facility_from_param(values["facility_file"]))
        diagnosis = diagnosis_config(values["diagnosis_reference"], false_alarm_days=values["false_alarm_days"])
        self.service = MonitorService(model, thresholds_from(values), diagnosis, self._history(model, starting),
                                      hardware_id=values["hardware_id"])
        self._restore(starting)

    def _history(self, model: RigidBodyModel, starting: bool) -> HistoryFile | None:
        """The history file of this facility, if configured; at configure an unusable file fails the transition."""
        path = self.get_parameter("history_file").value
        if not path:
            return None
        try:
            return HistoryFile(path, model.facility.name)
        except IsolationMonitorError as exc:
            if starting:
                raise
            self.get_logger().error(f"history not used: {exc}")
            return None

    def _restore(self, starting: bool) -> None:
        """Resume the diagnosis from the history; at configure an unreadable history fails the transition."""
        try:
            n = self.service.restore()
        except IsolationMonitorError as exc:
            if starting:
                raise
            self.get_logger().error(f"diagnosis starts afresh: {exc}")
        else:
            if self.service.history is not None:
                self.get_logger().info(f"diagnosis resumed from {n} windows in {self.service.history.path}")

    # -- lifecycle -----------------------------------------------------------------------------------------
    def configure(self, values: Mapping[str, Any]) -> None:
        self._ending = None
        self._fresh = False
        self._last_window: Time | None = None  # node-clock time of the last window
        self._last_key: tuple[float, float] | None = None
        self._redelivered: tuple[float, float] | None = None
        self._simulated = False
        self._ident_heard: float | None = None  # monotonic time the identifier's status last arrived
        self._ident_data_age: float | None = None
        self._last_beat: float | None = None
        self._clock_heard: float | None = None  # monotonic time the last /clock message arrived (use_sim_time)
        self._graph = InterlockState(True, "")  # one publisher of isolation_ok: this node's (checked every beat)
        self._duplicates: tuple[str, ...] = ()  # node names held by more than one node in this namespace
        self.stale_timeout = Duration(seconds=values["stale_timeout_s"])
        self.input_timeout_s = float(values["input_timeout_s"])
        self.accept_simulated = bool(values["accept_simulated"])
        self.period_s, self.deadline_s = float(values["interlock_period_s"]), float(values["interlock_deadline_s"])
        self._build_service(values, starting=True)
        # the interlock and its reason live from configure to cleanup: false while inactive, not silent
        self._ok_pub = self.create_publisher(Bool, values["isolation_ok_topic"], interlock_qos(self.deadline_s))
        self._diag_pub = self.create_publisher(DiagnosticArray, values["diagnostics_topic"], DIAGNOSTICS_QOS)
        self._heartbeat_timer = self.create_timer(self.period_s, self._heartbeat, clock=self._steady)
        self._update_interlock(force=True)

    def activate(self, values: Mapping[str, Any]) -> None:
        self._ident_heard = None  # the data flow must be seen anew
        self._redelivered = self._last_key  # what the latched window topic may hand over again
        self._subs = [
            self.create_subscription(String, values["window_topic"], self._on_window, LATCHED_QOS),
            self.create_subscription(Float64MultiArray, values["predicted_topic"], self._on_predicted, LATCHED_QOS),
            self.create_subscription(DiagnosticArray, values["diagnostics_topic"], self._on_diagnostics,
                                     DIAGNOSTICS_QOS)]
        if self.get_parameter("use_sim_time").value:  # which clock stopped, when it does: said by name
            self._clock_heard = None
            self._subs.append(self.create_subscription(ClockMsg, CLOCK_TOPIC, self._on_clock, sensor_qos()))
        self._diag_timer = self.create_timer(values["diagnostics_period_s"], self._tick)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)
        self._update_interlock()
        return result

    def deactivate(self) -> None:
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        if self._ok_pub is not None:
            self._update_interlock(force=True)  # False: inactive

    def cleanup(self) -> None:
        if self._ok_pub is not None:
            self._state = not_ok(self._ending or "monitor not configured (cleaned up)")
            self._publish_interlock(wait=True)
            self.destroy_publisher(self._ok_pub)
            self._ok_pub = None
        if self._heartbeat_timer is not None:
            self.destroy_timer(self._heartbeat_timer)
            self._heartbeat_timer = None
        if self._diag_pub is not None:
            self.destroy_publisher(self._diag_pub)
            self._diag_pub = None
        self.service = None

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._ending = "monitor shutting down"
        return super().on_shutdown(state)

    # -- services ------------------------------------------------------------------------------------------
    def _on_rebaseline(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """~/rebaseline: the diagnosis accepts the present state as the new normal (MonitorService.rebaseline)."""
        if self.service is None:
            response.success, response.message = False, f"{self.lifecycle_state}: configure the node first"
            return response
        try:
            after = self.service.rebaseline()
        except IsolationMonitorError as exc:
            response.success, response.message = False, str(exc)
            return response
        since = "the start" if math.isinf(after) else f"{after:.1f} s (data time)"
        response.success = True
        response.message = (f"re-baselined: the diagnosis learns its new baseline from the windows after {since} "
                            f"({self.service.diagnoser.config.baseline.min_windows} windows)")
        self.get_logger().warning(response.message)
        self._publish_diagnostics()
        return response

    # -- inputs --------------------------------------------------------------------------------------------
    def _on_predicted(self, msg: Float64MultiArray) -> None:
        try:
            table = msg_to_table(msg)
            self.service.update_predicted(table.column("frequency_hz"), table.column("damping_ratio"),
                                          table.sensor_shapes())
        except IsolationMonitorError as exc:
            self.get_logger().error(f"ignoring predicted modes: {exc}")
            return
        self.get_logger().info("predicted modes updated: "
                               + ", ".join(f"{f:.3f} Hz" for f in self.service.reference.frequency_hz))

    def _on_window(self, msg: String) -> None:
        try:
            window, shapes = window_from_json(msg.data)
        except IsolationMonitorError as exc:
            self.get_logger().error(f"ignoring window: {exc}")
            return
        key = (window.start_s, window.end_s)
        redelivered, self._redelivered = self._redelivered, None
        if key == redelivered:  # the latched window again, after a re-activation: graded already
            return
        try:
            graded = self.service.grade(window, shapes)
        except IsolationMonitorError as exc:
            self.get_logger().error(f"ignoring window: {exc}")
            return
        self._last_key = key
        for note in graded.notes:
            self.get_logger().warning(note)
        for text in filter(None, (graded.not_stored, graded.cannot_grade and f"cannot grade: {graded.cannot_grade}")):
            self.get_logger().info(text)
        self._simulated = self._simulated or SIMULATED_TAG in window.tags
        self.windows += 1
        self.diagnosis = graded.diagnosis
        self._last_window = self.get_clock().now()
        self._fresh = True
        # the statuses first, then the interlock they explain (a consumer reading both sees them in that order)
        self._state = self._interlock()
        self._publish_diagnostics()
        self._update_interlock()

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """The identifier's status (same namespace): when its newest sensor sample arrived; whether simulated."""
        name = status_prefix(self) + IDENTIFIER_STATUS_NAME
        for st in msg.status:
            if st.name != name:
                continue
            values = {kv.key: kv.value for kv in st.values}
            try:
                age = float(values[DATA_AGE_KEY])
            except (KeyError, ValueError):
                age = None  # no sample yet (or an identifier that does not report it)
            self._ident_heard, self._ident_data_age = time.monotonic(), age
            self._simulated = self._simulated or values.get(SIMULATED_KEY) == "true"
            self._update_interlock()

    def _on_clock(self, msg: ClockMsg) -> None:
        self._clock_heard = time.monotonic()

    def _clock_condition(self) -> InterlockState:
        """Under use_sim_time the identifier's statuses and windows follow /clock: when its source (the simulator,
        a replay) stops, the reason says so rather than blaming the identifier."""
        if self._clock_heard is None or self.input_timeout_s <= 0:
            return InterlockState(True, "")
        age = time.monotonic() - self._clock_heard
        if age > self.input_timeout_s:
            return not_ok(f"the /clock source stopped: no message on {CLOCK_TOPIC} for {age:.1f} s (limit "
                          f"{self.input_timeout_s:g} s; use_sim_time is set, so the identifier's statuses stopped "
                          f"with it)")
        return InterlockState(True, "")

    # -- outputs -------------------------------------------------------------------------------------------
    def _tick(self) -> None:
        now = self.get_clock().now()
        if self._fresh and self._last_window is not None and now - self._last_window > self.stale_timeout:
            self._fresh = False
            age = (now - self._last_window).nanoseconds * 1e-9
            self.service.stale(f"no identified window for {age:.0f} s")
            self._update_interlock()
        self._publish_diagnostics()

    def _heartbeat(self) -> None:
        """Every beat judges the inputs as they are now: after a stall of this process (SIGSTOP, swapped out) the
        state from before it is never sent again; an input that went quiet meanwhile reads not OK at once (a
        status still queued from before the stall sets it right when it is taken, if it is fresh)."""
        self._last_beat = time.monotonic()
        self._check_graph()
        self._state = self._interlock()
        self._publish_interlock()

    def _check_graph(self) -> None:
        """One interlock, one publisher: a second node publishing this isolation_ok (another monitor in the same
        namespace, with other thresholds or another facility) makes the topic say whatever was published last, so
        both monitors hold it false and say why. Node names held twice in this namespace are reported (a warning,
        and the interlock status' `duplicate node names`): their services and parameters are ambiguous."""
        topic = self._ok_pub.topic_name
        infos = self.get_publishers_info_by_topic(topic)
        if len(infos) > 1:
            who = sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos)
            graph = not_ok(f"{len(infos)} publishers of {topic} ({', '.join(who)}): only one deviation monitor may "
                           f"drive an interlock; stop the others")
        else:
            graph = InterlockState(True, "")
        if graph.ok != self._graph.ok and not graph.ok:
            self.get_logger().error(graph.reason)
        self._graph = graph
        ns = self.get_namespace()
        names = [n for n, space in self.get_node_names_and_namespaces() if space == ns]
        duplicates = tuple(sorted({n for n in names if names.count(n) > 1}))
        if duplicates and duplicates != self._duplicates:
            self.get_logger().warning(f"node name(s) held by more than one node in namespace {ns}: "
                                      f"{', '.join(duplicates)} (their services and parameters are ambiguous)")
        self._duplicates = duplicates

    def _interlock(self) -> InterlockState:
        """The interlock now: every condition of the contract, the first failing one gives the reason."""
        if self.service is None:
            return not_ok(self._ending or "monitor not configured")
        if self._ending:
            return not_ok(self._ending)
        heard = None if self._ident_heard is None else time.monotonic() - self._ident_heard
        data = None if heard is None or self._ident_data_age is None else self._ident_data_age + heard
        simulated = InterlockState(True, "")
        if self._simulated and not self.accept_simulated:
            simulated = not_ok("simulated data reached this monitor (windows tagged 'simulated'); a simulation's "
                               "own monitor sets accept_simulated")
        active = InterlockState(True, "") if self.active else not_ok("monitor inactive (lifecycle: not activated)")
        state = combine(active, self._graph, simulated, self._clock_condition(),
                        input_condition(heard, data, self.input_timeout_s), self.service.interlock)
        if state.ok and self._simulated:
            return InterlockState(True, f"{state.reason} (simulated data)")
        return state

    def _update_interlock(self, force: bool = False) -> None:
        """Re-evaluate; publish at once if the value changed (the heartbeat repeats it)."""
        if self._ok_pub is None:
            return
        state = self._interlock()
        changed = state.ok != self._published
        self._state = state
        if changed or force:
            self._publish_interlock()

    def _interlock_status(self) -> Status:
        hardware = self.service.reference.hardware_id if self.service is not None else ""
        return Status(INTERLOCK_STATUS_NAME, Level.OK if self._state.ok else Level.ERROR, self._state.reason,
                      hardware, {ISOLATION_OK_KEY: str(self._state.ok).lower(), REASON_KEY: self._state.reason,
                                 PERIOD_KEY: f"{self.period_s:g}", DEADLINE_KEY: f"{self.deadline_s:g}",
                                 SIMULATED_KEY: str(self._simulated).lower(),
                                 DUPLICATE_NODES_KEY: ", ".join(self._duplicates)})

    def _publish_interlock(self, wait: bool = False) -> None:
        """The reason (its status on /diagnostics), then the value; `wait`: until subscribers acknowledged it."""
        ok = self._state.ok
        self._diag_pub.publish(diagnostic_array([self._interlock_status()], self.get_clock().now().to_msg(),
                                                status_prefix(self)))
        self._ok_pub.publish(Bool(data=ok))
        if ok != self._published:
            if ok:
                self.get_logger().info(f"isolation_ok = true ({self._state.reason})")
            else:
                self.get_logger().warning(f"isolation_ok = false: {self._state.reason}")
        self._published = ok
        if wait:
            for pub in (self._diag_pub, self._ok_pub):
                pub.wait_for_all_acked(Duration(seconds=1.0))

    def _publish_diagnostics(self) -> None:
        if self._diag_pub is None or self.service is None:
            return
        statuses = (*self.service.statuses, self._interlock_status())
        self._diag_pub.publish(diagnostic_array(statuses, self.get_clock().now().to_msg(), status_prefix(self),
                                                simulated=self._simulated))

    @property
    def statuses(self) -> tuple[Status, ...]:
        return self.service.statuses

    @property
    def thresholds(self) -> Thresholds:
        return self.service.thresholds

    @property
    def isolation_ok(self) -> bool:
        return bool(self._published)

    @property
    def interlock(self) -> InterlockState:
        """The interlock as last published (value and reason)."""
        return self._state


def main(args: list[str] | None = None) -> int:
    return run_node(DeviationMonitorNode, args)


if __name__ == "__main__":
    sys.exit(main())
