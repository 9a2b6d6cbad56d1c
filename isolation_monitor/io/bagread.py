"""Streaming reader for rosbag2 recordings of a facility's accelerometers (MCAP or sqlite3).

A bag is a rosbag2 directory, a single `.mcap` / `.db3` file, or a directory of such (the closed segments that
`isolation-monitor record` writes). Messages are read raw and `sensor_msgs/Imu` is decoded with numpy at fixed
CDR offsets, checked against full deserialisation, so reading costs little more than rosbags' own iteration.
Memory stays bounded: data come out in chunks of at most `chunk_messages` messages.
"""

from __future__ import annotations

import contextlib
import sqlite3
import struct
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import Stores, get_typestore

from ..core.errors import DataError
from ..core.facility import Facility

IMU_TYPE = "sensor_msgs/msg/Imu"
BAG_SUFFIXES = (".mcap", ".db3")
# What rosbags and its storage back-ends raise on damaged files (OverflowError: garbage inside an MCAP chunk).
DAMAGE_ERRORS = (ReaderError, AnyReaderError, OverflowError, struct.error, sqlite3.DatabaseError, EOFError,
                 KeyError, IndexError, UnicodeDecodeError, AssertionError)


class BagError(DataError):
    """A bag cannot be read as a recording of the facility (missing, damaged, wrong topics or types)."""


@dataclass(frozen=True)
class SensorChunk:
    """Messages of one sensor: header stamps (s) and specific force (n, 3) in m/s², in the sensor's axes."""

    sensor: int  # index into facility.sensors
    stamps: np.ndarray
    xyz: np.ndarray


def bag_paths(path: str | Path) -> list[Path]:
    """The rosbag2 recordings at `path`: itself (bag dir or file) or, for a folder of segments, each in order."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag (give a rosbag2 directory, a .mcap/.db3 file or a folder of segments)")
    if p.is_file():
        if p.suffix not in BAG_SUFFIXES:
            raise BagError(f"{p}: not a rosbag2 file (expected .mcap or .db3)")
        return [p]
    if (p / "metadata.yaml").is_file():
        return [p]
    found = sorted(c for c in p.iterdir() if (c.is_dir() and (c / "metadata.yaml").is_file())
                   or (c.is_file() and c.suffix in BAG_SUFFIXES))
    if not found:
        raise BagError(f"{p}: no metadata.yaml and no .mcap/.db3 files or bag directories inside: not a bag")
    return found


def _payload_base(frame_len: int) -> int:
    """Byte offset of Imu.orientation after the 4-byte CDR header, for a frame_id of `frame_len` bytes (with NUL)."""
    end = 12 + frame_len  # sec(4) nanosec(4) strlen(4) chars
    return (end + 7) // 8 * 8


@dataclass(frozen=True)
class ImuLayout:
    """Fixed-offset layout of little-endian CDR Imu messages of one length: where stamps and accelerations are."""

    length: int
    frame_len: int

    @property
    def accel_offset(self) -> int:
        # orientation(4) orientation_cov(9) angular_velocity(3) angular_velocity_cov(9) doubles, then accel.
        return 4 + _payload_base(self.frame_len) + 8 * 25

    @staticmethod
    def of(raw: bytes) -> ImuLayout | None:
        """The layout of one raw message, or None if it is not plain little-endian CDR of a full Imu."""
        if len(raw) < 16 or raw[1] != 1:
            return None
        frame_len = int.from_bytes(raw[12:16], "little")
        layout = ImuLayout(len(raw), frame_len)
        return layout if layout.accel_offset + 24 + 72 == len(raw) else None

    def decode(self, block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(stamps s, xyz) from an (n, length) uint8 block of messages sharing this layout."""
        sec = np.ascontiguousarray(block[:, 4:8]).view("<i4")[:, 0]
        nsec = np.ascontiguousarray(block[:, 8:12]).view("<u4")[:, 0]
        o = self.accel_offset
        xyz = np.ascontiguousarray(block[:, o:o + 24]).view("<f8")
        return sec + nsec * 1e-9, xyz


