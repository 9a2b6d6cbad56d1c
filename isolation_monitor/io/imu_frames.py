"""The frame_id rule for a facility's sensor topics: what a topic's frame_ids say about its sensor and cabling."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np

from ..topics import absolute


def frame_ids(block: np.ndarray, cids: np.ndarray, frame_len: int, candidates: Sequence[int]) \
        -> list[tuple[int, int, str]]:
    """(connection id, messages, frame_id) of an (n, length) block of Imu messages with one frame_id length, whose
    connections are `cids`, among `candidates` (a topic has one frame_id nearly always: one comparison each)."""
    out: list[tuple[int, int, str]] = []
    width = max(frame_len - 1, 0)  # the characters, without the closing NUL
    # each row's characters as one opaque scalar: a comparison per message, not per character
    names = np.ascontiguousarray(block[:, 16:16 + width]).view(f"V{width}").ravel() if width else \
        np.zeros(len(block), "V1")
    one = bool(cids.size) and bool((cids == cids[0]).all())
    for cid in [int(cids[0])] if one else candidates:
        part = names if one else names[cids == cid]
        if not len(part):
            continue
        if (part == part[0]).all():
            out.append((cid, len(part), _text(part[0], width)))
        else:
            rows, counts = np.unique(part, return_counts=True)
            out += [(cid, int(k), _text(r, width)) for r, k in zip(rows, counts, strict=True)]
    return out


def _text(name: np.void, width: int) -> str:
    """A frame_id's characters (one opaque row of `frame_ids`) as text."""
    return name.tobytes().decode("utf-8", "replace") if width else ""


def frame_notes(sensors: Sequence, i: int, seen: Counter[str]) -> list[str]:
    """The frame_id rule: a sensor that declares `frame_id` in the facility must carry it; one that does not must
    carry one frame_id throughout, and not another sensor's name or declared frame (swapped cables or topics)."""
    s = sensors[i]
    where = f"{s.name} ({absolute(s.topic)})"
    declared = getattr(s, "frame_id", "")
    if declared:
        return [f"{where}: frame_id {f!r} in {n} message(s), the facility says {declared!r}"
                for f, n in seen.most_common() if f != declared]
    out = []
    if len(seen) > 1:
        out.append(f"{where}: frame_id changes during the recording: "
                   + ", ".join(f"{f!r} ({n})" for f, n in seen.most_common()))
    for f in seen:
        others = [o.name for j, o in enumerate(sensors) if j != i
                  and (f.lower() == o.name.lower() or (getattr(o, "frame_id", "") or None) == f)]
        if others:
            out.append(f"{where}: carries frame_id {f!r}, which is sensor {others[0]}'s: swapped cables or topics?")
    return out
