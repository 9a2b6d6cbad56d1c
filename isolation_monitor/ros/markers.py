"""isolation_monitor_markers: the facility's geometry as a latched visualization_msgs/MarkerArray, for RViz or
Foxglove: the block outline, the supports coloured by the diagnosis, the sensors in their frames, and the
predicted and identified mode shapes, animated.

Frames (core/frames.py): everything is in `isolation_block`, the facility frame; each sensor's marker sits at its
frame (`a1_imu`, or its declared frame_id) with its rotation. tf2_msgs does not install from PyPI, so the markers
carry the geometry; where a ROS install brings tf2_msgs, the sensor frames also go to /tf_static (latched).

    python -m isolation_monitor.ros.markers --png docs/markers.png   # the same MarkerArray drawn with matplotlib
"""

from __future__ import annotations

import math
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from std_msgs.msg import ColorRGBA, Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from ..core.frames import BLOCK_FRAME, block_box, box_edges, displaced, sensor_poses, shape_scale
from ..core.model.facility import Facility
from ..core.model.rigid_body import RigidBodyModel
from ..core.results import Level
from ..io.layout import Q_FIELDS, ModeTable
from ..status_names import DIAGNOSIS_STATUS_NAME, namespace_prefix
from ..topics import DIAGNOSTICS_TOPIC, IDENTIFIED_TOPIC, MARKERS_TOPIC, PREDICTED_TOPIC, TF_STATIC_TOPIC
from .common import DIAGNOSTICS_QOS, LATCHED_QOS, ParamSpec, positive
from .convert import msg_to_status, msg_to_table
from .model_node import FACILITY_PARAM, facility_from_param

GREY = (0.62, 0.62, 0.62, 1.0)
PREDICTED = (0.78, 0.16, 0.16, 1.0)
IDENTIFIED = (0.08, 0.40, 0.75, 1.0)
SENSOR = (0.1, 0.1, 0.1, 1.0)
# supports by the diagnosis: named at its level, others OK (green); unknown before the first diagnosis (grey)
LEVEL_RGBA = {Level.OK: (0.18, 0.49, 0.20, 1.0), Level.WARN: (0.94, 0.42, 0.0, 1.0),
              Level.ERROR: (0.78, 0.16, 0.16, 1.0), Level.STALE: GREY}


def _colour(rgba: Sequence[float]) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _point(p: Sequence[float]) -> Any:
    from geometry_msgs.msg import Point

    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _marker(ns: str, mid: int, kind: int, frame: str, rgba: Sequence[float], scale: Sequence[float]) -> Marker:
    m = Marker()
    m.header.frame_id = frame
    m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = (float(s) for s in scale)
    m.color = _colour(rgba)
    m.frame_locked = True
    return m


def support_levels(facility: Facility, diagnosis: Mapping[str, str] | None, level: Level | None) -> dict[str, Level]:
    """Each support's colour level: the diagnosis' named supports (`where`, `next most likely`) at its level, the
    others OK; STALE (grey) for all before a diagnosis is known."""
    names = [s.name for s in facility.supports]
    if diagnosis is None or level is None:
        return dict.fromkeys(names, Level.STALE)
    named = {diagnosis.get("where", "")} | {n.strip() for n in diagnosis.get("next most likely", "").split(",")}
    out = dict.fromkeys(names, Level.OK)
    if diagnosis.get("kind") in ("support", "bridge", "payload"):
        for n in names:
            if n in named:
                out[n] = level if n == diagnosis.get("where") else Level.WARN  # the runners-up
    return out


