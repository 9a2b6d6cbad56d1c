"""The consumer side of the interlock (docs/DESIGN.md, the contract), for a shaker controller written in Python.

    client = InterlockClient(node, namespace="/")   # subscribes; the node must be spun by an executor
    reading = client.reading()                      # any thread
    if reading.ok: ...                              # a True that arrived within the deadline, from a live monitor

The rule, and nothing more: not OK unless a True arrived less than the deadline ago (this process' monotonic clock)
from a publisher that is alive and the topic's only one. No message yet, a missed deadline, lost liveliness, a
monitor offering a QoS that does not match (e.g. an old latched-only one) read STALE; a fresh False, or more than
one publisher of the topic, reads NOT_OK with the reason (the monitor's `deviation_monitor: interlock` status on
/diagnostics). `isolation-monitor interlock` is this class on the command
line.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .status_names import INTERLOCK_STATUS_NAME
from .topics import DIAGNOSTICS_TOPIC, ISOLATION_OK_TOPIC, absolute

DEFAULT_DEADLINE_S = 3.0  # the monitor's default interlock_deadline_s
OK, NOT_OK, STALE = "OK", "NOT OK", "STALE"


@dataclass(frozen=True)
class InterlockReading:
    """What a consumer may conclude now: `verdict` OK, NOT OK or STALE; `ok` only for OK; `reason` in words;
    `age_s` since the last message (None: none yet)."""

    verdict: str
    reason: str
    age_s: float | None

    @property
    def ok(self) -> bool:
        return self.verdict == OK


def judge(value: bool | None, age_s: float | None, deadline_s: float, *, reason: str = "", alive: bool | None = None,
          incompatible: bool = False, topic: str = ISOLATION_OK_TOPIC, publishers: int | None = None,
          ) -> InterlockReading:
    """The consumer's rule: the last value (None: none), its age on the consumer's clock, the deadline; `alive`
    from liveliness events (None: no event), `incompatible` when a publisher's QoS did not match, `publishers`
    the number of publishers of the topic in the graph now (None: not known). More than one is never OK: the
    value is whichever of them published last."""
    if incompatible and age_s is None:
        return InterlockReading(STALE, f"a publisher of {topic} offers an incompatible QoS (no deadline of at most "
                                       f"{deadline_s:g} s?): not a fail-safe interlock", None)
    if age_s is None:
        return InterlockReading(STALE, f"no message on {topic} yet (no monitor, or not discovered)", None)
    if age_s > deadline_s:
        return InterlockReading(STALE, f"no message on {topic} for {age_s:.1f} s (deadline {deadline_s:g} s): "
                                       f"monitor stopped, killed or unreachable", age_s)
    if alive is False:
        return InterlockReading(STALE, f"the monitor publishing {topic} lost its liveliness", age_s)
    if publishers is not None and publishers > 1:
        return InterlockReading(NOT_OK, f"{publishers} publishers of {topic}: one interlock needs exactly one "
                                        f"deviation monitor (the value is whichever published last)", age_s)
    if not value:
        return InterlockReading(NOT_OK, reason or "isolation_ok false", age_s)
    return InterlockReading(OK, reason or "isolation_ok true", age_s)


class InterlockClient:
    """Subscribes to a monitor's isolation_ok with the contract's deadline and liveliness, and to its reason."""

    def __init__(self, node: Any, namespace: str = "/", *, deadline_s: float = DEFAULT_DEADLINE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.event_handler import SubscriptionEventCallbacks
        from std_msgs.msg import Bool

        from .ros.common import DIAGNOSTICS_QOS, interlock_qos

        self.deadline_s = float(deadline_s)
        self.topic = absolute(ISOLATION_OK_TOPIC, namespace)
        ns = namespace.strip("/")
        self._status_name = f"{ns}/{INTERLOCK_STATUS_NAME}" if ns else INTERLOCK_STATUS_NAME
        self._clock = clock
        self._node = node
        self._lock = threading.Lock()
        self._value: bool | None = None
        self._received: float | None = None
        self._reason = ""
        self._alive: bool | None = None  # from liveliness events; None: no event yet
        self._incompatible = False
        self.messages = 0
        events = SubscriptionEventCallbacks(liveliness=self._on_liveliness, incompatible_qos=self._on_incompatible)
        self._subs = [node.create_subscription(Bool, self.topic, self._on_value, interlock_qos(self.deadline_s),
                                               event_callbacks=events),
                      node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                                               DIAGNOSTICS_QOS)]

    def _on_value(self, msg: Any) -> None:
        with self._lock:
            self._value, self._received = bool(msg.data), self._clock()
            self._alive = True  # a message is proof of life (a republished writer's lost event may come after it)
            self.messages += 1

    def _on_diagnostics(self, msg: Any) -> None:
        for st in msg.status:
            if st.name == self._status_name:
                with self._lock:
                    self._reason = st.message

    def _on_liveliness(self, info: Any) -> None:
        with self._lock:
            self._alive = info.alive_count > 0

    def _on_incompatible(self, info: Any) -> None:
        with self._lock:
            self._incompatible = True

    @property
    def last_word(self) -> tuple[bool | None, str]:
        """The last value received (None before any) and the last reason the monitor's status gave: what it
        said before it went, whatever the verdict is now."""
        with self._lock:
            return self._value, self._reason

    def reading(self) -> InterlockReading:
        """The consumer's rule applied now."""
        with self._lock:
            value, received, reason, alive = self._value, self._received, self._reason, self._alive
            incompatible = self._incompatible
        age = None if received is None else self._clock() - received
        return judge(value, age, self.deadline_s, reason=reason, alive=alive, incompatible=incompatible,
                     topic=self.topic, publishers=self.publishers)

    @property
    def publishers(self) -> int:
        """Publishers of the interlock topic in the graph now (discovery permitting)."""
        return int(self._node.count_publishers(self.topic))

    @property
    def has_reason(self) -> bool:
        """Whether the monitor's reason (its interlock status) has arrived."""
        with self._lock:
            return bool(self._reason)

    def destroy(self, node: Any) -> None:
        """Destroy the client's subscriptions on `node`, from the thread that spins it or with it off its executor
        (`Suite.detach`): destroyed from another thread mid-wait, rclpy raises InvalidHandle in the spinning one."""
        for sub in self._subs:
            node.destroy_subscription(sub)
