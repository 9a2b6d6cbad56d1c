"""sensor_msgs/Imu in its little-endian CDR wire form, encoded and decoded in numpy blocks at fixed offsets.

At 4 sensors x 1 kHz, or an hour of a bag, building or parsing Imu objects in Python costs more than the
transport or the storage; bags are written and read, and nodes publish and subscribe, with serialized bytes.
Layout after the 4-byte encapsulation header: stamp.sec int32, stamp.nanosec uint32, frame_id length (with NUL)
uint32 and its bytes, padding to 8, then 4 + 9 + 3 + 9 + 3 + 9 doubles (orientation, its covariance, angular
velocity, its covariance, linear acceleration, its covariance). The one implementation for bags and nodes;
tests check it against both rclpy's and rosbags' serializers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian


def _payload_base(frame_len: int) -> int:
    """Byte offset of Imu.orientation after the encapsulation header, for a frame_id of `frame_len` bytes."""
    end = 12 + frame_len  # sec(4) nanosec(4) strlen(4) chars
    return (end + 7) // 8 * 8


class ImuEncoder:
    """Serialized Imu messages for one sensor: fixed frame id and covariances, per-message stamp and xyz.

    REP-145: orientation and angular velocity are not measured (covariance[0] = -1); the linear acceleration
    covariance is diagonal with `accel_variance` in (m/s²)².
    """

    def __init__(self, frame_id: str, accel_variance: float = 0.0) -> None:
        name = frame_id.encode() + b"\0"
        frame = name + b"\0" * (_payload_base(len(name)) - 12 - len(name))
        f8 = "<f8"
        self.dtype = np.dtype([("enc", "V4"), ("sec", "<i4"), ("nanosec", "<u4"), ("len", "<u4"),
                               ("frame", f"V{len(frame)}"), ("orientation", f8, 4), ("orientation_cov", f8, 9),
                               ("angular_velocity", f8, 3), ("angular_velocity_cov", f8, 9),
                               ("linear_acceleration", f8, 3), ("linear_acceleration_cov", f8, 9)])
        template = np.zeros(1, self.dtype)
        template["enc"] = np.void(ENCAPSULATION)
        template["len"] = len(name)
        template["frame"] = np.void(frame)
        template["orientation"] = (0.0, 0.0, 0.0, 1.0)
        template["orientation_cov"][0, 0] = -1.0
        template["angular_velocity_cov"][0, 0] = -1.0
        template["linear_acceleration_cov"][0] = np.diag([accel_variance] * 3).ravel()
        self.template = template
        self.size = self.dtype.itemsize

    def encode(self, stamp_ns: np.ndarray, xyz: np.ndarray) -> memoryview:
        """All messages back to back (stamps in integer ns); message i is bytes [i·size, (i+1)·size)."""
        arr = np.repeat(self.template, len(stamp_ns))
        sec, nsec = np.divmod(np.asarray(stamp_ns, np.int64), 10**9)
        arr["sec"] = sec
        arr["nanosec"] = nsec
        arr["linear_acceleration"] = xyz
        return memoryview(arr.tobytes())

    def encode_many(self, stamps_s: np.ndarray, xyz: np.ndarray) -> list[bytes]:
        """One bytes object per message, for publishing: header stamps from seconds (ns resolution)."""
        ns = np.round(np.asarray(stamps_s, float) * 1e9).astype(np.int64)
        block = self.encode(ns, np.asarray(xyz, float))
        size = self.size
        return [bytes(block[i:i + size]) for i in range(0, len(block), size)]

    def encode_one(self, sec: int, nanosec: int, x: float, y: float, z: float) -> bytes:
        """A single message."""
        return bytes(self.encode(np.array([sec * 10**9 + nanosec]), np.array([[x, y, z]])))


@dataclass(frozen=True)
class ImuLayout:
    """Fixed-offset layout of CDR Imu messages of one length: where stamps and accelerations are."""

    length: int
    frame_len: int

    @property
    def accel_offset(self) -> int:
        # orientation(4) orientation_cov(9) angular_velocity(3) angular_velocity_cov(9) doubles, then accel.
        return 4 + _payload_base(self.frame_len) + 8 * 25

    @staticmethod
    def of(raw: bytes) -> ImuLayout | None:
        """The layout of one raw message, or None if it is not plain little-endian CDR of a full Imu."""
        if len(raw) < 16 or raw[1] != 1:
            return None
        frame_len = int.from_bytes(raw[12:16], "little")
        layout = ImuLayout(len(raw), frame_len)
        return layout if layout.accel_offset + 24 + 72 == len(raw) else None

    def decode(self, block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(stamps s, xyz) from an (n, length) uint8 block of messages sharing this layout."""
        sec = np.ascontiguousarray(block[:, 4:8]).view("<i4")[:, 0]
        nsec = np.ascontiguousarray(block[:, 8:12]).view("<u4")[:, 0]
        o = self.accel_offset
        xyz = np.ascontiguousarray(block[:, o:o + 24]).view("<f8")
        return sec + nsec * 1e-9, xyz


def decode(buf: bytes) -> tuple[float, float, float, float]:
    """(stamp in s, ax, ay, az) of one serialized Imu; ValueError if it is not one."""
    layout = ImuLayout.of(buf)
    if layout is None:
        raise ValueError(f"not a little-endian CDR sensor_msgs/Imu ({len(buf)} bytes)")
    t, xyz = layout.decode(np.frombuffer(buf, np.uint8).reshape(1, -1))
    return float(t[0]), *map(float, xyz[0])


def decode_many(bufs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (n,) and accelerations (n, 3) of serialized Imu messages (ValueError on one that is not Imu).

    Messages of one length (one sensor: one frame id) are decoded in one numpy pass; mixed lengths go one by one.
    """
    if not bufs:
        return np.zeros(0), np.zeros((0, 3))
    n = len(bufs[0])
    layout = ImuLayout.of(bufs[0])
    if layout is None or any(len(b) != n for b in bufs):
        arr = np.array([decode(b) for b in bufs], float).reshape(len(bufs), 4)
        return arr[:, 0], arr[:, 1:]
    return layout.decode(np.frombuffer(b"".join(bufs), np.uint8).reshape(len(bufs), n))
