"""`ImuBag`: a rosbag2 recording of a facility's accelerometers (MCAP or sqlite3) streamed as decoded sensor chunks.

A bag is a rosbag2 directory, a single `.mcap` / `.db3` file, or a directory of such (the closed segments that
`isolation-monitor record` writes). This module is the front end: opening and checking topics and types, the
recording's facts on its header stamps (rate, span, clocks), streaming and the reading's tallies. Reading itself:
indexed MCAP files chunk by chunk in bulk (`mcap_bulk`: one read and one numpy pass per chunk), other storage
message by message through rosbags (`bagstorage`: opening, damage, skipped chunks); `sensor_msgs/Imu` is decoded at
fixed CDR offsets (`imu_cdr`), checked against full deserialisation; the frame_id rule is `imu_frames`'.
Memory stays bounded: data come out in chunks of at most `chunk_messages` messages. The facility's floor sensors
are read too when the bag has their topics (optional: the block sensors alone define the identification); their
chunks are numbered after the block sensors', in the order of `facility.all_sensors`.

Damage never costs more than it must: a truncated MCAP file is read up to its cut (`bagrepair`), a chunk that
cannot be decompressed is skipped and reading goes on after it, and every length and duration is taken from the
header stamps (the data's own clock), not from the bag's receive times. What was lost is said in one line at the
end (`BagError` after the last chunk); what is merely odd (a NaN sample, an unexpected frame_id) in `notes()`.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import json
import operator
import os
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection

from ..core.errors import DataError
from ..core.model.facility import Facility
from ..core.oma.align import SensorChunk
from ..core.timebase import CLOCK_TOLERANCE_S, clock_outliers
from ..topics import SIM_TRUTH_TOPIC, absolute
from . import bagrepair, mcap_bulk
from .bagstorage import (
    DAMAGE_ERRORS,
    SkippedChunk,
    describe_error,
    dir_storage,
    is_damage,
    open_reader,
    skip_damaged_chunk,
)
from .imu_cdr import ImuLayout
from .imu_frames import frame_ids, frame_notes

__all__ = ["BAG_SUFFIXES", "DAMAGE_ERRORS", "IMU_TYPE", "BagError", "ImuBag", "SkippedChunk", "bag_paths",
           "describe_error"]

IMU_TYPE = "sensor_msgs/msg/Imu"
_FIRST, _THIRD = operator.itemgetter(0), operator.itemgetter(2)
BAG_SUFFIXES = (".mcap", ".db3")
TAIL_MESSAGES = 4000  # messages read at the end of a recording for its last header stamps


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

    `path`: a bag or a folder of segments (`bag_paths`), or a list of bags read as one recording. Use as a context
    manager. `chunks()` yields lists of `SensorChunk`; on damage it first yields what was read, then raises
    `BagError`.
    """

    def __init__(self, path: str | Path | Sequence[str | Path], facility: Facility, *,
                 chunk_messages: int = 40_000, side_topics: Sequence[str] = ()) -> None:
        parts = None if isinstance(path, (str, Path)) else [Path(p) for p in path]
        if parts is not None and not parts:
            raise BagError("no bag given")
        # A list of bags is read as one recording (bags that continue each other); messages name their folder.
        self.path = Path(path) if parts is None else Path(os.path.commonpath(parts)) if len(parts) > 1 else parts[0]
        self.side_topics = tuple(side_topics)
        self.side_connections: list[Connection] = []
        # (topic, bag time ns, message) of the side topics read so far; the consumer drains it after each chunk.
        self.side_messages: list[tuple[str, int, object]] = []
        self.facility = facility
        self.chunk_messages = int(chunk_messages)
        self.paths = bag_paths(self.path) if parts is None else [q for p in parts for q in bag_paths(p)]
        self._reader: AnyReader | None = None
        self.connections: dict[int, list[Connection]] = {}  # sensor index (all_sensors) -> its connections
        self.floor_present: tuple[bool, ...] = ()  # per floor sensor: whether the bag has its topic
        self._sensor_of: dict[int, int] = {}  # id(connection) -> sensor index
        self._probed: tuple[float, int, float] | None = None
        self.messages_read = 0
        self.verified = 0  # messages checked against full deserialisation
        self.clock_notes: list[str] = []  # sensors whose header stamps are on another clock than the others'
        self._off_clock: set[int] = set()
        self.salvaged: list[bagrepair.Salvage] = []  # truncated MCAP files read up to their cut
        self._salvage_dir: Path | None = None
        self.skipped: list[SkippedChunk] = []  # damaged stretches skipped while streaming
        self.stopped: str | None = None  # why streaming ended early (damage with nothing to resume after)
        self.nonfinite = Counter[int]()  # sensor index -> messages whose acceleration is NaN or infinite
        self.frames: dict[int, Counter[str]] = {}  # sensor index -> frame_id -> messages
        self._stamp_range = [np.inf, -np.inf]  # header stamps streamed so far (s)
        self._span: tuple[float, float] | None = None
        self._first_stamp = np.nan
        self._probe_error: str | None = None
        self._open_notes: list[str] = []  # parts opened another way than asked (a bag file without its metadata)
        self._bulk_conns: list[Connection] = []  # connections of the bulk chunk readers, by their number
        self._bulk_sensor = np.zeros(0, np.int64)  # per bulk connection number: sensor index, -1 for a side topic
        self._bulk_cid = np.zeros(0, np.int64)  # per bulk connection number: id() of the connection

    # --- opening and checks -------------------------------------------------------------------------------------
    def __enter__(self) -> ImuBag:
        try:
            reader = open_reader(self.paths)
        except DAMAGE_ERRORS as exc:
            reader = self._open_salvaged(exc)
        except FileNotFoundError as exc:
            raise BagError(f"{self.path}: cannot open bag: {exc}") from None
        self._reader = reader
        try:
            self._match_topics()
        except BaseException:
            self.close()
            raise
        return self

    def _open_salvaged(self, error: BaseException) -> AnyReader:
        """Open the bag part by part: a bag directory whose metadata.yaml cannot be used is read from its storage
        file, a truncated MCAP file from its readable part (`bagrepair`); the original error as one line if a part
        is damaged otherwise."""
        refused = BagError(f"{self.path}: cannot open bag: {describe_error(error)}")
        paths = []
        for p in self.paths:
            try:
                open_reader([p]).close()
                paths.append(p)
                continue
            except DAMAGE_ERRORS as exc:
                why = exc
            except FileNotFoundError:
                raise refused from None
            files = [p] if p.is_file() else sorted(c for c in p.iterdir() if c.suffix in BAG_SUFFIXES)
            if len(files) != 1:
                raise refused from None
            if p.is_dir():
                try:
                    open_reader(files).close()
                    self._open_notes.append(f"{p.name}/metadata.yaml cannot be used ({describe_error(why)}): read "
                                            f"{files[0].name} directly")
                    paths.append(files[0])
                    continue
                except DAMAGE_ERRORS:
                    pass
            if files[0].suffix != ".mcap":
                raise refused from None
            paths.append(self._salvage(files[0], error))
        try:
            return open_reader(paths)
        except DAMAGE_ERRORS as exc:
            self.close()
            raise BagError(f"{self.path}: cannot open bag: {describe_error(error)}; its readable part is damaged "
                           f"too: {describe_error(exc)}") from None

    def _salvage(self, file: Path, error: BaseException) -> Path:
        """The readable part of a truncated MCAP file, copied into a temporary folder removed on close."""
        if self._salvage_dir is None:
            self._salvage_dir = Path(tempfile.mkdtemp(prefix="isolation_monitor-salvage-"))
        folder = self._salvage_dir / str(len(self.salvaged))
        folder.mkdir()
        try:
            found = bagrepair.salvage_mcap(file, folder)
        except OSError as exc:
            self.close()
            raise BagError(f"{self.path}: cannot open bag ({describe_error(error)}) nor copy its readable part: "
                           f"{exc.strerror or exc}") from None
        if found is None:
            self.close()
            raise BagError(f"{self.path}: cannot open bag: {describe_error(error)}") from None
        self.salvaged.append(found)
        return found.path

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._reader is not None:
            with contextlib.suppress(DAMAGE_ERRORS):
                self._reader.close()
            self._reader = None
        bagrepair.remove(self._salvage_dir)
        self._salvage_dir = None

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
        wanted = {absolute(s.topic): i for i, s in enumerate(fac.sensors)}  # bags store absolute names
        missing = [f"{absolute(s.topic)} ({s.name})" for s in fac.sensors if absolute(s.topic) not in by_topic]
        if missing and self.salvaged and not by_topic:  # the cut came before the first chunk was complete
            raise BagError(f"{self.path}: {self._salvage_text()}: no complete message before the cut")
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
            for c in by_topic.get(absolute(s.topic), []):
                if c.msgtype != IMU_TYPE:
                    raise BagError(f"{self.path}: floor topic {absolute(s.topic)} has type {c.msgtype}, "
                                   f"expected {IMU_TYPE}")
            if absolute(s.topic) in by_topic:
                self.connections[n + j] = by_topic[absolute(s.topic)]
        self.floor_present = tuple(n + j in self.connections for j in range(len(fac.floor_sensors)))
        self.side_connections = [c for t in self.side_topics for c in by_topic.get(absolute(t), [])]
        # By object identity: connection ids repeat across the readers of a folder of segments.
        self._sensor_of = {id(c): i for i, cs in self.connections.items() for c in cs}
        if self.message_count == 0:
            if self.salvaged:
                raise BagError(f"{self.path}: {self._salvage_text()}: no complete sensor message before the cut")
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

    def silent_sensors(self) -> list[str]:
        """Block sensors whose topic is in the bag without a single message (a recorder subscribed to it, the
        sensor never published), by the bag's own counts."""
        return [s.name for i, s in enumerate(self.facility.sensors)
                if not sum(c.msgcount for c in self.connections.get(i, []))]

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        return int(self.reader.end_time)

    @property
    def duration_s(self) -> float:
        """The time the recording covers on the data's own clock: from the first to the last header stamp, plus
        one sample period (a recording played back faster than real time and recorded again covers its stamps'
        span, not its receive times')."""
        first, last = self.stamp_span()
        return max(0.0, last - first + 1.0 / self.sample_rate())

    def stamp_span(self) -> tuple[float, float]:
        """(first, last) header stamp (s): exact once streamed; before, from the first messages and the last ones
        (by bag time) of the recording."""
        if self._span is None:
            self._probe()
            first = self._first_stamp
            self._span = (first, max(first, self._last_stamp()))
        lo, hi = self._stamp_range
        return (min(lo, self._span[0]), max(hi, self._span[1]))

    def _last_stamp(self) -> float:
        """The latest header stamp among the last sensor messages by bag time (-inf if they cannot be read)."""
        conns = self._all_connections()
        window = 10_000_000  # 10 ms of bag time, widened until it holds a few messages
        batch: list = []
        while True:
            start = max(self.start_ns, self.end_ns - window)
            try:
                batch = list(itertools.islice(self.reader.messages(connections=conns, start=start), TAIL_MESSAGES))
            except Exception as exc:  # a damaged end is met again while streaming, and reported there
                if is_damage(exc):
                    return -np.inf
                raise
            if len(batch) >= 8 or start == self.start_ns:
                break
            window *= 8
        # per sensor on the common clock its latest stamp, then the median over sensors: one wild stamp or a sensor
        # on another clock does not stretch the recording to years
        latest: dict[int, float] = {}
        for c, _, raw in batch[-64:]:
            sensor, t = self._sensor_of.get(id(c)), self._deserialise(c, raw)[0]
            if sensor is not None and sensor not in self._off_clock and np.isfinite(t):
                latest[sensor] = max(latest.get(sensor, -np.inf), t)
        return float(np.median(list(latest.values()))) if latest else -np.inf

    def _salvage_text(self) -> str:
        cut = [sv for sv in self.salvaged if not sv.data_complete] or self.salvaged
        return "; ".join(f"{sv.source.name} is cut short (no MCAP footer): its records are complete up to byte "
                         f"{sv.kept_bytes:,} of {sv.size_bytes:,}" for sv in cut)

    def lost(self) -> str:
        """One line on what could not be read (empty if nothing): a truncated file's rest, skipped chunks, a
        damaged end. Complete only once `chunks()` has run to its end."""
        parts = []
        if any(not sv.data_complete for sv in self.salvaged):
            lo, hi = self._stamp_range
            where = (f", header stamps up to {hi:.3f} s, {hi - lo:.1f} s after the first" if hi >= lo else "")
            parts.append(f"{self._salvage_text()}: the part before the cut was read ({self.messages_read} "
                         f"messages{where}); the rest is lost")
        if self.skipped:
            first = min(k.start_ns for k in self.skipped) - self.start_ns
            last = max(k.end_ns for k in self.skipped) - self.start_ns
            parts.append(f"{len(self.skipped)} damaged chunk(s) skipped, {sum(k.messages for k in self.skipped)} "
                         f"messages lost between {first * 1e-9:.1f} and {last * 1e-9:.1f} s of bag time "
                         f"({self.skipped[0].error}); the rest was read")
        if self.stopped:
            parts.append(self.stopped)
        return "; ".join(parts)

    def notes(self) -> list[str]:
        """One line per oddity met while reading that lost nothing: a summary rebuilt by scanning, samples that
        are not finite (they count as missing), frame_ids that contradict the facility (see docs/bags.md)."""
        out = [*self._open_notes, *self.clock_notes]
        out += [f"{sv.source.name}: summary section missing (cut at byte {sv.kept_bytes:,} of {sv.size_bytes:,}), "
               f"all its messages were read by scanning its records" for sv in self.salvaged if sv.data_complete]
        sensors = self.facility.all_sensors
        for i, k in sorted(self.nonfinite.items()):
            out.append(f"{sensors[i].name}: {k} message(s) with a NaN or infinite acceleration, counted as missing "
                       f"samples")
        for i, seen in sorted(self.frames.items()):
            out += frame_notes(sensors, i, seen)
        if silent := self.silent_sensors():
            out.append(f"{', '.join(silent)}: no message in the recording (silent sensor(s)); identified from the "
                       f"others")
        return out

    @property
    def storage(self) -> str:
        kinds = {("mcap" if p.suffix == ".mcap" else "sqlite3" if p.suffix == ".db3" else dir_storage(p))
                 for p in self.paths}
        return "+".join(sorted(kinds))

    def _all_connections(self) -> list[Connection]:
        return [c for cs in self.connections.values() for c in cs]

    def _probe(self, n_per_sensor: int = 400) -> tuple[float, int, float]:
        """(sample rate Hz, bag time ns and header stamp s of the first message) from one short pass (each pass
        costs a query over the whole table in sqlite3), cached."""
        if self._probed is None:
            batches = self._batches(n_per_sensor * len(self.connections), side=False, record=False)
            try:
                batch = next(batches, [])
            finally:
                batches.close()
            if not batch:
                why = f": bag is damaged at its start: {self._probe_error}" if self._probe_error else " (empty bag)"
                raise BagError(f"{self.path}: no readable message on the facility's sensor topics{why}")
            chunks = self._decode_batch(batch, count=False)
            off = self._check_clocks(chunks)
            steps = np.concatenate([np.diff(np.sort(c.stamps)) for c in chunks])
            steps = steps[steps > 0]
            if not steps.size:
                raise BagError(f"{self.path}: too few sensor messages to tell the sample rate")
            rate = float(1.0 / np.median(steps))
            # Stamps as float seconds near 1.7e9 s carry ~0.2 µs of rounding: snap to the integer rate sensors
            # use, or an hour at 200 Hz would drift by a sample on the aligner's grid.
            rate = float(round(rate)) if abs(rate - round(rate)) < 1e-3 * rate else rate
            # the recording's timeline from a sensor on the common clock (not one whose clock is off)
            conn, ts, raw = next((m for m in batch if self._sensor_of.get(id(m[0])) not in off), batch[0])
            self._probed = (rate, int(ts), self._deserialise(conn, raw)[0])
            self._off_clock = off
            self._first_stamp = min((float(np.nanmin(c.stamps)) for c in chunks
                                     if np.isfinite(c.stamps).any() and c.sensor not in off), default=np.nan)
        return self._probed

    def _check_clocks(self, chunks: list[SensorChunk], tolerance_s: float = CLOCK_TOLERANCE_S) -> set[int]:
        """The sensors whose first header stamps lie more than `tolerance_s` away from those of most others: their
        clock is off (a sensor stamping Unix time among sensors stamping time since boot). They are noted in
        `clock_notes`, not refused: the stream's time rule sets their samples apart and counts them (docs/DESIGN.md),
        and the others are analysed."""
        first = {}
        for c in chunks:
            if np.isfinite(c.stamps).any():
                first[c.sensor] = min(first.get(c.sensor, np.inf), float(np.nanmin(c.stamps)))
        off, anchor = clock_outliers(first, tolerance_s)  # the time rule (core/timebase.py)
        names = [s.name for s in self.facility.all_sensors]
        self.clock_notes = [f"header stamps of {names[s]} start {first[s] - anchor:+.6g} s from those of the other "
                            f"sensors: its clock is not synchronised; its samples are set apart (counted as "
                            f"'stamp jump')" for s in sorted(off)]
        return off

    def sample_rate(self) -> float:
        """The sensors' sample rate (Hz) from the median step of the first header stamps of each sensor."""
        return self._probe()[0]

    def first_message(self) -> tuple[int, float]:
        """(bag time ns, header stamp s) of the first sensor message: the offset between them places results
        on the input's timeline."""
        return self._probe()[1:]

    def first_on(self, topic: str) -> object | None:
        """The first message on `topic` deserialised (e.g. a latched self-description), or None if absent."""
        conns = [c for c in self.reader.connections if c.topic == absolute(topic)]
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
        """Every sensor message, decoded, in bounded chunks; after the last one, a `BagError` saying what was lost
        if anything was (a truncated file's rest, skipped chunks, an unreadable end).

        Messages come reader by reader in storage order, not merged by time across readers (the aligner takes any
        order, and skipping rosbags' heap merge is a good part of the speed).
        """
        yield from self.read(0)
        lost = self.lost()
        if lost:
            raise BagError(f"{self.path}: {lost}")

    def read(self, first: int = 0, counted: range | None = None) -> Iterator[list[SensorChunk]]:
        """The decoded chunks from chunk number `first` on (each of `chunk_messages` messages, sensor and side
        topics, numbered as `chunks()` yields them from the start); only those numbered in `counted` (None: all)
        add to the reading's tallies and side messages. An indexed MCAP recording starts there directly
        (`seekable`); another is read from its start. What a worker reading its part of a recording calls; lost()
        says afterwards what its counted chunks could not read."""
        side = bool(self.side_connections)
        readers = self._bulk_readers(side)
        if readers is None:
            for i, batch in enumerate(self._batches(self.chunk_messages, side=side, record=True)):
                if i >= first:
                    yield self._decode_batch(batch, count=counted is None or i in counted)
            return
        try:
            for i, parts in enumerate(self._bulk_batches(readers, first, counted), start=first):
                yield self._decode_parts(parts, count=counted is None or i in counted)
        finally:
            for r in readers:
                r.close()

    def tallies(self) -> dict[str, object]:
        """What reading counted so far (picklable): a worker's part of a recording, added up by the client."""
        return {"messages_read": self.messages_read, "verified": self.verified, "nonfinite": dict(self.nonfinite),
                "frames": {i: dict(c) for i, c in self.frames.items()}, "stamp_range": tuple(self._stamp_range),
                "skipped": list(self.skipped), "stopped": self.stopped}

    def add_tallies(self, t: dict) -> None:
        """Add another reading's `tallies()` of the same recording (another part of it) to this one's."""
        self.messages_read += t.get("messages_read", 0)
        self.verified += t.get("verified", 0)
        self.nonfinite.update(t.get("nonfinite", {}))
        for i, seen in t.get("frames", {}).items():
            self.frames.setdefault(i, Counter()).update(seen)
        lo, hi = t.get("stamp_range", (np.inf, -np.inf))
        self._stamp_range = [min(self._stamp_range[0], lo), max(self._stamp_range[1], hi)]
        self.skipped += t.get("skipped", [])
        self.stopped = self.stopped or t.get("stopped")

    @property
    def seekable(self) -> bool:
        """Whether `read` starts at any chunk number without reading what comes before (indexed MCAP files)."""
        return self._bulk_plan(bool(self.side_connections)) is not None

    @property
    def read_messages(self) -> int:
        """Messages `chunks()` reads (sensor and side topics): `chunk_messages` per chunk number."""
        return self.message_count + sum(c.msgcount for c in self.side_connections)

    def _bulk_plan(self, side: bool) -> list[tuple[object, dict[int, Connection]]] | None:
        """Each storage file with its channels (MCAP channel id -> this reader's connection) when every one is an
        indexed MCAP file read in chunk order (`mcap_bulk.bulk_capable`); else None."""
        owners = self._owners(side)
        if not owners or self.salvaged:
            return None
        files: list[tuple[object, dict[int, Connection]]] = []
        for owner, conns in owners:
            if getattr(owner, "compression_mode", None) == "message":
                return None
            storages = getattr(owner, "storages", None)
            if storages is None:  # a storage file itself, or a reader of one
                storage = getattr(owner, "storage", owner)
                files.append((storage, {c.id: c for c in conns}))
                continue
            for storage in storages:  # a bag directory: its files, their channels matched as rosbags matches them
                files.append((storage, {x.id: c for x in storage.connections for c in conns
                                        if c.topic == x.topic and c.msgtype == x.msgtype and c.ext == x.ext
                                        and (not x.digest or not c.digest or c.digest == x.digest)}))
        return files if all(mcap_bulk.bulk_capable(f) for f, _ in files) else None

    def _bulk_readers(self, side: bool) -> list[mcap_bulk.ChunkReader] | None:
        """One bulk chunk reader per storage file (None when one of them is not an indexed MCAP file read in chunk
        order); the connections of all of them numbered in `_bulk_conns`."""
        files = self._bulk_plan(side)
        if files is None:
            return None
        self._bulk_conns = list({id(c): c for _, m in files for c in m.values()}.values())
        number = {id(c): k for k, c in enumerate(self._bulk_conns)}
        self._bulk_sensor = np.array([self._sensor_of.get(id(c), -1) for c in self._bulk_conns], np.int64)
        self._bulk_cid = np.array([id(c) for c in self._bulk_conns], np.int64)
        return [mcap_bulk.ChunkReader(f, {cid: number[id(c)] for cid, c in m.items()})  # type: ignore[arg-type]
                for f, m in files]

    def _bulk_batches(self, readers: list[mcap_bulk.ChunkReader], first: int, counted: range | None
                      ) -> Iterator[list[mcap_bulk.Block]]:
        """Blocks of exactly `chunk_messages` messages from chunk number `first` on; a chunk that cannot be
        decompressed is skipped (noted in `skipped` when its chunk number is counted), as the message-by-message
        path skips it."""
        def damaged(number: int, reader: mcap_bulk.ChunkReader, chunk: object, exc: Exception) -> None:
            if not is_damage(exc):
                raise exc
            if counted is None or number in counted:
                self.skipped.append(SkippedChunk(Path(str(reader.owner.path)), chunk.message_start_time,  # type: ignore[attr-defined]
                                                 chunk.message_end_time, reader.wanted(chunk),  # type: ignore[attr-defined]
                                                 describe_error(exc)))

        return mcap_bulk.batches(readers, first, self.chunk_messages, damaged)

    def _by_sensor(self, cids: np.ndarray, stamps: np.ndarray, xyz: np.ndarray, done: np.ndarray,
                   message: Callable[[int], tuple[Connection, bytes]]) -> list[SensorChunk]:
        """Decoded rows split into one chunk per sensor; each sensor's first fast-decoded message (`message(k)`:
        its connection and raw bytes) is checked against rosbags' own decoding."""
        out = []
        for cid, sensor in self._sensor_of.items():
            mask = cids == cid
            if not mask.any():
                continue
            first = int(np.argmax(mask))
            if done[first]:
                self._verify(*message(first), stamps[first], xyz[first])
            out.append(SensorChunk(sensor, stamps[mask], xyz[mask]))
        return out

    def _decode_parts(self, parts: list[mcap_bulk.Block], count: bool = True) -> list[SensorChunk]:
        """`_decode_batch` for blocks of bulk-read chunks: the same chunks, decoded over whole blocks."""
        stamps_l, xyz_l, done_l, cid_l = [], [], [], []
        frames: list[tuple[int, int, str]] = []
        names: dict[int, str] = {}
        base = 0
        for b in parts:
            s, a, d, fr, nm = self._decode_block(b, count)
            stamps_l.append(s)
            xyz_l.append(a)
            done_l.append(d)
            cid_l.append(self._bulk_cid[b.conn])
            frames += fr
            names.update({base + i: v for i, v in nm.items()})
            base += len(b)
        stamps = np.concatenate(stamps_l) if stamps_l else np.zeros(0)
        xyz = np.concatenate(xyz_l) if xyz_l else np.zeros((0, 3))
        done = np.concatenate(done_l) if done_l else np.zeros(0, bool)
        cids = np.concatenate(cid_l) if cid_l else np.zeros(0, np.int64)
        edges = np.cumsum([0, *map(len, parts)])

        def message(k: int) -> tuple[Connection, bytes]:
            p = int(np.searchsorted(edges, k, side="right")) - 1
            blk, i = parts[p], k - int(edges[p])
            return self._bulk_conns[int(blk.conn[i])], blk.raw(i)

        out = self._by_sensor(cids, stamps, xyz, done, message)
        if count:
            self.messages_read += int((self._bulk_sensor[np.concatenate([b.conn for b in parts])] >= 0).sum()) \
                if parts else 0
            self._tally(out, cids, frames, names)
        return out

    def _decode_block(self, b: mcap_bulk.Block, count: bool) -> tuple:
        """(stamps, xyz, fast-decoded mask, frame tallies, frame names of the slow ones) of one block; its side
        messages deserialised into `side_messages` when `count`."""
        sensor = self._bulk_sensor[b.conn]
        is_sensor = sensor >= 0
        if count and not is_sensor.all():
            for i in np.flatnonzero(~is_sensor).tolist():
                self._side_message(self._bulk_conns[int(b.conn[i])], int(b.log_ns[i]), b.raw(i))
        stamps, xyz, done, heads = mcap_bulk.decode_imu(b, is_sensor)
        frames: list[tuple[int, int, str]] = []
        if count:
            for head, ok, frame_len in heads:
                frames += frame_ids(head, self._bulk_cid[b.conn[ok]], frame_len, list(self._sensor_of))
        names: dict[int, str] = {}
        for i in np.flatnonzero(is_sensor & ~done).tolist():
            stamps[i], xyz[i], names[i] = self._deserialise(self._bulk_conns[int(b.conn[i])], b.raw(i),
                                                            with_frame=True)
        return stamps, xyz, done, frames, names

    def _owners(self, side: bool) -> list[tuple[object, list[Connection]]]:
        """Each storage reader (in bag path order) with its sensor (and side) connections."""
        owners: dict[int, tuple[object, list[Connection]]] = {}
        wanted = {id(c) for c in [*self._all_connections(), *(self.side_connections if side else ())]}
        for c in self.reader.connections:
            if id(c) in wanted:
                owners.setdefault(id(c.owner), (c.owner, []))[1].append(c)
        return list(owners.values())

    def _batches(self, size: int, *, side: bool, record: bool) -> Iterator[list[tuple[Connection, int, bytes]]]:
        """Raw messages (connection, bag time ns, CDR) in lists of `size`, taken from rosbags at C speed, storage
        reader by storage reader. A damaged chunk is skipped for good (noted in `skipped`) and reading resumes
        after it where the storage has a chunk index (MCAP); elsewhere damage ends that reader (noted in `stopped`
        when `record`, else the reading stops).
        """
        batch: list[tuple[Connection, int, bytes]] = []
        for owner, conns in self._owners(side):
            resume: int | None = None
            last: int | None = None  # bag time of the newest message read from this storage
            while True:
                messages = owner.messages(connections=conns, start=resume)  # type: ignore[attr-defined]
                failure = None
                try:
                    while True:
                        before = len(batch)
                        # The tuples hold no cycles; with the collector on, tens of thousands of live tuples trigger
                        # full collections that cost a third of rosbags' own iteration time.
                        collecting = gc.isenabled()
                        gc.disable()
                        try:
                            batch.extend(itertools.islice(messages, size - len(batch)))  # keeps what came before
                        except Exception as exc:
                            if not is_damage(exc):
                                raise
                            failure = exc
                        finally:
                            if collecting:
                                gc.enable()
                        if len(batch) > before:
                            last = batch[-1][1]
                        if len(batch) == size:
                            yield batch
                            batch = []
                        elif failure is None:
                            break  # this reader is done
                        if failure is not None:
                            break
                finally:
                    messages.close()  # type: ignore[attr-defined]
                if failure is None:
                    break
                skip = skip_damaged_chunk(owner, conns, last)
                if skip is None:
                    text = describe_error(failure)
                    if record:
                        self.stopped = (f"bag is damaged after {self.messages_read + len(batch)} good messages: {text}"
                                        f" (the rest of {Path(getattr(owner, 'path', self.path)).name} is unreadable)")
                    else:
                        self._probe_error = text
                    break
                self.skipped.append(SkippedChunk(Path(getattr(owner, "path", self.path)), skip[0], skip[1], skip[2],
                                                 describe_error(failure)))
                resume = None if last is None else last + 1
            if self._probe_error is not None and not record:
                break
        if batch:
            yield batch

    def _decode_batch(self, batch: list[tuple[Connection, int, bytes]], count: bool = True) -> list[SensorChunk]:
        """Decode a batch of raw messages of any of the topics: whole blocks at fixed offsets, with no Python step
        per message (grouping message by message cost as much as rosbags' own iteration). `count`: add the batch
        to the reading's tallies (messages, non-finite samples, frame ids, stamp range)."""
        n = len(batch)
        cids = np.fromiter(map(id, map(_FIRST, batch)), np.int64, n)
        raws = list(map(_THIRD, batch))
        is_sensor = np.isin(cids, np.array(list(self._sensor_of), np.int64))
        if not is_sensor.all() and count:
            side = {id(c): c for c in self.side_connections}
            for i in np.flatnonzero(~is_sensor).tolist():
                self._side_message(side[int(cids[i])], batch[i][1], raws[i])
        lengths = np.fromiter(map(len, raws), np.int64, n)
        stamps = np.full(n, np.nan)
        xyz = np.full((n, 3), np.nan)
        done = np.zeros(n, bool)
        frames: list[tuple[int, int, str]] = []  # (connection id, messages, frame_id) of the fast-decoded ones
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
            if count:
                frames += frame_ids(block[same], cids[ok], layout.frame_len, list(self._sensor_of))
        names: dict[int, str] = {}
        for i in np.flatnonzero(is_sensor & ~done).tolist():
            stamps[i], xyz[i], names[i] = self._deserialise(batch[i][0], raws[i], with_frame=True)
        out = self._by_sensor(cids, stamps, xyz, done, lambda k: (batch[k][0], raws[k]))
        if count:
            self.messages_read += int(is_sensor.sum())
            self._tally(out, cids, frames, names)
        return out

    def _tally(self, chunks: list[SensorChunk], cids: np.ndarray, frames: list[tuple[int, int, str]],
               names: dict[int, str]) -> None:
        """Add decoded chunks to the reading's counts: non-finite samples, frame ids per sensor, stamp range."""
        for c in chunks:
            bad = int((~np.isfinite(c.xyz)).any(axis=1).sum())
            if bad:
                self.nonfinite[c.sensor] += bad
            finite = c.stamps[np.isfinite(c.stamps)]
            if finite.size:
                self._stamp_range = [min(self._stamp_range[0], float(finite.min())),
                                     max(self._stamp_range[1], float(finite.max()))]
        sensor_of = self._sensor_of
        for cid, k, frame in frames:
            self.frames.setdefault(sensor_of[cid], Counter())[frame] += k
        for i, frame in names.items():
            self.frames.setdefault(sensor_of[int(cids[i])], Counter())[frame] += 1

    def _side_message(self, conn: Connection, ts: int, raw: bytes) -> None:
        try:
            msg = self.reader.deserialize(raw, conn.msgtype)
        except (*DAMAGE_ERRORS, ValueError, TypeError):
            return  # a damaged side message (shaker state) is not worth stopping the analysis for
        self.side_messages.append((conn.topic, ts, msg))

    def _deserialise(self, conn: Connection, raw: bytes, with_frame: bool = False) -> tuple:
        """(stamp s, xyz) of one message by rosbags' deserialisation, and its frame_id `with_frame`."""
        try:
            msg = self.reader.deserialize(raw, conn.msgtype)
        except (*DAMAGE_ERRORS, ValueError, TypeError) as exc:
            raise BagError(f"{self.path}: undecodable {conn.msgtype} message on {conn.topic}: "
                           f"{describe_error(exc)}") from None
        a = msg.linear_acceleration
        out = (msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, np.array([a.x, a.y, a.z]))
        return (*out, msg.header.frame_id) if with_frame else out

    def _verify(self, conn: Connection, raw: bytes, stamp: float, xyz: np.ndarray) -> None:
        """Check one fast-decoded message against rosbags' deserialisation (one per topic per chunk); a NaN sample
        decodes to NaN both ways."""
        ref_t, ref_xyz = self._deserialise(conn, raw)
        if ref_t != stamp or not np.array_equal(ref_xyz, xyz, equal_nan=True):
            raise BagError(f"{self.path}: Imu on {conn.topic} does not decode consistently at fixed offsets "
                           f"(stamp {stamp} vs {ref_t}); please report this bag")
        self.verified += 1