class ImuBag:
    """An open recording of a facility: checks topics and types on open, then streams decoded sensor chunks.

    Use as a context manager. `chunks()` yields lists of `SensorChunk`; on damage it first yields what was read,
    then raises `BagError`.
    """

    def __init__(self, path: str | Path, facility: Facility, *, chunk_messages: int = 40_000,
                 side_topics: Sequence[str] = ()) -> None:
        self.path = Path(path)
        self.side_topics = tuple(side_topics)
        self.side_connections: list[Connection] = []
        # (topic, bag time ns, message) of the side topics read so far; the consumer drains it after each chunk.
        self.side_messages: list[tuple[str, int, object]] = []
        self.facility = facility
        self.chunk_messages = int(chunk_messages)
        self.paths = bag_paths(path)
        self._reader: AnyReader | None = None
        self.connections: dict[int, list[Connection]] = {}  # sensor index -> its connections
        self.messages_read = 0
        self.verified = 0  # messages checked against full deserialisation

    # --- opening and checks -------------------------------------------------------------------------------------
    def __enter__(self) -> ImuBag:
        try:
            reader = AnyReader(self.paths, default_typestore=get_typestore(Stores.ROS2_JAZZY))
            reader.open()
        except DAMAGE_ERRORS as exc:
            raise BagError(f"{self.path}: cannot open bag: {describe_error(exc)}") from None
        except FileNotFoundError as exc:
            raise BagError(f"{self.path}: cannot open bag: {exc}") from None
        self._reader = reader
        try:
            self._match_topics()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._reader is not None:
            with contextlib.suppress(DAMAGE_ERRORS):
                self._reader.close()
            self._reader = None

    @property
    def reader(self) -> AnyReader:
        if self._reader is None:
            raise BagError(f"{self.path}: bag is not open")
        return self._reader

    def _match_topics(self) -> None:
        fac = self.facility
        by_topic: dict[str, list[Connection]] = {}
        for c in self.reader.connections:
            by_topic.setdefault(c.topic, []).append(c)
        wanted = {s.topic: i for i, s in enumerate(fac.sensors)}
        missing = [f"{s.topic} ({s.name})" for s in fac.sensors if s.topic not in by_topic]
        if missing:
            imu_topics = sorted(t for t, cs in by_topic.items() if any(c.msgtype == IMU_TYPE for c in cs))
            others = [t for t in imu_topics if t not in wanted]
            if len(missing) == len(fac.sensors) and others:
                raise BagError(f"{self.path}: facility {fac.name!r} does not match this bag: it has none of the "
                               f"facility's sensor topics but Imu topics {', '.join(others)} (wrong --facility?)")
            have = ", ".join(imu_topics) or "none"
            raise BagError(f"{self.path}: missing sensor topics of facility {fac.name!r}: {', '.join(missing)} "
                           f"(Imu topics in the bag: {have})")
        for topic, i in wanted.items():
            for c in by_topic[topic]:
                if c.msgtype != IMU_TYPE:
                    raise BagError(f"{self.path}: topic {topic} has type {c.msgtype}, expected {IMU_TYPE}")
            self.connections[i] = by_topic[topic]
        self.side_connections = [c for t in self.side_topics for c in by_topic.get(t, [])]
        if self.message_count == 0:
            raise BagError(f"{self.path}: bag holds no messages on the facility's sensor topics (empty bag)")

    # --- facts about the recording ------------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        return sum(c.msgcount for cs in self.connections.values() for c in cs)

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        return int(self.reader.end_time)

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.end_ns - self.start_ns) * 1e-9)

    @property
    def storage(self) -> str:
        kinds = {("mcap" if p.suffix == ".mcap" else "sqlite3" if p.suffix == ".db3" else _dir_storage(p))
                 for p in self.paths}
        return "+".join(sorted(kinds))

    def _all_connections(self) -> list[Connection]:
        return [c for cs in self.connections.values() for c in cs]

    def sample_rate(self, n_per_sensor: int = 400) -> float:
        """The sensors' sample rate (Hz) from the median step of the first header stamps of each sensor."""
        steps: list[float] = []
        for chunk in self._decode_iter(limit=n_per_sensor * len(self.connections)):
            for c in chunk:
                s = np.sort(c.stamps)
                d = np.diff(s)
                steps.extend(d[d > 0].tolist())
        if not steps:
            raise BagError(f"{self.path}: too few sensor messages to tell the sample rate")
        return float(1.0 / np.median(steps))

    def timeline_offset_ns(self) -> int:
        """Bag time minus header stamp of the first sensor message: places results on the input's timeline."""
        for conn, ts, raw in self._raw_messages():
            stamp, _ = self._deserialise(conn, raw)
            return int(ts - round(stamp * 1e9))
        return 0

    # --- streaming ------------------------------------------------------------------------------------------------
    def chunks(self) -> Iterator[list[SensorChunk]]:
        """Every sensor message, decoded, in bounded chunks; raises BagError after yielding what came before damage.

        Messages come reader by reader in storage order, not merged by time across readers (the aligner takes any
        order, and skipping rosbags' heap merge is a good part of the speed).
        """
        yield from self._decode_iter(limit=None)

    def _raw_messages(self, side: bool = False) -> Iterator[tuple[Connection, int, bytes]]:
        """(connection, bag time ns, raw CDR) of the sensor (and side) topics, straight from each storage reader."""
        owners: dict[int, tuple[object, list[Connection]]] = {}
        wanted = {id(c) for c in [*self._all_connections(), *(self.side_connections if side else ())]}
        for c in self.reader.connections:  # in the order of the bag paths
            if id(c) in wanted:
                owners.setdefault(id(c.owner), (c.owner, []))[1].append(c)
        for owner, conns in owners.values():
            messages = owner.messages(connections=conns)  # type: ignore[attr-defined]
            try:
                yield from messages
            finally:
                messages.close()

    def _decode_iter(self, limit: int | None) -> Iterator[list[SensorChunk]]:
        # Keyed by object identity: connection ids repeat across the readers of a folder of segments.
        sensor_of = {id(c): i for i, cs in self.connections.items() for c in cs}
        conns = {id(c): c for c in self._all_connections()}
        raws: dict[int, list[bytes]] = {cid: [] for cid in conns}
        append = {cid: _dropping_second(lst.append) for cid, lst in raws.items()}
        side = limit is None and bool(self.side_connections)
        for c in self.side_connections if side else ():
            append[id(c)] = self._side_appender(c)
        size = self.chunk_messages if limit is None else min(limit, self.chunk_messages)
        pending = 0
        total = 0
        failure: BaseException | None = None
        messages = self._raw_messages(side)
        try:
            for conn, ts, raw in messages:
                append[id(conn)](raw, ts)
                pending += 1
                if pending >= size:
                    yield self._flush(conns, sensor_of, raws)
                    total += pending
                    pending = 0
                    if limit is not None and total >= limit:
                        return
        except DAMAGE_ERRORS as exc:
            failure = exc
        finally:
            messages.close()
        if pending:
            yield self._flush(conns, sensor_of, raws)
        if failure is not None:
            raise BagError(f"{self.path}: bag is damaged after {self.messages_read} good messages: "
                           f"{describe_error(failure)}") from None

    def _side_appender(self, conn: Connection) -> Callable[[bytes, int], None]:
        def add(raw: bytes, ts: int) -> None:
            try:
                msg = self.reader.deserialize(raw, conn.msgtype)
            except (*DAMAGE_ERRORS, ValueError, TypeError):
                return  # a damaged side message (shaker state) is not worth stopping the analysis for
            self.side_messages.append((conn.topic, ts, msg))
        return add

    def _flush(self, conns: dict[int, Connection], sensor_of: dict[int, int],
               raws: dict[int, list[bytes]]) -> list[SensorChunk]:
        out = []
        for cid, lst in raws.items():
            if not lst:
                continue
            stamps, xyz = self._decode(conns[cid], lst)
            out.append(SensorChunk(sensor_of[cid], stamps, xyz))
            self.messages_read += len(lst)
            lst.clear()
        return out

    def _decode(self, conn: Connection, raws: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """Decode a list of raw Imu messages; fixed offsets where the layout allows, deserialisation elsewhere."""
        n = len(raws)
        layout = ImuLayout.of(raws[0])
        stamps = np.empty(n)
        xyz = np.empty((n, 3))
        if layout is not None:
            fast = np.fromiter(map(len, raws), np.int64, n) == layout.length
            if fast.all():
                block = np.frombuffer(b"".join(raws), np.uint8).reshape(n, layout.length)
            else:
                block = np.frombuffer(b"".join(r for r, f in zip(raws, fast, strict=True) if f),
                                      np.uint8).reshape(-1, layout.length)
            same = (np.ascontiguousarray(block[:, 12:16]).view("<u4")[:, 0] == layout.frame_len) \
                & (block[:, 1] == 1)
            s, a = layout.decode(block)
            idx = np.flatnonzero(fast)
            stamps[idx[same]] = s[same]
            xyz[idx[same]] = a[same]
            fast[idx[~same]] = False
            self._verify(conn, raws[int(idx[0])], s[0], a[0])
        else:
            fast = np.zeros(n, bool)
        for k in np.flatnonzero(~fast):
            stamps[k], xyz[k] = self._deserialise(conn, raws[int(k)])
        return stamps, xyz

    def _deserialise(self, conn: Connection, raw: bytes) -> tuple[float, np.ndarray]:
        try:
            msg = self.reader.deserialize(raw, conn.msgtype)
        except (*DAMAGE_ERRORS, ValueError, TypeError) as exc:
            raise BagError(f"{self.path}: undecodable {conn.msgtype} message on {conn.topic}: "
                           f"{describe_error(exc)}") from None
        a = msg.linear_acceleration
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, np.array([a.x, a.y, a.z])

    def _verify(self, conn: Connection, raw: bytes, stamp: float, xyz: np.ndarray) -> None:
        """Check one fast-decoded message against rosbags' deserialisation (one per topic per chunk)."""
        ref_t, ref_xyz = self._deserialise(conn, raw)
        if ref_t != stamp or not np.array_equal(ref_xyz, xyz):
            raise BagError(f"{self.path}: Imu on {conn.topic} does not decode consistently at fixed offsets "
                           f"(stamp {stamp} vs {ref_t}); please report this bag")
        self.verified += 1


def _dropping_second(append: Callable[[bytes], None]) -> Callable[[bytes, int], None]:
    """list.append for raw bytes, called like the side appenders with (raw, bag time)."""
    def add(raw: bytes, ts: int) -> None:
        append(raw)
    return add


def _dir_storage(p: Path) -> str:
    if any(p.glob("*.mcap")):
        return "mcap"
    return "sqlite3" if any(p.glob("*.db3")) else "unknown"


def describe_error(exc: BaseException) -> str:
    """One line naming the exception, for messages that end in a user-facing error."""
    text = " ".join(str(exc).split()) or "no detail"
    return f"{type(exc).__name__}: {text[:200]}"

