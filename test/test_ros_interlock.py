"""The interlock fails safe, read as a shaker controller must (isolation_monitor.interlock_client, docs/DESIGN.md).

Real monitors over DDS: one stopped with SIGINT, one killed with SIGKILL (each its own process), one starved of
sensor data (the identifier stops receiving). Each must read not OK within its deadline; the reason comes along.
`isolation-monitor interlock` is checked against the same monitors (exit 1 not OK, 0 OK, 3 stale).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import String
from test_ros_nodes import window

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.interlock_client import NOT_OK, OK, STALE, InterlockClient, judge
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.ros.common import LATCHED_QOS, init_context, sensor_qos
from isolation_monitor.status_names import INTERLOCK_STATUS_NAME
from isolation_monitor.topics import WINDOW_TOPIC, absolute

DISCOVERY_S = 60.0  # process start (imports, the diagnosis' hypotheses) + DDS discovery, on a busy machine
DEADLINE_S = 3.0  # the monitor's default interlock_deadline_s


def start_monitor(namespace: str, *params: str) -> subprocess.Popen:
    args = [sys.executable, "-m", "isolation_monitor.ros.monitor_node", "--ros-args", "-r", f"__ns:={namespace}",
            "-p", "input_timeout_s:=0.0", "-p", "diagnosis_reference:=model", "-p", "autostart:=true"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())


def cli(namespace: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "interlock", "--namespace", namespace,
                           *extra], capture_output=True, text=True, timeout=60)


class Reader:
    """Interlock clients for some namespaces on one node, spun in a thread (the controller's side)."""

    def __init__(self, namespaces: list[str]) -> None:
        self.context = init_context(["interlock_test"])
        self.node = Node("interlock_test_reader", context=self.context)
        self.clients = {ns: InterlockClient(self.node, ns) for ns in namespaces}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def wait(self, ns: str, verdict: str | tuple[str, ...], timeout_s: float, words: str = "") -> float:
        """Seconds until the client of `ns` reads `verdict` (or one of them) with `words` in the reason
        (AssertionError after `timeout_s`)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            reading = self.clients[ns].reading()
            if reading.verdict in ((verdict,) if isinstance(verdict, str) else verdict) and words in reading.reason:
                return time.monotonic() - t0
            time.sleep(0.01)
        raise AssertionError(f"{ns}: {self.clients[ns].reading()} after {timeout_s} s, wanted {verdict}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


@pytest.fixture
def processes():
    started: list[subprocess.Popen] = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
        p.communicate()


def test_a_stopped_or_killed_monitor_reads_not_ok_within_the_deadline(model, processes):
    stopped, killed = "/ilk_stop", "/ilk_kill"
    procs = {ns: start_monitor(ns) for ns in (stopped, killed)}
    processes += procs.values()
    reader = Reader([stopped, killed])
    try:
        for ns in procs:  # before any window: a fresh False, with the monitor's reason
            reader.wait(ns, NOT_OK, DISCOVERY_S, words="waiting for the first identified window")
        res = cli(killed)
        assert res.returncode == 1 and res.stdout.startswith("NOT OK") and "waiting for the first" in res.stdout

        pubs = {ns: reader.node.create_publisher(String, absolute(WINDOW_TOPIC, ns), LATCHED_QOS) for ns in procs}
        for pub in pubs.values():
            pub.publish(String(data=window(model)))
        for ns in procs:
            reader.wait(ns, OK, 10.0)
        res = cli(killed)
        assert res.returncode == 0 and res.stdout.startswith("OK") and "isolation OK" in res.stdout

        # orderly stop: the monitor says False (acknowledged) before it goes
        procs[stopped].send_signal(signal.SIGINT)
        # not OK at once; on a loaded machine the publisher's end (liveliness lost: STALE) may follow the False
        # before a poll sees it, so either verdict counts, with the False and its reason as the last word
        took = reader.wait(stopped, (NOT_OK, STALE), DEADLINE_S)
        value, reason = reader.clients[stopped].last_word
        assert value is False and "shutting down" in reason, (value, reason)
        out, _ = procs[stopped].communicate(timeout=20)
        assert procs[stopped].returncode == 0 and "Traceback" not in out, out
        print(f"\nSIGINT: not OK after {took:.2f} s")

        # killed: no last word; the deadline passes
        assert reader.clients[killed].reading().ok
        procs[killed].send_signal(signal.SIGKILL)
        took = reader.wait(killed, STALE, DEADLINE_S + 1.0)  # <= deadline after the last heartbeat (period 1 s)
        print(f"SIGKILL: stale after {took:.2f} s (deadline {DEADLINE_S:g} s)")
        res = cli(killed, "--wait", "3")
        assert res.returncode == 3 and res.stdout.startswith("STALE"), res.stdout
    finally:
        reader.close()


def test_a_monitor_starved_of_sensor_data_reads_not_ok_within_its_timeout(model):
    """Identifier and monitor (input_timeout_s 2 s) in one suite, sensors from a thread here; the sensors stop."""
    facility = model.facility
    specs = [NodeSpec("identifier", parameters={"worker": "thread", "rate_hz": 50.0}),
             NodeSpec("monitor", parameters={"diagnosis_reference": "model"}), NodeSpec("probe")]
    with bringup(specs, namespace="/ilk_starve") as suite:
        node = Node("starve_sensors", context=suite.context, namespace="/ilk_starve")
        client = InterlockClient(node, "/ilk_starve")
        suite.executor.add_node(node)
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
            assert suite.wait_until(lambda: client.reading().ok, DISCOVERY_S), client.reading()
            stop.set()
            feeder.join(5.0)
            t0 = time.monotonic()
            assert suite.wait_until(lambda: client.reading().verdict == NOT_OK, 5.0), client.reading()
            took = time.monotonic() - t0
            reason = client.reading().reason
            print(f"\nstarved: not OK after {took:.2f} s ({reason})")
            assert took <= 2.0 + 1.0 + 0.5  # input_timeout_s + one heartbeat + delivery
            assert reason.startswith("no sensor data for"), reason
            monitor = suite.node("monitor")
            assert not monitor.interlock.ok and monitor.interlock.reason == reason
            st = suite.node("probe").statuses[INTERLOCK_STATUS_NAME]
            assert st.values["isolation_ok"] == "false" and st.message == reason
        finally:
            stop.set()
            suite.detach(node)
            client.destroy(node)
            node.destroy_node()


def test_interlock_cli_refuses_bad_options_in_one_line():
    res = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "interlock", "--deadline", "0"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.strip() == ("isolation-monitor interlock: error: --deadline must be a "
                                                          "positive number of seconds, got 0.0")


@pytest.mark.parametrize(("value", "age", "alive", "incompatible", "verdict", "words"), [
    (None, None, None, False, STALE, "no message on"),
    (None, None, None, True, STALE, "incompatible QoS"),
    (True, 2.9, None, False, OK, "isolation OK"),
    (True, 2.9, True, False, OK, "isolation OK"),
    (True, 3.1, None, False, STALE, "for 3.1 s (deadline 3 s)"),
    (False, 0.1, None, False, NOT_OK, "isolation OK"),  # the reason is the monitor's, whatever it says
    (True, 0.1, False, False, STALE, "lost its liveliness"),
    (False, 5.0, None, False, STALE, "monitor stopped, killed or unreachable"),
])
def test_the_consumer_rule(value, age, alive, incompatible, verdict, words):
    reading = judge(value, age, 3.0, reason="isolation OK", alive=alive, incompatible=incompatible)
    assert reading.verdict == verdict and words in reading.reason
    assert reading.ok is (verdict == OK)
