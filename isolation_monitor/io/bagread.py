"""Streaming reader for rosbag2 recordings of a facility's accelerometers (MCAP or sqlite3).

A bag is a rosbag2 directory, a single `.mcap` / `.db3` file, or a directory of such (the closed segments that
`isolation-monitor record` writes). Messages are read raw and `sensor_msgs/Imu` is decoded with numpy at fixed
CDR offsets, checked against full deserialisation, so reading costs little more than rosbags' own iteration.
Memory stays bounded: data come out in chunks of at most `chunk_messages` messages. The facility's floor sensors
are read too when the bag has their topics (optional: the block sensors alone define the identification); their
chunks are numbered after the block sensors', in the order of `facility.all_sensors`.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import json
import operator
import sqlite3
import struct
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import Stores, get_typestore

from ..core.errors import DataError
from ..core.model.facility import Facility
from ..core.oma.align import SensorChunk
from ..topics import SIM_TRUTH_TOPIC
from .imu_cdr import ImuLayout

IMU_TYPE = "sensor_msgs/msg/Imu"
_FIRST, _THIRD = operator.itemgetter(0), operator.itemgetter(2)
BAG_SUFFIXES = (".mcap", ".db3")
# What rosbags and its storage back-ends raise on damaged files (OverflowError: garbage inside an MCAP chunk).
DAMAGE_ERRORS = (ReaderError, AnyReaderError, OverflowError, struct.error, sqlite3.DatabaseError, EOFError,
                 KeyError, IndexError, UnicodeDecodeError, AssertionError)


class BagError(DataError):
    """A bag cannot be read as a recording of the facility (missing, damaged, wrong topics or types)."""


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
        self.connections: dict[int, list[Connection]] = {}  # sensor index (all_sensors) -> its connections
        self.floor_present: tuple[bool, ...] = ()  # per floor sensor: whether the bag has its topic
        self._sensor_of: dict[int, int] = {}  # id(connection) -> sensor index
        self._probed: tuple[float, int, float] | None = None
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
        n = len(fac.sensors)
        for j, s in enumerate(fac.floor_sensors):
            for c in by_topic.get(s.topic, []):
                if c.msgtype != IMU_TYPE:
                    raise BagError(f"{self.path}: floor topic {s.topic} has type {c.msgtype}, expected {IMU_TYPE}")
            if s.topic in by_topic:
                self.connections[n + j] = by_topic[s.topic]
        self.floor_present = tuple(n + j in self.connections for j in range(len(fac.floor_sensors)))
        self.side_connections = [c for t in self.side_topics for c in by_topic.get(t, [])]
        # By object identity: connection ids repeat across the readers of a folder of segments.
        self._sensor_of = {id(c): i for i, cs in self.connections.items() for c in cs}
        if self.message_count == 0:
            raise BagError(f"{self.path}: bag holds no messages on the facility's sensor topics (empty bag)")

    # --- facts about the recording ------------------------------------------------------------------------------
    @property
    def has_floor(self) -> bool:
        """Whether any floor sensor of the facility was recorded (then chunks carry all_sensors indices)."""
        return any(self.floor_present)

    @property
    def n_sensors(self) -> int:
        """Sensors whose chunks come out: the block sensors, plus all floor sensors if any was recorded."""
        fac = self.facility
        return len(fac.all_sensors) if self.has_floor else len(fac.sensors)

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

    def _probe(self, n_per_sensor: int = 400) -> tuple[float, int, float]:
        """(sample rate Hz, bag time ns and header stamp s of the first message) from one short pass (each pass
        costs a query over the whole table in sqlite3), cached."""
        if self._probed is None:
            try:
                batch = list(itertools.islice(self._raw_messages(), n_per_sensor * len(self.connections)))
            except DAMAGE_ERRORS as exc:
                raise BagError(f"{self.path}: bag is damaged at its start: {describe_error(exc)}") from None
            if not batch:
                raise BagError(f"{self.path}: bag holds no messages on the facility's sensor topics (empty bag)")
            read, verified = self.messages_read, self.verified
            chunks = self._decode_batch(batch)
            self.messages_read, self.verified = read, verified
            self._check_clocks(chunks)
            steps = np.concatenate([np.diff(np.sort(c.stamps)) for c in chunks])
            steps = steps[steps > 0]
            if not steps.size:
                raise BagError(f"{self.path}: too few sensor messages to tell the sample rate")
            rate = float(1.0 / np.median(steps))
            # Stamps as float seconds near 1.7e9 s carry ~0.2 µs of rounding: snap to the integer rate sensors
            # use, or an hour at 200 Hz would drift by a sample on the aligner's grid.
            rate = float(round(rate)) if abs(rate - round(rate)) < 1e-3 * rate else rate
            conn, ts, raw = batch[0]
            self._probed = (rate, int(ts), self._deserialise(conn, raw)[0])
        return self._probed

    def _check_clocks(self, chunks: list[SensorChunk], tolerance_s: float = 60.0) -> None:
        """The sensors' first header stamps must agree (a sensor on another clock would put its samples hours or
        years away on the common grid, and the aligner would fill the gap with NaN rows)."""
        first = {}
        for c in chunks:
            if np.isfinite(c.stamps).any():
                first[c.sensor] = min(first.get(c.sensor, np.inf), float(np.nanmin(c.stamps)))
        if len(first) > 1:
            lo, hi = min(first, key=first.get), max(first, key=first.get)
            if first[hi] - first[lo] > tolerance_s:
                names = [s.name for s in self.facility.all_sensors]
                raise BagError(f"{self.path}: header stamps of {names[hi]} start {first[hi] - first[lo]:.6g} s after "
                               f"those of {names[lo]}: the sensors' clocks are not synchronised")

    def sample_rate(self) -> float:
        """The sensors' sample rate (Hz) from the median step of the first header stamps of each sensor."""
        return self._probe()[0]

    def first_message(self) -> tuple[int, float]:
        """(bag time ns, header stamp s) of the first sensor message: the offset between them places results
        on the input's timeline."""
        return self._probe()[1:]

    def first_on(self, topic: str) -> object | None:
        """The first message on `topic` deserialised (e.g. a latched self-description), or None if absent."""
        conns = [c for c in self.reader.connections if c.topic == topic]
        if not conns:
            return None
        try:
            for conn, _, raw in self.reader.messages(connections=conns):
                return self.reader.deserialize(raw, conn.msgtype)
        except (*DAMAGE_ERRORS, ValueError, TypeError):
            return None
        return None

    def check_describes(self, facility: Facility) -> None:
        """A bag that describes its facility (simulated bags carry /isolation_monitor/sim_truth) must describe this
        one: same name and sensor (and floor sensor) positions within 1 mm. Topic names alone are often generic."""
        msg = self.first_on(SIM_TRUTH_TOPIC)
        if msg is None:
            return
        try:
            doc = json.loads(msg.data)  # type: ignore[attr-defined]
            name = str(doc["facility"])
            positions = {str(s["name"]): np.asarray(s["position"], float)
                         for s in [*doc.get("sensors", []), *(doc.get("floor_sensors") or [])]}
        except (ValueError, KeyError, TypeError):
            return  # not a description this version understands: nothing to compare
        moved = [s.name for s in facility.all_sensors
                 if s.name in positions and not np.allclose(positions[s.name], s.position, atol=1e-3)]
        if name != facility.name or moved:
            detail = f"sensors {', '.join(moved)} at other positions" if name == facility.name else f"facility {name!r}"
            raise BagError(f"{self.path}: facility {facility.name!r} does not match this bag: its {SIM_TRUTH_TOPIC} "
                           f"describes {detail} (wrong --facility?)")

    # --- streaming ------------------------------------------------------------------------------------------------
    def chunks(self) -> Iterator[list[SensorChunk]]:
        """Every sensor message, decoded, in bounded chunks; raises BagError after yielding what came before damage.

        Messages come reader by reader in storage order, not merged by time across readers (the aligner takes any
        order, and skipping rosbags' heap merge is a good part of the speed).
        """
        yield from self._decode_iter(limit=None)

    def _sources(self, side: bool = False) -> list[Iterator[tuple[Connection, int, bytes]]]:
        """One raw-message iterator per storage reader (in bag path order) over the sensor (and side) topics."""
        owners: dict[int, tuple[object, list[Connection]]] = {}
        wanted = {id(c) for c in [*self._all_connections(), *(self.side_connections if side else ())]}
        for c in self.reader.connections:
            if id(c) in wanted:
                owners.setdefault(id(c.owner), (c.owner, []))[1].append(c)
        return [owner.messages(connections=conns) for owner, conns in owners.values()]  # type: ignore[attr-defined]

    def _raw_messages(self, side: bool = False) -> Iterator[tuple[Connection, int, bytes]]:
        """(connection, bag time ns, raw CDR) of the sensor (and side) topics, straight from each storage reader."""
        sources = self._sources(side)
        try:
            yield from itertools.chain.from_iterable(sources)
        finally:
            for source in sources:
                source.close()  # type: ignore[attr-defined]

    def _decode_iter(self, limit: int | None) -> Iterator[list[SensorChunk]]:
        size = self.chunk_messages if limit is None else min(limit, self.chunk_messages)
        side = bool(self.side_connections) and limit is None
        total = 0
        failure: BaseException | None = None
        sources = self._sources(side)
        messages = itertools.chain.from_iterable(sources)
        try:
            while limit is None or total < limit:
                batch: list[tuple[Connection, int, bytes]] = []
                # The batch's tuples hold no cycles; with the collector on, tens of thousands of live tuples
                # trigger full collections that cost a third of rosbags' own iteration time.
                collecting = gc.isenabled()
                gc.disable()
                try:
                    batch.extend(itertools.islice(messages, size))  # C speed; keeps what came before damage
                except DAMAGE_ERRORS as exc:
                    failure = exc
                finally:
                    if collecting:
                        gc.enable()
                if batch:
                    yield self._decode_batch(batch)
                total += len(batch)
                if failure is not None or len(batch) < size:
                    break
        finally:
            for source in sources:
                source.close()  # type: ignore[attr-defined]
        if failure is not None:
            raise BagError(f"{self.path}: bag is damaged after {self.messages_read} good messages: "
                           f"{describe_error(failure)}") from None

    def _decode_batch(self, batch: list[tuple[Connection, int, bytes]]) -> list[SensorChunk]:
        """Decode a batch of raw messages of any of the topics: whole blocks at fixed offsets, with no Python step
        per message (grouping message by message cost as much as rosbags' own iteration)."""
        n = len(batch)
        cids = np.fromiter(map(id, map(_FIRST, batch)), np.int64, n)
        raws = list(map(_THIRD, batch))
        is_sensor = np.isin(cids, np.array(list(self._sensor_of), np.int64))
        if not is_sensor.all():
            side = {id(c): c for c in self.side_connections}
            for i in np.flatnonzero(~is_sensor).tolist():
                self._side_message(side[int(cids[i])], batch[i][1], raws[i])
        lengths = np.fromiter(map(len, raws), np.int64, n)
        stamps = np.full(n, np.nan)
        xyz = np.full((n, 3), np.nan)
        done = np.zeros(n, bool)
        for length in np.unique(lengths[is_sensor]).tolist():
            idx = np.flatnonzero((lengths == length) & is_sensor)
            layout = ImuLayout.of(raws[int(idx[0])])
            if layout is None:
                continue
            group = raws if idx.size == n else [raws[i] for i in idx.tolist()]
            block = np.frombuffer(b"".join(group), np.uint8).reshape(idx.size, length)
            same = (np.ascontiguousarray(block[:, 12:16]).view("<u4")[:, 0] == layout.frame_len) \
                & (block[:, 1] == 1)
            s, a = layout.decode(block)
            ok = idx[same]
            stamps[ok], xyz[ok], done[ok] = s[same], a[same], True
        for i in np.flatnonzero(is_sensor & ~done).tolist():
            stamps[i], xyz[i] = self._deserialise(batch[i][0], raws[i])
        out = []
        for cid, sensor in self._sensor_of.items():
            mask = cids == cid
            if not mask.any():
                continue
            first = int(np.argmax(mask))
            if done[first]:
                self._verify(batch[first][0], raws[first], stamps[first], xyz[first])
            out.append(SensorChunk(sensor, stamps[mask], xyz[mask]))
        self.messages_read += int(is_sensor.sum())
        return out

    def _side_message(self, conn: Connection, ts: int, raw: bytes) -> None:
        try:
            msg = self.reader.deserialize(raw, conn.msgtype)
        except (*DAMAGE_ERRORS, ValueError, TypeError):
            return  # a damaged side message (shaker state) is not worth stopping the analysis for
        self.side_messages.append((conn.topic, ts, msg))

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


def _dir_storage(p: Path) -> str:
    if any(p.glob("*.mcap")):
        return "mcap"
    return "sqlite3" if any(p.glob("*.db3")) else "unknown"


def describe_error(exc: BaseException) -> str:
    """One line naming the exception, for messages that end in a user-facing error."""
    text = " ".join(str(exc).split()) or "no detail"
    return f"{type(exc).__name__}: {text[:200]}"

