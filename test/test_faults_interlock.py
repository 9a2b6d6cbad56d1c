"""Fault campaign v2, the interlock over real DDS (docs/reliability.md, issue 24): two monitors on one isolation_ok,
node names held twice, a monitor that stalls (SIGSTOP / SIGCONT) after its identifier, lifecycle requests the
state does not allow. Monitors and identifiers run as their own processes where a signal must reach them; the
consumer is `InterlockClient` (and `isolation-monitor interlock`) in this process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, String
from test_ros_nodes import window

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.interlock_client import NOT_OK, OK, InterlockClient, judge
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.ros.common import LATCHED_QOS, init_context, interlock_qos, sensor_qos
from isolation_monitor.status_names import IDENTIFIER_STATUS_NAME, INTERLOCK_STATUS_NAME
from isolation_monitor.topics import ISOLATION_OK_TOPIC, WINDOW_TOPIC, absolute

DISCOVERY_S = 60.0  # a process' start (rclpy, the diagnosis' hypotheses) and DDS discovery on a busy machine
CLI = [sys.executable, "-m", "isolation_monitor.cli"]


def node_process(module: str, namespace: str, *params: str) -> subprocess.Popen:
    args = [sys.executable, "-m", f"isolation_monitor.ros.{module}", "--ros-args", "-r", f"__ns:={namespace}",
            "-p", "autostart:=true"]  # a node started by hand waits for a lifecycle manager otherwise
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())


def ended(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.kill()
    return proc.communicate(timeout=30)[0]


class Consumer:
    """A shaker controller's side in this process: an InterlockClient and every isolation_ok value with its
    arrival time, spun in a thread."""

    def __init__(self, namespace: str) -> None:
        self.context = init_context(["faults_interlock"])
        self.node = Node("faults_interlock_consumer", context=self.context)
        self.client = InterlockClient(self.node, namespace)
        self.values: list[tuple[float, bool]] = []
        self.node.create_subscription(Bool, absolute(ISOLATION_OK_TOPIC, namespace),
                                      lambda m: self.values.append((time.monotonic(), bool(m.data))),
                                      interlock_qos(3.0))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def wait(self, verdict: str, timeout_s: float, words: str = "") -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            r = self.client.reading()
            if r.verdict == verdict and words in r.reason:
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def test_two_monitors_on_one_interlock_hold_it_false_and_name_each_other(model):
    """A second deviation_monitor (same name, stricter thresholds, its own process) in the namespace of a running
    one: both say False with the reason, the client and the CLI read NOT OK, the duplicate name is reported; when
    it goes, the first monitor's interlock comes back."""
    ns = "/f2_two"
    specs = [NodeSpec("monitor", parameters={"input_timeout_s": 0.0, "diagnosis_reference": "model"}),
             NodeSpec("probe")]
    with bringup(specs, namespace=ns) as suite:
        monitor, probe = suite.node("monitor"), suite.node("probe")
        client = InterlockClient(probe, ns)
        probe.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(model)))
        assert suite.wait_until(lambda: client.reading().ok, DISCOVERY_S), client.reading()
        second = node_process("monitor_node", ns, "input_timeout_s:=0.0", "diagnosis_reference:=model",
                              "frequency_warn_pct:=0.5", "frequency_error_pct:=0.6")
        try:
            assert suite.wait_until(lambda: "2 publishers" in monitor.interlock.reason, DISCOVERY_S), \
                monitor.interlock
            assert not monitor.interlock.ok and "only one deviation monitor" in monitor.interlock.reason
            assert suite.wait_until(lambda: client.reading().verdict == NOT_OK, 5.0), client.reading()
            assert "publishers" in client.reading().reason
            st = probe.statuses[INTERLOCK_STATUS_NAME]
            assert suite.wait_until(
                lambda: probe.statuses[INTERLOCK_STATUS_NAME].values.get("duplicate node names")
                == "deviation_monitor", 5.0), st
            res = subprocess.run([*CLI, "interlock", "--namespace", ns], capture_output=True, text=True, timeout=60)
            assert res.returncode == 1 and res.stdout.startswith("NOT OK") and "publishers" in res.stdout, res.stdout
            second.send_signal(signal.SIGINT)
            out = second.communicate(timeout=30)[0]
            assert "publishers of" in out and "held by more than one node" in out, out
            # alone again: the first monitor's interlock is true once the graph has forgotten the second
            assert suite.wait_until(lambda: client.reading().ok, DISCOVERY_S), client.reading()
        finally:
            ended(second)


