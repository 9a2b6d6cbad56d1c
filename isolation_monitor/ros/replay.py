"""Publish a recording with its original timing: raw CDR straight from the bag, and /clock for use_sim_time."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection
from rosbags.typesys import Stores, get_typestore
from tqdm import tqdm

from ..core.errors import ConfigError
from ..interrupts import Interrupted, as_flag, describe
from ..io.bagqos import replay_values
from ..io.bagread import DAMAGE_ERRORS, BagError, bag_paths, describe_error
from ..topics import CLOCK_TOPIC
from .record import message_class

# A reliable writer keeps its last WRITER_DEPTH messages per topic for subscribers that have not acknowledged them:
# a subscriber starved of CPU for a few seconds (2400 msg/s replayed into a node sharing a loaded machine) must not
# lose what it has not taken yet, so several seconds' worth; at the end, up to DRAIN_S for the last of them.
WRITER_DEPTH = 10_000
DRAIN_S = 30.0
STOP_POLL_S = 0.1  # how often a wait for the next message looks for a stop signal (s)


@dataclass(frozen=True)
class ReplayStats:
    """What a replay published: messages, loops run, and the bag span (s) it covered per loop."""

    messages: int
    loops: int
    span_s: float


def _deep_reliable() -> Any:
    """RELIABLE, VOLATILE, depth WRITER_DEPTH: what a replayed topic offers unless the recording says otherwise."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=WRITER_DEPTH, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def offered(conn: Connection) -> Any:
    """The QoS profile to offer for a recorded connection: what its publishers offered (stored in the bag by
    `record`, the results bag and simulated bags): a latched topic stays latched (TRANSIENT_LOCAL, its depth), a
    deadline and liveliness lease are offered again (the interlock's consumers request them); RELIABLE, depth
    WRITER_DEPTH otherwise (and for bags that stored no QoS)."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    values = replay_values(getattr(conn.ext, "offered_qos_profiles", None) or [])
    if values is None or not values.transient_local:
        qos = _deep_reliable()
    else:
        qos = QoSProfile(depth=values.depth, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if values is not None and values.deadline_ns is not None:
        qos.deadline = Duration(nanoseconds=values.deadline_ns)
    if values is not None and values.lease_ns is not None:
        qos.liveliness = LivelinessPolicy.AUTOMATIC
        qos.liveliness_lease_duration = Duration(nanoseconds=values.lease_ns)
    return qos


def replay(path: str | Path, *, rate: float = 1.0, clock: bool = False, topics: Sequence[str] | None = None,
           loop: bool = False, wait_s: float = 2.0, clock_hz: float = 100.0, max_loops: int | None = None,
           on_status: Callable[[str], None] = print) -> ReplayStats:
    """Publish every message of the bag at bag time / rate; Ctrl-C stops. Returns what was published."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    if not rate > 0:
        raise ConfigError(f"--rate must be positive, got {rate}")
    paths = bag_paths(path)
    try:
        reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except (*DAMAGE_ERRORS, FileNotFoundError) as exc:
        raise BagError(f"{path}: cannot open bag: {describe_error(exc)}") from None
    conns = [c for c in reader.connections if not topics or c.topic in topics]
    if topics and (unknown := sorted(set(topics) - {c.topic for c in conns})):
        reader.close()
        have = ", ".join(sorted({c.topic for c in reader.connections}))
        raise BagError(f"{path}: no topic {', '.join(unknown)} in the bag (it has {have})")
    if not conns:
        reader.close()
        raise BagError(f"{path}: nothing to replay (no topics)")
    start_ns, end_ns = int(reader.start_time), int(reader.end_time)
    span_ns = max(1, end_ns - start_ns)

    context = rclpy.Context()
    rclpy.init(context=context)
    published = 0
    loops = 0
    try:
        node = rclpy.create_node("isolation_monitor_replay", context=context)
        pubs = {}
        for c in conns:
            if c.topic in pubs:
                continue
            try:
                cls = message_class(c.msgtype)
            except ConfigError as exc:
                if topics:  # asked for by name: a hard error
                    raise
                on_status(f"skipping {c.topic}: {exc}")
                continue
            pubs[c.topic] = node.create_publisher(cls, c.topic, offered(c))
        conns = [c for c in conns if c.topic in pubs]
        if not conns:
            raise BagError(f"{path}: no topic of the bag has a message type available here")
        # /clock as deep as the data: a subscriber whose side of discovery completes after the replay saw it
        # (under load, 0.8 s of a run at rate 3) recovers the first ticks from the history, as the sensors do
        clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, _deep_reliable()) if clock else None
        everyone = [*pubs.values(), *([clock_pub] if clock_pub is not None else [])]
        _wait_for_subscribers(everyone, wait_s)  # /clock too: use_sim_time nodes must not miss its start
        on_status(f"replaying {sum(c.msgcount for c in conns)} messages on {len(pubs)} topics over "
                  f"{span_ns * 1e-9:.1f} s at rate {rate:g}" + (" with /clock" if clock else ""))
        clock_step = int(1e9 / clock_hz)
        bar = tqdm(total=sum(c.msgcount for c in conns), unit="msg", unit_scale=True, desc="replay", disable=None,
                   leave=False, file=sys.stderr)
        # a stop signal only sets a flag, checked between messages: a signal landing between a publish and its
        # count would make the count one short of what subscribers received
        try:
            with as_flag() as stopped:
                while True:
                    offset = loops * (span_ns + clock_step)  # /clock keeps running forward across loops
                    wall0 = time.monotonic()
                    last_clock = None
                    for conn, ts, raw in reader.messages(connections=conns):
                        due = wall0 + (ts - start_ns) * 1e-9 / rate
                        while (delay := due - time.monotonic()) > 0 and stopped() is None:
                            time.sleep(min(delay, STOP_POLL_S))
                        if (sig := stopped()) is not None:
                            raise Interrupted(sig)
                        if clock_pub is not None and (last_clock is None or ts - last_clock >= clock_step):
                            msg = Clock()
                            t = ts + offset
                            msg.clock.sec, msg.clock.nanosec = divmod(t, 1_000_000_000)
                            clock_pub.publish(msg)
                            last_clock = ts
                        pubs[conn.topic].publish(raw)
                        published += 1
                        if published % 1000 == 0:
                            bar.update(1000)
                    loops += 1
                    if not loop or (max_loops is not None and loops >= max_loops):
                        break
        except DAMAGE_ERRORS as exc:
            raise BagError(f"{path}: bag is damaged after {published} replayed messages: "
                           f"{describe_error(exc)}") from None
        except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM, SIGHUP: stop, and deliver what was published
            on_status(f"replay {describe(exc)}")
        finally:
            bar.close()
        _drain(everyone)
        node.destroy_node()
    finally:
        reader.close()
        context.try_shutdown()
    on_status(f"published {published} messages")
    return ReplayStats(published, loops, span_ns * 1e-9)


def _drain(pubs: list, timeout_s: float = DRAIN_S) -> None:
    """Wait until subscribers have acknowledged everything published (reliable topics), so the last messages
    are not lost with the writer when the process ends right after publishing them."""
    from rclpy.duration import Duration

    end = time.monotonic() + timeout_s
    for pub in pubs:
        left = max(end - time.monotonic(), 0.0)
        pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def _wait_for_subscribers(pubs: list, wait_s: float) -> None:
    """Give discovery up to `wait_s` to match at least one subscriber on every topic (it can take ~3 s)."""
    end = time.monotonic() + wait_s
    while time.monotonic() < end and not all(p.get_subscription_count() > 0 for p in pubs):
        time.sleep(0.02)
