"""Nodes in separate processes on this test's private domain exchange real messages; Ctrl-C stops them cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from std_msgs.msg import String

from isolation_monitor.bringup import bringup
from isolation_monitor.core.model.facility import Body
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, Level, WindowResult
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.schema import window_to_json
from isolation_monitor.ros.common import LATCHED_QOS
from isolation_monitor.ros.monitor_node import WINDOW_TOPIC
from isolation_monitor.status_names import mode_status_name

DISCOVERY_S = 60.0  # process start (imports) + DDS discovery (up to 3 s here; a deadline, not a wait)
PAYLOAD = (35000.0, [0.0, 0.0, 6.0])


def start(module: str, name: str, *params: str) -> subprocess.Popen:
    args = [sys.executable, "-m", f"isolation_monitor.ros.{module}", "--ros-args", "-r", f"__node:={name}",
            "-p", "autostart:=true"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())


def stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return proc.returncode, out


@pytest.fixture
def processes():
    started: list[subprocess.Popen] = []
    yield started
    for p in started:
        stop(p)


def test_model_and_monitor_in_their_own_processes(processes):
    """Model (with a payload) in one process, monitor in another, probe and window source here.

    The window holds the payload model's exact modes, so the monitor grades it OK only if it took the predicted
    modes from the model process rather than its own payload-free facility.
    """
    mass, pos = PAYLOAD
    model_proc = start("model_node", "xproc_model", f"payload_mass_kg:={mass}",
                       f"payload_position_m:=[{pos[0]}, {pos[1]}, {pos[2]}]")
    monitor_proc = start("monitor_node", "xproc_monitor", "diagnostics_period_s:=0.2", "input_timeout_s:=0.0")
    processes += [model_proc, monitor_proc]

    facility = load_facility(default_facility_path())
    heavy = RigidBodyModel.from_facility(facility.with_bodies(
        (*facility.bodies, Body("payload", mass, np.array(pos), np.zeros((3, 3))))))
    modes = tuple(IdentifiedMode(m.frequency_hz, m.damping_ratio, m.shape) for m in heavy.damped_modes())
    chans = tuple(ChannelQuality(s, True) for s in facility.sensor_names)
    doc = window_to_json(WindowResult(0.0, 60.0, modes, DataQuality(channels=chans)), heavy.sensor_map())

    with bringup(["probe"], name_suffix="_xproc") as suite:
        probe = suite.node("probe")
        assert suite.wait_until(lambda: probe.predicted is not None, DISCOVERY_S), "no predicted modes"
        np.testing.assert_allclose(probe.predicted.column("frequency_hz"), [m.frequency_hz for m in modes])
        pub = probe.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS)
        assert suite.wait_until(lambda: pub.get_subscription_count() > 0, DISCOVERY_S), "monitor not discovered"
        # the monitor may take the window before or after the predicted modes: republish until graded OK
        def graded_ok() -> bool:
            pub.publish(String(data=doc))
            st = probe.statuses.get(mode_status_name(1, "pitch"))
            return st is not None and st.level == Level.OK and probe.isolation_ok is True
        assert suite.wait_until(graded_ok, DISCOVERY_S, poll_s=0.5), probe.statuses

        worse = window_to_json(WindowResult(0.0, 60.0, tuple(replace(m, frequency_hz=m.frequency_hz * 0.9)
                                                             for m in modes), DataQuality(channels=chans)),
                               heavy.sensor_map())
        pub.publish(String(data=worse))
        # isolation_ok and /diagnostics are separate topics: no order between them is guaranteed
        def graded_error() -> bool:
            st = probe.statuses.get(mode_status_name(1, "pitch"))
            return probe.isolation_ok is False and st is not None and st.level == Level.ERROR
        assert suite.wait_until(graded_error, DISCOVERY_S), probe.statuses

    for proc in (model_proc, monitor_proc):
        code, out = stop(proc)
        assert code == 0, out
        assert "Traceback" not in out, out


def test_bad_parameter_at_start_is_one_line_and_exit_2(processes):
    proc = start("monitor_node", "xproc_bad", "mac_warn:=1.5")
    processes.append(proc)
    code, out = stop(proc) if proc.wait(timeout=30) is not None else (None, "")
    assert code == 2
    assert "mac" in out and "Traceback" not in out