def test_the_consumer_rule_refuses_more_than_one_publisher():
    assert judge(True, 0.1, 3.0, publishers=1).verdict == OK
    reading = judge(True, 0.1, 3.0, publishers=2)
    assert reading.verdict == NOT_OK and "2 publishers" in reading.reason


def test_a_monitor_resumed_after_a_stall_never_repeats_its_old_true(model):
    """SIGSTOP the identifier, then the monitor 0.5 s later; SIGCONT the monitor only: every isolation_ok after
    the CONT is False (its inputs are judged anew at every heartbeat); SIGCONT the identifier: OK again."""
    ns = "/f2_stall"
    ident = node_process("identifier_node", ns, "worker:=thread", "rate_hz:=50.0")
    monitor = node_process("monitor_node", ns, "diagnosis_reference:=model")
    consumer = Consumer(ns)
    facility = model.facility
    node = Node("f2_stall_sensors", context=consumer.context, namespace=ns)
    pubs = [node.create_publisher(Imu, s.topic, sensor_qos(True, 100)) for s in facility.sensors]
    encoders = [ImuEncoder(s.name) for s in facility.sensors]
    stop = threading.Event()

    def sensors() -> None:
        k = 0
        while not stop.wait(0.02):
            for pub, enc in zip(pubs, encoders, strict=True):
                pub.publish(enc.encode_one(100 + k // 50, (k % 50) * 20_000_000, 0.0, 0.0, 9.81))
            k += 1

    feeder = threading.Thread(target=sensors, daemon=True)
    feeder.start()
    try:
        node.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(model)))
        assert consumer.wait(OK, 2 * DISCOVERY_S), consumer.client.reading()
        ident.send_signal(signal.SIGSTOP)
        time.sleep(0.5)
        monitor.send_signal(signal.SIGSTOP)
        time.sleep(4.0)
        resumed = time.monotonic()
        monitor.send_signal(signal.SIGCONT)
        time.sleep(3.0)
        after = [v for t, v in consumer.values if t > resumed]
        assert after and not any(after), after
        assert consumer.client.reading().verdict != OK
        assert "identifier" in consumer.client.reading().reason or "sensor data" in consumer.client.reading().reason
        ident.send_signal(signal.SIGCONT)
        assert consumer.wait(OK, 10.0), consumer.client.reading()
    finally:
        stop.set()
        feeder.join(5.0)
        for p in (ident, monitor):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
        for p in (ident, monitor):
            ended(p)
        node.destroy_node()
        consumer.close()


def _call(suite, node, srv_type, name, request, timeout_s=10.0, tries=3):
    """A service call over DDS. A response can be lost while the server's reply writer has not yet matched this
    client's reader (discovery, on a loaded machine): the request is sent again, up to `tries` times (the calls
    made here are idempotent, or checked by get_state after)."""
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout_s), f"no service {name}"
        for _ in range(tries):
            future = client.call_async(request)
            if suite.wait_until(future.done, timeout_s / 2):
                return future.result()
            client.remove_pending_request(future)
        raise AssertionError(f"{name}: no response to {tries} requests (the node died?)")
    finally:
        node.destroy_client(client)


