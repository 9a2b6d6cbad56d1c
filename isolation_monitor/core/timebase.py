"""The one time rule of the data's clock (header stamps, float seconds), used by every driver and report.

- Jumps and quorum: a sensor's stamps moving by more than `JUMP_S` from one sample to the next is a jump; the
  data clock follows one only when `QUORUM` sensors agree (core/oma/stream.py applies it).
- Clocks that disagree: a sensor whose first stamps lie more than `CLOCK_TOLERANCE_S` from those most sensors share
  has a clock that is not synchronised (`clock_outliers`; io/bagread.py notes it, the stream sets it apart).
- Which clock the stamps are: from `UNIX_TIME_FROM_S` (1973-03-03) on they are Unix time and shown as UTC dates;
  smaller ones (time since boot, a simulation starting at 0 s) as seconds, never as a 1970 date (`stamp_text`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import datetime, timezone

JUMP_S = 1.0  # a sensor's stamps moving by more than this (s) from one sample to the next is a jump
QUORUM = 2  # sensors that must agree before the data clock jumps (or, in a stream of one sensor, that one)
CLOCK_TOLERANCE_S = 60.0  # first stamps this far from those most sensors share: that sensor's clock is off
UNIX_TIME_FROM_S = 1e8  # stamps from this on are Unix time; smaller ones count from the clock's own start


def is_unix_time(t: float) -> bool:
    """Whether a stamp (s) reads as Unix time (a date) rather than time since boot or since a simulation's start."""
    return math.isfinite(t) and t >= UNIX_TIME_FROM_S


def utc(t: float) -> str:
    """A header stamp (s since 1970) as a UTC date and time."""
    return datetime.fromtimestamp(t, timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC") if math.isfinite(t) else "?"


def stamp_text(t: float, t0: float | None = None, digits: int = 0) -> str:
    """A stamp as a person reads it: a UTC date when the clock is Unix time, else seconds (from `t0` when given,
    else on the data's own clock). Which of the two is decided by `t0` when given, so one axis keeps one form."""
    if not math.isfinite(t):
        return "?"
    if is_unix_time(t if t0 is None else t0):
        return utc(t)
    if t0 is None:
        return f"{t:.{digits}f} s (data clock)"
    return f"{round(t - t0, digits) + 0.0:.{digits}f} s"


def clock_outliers(first: Mapping[int, float], tolerance_s: float = CLOCK_TOLERANCE_S) -> tuple[set[int], float]:
    """Of the sensors' first stamps (sensor -> s), those more than `tolerance_s` away from the stamps most sensors
    share (their clock is off: a sensor stamping Unix time among sensors stamping time since boot), and that
    anchor (the earliest stamp most sensors share). Fewer than two sensors: none off."""
    if len(first) < 2:
        return set(), min(first.values(), default=math.nan)
    agree = {s: sum(abs(t - u) <= tolerance_s for u in first.values()) for s, t in first.items()}
    best = max(agree.values())
    anchor = min(t for s, t in first.items() if agree[s] == best)
    return {s for s, t in first.items() if abs(t - anchor) > tolerance_s}, anchor
