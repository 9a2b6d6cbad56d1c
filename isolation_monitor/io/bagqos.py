"""QoS profiles in bags: what a recording stores as each topic's offered QoS (metadata.yaml
`offered_qos_profiles`, MCAP channel metadata) and what a replay offers back from it. No rclpy here: the ROS
side converts its QoSProfile to and from `QosValues`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

_NEVER = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)
_NEVER_NS = 0x7FFFFFFF * 1_000_000_000 + 0xFFFFFFFF


@dataclass(frozen=True)
class QosValues:
    """The policies of one endpoint that matter for matching and playback; durations in ns (None: infinite)."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10
    deadline_ns: int | None = None
    lease_ns: int | None = None  # liveliness lease (AUTOMATIC liveliness)


def _time(ns: int | None) -> QosTime:
    if ns is None or ns <= 0 or ns >= _NEVER_NS:
        return _NEVER
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _ns(t: QosTime | None) -> int | None:
    if t is None:
        return None
    ns = int(t.sec) * 1_000_000_000 + int(t.nsec)
    return None if ns <= 0 or ns >= _NEVER_NS or int(t.sec) >= 0x7FFFFFFF else ns


def to_qos(values: QosValues) -> Qos:
    """A rosbags Qos record of `values`."""
    return Qos(history=QosHistory.KEEP_LAST, depth=values.depth,
               reliability=QosReliability.RELIABLE if values.reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if values.transient_local else QosDurability.VOLATILE,
               deadline=_time(values.deadline_ns), lifespan=_NEVER, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_time(values.lease_ns), avoid_ros_namespace_conventions=False)


def offered_qos(latched: bool, depth: int = 10) -> list[Qos]:
    """RELIABLE; latched topics TRANSIENT_LOCAL with depth 1 (late joiners of a replay get them), others VOLATILE."""
    return [to_qos(QosValues(reliable=True, transient_local=latched, depth=1 if latched else depth))]


def _name(policy: object) -> str:
    return str(getattr(policy, "name", policy)).upper()


def replay_values(profiles: Sequence[Qos]) -> QosValues | None:
    """What a replay should offer for a topic recorded with these publishers' `profiles` (None: none stored):
    TRANSIENT_LOCAL when every publisher was (a latched topic stays latched, with its depth), the strictest deadline
    and liveliness lease offered (so consumers requesting them, e.g. the interlock's, still match)."""
    if not profiles:
        return None
    latched = all(_name(q.durability) == "TRANSIENT_LOCAL" for q in profiles)
    deadlines = [d for q in profiles if (d := _ns(q.deadline)) is not None]
    leases = [d for q in profiles if (d := _ns(q.liveliness_lease_duration)) is not None]
    return QosValues(reliable=True, transient_local=latched,
                     depth=max(1, max(int(q.depth) for q in profiles)) if latched else 10,
                     deadline_ns=min(deadlines) if deadlines else None, lease_ns=min(leases) if leases else None)
