"""A listening node for the suite's outputs: the latest diagnostics per status name, isolation_ok, mode tables.

`isolation-monitor up` draws its screen from it, and the tests observe the nodes through it over real DDS. It
listens in its own namespace: topics resolve there, and of /diagnostics it keeps the statuses of its namespace
(named without the namespace prefix).
"""

from __future__ import annotations

import threading
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from std_msgs.msg import Bool, Float64MultiArray

from ..core.results import Status
from ..io.layout import ModeTable
from ..topics import DIAGNOSTICS_TOPIC, IDENTIFIED_TOPIC, ISOLATION_OK_TOPIC, PREDICTED_TOPIC
from .common import DIAGNOSTICS_QOS, LATCHED_QOS, STATE_QOS, status_prefix
from .convert import msg_to_status, msg_to_table


class Probe(Node):
    """Subscribes to /diagnostics, isolation_ok and the mode tables; keeps what it heard (thread-safe reads)."""

    DEFAULT_NAME = "isolation_monitor_probe"
    PARAMS = ()

    def __init__(self, name: str | None = None, **kwargs: Any) -> None:
        super().__init__(name or self.DEFAULT_NAME, **kwargs)
        self._lock = threading.Lock()
        self._statuses: dict[str, Status] = {}
        self.diagnostics_count = 0
        self.diagnostics_stamp_s = float("nan")  # header stamp of the latest DiagnosticArray (node clock of sender)
        self.isolation_ok_history: list[bool] = []  # each change of the interlock (it is repeated periodically)
        self.predicted: ModeTable | None = None
        self.predicted_count = 0
        self.identified: ModeTable | None = None
        self.identified_count = 0
        self._prefix = status_prefix(self)
        self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, DIAGNOSTICS_QOS)
        # volatile: matches the interlock's transient-local publisher without asking for its deadline
        self.create_subscription(Bool, ISOLATION_OK_TOPIC, self._on_ok, STATE_QOS)
        self.create_subscription(Float64MultiArray, PREDICTED_TOPIC, self._on_predicted, LATCHED_QOS)
        self.create_subscription(Float64MultiArray, IDENTIFIED_TOPIC, self._on_identified, LATCHED_QOS)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        statuses = [st for st in (msg_to_status(s, self._prefix) for s in msg.status) if st is not None]
        if not statuses:
            return
        with self._lock:
            for st in statuses:
                self._statuses[st.name] = st
            self.diagnostics_count += 1
            self.diagnostics_stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def _on_ok(self, msg: Bool) -> None:
        with self._lock:
            if not self.isolation_ok_history or self.isolation_ok_history[-1] != bool(msg.data):
                self.isolation_ok_history.append(bool(msg.data))  # the values it took, in order

    def _on_predicted(self, msg: Float64MultiArray) -> None:
        table = msg_to_table(msg)
        with self._lock:
            self.predicted, self.predicted_count = table, self.predicted_count + 1

    def _on_identified(self, msg: Float64MultiArray) -> None:
        table = msg_to_table(msg)
        with self._lock:
            self.identified, self.identified_count = table, self.identified_count + 1

    @property
    def statuses(self) -> dict[str, Status]:
        with self._lock:
            return dict(self._statuses)

    @property
    def isolation_ok(self) -> bool | None:
        with self._lock:
            return self.isolation_ok_history[-1] if self.isolation_ok_history else None
