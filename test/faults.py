"""Helpers of the fault campaign (test_faults_*.py, docs/reliability.md): real processes started with timeouts,
signalled like a user, a shell or a service manager would, and always killed with their descendants at the end."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path

BIN = Path(sys.executable).parent
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def command(name: str, *args: str) -> list[str]:
    """A console script of this venv (`isolation-monitor`, `rigid_body_model`, ...) with arguments."""
    return [str(BIN / name), *args]


def _dispositions(background: bool, nohup: bool) -> Callable[[], None]:
    """The child's SIGINT and SIGHUP as a shell would leave them, whatever the suite's own are (a suite started
    under `nohup` passes SIGHUP ignored to every child, and the commands rightly keep it so)."""

    def preexec() -> None:
        signal.signal(signal.SIGHUP, signal.SIG_IGN if nohup else signal.SIG_DFL)
        if background:
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # what a non-interactive shell does to `cmd &`

    return preexec


@contextmanager
def started(cmd: Sequence[str], *, background: bool = False, nohup: bool = False, cwd: Path | None = None,
            stdin: int | None = subprocess.DEVNULL) -> Iterator[subprocess.Popen]:
    """Popen(cmd) in its own session (so it and its children can always be killed), text pipes; `background`:
    SIGINT ignored as in a shell's background job; `nohup`: SIGHUP ignored as `nohup` starts it (else at its
    default). On exit, whatever is left of the process tree is SIGKILLed."""
    proc = subprocess.Popen(list(cmd), stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=stdin, text=True,
                            env=ENV, cwd=cwd, start_new_session=True, preexec_fn=_dispositions(background, nohup))
    try:
        yield proc
    finally:
        tree = descendants(proc.pid)
        if proc.poll() is None:
            proc.kill()
        for pid in tree:
            kill(pid)
        proc.communicate(timeout=30)


def wait_for_line(stream, prefix: str, timeout_s: float) -> str | None:
    """Read lines until one starts with `prefix` (None at EOF or after `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    for line in stream:
        if line.startswith(prefix):
            return line
        if time.monotonic() > deadline:
            return None
    return None


def parent_of(pid: int) -> int | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(text.rsplit(")", 1)[1].split()[1])


def running(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def descendants(pid: int) -> set[int]:
    """Every process below `pid` now (children, their children, ...)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            ppid = parent_of(int(entry.name))
            if ppid is not None:
                parents[int(entry.name)] = ppid
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def kill(pid: int) -> None:
    with suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def wait_gone(pids: set[int], timeout_s: float) -> set[int]:
    """The pids still running after up to `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while (left := {p for p in pids if running(p)}) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left
