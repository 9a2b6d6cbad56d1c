"""The readable part of a truncated MCAP file, as a file rosbags can open.

A recording cut short (disk full, a copy interrupted, a writer killed before its summary) has no footer, and
rosbags refuses it whole ("File end magic is invalid"), although every record before the cut is intact. The data
section of an MCAP file is a plain sequence of records (opcode, uint64 length, content), so the complete records
before the cut are found by walking their lengths; copied with a footer that announces no summary, they form a
valid file that rosbags scans record by record. The input is never modified.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
_HEADER, _FOOTER, _DATA_END = 0x01, 0x02, 0x0F
_LAST_OPCODE = 0x10  # MCAP 0.x defines opcodes 0x01 ... 0x10; anything else is not a record boundary
# A footer announcing no summary section (summary start 0, summary offsets 0, CRC 0), then the closing magic.
_EMPTY_FOOTER = bytes([_FOOTER]) + (20).to_bytes(8, "little") + bytes(20) + MAGIC


@dataclass(frozen=True)
class Salvage:
    """What `salvage_mcap` kept: the repaired copy, the bytes of the original it holds, and whether the cut was
    after the data section (only the summary, which is rebuilt by scanning, was lost)."""

    source: Path
    path: Path
    kept_bytes: int
    size_bytes: int
    data_complete: bool


def readable_prefix(path: Path) -> tuple[int, bool] | None:
    """(end of the last complete data record, whether the data section ended there) of an MCAP file; None if it
    does not start like one."""
    size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            return None
        pos = len(MAGIC)
        first = True
        while pos + 9 <= size:
            f.seek(pos)
            head = f.read(9)
            op, length = head[0], int.from_bytes(head[1:], "little")
            if not 1 <= op <= _LAST_OPCODE or (first and op != _HEADER):
                break  # not a record: damage, not a cut; what came before is still good
            if op in (_DATA_END, _FOOTER):
                return pos, True
            end = pos + 9 + length
            if end > size:
                break  # the cut is inside this record
            pos, first = end, False
        return (pos, False) if not first else None


def salvage_mcap(source: Path, folder: Path) -> Salvage | None:
    """Copy the complete records of `source` into `folder`/<name> with an empty-summary footer; None if the file
    is not an MCAP file with at least its header record."""
    found = readable_prefix(source)
    if found is None:
        return None
    end, complete = found
    target = folder / source.name
    with source.open("rb") as fin, target.open("wb") as fout:
        left = end
        while left:
            block = fin.read(min(left, 1 << 22))
            if not block:
                break
            fout.write(block)
            left -= len(block)
        fout.write(_EMPTY_FOOTER)
    return Salvage(source, target, end, source.stat().st_size, complete)


def remove(folder: Path | None) -> None:
    """Remove a salvage folder (ignoring what is already gone)."""
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
