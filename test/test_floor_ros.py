"""Floor sensors over real DDS: simulator (floor topics) -> identifier -> monitor -> /diagnostics, in one process.

The simulated run is ambient (the simulator node has no shaker), so the isolation effectiveness status says so and
is OK; shaker-on windows published to the monitor then grade it against the requirement.
"""

from __future__ import annotations

from dataclasses import replace

import rclpy

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.shaker import RUNNING_TAG
from isolation_monitor.core.results import Level
from isolation_monitor.io.config import load_facility, share_dir
from isolation_monitor.io.schema import window_to_json
from isolation_monitor.ros.common import LATCHED_QOS
from isolation_monitor.status_names import EFFECTIVENESS_STATUS_NAME, ISOLATION_STATUS_NAME
from isolation_monitor.topics import WINDOW_TOPIC

FLOOR_FILE = str(share_dir() / "config" / "facilities" / "spacecraft_shaker_350t_floor.yaml")
RATE_HZ, WINDOW_S, SPEED = 20.0, 240.0, 20.0


def test_effectiveness_status_on_diagnostics_from_floor_topics():
    from std_msgs.msg import String

    sim = {"rate_hz": RATE_HZ, "speed": SPEED, "publish_clock": True, "seed": 5, "sensor_reliable": True,
           "qos_depth": 10000, "duration_s": WINDOW_S + 5.0}
    ident = {"rate_hz": RATE_HZ, "window_s": WINDOW_S, "sensor_reliable": True, "qos_depth": 10000,
             "worker": "thread"}
    specs = [NodeSpec("simulator", parameters=sim), NodeSpec("model"), NodeSpec("identifier", parameters=ident),
             NodeSpec("monitor", parameters={"stale_timeout_s": 3 * WINDOW_S}), NodeSpec("probe")]
    with bringup(specs, use_sim_time=True, name_suffix="_floor", parameters={"facility_file": FLOOR_FILE}) as suite:
        monitor, probe, identifier = suite.node("monitor"), suite.node("probe"), suite.node("identifier")

        def effectiveness():
            return probe.statuses.get(EFFECTIVENESS_STATUS_NAME)

        assert suite.wait_until(lambda: effectiveness() is not None, 10.0)
        assert "not measured yet" in effectiveness().message
        assert suite.wait_until(lambda: monitor.windows >= 1, 60.0), f"no window: {identifier.errors}"
        assert suite.wait_until(lambda: "ambient" in effectiveness().message, 10.0)
        st = effectiveness()
        assert st.level == Level.OK and "not graded" in st.message
        assert st.hardware_id == probe.statuses[ISOLATION_STATUS_NAME].hardware_id
        assert st.values["floor sensors"] == "F1, F2" and float(st.values["ambient (dB)"]) > -20.0
        assert {"requirement (dB)", "predicted worst (dB)"} <= set(st.values)
        window = identifier.windows[-1]
        sensor_map = RigidBodyModel.from_facility(load_facility(FLOOR_FILE)).sensor_map()
        assert window.isolation.floor_sensors == ("F1", "F2") and window.isolation.band_hz == (5.0, 8.0)
        assert min(int(n) for n in identifier.received[4:]) > 0  # the floor topics were received

        # shaker-on windows (tagged as the identifier tags them) are graded against the requirement
        node = rclpy.create_node("floor_test_window_pub", context=suite.context)
        try:
            pub = node.create_publisher(String, WINDOW_TOPIC, LATCHED_QOS)
            for band_db, level, word in ((-12.0, Level.WARN, "misses"), (-35.0, Level.OK, "meets")):
                iso = replace(window.isolation, band_db=band_db)
                tested = replace(window, tags=(RUNNING_TAG,), isolation=iso)
                pub.publish(String(data=window_to_json(tested, sensor_map)))
                assert suite.wait_until(lambda lv=level, w=word: effectiveness().level == lv
                                        and w in effectiveness().message, 10.0), effectiveness()
                assert effectiveness().values["measured (dB)"] == f"{band_db:.1f}"
        finally:
            node.destroy_node()
