"""deviation_monitor: grades and diagnoses each identified window; /diagnostics and isolation_ok.

Subscribes to the identifier's window documents (io/schema.py) and the model's predicted modes, and grades each
window with core.monitor.service.MonitorService, the object `analyze` runs (assessment; diagnosis: which support
changed, a bridge, a payload change, a sensor fault; effectiveness; history). Publishes a DiagnosticArray every
`diagnostics_period_s` (node clock, so sim time works) and the latched `isolation_ok` interlock, which is false on
ERROR, on a mode above the frequency limit (bridged isolation), when the diagnosis says so, when stale, and before
the first window. The `isolation_monitor: isolation effectiveness` status grades the measured floor-to-block ratio
of the latest shaker-on window against the requirement, and says so when the data are ambient or not measured.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.time import Time
from rclpy.timer import Timer
from std_msgs.msg import Bool, Float64MultiArray, String

from ..core.errors import IsolationMonitorError
from ..core.limits import PERIOD_S
from ..core.model.rigid_body import RigidBodyModel
from ..core.monitor.assess import Thresholds
from ..core.monitor.diagnosis import Diagnosis
from ..core.monitor.service import MonitorService, diagnosis_config, thresholds_from
from ..core.results import Level, Status
from ..io.history import HistoryFile
from ..io.schema import window_from_json
from ..topics import DIAGNOSTICS_TOPIC, ISOLATION_OK_TOPIC, WINDOW_TOPIC
from .common import (
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    ParamSpec,
    ShellNode,
    positive,
    require,
    run_node,
    topic_names,
    within,
)
from .convert import diagnostic_array, msg_to_table
from .model_node import FACILITY_PARAM, PREDICTED_TOPIC, facility_from_param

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
    "gap_warn_pct": "share of a sensor's samples missing above which the sensor is WARN, %",
    "gap_error_pct": "share of a sensor's samples missing above which the sensor is ERROR, % (a sensor "
                     "rejected by identification is always ERROR)",
    "max_frequency_hz": "an identified mode above this means a bridged isolation, Hz (0: the facility's limit)",
    "close_modes_pct": "predicted modes closer than this are graded on the shape subspace they span (their "
                       "identified shapes may mix), % (0: off)",
    "bridge_max_std_pct": "a mode above max_frequency_hz is ERROR only if its frequency uncertainty (1-sigma) "
                          "is at most this, % (a vaguer one: WARN; 0: always ERROR)",
}


def _threshold_specs() -> tuple[ParamSpec, ...]:
    defaults = Thresholds()
    out = []
    for f in fields(Thresholds):
        value = getattr(defaults, f.name)
        default = value.name if isinstance(value, Level) else float(value)
        out.append(ParamSpec(f.name, default, _THRESHOLD_HELP[f.name]))
    return tuple(out)


class DeviationMonitorNode(ShellNode):
    """Thin shell around core MonitorService: windows in, statuses and the interlock out."""

    DEFAULT_NAME = "deviation_monitor"
    PARAMS = (
        FACILITY_PARAM,
        *_threshold_specs(),
        ParamSpec("stale_timeout_s", 900.0, "no window for this long (node clock) turns every status STALE, s"),
        ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics publication (node clock), s"),
        ParamSpec("hardware_id", "", "hardware_id of the statuses; empty: the facility name"),
        ParamSpec("diagnosis_reference", "baseline", "what the diagnosis compares with: 'baseline' (learnt from "
                  "the first 6 h of windows, for continuous monitoring) or 'model' (the model itself: a validated "
                  "model, simulation)"),
        ParamSpec("false_alarm_days", 365.0, "the diagnosis' alarm limits allow one false alarm per this many "
                  "days of windows, days"),
        ParamSpec("history_file", "", "SQLite file of windows and diagnoses (created if missing, one per "
                  "facility): the diagnosis resumes its baseline and charts from it after a restart; empty: none",
                  read_only=True),
        ParamSpec("window_topic", WINDOW_TOPIC, "identified windows (std_msgs/String JSON)", read_only=True),
        ParamSpec("predicted_topic", PREDICTED_TOPIC, "predicted modes (Float64MultiArray)", read_only=True),
        ParamSpec("isolation_ok_topic", ISOLATION_OK_TOPIC, "interlock output (std_msgs/Bool, latched)",
                  read_only=True),
        ParamSpec("diagnostics_topic", DIAGNOSTICS_TOPIC, "diagnostics output", read_only=True),
    )

    def __init__(self, name: str | None = None, **kwargs: Any) -> None:
        super().__init__(name or self.DEFAULT_NAME, **kwargs)
        values = self.param_values()
        self._isolation_ok: bool | None = None
        self._last_window: Time | None = None  # node-clock time of the last window
        self._fresh = False
        self.windows = 0
        self.diagnosis: Diagnosis | None = None  # the latest
        self._history_path = values["history_file"]
        self._diag_pub = self.create_publisher(DiagnosticArray, values["diagnostics_topic"], DIAGNOSTICS_QOS)
        self._ok_pub = self.create_publisher(Bool, values["isolation_ok_topic"], LATCHED_QOS)
        self._timer: Timer | None = None
        self.apply(values, set(values))  # creates self.service
        self.create_subscription(String, values["window_topic"], self._on_window, LATCHED_QOS)
        self.create_subscription(Float64MultiArray, values["predicted_topic"], self._on_predicted, LATCHED_QOS)

    # -- parameters ----------------------------------------------------------------------------------------
    def validate(self, values: Mapping[str, Any]) -> None:
        thresholds_from(values)
        positive(values, "stale_timeout_s", "diagnostics_period_s")
        within(values, PERIOD_S, "stale_timeout_s", "diagnostics_period_s")  # a timer's period counts int64 ns
        topic_names(values, "window_topic", "predicted_topic", "isolation_ok_topic", "diagnostics_topic")
        facility_from_param(values["facility_file"])
        require(values["diagnosis_reference"] in ("baseline", "model"),
                f"diagnosis_reference must be 'baseline' or 'model', got {values['diagnosis_reference']!r}")
        diagnosis_config(values["diagnosis_reference"], false_alarm_days=values["false_alarm_days"])

    def apply(self, values: Mapping[str, Any], changed: set[str]) -> None:
        self.stale_timeout = Duration(seconds=values["stale_timeout_s"])
        diagnosis = diagnosis_config(values["diagnosis_reference"], false_alarm_days=values["false_alarm_days"])
        starting = not hasattr(self, "service")
        if starting or "facility_file" in changed:
            model = RigidBodyModel.from_facility(facility_from_param(values["facility_file"]))
            self.service = MonitorService(model, thresholds_from(values), diagnosis, self._history(model, starting),
                                          hardware_id=values["hardware_id"])
            self._restore(starting)
        else:
            self.service.thresholds = thresholds_from(values)
            if "hardware_id" in changed:
                self.service.set_hardware_id(values["hardware_id"])
            if changed & {"diagnosis_reference", "false_alarm_days"}:
                self.service.set_diagnosis(diagnosis)
                self._restore(starting=False)
        if changed & {"facility_file", "hardware_id"}:
            self._fresh = False
            self._publish_ok(False)  # nothing graded against this facility yet
        if "diagnostics_period_s" in changed:
            if self._timer is not None:
                self.destroy_timer(self._timer)
            self._timer = self.create_timer(values["diagnostics_period_s"], self._tick)

    def _history(self, model: RigidBodyModel, starting: bool) -> HistoryFile | None:
        """The history file of this facility, if configured; at start-up an unusable file stops the node."""
        if not self._history_path:
            return None
        try:
            return HistoryFile(self._history_path, model.facility.name)
        except IsolationMonitorError as exc:
            if starting:
                raise
            self.get_logger().error(f"history not used: {exc}")
            return None

    def _restore(self, starting: bool) -> None:
        """Resume the diagnosis from the history; at start-up an unreadable history stops the node."""
        try:
            n = self.service.restore()
        except IsolationMonitorError as exc:
            if starting:
                raise
            self.get_logger().error(f"diagnosis starts afresh: {exc}")
        else:
            if self.service.history is not None:
                self.get_logger().info(f"diagnosis resumed from {n} windows in {self._history_path}")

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
            graded = self.service.grade(*window_from_json(msg.data))
        except IsolationMonitorError as exc:
            self.get_logger().error(f"ignoring window: {exc}")
            return
        for note in graded.notes:
            self.get_logger().warning(note)
        for text in filter(None, (graded.not_stored, graded.cannot_grade and f"cannot grade: {graded.cannot_grade}")):
            self.get_logger().info(text)
        self.windows += 1
        self.diagnosis = graded.diagnosis
        self._last_window = self.get_clock().now()
        self._fresh = True
        self._publish_ok(graded.isolation_ok)
        self._publish_diagnostics()

    # -- outputs -------------------------------------------------------------------------------------------
    def _tick(self) -> None:
        now = self.get_clock().now()
        if self._fresh and self._last_window is not None and now - self._last_window > self.stale_timeout:
            self._fresh = False
            age = (now - self._last_window).nanoseconds * 1e-9
            self.service.stale(f"no identified window for {age:.0f} s")
            self._publish_ok(False)
        self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        self._diag_pub.publish(diagnostic_array(self.service.statuses, self.get_clock().now().to_msg()))

    def _publish_ok(self, ok: bool) -> None:
        if ok != self._isolation_ok:
            self._isolation_ok = ok
            self._ok_pub.publish(Bool(data=ok))
            if ok:
                self.get_logger().info("isolation_ok = true")
            else:
                self.get_logger().warning("isolation_ok = false")

    @property
    def statuses(self) -> tuple[Status, ...]:
        return self.service.statuses

    @property
    def thresholds(self) -> Thresholds:
        return self.service.thresholds

    @property
    def isolation_ok(self) -> bool:
        return bool(self._isolation_ok)


def main(args: list[str] | None = None) -> int:
    return run_node(DeviationMonitorNode, args)


if __name__ == "__main__":
    sys.exit(main())
