"""Stopping on signals: SIGINT, SIGTERM and SIGHUP end a command or a node the way Ctrl-C does.

`timeout`, systemd and `kill` send SIGTERM, a closed terminal sends SIGHUP, and a non-interactive shell starts
background jobs (`cmd &`) with SIGINT ignored. Each must still stop the program cleanly: partial outputs written,
the open segment closed, published messages delivered, no traceback. The handlers raise `Interrupted` (a
`KeyboardInterrupt`) in the main thread, so every `except KeyboardInterrupt` path serves all three signals.
SIGHUP keeps being ignored when the user asked for that (`nohup`).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived; `signum` says which (exit status 128 + signum, as a shell reports it)."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signum)
        self.signum = int(signum)

    def __str__(self) -> str:
        return "interrupted" if self.signum == signal.SIGINT else f"terminated ({signal.Signals(self.signum).name})"

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def describe(exc: KeyboardInterrupt) -> str:
    """'interrupted' for Ctrl-C, 'terminated (SIGTERM)' for the others."""
    return str(exc) if isinstance(exc, Interrupted) else "interrupted"


def exit_status(exc: KeyboardInterrupt) -> int:
    """128 + the signal number (130 for Ctrl-C)."""
    return exc.exit_status if isinstance(exc, Interrupted) else 128 + signal.SIGINT


def _raise(signum: int, frame: object) -> None:
    raise Interrupted(signum)


def install(handler: Callable[[int, Any], None] = _raise) -> dict[int, Any]:
    """Make SIGINT, SIGTERM and SIGHUP (unless ignored by nohup) call `handler` (default: raise `Interrupted`).

    SIGINT is taken even when the parent ignored it (a background job): the user's Ctrl-C or `kill -INT` is meant.
    Returns the previous handlers for `restore`. A no-op outside the main thread (Python allows no handlers there).
    """
    if threading.current_thread() is not threading.main_thread():
        return {}
    previous = {}
    for sig in STOP_SIGNALS:
        current = signal.getsignal(sig)
        if sig == signal.SIGHUP and current is signal.SIG_IGN:
            continue
        previous[sig] = current
        signal.signal(sig, handler)
    return previous


def restore(previous: dict[int, Any]) -> None:
    """Put back the handlers `install` replaced."""
    for sig, handler in previous.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


@contextmanager
def as_flag() -> Iterator[Callable[[], int | None]]:
    """Meanwhile a stop signal only sets a flag: yields `stopped()`, the first signal's number or None. For loops
    that must not be interrupted half-way through a write (a bag writer's record), and that poll the flag."""
    seen: list[int] = []

    def note(signum: int, frame: object) -> None:
        seen.append(signum)

    previous = install(note)
    try:
        yield lambda: seen[0] if seen else None
    finally:
        restore(previous)


@contextmanager
def deferred() -> Iterator[None]:
    """Meanwhile a stop signal waits, and is raised as `Interrupted` when the block ends: what the block writes to
    several outputs (a window to the JSON record and to the results bag) lands in all of them or in none."""
    with as_flag() as stopped:
        yield
    if (sig := stopped()) is not None:
        raise Interrupted(sig)
