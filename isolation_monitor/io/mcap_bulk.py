"""MCAP chunks read and their Imu messages decoded in bulk: numpy over a whole chunk, no Python step per message.

rosbags iterates an MCAP file one message at a time (a Python generator, a tuple and a bytes object each); at
4 sensors x 50 Hz for a year that is most of the analysis' cost. Here each chunk of an indexed file is read with one
`pread`, decompressed by rosbags' own `decompress` (the same checks, the same errors), its records located by
walking their lengths in strides (a chunk of one record size is a handful of numpy operations) and the messages of
the wanted channels put in rosbags' order (chunks in time order, messages stably sorted by log time inside each).
`sensor_msgs/Imu` is then decoded at fixed CDR offsets (`imu_cdr.ImuLayout`) for the whole chunk at once.

Only files rosbags would read in chunk order qualify (`bulk_capable`: an indexed MCAP whose chunks follow each other
in time); the others are read by rosbags message by message, as before. The chunk index also gives each chunk's
message counts per channel, so a reader can start at any message of the recording without decompressing what comes
before it (`MessagePlan.locate`): what lets a worker read its own part of a long recording.
"""

from __future__ import annotations

import functools
import itertools
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import as_strided
from rosbags.rosbag2.storage_mcap import DECOMPRESSORS, McapReader, decompress

from .imu_cdr import ImuLayout

_MESSAGE = 0x05
_HEAD = 9  # opcode (1) + record length (8)
_MSG_HEAD = 22  # channel id (2), sequence (4), log time (8), publish time (8)
# views of byte rows as their fields (unaligned little-endian reads, one pass each)
_RECORD = np.dtype({"names": ["op", "length"], "formats": ["u1", "<u8"], "offsets": [0, 1], "itemsize": _HEAD})
_MESSAGE_HEAD = np.dtype({"names": ["channel", "log_ns"], "formats": ["<u2", "<i8"], "offsets": [0, 6],
                          "itemsize": 14})


def bulk_capable(owner: object) -> bool:
    """Whether an open storage reader is an indexed MCAP file rosbags would read chunk after chunk (each chunk's
    messages before the next one's: their log times follow each other), with a known compression."""
    if not isinstance(owner, McapReader) or not owner.chunks:
        return False
    chunks = owner.chunks
    if any(c.compression not in DECOMPRESSORS for c in chunks):
        return False
    return all(a.chunk_start_offset < b.chunk_start_offset and a.message_end_time <= b.message_start_time
               for a, b in itertools.pairwise(chunks))


@dataclass
class Block:
    """The wanted messages of one decompressed chunk, in rosbags' order: the chunk's bytes, each message's data
    offset and length in them, its connection (index into the reader's list) and log time (ns)."""

    buf: np.ndarray  # uint8
    offsets: np.ndarray  # int64
    lengths: np.ndarray  # int64
    conn: np.ndarray  # int64
    log_ns: np.ndarray  # int64

    def __len__(self) -> int:
        return int(self.offsets.size)

    def part(self, a: int, b: int) -> Block:
        return Block(self.buf, self.offsets[a:b], self.lengths[a:b], self.conn[a:b], self.log_ns[a:b])

    def raw(self, i: int) -> bytes:
        o = int(self.offsets[i])
        return self.buf[o:o + int(self.lengths[i])].tobytes()


