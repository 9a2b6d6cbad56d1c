"""The QoS profile a bag records as offered for a topic, matching what the live nodes offer on it."""

from __future__ import annotations

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

_NEVER = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)


def offered_qos(latched: bool, depth: int = 10) -> list[Qos]:
    """RELIABLE; latched topics TRANSIENT_LOCAL with depth 1 (late joiners of a replay get them), others VOLATILE."""
    return [Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else depth, reliability=QosReliability.RELIABLE,
                durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
                deadline=_NEVER, lifespan=_NEVER, liveliness=QosLiveliness.AUTOMATIC,
                liveliness_lease_duration=_NEVER, avoid_ros_namespace_conventions=False)]
