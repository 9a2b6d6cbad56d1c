"""modal_identifier on its own: raw Imu in, windows out, shaker tags and policy, refused parameters."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("isolation_monitor.core.oma.pipeline", reason="needs the identification core")

from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, String

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.ros.common import STATE_QOS, sensor_qos
from isolation_monitor.status_names import IDENTIFIER_STATUS_NAME

RATE = 20.0
WINDOW = 20.0


def test_windows_are_tagged_and_the_policy_applies():
    """Shaker running for the second window only: 'skip_running' publishes the first, drops the second."""
    sensors = load_facility(default_facility_path()).sensors
    params = {"rate_hz": RATE, "window_s": WINDOW, "overlap": 0.0, "sensor_reliable": True, "qos_depth": 2000,
              "worker": "thread", "shaker_policy": "skip_running", "pump_period_s": 0.05}
    with bringup([NodeSpec("identifier", parameters=params), "probe"], name_suffix="_tags") as suite:
        node, probe = suite.node("identifier"), suite.node("probe")
        pubs = [node.create_publisher(Imu, s.topic, sensor_qos(True, 2000)) for s in sensors]
        running = node.create_publisher(Bool, "/shaker/running", STATE_QOS)
        encoders = [ImuEncoder(s.name) for s in sensors]
        rng = np.random.default_rng(0)

        def send(t0: float, n: int) -> None:
            t = t0 + np.arange(n) / RATE
            for pub, enc in zip(pubs, encoders, strict=True):
                for buf in enc.encode_many(t, rng.normal(0, 1e-4, (n, 3)) + np.array([0, 0, 9.80665])):
                    pub.publish(buf)

        n = int(RATE * WINDOW)
        # the Bool has no stamp: its change is placed at the newest sample stamp received (here 120.45 s)
        send(100.0, n + 10)  # first window [100, 120) s, shaker idle
        assert suite.wait_until(lambda: int(node.received.min()) >= n + 10, 10.0)
        running.publish(Bool(data=True))
        assert suite.wait_until(lambda: len(node.stream.shaker.running) == 1, 5.0)
        send(100.0 + WINDOW + 10 / RATE, n + 30)  # second window (+ 2 s so the aligner releases it), running
        assert suite.wait_until(lambda: node.window_count >= 2, 20.0), node.errors
        first, second = node.windows[0], node.windows[1]
        assert "shaker_running" not in first.tags and "shaker_running" in second.tags
        assert suite.wait_until(lambda: probe.identified_count >= 1, 5.0)
        assert probe.identified_count == 1  # the running window was not published
        # the window can be done before the pump has counted the last messages: wait for them
        assert suite.wait_until(lambda: sum(node.received) == 4 * (2 * n + 40), 10.0), node.received
        assert node.dropped_rows == 0

        for name, value in (("shaker_policy", "sometimes"), ("pump_period_s", 0.0), ("max_backlog_s", -5.0)):
            res = node.set_parameters([Parameter(name, value=value)])[0]
            assert not res.successful and name in res.reason
        assert node.set_parameters([Parameter("shaker_policy", value="tag")])[0].successful
        assert node.stream.shaker.policy == "tag"


def test_identifier_status_reports_silent_sensors():
    params = {"rate_hz": RATE, "window_s": WINDOW, "worker": "thread", "silence_timeout_s": 0.5}
    with bringup([NodeSpec("identifier", parameters=params), "probe"], name_suffix="_silent") as suite:
        probe = suite.node("probe")
        name = IDENTIFIER_STATUS_NAME
        assert suite.wait_until(lambda: name in probe.statuses, 10.0)
        st = probe.statuses[name]
        assert st.level == 1 and "A1" in st.message and st.values["A1 messages"] == "0"
        assert node_msgs_keys(st.values) == {"A1 messages", "A2 messages", "A3 messages", "A4 messages"}


def node_msgs_keys(values: dict) -> set:
    return {k for k in values if k.endswith(" messages")}


def test_phase_topic_tags():
    params = {"rate_hz": RATE, "window_s": WINDOW, "worker": "thread"}
    with bringup([NodeSpec("identifier", parameters=params)], name_suffix="_phase") as suite:
        node = suite.node("identifier")
        pub = node.create_publisher(String, "/shaker/phase", STATE_QOS)
        pub.publish(String(data="sine sweep 5-2000 Hz"))
        assert suite.wait_until(lambda: len(node.stream.shaker.phase) == 1, 5.0)
        assert node.stream.shaker.tags(-1.0, 1.0) == ("phase:sine sweep 5-2000 Hz",)


@pytest.mark.parametrize(("stamp_rate", "warned"), [(RATE, False), (1.25 * RATE, True)])
def test_identifier_status_checks_the_stamp_rate(stamp_rate, warned):
    """Stamps advancing at another rate than rate_hz (a misconfiguration) are reported."""
    import time

    sensors = load_facility(default_facility_path()).sensors
    params = {"rate_hz": RATE, "window_s": 600.0, "worker": "thread", "sensor_reliable": True, "qos_depth": 1000}
    with bringup([NodeSpec("identifier", parameters=params), "probe"], name_suffix="_rate") as suite:
        node, probe = suite.node("identifier"), suite.node("probe")
        pubs = [node.create_publisher(Imu, s.topic, sensor_qos(True, 1000)) for s in sensors]
        encoders = [ImuEncoder(s.name) for s in sensors]
        name = IDENTIFIER_STATUS_NAME
        k = 0
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            for pub, enc in zip(pubs, encoders, strict=True):
                for buf in enc.encode_many(10.0 + (k + np.arange(10)) / stamp_rate, np.zeros((10, 3))):
                    pub.publish(buf)
            k += 10
            time.sleep(0.05)
            st = probe.statuses.get(name)
            if st is not None and "A4 stamp rate (Hz)" in st.values:
                break
        st = probe.statuses[name]
        assert float(st.values["A1 stamp rate (Hz)"]) == pytest.approx(stamp_rate, rel=1e-3)
        assert ("stamps say" in st.message) is warned
        assert (st.level == 1) is warned


def test_a_gap_longer_than_a_window_restarts_identification():
    """Data, an hour of silence, data: windows on both sides, none spanning the gap (the callbacks are called
    directly: no DDS timing)."""
    import time

    from isolation_monitor.ros.common import init_context
    from isolation_monitor.ros.identifier_node import ModalIdentifierNode

    sensors = load_facility(default_facility_path()).sensors
    params = {"rate_hz": RATE, "window_s": WINDOW, "overlap": 0.0, "worker": "thread", "pump_period_s": 3600.0,
              "qos_depth": 10, "autostart": True}  # the test pumps; start() configures
    ctx = init_context(["gap"])
    node = ModalIdentifierNode("identifier_gap_test", context=ctx,
                               parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    node.start()
    try:
        rng = np.random.default_rng(3)
        encoders = [ImuEncoder(s.name) for s in sensors]
        n = int(RATE * WINDOW) + 40
        for t0 in (100.0, 3700.0):
            for k in range(0, n, 10):  # 0.5 s per pump
                t = t0 + (k + np.arange(10)) / RATE
                node.ingest([enc.encode_many(t, rng.normal(0, 1e-4, (10, 3)) + np.array([0, 0, 9.80665]))
                             for enc in encoders])
        deadline = time.monotonic() + 30.0
        while node.window_count < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
            node.ingest([])
        assert [w.start_s for w in node.windows] == pytest.approx([100.0, 3700.0])
        assert node.stream.counts.gaps == 1 and node.dropped_rows == 0
        assert all(w.quality.gaps == 0 for w in node.windows)
    finally:
        node.close()
        node.destroy_node()
        ctx.try_shutdown()