def record_starts(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start, opcode, length) of every record in a decompressed chunk. Records of one size follow each other in
    long runs (a sensor's messages have one length): each run is checked in one numpy pass at its stride; a chunk
    of mixed sizes costs a short step per change of size. OverflowError (as rosbags) when a length runs past the
    chunk's end."""
    n = buf.size
    starts: list[np.ndarray] = []
    ops: list[np.ndarray] = []
    lengths: list[np.ndarray] = []
    pos, guess = 0, 64
    while pos < n:
        if pos + _HEAD > n:
            raise OverflowError(f"record header cut at byte {pos} of a {n}-byte chunk")
        length = int(buf[pos + 1:pos + _HEAD].view("<u8")[0])
        stride = _HEAD + length
        if pos + stride > n:
            raise OverflowError(f"record of {length} bytes at byte {pos} runs past the chunk's end ({n} bytes)")
        m = min((n - pos) // stride, guess)
        at = pos + stride * np.arange(m, dtype=np.int64)
        heads = rows(buf, at, _HEAD).view(_RECORD)[:, 0]
        same = (heads["op"] == buf[pos]) & (heads["length"] == length)
        k = m if same.all() else int(np.argmin(same))
        starts.append(at[:k])
        ops.append(np.full(k, buf[pos], np.uint8))  # a run is one opcode and one length
        lengths.append(np.full(k, length, np.int64))
        pos += k * stride
        guess = 4 * guess if k == m else 64
    if not starts:
        return np.zeros(0, np.int64), np.zeros(0, np.uint8), np.zeros(0, np.int64)
    return np.concatenate(starts), np.concatenate(ops), np.concatenate(lengths)


class ChunkReader:
    """Reads the chunks of one indexed MCAP file (an open rosbags `McapReader`) with its own file descriptor."""

    def __init__(self, owner: McapReader, channel_index: dict[int, int]) -> None:
        self.owner = owner
        self.channel_index = channel_index  # MCAP channel id -> index of the caller's connection
        self._fd = os.open(str(owner.path), os.O_RDONLY)
        ids = np.zeros(max([*channel_index, 0]) + 1, np.int64) - 1
        for cid, k in channel_index.items():
            ids[cid] = k
        self._lookup = ids

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def wanted(self, chunk: object) -> int:
        """Messages of the wanted channels in `chunk` (from the index: nothing decompressed)."""
        counts = chunk.channel_count  # type: ignore[attr-defined]
        return sum(counts.get(cid, 0) for cid in self.channel_index)

    def chunks(self) -> list[object]:
        """The chunks holding wanted messages, in order (rosbags' selection)."""
        return [c for c in self.owner.chunks if self.wanted(c)]

    def read(self, chunk: object) -> Block:
        """The wanted messages of one chunk; what rosbags raises on a chunk it cannot decompress."""
        c = chunk
        head = _HEAD + 40 + len(c.compression)  # type: ignore[attr-defined]
        data = os.pread(self._fd, head + c.compressed_size, c.chunk_start_offset)  # type: ignore[attr-defined]
        crc = int.from_bytes(data[_HEAD + 24:_HEAD + 28], "little")
        raw = decompress(data[head:], c.compression, c.uncompressed_size, crc)  # type: ignore[attr-defined]
        buf = np.frombuffer(raw, np.uint8)
        at, ops, lengths = record_starts(buf)
        keep = ops == _MESSAGE
        at, lengths = at[keep], lengths[keep]
        if not at.size:
            empty = np.zeros(0, np.int64)
            return Block(buf, empty, empty, empty, empty)
        fields = rows(buf, at + _HEAD, 14).view(_MESSAGE_HEAD)[:, 0]
        channel = fields["channel"].astype(np.int64)
        log_ns = fields["log_ns"].astype(np.int64)
        inside = channel < self._lookup.size
        conn = np.full(channel.size, -1, np.int64)
        conn[inside] = self._lookup[channel[inside]]
        sel = conn >= 0
        at, lengths, conn, log_ns = at[sel], lengths[sel], conn[sel], log_ns[sel]
        if log_ns.size > 1 and (np.diff(log_ns) < 0).any():  # rosbags sorts a chunk's messages by log time
            order = np.argsort(log_ns, kind="stable")
            at, lengths, conn, log_ns = at[order], lengths[order], conn[order], log_ns[order]
        return Block(buf, at + _HEAD + _MSG_HEAD, lengths - _MSG_HEAD, conn, log_ns.astype(np.int64))


@dataclass(frozen=True)
class Position:
    """Where message number `ordinal` (of the wanted ones, in reading order) lies: file, chunk, message in it."""

    file: int
    chunk: int
    skip: int


def locate(counts: Sequence[Sequence[int]], ordinal: int) -> Position | None:
    """The position of the `ordinal`-th wanted message given each file's chunks' wanted-message counts; None past
    the end."""
    seen = 0
    for f, chunks in enumerate(counts):
        for k, n in enumerate(chunks):
            if seen + n > ordinal:
                return Position(f, k, ordinal - seen)
            seen += n
    return None


def rows(buf: np.ndarray, at: np.ndarray, width: int) -> np.ndarray:
    """Bytes [at, at + width) of `buf` for each start in `at`, as an (n, width) uint8 array. Starts at a constant
    stride (records of one size, or sensors of one size interleaved: nearly always) are copied through a strided
    view, ten times faster than indexing each byte."""
    if at.size > 1:
        step = int(at[1] - at[0])
        if step > 0 and int(at[-1]) + width <= buf.size and bool((np.diff(at) == step).all()):
            view = as_strided(buf[int(at[0]):], shape=(at.size, width), strides=(step, 1), writeable=False)
            return np.ascontiguousarray(view)
    return buf[at[:, None] + np.arange(width)]


def gather(block: Block, idx: np.ndarray, start: int, width: int) -> np.ndarray:
    """Bytes [start, start + width) of the messages `idx` of a block, as an (n, width) uint8 array."""
    return rows(block.buf, block.offsets[idx] + start, width)


def batches(readers: Sequence[ChunkReader], first: int, size: int,
            on_damage: Callable[[int, ChunkReader, object, Exception], None]) -> Iterator[list[Block]]:
    """Lists of blocks holding exactly `size` wanted messages each (the last one fewer), from message `first` x
    `size` on, file after file, chunk after chunk. A chunk that cannot be read goes to `on_damage(batch number,
    reader, chunk, error)` (which raises to stop) and is skipped. Only the chunks of one batch are in memory."""
    start = locate([[r.wanted(c) for c in r.chunks()] for r in readers], first * size)
    if start is None:
        return
    pending: list[Block] = []
    have, number = 0, first
    for f in range(start.file, len(readers)):
        reader = readers[f]
        for k, chunk in enumerate(reader.chunks()):
            if f == start.file and k < start.chunk:
                continue
            try:
                block = reader.read(chunk)
            except Exception as exc:
                on_damage(number, reader, chunk, exc)
                continue
            if f == start.file and k == start.chunk and start.skip:
                block = block.part(start.skip, len(block))
            pending.append(block)
            have += len(block)
            while have >= size:
                batch, need = [], size
                while need:
                    b = pending[0]
                    if len(b) <= need:
                        batch.append(pending.pop(0))
                        need -= len(b)
                    else:
                        batch.append(b.part(0, need))
                        pending[0] = b.part(need, len(b))
                        need = 0
                have -= size
                yield batch
                number += 1
    if have:
        yield pending


@functools.lru_cache(maxsize=64)
def _imu_head(width: int) -> np.dtype:
    """The fields of an Imu message's first `width` bytes (CDR encapsulation, header stamp, frame_id length)."""
    return np.dtype({"names": ["little", "sec", "nsec", "frame_len"], "formats": ["u1", "<i4", "<u4", "<u4"],
                     "offsets": [1, 4, 8, 12], "itemsize": width})


def decode_imu(b: Block, is_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                         list[tuple[np.ndarray, np.ndarray, int]]]:
    """(stamps s, xyz, decoded mask, [(header bytes, their message indices, frame_id length)]) of a block's Imu
    messages (`is_sensor`), at fixed CDR offsets per message length; messages of another layout are left undecoded
    (the caller deserialises them). The header bytes (up to the end of the frame_id) give the frame ids."""
    n = len(b)
    stamps = np.full(n, np.nan)
    xyz = np.full((n, 3), np.nan)
    done = np.zeros(n, bool)
    heads = []
    sensor_lengths = b.lengths[is_sensor]
    one = bool(sensor_lengths.size) and bool((sensor_lengths == sensor_lengths[0]).all())  # nearly always
    for length in [int(sensor_lengths[0])] if one else np.unique(sensor_lengths).tolist():
        idx = np.flatnonzero(is_sensor) if one else np.flatnonzero((b.lengths == length) & is_sensor)
        layout = ImuLayout.of(b.raw(int(idx[0])))
        if layout is None:
            continue
        width = 16 + max(layout.frame_len - 1, 0)
        head = gather(b, idx, 0, width)
        h = head.view(_imu_head(width))[:, 0]
        same = (h["frame_len"] == layout.frame_len) & (h["little"] == 1)
        t = h["sec"] + h["nsec"] * 1e-9  # as ImuLayout.decode
        acc = gather(b, idx, layout.accel_offset, 24).view("<f8")
        ok = idx
        if not same.all():
            ok, t, acc, head = idx[same], t[same], acc[same], head[same]
        if ok.size == n:  # every message of the block (nearly always): no scatter
            stamps, xyz, done = t, acc, np.ones(n, bool)
        else:
            stamps[ok], xyz[ok], done[ok] = t, acc, True
        heads.append((head, ok, layout.frame_len))
    return stamps, xyz, done, heads
