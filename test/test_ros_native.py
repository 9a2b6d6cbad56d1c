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


def test_managed_nodes_wait_for_their_manager_unless_driven_and_sensors_publish_reliable():
    """REP-2003 defaults over DDS: a console-script node without `autostart` stays unconfigured (a launch file or
    lifecycle manager drives it), bringup drives its own; the simulator's sensor publishers are RELIABLE, so a
    best-effort subscriber (the identifier's default) and a reliable one both match."""
    import os
    import signal
    import subprocess
    import sys

    import rclpy
    from lifecycle_msgs.srv import GetState
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import ReliabilityPolicy
    from sensor_msgs.msg import Imu

    from isolation_monitor.ros.common import sensor_qos

    proc = subprocess.Popen([sys.executable, "-m", "isolation_monitor.ros.model_node", "--ros-args", "-r",
                             "__node:=rep2003_model"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=os.environ.copy())
    try:
        with bringup([NodeSpec("simulator", parameters={"rate_hz": 20.0}), "probe"], name_suffix="_rep",
                     namespace="/rep") as suite:
            sim = suite.node("simulator")
            assert sim.lifecycle_state == "active"  # bringup drives it
            probe = suite.node("probe")
            topic = sim.resolve_topic_name(sim._facility.sensors[0].topic)
            got = {"best_effort": 0, "reliable": 0}
            for kind, reliable in (("best_effort", False), ("reliable", True)):
                probe.create_subscription(Imu, topic, lambda _m, k=kind: got.__setitem__(k, got[k] + 1),
                                          sensor_qos(reliable))
            assert suite.wait_until(lambda: min(got.values()) > 0, TIMEOUT), got
            (info,) = probe.get_publishers_info_by_topic(topic)
            assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            context = rclpy.Context()
            rclpy.init(context=context)
            try:
                node = rclpy.create_node("rep2003_client", context=context)
                executor = SingleThreadedExecutor(context=context)
                executor.add_node(node)
                client = node.create_client(GetState, "/rep2003_model/get_state")
                assert client.wait_for_service(timeout_sec=TIMEOUT)
                future = client.call_async(GetState.Request())
                executor.spin_until_future_complete(future, timeout_sec=10.0)
                assert future.result().current_state.label == "unconfigured"
                executor.shutdown()
                node.destroy_node()
            finally:
                context.try_shutdown()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0 and "waiting for a lifecycle manager" in out, out
