"""Model and monitor nodes over real DDS: latched outputs, run-time payload, refused parameters, STALE, teardown."""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, Level, WindowResult
from isolation_monitor.core.sim.faults import apply_structural, parse_fault
from isolation_monitor.io.history import History
from isolation_monitor.io.imu_cdr import ImuEncoder, decode, decode_many
from isolation_monitor.io.schema import window_to_json
from isolation_monitor.ros.common import LATCHED_QOS
from isolation_monitor.ros.monitor_node import WINDOW_TOPIC
from isolation_monitor.status_names import (
    DIAGNOSIS_STATUS_NAME,
    ISOLATION_STATUS_NAME,
    mode_status_name,
    sensor_status_name,
)

TIMEOUT = 10.0  # discovery here can take 3 s; everything below normally takes well under 1 s


_END_S = itertools.count(600.0, 300.0)  # each window follows the last: the diagnosis never counts one span twice


def window(model, scale=1.0, extra=(), end_s=None) -> str:
    """A 600 s window (the pipeline's default: the diagnosis widens shape σ for shorter ones) of exact modes."""
    end_s = next(_END_S) if end_s is None else end_s
    modes = tuple(IdentifiedMode(m.frequency_hz * scale, m.damping_ratio, m.shape) for m in model.damped_modes())
    chans = tuple(ChannelQuality(s, True) for s in model.facility.sensor_names)
    w = WindowResult(end_s - 600.0, end_s, modes + tuple(extra), DataQuality(channels=chans, n_samples=12000))
    return window_to_json(w, model.sensor_map())


@pytest.mark.parametrize("frame_id", ["", "A1", "sensor_with_a_long_name"])
def test_imu_codec_matches_rclpy_serialization(frame_id):
    enc = ImuEncoder(frame_id, accel_variance=1e-10)
    buf = enc.encode_one(12, 345_000_000, 0.1, -0.2, 9.81)
    msg = deserialize_message(buf, Imu)
    assert msg.header.frame_id == frame_id and msg.header.stamp.sec == 12
    assert (msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z) == (0.1, -0.2, 9.81)
    assert msg.orientation_covariance[0] == -1 and msg.linear_acceleration_covariance[8] == 1e-10
    assert len(serialize_message(msg)) == len(buf)  # padding bytes are unspecified in CDR
    assert decode(buf) == pytest.approx((12.345, 0.1, -0.2, 9.81))
    t, xyz = decode_many(enc.encode_many(np.array([1.5, 2.25]), np.array([[1, 2, 3], [4, 5, 6.0]])))
    np.testing.assert_allclose(t, [1.5, 2.25])
    np.testing.assert_array_equal(xyz, [[1, 2, 3], [4, 5, 6]])


def test_vectorised_decode_equals_message_by_message():
    rng = np.random.default_rng(1)
    stamps = 1.7e9 + np.sort(rng.uniform(0, 10, 50))
    xyz = rng.normal(size=(50, 3))
    for frame_id in ("A1", "A12", "x" * 13):
        bufs = ImuEncoder(frame_id).encode_many(stamps, xyz)
        t, a = decode_many(bufs)
        one = np.array([decode(b) for b in bufs])
        np.testing.assert_array_equal(t, one[:, 0])
        np.testing.assert_array_equal(a, xyz)
    mixed = ImuEncoder("A1").encode_many(stamps[:2], xyz[:2]) + ImuEncoder("sensor_long").encode_many(
        stamps[2:4], xyz[2:4])
    np.testing.assert_array_equal(decode_many(mixed)[1], xyz[:4])


def test_model_node_latches_and_follows_payload(model):
    with bringup(["model", "probe"], name_suffix="_payload") as suite:
        probe, node = suite.node("probe"), suite.node("model")
        assert suite.wait_until(lambda: probe.predicted is not None, TIMEOUT)
        f0 = probe.predicted.column("frequency_hz")
        np.testing.assert_allclose(f0, [m.frequency_hz for m in model.damped_modes()])
        assert probe.predicted.sensor_names == model.facility.sensor_names
        # a bad value is refused with its reason, the node keeps its model and keeps working
        bad = node.set_parameters([Parameter("payload_position_m", value=[0.0, 1.0])])[0]
        assert not bad.successful and "payload_position_m" in bad.reason
        bad = node.set_parameters([Parameter("facility_file", value="/nonexistent.yaml")])[0]
        assert not bad.successful and "not found" in bad.reason
        n = probe.predicted_count
        good = node.set_parameters_atomically([Parameter("payload_mass_kg", value=35000.0),
                                               Parameter("payload_position_m", value=[0.0, 0.0, 6.0])])
        assert good.successful
        assert suite.wait_until(lambda: probe.predicted_count > n, TIMEOUT)
        assert np.all(probe.predicted.column("frequency_hz")[:3] < f0[:3])  # heavier: lower pitch/roll/heave


def test_bad_start_up_parameters_raise_one_clear_error():
    with pytest.raises(ConfigError, match="mac_error"), \
            bringup([NodeSpec("monitor", parameters={"mac_error": 0.95})], name_suffix="_bad"):
        pass


