"""Writing simulated accelerometer data as a rosbag2 recording (MCAP by default, sqlite3 on request).

One `sensor_msgs/msg/Imu` connection per sensor on the facility's topics, `header.frame_id` = sensor name,
`header.stamp` = sample time, covariances per REP-145 (no orientation or rate data: element 0 = −1; linear
acceleration: the sensor noise variance on the diagonal). The ground truth (modes after faults), the fault list
and the settings go as one JSON `std_msgs/msg/String` on /isolation_monitor/sim_truth (latched QoS) and into a
JSON sidecar next to the bag. Messages are encoded with numpy at fixed CDR offsets and written as the simulator
produces them, so memory stays bounded whatever the duration.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from ..core.errors import ConfigError
from ..core.facility import Facility
from ..core.faults import fault_to_dict
from ..core.simulate import SimChunk, Simulator

IMU_TYPE = "sensor_msgs/msg/Imu"
STRING_TYPE = "std_msgs/msg/String"
TRUTH_TOPIC = "/isolation_monitor/sim_truth"
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
DEFAULT_START_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: fixed, so a bag regenerates bit-identically
_NEVER = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)


def _qos(latched: bool) -> list[Qos]:
    return [Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else 100, reliability=QosReliability.RELIABLE,
                durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
                deadline=_NEVER, lifespan=_NEVER, liveliness=QosLiveliness.AUTOMATIC,
                liveliness_lease_duration=_NEVER, avoid_ros_namespace_conventions=False)]


FILE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


def sidecar_path(bag: str | Path) -> Path:
    """Where the JSON sidecar of a bag goes, beside it: `x.truth.json` for `x.mcap`/`x.db3` or a directory `x`."""
    p = Path(bag)
    stem = p.stem if p.suffix in FILE_SUFFIXES else p.name
    return p.with_name(stem + ".truth.json")


class ImuEncoder:
    """CDR bytes of sensor_msgs/Imu for one frame_id, many messages at once (numpy structured array)."""

    def __init__(self, frame_id: str, accel_variance: float) -> None:
        name = frame_id.encode() + b"\0"
        body = 12 + len(name)  # stamp (8) + string length (4) + characters, after the 4-byte encapsulation
        pad = -body % 8
        self.frame = name + b"\0" * pad
        f8 = "<f8"
        self.dtype = np.dtype([("enc", "V4"), ("sec", "<i4"), ("nanosec", "<u4"), ("len", "<u4"),
                               ("frame", f"V{len(self.frame)}"), ("orientation", f8, 4), ("orientation_cov", f8, 9),
                               ("angular_velocity", f8, 3), ("angular_velocity_cov", f8, 9),
                               ("linear_acceleration", f8, 3), ("linear_acceleration_cov", f8, 9)])
        template = np.zeros(1, self.dtype)
        template["enc"] = np.void(b"\x00\x01\x00\x00")
        template["len"] = len(name)
        template["frame"] = np.void(self.frame)
        template["orientation"] = (0.0, 0.0, 0.0, 1.0)
        template["orientation_cov"][0, 0] = -1.0
        template["angular_velocity_cov"][0, 0] = -1.0
        template["linear_acceleration_cov"][0] = np.diag([accel_variance] * 3).ravel()
        self.template = template
        self.size = self.dtype.itemsize

    def encode(self, stamp_ns: np.ndarray, xyz: np.ndarray) -> memoryview:
        """All messages back to back; message i is bytes [i·size, (i+1)·size)."""
        arr = np.repeat(self.template, len(stamp_ns))
        sec, nsec = np.divmod(np.asarray(stamp_ns, np.int64), 10**9)
        arr["sec"] = sec
        arr["nanosec"] = nsec
        arr["linear_acceleration"] = xyz
        return memoryview(arr.tobytes())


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


class ImuBagWriter:
    """Streams SimChunks into a bag; use as a context manager. On an exception the partial bag is removed."""

    def __init__(self, path: str | Path, facility: Facility, *, storage: str = "mcap", compress: bool = True,
                 start_ns: int = DEFAULT_START_NS, accel_variance: float = 0.0) -> None:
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
        self.encoders = [ImuEncoder(s.name, accel_variance) for s in facility.sensors]
        self.connections = []
        self.truth_connection = None
        self.messages = 0

    def __enter__(self) -> ImuBagWriter:
        self.writer.open()
        self.connections = [self.writer.add_connection(s.topic, IMU_TYPE, typestore=self.typestore,
                                                       offered_qos_profiles=_qos(False))
                            for s in self.facility.sensors]
        self.truth_connection = self.writer.add_connection(TRUTH_TOPIC, STRING_TYPE, typestore=self.typestore,
                                                           offered_qos_profiles=_qos(True))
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

    def write_chunk(self, chunk: SimChunk) -> None:
        """All sensors' messages of a chunk, interleaved in send-time order as a recorder would store them."""
        send, who, idx, bufs = [], [], [], []
        for s, enc in enumerate(self.encoders):
            m = chunk.messages(s)
            bufs.append(enc.encode(_to_ns(m.stamp, self.start_ns), m.xyz))
            send.append(_to_ns(m.send_t, self.start_ns))
            who.append(np.full(m.send_t.size, s))
            idx.append(np.arange(m.send_t.size))
        send_all = np.concatenate(send)
        order = np.argsort(send_all, kind="stable")
        who_all = np.concatenate(who)[order]
        idx_all = np.concatenate(idx)[order]
        sizes = [e.size for e in self.encoders]
        write = self.writer.write
        for ts, s, i in zip(send_all[order].tolist(), who_all.tolist(), idx_all.tolist(), strict=True):
            size = sizes[s]
            write(self.connections[s], ts, bufs[s][i * size:(i + 1) * size])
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
        for chunk in sim.chunks(duration_s, chunk_s):
            bag.write_chunk(chunk)
            if progress is not None:
                progress(chunk.t.size / sim.fs)
    if single:
        (bag_dir / f"{bag_dir.name}{p.suffix}").replace(p)
        shutil.rmtree(bag_dir)
    sidecar_path(p).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc
