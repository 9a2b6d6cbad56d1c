"""Coordinate frames of a facility, and the geometry the live view draws (no ROS here; ros/markers.py publishes it).

Convention (docs/ros.md, "Frames"):
- `BLOCK_FRAME` (`isolation_block`) is the facility frame: right-handed, z up, origin at the facility origin,
  the frame every position of the facility file is given in. The block's rest geometry, its supports and its
  mode shapes are drawn in it.
- each sensor has its own frame, `sensor_frame(sensor)`: the facility's `frame_id` for it when declared, else
  `<sensor name, lower case>_imu` (`a1_imu`), placed at the sensor's position with the sensor's rotation
  (`Sensor.rotation`: its columns are the sensor's x, y, z axes in facility axes). Its Imu messages carry that
  frame_id (the simulator's do), and the identifier notes a message that carries another sensor's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .model.facility import Facility, Sensor
from .model.rigid_body import rigid_map

BLOCK_FRAME = "isolation_block"


def sensor_frame(sensor: Sensor) -> str:
    """The frame_id of a sensor's messages: the declared one, else `<name>_imu` in lower case."""
    return sensor.frame_id or f"{sensor.name.lower()}_imu"


def quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a proper rotation matrix (Shepperd's method: stable for every angle), w >= 0."""
    r = np.asarray(rotation, float)
    trace = float(np.trace(r))
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s)
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        v = np.zeros(3)
        v[i] = 0.25 * s
        v[j] = (r[j, i] + r[i, j]) / s
        v[k] = (r[k, i] + r[i, k]) / s
        q = (v[0], v[1], v[2], (r[k, j] - r[j, k]) / s)
    out = np.array(q, float)
    out = out / np.linalg.norm(out)
    if out[3] < 0:
        out = -out
    return float(out[0]), float(out[1]), float(out[2]), float(out[3])


def sensor_poses(facility: Facility) -> list[tuple[str, np.ndarray, tuple[float, float, float, float]]]:
    """(frame, position, quaternion) of every sensor (block, then floor) in the block frame."""
    return [(sensor_frame(s), np.asarray(s.position, float), quaternion(s.rotation)) for s in facility.all_sensors]


def block_box(facility: Facility) -> tuple[np.ndarray, np.ndarray]:
    """Corner ranges of a box sketching the block: spans supports and sensors, from the floor to the sensors."""
    pts = np.array([s.position for s in facility.supports] + [s.position for s in facility.sensors])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return np.array([lo[0], lo[1], min(0.0, lo[2])]), hi


def box_edges(lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The 12 edges of the axis-aligned box [lo, hi]."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(corners[a] != corners[b]) == 1]
    return [(corners[a], corners[b]) for a, b in pairs]


def displaced(points: np.ndarray, shape: np.ndarray, cg: np.ndarray, scale: float) -> np.ndarray:
    """Points of the rigid block moved by `scale` times the mode shape `shape` (q about `cg`)."""
    return np.array([p + scale * (rigid_map(p - cg) @ shape) for p in np.asarray(points, float)])


def shape_scale(edges: Sequence[tuple[np.ndarray, np.ndarray]], shape: np.ndarray, cg: np.ndarray,
                size: float, fraction: float = 0.2) -> float:
    """The factor that makes the largest corner motion of `shape` `fraction` of the block's `size`."""
    motion = max(float(np.linalg.norm(rigid_map(p - cg) @ shape)) for a, b in edges for p in (a, b))
    return fraction * size / motion if motion > 0 else 0.0


def frame_problem(index: int, frame: str, sensors: Sequence[Sensor]) -> str | None:
    """Why sensor `index`'s messages carrying `frame` look wrong, or None: a declared frame_id must match; an
    undeclared one must not be another sensor's name, declared frame or conventional frame (swapped cables or
    topics). Generic frames shared by all sensors (`imu_link`) are fine."""
    s = sensors[index]
    if s.frame_id:
        return None if frame == s.frame_id else f"{s.name} carries frame_id {frame!r}, the facility says " \
                                                 f"{s.frame_id!r}"
    for other in sensors:
        if other is not s and frame and frame.lower() in {other.name.lower(), sensor_frame(other).lower()}:
            return f"{s.name} carries frame_id {frame!r}, which is sensor {other.name}'s: swapped cables or topics?"
    return None
