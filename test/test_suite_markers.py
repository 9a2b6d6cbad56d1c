"""The suite's own bookkeeping: every test conftest.py marks `ros` or `slow` by name still exists."""

import ast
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
