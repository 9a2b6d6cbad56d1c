"""Analysis results as ROS messages in a rosbag2 bag on the input's timeline, so Foxglove or any rosbag2 tool
shows them with the raw data. The topics and message layouts are the live nodes' own (DESIGN.md, io/layout.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ..core.errors import ConfigError
from ..core.model.rigid_body import RigidBodyModel
from ..core.monitor.assess import Assessment
from ..core.results import Status, WindowResult
from ..topics import DIAGNOSTICS_TOPIC, IDENTIFIED_TOPIC, ISOLATION_OK_TOPIC, PREDICTED_TOPIC, WINDOW_TOPIC, absolute
from .bagqos import offered_qos
from .layout import ModeTable, identified_table, predicted_table
from .schema import window_to_json


class ResultsBag:
    """Writes one window at a time and is readable after `close()` (call it in `finally`: Ctrl-C keeps the
    windows written so far). Bag time of a window = its end stamp + `offset_ns` (input bag time − header time).
    """

    def __init__(self, path: str | Path, model: RigidBodyModel, *, offset_ns: int = 0, storage: str = "mcap") -> None:
        self.path = Path(path)
        if self.path.exists():
            raise ConfigError(f"{self.path}: results bag already exists; choose another --out or remove it")
        self.model = model
        self.offset_ns = int(offset_ns)
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        self._types = self.ts.types
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer: Writer | None = Writer(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        w = self._writer
        # keyed by the package's topic names, stored under their absolute names
        self._conns = {
            topic: w.add_connection(absolute(topic), msgtype, typestore=self.ts,
                                    offered_qos_profiles=offered_qos(latched))
            for topic, msgtype, latched in (
                (PREDICTED_TOPIC, "std_msgs/msg/Float64MultiArray", True),
                (IDENTIFIED_TOPIC, "std_msgs/msg/Float64MultiArray", True),
                (WINDOW_TOPIC, "std_msgs/msg/String", True),
                (DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray", False),
                (ISOLATION_OK_TOPIC, "std_msgs/msg/Bool", True))
        }
        self._sensor_map = model.sensor_map()
        self._names = model.facility.sensor_names
        self._predicted_written = False
        self.windows = 0

    def _put(self, topic: str, log_ns: int, msg: object) -> None:
        raw = self.ts.serialize_cdr(msg, self._conns[topic].msgtype)
        self._writer.write(self._conns[topic], log_ns, raw)  # type: ignore[union-attr]

    def _array(self, table: ModeTable) -> object:
        T = self._types
        dims, data = table.to_layout()
        layout = T["std_msgs/msg/MultiArrayLayout"](
            dim=[T["std_msgs/msg/MultiArrayDimension"](label=d.label, size=d.size, stride=d.stride) for d in dims],
            data_offset=0)
        return T["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.asarray(data, np.float64))

    def _header(self, stamp_s: float) -> object:
        T = self._types
        sec, nsec = divmod(round(stamp_s * 1e9), 1_000_000_000)
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nsec)),
                                        frame_id="")

    def _status(self, s: Status) -> object:
        T = self._types
        return T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=int(s.level), name=s.name, message=s.message, hardware_id=s.hardware_id,
            values=[T["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in s.values.items()])

    def write_window(self, window: WindowResult, assessment: Assessment, offset_ns: int | None = None) -> None:
        """Identified modes, the window document, diagnostics and isolation_ok at the window's end (`offset_ns`:
        of the window's own recording, in an archive; default the bag's)."""
        T = self._types
        offset = self.offset_ns if offset_ns is None else int(offset_ns)
        log_ns = round(window.end_s * 1e9) + offset
        if not self._predicted_written:
            start_ns = round(window.start_s * 1e9) + offset
            pred = predicted_table(self.model.damped_modes(), self._sensor_map, self._names)
            self._put(PREDICTED_TOPIC, start_ns, self._array(pred))
            self._predicted_written = True
        self._put(IDENTIFIED_TOPIC, log_ns, self._array(identified_table(window.modes, self._sensor_map,
                                                                          self._names)))
        self._put(WINDOW_TOPIC, log_ns, T["std_msgs/msg/String"](data=window_to_json(window, self._sensor_map)))
        self._put(DIAGNOSTICS_TOPIC, log_ns, T["diagnostic_msgs/msg/DiagnosticArray"](
            header=self._header(window.end_s), status=[self._status(s) for s in assessment.statuses]))
        self._put(ISOLATION_OK_TOPIC, log_ns, T["std_msgs/msg/Bool"](data=bool(assessment.isolation_ok)))
        self.windows += 1

    def close(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()
