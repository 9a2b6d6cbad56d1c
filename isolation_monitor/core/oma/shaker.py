"""Shaker state on the data's time line: which windows to assess.

Operational identification assumes broadband, unknown excitation; a sine sweep from the shaker violates that, a
random test can be the best excitation there is. `ShakerLog` tags each window with what the shaker did during it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from ..errors import ConfigError

SHAKER_POLICIES = ("tag", "skip_running", "only_running")
RUNNING_TAG = "shaker_running"


@dataclass
class ShakerLog:
    """Shaker state changes on the data's time line; tags a window with what happened during it.

    `policy`: 'tag' assesses every window and tags it; 'skip_running' drops windows during which the shaker ran;
    'only_running' keeps only those. The log is pruned to `keep_s` before the newest event (bounded memory).
    """

    policy: str = "tag"
    keep_s: float = 7200.0
    running: list[tuple[float, bool]] = field(default_factory=list)
    phase: list[tuple[float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.policy not in SHAKER_POLICIES:
            raise ConfigError(f"shaker_policy must be one of {', '.join(SHAKER_POLICIES)}, got {self.policy!r}")

    def set_running(self, t: float, running: bool) -> None:
        self.running.append((float(t), bool(running)))
        self._prune(t)

    def set_phase(self, t: float, phase: str) -> None:
        self.phase.append((float(t), str(phase)))
        self._prune(t)

    def _prune(self, t: float) -> None:
        for log in (self.running, self.phase):
            while len(log) > 1 and log[1][0] < t - self.keep_s:
                del log[0]

    @staticmethod
    def _during(log: Sequence[tuple[float, object]], start: float, end: float) -> list[object]:
        """States in force at some time within [start, end) (the one before start counts; a window's end is
        exclusive, so a state that begins exactly at `end` belongs to the next window)."""
        out = []
        for i, (t, state) in enumerate(log):
            next_t = log[i + 1][0] if i + 1 < len(log) else math.inf
            if t < end and next_t > start and state not in out:
                out.append(state)
        return out

    def tags(self, start: float, end: float) -> tuple[str, ...]:
        tags = [RUNNING_TAG] if True in self._during(self.running, start, end) else []
        tags += [f"phase:{p}" for p in self._during(self.phase, start, end) if p]
        return tuple(tags)

    def keep(self, tags: Sequence[str]) -> bool:
        """Whether the policy assesses a window with these tags."""
        if self.policy == "skip_running":
            return RUNNING_TAG not in tags
        if self.policy == "only_running":
            return RUNNING_TAG in tags
        return True
