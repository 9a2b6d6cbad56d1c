"""replay and record over real DDS: a replayed bag arrives complete with its stamps; a killed recorder keeps
every closed segment readable."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from test_bags_read import FACILITY, random_sensor_data, read_all, write_imu_bag

from isolation_monitor.io.bagread import ImuBag, bag_paths
from isolation_monitor.topics import absolute

CLI = [sys.executable, "-m", "isolation_monitor.cli"]
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def ros_context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


def test_replay_delivers_every_message_with_its_stamps_and_clock(tmp_path, ros_context):
    data = random_sensor_data(3.0, 100.0, seed=7)
    bag = write_imu_bag(tmp_path / "bag", data, log_offset_s=0.002)
    node = rclpy.create_node("bags_test_replay_sink", context=ros_context)
    got: dict[str, list[tuple[float, float]]] = {absolute(s.topic): [] for s in FACILITY.sensors}
    clock: list[float] = []
    for topic in got:
        node.create_subscription(Imu, topic, lambda m, t=topic: got[t].append(
            (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.linear_acceleration.z)), RELIABLE)
    node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec + m.clock.nanosec * 1e-9), 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    proc = subprocess.Popen([*CLI, "replay", str(bag), "--rate", "3", "--clock", "--wait", "10"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 40
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 1.0
        while time.monotonic() < end and sum(map(len, got.values())) < 1200:
            executor.spin_once(timeout_sec=0.01)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "published 1200 messages" in out
    for topic, (t, xyz) in data.items():
        stamps = np.array([s for s, _ in got[topic]])
        assert len(stamps) == len(t), topic
        assert np.allclose(stamps, t, atol=1e-9, rtol=0)
        assert np.array_equal([z for _, z in got[topic]], xyz[:, 2])
    assert clock and np.all(np.diff(clock) > 0)
    assert clock[0] == pytest.approx(100.002, abs=1e-6)
    assert clock[-1] == pytest.approx(data[absolute(FACILITY.sensors[-1].topic)][0][-1] + 0.002, abs=0.02)


def _publish_imu(node, stop: threading.Event, sent: list[float]) -> None:
    """Publish all facility topics at 100 Hz with consecutive stamps until `stop` is set."""
    pubs = [node.create_publisher(Imu, s.topic, RELIABLE) for s in FACILITY.sensors]
    k = 0
    while not stop.is_set():
        msg = Imu()
        t = 1000.0 + k * 0.01
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), round((t - int(t)) * 1e9)
        msg.linear_acceleration.z = float(k)
        for p in pubs:
            p.publish(msg)
        sent.append(t)
        k += 1
        time.sleep(0.01)


def test_record_survives_a_killed_process_with_closed_segments_readable(tmp_path, ros_context):
    out = tmp_path / "rec"
    proc = subprocess.Popen([*CLI, "record", str(out), "--segment-minutes", str(1.0 / 60), "--reliable"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node = rclpy.create_node("bags_test_record_source", context=ros_context)
    stop = threading.Event()
    sent: list[float] = []
    try:
        probe = node.create_publisher(Imu, FACILITY.sensors[0].topic, RELIABLE)
        deadline = time.monotonic() + 20
        while probe.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert probe.get_subscription_count() > 0, "recorder never subscribed"
        worker = threading.Thread(target=_publish_imu, args=(node, stop, sent))
        worker.start()
        # killed once three 1 s segments are closed (4.5 s after the start on a quiet machine; discovery of the
        # other topics and a loaded machine can take longer), while the next one is open
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None and sum(
                (p / "metadata.yaml").is_file() for p in (out.iterdir() if out.is_dir() else ())) < 3:
            time.sleep(0.1)
        time.sleep(0.5)
        os.kill(proc.pid, signal.SIGKILL)  # no chance to close the open segment
        proc.wait(timeout=10)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
    worker.join()
    segments = sorted(p for p in out.iterdir() if p.is_dir())
    closed = bag_paths(out)
    assert len(closed) >= 2, [p.name for p in segments]
    assert all((p / "metadata.yaml").is_file() for p in closed)
    assert len(segments) - len(closed) <= 1  # only the open segment is lost
    got, _, _ = read_all(out)
    with ImuBag(out, FACILITY) as bag:
        assert bag.message_count == sum(len(v[0]) for v in got.values())
    for i in range(len(FACILITY.sensors)):
        stamps, xyz = got[i]
        steps = np.round(np.diff(stamps) / 0.01)
        assert np.all(steps == 1), "closed segments hold a gap-free run of what was published"
        assert np.array_equal(xyz[:, 2], np.round((stamps - 1000.0) / 0.01))
        assert len(stamps) >= 150


def test_replay_into_the_live_identifier_gives_the_modes_analyze_gives(tmp_path, capsys):
    from test_bags_analyze import FACILITY_PATH, write_sim_bag

    from isolation_monitor.bringup import bringup
    from isolation_monitor.cli import main

    bag = write_sim_bag(tmp_path / "bag", FACILITY, duration_s=200.0, fs=50.0)
    out = tmp_path / "offline.json"
    assert main(["analyze", str(bag), "--window", "100", "--overlap", "0.5", "--json", str(out), "--quiet"]) == 0
    capsys.readouterr()
    offline = json.loads(out.read_text())["windows"]
    assert len(offline) == 3
    params = {"facility_file": str(FACILITY_PATH), "rate_hz": 50.0, "window_s": 100.0, "overlap": 0.5,
              "sensor_reliable": True, "qos_depth": 10000,  # a node starved of CPU for seconds loses nothing
              # at --rate 12 a 0.1 s pump holds 1.2 s of data: wait 1 s of wall time (12 s of data) for a late topic
              "max_delay_s": 12.0}
    with bringup(["identifier"], parameters=params, name_suffix="_bags_test") as suite:
        node = suite.node("identifier")
        proc = subprocess.run([*CLI, "replay", str(bag), "--rate", "12", "--wait", "10"], capture_output=True,
                              text=True, timeout=90)
        assert proc.returncode == 0, proc.stderr
        assert suite.wait_until(lambda: int(node.received.sum()) == 4 * 10000, timeout_s=60), \
            f"every replayed message reaches the node: {node.received}"
        assert suite.wait_until(lambda: node.window_count >= 2 and node.stream.counts.pending_rows == 0,
                                timeout_s=60)
        live = list(node.windows)
        counts = node.stream.counts  # the stream goes with the node's cleanup
    assert len(live) >= 2
    assert counts.total_dropped == 0 and all(n == 0 for _, n in counts.missing_samples), counts
    for w_live, w_off in zip(live, offline, strict=False):
        assert w_live.start_s == pytest.approx(w_off["start_s"], abs=1e-6)
        f_live = sorted(m.frequency_hz for m in w_live.modes)
        f_off = sorted(m["frequency_hz"] for m in w_off["modes"])
        assert f_live == pytest.approx(f_off, rel=1e-9, abs=1e-12)


def test_replay_loop_keeps_the_clock_running_forward(tmp_path, ros_context):
    from isolation_monitor.ros.replay import replay

    bag = write_imu_bag(tmp_path / "bag", random_sensor_data(1.0, 50.0, seed=8))
    node = rclpy.create_node("bags_test_loop_sink", context=ros_context)
    got: list[float] = []
    clock: list[float] = []
    for s in FACILITY.sensors:  # replay waits for a subscriber on every topic
        node.create_subscription(Imu, s.topic, lambda m, t=s.topic: got.append(t), RELIABLE)
    node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec + m.clock.nanosec * 1e-9), 100)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.01)

    spinner = threading.Thread(target=spin)
    spinner.start()
    try:
        stats = replay(bag, rate=2.0, clock=True, loop=True, max_loops=2, wait_s=10.0, on_status=lambda _: None)
        time.sleep(0.5)
    finally:
        stop.set()
        spinner.join()
    assert stats.loops == 2 and stats.messages == 2 * 4 * 50
    assert len(got) == 400  # both loops, every topic
    # never backwards, and on through the second loop: one loop spans ~1 s (the first /clock messages may go
    # out before the subscription is matched, so the span is measured from the first one received)
    assert np.all(np.diff(clock) > 0) and clock[-1] - clock[0] > 1.5
