"""modal_identifier: facility Imu topics in, identified modes (+ uncertainties) and data quality out.

Three stages, so that a window's identification never holds up the reception of samples:
  1. the sensor subscriptions are raw and never run by the executor (`PolledGroup`): DDS keeps up to
     `reader_buffer_s` of messages per sensor in the reader;
  2. every `pump_period_s` a pump thread takes all of them at once, decodes them with numpy at fixed CDR offsets
     and hands them to the core WindowStream (the object `analyze` feeds), which aligns the sensors by header
     stamp into uniform rows, restarts the pipeline after a gap longer than a window, and hands the rows to its
     worker (one executor pass per message cost more CPU than everything else together);
  3. the worker (a child process by default, so even the GIL is not shared; or a thread) runs the core
     ModalPipeline and returns each finished window, which the pump publishes (io/schema.py).
Memory is bounded: the backlog waiting for the worker is capped at `max_backlog_s` of data (rows beyond it are
dropped and counted). The shaker's state (`std_msgs/Bool` running, `std_msgs/String` phase) tags windows
(`shaker_policy`). The facility's floor sensors, if any, are received and aligned like the block sensors; the
pipeline keeps them out of the identification and measures each window's floor-to-block ratio from them.
Once a simulator has announced itself on `isolation_monitor/sim_truth`, every window is tagged `simulated` and the
status says so (until the node is cleaned up). A managed node: configure builds the stream and its worker,
activate subscribes and starts the pump, deactivate stops both.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Float64MultiArray, String

from ..core import limits
from ..core.frames import frame_problem
from ..core.model.rigid_body import RigidBodyModel
from ..core.oma.align import SensorChunk
from ..core.oma.pipeline import PipelineConfig
from ..core.oma.shaker import SHAKER_POLICIES
from ..core.oma.stream import WindowStream
from ..core.oma.worker import KINDS as WORKERS
from ..core.results import SIMULATED_TAG, Level, Status, WindowResult
from ..core.settings import RunSettings
from ..io.imu_cdr import decode_many
from ..io.layout import identified_table
from ..io.schema import window_to_json
from ..status_names import DATA_AGE_KEY, IDENTIFIER_NODE, IDENTIFIER_STATUS_NAME, SIMULATED_KEY
from ..topics import (
    DIAGNOSTICS_TOPIC,
    IDENTIFIED_TOPIC,
    SHAKER_PHASE_TOPIC,
    SHAKER_RUNNING_TOPIC,
    SIM_TRUTH_TOPIC,
    WINDOW_TOPIC,
)
from .common import (
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    STATE_QOS,
    ParamSpec,
    PolledGroup,
    ShellNode,
    positive,
    qos_mismatch,
    require,
    run_node,
    sensor_qos,
    status_prefix,
    take_all,
    topic_names,
    within,
)
from .convert import diagnostic_array, frame_id_of, table_to_msg
from .model_node import FACILITY_PARAM, facility_from_param

IMU_TYPE = "sensor_msgs/msg/Imu"  # what a sensor topic must carry (DDS never delivers another type to us)

RATE_TOLERANCE = 0.05  # a sensor whose stamps advance more than 5 % off rate_hz is reported (wrong rate_hz?)


def pipeline_config(values: Mapping[str, Any]) -> PipelineConfig:
    """The core PipelineConfig for these parameter values (ConfigError on bad ones)."""
    return PipelineConfig(window_s=float(values["window_s"]), overlap=float(values["overlap"]))


def reader_depth(values: Mapping[str, Any]) -> int:
    """History depth of a sensor reader: `qos_depth`, or (0) `reader_buffer_s` of samples at `rate_hz`."""
    return int(values["qos_depth"]) or max(10, math.ceil(values["reader_buffer_s"] * values["rate_hz"]))


class ModalIdentifierNode(ShellNode):
    """Thin shell around core WindowStream with lossless, bounded-memory reception."""

    DEFAULT_NAME = IDENTIFIER_NODE
    PARAMS = (
        replace(FACILITY_PARAM, read_only=True),
        ParamSpec("rate_hz", 200.0, "nominal accelerometer rate, Hz (stamps are aligned onto this grid)",
                  read_only=True, limit=limits.RATE_HZ),
        ParamSpec("window_s", 600.0, "identification window length, s of data", read_only=True,
                  limit=limits.WINDOW_S),
        ParamSpec("overlap", 0.5, "overlap of consecutive windows, fraction in [0, 0.95]", read_only=True,
                  limit=limits.OVERLAP),
        ParamSpec("max_delay_s", 1.0, "data time to wait for a late or silent sensor before its samples count as "
                  "missing (NaN), s", read_only=True, limit=limits.DELAY_S),
        ParamSpec("sensor_reliable", False, "subscribe to sensors RELIABLE instead of sensor-data (best effort)",
                  read_only=True),
        ParamSpec("qos_depth", 0, "history depth of the sensor subscriptions (0: reader_buffer_s of samples)",
                  read_only=True, limit=limits.QOS_DEPTH),
        ParamSpec("reader_buffer_s", 2.0, "with qos_depth 0: seconds of samples each sensor reader holds until the "
                  "pump takes them, s", read_only=True, low=0.1, high=60.0),
        ParamSpec("worker", "process", "where identification runs: 'process' (own CPU, no GIL sharing) or "
                  "'thread'", read_only=True),
        ParamSpec("pump_period_s", 0.1, "how often received samples are taken, decoded, aligned and handed on, s "
                  "(at most reader_buffer_s / 4 unless qos_depth is set)", limit=limits.PERIOD_S),
        ParamSpec("max_backlog_s", 120.0, "rows arriving while this much data waits for identification are dropped "
                  "and counted (the worker cannot keep up), s", limit=limits.BACKLOG_S),
        ParamSpec("silence_timeout_s", 2.0, "a sensor with no message for this long (wall clock) is reported "
                  "silent in the identifier status, s", limit=limits.PERIOD_S),
        ParamSpec("shaker_policy", "tag", "windows and the shaker: 'tag' (assess all, tagged), 'skip_running' "
                  "(ambient only) or 'only_running'"),
        ParamSpec("shaker_running_topic", SHAKER_RUNNING_TOPIC, "shaker running state (std_msgs/Bool)",
                  read_only=True),
        ParamSpec("shaker_phase_topic", SHAKER_PHASE_TOPIC, "shaker test phase (std_msgs/String)", read_only=True),
        ParamSpec("identified_topic", IDENTIFIED_TOPIC, "identified modes (Float64MultiArray, latched)",
                  read_only=True),
        ParamSpec("window_topic", WINDOW_TOPIC, "identified windows with data quality (String JSON, latched)",
                  read_only=True),
        ParamSpec("sim_truth_topic", SIM_TRUTH_TOPIC, "where a simulator announces itself (std_msgs/String): "
                  "windows are then tagged 'simulated'", read_only=True),
        ParamSpec("diagnostics_topic", DIAGNOSTICS_TOPIC, "the identifier status (DiagnosticArray)", read_only=True),
    )

    def __init__(self, name: str | None = None, **kwargs: Any) -> None:
        self.stream: WindowStream | None = None
        self._stop = threading.Event()
        self._pump: threading.Thread | None = None
        self._subs: list = []
        self._sensor_subs: list = []
        self._pubs: list = []
        self._timer = None
        super().__init__(name or self.DEFAULT_NAME, **kwargs)

    # -- parameters ----------------------------------------------------------------------------------------
    def validate(self, values: Mapping[str, Any]) -> None:
        positive(values, "pump_period_s", "max_backlog_s", "silence_timeout_s", "max_delay_s", "reader_buffer_s")
        require(values["worker"] in WORKERS, f"worker must be one of {', '.join(WORKERS)}, got {values['worker']!r}")
        require(values["shaker_policy"] in SHAKER_POLICIES,
                f"shaker_policy must be one of {', '.join(SHAKER_POLICIES)}, got {values['shaker_policy']!r}")
        require(values["qos_depth"] >= 0, f"qos_depth must be >= 0, got {values['qos_depth']}")
        require(values["pump_period_s"] * 4 <= values["reader_buffer_s"] or values["qos_depth"] > 0,
                f"pump_period_s ({values['pump_period_s']:g} s) must be at most reader_buffer_s / 4 "
                f"({values['reader_buffer_s'] / 4:g} s): the readers would overflow between two pumps")
        topic_names(values, "shaker_running_topic", "shaker_phase_topic", "identified_topic", "window_topic",
                    "sim_truth_topic", "diagnostics_topic")
        within(values, limits.PERIOD_S, "pump_period_s", "silence_timeout_s")
        within(values, limits.QOS_DEPTH, "qos_depth")
        facility = facility_from_param(values["facility_file"])
        # before anything is allocated: the window (rate, length, overlap, its buffer: core/settings.py, as the
        # CLI's options), the aligner's delay budget and the backlog these values imply
        RunSettings(values["window_s"], values["overlap"], values["rate_hz"], channels=3 * len(facility.all_sensors))
        pipeline_config(values)
        limits.check_stream(values["rate_hz"], 3 * len(facility.all_sensors), max_delay_s=values["max_delay_s"],
                            backlog_s=values["max_backlog_s"])

    def apply(self, values: Mapping[str, Any], changed: set[str]) -> None:
        self.pump_period_s = float(values["pump_period_s"])
        self.silence_timeout_s = float(values["silence_timeout_s"])
        if "max_backlog_s" in changed:
            self.stream.max_backlog_rows = int(values["max_backlog_s"] * self.fs)
        if "shaker_policy" in changed:
            self.stream.set_policy(values["shaker_policy"])

    # -- lifecycle -----------------------------------------------------------------------------------------
    def configure(self, values: Mapping[str, Any]) -> None:
        self.model = RigidBodyModel.from_facility(facility_from_param(values["facility_file"]))
        self.facility = self.model.facility
        self.fs = float(values["rate_hz"])
        self._sensor_map = self.model.sensor_map()
        n = len(self.facility.all_sensors)  # block sensors, then floor sensors: the aligner's and pipeline's columns
        self.received = np.zeros(n, np.int64)
        self.windows: list[WindowResult] = []  # the most recent windows, assessed or not (bounded)
        self.errors: list[str] = []
        self.simulated = False
        self._last_wall = np.full(n, np.nan)
        # per sensor since the last status: messages, first and last stamp (the sensor's own rate, in data time)
        self._span = np.full((n, 3), np.nan)
        self._reported: dict[tuple[str, str], int] = {}  # samples dropped per (sensor, reason) at the last status
        self._frames: dict[int, str] = {}  # the frame_id each sensor's messages carry (the latest seen)
        self._frame_notes: dict[int, str] = {}  # frame_ids that contradict the convention (core/frames.py)
        self.pump_period_s = float(values["pump_period_s"])
        self.silence_timeout_s = float(values["silence_timeout_s"])
        self.stream = WindowStream(self.model, self.fs, pipeline_config(values), kind=values["worker"],
                                   max_delay_s=float(values["max_delay_s"]), shaker_policy=values["shaker_policy"],
                                   max_backlog_s=float(values["max_backlog_s"]), on_skipped=self._skipped,
                                   restart=True)

    def activate(self, values: Mapping[str, Any]) -> None:
        self._ident_pub = self.create_publisher(Float64MultiArray, values["identified_topic"], LATCHED_QOS)
        self._window_pub = self.create_publisher(String, values["window_topic"], LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, values["diagnostics_topic"], DIAGNOSTICS_QOS)
        self._pubs = [self._ident_pub, self._window_pub, self._diag_pub]
        qos = sensor_qos(values["sensor_reliable"], reader_depth(values))
        polled = PolledGroup()
        self._sensor_subs = [self.create_subscription(Imu, s.topic, _never, qos, raw=True, callback_group=polled)
                             for s in self.facility.all_sensors]
        self._subs = [self.create_subscription(Bool, values["shaker_running_topic"], self._on_running, STATE_QOS),
                      self.create_subscription(String, values["shaker_phase_topic"], self._on_phase, STATE_QOS),
                      self.create_subscription(String, values["sim_truth_topic"], self._on_sim_truth, LATCHED_QOS)]
        self._timer = self.create_timer(1.0, self._publish_status)
        self._stop.clear()
        self._pump = threading.Thread(target=self._pump_loop, name="isolation_monitor-pump", daemon=True)
        self._pump.start()

    def deactivate(self) -> None:
        self._stop.set()
        if self._pump is not None:
            self._pump.join(5.0)
            self._pump = None
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        for sub in (*self._sensor_subs, *self._subs):
            self.destroy_subscription(sub)
        for pub in self._pubs:
            self.destroy_publisher(pub)
        self._sensor_subs, self._subs, self._pubs = [], [], []

    def cleanup(self) -> None:
        if self.stream is not None:
            self.stream.close()
            self.stream = None

    @property
    def window_count(self) -> int:
        return self.stream.counts.windows if self.stream is not None else 0

    @property
    def dropped_rows(self) -> int:
        return self.stream.counts.dropped_rows if self.stream is not None else 0

    # -- state topics (executor thread) --------------------------------------------------------------------
    def _on_running(self, msg: Bool) -> None:
        # the state messages have no stamp: a change counts from the newest sample stamp received
        self.stream.set_running(self.stream.newest_s, msg.data)

    def _on_phase(self, msg: String) -> None:
        self.stream.set_phase(self.stream.newest_s, msg.data)

    def _on_sim_truth(self, msg: String) -> None:
        if not self.simulated:
            self.simulated = True
            self.get_logger().warning("a simulator announced itself on sim_truth: windows are tagged 'simulated'")

    # -- pump thread: reception, decoding, alignment -------------------------------------------------------
    def _pump_loop(self) -> None:
        while not self._stop.wait(self.pump_period_s):
            try:
                self._pump_once()
            except Exception as exc:  # keep receiving whatever a bad batch did; report it
                self.errors.append(f"pump: {exc!r}")
                self.get_logger().error(f"pump failed: {exc!r}")

    def _pump_once(self) -> None:
        self.ingest([take_all(sub) for sub in self._sensor_subs])

    def ingest(self, batches: Sequence[Sequence[bytes]]) -> None:
        """Raw Imu messages per sensor (`facility.all_sensors` order), as the pump takes them from the readers:
        decode, hand to the stream, publish the windows it finished."""
        now = time.monotonic()
        chunk = []
        for i, bufs in enumerate(batches):
            if not bufs:
                continue
            stamps, xyz = decode_many(bufs)
            self._check_frame(i, bufs[0])
            self.received[i] += len(bufs)
            self._last_wall[i] = now
            count, first, last = self._span[i]
            self._span[i] = (np.nan_to_num(count) + len(stamps), np.fmin(first, stamps.min()),
                             np.fmax(last, stamps.max()))
            chunk.append(SensorChunk(i, stamps, xyz))
        self.stream.add(chunk)
        windows, errors = self.stream.poll()
        for e in errors:
            self.get_logger().warning(e)
        self.errors = [*self.errors, *errors][-20:]
        for w in windows:
            self._publish_window(w)

    def _skipped(self, w: WindowResult) -> None:
        self.windows = [*self.windows[-9:], w]
        self.get_logger().info(f"window {w.start_s:.1f}-{w.end_s:.1f} s not assessed ({self.stream.shaker.policy})")

    def _publish_window(self, w: WindowResult) -> None:
        if self.simulated and SIMULATED_TAG not in w.tags:
            w = replace(w, tags=(*w.tags, SIMULATED_TAG))
        self.windows = [*self.windows[-9:], w]
        table = identified_table(w.modes, self._sensor_map, self.facility.sensor_names)
        self._ident_pub.publish(table_to_msg(table))
        self._window_pub.publish(String(data=window_to_json(w, self._sensor_map)))
        self.get_logger().info(f"window {w.start_s:.1f}-{w.end_s:.1f} s: "
                               + ", ".join(f"{m.frequency_hz:.3f} Hz" for m in sorted(w.modes,
                                                                                     key=lambda m: m.frequency_hz)))

    def _check_frame(self, index: int, raw: bytes) -> None:
        """The frame_id convention (core/frames.py) on one message per batch: a mismatch is noted in the status
        and logged once (it does not change the samples or the level: cables or topics may be swapped)."""
        frame = frame_id_of(raw)
        if frame is None or self._frames.get(index) == frame:
            return
        self._frames[index] = frame
        problem = frame_problem(index, frame, self.facility.all_sensors)
        if problem is None:
            self._frame_notes.pop(index, None)
        elif self._frame_notes.get(index) != problem:
            self._frame_notes[index] = problem
            self.get_logger().warning(f"frame_id: {problem}")

    # -- own status ----------------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        now = time.monotonic()
        counts = self.stream.counts
        n_block = len(self.facility.sensors)
        newest = np.nanmax(self._last_wall[:n_block]) if np.isfinite(self._last_wall[:n_block]).any() else None
        values = {"windows": str(counts.windows), "dropped samples": str(counts.dropped_rows),
                  "late samples": str(counts.late_samples), "gaps (pipeline restarts)": str(counts.gaps),
                  "backlog (s)": f"{counts.pending_rows / self.fs:.1f}", "clock steps back": str(counts.clock_steps),
                  "stamp jumps forward": str(counts.jumps), "worker restarts": str(counts.worker_restarts),
                  # seconds since a block sensor last delivered: the monitor's interlock watches it
                  DATA_AGE_KEY: "" if newest is None else f"{now - newest:.2f}",
                  SIMULATED_KEY: str(self.simulated).lower()}
        by_reason = counts.dropped_by_reason()
        values.update({f"samples dropped: {reason}": str(n) for reason, n in sorted(by_reason.items())})
        values.update({f"{sensor} samples missing (none in time)": str(n) for sensor, n in counts.missing_samples})
        new_drops = {(sensor, reason): n - self._reported.get((sensor, reason), 0)
                     for sensor, reason, n in counts.samples_dropped if n > self._reported.get((sensor, reason), 0)}
        self._reported = {(sensor, reason): n for sensor, reason, n in counts.samples_dropped}
        silent, off_rate = [], []
        span, self._span = self._span, np.full_like(self._span, np.nan)
        for i, s in enumerate(self.facility.all_sensors):
            values[f"{s.name} messages"] = str(int(self.received[i]))
            age = now - self._last_wall[i]
            if not np.isfinite(age) or age > self.silence_timeout_s:
                silent.append(s.name)
            count, first, last = span[i]
            if count >= 10 and last > first:
                rate = (count - 1) / (last - first)
                values[f"{s.name} stamp rate (Hz)"] = f"{rate:.4g}"
                if abs(rate / self.fs - 1) > RATE_TOLERANCE:
                    off_rate.append(f"{s.name} at {rate:.4g} Hz")
        level, message = Level.OK, "receiving all sensors"
        if silent:
            level, message = Level.WARN, f"no messages from {', '.join(silent)}{self._why_silent(silent)}"
        if off_rate:
            level = Level.WARN
            message = f"{message}; stamps say {', '.join(off_rate)} but rate_hz is {self.fs:g}"
        if counts.dropped_rows:
            level, message = Level.WARN, f"{message}; {counts.dropped_rows} samples dropped (identification too slow)"
        if new_drops:  # since the last status: the reasons with the sensors they hit
            level = Level.WARN
            message += "; dropped since the last status: " + ", ".join(
                f"{sensor} {n} ({reason})" for (sensor, reason), n in sorted(new_drops.items()))
        for i, frame in self._frames.items():
            values[f"{self.facility.all_sensors[i].name} frame_id"] = frame
        if self._frame_notes:
            values["frame_id notes"] = "; ".join(self._frame_notes[i] for i in sorted(self._frame_notes))
            message += "; frame_id: " + values["frame_id notes"]
        if self.errors:
            message += f"; last error: {self.errors[-1]}"
        status = Status(IDENTIFIER_STATUS_NAME, level, message, self.facility.name, values)
        self._diag_pub.publish(diagnostic_array([status], self.get_clock().now().to_msg(), status_prefix(self),
                                                simulated=self.simulated))


    def _why_silent(self, silent: list[str]) -> str:
        """What the graph says about silent sensors' topics: a publisher of another message type, or of the right
        type with a QoS this subscription cannot match (best effort against `sensor_reliable`), never delivers
        (DDS matches by type and QoS), so it is named instead of leaving a bare 'no messages'."""
        names = [s.name for s in self.facility.all_sensors]
        found = []
        for i, sub in enumerate(self._sensor_subs):
            if i >= len(names) or names[i] not in silent:
                continue
            pubs = self.get_publishers_info_by_topic(sub.topic_name)
            types = sorted({p.topic_type for p in pubs} - {IMU_TYPE})
            if types:
                found.append(f"{names[i]}'s topic {sub.topic_name} has a publisher of {', '.join(types)}, not "
                             f"{IMU_TYPE}")
            unmatched = sorted({qos_mismatch(p.qos_profile, sub.qos_profile) for p in pubs
                                if p.topic_type == IMU_TYPE} - {""})
            if unmatched:
                hint = (", and sensor_reliable is true" if sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                        else "")
                found.append(f"{names[i]}'s topic {sub.topic_name} has a publisher whose QoS this subscription "
                             f"cannot match: {'; '.join(unmatched)}{hint}")
        return f" ({'; '.join(found)})" if found else ""


def _never(msg: bytes) -> None:
    """The sensor subscriptions' callback: never called (`PolledGroup`; the pump takes their messages)."""


def main(args: list[str] | None = None) -> int:
    return run_node(ModalIdentifierNode, args)


if __name__ == "__main__":
    sys.exit(main())
