"""The interlock rule: what a shaker controller may rely on, decided in one place (docs/DESIGN.md, the contract).

The interlock is OK only when every condition holds; each condition is an `InterlockState` (ok, and why not),
and `combine` keeps the first one that fails, so the published reason is the most basic cause (a node that is
inactive says so rather than "no data"). `MonitorService.interlock` is the grading's condition; the node adds
its own (lifecycle state, sensor data flowing, simulated data) without deciding anything else.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from ...status_names import ISOLATION_STATUS_NAME, MODE_STATUS_PREFIX
from ..modal import close_groups
from ..results import Level, Status, WindowResult
from .assess import IMPLAUSIBLE_KEY, WINDOW_NEEDED_KEY, Assessment, Match, PredictedModes, Thresholds, isolation_status
from .coherence import OneChange

Explain = Callable[[WindowResult, PredictedModes, Thresholds], OneChange | None]


@dataclass(frozen=True)
class InterlockState:
    """One condition of the interlock, or the interlock itself: `ok`, and `reason` (why not, or what is OK)."""

    ok: bool
    reason: str


ISOLATION_OK = InterlockState(True, "isolation OK")


def not_ok(reason: str) -> InterlockState:
    return InterlockState(False, reason)


def combine(*conditions: InterlockState) -> InterlockState:
    """OK only when every condition is: the first failing one (its reason), else the last condition."""
    if not conditions:
        raise ValueError("combine needs at least one condition")
    return next((c for c in conditions if not c.ok), conditions[-1])


def input_condition(heard_age_s: float | None, data_age_s: float | None, timeout_s: float) -> InterlockState:
    """Sensor data flow as the identifier reports it: `heard_age_s` since its last status arrived (None: never),
    `data_age_s` the age of its newest sample at that time plus `heard_age_s` (None: no sample yet).
    `timeout_s` 0 disables the condition (a monitor fed windows only)."""
    if timeout_s <= 0:
        return InterlockState(True, "sensor data not watched")
    if heard_age_s is None:
        return not_ok("no status from the identifier (is modal_identifier running in this namespace?)")
    if heard_age_s > timeout_s:
        return not_ok(f"no status from the identifier for {heard_age_s:.1f} s (limit {timeout_s:g} s)")
    if data_age_s is None or not math.isfinite(data_age_s):
        return not_ok("no sensor data received yet")
    if data_age_s > timeout_s:
        return not_ok(f"no sensor data for {data_age_s:.1f} s (limit {timeout_s:g} s)")
    return InterlockState(True, "sensor data flowing")


# -- an ERROR needs the evidence a real change leaves ----------------------------------------------------------------
@dataclass(frozen=True)
class Confirmation:
    """When a mode status at ERROR may stand (and trip the interlock): a real change persists, a spurious pole or
    a missed mode does not (issue 21). An ERROR of one window stands when the previous overlapping window (its
    start at most `follow_steps` window steps before) had the same mode at ERROR the same way (same sign of the
    frequency deviation), or when at least `several` modes deviate beyond the error limit the same way in this
    window (what a support loss or a bridge does to the modes it moves; a lone spurious pole moves one). Otherwise
    the mode is WARN, "not confirmed", and the next window decides. A bridge (a certain mode above the frequency
    limit) and the diagnosis (which combines windows with its own false-alarm rate) are not delayed.

    Likewise a mode missed in one window, not identified at all or "not found in this window" because its only
    candidate lies beyond what a physical change can reach (assessment), is OK for one window and at its missing
    level only when the previous overlapping window missed it too: under ambient excitation one window that lost
    a mode says nothing about the block (bench_soak: most healthy WARN windows were such single misses).

    One window alone trips when its gross shift is physically coherent (`coherence.one_change`: one bridge or one
    large support loss of the model family puts every mode where it was seen, in frequency and shape, far beyond
    the noise): its ERRORs stand, and the isolation status is ERROR with that change even when the moved mode's
    pole lies beyond the pairing's reach (a bridge moves a mode further than any support change)."""

    several: int = 2
    follow_steps: float = 1.5


NOT_FOUND = 2  # a _Finding's sign for a mode the window missed (no pole, or an implausible candidate only)


@dataclass(frozen=True)
class _Finding:
    mode: str  # the mode status' name
    group: tuple[int, ...]  # the close group it belongs to (0-based modes sharing a subspace: they may swap)
    sign: int  # of the frequency deviation; 0 for a MAC / damping ERROR; NOT_FOUND for a mode the window missed