def marker_array(model: RigidBodyModel, *, levels: Mapping[str, Level] | None = None,
                 predicted: ModeTable | None = None, identified: ModeTable | None = None, phase: float = math.pi / 2,
                 stamp: Any = None, frame: str = BLOCK_FRAME) -> MarkerArray:
    """The scene at animation `phase` (rad): block outline, supports, sensors with their names, and each mode
    shape of the predicted and identified tables (q about the model's CG) displaced by sin(phase)."""
    fac = model.facility
    lo, hi = block_box(fac)
    size = float(np.max(hi - lo))
    edges = box_edges(lo, hi)
    cg = model.mass_properties.cg
    markers: list[Marker] = []
    outline = _marker("block", 0, Marker.LINE_LIST, frame, GREY, (0.01 * size, 0, 0))
    outline.points = [_point(p) for a, b in edges for p in (a, b)]
    markers.append(outline)
    levels = levels or {s.name: Level.STALE for s in fac.supports}
    for i, s in enumerate(fac.supports):
        m = _marker("supports", i, Marker.SPHERE, frame, LEVEL_RGBA[levels.get(s.name, Level.STALE)],
                    (0.04 * size,) * 3)
        m.pose.position = _point(s.position)
        m.text = s.name
        markers.append(m)
    for i, (name, position, q) in enumerate(sensor_poses(fac)):
        m = _marker("sensors", i, Marker.CUBE, frame, SENSOR, (0.035 * size, 0.02 * size, 0.01 * size))
        m.pose.position = _point(position)
        m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = q
        m.text = name
        markers.append(m)
        label = _marker("sensor names", i, Marker.TEXT_VIEW_FACING, frame, SENSOR, (0, 0, 0.04 * size))
        label.pose.position = _point(position + np.array([0.0, 0.0, 0.05 * size]))
        label.text = name
        markers.append(label)
    for table, what, rgba in ((predicted, "predicted", PREDICTED), (identified, "identified", IDENTIFIED)):
        if table is None:
            continue
        q = table.columns(Q_FIELDS)
        f = table.column("frequency_hz")
        for k in range(table.n_modes):
            shape = q[k]
            scale = shape_scale(edges, shape, cg, size) * math.sin(phase)
            m = _marker(f"{what} mode {k + 1}", 0, Marker.LINE_LIST, frame, rgba, (0.008 * size, 0, 0))
            m.points = [_point(p) for a, b in edges for p in displaced(np.array([a, b]), shape, cg, scale)]
            m.text = f"{what} mode {k + 1}: {f[k]:.3f} Hz"
            markers.append(m)
    if stamp is not None:
        for m in markers:
            m.header.stamp = stamp
    return MarkerArray(markers=markers)


def tf_static(facility: Facility, stamp: Any, frame: str = BLOCK_FRAME) -> Any | None:
    """The sensor frames as a tf2_msgs/TFMessage for /tf_static, None where tf2_msgs is not installed (pip)."""
    try:
        from geometry_msgs.msg import TransformStamped
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    out = []
    for name, position, q in sensor_poses(facility):
        t = TransformStamped()
        t.header.frame_id, t.header.stamp, t.child_frame_id = frame, stamp, name
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (float(v) for v in position)
        t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w = q
        out.append(t)
    return TFMessage(transforms=out)


class GeometryMarkers(Node):
    """Publishes `isolation_monitor/markers` (latched, RELIABLE + TRANSIENT_LOCAL depth 1), animating the mode
    shapes every `animation_period_s`; follows the predicted and identified tables and the diagnosis status of
    its namespace."""

    DEFAULT_NAME = "isolation_monitor_markers"
    PARAMS = (
        FACILITY_PARAM,
        ParamSpec("animation_period_s", 0.1, "time between animation frames of the mode shapes, s", low=0.01,
                  high=60.0),
        ParamSpec("animation_cycle_s", 2.0, "one oscillation of the drawn mode shapes, s", low=0.1, high=600.0),
    )

    def __init__(self, name: str | None = None, *, parameter_overrides: Sequence[Any] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(name or self.DEFAULT_NAME, parameter_overrides=list(parameter_overrides or ()), **kwargs)
        for spec in self.PARAMS:
            self.declare_parameter(spec.name, spec.default, spec.descriptor())
        values = {s.name: self.get_parameter(s.name).value for s in self.PARAMS}
        positive(values, "animation_period_s", "animation_cycle_s")
        self.model = RigidBodyModel.from_facility(facility_from_param(values["facility_file"]))
        self.cycle_s = float(values["animation_cycle_s"])
        self._lock = threading.Lock()
        self.predicted: ModeTable | None = None
        self.identified: ModeTable | None = None
        self.levels = support_levels(self.model.facility, None, None)
        self.published = 0
        self._phase = 0.0
        self._prefix = namespace_prefix(self.get_namespace())
        self._diagnosis_name = self._prefix + DIAGNOSIS_STATUS_NAME
        self.pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, LATCHED_QOS)
        self.create_subscription(Float64MultiArray, PREDICTED_TOPIC, self._on_predicted, LATCHED_QOS)
        self.create_subscription(Float64MultiArray, IDENTIFIED_TOPIC, self._on_identified, LATCHED_QOS)
        self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, DIAGNOSTICS_QOS)
        self._period = float(values["animation_period_s"])
        self.create_timer(self._period, self._tick)
        tf = tf_static(self.model.facility, self.get_clock().now().to_msg())
        if tf is not None:  # a ROS install: the sensor frames on /tf_static too
            from tf2_msgs.msg import TFMessage

            self.create_publisher(TFMessage, TF_STATIC_TOPIC, LATCHED_QOS).publish(tf)
        self._tick()

    def _on_predicted(self, msg: Float64MultiArray) -> None:
        with self._lock:
            self.predicted = msg_to_table(msg)

    def _on_identified(self, msg: Float64MultiArray) -> None:
        with self._lock:
            self.identified = msg_to_table(msg)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == self._diagnosis_name:
                status = msg_to_status(st, self._prefix)
                if status is not None:
                    with self._lock:
                        self.levels = support_levels(self.model.facility, status.values, status.level)

    def scene(self) -> MarkerArray:
        """The MarkerArray at the present animation phase."""
        with self._lock:
            return marker_array(self.model, levels=self.levels, predicted=self.predicted, identified=self.identified,
                                phase=self._phase, stamp=self.get_clock().now().to_msg())

    def _tick(self) -> None:
        self._phase = (self._phase + 2 * math.pi * self._period / self.cycle_s) % (2 * math.pi)
        self.pub.publish(self.scene())
        self.published += 1


