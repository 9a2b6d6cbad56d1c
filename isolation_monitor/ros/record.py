"""Record topics to MCAP in closed segments, so a crash or power cut loses at most the open segment.

A rosbags writer that dies leaves nothing readable (metadata is written on close), so the recording is a folder
of bags `<out>/<name>_NNNN/`, each closed after `segment_s`. A segment without `metadata.yaml` was open when the
recorder died; `isolation-monitor analyze <out>` reads every closed one in order and skips it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .. import interrupts
from ..core.errors import ConfigError
from ..topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC, SIM_TRUTH_TOPIC, absolute

# Types of the non-sensor topics the package knows (DESIGN.md), recorded with --extra.
KNOWN_TOPICS: dict[str, str] = {
    absolute(SHAKER_RUNNING_TOPIC): "std_msgs/msg/Bool",
    absolute(SHAKER_PHASE_TOPIC): "std_msgs/msg/String",
    absolute(SIM_TRUTH_TOPIC): "std_msgs/msg/String",
}


class SegmentedRecorder:
    """Writes raw CDR messages into consecutive MCAP bags, each closed once it spans `segment_s` seconds."""

    def __init__(self, out_dir: str | Path, topics: dict[str, str], segment_s: float = 600.0) -> None:
        if segment_s <= 0:
            raise ConfigError(f"segment length must be positive, got {segment_s} s")
        self.out_dir = Path(out_dir)
        self.topics = dict(topics)
        self.segment_s = float(segment_s)
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        existing = sorted(self.out_dir.glob(f"{self.out_dir.name}_*"))
        self.index = 1 + max((int(p.name.rsplit("_", 1)[1]) for p in existing
                              if p.name.rsplit("_", 1)[1].isdigit()), default=-1)
        self._writer: Writer | None = None
        self._connections: dict[str, object] = {}
        self._opened = 0.0
        self.closed: list[Path] = []
        self.messages = 0

    def _open(self) -> None:
        path = self.out_dir / f"{self.out_dir.name}_{self.index:04d}"
        self.index += 1
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        self._connections = {t: writer.add_connection(t, m, typestore=self.typestore) for t, m in self.topics.items()}
        self._writer = writer
        self._opened = time.monotonic()

    def write(self, topic: str, log_ns: int, raw: bytes) -> None:
        """Append one message (bag time `log_ns`), rotating to a new segment when the open one is full."""
        self.rotate_if_due()
        if self._writer is None:
            self._open()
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


def run_recorder(out_dir: str | Path, topics: dict[str, str], *, segment_s: float, reliable: bool,
                 duration_s: float | None = None, on_status: Callable[[str], None] = print) -> SegmentedRecorder:
    """Subscribe raw to `topics` and record until Ctrl-C, SIGTERM or `duration_s`; always closes the open segment."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from .common import new_executor

    recorder = SegmentedRecorder(out_dir, topics, segment_s)
    context = rclpy.Context()
    rclpy.init(context=context)
    # A stop signal (Ctrl-C, SIGTERM, SIGHUP, also in a background job) only sets a flag the loop polls: raising
    # inside a callback could leave a half-written record in the open segment.
    with interrupts.as_flag() as stopped:
        try:
            node = rclpy.create_node("isolation_monitor_recorder", context=context)
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT)
            clock = node.get_clock()
            for topic, msgtype in topics.items():
                def callback(raw: bytes, topic: str = topic) -> None:
                    recorder.write(topic, clock.now().nanoseconds, raw)
                node.create_subscription(message_class(msgtype), topic, callback, qos, raw=True)
            node.create_timer(1.0, recorder.rotate_if_due)
            on_status(f"recording {len(topics)} topics to {recorder.out_dir} in {segment_s:g} s segments "
                      f"(Ctrl-C stops)")
            executor = new_executor(context)
            executor.add_node(node)
            end = None if duration_s is None else time.monotonic() + duration_s
            try:
                while not stopped() and (end is None or time.monotonic() < end):
                    executor.spin_once(timeout_sec=0.2)
            except ExternalShutdownException:
                pass
            node.destroy_node()
        finally:
            recorder.close()
            context.try_shutdown()
    on_status(f"recorded {recorder.messages} messages in {len(recorder.closed)} closed segments")
    return recorder
