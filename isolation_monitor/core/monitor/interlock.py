"""The interlock rule: what a shaker controller may rely on, decided in one place (docs/DESIGN.md, the contract).

The interlock is OK only when every condition holds; each condition is an `InterlockState` (ok, and why not),
and `combine` keeps the first one that fails, so the published reason is the most basic cause (a node that is
inactive says so rather than "no data"). `MonitorService.interlock` is the grading's condition; the node adds
its own (lifecycle state, sensor data flowing, simulated data) without deciding anything else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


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
