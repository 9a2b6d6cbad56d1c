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


def _read_parameter(node_names: list[str], name: str, timeout_s: float = 30.0) -> dict[str, object]:
    """`name` as each node (its own process) answers over DDS (rcl_interfaces/GetParameters)."""
    import time

    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import parameter_value_to_python

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("params_reader", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        out: dict[str, object] = {}
        end = time.monotonic() + timeout_s
        clients = {n: node.create_client(GetParameters, f"/{n}/get_parameters") for n in node_names}
        for n, client in clients.items():
            assert client.wait_for_service(timeout_sec=max(end - time.monotonic(), 0.1)), n
            future = client.call_async(GetParameters.Request(names=[name]))
            executor.spin_until_future_complete(future, timeout_sec=10.0)
            out[n] = parameter_value_to_python(future.result().values[0])
        executor.shutdown()
        node.destroy_node()
        return out
    finally:
        context.try_shutdown()


def test_what_a_user_types_last_wins_a_file_and_p_in_both_orders(tmp_path):
    """`rigid_body_model --ros-args --params-file config/isolation_monitor.params.yaml -p payload_mass_kg:=1000.0`
    reads back 1000 (rcl alone lets the file's `/**/rigid_body_model` key beat `-p`); with a user's file given
    after `-p`, the file's value wins. Real console-script processes, read back over DDS."""
    import os
    import shutil
    import signal
    import subprocess
    import sys

    user = tmp_path / "user.yaml"
    user.write_text("/**:\n  ros__parameters:\n    payload_mass_kg: 5.0\n")  # the nodes are renamed
    script = shutil.which("rigid_body_model", path=str(Path(sys.executable).parent))
    cases = {
        "prec_file_then_p": (["--params-file", str(PARAMS_FILE), "-p", "payload_mass_kg:=1000.0"], 1000.0),
        "prec_p_then_file": (["-p", "payload_mass_kg:=1000.0", "--params-file", str(user)], 5.0),
        "prec_files_then_p": (["--params-file", str(PARAMS_FILE), "--params-file", str(user),
                               "-p", "payload_mass_kg:=1000.0"], 1000.0),
        "prec_p_then_p": (["-p", "payload_mass_kg:=5.0", "-p", "payload_mass_kg:=1000.0"], 1000.0),
    }
    base = [script] if script else [sys.executable, "-m", "isolation_monitor.ros.model_node"]
    procs = [subprocess.Popen([*base, "--ros-args", "-r", f"__node:={name}", *args], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
             for name, (args, _) in cases.items()]
    try:
        got = _read_parameter(list(cases), "payload_mass_kg")
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            p.communicate(timeout=15)
    assert got == {name: want for name, (_, want) in cases.items()}


def test_ordered_overrides_follow_the_command_line_and_key_specificity(tmp_path):
    """Within a file the more specific key wins (as in rcl); across the command line the last mention wins."""
    from isolation_monitor.ros.paramfile import ordered_overrides

    f = tmp_path / "f.yaml"
    f.write_text("/lab1/deviation_monitor:\n  ros__parameters:\n    mac_warn: 0.7\n"
                 "/**:\n  ros__parameters:\n    mac_warn: 0.9\n    use_sim_time: true\n"
                 "/**/deviation_monitor:\n  ros__parameters:\n    mac_warn: 0.8\n    mac_error: 0.5\n"
                 "/lab2/*:\n  ros__parameters:\n    mac_error: 0.1\n")
    args = ["x", "--ros-args", "-p", "mac_error:=0.6", "--params-file", str(f), "--"]
    assert ordered_overrides(args, "/lab1/deviation_monitor") == {"mac_warn": 0.7, "mac_error": 0.5,
                                                                  "use_sim_time": True}
    assert ordered_overrides(args, "/lab2/deviation_monitor")["mac_error"] == 0.1
    assert ordered_overrides(args, "/deviation_monitor")["mac_warn"] == 0.8
    assert ordered_overrides([*args, "--ros-args", "-p", "mac_warn:=0.85"], "/deviation_monitor")["mac_warn"] == 0.85