def test_monitor_grades_windows_interlocks_and_goes_stale(model, tmp_path):
    history = tmp_path / "history.sqlite"
    # fed windows only (no identifier): sensor data not watched
    params = {"stale_timeout_s": 1.0, "diagnostics_period_s": 0.2, "history_file": str(history),
              "input_timeout_s": 0.0}
    with bringup([NodeSpec("monitor", parameters=params), "probe"], name_suffix="_mon") as suite:
        probe, monitor = suite.node("probe"), suite.node("monitor")
        pub = monitor.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS)
        assert suite.wait_until(lambda: probe.isolation_ok is False, TIMEOUT)  # nothing identified yet
        assert suite.wait_until(lambda: probe.statuses.get(ISOLATION_STATUS_NAME) is not None, TIMEOUT)
        assert probe.statuses[ISOLATION_STATUS_NAME].level == Level.STALE

        pub.publish(String(data=window(model)))
        assert suite.wait_until(lambda: probe.isolation_ok is True, TIMEOUT)
        # isolation_ok and /diagnostics are separate topics: no order between them is guaranteed
        assert suite.wait_until(lambda: probe.statuses[ISOLATION_STATUS_NAME].level == Level.OK, TIMEOUT)
        st = probe.statuses
        assert st[mode_status_name(1, "pitch")].level == Level.OK
        assert st[mode_status_name(1, "pitch")].hardware_id == model.facility.name
        assert "frequency deviation (%)" in st[mode_status_name(1, "pitch")].values
        assert st[sensor_status_name("A3")].level == Level.OK
        diag = st[DIAGNOSIS_STATUS_NAME]
        assert (diag.level, diag.values["kind"], diag.values["reference"]) == (Level.OK, "none", "model")
        assert diag.hardware_id == model.facility.name and "max frequency (Hz)" in diag.values

        bridged = IdentifiedMode(4.2, 0.02, model.damped_modes()[0].shape)
        pub.publish(String(data=window(model, extra=(bridged,))))
        assert suite.wait_until(lambda: probe.isolation_ok is False, TIMEOUT)
        assert probe.statuses[ISOLATION_STATUS_NAME].level == Level.ERROR
        assert probe.statuses[DIAGNOSIS_STATUS_NAME].level == Level.ERROR
        assert "above the limit" in probe.statuses[DIAGNOSIS_STATUS_NAME].message

        pub.publish(String(data=window(model, scale=1.03)))
        assert suite.wait_until(
            lambda: probe.statuses[mode_status_name(1, "pitch")].level == Level.WARN, TIMEOUT)
        assert probe.isolation_ok is True
        # refused at run time, with the reason; the node goes on grading
        res = monitor.set_parameters([Parameter("frequency_error_pct", value=0.5)])[0]
        assert not res.successful and "frequency_error_pct" in res.reason
        assert monitor.set_parameters([Parameter("frequency_warn_pct", value=5.0)])[0].successful
        pub.publish(String(data=window(model, scale=1.03)))
        assert suite.wait_until(
            lambda: probe.statuses[mode_status_name(1, "pitch")].level == Level.OK, TIMEOUT)
        # no more windows: STALE and the interlock opens
        assert suite.wait_until(lambda: probe.statuses[ISOLATION_STATUS_NAME].level == Level.STALE, TIMEOUT)
        assert probe.isolation_ok is False
        assert probe.statuses[mode_status_name(1, "pitch")].values  # last values kept
        assert probe.statuses[DIAGNOSIS_STATUS_NAME].level == Level.STALE
        assert probe.statuses[DIAGNOSIS_STATUS_NAME].values["kind"] == "none"

        # against the model, a bridge that crosses no frequency limit opens the interlock through the diagnosis
        res = monitor.set_parameters([Parameter("diagnosis_reference", value="modal")])[0]
        assert not res.successful and "diagnosis_reference" in res.reason
        assert monitor.set_parameters([Parameter("diagnosis_reference", value="model")])[0].successful
        bridge = parse_fault("bridge:at=S20,kx=1e7", model.facility)  # +20 % of the total x stiffness
        bridged_model = RigidBodyModel.from_facility(apply_structural(model.facility, [bridge]))
        # one window alone (these exact modes carry no frequency sigma, so no single-window coherent change) is a
        # WARN that waits for the next overlapping window (issue 21); the next one confirms it: ERROR
        pub.publish(String(data=window(bridged_model)))
        assert suite.wait_until(lambda: "not confirmed" in probe.statuses[DIAGNOSIS_STATUS_NAME].message, TIMEOUT)
        assert probe.statuses[DIAGNOSIS_STATUS_NAME].level == Level.WARN
        pub.publish(String(data=window(bridged_model)))
        assert suite.wait_until(lambda: probe.statuses[DIAGNOSIS_STATUS_NAME].level == Level.ERROR, TIMEOUT)
        diag = probe.statuses[DIAGNOSIS_STATUS_NAME]
        assert diag.values["kind"] == "bridge" and diag.values["axis"] == "x", diag.message
        assert float(diag.values["change (%)"]) > 0  # added stiffness (its size mixes in the healthy windows before)
        assert probe.statuses[ISOLATION_STATUS_NAME].level == Level.ERROR
        assert suite.wait_until(lambda: probe.isolation_ok is False, TIMEOUT)
    with History(history, model.facility.name) as stored:  # every graded window, with its diagnosis
        assert len(stored) == 6 and [d["kind"] for d in stored.diagnoses()][-1] == "bridge"


def test_bringup_leaves_no_threads_behind():
    before = threading.active_count()
    for i in range(3):
        with bringup(["model"], name_suffix=f"_cycle{i}") as suite:
            assert suite.node("model").model is not None
    assert threading.active_count() == before
    # and no participant left in the graph: a fresh context on the same domain sees none of those nodes
    with bringup(["probe"], name_suffix="_graph") as suite:
        probe = suite.node("probe")
        assert suite.wait_until(lambda: "isolation_monitor_probe_graph" in probe.get_node_names(), TIMEOUT)
        time.sleep(1.0)
        assert not [n for n in probe.get_node_names() if "_cycle" in n]
