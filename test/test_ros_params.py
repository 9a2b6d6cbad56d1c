"""The parameter file documents every parameter, loads as is, and bad files or values are one clear error."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rclpy.parameter import Parameter

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.limits import RATE_HZ
from isolation_monitor.ros.paramfile import node_classes, render

PARAMS_FILE = Path(__file__).resolve().parents[1] / "config" / "isolation_monitor.params.yaml"


def test_the_shipped_file_is_written_from_the_declarations():
    """Every parameter, with its default, range and meaning; regenerate with `python -m
    isolation_monitor.ros.paramfile > config/isolation_monitor.params.yaml`."""
    assert PARAMS_FILE.read_text() == render()
    doc = yaml.safe_load(PARAMS_FILE.read_text())
    for cls in node_classes():
        listed = set(doc[f"/**/{cls.DEFAULT_NAME}"]["ros__parameters"]) | set(doc["/**"]["ros__parameters"])
        assert {s.name for s in cls.PARAMS if not isinstance(s.default, Parameter.Type)} <= listed, cls


def test_parameter_file_loads_and_applies(tmp_path):
    with bringup(["model", "monitor"], params_file=PARAMS_FILE) as suite:
        assert suite.node("monitor").thresholds.frequency_warn_pct == 1.0
    custom = tmp_path / "p.yaml"
    custom.write_text("deviation_monitor:\n  ros__parameters:\n    frequency_warn_pct: 3.5\n"
                      "rigid_body_model:\n  ros__parameters:\n    payload_mass_kg: 1000.0\n")
    with bringup(["model", "monitor"], params_file=custom) as suite:
        assert suite.node("monitor").thresholds.frequency_warn_pct == 3.5
        assert suite.node("model").model.mass_properties.mass == pytest.approx(351000.0)


@pytest.mark.parametrize(("text", "match"), [
    ("deviation_monitor:\n  ros__parameters:\n    mac_warn: 1\n", "expecting type 'DOUBLE'"),
    ("deviation_monitor:\n  ros__parameters:\n    mac_warn: [1\n", "refused"),
    ("deviation_monitor:\n  ros__parameters:\n    missing_level: LOUD\n", "missing_level"),
])
def test_bad_parameter_files_are_one_clear_error(tmp_path, text, match):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=match), bringup(["monitor"], params_file=bad):
        pass


def test_monitor_refuses_each_kind_of_bad_value_and_keeps_its_old_one():
    with bringup([NodeSpec("monitor")], name_suffix="_refuse") as suite:
        node = suite.node("monitor")
        for name, value, why in (("mac_warn", 1.5, "out of range"), ("missing_level", "LOUD", "OK, WARN or ERROR"),
                                 ("stale_timeout_s", 0.0, "> 0"), ("gap_error_pct", 1.0, "gap_warn_pct"),
                                 ("facility_file", "/nonexistent.yaml", "not found")):
            res = node.set_parameters([Parameter(name, value=value)])[0]
            assert not res.successful and why in res.reason, (name, res.reason)
        assert node.thresholds.mac_warn == 0.8 and node.get_parameter("mac_warn").value == 0.8
        res = node.set_parameters([Parameter("window_topic", value="/elsewhere")])[0]
        assert not res.successful  # read-only after start
        assert node.set_parameters([Parameter("mac_warn", value=0.85)])[0].successful
        assert node.thresholds.mac_warn == 0.85


def test_parameter_file_keys_apply_under_a_namespace(tmp_path):
    """`/**/<node>` keys (the bundled file's) reach a node in a namespace; a plain `<node>` key does not."""
    custom = tmp_path / "ns.yaml"
    custom.write_text("/**/deviation_monitor:\n  ros__parameters:\n    frequency_warn_pct: 3.5\n"
                      "rigid_body_model:\n  ros__parameters:\n    payload_mass_kg: 1000.0\n")
    with bringup(["model", "monitor"], params_file=custom, namespace="/lab1") as suite:
        assert suite.node("monitor").get_fully_qualified_name() == "/lab1/deviation_monitor"
        assert suite.node("monitor").thresholds.frequency_warn_pct == 3.5
        assert suite.node("model").model.mass_properties.mass == pytest.approx(350000.0)  # plain key: ignored
    with bringup(["model", "monitor"], params_file=PARAMS_FILE, namespace="/lab1") as suite:
        assert suite.node("monitor").get_parameter("interlock_period_s").value == 1.0


def test_parameter_ranges_are_declared_for_ros2_param_describe():
    """Over DDS, as `ros2 param describe` asks: the DescribeParameters service returns the ranges."""
    from rcl_interfaces.srv import DescribeParameters

    with bringup(["monitor", "identifier", "probe"], name_suffix="_describe",
                 parameters={"worker": "thread"}) as suite:
        probe = suite.node("probe")
        ranges = {}
        for node, names in (("deviation_monitor_describe", ["mac_warn", "interlock_deadline_s"]),
                            ("modal_identifier_describe", ["rate_hz", "qos_depth"])):
            client = probe.create_client(DescribeParameters, f"/{node}/describe_parameters")
            assert client.wait_for_service(timeout_sec=10.0)
            future = client.call_async(DescribeParameters.Request(names=names))
            assert suite.wait_until(future.done, 10.0)
            ranges.update({d.name: d for d in future.result().descriptors})
        mac = ranges["mac_warn"].floating_point_range[0]
        assert (mac.from_value, mac.to_value) == (0.0, 1.0) and "MAC" in ranges["mac_warn"].description
        assert ranges["interlock_deadline_s"].read_only
        assert ranges["rate_hz"].floating_point_range[0].to_value == RATE_HZ.high  # core/limits.py, as the CLI
        assert ranges["qos_depth"].integer_range[0].from_value == 0
