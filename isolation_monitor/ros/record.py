"""Record topics to MCAP in closed segments, so a crash or power cut loses at most the open segment.

A rosbags writer that dies leaves nothing readable (metadata is written on close), so the recording is a folder
of bags `<out>/<name>_NNNN/`, each closed after `segment_s`. A segment without `metadata.yaml` was open when the
recorder died; `isolation-monitor analyze <out>` reads every closed one in order and skips it.

What is recorded is a `Selection`: exact topic names (the facility's sensors, the suite's outputs, `--topics`) and
regular expressions over the graph's topic names (`--regex`). A topic is subscribed once a publisher of it is
discovered, with the QoS its publishers offer (RELIABLE when they all are, TRANSIENT_LOCAL when they all are: a
latched topic's last message arrives), and those offered profiles are stored in the bag (metadata.yaml
`offered_qos_profiles`, MCAP channel metadata), so `replay` offers them again. Each new segment starts with the last
message of every latched topic, so every segment holds the suite's latched outputs.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .. import interrupts
from ..core.errors import ConfigError
from ..io.bagqos import QosValues, to_qos
from ..topics import (
    DIAGNOSTICS_TOPIC,
    IDENTIFIED_TOPIC,
    ISOLATION_OK_TOPIC,
    PREDICTED_TOPIC,
    SHAKER_PHASE_TOPIC,
    SHAKER_RUNNING_TOPIC,
    SIM_TRUTH_TOPIC,
    WINDOW_TOPIC,
    absolute,
)

# The suite's own topics (DESIGN.md), recorded with --extra; relative ones resolve in the recording's namespace.
KNOWN_TOPICS: dict[str, str] = {
    SHAKER_RUNNING_TOPIC: "std_msgs/msg/Bool",
    SHAKER_PHASE_TOPIC: "std_msgs/msg/String",
    SIM_TRUTH_TOPIC: "std_msgs/msg/String",
    PREDICTED_TOPIC: "std_msgs/msg/Float64MultiArray",
    IDENTIFIED_TOPIC: "std_msgs/msg/Float64MultiArray",
    WINDOW_TOPIC: "std_msgs/msg/String",
    ISOLATION_OK_TOPIC: "std_msgs/msg/Bool",
    DIAGNOSTICS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
}
MATCH_TIMEOUT_S = 10.0  # no selected topic with a publisher by then: nothing to record (exit 2)
GRAPH_POLL_S = 0.5  # how often the graph is searched for new publishers


class NothingToRecordError(ConfigError):
    """No selected topic had a publisher within the match timeout."""


@dataclass
class Selection:
    """What to record: exact absolute names with their types (None: the type the graph announces) and regular
    expressions matched (whole name) against the graph's absolute topic names."""

    names: dict[str, str | None] = field(default_factory=dict)
    patterns: list[re.Pattern[str]] = field(default_factory=list)

    def wants(self, topic: str) -> bool:
        return topic in self.names or any(p.fullmatch(topic) for p in self.patterns)

    def describe(self) -> str:
        parts = sorted(self.names) + [f"/{p.pattern}/" for p in self.patterns]
        return ", ".join(parts) if len(parts) <= 6 else ", ".join(parts[:6]) + f" and {len(parts) - 6} more"


def selection(sensor_topics: Sequence[str], *, namespace: str = "/", extra: bool = False,
              topics: Sequence[str] = (), regex: Sequence[str] = ()) -> Selection:
    """The facility's sensor topics (unless `topics` or `regex` name what to record instead), the suite's topics
    with `extra`, names in `topics` and patterns in `regex`; relative names resolve in `namespace`."""
    sel = Selection()
    if not topics and not regex:
        sel.names.update({absolute(t, namespace): "sensor_msgs/msg/Imu" for t in sensor_topics})
    if extra:
        sel.names.update({absolute(t, namespace): m for t, m in KNOWN_TOPICS.items()})
    for t in topics:
        sel.names.setdefault(absolute(t, namespace), None)
    for r in regex:
        try:
            sel.patterns.append(re.compile(r))
        except re.error as exc:
            raise ConfigError(f"--regex {r!r} is not a regular expression: {exc}") from None
    return sel


