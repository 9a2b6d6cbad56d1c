"""Packaging as colcon and `ros2 run` see it: package.xml, console scripts, installed data files."""

import ast
import importlib
import sys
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


# rosdep keys of the Python packages that are not ROS packages (a ROS package's key is its name)
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
               "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "rosbags": "python3-rosbags-pip",
               "pytest": "python3-pytest",
               # the zstd module bagread reads MCAP chunks with: the standard library's from Python 3.14, before
               # that the backports.zstd that rosbags itself depends on
               "compression": "python3-rosbags-pip", "backports": "python3-rosbags-pip"}
LAUNCH_FILE = ROOT / "launch" / "isolation_monitor.launch.py"
# imported only for an optional feature (setup.py extras_require: `analyze --scheduler` on a Dask cluster)
OPTIONAL = {"distributed"}


def imported(paths) -> set[str]:
    """Top-level modules imported anywhere in these files, less the standard library and this package."""
    names = set()
    for path in paths:
        for node in ast.walk(ast.parse(Path(path).read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    local = {Path(p).stem for p in glob(str(ROOT / "test" / "*.py"))}
    return {n for n in names if n not in sys.stdlib_module_names and n not in local and n != "isolation_monitor"}


def launch_constants() -> dict:
    """The launch file's module-level constants (it cannot be imported here: launch_ros is not installable)."""
    tree = ast.parse(LAUNCH_FILE.read_text())
    return {t.id: ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
            for t in n.targets if isinstance(t, ast.Name) and isinstance(n.value, ast.Constant | ast.Tuple)}


def test_package_xml_is_format_3_ament_python():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "isolation_monitor"
    assert root.find("export/build_type").text == "ament_python"
    assert (ROOT / "resource" / "isolation_monitor").is_file()


def test_package_xml_depends_on_exactly_what_the_code_imports_and_launches():
    root = ET.parse(ROOT / "package.xml").getroot()
    code = imported([*glob(str(ROOT / "isolation_monitor" / "**" / "*.py"), recursive=True), LAUNCH_FILE])
    launched = {launch_constants()["AGGREGATOR"][0]}
    need = {ROSDEP_KEYS.get(m, m) for m in code if m not in OPTIONAL} | launched
    assert {e.text for e in root.findall("exec_depend")} == need
    tests = {ROSDEP_KEYS.get(m, m) for m in imported(glob(str(ROOT / "test" / "*.py")))}
    assert tests <= need | {e.text for e in root.findall("test_depend")}


# the distribution (requirements.txt, the pip route) of each non-ROS module the code imports
PIP_NAMES = {"numpy": "numpy", "scipy": "scipy", "yaml": "PyYAML", "matplotlib": "matplotlib", "tqdm": "tqdm",
             "rosbags": "rosbags", "backports": "backports.zstd", "compression": None}  # None: standard library


def test_requirements_declare_every_non_ros_package_the_code_imports():
    """The pip route installs what the code imports: ROS packages come from ros-jazzy-* (package.xml), every other
    import is in requirements.txt (backports.zstd too, though rosbags brings it today)."""
    import re

    ros = {e.text for e in ET.parse(ROOT / "package.xml").getroot().findall("exec_depend")}
    code = imported(glob(str(ROOT / "isolation_monitor" / "**" / "*.py"), recursive=True)) - OPTIONAL
    lines = [ln.split("#")[0].strip() for ln in (ROOT / "requirements.txt").read_text().splitlines()]
    declared = {re.split(r"[\[<>=;! ]", ln, maxsplit=1)[0].lower() for ln in lines if ln}
    for module in sorted(code):
        if module in ros:
            continue
        assert module in PIP_NAMES, f"{module}: imported, neither a ROS package nor mapped to a distribution"
        if PIP_NAMES[module] is not None:
            assert PIP_NAMES[module].lower() in declared, module


def test_launch_file_names_only_what_exists():
    from isolation_monitor.ros.paramfile import node_classes

    consts = launch_constants()
    scripts = {name for name, _, _ in console_scripts()}
    assert consts["PACKAGE"] == "isolation_monitor" and set(consts["MANAGED_NODES"]) <= scripts
    classes = {cls.DEFAULT_NAME: cls for cls in node_classes()}
    tree = ast.parse(LAUNCH_FILE.read_text())
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "LifecycleNode"]
    assert nodes, "no LifecycleNode in the launch file"
    for call in nodes:
        kw = {k.arg: k.value for k in call.keywords}
        assert ast.unparse(kw["executable"]) == ast.unparse(kw["name"]) == "name"  # the loop over MANAGED_NODES
        # every parameter it sets is declared by every managed node
        keys = {k.value for d in ast.walk(kw["parameters"]) if isinstance(d, ast.Dict) for k in d.keys}
        for name in consts["MANAGED_NODES"]:
            declared = {p.name for p in classes[name].PARAMS} | {"autostart", "use_sim_time"}
            assert keys <= declared, (name, keys - declared)
    for rel in (consts["PARAMS_FILE"], ("config", "diagnostic_analyzers.yaml")):
        path = ROOT.joinpath(*rel)
        assert path.is_file() and f"{rel[0]}/*.yaml" in (ROOT / "setup.py").read_text(), rel
    assert "launch/*.launch.py" in (ROOT / "setup.py").read_text()


def test_analyzers_group_every_published_status_exactly_once_and_only_its_namespace(model):
    """Each status name the nodes publish falls into exactly one group of its own namespace's analyzers, none of
    another namespace's; the shipped file is the root namespace's, as generated."""
    import yaml

    from isolation_monitor import status_names as names
    from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config
    from isolation_monitor.ros.analyzers import group_key, groups_of, render

    assert (ROOT / "config" / "diagnostic_analyzers.yaml").read_text() == render(["/"])
    doc = yaml.safe_load(render(["/", "/lab1", "/lab2", "/sim"]))
    params = doc["/**/analyzers"]["ros__parameters"]
    assert all(g["type"] == "diagnostic_aggregator/AnalyzerGroup" for k, g in params.items() if k != "path")
    published = [s.name for s in MonitorService(model, diagnosis=diagnosis_config("model")).statuses]
    published += [names.IDENTIFIER_STATUS_NAME, names.INTERLOCK_STATUS_NAME, names.EFFECTIVENESS_STATUS_NAME]
    for ns in ("/", "/lab1", "/lab2", "/sim"):
        for name in published:
            hits = groups_of(names.in_namespace(name, ns), params)
            assert len(hits) == 1 and hits[0].split("/")[0] == group_key(ns), (ns, name, hits)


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
