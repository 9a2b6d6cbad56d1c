"""sensor_msgs/Imu in its CDR wire form, encoded and decoded with struct/numpy at fixed offsets.

At 4 sensors x 1 kHz, building or parsing Imu objects in Python costs more than the DDS transport; publishing
serialized bytes and `raw=True` subscriptions avoid that. Layout (little-endian CDR, after the 4-byte
encapsulation header; offsets relative to the payload): stamp.sec int32 @0, stamp.nanosec uint32 @4, frame_id
length (incl. NUL) uint32 @8 and bytes @12, padding to 8, then 4 + 9 + 3 + 9 + 3 + 9 doubles (orientation,
its covariance, angular velocity, its covariance, linear acceleration, its covariance). Tests check it
against rclpy's own serializer.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian
_STAMP = struct.Struct("<iI")
_LEN = struct.Struct("<I")
_ACC = struct.Struct("<3d")
_ACC_OFFSET = 200  # bytes from the first double to linear_acceleration.x


def _pad(n: int) -> int:
    return (n + 7) & ~7


class ImuEncoder:
    """Serialized Imu messages for one sensor: fixed frame id and covariances, per-message stamp and xyz.

    REP-145: orientation and angular velocity are not measured (covariance[0] = -1); the linear acceleration
    covariance is diagonal with `variance` (m/s²)².
    """

    def __init__(self, frame_id: str, variance: float = 0.0) -> None:
        name = frame_id.encode() + b"\x00"
        head = _LEN.pack(len(name)) + name
        head += b"\x00" * (_pad(8 + len(head)) - 8 - len(head))
        self._head = head
        unknown = np.zeros(9)
        unknown[0] = -1.0
        before = np.concatenate([[0.0, 0.0, 0.0, 1.0], unknown, [0.0, 0.0, 0.0], unknown])
        self._before = before.tobytes()
        self._after = (np.eye(3) * variance).ravel().tobytes()

    def encode(self, sec: int, nanosec: int, x: float, y: float, z: float) -> bytes:
        return b"".join((_ENCAPSULATION, _STAMP.pack(sec, nanosec), self._head, self._before,
                         _ACC.pack(x, y, z), self._after))

    def encode_many(self, stamps_s: np.ndarray, xyz: np.ndarray) -> list[bytes]:
        """One message per row: header stamp from seconds (ns resolution), specific force xyz (m/s²)."""
        ns = np.round(np.asarray(stamps_s, float) * 1e9).astype(np.int64)
        sec, nsec = np.divmod(ns, 1_000_000_000)
        return [self.encode(int(s), int(n), *row) for s, n, row in zip(sec.tolist(), nsec.tolist(),
                                                                        np.asarray(xyz, float).tolist(),
                                                                        strict=True)]


def decode(buf: bytes) -> tuple[float, float, float, float]:
    """(stamp in s, ax, ay, az) of one serialized Imu (ValueError if it is too short to be one)."""
    sec, nsec = _STAMP.unpack_from(buf, 4)
    (n,) = _LEN.unpack_from(buf, 12)
    x, y, z = _ACC.unpack_from(buf, 4 + _pad(12 + n) + _ACC_OFFSET)
    return sec + nsec * 1e-9, x, y, z


def decode_many(bufs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (n,) and accelerations (n, 3) of a list of serialized Imu messages."""
    rows = [decode(b) for b in bufs]
    arr = np.array(rows, float).reshape(len(rows), 4)
    return arr[:, 0], arr[:, 1:]
