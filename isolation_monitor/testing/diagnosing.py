"""Feeding windows to a `Diagnoser` the way a test needs them, without localising windows nobody looks at."""

from __future__ import annotations

from collections.abc import Sequence

from ..core.monitor.diagnoser import Diagnoser
from ..core.monitor.diagnosis import Diagnosis
from ..core.results import Level, WindowResult


def diagnose_until_alarm(d: Diagnoser, windows: Sequence[WindowResult]) -> list[Diagnosis | None]:
    """Every window into `d`: diagnosed (`update`) up to the first that is not OK and the last one, the others
    between only observed (`observe`: the same bookkeeping, no localisation), None in their place.

    `update` is `observe` plus a localisation that changes nothing in the diagnoser, so the first alarm and the
    last diagnosis are exactly those of updating every window; a localisation costs 0.1-0.5 s, the bookkeeping
    milliseconds."""
    out: list[Diagnosis | None] = []
    alarmed = False
    for i, w in enumerate(windows):
        if alarmed and i < len(windows) - 1:
            d.observe(w)
            out.append(None)
        else:
            r = d.update(w)
            alarmed = alarmed or r.level != Level.OK
            out.append(r)
    return out
