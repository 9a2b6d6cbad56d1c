"""Deploying the ROS 2 way, over real DDS: lifecycle transitions through the nodes' services, the Trigger services
(re-baseline, reload the facility file), and two facilities side by side in one graph by namespace."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from test_ros_nodes import window

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.results import Level
from isolation_monitor.core.sim.generator import generate_facility
from isolation_monitor.interlock_client import NOT_OK, STALE, InterlockClient
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.ros.common import LATCHED_QOS
from isolation_monitor.status_names import INTERLOCK_STATUS_NAME, ISOLATION_STATUS_NAME, sensor_status_name
from isolation_monitor.topics import SIM_TRUTH_TOPIC, WINDOW_TOPIC, absolute

TIMEOUT = 10.0  # discovery can take 3 s; the rest well under 1 s


def call(suite, node, srv_type, name: str, request, timeout_s: float = TIMEOUT):
    """Call a service over DDS from `node` (spun by the suite) and return the response."""
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout_s), f"no service {name}"
        future = client.call_async(request)
        assert suite.wait_until(future.done, timeout_s), f"{name}: no response"
        return future.result()
    finally:
        node.destroy_client(client)


def transition(suite, node, target: str, transition_id: int) -> bool:
    return call(suite, node, ChangeState, f"{target}/change_state",
                ChangeState.Request(transition=Transition(id=transition_id))).success


def state(suite, node, target: str) -> str:
    return call(suite, node, GetState, f"{target}/get_state", GetState.Request()).current_state.label


def test_managed_nodes_follow_their_transitions(model):
    ns = "/lc"
    specs = [NodeSpec("model"), NodeSpec("identifier", parameters={"worker": "thread"}),
             NodeSpec("monitor", parameters={"input_timeout_s": 0.0, "diagnosis_reference": "model"}),
             NodeSpec("probe")]
    nodes = ("rigid_body_model", "modal_identifier", "deviation_monitor")
    with bringup(specs, namespace=ns, parameters={"autostart": False}) as suite:
        probe = suite.node("probe")
        client = InterlockClient(probe, ns)
        assert [state(suite, probe, f"{ns}/{n}") for n in nodes] == ["unconfigured"] * 3
        assert client.reading().verdict == STALE  # unconfigured: no interlock publisher at all

        assert all(transition(suite, probe, f"{ns}/{n}", Transition.TRANSITION_CONFIGURE) for n in nodes)
        assert [state(suite, probe, f"{ns}/{n}") for n in nodes] == ["inactive"] * 3
        # inactive: the interlock says False with the reason; no data in or out
        assert suite.wait_until(lambda: client.reading().verdict == NOT_OK, TIMEOUT), client.reading()
        assert "inactive" in client.reading().reason
        sensor_topic = absolute(model.facility.sensors[0].topic, ns)
        assert probe.count_subscribers(sensor_topic) == 0 and probe.predicted is None

        assert all(transition(suite, probe, f"{ns}/{n}", Transition.TRANSITION_ACTIVATE) for n in nodes)
        assert suite.wait_until(lambda: probe.predicted is not None, TIMEOUT)  # the model publishes when active
        assert suite.wait_until(lambda: probe.count_subscribers(sensor_topic) == 1, TIMEOUT)
        pub = probe.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS)
        pub.publish(String(data=window(model)))
        assert suite.wait_until(lambda: client.reading().ok, TIMEOUT), client.reading()

        assert transition(suite, probe, f"{ns}/deviation_monitor", Transition.TRANSITION_DEACTIVATE)
        assert suite.wait_until(lambda: client.reading().verdict == NOT_OK, 2.0), client.reading()
        assert "inactive" in client.reading().reason
        assert transition(suite, probe, f"{ns}/modal_identifier", Transition.TRANSITION_DEACTIVATE)
        assert suite.wait_until(lambda: probe.count_subscribers(sensor_topic) == 0, TIMEOUT)
        # re-activated: the latched window comes again but is not graded twice
        windows = suite.node("monitor").windows
        assert transition(suite, probe, f"{ns}/deviation_monitor", Transition.TRANSITION_ACTIVATE)
        assert suite.wait_until(lambda: client.reading().ok, TIMEOUT), client.reading()
        assert suite.node("monitor").windows == windows

        assert transition(suite, probe, f"{ns}/deviation_monitor", Transition.TRANSITION_DEACTIVATE)
        assert transition(suite, probe, f"{ns}/deviation_monitor", Transition.TRANSITION_CLEANUP)
        assert state(suite, probe, f"{ns}/deviation_monitor") == "unconfigured"
        # its last word was False; then the publisher is gone: stale (lost liveliness) for the consumer
        assert suite.wait_until(lambda: client.reading().verdict == STALE, 5.0), client.reading()
        assert transition(suite, probe, f"{ns}/rigid_body_model", Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert state(suite, probe, f"{ns}/rigid_body_model") == "finalized"


def stiffer(path: Path, factor: float) -> None:
    """Scale every support's stiffness in a facility file (a re-calibrated file)."""
    doc = yaml.safe_load(path.read_text())
    for s in doc["supports"]:
        s["stiffness"] = [float(k) * factor for k in s["stiffness"]]  # PyYAML reads 2.47e6 as text
    path.write_text(yaml.safe_dump(doc))


