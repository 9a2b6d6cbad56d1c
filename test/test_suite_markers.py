"""The suite's own bookkeeping: every test conftest.py marks `ros` or `slow` by name still exists."""

import ast
import re
from pathlib import Path

import conftest

HERE = Path(__file__).parent


def functions_of(module: str) -> set[str]:
    """Names of the module-level functions defined in test/<module>."""
    tree = ast.parse((HERE / module).read_text(encoding="utf-8"))
    return {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}


def test_every_marked_module_and_test_exists():
    for module in conftest.ROS_MODULES | conftest.SLOW_MODULES:
        assert (HERE / module).is_file(), module
    for module, name in conftest.ROS_TESTS | conftest.SLOW_TESTS:
        assert name in functions_of(module), f"{module}::{name} is marked in conftest.py but does not exist"


def test_helpers_are_not_named_like_tests():
    """pytest collects test_*.py files and test_* functions: a helper module or function so named would be
    collected (and counted) as tests. Every test module defines tests at its top level, and nothing nested is
    named test_*."""
    for path in sorted(HERE.glob("test_*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top = {n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}
        assert top, f"{path.name} holds no test: name it without the test_ prefix"
        nested = [n.name for n in ast.walk(tree)
                  if isinstance(n, ast.FunctionDef) and n.name.startswith("test_") and n not in top]
        assert not nested, f"{path.name}: nested functions named like tests: {nested}"


# What starts DDS participants in a test: the launch-free bringup, an rclpy context, a node process of the CLI.
DDS = re.compile(r"\bbringup\(|rclpy\.init\(|\bContext\(|[\"'](up|replay|record)[\"']")


def uses_dds(path: Path) -> set[str]:
    """The module's test functions whose code, or that of the module's helpers and fixtures they use, matches DDS."""
    src = path.read_text(encoding="utf-8")
    tree = ast.parse(src)
    funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}

    known: dict[str, bool] = {}

    def hits(name: str) -> bool:
        if name not in known:
            known[name] = False  # a cycle of helpers ends here
            node = funcs[name]
            used = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | {a.arg for a in node.args.args}
            known[name] = bool(DDS.search(ast.get_source_segment(src, node) or "")) or any(
                hits(u) for u in sorted(used & set(funcs)))
        return known[name]

    return {name for name in funcs if name.startswith("test_") and hits(name)}


def test_tests_that_start_dds_are_marked_ros():
    """A new test that starts nodes lands in `make test-fast` unless conftest.py marks it: found by its code."""
    for path in sorted(HERE.glob("test_*.py")):
        if path.name in conftest.ROS_MODULES:
            continue
        missing = sorted(n for n in uses_dds(path) if (path.name, n) not in conftest.ROS_TESTS)
        assert not missing, f"{path.name}: {missing} start DDS participants: add them to ROS_TESTS in conftest.py"