def _findings(assessment: Assessment, ref: PredictedModes, thresholds: Thresholds) -> set[_Finding]:
    """The mode statuses at ERROR, each with the sign of its frequency deviation when that is beyond the error
    limit (0 when the ERROR is of the MAC or the damping), and the modes the window missed above OK (not
    identified, or not found for an implausible candidate; a close group the window could not separate is not
    missed); each with its close group (`core.modal.close_groups`, as the assessment grades them)."""
    by_number = {m.index: m for m in assessment.matches}
    groups = close_groups(ref.frequency_hz, thresholds.close_modes_pct, ref.damping_ratio)
    out = set()
    for st in assessment.statuses:
        if not st.name.startswith(MODE_STATUS_PREFIX):
            continue
        number = st.name.removeprefix(MODE_STATUS_PREFIX).split(" ", 1)[0]
        m = by_number.get(int(number)) if number.isdigit() else None
        group = groups[m.index - 1] if m is not None and 0 < m.index <= len(groups) else ()
        if _missed(st, m):
            if st.level > Level.OK or IMPLAUSIBLE_KEY in st.values:
                out.add(_Finding(st.name, group, NOT_FOUND))
            continue
        if st.level < Level.ERROR:
            continue
        dev = m.deviation_pct if m is not None and m.identified is not None else float("nan")
        big = math.isfinite(dev) and thresholds.frequency_error_pct > 0 and abs(dev) > thresholds.frequency_error_pct
        out.add(_Finding(st.name, group, int(math.copysign(1, dev)) if big else 0))
    return out


def _missed(status: Status, match: Match | None) -> bool:
    """Whether a mode status says the window missed its mode: no partner, and not a close group the window could
    not separate (that one is OK, not missing)."""
    if IMPLAUSIBLE_KEY in status.values:
        return True
    return match is not None and match.identified is None and WINDOW_NEEDED_KEY not in status.values


class ErrorConfirmation:
    """Holds the previous window's mode ERRORs and applies `Confirmation` to each new assessment (the one
    grading service's state: both drivers grade the same windows in the same order, so the same verdicts)."""

    def __init__(self, rule: Confirmation | None = None, explain: Explain | None = None) -> None:
        self.rule = rule or Confirmation()
        self.explain = explain  # the single coherent change of one window (`coherence.one_change`), if any
        self._last: set[_Finding] = set()
        self._last_start: float | None = None

    def reset(self) -> None:
        self._last, self._last_start = set(), None

    def apply(self, assessment: Assessment, window: WindowResult, ref: PredictedModes,
              thresholds: Thresholds, step_s: float) -> Assessment:
        """The assessment with each unconfirmed mode ERROR turned WARN (and the isolation status rebuilt)."""
        found = _findings(assessment, ref, thresholds)
        follows = (self._last_start is not None
                   and 0 < window.start_s - self._last_start <= self.rule.follow_steps * step_s)
        previous = self._last if follows else set()
        self._last, self._last_start = found, float(window.start_s)
        change = self.explain(window, ref, thresholds) if self.explain is not None else None
        if change is not None:
            return _with_change(assessment, change)
        if not found:
            return assessment
        # several modes moved the same way in one window: a change, at once
        by_sign = [sum(f.sign == s for f in found) for s in (-1, 1)]
        majority = -1 if by_sign[0] >= by_sign[1] else 1
        several = max(by_sign) >= self.rule.several
        seen = {(f.group, f.sign) for f in previous}  # close modes may swap their partners between windows
        pending = {f.mode for f in found if (f.group, f.sign) not in seen and not (several and f.sign == majority)}
        if not pending:
            return assessment
        missed = {f.mode for f in found if f.sign == NOT_FOUND}
        statuses = []
        for st in assessment.statuses:
            if st.name in pending and st.name in missed:
                st = replace(st, level=Level.OK, values={**st.values, "confirmed": "false"},
                             message=f"{st.message}; one window (a warning when the next overlapping window misses "
                                     f"it too)")
            elif st.name in pending and st.level >= Level.ERROR:
                st = replace(st, level=Level.WARN, message=f"{st.message}; not confirmed: one window (an ERROR "
                             f"needs the next overlapping window to agree)", values={**st.values,
                                                                                    "confirmed": "false"})
            statuses.append(st)
        modes = [s for s in statuses if s.name.startswith(MODE_STATUS_PREFIX)]
        old = next(s for s in statuses if s.name == ISOLATION_STATUS_NAME)
        iso = isolation_status(modes, window.modes, window, ref, thresholds, int(old.values.get("modes paired", 0)))
        statuses = [iso if s.name == ISOLATION_STATUS_NAME else s for s in statuses]
        return replace(assessment, statuses=tuple(statuses), isolation_ok=iso.level < Level.ERROR)


def _with_change(assessment: Assessment, change: OneChange) -> Assessment:
    """The assessment of a window one coherent change explains: its ERRORs stand, the isolation status is ERROR."""
    statuses = []
    for st in assessment.statuses:
        if st.name == ISOLATION_STATUS_NAME:
            message = change.message if st.level < Level.ERROR else f"{st.message}; {change.message}"
            st = replace(st, level=Level.ERROR, message=message, values={**st.values, "one change": change.message})
        statuses.append(st)
    return replace(assessment, statuses=tuple(statuses), isolation_ok=False)


__all__ = ["ISOLATION_OK", "Confirmation", "ErrorConfirmation", "InterlockState", "combine", "input_condition",
           "not_ok"]