def test_rebaseline_and_reload_facility_services(model, tmp_path):
    facility = tmp_path / "facility.yaml"
    shutil.copy(default_facility_path(), facility)
    ns = "/svc"
    monitor = {"input_timeout_s": 0.0, "facility_file": str(facility)}
    specs = [NodeSpec("model", parameters={"facility_file": str(facility)}), NodeSpec("monitor", parameters=monitor),
             NodeSpec("monitor", namespace="/svc_model", parameters={**monitor, "diagnosis_reference": "model"}),
             NodeSpec("probe")]
    with bringup(specs, namespace=ns) as suite:
        probe, node = suite.node("probe"), suite.node("monitor")
        client = InterlockClient(probe, ns)
        probe.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(model)))
        assert suite.wait_until(lambda: client.reading().ok, TIMEOUT), client.reading()

        res = call(suite, probe, Trigger, f"{ns}/deviation_monitor/rebaseline", Trigger.Request())
        assert res.success and "new baseline from the windows after" in res.message, res.message
        res = call(suite, probe, Trigger, "/svc_model/deviation_monitor/rebaseline", Trigger.Request())
        assert not res.success and "compares with the model" in res.message

        # a re-calibrated file: the model republishes, the monitor grades against it
        f0 = probe.predicted.column("frequency_hz")
        stiffer(facility, 1.21)
        res = call(suite, probe, Trigger, f"{ns}/rigid_body_model/reload_facility", Trigger.Request())
        assert res.success, res.message
        assert suite.wait_until(lambda: probe.predicted_count >= 2, TIMEOUT)
        np.testing.assert_allclose(probe.predicted.column("frequency_hz"), f0 * 1.1, rtol=1e-3)  # damped
        res = call(suite, probe, Trigger, f"{ns}/deviation_monitor/reload_facility", Trigger.Request())
        assert res.success and "reloaded" in res.message, res.message
        assert node.lifecycle_state == "active"
        assert node.service.model.facility.supports[0].stiffness[2] == pytest.approx(1.35e6 * 1.21)
        # the latched last window, graded again against the stiffer model: 9 % low, ERROR
        assert suite.wait_until(lambda: client.reading().verdict == NOT_OK
                                and client.reading().reason.startswith("isolation ERROR"), TIMEOUT), client.reading()

        facility.write_text("supports: [\n")  # a broken file is refused; the node keeps its model and runs on
        res = call(suite, probe, Trigger, f"{ns}/deviation_monitor/reload_facility", Trigger.Request())
        assert not res.success and "nothing changed" in res.message, res.message
        assert node.lifecycle_state == "active"
        assert node.service.model.facility.supports[0].stiffness[2] == pytest.approx(1.35e6 * 1.21)


def test_two_facilities_side_by_side_keep_their_statuses_apart(model, tmp_path):
    other = generate_facility(seed=4, kind="random")
    other_file = tmp_path / "lab2.yaml"
    other_file.write_text(yaml.safe_dump(other.mapping))
    other_model = RigidBodyModel.from_facility(load_facility(other_file))
    params = {"input_timeout_s": 0.0, "diagnosis_reference": "model"}
    specs = [NodeSpec("model", namespace="/lab1"), NodeSpec("monitor", namespace="/lab1", parameters=params),
             NodeSpec("probe", namespace="/lab1"),
             NodeSpec("model", namespace="/lab2", parameters={"facility_file": str(other_file)}),
             NodeSpec("monitor", namespace="/lab2", parameters={**params, "facility_file": str(other_file)}),
             NodeSpec("probe", namespace="/lab2"), NodeSpec("probe", name="root_probe")]
    with bringup(specs) as suite:
        lab1, lab2 = suite.node("/lab1/isolation_monitor_probe"), suite.node("/lab2/isolation_monitor_probe")
        monitors = suite.node("/lab1/deviation_monitor"), suite.node("/lab2/deviation_monitor")
        # each monitor follows its own model's predicted modes (relative topics, resolved in its namespace)
        assert suite.wait_until(lambda: lab1.predicted is not None and lab2.predicted is not None, TIMEOUT)
        np.testing.assert_allclose(lab2.predicted.column("frequency_hz"),
                                   [m.frequency_hz for m in other_model.damped_modes()])
        lab1.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(model)))
        lab2.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(other_model, 0.9)))
        iso = ISOLATION_STATUS_NAME

        def graded() -> bool:
            return all(iso in p.statuses and p.statuses[iso].level != Level.STALE for p in (lab1, lab2))

        assert suite.wait_until(graded, TIMEOUT)
        assert lab1.statuses[iso].level == Level.OK and lab2.statuses[iso].level == Level.ERROR
        assert lab1.statuses[iso].hardware_id == model.facility.name
        assert lab2.statuses[iso].hardware_id == other_model.facility.name
        assert monitors[0].interlock.ok and not monitors[1].interlock.ok
        assert suite.wait_until(lambda: lab1.isolation_ok is True and lab2.isolation_ok is False, TIMEOUT)
        # on /diagnostics the namespace is in the status names; a root-namespace listener sees neither facility's
        assert not suite.node("root_probe").statuses
        assert len(lab2.statuses) >= 6 + len(other_model.facility.sensors)  # modes, sensors, ...: lab2's own
        assert lab2.statuses[sensor_status_name("A1")].hardware_id.startswith(other_model.facility.name)


