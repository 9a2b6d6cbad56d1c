"""Conversions between core/io objects and ROS messages (the only place that knows both)."""

from __future__ import annotations

from collections.abc import Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from ..core.results import Level, Status
from ..io.layout import Dimension, ModeTable
from ..status_names import SIMULATED_KEY


def table_to_msg(table: ModeTable) -> Float64MultiArray:
    """A mode table as a Float64MultiArray with the labelled dims of io/layout.py."""
    dims, data = table.to_layout()
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride) for d in dims]
    msg.layout.data_offset = 0
    msg.data = data
    return msg


def msg_to_table(msg: Float64MultiArray) -> ModeTable:
    """Parse a mode-table message (DataError if it is not one)."""
    dims = [Dimension(d.label, d.size, d.stride) for d in msg.layout.dim]
    return ModeTable.from_layout(dims, list(msg.data))


def status_to_msg(status: Status, prefix: str = "", simulated: bool = False) -> DiagnosticStatus:
    """A status as a DiagnosticStatus; `prefix` (a namespace, 'lab1/') goes before its name, and a status derived
    from simulated data says so in its message and a `simulated` value."""
    values = dict(status.values)
    message = status.message
    if simulated:
        values[SIMULATED_KEY] = "true"
        message = f"[simulated] {message}"
    return DiagnosticStatus(level=bytes([int(status.level)]), name=prefix + status.name, message=message,
                            hardware_id=status.hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in values.items()])


def msg_to_status(msg: DiagnosticStatus, prefix: str = "") -> Status | None:
    """The status of a DiagnosticStatus whose name starts with `prefix` (without it); None for another
    namespace's (or another package's) status."""
    if not msg.name.startswith(prefix) or "/" in msg.name[len(prefix):].split(":", 1)[0]:
        return None
    level = msg.level[0] if isinstance(msg.level, bytes | bytearray) else int(msg.level)
    return Status(msg.name[len(prefix):], Level(level), msg.message, msg.hardware_id,
                  {kv.key: kv.value for kv in msg.values})


def diagnostic_array(statuses: Sequence[Status], stamp: Time, prefix: str = "",
                     simulated: bool = False) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status_to_msg(s, prefix, simulated) for s in statuses]
    return msg


def frame_id_of(raw: bytes) -> str | None:
    """header.frame_id of a raw little-endian CDR message with a std_msgs/Header first (Imu), None if unreadable."""
    if len(raw) < 16 or raw[1] != 1:
        return None
    n = int.from_bytes(raw[12:16], "little")
    if n < 1 or 16 + n > len(raw):
        return None
    return bytes(raw[16:16 + n - 1]).decode("utf-8", "replace")
