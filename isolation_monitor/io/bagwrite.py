"""Writing simulated accelerometer data as a rosbag2 recording (MCAP by default, sqlite3 on request).

One `sensor_msgs/msg/Imu` connection per sensor on the facility's topics (block sensors, then floor sensors),
`header.frame_id` = sensor name,
`header.stamp` = sample time, covariances per REP-145 (no orientation or rate data: element 0 = −1; linear
acceleration: the sensor noise variance on the diagonal). The ground truth (modes after faults), the fault list
and the settings go as one JSON `std_msgs/msg/String` on /isolation_monitor/sim_truth (latched QoS) and into a
JSON sidecar next to the bag. Messages are encoded with numpy at fixed CDR offsets and written as the simulator
produces them, so memory stays bounded whatever the duration.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from ..core.errors import ConfigError
from ..core.model.facility import Facility
from ..core.sim.faults import fault_to_dict
from ..core.sim.simulate import SimChunk, Simulator
from ..topics import SHAKER_PHASE_TOPIC, SHAKER_RUNNING_TOPIC, SIM_TRUTH_TOPIC, absolute
from .bagqos import offered_qos
from .imu_cdr import ImuEncoder

TRUTH_TOPIC = absolute(SIM_TRUTH_TOPIC)  # as bags store it
IMU_TYPE = "sensor_msgs/msg/Imu"
STRING_TYPE = "std_msgs/msg/String"
BOOL_TYPE = "std_msgs/msg/Bool"
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
DEFAULT_START_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: fixed, so reruns give the same stamps


FILE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


def sidecar_path(bag: str | Path) -> Path:
    """Where the JSON sidecar of a bag goes, beside it: `x.truth.json` for `x.mcap`/`x.db3` or a directory `x`."""
    p = Path(bag)
    stem = p.stem if p.suffix in FILE_SUFFIXES else p.name
    return p.with_name(stem + ".truth.json")


def _to_ns(t: np.ndarray, start_ns: int) -> np.ndarray:
    return start_ns + np.round(np.asarray(t, float) * 1e9).astype(np.int64)


def _is_bag(path: Path) -> bool:
    if path.is_file():
        return path.suffix in (".mcap", ".db3")
    return path.is_dir() and ((path / "metadata.yaml").is_file()
                              or any(c.suffix in (".mcap", ".db3") for c in path.iterdir()))


def prepare_output(path: str | Path, force: bool) -> Path:
    """Check the output path: refuse to overwrite unless `force`, and then only a bag (never another folder)."""
    p = Path(path)
    side = sidecar_path(p)
    if p.exists() or side.exists():
        if not force:
            raise ConfigError(f"{p} exists already; use --force to overwrite it")
        if p.exists() and not _is_bag(p):
            raise ConfigError(f"{p} exists and is not a rosbag2 bag; refusing to delete it even with --force")
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
        side.unlink(missing_ok=True)
    if not p.parent.is_dir():
        raise ConfigError(f"output folder {p.parent} does not exist")
    return p


def truth_document(sim: Simulator, duration_s: float, start_ns: int, extra: dict | None = None) -> dict:
    """Everything that describes a simulated recording: truth modes (after faults), nominal modes, faults,
    settings."""
    fac = sim.model.facility
    ex = sim.excitation

    def modes(model) -> list[dict]:
        return [m.to_dict() for m in model.damped_modes()]

    def plain(obj) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in obj.__dict__.items()}

    doc = {
        "format": "isolation_monitor sim_truth 1",
        "facility": fac.name,
        "facility_file": Path(fac.source).name,  # the name only: no local paths in a shared bag
        "sensors": [{"name": s.name, "topic": s.topic, "position": s.position.tolist()} for s in fac.sensors],
        "floor_sensors": [{"name": s.name, "topic": s.topic, "position": s.position.tolist()}
                          for s in fac.floor_sensors],
        "foundation": None if fac.foundation is None else plain(fac.foundation),
        "fs_hz": sim.fs,
        "duration_s": duration_s,
        "start_time_ns": start_ns,
        "internal_fs_hz": sim.fs_internal,
        "settle_s": sim.settle_s,
        "seed": sim.seed,
        "excitation": {"ground": plain(ex.ground), "ambient": plain(ex.ambient), "shaker": plain(ex.shaker)},
        "noise": plain(sim.noise),
        "faults": [fault_to_dict(f) for f in sim.faults],
        "fault_specs": [f.spec for f in sim.faults],
        "truth_modes": modes(sim.model),
        "nominal_modes": modes(sim.nominal_model),
    }
    if extra:
        doc.update(extra)
    return json.loads(json.dumps(doc, default=_json_default))


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


class _McapBatch:
    """Writes a run of Imu messages into rosbags' MCAP storage in one go, producing exactly the bytes its
    per-message `write` would (tested), at a tenth of the cost. It touches the storage's internals, so `attach`
    checks they are what this code expects and otherwise returns None (the writer then goes message by message).
    """

    HEADER = np.dtype([("op", "u1"), ("len", "<u8"), ("cid", "<u2"), ("seq", "<u4"), ("log", "<u8"),
                       ("pub", "<u8")])  # an MCAP Message record before its data, packed (31 bytes)
    CHUNK_LIMIT = 2**20  # rosbags closes a chunk once it holds more than this

    def __init__(self, writer: Writer, connections: Sequence, sizes: Sequence[int]) -> None:
        self.writer = writer
        self.storage = writer.storage
        self.conn_ids = np.array([c.id for c in connections])
        self.sizes = np.asarray(sizes)

    @classmethod
    def attach(cls, writer: Writer, connections: Sequence, sizes: Sequence[int]) -> _McapBatch | None:
        try:
            from rosbags.rosbag2.storage_mcap import McapWriter
        except ImportError:
            return None
        st = writer.storage
        expected = ("chunk", "close_chunk", "channel_stats", "message_start_time", "message_end_time")
        if (type(st) is not McapWriter or writer.compression_mode == CompressionMode.MESSAGE
                or not all(hasattr(st, a) for a in expected)
                or not all(hasattr(st.chunk, a) for a in ("bio", "msgs", "message_start_time", "message_end_time"))
                or not all(hasattr(writer, a) for a in ("counts", "min_timestamp", "max_timestamp"))
                or cls.HEADER.itemsize != 31):
            return None
        return cls(writer, connections, sizes)

    def _records(self, head: np.ndarray, who: np.ndarray, idx: np.ndarray, bufs: Sequence[memoryview]) -> bytes:
        """Message records back to back: header, then that message's CDR bytes."""
        sizes = self.sizes[who]
        if sizes.min() == sizes.max():  # the usual case (sensor names of one length): one 2-D array
            size = int(sizes[0])
            rec = np.empty((head.size, 31 + size), np.uint8)
            rec[:, :31] = head.view(np.uint8).reshape(-1, 31)
            for s in np.unique(who).tolist():
                sel = who == s
                rec[sel, 31:] = np.frombuffer(bufs[s], np.uint8).reshape(-1, size)[idx[sel]]
            return rec.tobytes()
        hb = memoryview(head.tobytes())
        pieces = []
        for k, (s, m) in enumerate(zip(who.tolist(), idx.tolist(), strict=True)):
            size = int(self.sizes[s])
            pieces.append(hb[31 * k:31 * (k + 1)])
            pieces.append(bufs[s][m * size:(m + 1) * size])
        return b"".join(pieces)

    def write(self, ts: np.ndarray, who: np.ndarray, idx: np.ndarray, bufs: Sequence[memoryview]) -> None:
        """Messages ts[k] (ns) of sensor who[k], bytes idx[k] of bufs[who[k]], in this order."""
        st, wr = self.storage, self.writer
        n = ts.size
        sizes = self.sizes[who]
        cids = self.conn_ids[who]
        head = np.zeros(n, self.HEADER)
        head["op"] = 0x05
        head["len"] = 22 + sizes
        head["cid"] = cids
        head["log"] = ts
        head["pub"] = ts
        rec = 31 + sizes
        i = 0
        while i < n:
            base = st.chunk.bio.tell()
            ends = base + np.cumsum(rec[i:])
            over = np.flatnonzero(ends > self.CHUNK_LIMIT)
            j = i + (int(over[0]) + 1 if over.size else n - i)
            starts = (ends[:j - i] - rec[i:j]).tolist()
            st.chunk.bio.write(self._records(head[i:j], who[i:j], idx[i:j], bufs))
            seg_ts, seg_c = ts[i:j], cids[i:j]
            uniq, first = np.unique(seg_c, return_index=True)
            for cid in uniq[np.argsort(first)].tolist():  # the index keeps first-seen order, as rosbags does
                sel = np.flatnonzero(seg_c == cid)
                st.chunk.msgs[cid].extend(zip(seg_ts[sel].tolist(), [starts[q] for q in sel.tolist()],
                                              strict=True))
                st.channel_stats[cid] += sel.size
                wr.counts[cid] += sel.size
            lo, hi = int(seg_ts.min()), int(seg_ts.max())
            st.chunk.message_start_time = min(st.chunk.message_start_time, lo)
            st.chunk.message_end_time = max(st.chunk.message_end_time, hi)
            st.message_start_time = min(st.message_start_time, lo)
            st.message_end_time = max(st.message_end_time, hi)
            wr.min_timestamp = min(wr.min_timestamp, lo)
            wr.max_timestamp = max(wr.max_timestamp, hi)
            if over.size:
                st.close_chunk()
            i = j


