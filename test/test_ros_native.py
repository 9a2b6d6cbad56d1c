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


CLI = ["-m", "isolation_monitor.cli"]


def _cli(*args: str, timeout: float = 120.0):
    import os
    import subprocess
    import sys

    return subprocess.run([sys.executable, *CLI, *args], capture_output=True, text=True, timeout=timeout,
                          env=os.environ.copy())


def test_record_in_a_namespace_keeps_diagnostics_interlock_latched_outputs_and_their_qos(tmp_path):
    """With a simulated suite running in /rec (as `up --simulate` runs in /sim): `record OUT` at the root records
    nothing and says where the topics are (exit 2, one line); `record OUT --namespace /rec --extra` records the
    sensors, /diagnostics, isolation_ok and the model's latched predicted modes, with the offered QoS in
    metadata.yaml and the MCAP channels; `replay` offers a latched topic latched again (a late joiner gets it)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy
    from rosbags.highlevel import AnyReader
    from std_msgs.msg import Float64MultiArray

    from isolation_monitor.io.bagread import bag_paths
    from isolation_monitor.topics import PREDICTED_TOPIC, absolute

    specs = [NodeSpec("simulator", parameters={"rate_hz": 20.0}), "model",
             NodeSpec("identifier", parameters={"rate_hz": 20.0, "window_s": 240.0, "worker": "thread"}),
             NodeSpec("monitor", parameters={"accept_simulated": True, "diagnostics_period_s": 0.5})]
    with bringup(specs, namespace="/rec", name_suffix="_rec") as suite:
        assert suite.wait_until(lambda: suite.node("simulator").published > 0, TIMEOUT)
        nothing = _cli("record", str(tmp_path / "root"), "--match-timeout", "3", "--duration", "30")
        assert nothing.returncode == 2 and nothing.stderr.count("\n") == 1, nothing.stderr
        assert "nothing to record" in nothing.stderr and "--namespace /rec" in nothing.stderr
        rec = _cli("record", str(tmp_path / "rec"), "--namespace", "/rec", "--extra", "--duration", "12")
        assert rec.returncode == 0, rec.stderr
    (segment,) = bag_paths(tmp_path / "rec")
    meta = (segment / "metadata.yaml").read_text()
    predicted = absolute(PREDICTED_TOPIC, "/rec")
    with AnyReader([segment]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    for topic in ("/rec/isolation_block/a1/imu", "/diagnostics", "/rec/isolation_monitor/isolation_ok", predicted):
        assert counts.get(topic, 0) > 0, (topic, counts)
        assert qos[topic], topic  # the publishers' offered QoS, stored
    assert counts["/rec/isolation_block/a1/imu"] > 100
    assert all(q.durability.name == "TRANSIENT_LOCAL" for q in qos[predicted])
    assert any(q.deadline.sec == 3 for q in qos["/rec/isolation_monitor/isolation_ok"])  # the interlock's deadline
    assert meta.count("offered_qos_profiles") >= 4 and "offered_qos_profiles: ''" not in meta
    mcap = next(segment.glob("*.mcap")).read_bytes()
    assert mcap.count(b"offered_qos_profiles") >= len(counts)  # MCAP channel metadata carries them too

    player = subprocess.Popen([sys.executable, *CLI, "replay", str(segment), "--wait", "0"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("late_joiner", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        end = time.monotonic() + TIMEOUT
        while not node.get_publishers_info_by_topic(predicted) and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        (info,) = node.get_publishers_info_by_topic(predicted)
        assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        time.sleep(2.0)  # the replay has published it by now: only a latched topic still delivers it
        got = []
        node.create_subscription(Float64MultiArray, predicted, got.append, LATCHED_QOS)
        while not got and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        assert got, "a late joiner receives the replayed latched predicted modes"
        executor.shutdown()
        node.destroy_node()
    finally:
        context.try_shutdown()
        player.send_signal(signal.SIGINT)
        player.communicate(timeout=60)


def test_frames_and_markers_of_a_running_suite(model):
    """The simulator's Imu carry each sensor's frame (`a1_imu`); the markers node publishes a latched MarkerArray in
    `isolation_block` (a late joiner gets it): block outline, supports coloured by the diagnosis of its namespace,
    sensors at their poses, predicted mode shapes animated; an identifier fed another sensor's frame notes it."""
    import time

    import numpy as np
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    from sensor_msgs.msg import Imu
    from visualization_msgs.msg import MarkerArray

    from isolation_monitor.core.frames import BLOCK_FRAME, quaternion, sensor_frame
    from isolation_monitor.io.imu_cdr import ImuEncoder
    from isolation_monitor.ros.common import sensor_qos
    from isolation_monitor.ros.markers import LEVEL_RGBA
    from isolation_monitor.status_names import DIAGNOSIS_STATUS_NAME, IDENTIFIER_STATUS_NAME
    from isolation_monitor.topics import MARKERS_TOPIC

    fac = model.facility
    specs = [NodeSpec("simulator", parameters={"rate_hz": 20.0}, namespace="/frm"), NodeSpec("model", namespace="/frm"),
             NodeSpec("markers", namespace="/frm"), NodeSpec("probe", namespace="/frm"),
             NodeSpec("identifier", namespace="/frx", parameters={"rate_hz": 20.0, "window_s": 240.0,
                                                                  "worker": "thread"}),
             NodeSpec("probe", name="frx_probe", namespace="/frx")]
    with bringup(specs, name_suffix="_frm") as suite:
        probe = suite.node("/frm/isolation_monitor_probe_frm")
        frames: list[str] = []
        probe.create_subscription(Imu, fac.sensors[0].topic, lambda m: frames.append(m.header.frame_id),
                                  sensor_qos())
        assert suite.wait_until(lambda: len(frames) > 3, TIMEOUT)
        assert set(frames) == {sensor_frame(fac.sensors[0])} == {"a1_imu"}
        # the diagnosis names S07: its support turns ERROR red, the others OK green
        diag = probe.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        status = DiagnosticStatus(level=bytes([2]), name=in_namespace(DIAGNOSIS_STATUS_NAME, "/frm"), message="S07",
                                  hardware_id=fac.name, values=[KeyValue(key="kind", value="support"),
                                                                KeyValue(key="where", value="S07")])
        arrays: list[MarkerArray] = []
        late = probe.create_subscription(MarkerArray, MARKERS_TOPIC, arrays.append, LATCHED_QOS)

        def ready() -> bool:
            diag.publish(DiagnosticArray(status=[status]))
            if not arrays:
                return False
            last = {(m.ns, m.id): m for m in arrays[-1].markers}
            s07 = next(m for (ns, _), m in last.items() if ns == "supports" and m.text == "S07")
            return any(ns.startswith("predicted mode") for ns, _ in last) and \
                abs(s07.color.r - LEVEL_RGBA[Level.ERROR][0]) < 1e-6
        assert suite.wait_until(ready, TIMEOUT)
        first = arrays[-1]
        time.sleep(0.5)
        assert suite.wait_until(lambda: arrays[-1] is not first, TIMEOUT)
        # a late joiner gets the latched array at once
        again: list[MarkerArray] = []
        probe.destroy_subscription(late)
        probe.create_subscription(MarkerArray, MARKERS_TOPIC, again.append, LATCHED_QOS)
        assert suite.wait_until(lambda: bool(again), TIMEOUT)

        # an identifier receiving A2's frame on A1's topic notes it
        frx = suite.node("/frx/frx_probe_frm")
        pub = frx.create_publisher(Imu, fac.sensors[0].topic, sensor_qos(True))
        enc = ImuEncoder(sensor_frame(fac.sensors[1]))

        def noted() -> bool:
            for buf in enc.encode_many(np.array([1000.0 + time.monotonic()]), np.zeros((1, 3))):
                pub.publish(buf)
            st = frx.statuses.get(IDENTIFIER_STATUS_NAME)
            return st is not None and "frame_id notes" in st.values
        assert suite.wait_until(noted, TIMEOUT)
        note = frx.statuses[IDENTIFIER_STATUS_NAME].values["frame_id notes"]
        assert "A1" in note and "A2" in note and "a2_imu" in note
    markers = {(m.ns, m.id): m for m in first.markers}
    assert {m.header.frame_id for m in first.markers} == {BLOCK_FRAME}
    assert len([k for k in markers if k[0] == "supports"]) == len(fac.supports)
    supports = {m.text: m for (ns, _), m in markers.items() if ns == "supports"}
    assert all(abs(m.color.g - LEVEL_RGBA[Level.OK][1]) < 1e-6 for name, m in supports.items() if name != "S07")
    for i, s in enumerate(fac.all_sensors):
        m = markers[("sensors", i)]
        assert m.text == sensor_frame(s)
        np.testing.assert_allclose([m.pose.position.x, m.pose.position.y, m.pose.position.z], s.position)
        q = quaternion(s.rotation)
        np.testing.assert_allclose([m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                                    m.pose.orientation.w], q, atol=1e-12)
    modes = sorted(ns for ns, _ in markers if ns.startswith("predicted mode"))
    assert modes == [f"predicted mode {k}" for k in range(1, 7)]
    assert len(markers[("block", 0)].points) == 24  # 12 edges