@pytest.mark.parametrize(("autostart", "transition", "state"), [
    (True, Transition.TRANSITION_CONFIGURE, "active"),
    (True, Transition.TRANSITION_ACTIVATE, "active"),
    (False, Transition.TRANSITION_ACTIVATE, "unconfigured"),
    (False, Transition.TRANSITION_DEACTIVATE, "unconfigured"),
    (False, Transition.TRANSITION_CLEANUP, "unconfigured"),
])
def test_a_lifecycle_request_the_state_does_not_allow_is_answered_false_and_the_node_lives(
        autostart, transition, state, capfd):
    ns = f"/f2_lc_{int(autostart)}_{transition}"
    specs = [NodeSpec("monitor", parameters={"input_timeout_s": 0.0, "diagnosis_reference": "model"}),
             NodeSpec("probe")]
    with bringup(specs, namespace=ns, parameters={"autostart": autostart}) as suite:
        probe = suite.node("probe")
        target = f"{ns}/deviation_monitor"
        res = _call(suite, probe, ChangeState, f"{target}/change_state",
                    ChangeState.Request(transition=Transition(id=transition)))
        assert res.success is False
        # the executor thread lives on: the node still answers, in its state
        assert _call(suite, probe, GetState, f"{target}/get_state", GetState.Request()).current_state.label == state
        if not autostart:  # a valid request after the refused one works
            _call(suite, probe, ChangeState, f"{target}/change_state", ChangeState.Request(
                transition=Transition(id=Transition.TRANSITION_CONFIGURE)))
            assert _call(suite, probe, GetState, f"{target}/get_state", GetState.Request()).current_state.label \
                == "inactive"
    err = capfd.readouterr().err
    assert "refused: not a valid transition from the state" in err, err


def test_up_answers_an_invalid_lifecycle_request_and_keeps_running():
    ns = "/f2_up_lc"
    proc = subprocess.Popen([*CLI, "up", "--namespace", ns], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=os.environ.copy())
    try:
        with bringup(["probe"], namespace=ns, name_suffix="_up_lc") as suite:
            probe = suite.node("probe")
            target = f"{ns}/deviation_monitor"
            res = _call(suite, probe, ChangeState, f"{target}/change_state",
                        ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE)),
                        timeout_s=DISCOVERY_S)
            assert res.success is False
            assert _call(suite, probe, GetState, f"{target}/get_state", GetState.Request()).current_state.label \
                == "active"
            time.sleep(1.0)
            assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=30)[0]
        assert proc.returncode == 0 and "Traceback" not in out, out
    finally:
        ended(proc)


class Feeder:
    """Sensor messages (and optionally /clock, 1 s of sim time per second) from a thread of this process, as a
    driver and a simulator would publish them."""

    def __init__(self, node, facility, clock: bool = False, wrong: str = "", best_effort: str = "") -> None:
        from rosgraph_msgs.msg import Clock

        self.node = node
        self.pubs = [node.create_publisher(String if s.name == wrong else Imu, s.topic,
                                           sensor_qos(s.name != best_effort, 100)) for s in facility.sensors]
        self.encoders = [ImuEncoder(s.name) for s in facility.sensors]
        self.clock = node.create_publisher(Clock, "/clock", 10) if clock else None
        self.clock_on = threading.Event()
        self.clock_on.set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from rosgraph_msgs.msg import Clock

        k = 0
        while not self.stop.wait(0.02):
            sec, nsec = 100 + k // 50, (k % 50) * 20_000_000
            for pub, enc in zip(self.pubs, self.encoders, strict=True):
                if pub.msg_type is String:
                    pub.publish(String(data="not an Imu"))
                else:
                    pub.publish(enc.encode_one(sec, nsec, 0.0, 0.0, 9.81))
            if self.clock is not None and self.clock_on.is_set():
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = sec, nsec
                self.clock.publish(msg)
            k += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)


def test_a_stopped_clock_source_is_named_as_the_reason(model):
    """use_sim_time: the /clock source stops (sensors go on). Before: 'no status from the identifier'."""
    ns = "/f2_clock"
    specs = [NodeSpec("identifier", parameters={"worker": "thread", "rate_hz": 50.0}),
             NodeSpec("monitor", parameters={"diagnosis_reference": "model"}), NodeSpec("probe")]
    with bringup(specs, namespace=ns, use_sim_time=True) as suite:
        node = Node("f2_clock_feeder", context=suite.context, namespace=ns)
        suite.executor.add_node(node)
        feeder = Feeder(node, model.facility, clock=True)
        client = InterlockClient(node, ns)
        try:
            node.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS).publish(String(data=window(model)))
            assert suite.wait_until(lambda: client.reading().ok, DISCOVERY_S), client.reading()
            feeder.clock_on.clear()
            # not OK with the clock named (a reading between may still give the state before the stop)
            assert suite.wait_until(lambda: client.reading().verdict == NOT_OK and client.reading().reason.startswith(
                "the /clock source stopped: no message on /clock for"), 8.0), client.reading()
            feeder.clock_on.set()
            assert suite.wait_until(lambda: client.reading().ok, 10.0), client.reading()
        finally:
            feeder.close()
            suite.detach(node)
            client.destroy(node)
            node.destroy_node()


