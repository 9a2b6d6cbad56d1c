"""Streaming reader for rosbag2 recordings of a facility's accelerometers (MCAP or sqlite3).

A bag is a rosbag2 directory, a single `.mcap` / `.db3` file, or a directory of such (the closed segments that
`isolation-monitor record` writes). Messages are read raw and `sensor_msgs/Imu` is decoded with numpy at fixed
CDR offsets, checked against full deserialisation, so reading costs little more than rosbags' own iteration.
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
import sqlite3
import struct
import tempfile
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import Stores, get_typestore

from ..core.errors import DataError
from ..core.model.facility import Facility
from ..core.oma.align import SensorChunk
from ..topics import SIM_TRUTH_TOPIC, absolute
from . import bagrepair
from .imu_cdr import ImuLayout

try:  # what rosbags decompresses MCAP chunks with
    from compression import zstd
except ImportError:  # Python < 3.14
    from backports import zstd

IMU_TYPE = "sensor_msgs/msg/Imu"
_FIRST, _THIRD = operator.itemgetter(0), operator.itemgetter(2)
BAG_SUFFIXES = (".mcap", ".db3")
# What rosbags and its storage back-ends raise on damaged files (OverflowError: garbage inside an MCAP chunk).
DAMAGE_ERRORS = (ReaderError, AnyReaderError, OverflowError, struct.error, sqlite3.DatabaseError, EOFError,
                 KeyError, IndexError, UnicodeDecodeError, AssertionError, zstd.ZstdError)
TAIL_MESSAGES = 4000  # messages read at the end of a recording for its last header stamps


def _is_damage(exc: BaseException) -> bool:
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

    # --- opening and checks -------------------------------------------------------------------------------------
    def __enter__(self) -> ImuBag:
        try:
            reader = _open_reader(self.paths)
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
                _open_reader([p]).close()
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
                    _open_reader(files).close()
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
            return _open_reader(paths)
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
                if _is_damage(exc):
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
            out += _frame_notes(sensors, i, seen)
        if silent := self.silent_sensors():
            out.append(f"{', '.join(silent)}: no message in the recording (silent sensor(s)); identified from the "
                       f"others")
        return out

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

    def _check_clocks(self, chunks: list[SensorChunk], tolerance_s: float = 60.0) -> set[int]:
        """The sensors whose first header stamps lie more than `tolerance_s` away from those of most others: their
        clock is off (a sensor stamping Unix time among sensors stamping time since boot). They are noted in
        `clock_notes`, not refused: the stream's time rule sets their samples apart and counts them (docs/DESIGN.md),
        and the others are analysed."""
        first = {}
        for c in chunks:
            if np.isfinite(c.stamps).any():
                first[c.sensor] = min(first.get(c.sensor, np.inf), float(np.nanmin(c.stamps)))
        if len(first) < 2:
            return set()
        agree = {s: sum(abs(t - u) <= tolerance_s for u in first.values()) for s, t in first.items()}
        best = max(agree.values())
        anchor = min(t for s, t in first.items() if agree[s] == best)  # the earliest stamp most sensors share
        off = {s for s, t in first.items() if abs(t - anchor) > tolerance_s}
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
        side = bool(self.side_connections)
        for batch in self._batches(self.chunk_messages, side=side, record=True):
            yield self._decode_batch(batch)
        lost = self.lost()
        if lost:
            raise BagError(f"{self.path}: {lost}")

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
                            if not _is_damage(exc):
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
                skip = _skip_damaged_chunk(owner, conns, last)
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
                frames += _frame_ids(block[same], cids[ok], layout.frame_len, list(self._sensor_of))
        names: dict[int, str] = {}
        for i in np.flatnonzero(is_sensor & ~done).tolist():
            stamps[i], xyz[i], names[i] = self._deserialise(batch[i][0], raws[i], with_frame=True)
        out = []
        for cid, sensor in self._sensor_of.items():
            mask = cids == cid
            if not mask.any():
                continue
            first = int(np.argmax(mask))
            if done[first]:
                self._verify(batch[first][0], raws[first], stamps[first], xyz[first])
            out.append(SensorChunk(sensor, stamps[mask], xyz[mask]))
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


def _open_reader(paths: Sequence[Path]) -> AnyReader:
    reader = AnyReader(list(paths), default_typestore=get_typestore(Stores.ROS2_JAZZY))
    reader.open()
    return reader


def _skip_damaged_chunk(owner: object, conns: Sequence[Connection], last_ns: int | None) \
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


def _frame_ids(block: np.ndarray, cids: np.ndarray, frame_len: int, candidates: Sequence[int]) \
        -> list[tuple[int, int, str]]:
    """(connection id, messages, frame_id) of an (n, length) block of Imu messages with one frame_id length, whose
    connections are `cids`, among `candidates` (a topic has one frame_id nearly always: one comparison each)."""
    out: list[tuple[int, int, str]] = []
    names = block[:, 16:16 + max(frame_len - 1, 0)]  # the characters, without the closing NUL
    one = bool(cids.size) and bool((cids == cids[0]).all())
    for cid in [int(cids[0])] if one else candidates:
        part = names if one else names[cids == cid]
        if not len(part):
            continue
        if (part == part[0]).all():
            out.append((cid, len(part), part[0].tobytes().decode("utf-8", "replace")))
        else:
            rows, counts = np.unique(part, axis=0, return_counts=True)
            out += [(cid, int(k), r.tobytes().decode("utf-8", "replace")) for r, k in zip(rows, counts, strict=True)]
    return out


def _frame_notes(sensors: Sequence, i: int, seen: Counter[str]) -> list[str]:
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


def _dir_storage(p: Path) -> str:
    if any(p.glob("*.mcap")):
        return "mcap"
    return "sqlite3" if any(p.glob("*.db3")) else "unknown"


def describe_error(exc: BaseException) -> str:
    """One line naming the exception, for messages that end in a user-facing error."""
    text = " ".join(str(exc).split()) or "no detail"
    return f"{type(exc).__name__}: {text[:200]}"