class SegmentedRecorder:
    """Writes raw CDR messages into consecutive MCAP bags, each closed once it spans `segment_s` seconds.

    Topics may be added at any time (`add_topic`, with the QoS profiles their publishers offer); every segment
    declares all topics known when it opens, and starts with the last message of each latched topic."""

    def __init__(self, out_dir: str | Path, topics: dict[str, str] | None = None, segment_s: float = 600.0) -> None:
        if segment_s <= 0:
            raise ConfigError(f"segment length must be positive, got {segment_s} s")
        self.out_dir = Path(out_dir)
        self.topics: dict[str, tuple[str, list[Qos]]] = {}
        self.segment_s = float(segment_s)
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        existing = sorted(self.out_dir.glob(f"{self.out_dir.name}_*"))
        self.index = 1 + max((int(p.name.rsplit("_", 1)[1]) for p in existing
                              if p.name.rsplit("_", 1)[1].isdigit()), default=-1)
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}
        self._latched: dict[str, bytes] = {}  # last message of each TRANSIENT_LOCAL topic
        self._opened = 0.0
        self.closed: list[Path] = []
        self.messages = 0
        for topic, msgtype in (topics or {}).items():
            self.add_topic(topic, msgtype)

    def add_topic(self, topic: str, msgtype: str, offered: Sequence[Qos] = ()) -> None:
        """Record `topic` from now on; `offered`: its publishers' QoS profiles (stored in the bag)."""
        if msgtype not in self.typestore.types:
            raise ConfigError(f"{topic}: message type {msgtype} is unknown to the bag writer (rosbags' Jazzy store)")
        self.topics[topic] = (msgtype, list(offered))
        if self._writer is not None:
            self._connect(self._writer, topic)

    def _connect(self, writer: Writer, topic: str) -> None:
        msgtype, offered = self.topics[topic]
        self._connections[topic] = writer.add_connection(topic, msgtype, typestore=self.typestore,
                                                         offered_qos_profiles=offered)

    def latched(self, topic: str) -> bool:
        _, offered = self.topics[topic]
        return bool(offered) and all(getattr(q.durability, "name", "") == "TRANSIENT_LOCAL" for q in offered)

    def _open(self, log_ns: int) -> None:
        path = self.out_dir / f"{self.out_dir.name}_{self.index:04d}"
        self.index += 1
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        self._connections = {}
        for topic in self.topics:
            self._connect(writer, topic)
        self._writer = writer
        self._opened = time.monotonic()
        for topic, raw in self._latched.items():  # every segment holds the latched outputs
            writer.write(self._connections[topic], log_ns, raw)
            self.messages += 1

    def write(self, topic: str, log_ns: int, raw: bytes) -> None:
        """Append one message (bag time `log_ns`), rotating to a new segment when the open one is full."""
        self.rotate_if_due()
        if self.latched(topic):
            self._latched[topic] = bytes(raw)
        if self._writer is None:
            self._open(log_ns)
            if topic in self._latched:  # just written by _open
                return
        self._writer.write(self._connections[topic], log_ns, raw)  # type: ignore[union-attr]
        self.messages += 1

    def rotate_if_due(self) -> None:
        """Close the open segment once it is `segment_s` old (called on every message and from a timer)."""
        if self._writer is not None and time.monotonic() - self._opened >= self.segment_s:
            self.close_segment()

    def close_segment(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()
            self.closed.append(Path(writer.path))

    close = close_segment


def message_class(msgtype: str) -> type:
    """The rclpy message class for 'pkg/msg/Name'."""
    import importlib

    pkg, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise ConfigError(f"message type {msgtype} is not available in this ROS installation") from None


def qos_values(profile: Any) -> QosValues:
    """An rclpy QoSProfile's policies as the bag stores them."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    def ns(d: Any) -> int | None:
        value = int(d.nanoseconds)
        return value if 0 < value < 2**62 else None

    return QosValues(reliable=profile.reliability == ReliabilityPolicy.RELIABLE,
                     transient_local=profile.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                     depth=max(int(profile.depth), 1), deadline_ns=ns(profile.deadline),
                     lease_ns=ns(profile.liveliness_lease_duration))


def where_else(graph: Sequence[tuple[str, list[str]]], wanted: Sequence[str]) -> str:
    """A hint for a selection nothing published: the namespaces whose topics end like the wanted ones."""
    spaces = sorted({name[:-len(w)] or "/" for name, _ in graph for w in wanted
                     if name != w and name.endswith(w) and name[:-len(w)].startswith("/")})
    if not spaces:
        return ""
    return f" (they are published in {', '.join(spaces)}: use --namespace {spaces[0]})"


def run_recorder(out_dir: str | Path, sel: Selection | dict[str, str], *, segment_s: float, reliable: bool,
                 duration_s: float | None = None, match_timeout_s: float = MATCH_TIMEOUT_S,
                 on_status: Callable[[str], None] = print) -> SegmentedRecorder:
    """Subscribe raw to the selected topics as their publishers appear, and record until Ctrl-C, SIGTERM or
    `duration_s`; always closes the open segment. `reliable`: subscribe RELIABLE whatever the publishers offer.
    NothingToRecordError when no selected topic had a publisher within `match_timeout_s`."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from .common import new_executor

    if isinstance(sel, dict):
        sel = Selection(names=dict(sel))
    recorder = SegmentedRecorder(out_dir, segment_s=segment_s)
    context = rclpy.Context()
    rclpy.init(context=context)
    subscribed: dict[str, Any] = {}
    # A stop signal (Ctrl-C, SIGTERM, SIGHUP, also in a background job) only sets a flag the loop polls: raising
    # inside a callback could leave a half-written record in the open segment.
    with interrupts.as_flag() as stopped:
        try:
            node = rclpy.create_node("isolation_monitor_recorder", context=context)
            clock = node.get_clock()

            def subscribe(topic: str, msgtype: str) -> None:
                infos = node.get_publishers_info_by_topic(topic)
                if not infos:
                    return
                offered = [qos_values(i.qos_profile) for i in infos]
                every_reliable = reliable or all(v.reliable for v in offered)
                latched = all(v.transient_local for v in offered)
                qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE if every_reliable
                                 else ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                                 else DurabilityPolicy.VOLATILE)
                try:
                    cls = message_class(msgtype)
                    recorder.add_topic(topic, msgtype, [to_qos(v) for v in offered])
                except ConfigError as exc:
                    on_status(f"not recording {topic}: {exc}")
                    subscribed[topic] = None
                    return

                def callback(raw: bytes, topic: str = topic) -> None:
                    recorder.write(topic, clock.now().nanoseconds, raw)

                subscribed[topic] = node.create_subscription(cls, topic, callback, qos, raw=True)
                on_status(f"recording {topic} ({msgtype}; {'RELIABLE' if every_reliable else 'BEST_EFFORT'}"
                          f"{', TRANSIENT_LOCAL' if latched else ''})")

            def poll_graph() -> list[tuple[str, list[str]]]:
                graph = node.get_topic_names_and_types()
                announced = dict(graph)
                for topic in {*sel.names, *(t for t, _ in graph if sel.wants(t))}:
                    if topic in subscribed:
                        continue
                    msgtype = sel.names.get(topic) or (announced.get(topic) or [None])[0]
                    if msgtype is not None:
                        subscribe(topic, msgtype)
                return graph

            on_status(f"recording to {recorder.out_dir} in {segment_s:g} s segments: {sel.describe()} "
                      f"(Ctrl-C stops)")
            executor = new_executor(context)
            executor.add_node(node)
            start = time.monotonic()
            end = None if duration_s is None else start + duration_s
            next_poll = start
            graph: list[tuple[str, list[str]]] = []
            try:
                while not stopped() and (end is None or time.monotonic() < end):
                    now = time.monotonic()
                    if now >= next_poll:
                        graph = poll_graph()
                        recorder.rotate_if_due()
                        next_poll = now + GRAPH_POLL_S
                        if not any(subscribed.values()) and now - start > match_timeout_s:
                            raise NothingToRecordError(
                                f"nothing to record: no publisher of {sel.describe()} within {match_timeout_s:g} s"
                                + where_else(graph, list(sel.names)))
                    executor.spin_once(timeout_sec=0.1)
            except ExternalShutdownException:
                pass
            node.destroy_node()
        finally:
            recorder.close()
            context.try_shutdown()
    on_status(f"recorded {recorder.messages} messages on {sum(s is not None for s in subscribed.values())} topics "
              f"in {len(recorder.closed)} closed segments")
    return recorder