def plot_markers(array: MarkerArray, path: str | Path, modes: Sequence[str] = ()) -> Path:
    """Draw a MarkerArray with matplotlib (what RViz would show): one 3-D panel per namespace in `modes` (all mode
    namespaces by default), each with the block, supports and sensors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_ns: dict[str, list[Marker]] = {}
    for m in array.markers:
        by_ns.setdefault(m.ns, []).append(m)
    panels = list(modes) or [ns for ns in by_ns if " mode " in ns]
    cols = 3
    rows = max(1, math.ceil(len(panels) / cols))
    fig = plt.figure(figsize=(13, 4.2 * rows))
    for k, ns in enumerate(panels or [""]):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        for group in ("block", "supports", "sensors", "sensor names", ns):
            for m in by_ns.get(group, []):
                rgba = (m.color.r, m.color.g, m.color.b, m.color.a)
                if m.type == Marker.LINE_LIST:
                    pts = np.array([[p.x, p.y, p.z] for p in m.points])
                    for a, b in zip(pts[0::2], pts[1::2], strict=True):
                        ax.plot(*np.c_[a, b], color=rgba, lw=1.0 if group == "block" else 1.4)
                elif m.type in (Marker.SPHERE, Marker.CUBE):
                    p = m.pose.position
                    ax.scatter([p.x], [p.y], [p.z], color=[rgba], s=40 if m.type == Marker.SPHERE else 22,
                               marker="o" if m.type == Marker.SPHERE else "s", depthshade=False)
                elif m.type == Marker.TEXT_VIEW_FACING:
                    p = m.pose.position
                    ax.text(p.x, p.y, p.z, m.text, fontsize=6, color=rgba)
        title = next((m.text for m in by_ns.get(ns, []) if m.text), ns)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_box_aspect(None, zoom=0.85)
    frame = array.markers[0].header.frame_id if array.markers else BLOCK_FRAME
    fig.suptitle(f"isolation_monitor/markers (MarkerArray in frame '{frame}'): supports coloured by the diagnosis")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """`--png OUT`: draw the bundled facility's scene (predicted modes; S07 named by an ERROR diagnosis)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2 or args[0] != "--png":
        print("usage: python -m isolation_monitor.ros.markers --png OUT.png", file=sys.stderr)
        return 2
    from ..io.config import default_facility_path, load_facility
    from ..io.layout import predicted_table

    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    table = predicted_table(model.damped_modes(), model.sensor_map(), model.facility.sensor_names)
    levels = support_levels(model.facility, {"kind": "support", "where": "S07", "next most likely": "S05, S09"},
                            Level.ERROR)
    plot_markers(marker_array(model, levels=levels, predicted=table), args[1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