class _SqliteBatch:
    """Inserts a run of Imu messages with one `executemany`, the same rows rosbags' sqlite3 `write` inserts one
    by one (tested byte-identical). `attach` returns None unless the storage looks as expected."""

    SQL = "INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)"

    def __init__(self, writer: Writer, connections: Sequence, sizes: Sequence[int]) -> None:
        self.writer = writer
        self.cursor = writer.storage.cursor
        self.conn_ids = [c.id for c in connections]
        self.sizes = [int(x) for x in sizes]

    @classmethod
    def attach(cls, writer: Writer, connections: Sequence, sizes: Sequence[int]) -> _SqliteBatch | None:
        try:
            from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
        except ImportError:
            return None
        if (type(writer.storage) is not Sqlite3Writer or writer.compression_mode == CompressionMode.MESSAGE
                or not hasattr(writer.storage, "cursor")
                or not all(hasattr(writer, a) for a in ("counts", "min_timestamp", "max_timestamp"))):
            return None
        return cls(writer, connections, sizes)

    def write(self, ts: np.ndarray, who: np.ndarray, idx: np.ndarray, bufs: Sequence[memoryview]) -> None:
        rows = [(self.conn_ids[s], t, bufs[s][m * self.sizes[s]:(m + 1) * self.sizes[s]])
                for t, s, m in zip(ts.tolist(), who.tolist(), idx.tolist(), strict=True)]
        self.cursor.executemany(self.SQL, rows)
        wr = self.writer
        for s, count in zip(*np.unique(who, return_counts=True), strict=True):
            wr.counts[self.conn_ids[int(s)]] += int(count)
        wr.min_timestamp = min(wr.min_timestamp, int(ts.min()))
        wr.max_timestamp = max(wr.max_timestamp, int(ts.max()))


