"""rosbags' storage readers as `ImuBag` uses them message by message: opening, what damage looks like, skipping a
chunk that cannot be decompressed, one line per error. (Indexed MCAP files are read in bulk: `mcap_bulk`.)"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import Stores, get_typestore

try:  # what rosbags decompresses MCAP chunks with
    from compression import zstd
except ImportError:  # Python < 3.14
    from backports import zstd

# What rosbags and its storage back-ends raise on damaged files (OverflowError: garbage inside an MCAP chunk).
DAMAGE_ERRORS = (ReaderError, AnyReaderError, OverflowError, struct.error, sqlite3.DatabaseError, EOFError,
                 KeyError, IndexError, UnicodeDecodeError, AssertionError, zstd.ZstdError)

def is_damage(exc: BaseException) -> bool:
    """Whether reading raised because the file is damaged (lz4 reports a bad chunk as a bare RuntimeError)."""
    return isinstance(exc, DAMAGE_ERRORS) or (type(exc) is RuntimeError and "LZ4" in str(exc))


@dataclass(frozen=True)
class SkippedChunk:
    """A stretch of a recording that could not be read and was skipped: bag times (ns), messages it held."""

    path: Path
    start_ns: int
    end_ns: int
    messages: int
    error: str


def open_reader(paths: Sequence[Path]) -> AnyReader:
    reader = AnyReader(list(paths), default_typestore=get_typestore(Stores.ROS2_JAZZY))
    reader.open()
    return reader


def skip_damaged_chunk(owner: object, conns: Sequence[Connection], last_ns: int | None) \
        -> tuple[int, int, int] | None:
    """Drop the chunk that failed to decompress from the storage reader's chunk index and return its (first, last
    bag time ns, messages of `conns`); None where the storage has no chunk index (sqlite3, a salvaged MCAP).

    rosbags merges chunks in time order and decompresses one when its first time comes up, before any message of
    that time from another chunk, so the failed one is the next chunk of these connections starting after
    `last_ns`, the newest message read; reading again from just after `last_ns` without it loses nothing else.
    """
    chunks = getattr(owner, "chunks", None)
    if not isinstance(chunks, list) or not chunks:
        return None
    ids = {c.id for c in conns}
    later = [c for c in chunks if any(c.channel_count.get(i, 0) for i in ids)
             and (last_ns is None or c.message_start_time > last_ns)]
    if not later:
        return None
    bad = min(later, key=lambda c: c.message_start_time)
    chunks.remove(bad)
    return bad.message_start_time, bad.message_end_time, sum(bad.channel_count.get(i, 0) for i in ids)


def dir_storage(p: Path) -> str:
    if any(p.glob("*.mcap")):
        return "mcap"
    return "sqlite3" if any(p.glob("*.db3")) else "unknown"


def describe_error(exc: BaseException) -> str:
    """One line naming the exception, for messages that end in a user-facing error."""
    text = " ".join(str(exc).split()) or "no detail"
    return f"{type(exc).__name__}: {text[:200]}"