def _identifier_message(probe) -> str:
    """The identifier's status message as the probe last received it ("" before any)."""
    st = probe.statuses.get(IDENTIFIER_STATUS_NAME)
    return "" if st is None else st.message


def test_a_wrong_message_type_on_a_live_sensor_topic_is_named(model):
    """A4's topic carries std_msgs/String. Before: 'no messages from A4'."""
    ns = "/f2_type"
    specs = [NodeSpec("identifier", parameters={"worker": "thread", "rate_hz": 50.0}), NodeSpec("probe")]
    with bringup(specs, namespace=ns) as suite:
        probe = suite.node("probe")
        # another participant (a driver's process): DDS refuses two types on one topic inside one participant
        context = init_context(["f2_type_driver"])
        driver = Node("f2_type_driver", context=context, namespace=ns)
        feeder = Feeder(driver, model.facility, wrong="A4")
        try:
            # once the three good sensors are discovered and deliver, only A4 is silent, with the reason
            expect = ("no messages from A4 (A4's topic /f2_type/isolation_block/a4/imu has a publisher of "
                      "std_msgs/msg/String, not sensor_msgs/msg/Imu)")
            assert suite.wait_until(lambda: _identifier_message(probe).startswith(expect), DISCOVERY_S), \
                _identifier_message(probe)
        finally:
            feeder.close()
            driver.destroy_node()
            context.try_shutdown()


def test_a_sensor_publisher_whose_qos_cannot_match_is_named(model):
    """A4's driver publishes best effort to an identifier told `sensor_reliable` (DDS never matches them). Before:
    'no messages from A4'."""
    ns = "/f2_qos"
    specs = [NodeSpec("identifier", parameters={"worker": "thread", "rate_hz": 50.0, "sensor_reliable": True}),
             NodeSpec("probe")]
    with bringup(specs, namespace=ns) as suite:
        probe = suite.node("probe")
        node = Node("f2_qos_driver", context=suite.context, namespace=ns)
        suite.executor.add_node(node)
        feeder = Feeder(node, model.facility, best_effort="A4")
        try:
            expect = ("no messages from A4 (A4's topic /f2_qos/isolation_block/a4/imu has a publisher whose QoS this "
                      "subscription cannot match: Best effort publisher and reliable subscription, and "
                      "sensor_reliable is true)")
            assert suite.wait_until(lambda: _identifier_message(probe).startswith(expect), DISCOVERY_S), \
                _identifier_message(probe)
        finally:
            feeder.close()
            suite.detach(node)
            node.destroy_node()


@pytest.mark.parametrize("kind", ["identifier", "monitor"])
def test_use_sim_time_cannot_change_on_a_running_node(kind):
    """Before: `use_sim_time=false` accepted on a running identifier (its timers and windows on the old base)."""
    from rclpy.parameter import Parameter

    params = {"worker": "thread"} if kind == "identifier" else {"input_timeout_s": 0.0}
    with bringup([NodeSpec(kind, parameters=params)], namespace=f"/f2_simtime_{kind}", use_sim_time=True) as suite:
        node = suite.node(kind)
        result = node.set_parameters([Parameter("use_sim_time", value=False)])[0]
        assert not result.successful and "use_sim_time cannot change on a configured node" in result.reason
        assert node.get_parameter("use_sim_time").value is True
        assert node.set_parameters([Parameter("use_sim_time", value=True)])[0].successful  # no change: fine
