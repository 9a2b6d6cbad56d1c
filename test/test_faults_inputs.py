"""Fault campaign, input limits (docs/reliability.md): facility files and values, topic names, node parameters and
command options outside sane ranges are refused with one clear reason before anything is allocated (exit 2 offline,
a refused parameter with its reason live), never a traceback or a node that dies later. Real files, real nodes."""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import pytest
from faults import ENV, command
from rclpy.parameter import Parameter
from rclpy.validate_full_topic_name import validate_full_topic_name

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.cli import main
from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.limits import topic_problem
from isolation_monitor.io.config import default_facility_path

REFERENCE = default_facility_path().read_text()
A1 = "  - {name: A1, topic: isolation_block/a1/imu, position: [4.4, 2.2, 4.0]}"
WEB = "  - {name: block_web, mass: 140865, center: [0, 0, 1.25], box: [9.0, 2.5, 2.5]}"
S03 = "  - {name: S03, position: [-3.0917, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}"


def facility(tmp_path: Path, old: str = "", new: str = "", text: str | None = None) -> Path:
    """The reference facility file with one line replaced (or `text`), written to tmp_path."""
    path = tmp_path / "facility.yaml"
    body = text if text is not None else REFERENCE
    assert not old or old in body
    path.write_text(body.replace(old, new) if old else body, encoding="utf-8")
    return path


def model_cli(path: Path, capsys) -> tuple[int, str]:
    code = main(["model", str(path)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


def test_huge_facility_file_is_refused_before_parsing(tmp_path, capsys):
    path = facility(tmp_path, text=REFERENCE + ("# padding " + "x" * 90 + "\n") * 500_000)  # 50 MB
    started = time.monotonic()
    code, err = model_cli(path, capsys)
    assert time.monotonic() - started < 10  # parsing it took 150 s and 3.2 GB
    assert code == 2 and err.count("\n") == 1 and re.search(r"facility file is 4\d\.\d MiB; at most 1 MiB is read", err)


def test_yaml_alias_bomb_is_one_short_line(tmp_path, capsys):
    """6 kB of YAML anchors expand to 10^8 numbers; the error message must not print them all (23 s, 450 MB)."""
    anchors = ", ".join(["&a0 [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]"]
                        + [f"&a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 8)])
    text = REFERENCE.replace(WEB, WEB[:-1] + f", note: [{anchors}]}}").replace(A1, A1.replace("[4.4, 2.2, 4.0]",
                                                                                                "*a7"))
    started = time.monotonic()
    code, err = model_cli(facility(tmp_path, text=text), capsys)
    assert time.monotonic() - started < 10
    assert code == 2 and "sensors[0].position: expected a list of 3 numbers, got [[[[...], [...]," in err
    assert len(err) < 300


def test_deeply_nested_yaml_is_one_line(tmp_path, capsys):
    code, err = model_cli(facility(tmp_path, text="name: x\nbodies: " + "[" * 20_000 + "]" * 20_000 + "\n"),
                          capsys)
    assert code == 2 and err.count("\n") == 1 and "not valid YAML: nested too deeply" in err


@pytest.mark.parametrize(("old", "new", "expect"), [
    (WEB, WEB.replace("mass: 140865", "mass: 1e308"), "bodies[0].mass: must lie in (0, 1e+08] kg, got 1e+308 kg"),
    (WEB, WEB.replace("box: [9.0, 2.5, 2.5]", "box: [9.0, 2.5, 1e200]"), "bodies[0].box[2]: must lie in (0, 1000] m"),
    (WEB, WEB.replace("center: [0, 0, 1.25]", "center: [0, 1e300, 1.25]"), "bodies[0].center[1]: must lie in"),
    (S03, S03.replace("stiffness: [2.47e6", "stiffness: [1e300"), "supports[2].stiffness[0]: must lie in [0, 1e+12]"),
    (S03, S03.replace("damping: [0, 0, 0]", "damping: [0, 1e200, 0]"), "supports[2].damping[1]: must lie in"),
    (S03, S03.replace("position: [-3.0917", "position: [-3e9"), "supports[2].position[0]: must lie in [-1000, 1000]"),
    (A1, A1.replace("[4.4, 2.2, 4.0]}", "[4.4, 2.2, 4.0], orientation_deg: [0, 0, 1e300]}"),
     "sensors[0].orientation_deg[2]: must lie in [-360, 360] deg"),
    ("gravity", "gravity", None),  # placeholder replaced below: gravity is absent from the reference file
])
def test_facility_values_outside_physical_ranges_are_one_line(tmp_path, capsys, old, new, expect):
    if expect is None:
        path = facility(tmp_path, text=REFERENCE + "gravity: 1e300\n")
        expect = "gravity: must lie in (0, 100] m/s²"
    else:
        path = facility(tmp_path, old, new)
    code, err = model_cli(path, capsys)
    assert code == 2 and err.count("\n") == 1 and expect in err, err


def test_a_mass_that_makes_the_modes_absurd_is_caught_by_the_model_check(tmp_path, capsys):
    """Each value in range, the assembly not: 1 µg on springs of 10^6 N/m (kg given as t?) -> MHz modes."""
    text = re.sub(r"mass: [0-9.e]+", "mass: 1e-9", REFERENCE)
    code, err = model_cli(facility(tmp_path, text=text), capsys)
    assert code == 2 and "the model predicts a rigid-body mode at" in err and "check the units" in err


@pytest.mark.parametrize("topic", ["/isolation_block/ä1/imu", "/isolation_block//a1", "/isolation_block/a1/",
                                   "/isolation_block/1a/imu", "/isolation block/a1", "/" + "a" * 250])
def test_sensor_topics_that_ros_refuses_are_refused_at_facility_load(tmp_path, capsys, topic):
    code, err = model_cli(facility(tmp_path, A1, A1.replace("isolation_block/a1/imu", topic)), capsys)
    assert code == 2 and err.count("\n") == 1 and "sensors[0].topic: topic " in err


def test_topic_rule_agrees_with_rclpys():
    names = ["/a", "/a/b_c", "/a__b", "/_a", "/A1/Imu", "/ä", "/a//b", "/a/", "/", "a/b", "/1a", "/a/2", "/a b",
             "/a-b", "/a.b", "/~a", "/a/{x}", "/" + "a" * 246, "/" + "a" * 247]
    for name in names:
        try:  # a relative name is checked as it resolves in the root namespace
            validate_full_topic_name(name if name.startswith("/") else "/" + name)
            ros_ok = True
        except Exception:
            ros_ok = False
        assert (topic_problem(name) is None) == ros_ok, name


def test_too_many_supports_are_refused_before_they_are_walked(tmp_path, capsys):
    extra = "\n".join(S03.replace("S03", f"X{i:04d}") for i in range(1001))
    code, err = model_cli(facility(tmp_path, S03, S03 + "\n" + extra), capsys)
    assert code == 2 and "supports: 1021 entries; at most 1000 are allowed" in err


@pytest.mark.parametrize(("params", "expect"), [
    ({"rate_hz": 1e9}, "rate_hz must lie in (0, 20000] Hz, got 1e+09 Hz"),
    ({"max_delay_s": 1e9}, "max_delay_s must lie in [0, 600] s"),
    ({"max_delay_s": 1e5}, "max_delay_s must lie in [0, 600] s"),
    ({"window_s": 1e12}, "window_s must lie in (0, 86400] s"),
    ({"window_s": 86400.0, "rate_hz": 2000.0}, "a 86400 s window at 2000 Hz holds 1.73e+08 rows x 12 channels"),
    ({"max_backlog_s": 1e9}, "max_backlog_s must lie in (0, 86400] s"),
    ({"pump_period_s": 1e12}, "pump_period_s must lie in (0, 86400] s"),
    ({"qos_depth": 10**9}, "qos_depth must lie in [0, 100000]"),
    ({"overlap": 0.999}, "overlap must lie in [0, 0.95]"),
    ({"identified_topic": "/isolation_monitor/ident-modes"}, "identified_topic may hold only ASCII letters"),
])
def test_identifier_parameters_out_of_range_are_refused_at_start_up(params, expect):
    with pytest.raises(ConfigError) as info, \
            bringup([NodeSpec("identifier", parameters={"worker": "thread", **params})], name_suffix="_faults_in"):
        pass
    assert expect in str(info.value)


def test_run_time_changes_out_of_range_are_refused_with_the_reason_and_the_nodes_keep_running(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text(REFERENCE + "#" * (2 << 20))
    specs = [NodeSpec("model"), NodeSpec("identifier", parameters={"worker": "thread"}), NodeSpec("monitor")]
    with bringup(specs, name_suffix="_faults_rt") as suite:
        ident, monitor, model = suite.node("identifier"), suite.node("monitor"), suite.node("model")
        checks = [(ident, "max_backlog_s", 1e9, "max_backlog_s must lie in (0, 86400] s"),
                  (ident, "silence_timeout_s", 1e300, "silence_timeout_s must lie in"),
                  (monitor, "diagnostics_period_s", 1e12, "diagnostics_period_s must lie in (0, 86400] s"),
                  (monitor, "stale_timeout_s", float("inf"), "stale_timeout_s must be a finite number > 0"),
                  (monitor, "facility_file", str(big), "MiB; at most 1 MiB is read"),
                  (model, "payload_mass_kg", 1e308, "payload_mass_kg must lie in (0, 1e+08] kg"),
                  (model, "payload_position_m", [0.0, 0.0, 1e300], "payload_position_m must lie in [-1000, 1000] m")]
        for node, name, value, expect in checks:
            (result,) = node.set_parameters([Parameter(name, value=value)])
            # a value outside the declared range is refused by rclpy itself, in its words; the others by us
            assert not result.successful, name
            assert expect in result.reason or f"Parameter {name} out of range" in result.reason, (name, result.reason)
        assert monitor.get_parameter("diagnostics_period_s").value != 1e12
        (ok,) = monitor.set_parameters([Parameter("diagnostics_period_s", value=2.0)])  # a sane change still works
        assert ok.successful


@pytest.mark.parametrize(("args", "expect"), [
    (["-p", "rate_hz:=1e9"], "rate_hz must lie in (0, 20000] Hz"),  # was a MemoryError traceback
    (["-p", "window_s:=1e12"], "window_s must lie in (0, 86400] s"),  # was accepted; the worker died every pump
])
def test_identifier_console_script_refuses_bad_values_in_one_line(args, expect):
    proc = subprocess.run(command("modal_identifier", "--ros-args", *args), capture_output=True, text=True,
                          env=ENV, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1 and expect in proc.stderr


@pytest.mark.parametrize(("argv", "expect"), [
    (["analyze", "BAG", "--window", "1e12"], "--window must lie in (0, 86400] s"),
    (["analyze", "BAG", "--rate", "1e9"], "--rate must lie in (0, 20000] Hz"),
    (["analyze", "BAG", "--overlap", "0.999"], "--overlap must lie in [0, 0.95]"),
    (["up", "--rate", "1e9"], "--rate must lie in (0, 20000] Hz"),
    (["up", "--window", "1e12"], "--window must lie in (0, 86400] s"),
    (["simulate", "--out", "OUT", "--duration", "1e12"], "--duration must lie in (0, 1e+08] s"),
    (["simulate", "--out", "OUT", "--duration", "10", "--rate", "1e9"], "--rate must lie in (0, 20000] Hz"),
])
def test_command_options_out_of_range_are_one_line_before_any_work(tmp_path, capsys, argv, expect):
    argv = [a.replace("BAG", str(tmp_path / "no_such_bag")).replace("OUT", str(tmp_path / "o.mcap")) for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and expect in err, err
    assert not (tmp_path / "o.mcap").exists()
