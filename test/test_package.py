"""Packaging as colcon and `ros2 run` see it: package.xml, console scripts, installed data files."""

import ast
import importlib
import xml.etree.ElementTree as ET
from glob import glob
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def setup_keywords() -> dict:
    tree = ast.parse((ROOT / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    return {k.arg: k.value for k in call.keywords}


def console_scripts() -> list[tuple[str, str, str]]:
    entry = ast.literal_eval(setup_keywords()["entry_points"])
    out = []
    for line in entry["console_scripts"]:
        name, target = (part.strip() for part in line.split("="))
        module, func = target.split(":")
        out.append((name, module, func))
    return out


def test_package_xml_is_format_3_ament_python_with_runtime_dependencies():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "isolation_monitor"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    for dep in ("rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "diagnostic_msgs", "builtin_interfaces",
                "python3-numpy", "python3-scipy", "python3-rosbags-pip"):
        assert dep in deps, dep
    assert (ROOT / "resource" / "isolation_monitor").is_file()


@pytest.mark.parametrize(("name", "module", "func"), console_scripts())
def test_every_console_script_has_its_main(name, module, func):
    assert callable(getattr(importlib.import_module(module), func)), name


def test_nodes_have_console_scripts_for_ros2_run():
    names = {name for name, _, _ in console_scripts()}
    assert {"isolation-monitor", "rigid_body_model", "modal_identifier", "deviation_monitor", "simulator"} <= names


def test_config_and_bags_are_installed_as_data_files():
    text = (ROOT / "setup.py").read_text()
    assert "share/ament_index/resource_index/packages" in text
    for pattern in ("config/*.yaml", "config/facilities/*.yaml", "bags/*.mcap"):
        assert pattern in text and glob(str(ROOT / pattern)), pattern
