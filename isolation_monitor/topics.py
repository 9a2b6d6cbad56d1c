"""Topic names shared by the live nodes and the bag tools, defined once so recordings and nodes always agree.

Relative names resolve in the node's namespace (`__ns:=/lab1` → `/lab1/isolation_monitor/window`), so several
facilities share one ROS graph; in the root namespace they are the absolute names below with a leading `/`.
`/diagnostics` and `/clock` stay absolute, as ROS has them. Bags store absolute names (`absolute`).
"""


PREDICTED_TOPIC = "isolation_monitor/predicted_modes"
IDENTIFIED_TOPIC = "isolation_monitor/identified_modes"
WINDOW_TOPIC = "isolation_monitor/window"
ISOLATION_OK_TOPIC = "isolation_monitor/isolation_ok"
SIM_TRUTH_TOPIC = "isolation_monitor/sim_truth"
DIAGNOSTICS_TOPIC = "/diagnostics"
CLOCK_TOPIC = "/clock"
SHAKER_RUNNING_TOPIC = "shaker/running"
SHAKER_PHASE_TOPIC = "shaker/phase"


def absolute(name: str, namespace: str = "/") -> str:
    """The fully qualified name of topic `name` for a node in `namespace` (no `~` or substitutions): what a bag
    stores and what `ros2 topic list` shows."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"




MARKERS_TOPIC = "isolation_monitor/markers"  # visualization_msgs/MarkerArray in the block frame (ros/markers.py)
TF_STATIC_TOPIC = "/tf_static"
