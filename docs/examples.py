"""The README's example outputs, produced by running the commands they show: they cannot go stale.

    python docs/examples.py          # rerun the commands, rewrite the README's example blocks
    python docs/examples.py --check  # exit 1 when the README differs from what the commands print now

Each block in README.md sits between `<!-- example: NAME -->` and `<!-- /example -->`; `EXAMPLES` says which
command makes it and which of its lines are shown. test/test_bags_readme.py runs the commands and compares, so a
change that moves a figure (a diagnosis' probability, a change's interval) fails until this script is rerun.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _diagnosis_line(lines: Sequence[str]) -> list[str]:
    return [line for line in lines if line.startswith("diagnosis:")]


# name -> (isolation-monitor arguments, run from the repository root; which printed lines the README shows)
EXAMPLES: dict[str, tuple[list[str], Callable[[Sequence[str]], list[str]]]] = {
    "analyze-degraded": (["analyze", "bags/degraded_S07.mcap", "--quiet"], _diagnosis_line),
}
_BLOCK = re.compile(r"(<!-- example: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /example -->)", re.S)


def run(argv: Sequence[str]) -> list[str]:
    """What `isolation-monitor ARGV` prints on stdout, run in this process from the repository root."""
    from isolation_monitor.cli import main

    out = io.StringIO()
    here = Path.cwd()
    os.chdir(ROOT)
    try:
        with contextlib.redirect_stdout(out):
            status = main(list(argv))
    finally:
        os.chdir(here)
    if status != 0:
        raise RuntimeError(f"isolation-monitor {' '.join(argv)} exited {status}")
    return out.getvalue().splitlines()


def block(name: str) -> str:
    """The README block `name` as the command prints it now (a fenced code block)."""
    argv, pick = EXAMPLES[name]
    return "```\n" + "\n".join(pick(run(argv))) + "\n```\n"


def rewrite(text: str) -> str:
    """`text` with every example block replaced by what its command prints now."""
    names = [m.group("name") for m in _BLOCK.finditer(text)]
    unknown = sorted(set(names) - set(EXAMPLES))
    if unknown:
        raise KeyError(f"README example blocks without a command: {unknown}")
    fresh = {name: block(name) for name in dict.fromkeys(names)}
    return _BLOCK.sub(lambda m: m.group(1) + fresh[m.group("name")] + m.group(4), text)


def main(args: Sequence[str]) -> int:
    text = README.read_text(encoding="utf-8")
    new = rewrite(text)
    if "--check" in args:
        if new != text:
            print("README.md examples are stale: run python docs/examples.py", file=sys.stderr)
            return 1
        return 0
    README.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