class ImuBagWriter:
    """Streams SimChunks into a bag; use as a context manager. On an exception the partial bag is removed."""

    def __init__(self, path: str | Path, facility: Facility, *, storage: str = "mcap", compress: bool = True,
                 start_ns: int = DEFAULT_START_NS, accel_variance: float = 0.0, fast: bool = True) -> None:
        if storage not in STORAGES:
            raise ConfigError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")
        self.path = Path(path)
        self.facility = facility
        self.start_ns = int(start_ns)
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            self.writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        except WriterError as exc:
            raise ConfigError(str(exc)) from None
        if compress and storage == "mcap":
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.encoders = [ImuEncoder(s.name, accel_variance) for s in facility.all_sensors]
        self.connections = []
        self.truth_connection = None
        self.shaker_connections: tuple = ()
        self.messages = 0
        self.fast = fast
        self._batch: _McapBatch | _SqliteBatch | None = None

    def __enter__(self) -> ImuBagWriter:
        self.writer.open()
        self.connections = [self.writer.add_connection(absolute(s.topic), IMU_TYPE, typestore=self.typestore,
                                                       offered_qos_profiles=offered_qos(False, depth=100))
                            for s in self.facility.all_sensors]
        if self.fast:
            sizes = [e.size for e in self.encoders]
            self._batch = (_McapBatch.attach(self.writer, self.connections, sizes)
                           or _SqliteBatch.attach(self.writer, self.connections, sizes))
        self.truth_connection = self.writer.add_connection(TRUTH_TOPIC, STRING_TYPE,
                                                           typestore=self.typestore,
                                                           offered_qos_profiles=offered_qos(True))
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.writer.close()
            return
        self.writer.abort()  # an aborted rosbags bag is unreadable: remove what is there
        shutil.rmtree(self.path, ignore_errors=True)

    def write_truth(self, doc: dict, t: float = 0.0) -> None:
        """The truth document as one latched String message."""
        msg = self.typestore.types[STRING_TYPE](data=json.dumps(doc))
        raw = self.typestore.serialize_cdr(msg, STRING_TYPE)
        self.writer.write(self.truth_connection, int(_to_ns(np.array([t]), self.start_ns)[0]), raw)

    def add_shaker_topics(self) -> None:
        """Connections for /shaker/running (Bool) and /shaker/phase (String), as the test system publishes."""
        self.shaker_connections = tuple(self.writer.add_connection(absolute(topic), kind, typestore=self.typestore,
                                                                   offered_qos_profiles=offered_qos(False, depth=100))
                                        for topic, kind in ((SHAKER_RUNNING_TOPIC, BOOL_TYPE),
                                                            (SHAKER_PHASE_TOPIC, STRING_TYPE)))

    def shaker_messages(self, t: float, running: bool, phase: str) -> list[tuple[float, object, bytes]]:
        """The two state messages of a shaker switch at time t, ready for `write_chunk(extra=...)`."""
        ts = self.typestore
        run_conn, phase_conn = self.shaker_connections
        return [(t, run_conn, bytes(ts.serialize_cdr(ts.types[BOOL_TYPE](data=running), BOOL_TYPE))),
                (t, phase_conn, bytes(ts.serialize_cdr(ts.types[STRING_TYPE](data=phase), STRING_TYPE)))]

    def write_chunk(self, chunk: SimChunk, extra: Sequence[tuple[float, object, bytes]] = ()) -> None:
        """All sensors' messages of a chunk (block, then floor sensors), interleaved in send-time order as a
        recorder would store them, with `extra` (time s, connection, serialised message) merged in."""
        send, who, idx, bufs = [], [], [], []
        for s, enc in enumerate(self.encoders):
            m = chunk.messages(s)
            bufs.append(enc.encode(_to_ns(m.stamp, self.start_ns), m.xyz))
            send.append(_to_ns(m.send_t, self.start_ns))
            who.append(np.full(m.send_t.size, s))
            idx.append(np.arange(m.send_t.size))
        n_sensors = len(self.encoders)
        send.append(_to_ns([e[0] for e in extra], self.start_ns))
        who.append(np.full(len(extra), n_sensors))
        idx.append(np.arange(len(extra)))
        send_all = np.concatenate(send)
        order = np.argsort(send_all, kind="stable")
        who_all = np.concatenate(who)[order]
        idx_all = np.concatenate(idx)[order]
        ts_all = send_all[order]
        sizes = [e.size for e in self.encoders]
        write = self.writer.write
        if self._batch is None:
            for ts, s, i in zip(ts_all.tolist(), who_all.tolist(), idx_all.tolist(), strict=True):
                if s == n_sensors:
                    write(extra[i][1], ts, extra[i][2])
                    continue
                size = sizes[s]
                write(self.connections[s], ts, bufs[s][i * size:(i + 1) * size])
        else:
            # Runs of Imu messages go in one batch; the rare extra messages in between one by one.
            cuts = [-1, *np.flatnonzero(who_all == n_sensors).tolist(), len(order)]
            for a, b in itertools.pairwise(cuts):
                if a >= 0:
                    write(extra[idx_all[a]][1], int(ts_all[a]), extra[idx_all[a]][2])
                if b > a + 1:
                    self._batch.write(ts_all[a + 1:b], who_all[a + 1:b], idx_all[a + 1:b], bufs)
        self.messages += len(order)