def test_a_simulation_never_reaches_the_production_interlock(model):
    """Production in the root namespace ('real' sensors published here), a simulation in /sim on the same domain:
    the production interlock never turns true and receives nothing simulated; a simulator started beside the
    live sensors refuses; simulated data reaching the production identifier make its monitor's interlock false."""
    import threading

    from sensor_msgs.msg import Imu

    from isolation_monitor.core.errors import ConfigError
    from isolation_monitor.io.imu_cdr import ImuEncoder
    from isolation_monitor.ros.common import sensor_qos

    production = [NodeSpec("model"), NodeSpec("identifier", parameters={"worker": "thread", "rate_hz": 50.0}),
                  NodeSpec("monitor", parameters={"diagnosis_reference": "model"}), NodeSpec("probe")]
    sim = {"rate_hz": 20.0, "speed": 20.0, "publish_clock": True, "sensor_reliable": True, "qos_depth": 1000}
    simulation = [NodeSpec("simulator", parameters=sim), NodeSpec("model"),
                  NodeSpec("identifier", parameters={"worker": "thread", "rate_hz": 20.0, "window_s": 240.0,
                                                     "sensor_reliable": True, "qos_depth": 1000}),
                  NodeSpec("monitor", parameters={"accept_simulated": True, "diagnosis_reference": "model",
                                                  "stale_timeout_s": 720.0}), NodeSpec("probe")]
    with bringup(production, name_suffix="_prod") as prod:
        sensors = prod.node("probe")  # the facility's real sensors, 50 Hz, on the root namespace's topics
        pubs = [sensors.create_publisher(Imu, s.topic, sensor_qos()) for s in model.facility.sensors]
        encoders = [ImuEncoder(s.name) for s in model.facility.sensors]
        stop = threading.Event()
        sent = [0]

        def real_sensors() -> None:
            while not stop.wait(0.02):
                k = sent[0]
                for pub, enc in zip(pubs, encoders, strict=True):
                    pub.publish(enc.encode_one(100 + k // 50, (k % 50) * 20_000_000, 0.0, 0.0, 9.81))
                sent[0] += 1

        feeder = threading.Thread(target=real_sensors, daemon=True)
        feeder.start()
        try:
            with bringup(simulation, use_sim_time=True, namespace="/sim", name_suffix="_sim") as simulated:
                sim_probe, sim_monitor = simulated.node("probe"), simulated.node("monitor")
                assert simulated.wait_until(lambda: sim_probe.isolation_ok is True, 60.0), sim_monitor.interlock
                assert "simulated data" in sim_monitor.interlock.reason
                iso = sim_probe.statuses[ISOLATION_STATUS_NAME]
                assert iso.values["simulated"] == "true" and iso.message.startswith("[simulated]")
                assert "simulated" in simulated.node("identifier").windows[-1].tags
                assert sensors.count_publishers("/clock") == 0  # the simulated time line stayed in /sim
            ident = prod.node("identifier")
            assert prod.node("probe").isolation_ok_history == [False]  # never true
            assert not ident.simulated and ident.window_count == 0
            assert prod.wait_until(lambda: int(ident.received.sum()) >= 4 * sent[0] - 8, 5.0)
            assert int(ident.received.sum()) <= 4 * sent[0]  # only the real sensors' messages

            # a simulator beside the live sensors refuses (at once, or within a second once discovered)
            try:
                with bringup(["simulator"], name_suffix="_beside") as beside:
                    node = beside.node("simulator")
                    assert beside.wait_until(lambda: node.refused is not None, 10.0)
                    assert "real sensors" in node.refused
                    print(f"\nsimulator beside live sensors: {node.refused}")
            except ConfigError as exc:
                assert "refusing to simulate" in str(exc) and "__ns:=/sim" in str(exc)
                print(f"\nsimulator beside live sensors: {exc}")
            # what got through anyway is marked (a simulator announces itself on sim_truth, latched): the
            # production identifier tags its windows and the interlock says why it stays false
            sensors.create_publisher(String, SIM_TRUTH_TOPIC, LATCHED_QOS).publish(String(data="{}"))
            monitor = prod.node("monitor")
            assert prod.wait_until(lambda: ident.simulated and "simulated data" in monitor.interlock.reason, 10.0)
            assert prod.wait_until(lambda: prod.node("probe").statuses[INTERLOCK_STATUS_NAME]
                                   .values["simulated"] == "true", 5.0)
            assert prod.node("probe").isolation_ok_history == [False]
        finally:
            stop.set()
            feeder.join(5.0)
