"""The README's example outputs are what the commands print now (docs/examples.py writes them)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _examples():
    spec = importlib.util.spec_from_file_location("readme_examples", ROOT / "docs" / "examples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_examples_are_what_the_commands_print():
    """Rerun every README example's command and compare; a stale block fails with the fix in its message."""
    examples = _examples()
    text = examples.README.read_text(encoding="utf-8")
    assert "<!-- example: analyze-degraded -->" in text
    assert examples.rewrite(text) == text, "README.md examples are stale: run python docs/examples.py"