def write_simulation(sim: Simulator, path: str | Path, duration_s: float, *, storage: str = "mcap",
                     chunk_s: float = 10.0, start_ns: int = DEFAULT_START_NS, force: bool = False,
                     extra: dict | None = None, progress: Callable[[float], None] | None = None) -> dict:
    """Simulate `duration_s` into a bag at `path` (one pass, bounded memory) plus its JSON sidecar; returns the
    truth document. `progress(seconds)` is called after each chunk with the simulated seconds it added.

    A path ending in .mcap or .db3 gives a single storage file (no metadata.yaml; rosbags opens it directly),
    anything else a rosbag2 directory."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration must be a positive number of seconds, got {duration_s!r}")
    p = prepare_output(path, force)
    single = p.suffix in FILE_SUFFIXES
    if single and FILE_SUFFIXES[p.suffix] != storage:
        raise ConfigError(f"{p.name}: a {p.suffix} file needs --storage {FILE_SUFFIXES[p.suffix]}, not {storage}")
    bag_dir = p.with_name(p.stem + ".partial") if single else p
    if single and bag_dir.exists():
        raise ConfigError(f"{bag_dir} is in the way (left by an interrupted run?); remove it")
    doc = truth_document(sim, duration_s, start_ns, extra)
    variance = sim.noise.asd ** 2 * sim.fs / 2
    with ImuBagWriter(bag_dir, sim.model.facility, storage=storage, start_ns=start_ns,
                      accel_variance=variance) as bag:
        bag.write_truth(doc)
        shaker = sim.excitation.shaker
        events: list[tuple[float, object, bytes]] = []
        if shaker.kind != "off":
            bag.add_shaker_topics()
            for t, running in shaker.switches(duration_s):
                events += bag.shaker_messages(t, running, shaker.phase() if running else "idle")
        for chunk in sim.chunks(duration_s, chunk_s):
            end = chunk.t[-1] + 0.5 / sim.fs
            now = [e for e in events if e[0] < end]
            events = events[len(now):]
            bag.write_chunk(chunk, now)
            if progress is not None:
                progress(chunk.t.size / sim.fs)
    if single:
        (bag_dir / f"{bag_dir.name}{p.suffix}").replace(p)
        shutil.rmtree(bag_dir)
    sidecar_path(p).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc
