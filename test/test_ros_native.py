"""ROS-native conventions over real DDS: aggregator groups per namespace, status names, QoS defaults, frames."""

from __future__ import annotations

import threading

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String
from test_ros_nodes import window

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.results import Level
from isolation_monitor.ros.analyzers import groups_of, render
from isolation_monitor.ros.common import DIAGNOSTICS_QOS, LATCHED_QOS
from isolation_monitor.status_names import INTERLOCK_STATUS_NAME, ISOLATION_STATUS_NAME, in_namespace, task_of
from isolation_monitor.topics import DIAGNOSTICS_TOPIC, WINDOW_TOPIC

TIMEOUT = 30.0


class Listener:
    """Every DiagnosticStatus heard on /diagnostics: name -> (level, hardware_id)."""

    def __init__(self, node) -> None:
        self.lock = threading.Lock()
        self.seen: dict[str, tuple[int, str]] = {}
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on, DIAGNOSTICS_QOS)

    def _on(self, msg: DiagnosticArray) -> None:
        with self.lock:
            for st in msg.status:
                self.seen[st.name] = (st.level[0] if isinstance(st.level, bytes) else int(st.level), st.hardware_id)

    def names(self) -> dict[str, tuple[int, str]]:
        with self.lock:
            return dict(self.seen)


def test_a_simulated_error_never_turns_the_facility_group_red(model):
    """/lab1 healthy and /sim in ERROR on one graph: every status is `<ns>/deviation_monitor: <task>` with the
    facility as hardware_id, and falls into exactly one group of its own namespace's generated analyzers and none
    of the other's, so /lab1's group stays OK while /sim's is ERROR."""
    params = {"input_timeout_s": 0.0, "diagnosis_reference": "model", "diagnostics_period_s": 0.2}
    specs = [NodeSpec("model", namespace="/lab1"), NodeSpec("monitor", namespace="/lab1", parameters=params),
             NodeSpec("probe", namespace="/lab1"),
             NodeSpec("model", namespace="/sim"), NodeSpec("monitor", namespace="/sim", parameters=params),
             NodeSpec("probe", namespace="/sim"), NodeSpec("probe", name="root_listener")]
    with bringup(specs, name_suffix="_agg") as suite:
        listener = Listener(suite.node("root_listener_agg"))
        lab1, sim = suite.node("/lab1/isolation_monitor_probe_agg"), suite.node("/sim/isolation_monitor_probe_agg")
        assert suite.wait_until(lambda: lab1.predicted is not None and sim.predicted is not None, TIMEOUT)
        lab1.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(model)))
        sim.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(model, 0.9)))
        want = {in_namespace(n, ns) for n in (ISOLATION_STATUS_NAME, INTERLOCK_STATUS_NAME) for ns in ("/lab1", "/sim")}

        def graded() -> bool:
            seen = listener.names()
            return want <= set(seen) and seen[in_namespace(ISOLATION_STATUS_NAME, "/sim")][0] == Level.ERROR \
                and seen[in_namespace(ISOLATION_STATUS_NAME, "/lab1")][0] == Level.OK

        assert suite.wait_until(graded, TIMEOUT), listener.names()
        seen = listener.names()
    assert all(name.split("/", 1)[0] in ("lab1", "sim") and name.split("/", 1)[1].startswith("deviation_monitor: ")
               for name in seen), sorted(seen)
    assert all(hw.split("/")[0] == model.facility.name for _, hw in seen.values())
    groups = {}
    for ns in ("/lab1", "/sim"):
        params_ns = yaml.safe_load(render([ns]))["/**/analyzers"]["ros__parameters"]
        mine = [n for n in seen if n.startswith(ns[1:] + "/")]
        assert all(len(groups_of(n, params_ns)) == 1 for n in mine), ns
        assert not any(groups_of(n, params_ns) for n in seen if n not in mine), ns
        groups[ns] = max(seen[n][0] for n in mine if task_of(n) != "interlock")
    assert groups == {"/lab1": Level.OK, "/sim": Level.ERROR}
