"""Recordings at fault for the fault campaign (test_faults_*.py, docs/reliability.md): a simulated facility's Imu
messages written as a real bag, with each sensor's header stamps and values passed through a fault first."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from isolation_monitor.core.model.facility import Facility
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.topics import absolute

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FACILITY = load_facility(default_facility_path())
T0 = 50.0  # the first header stamp, s
StampFault = Callable[[int, np.ndarray], np.ndarray]  # (sensor index, stamps) -> stamps
ValueFault = Callable[[int, np.ndarray, np.ndarray], np.ndarray]  # (sensor index, true stamps, xyz) -> xyz


def write_faulty_bag(path: Path, *, fs: float = 25.0, duration_s: float = 900.0, seed: int = 3,
                     stamps: StampFault | None = None, values: ValueFault | None = None,
                     facility: Facility = FACILITY, model: RigidBodyModel | None = None, skip_s: float = 0.0,
                     mute: tuple[int, ...] = (), storage: StoragePlugin = StoragePlugin.MCAP) -> Path:
    """A recording of `facility` (simulated response of `model`, default the facility's own) whose header stamps
    and accelerations went through the faults; bag time stays the true time (what the recorder saw). `skip_s`:
    the simulation's first seconds are not written (a recorder started later on the same data); `mute`: sensors
    (indices) whose topics are in the bag without a message (the recorder subscribed, the sensor never sent)."""
    model = model or RigidBodyModel.from_facility(facility)
    encoders = [ImuEncoder(s.name.lower()) for s in facility.sensors]
    with Writer(path, version=9, storage_plugin=storage) as writer:
        conns = [writer.add_connection(absolute(s.topic), "sensor_msgs/msg/Imu", typestore=TYPESTORE)
                 for s in facility.sensors]
        for chunk in Simulator(model, fs, seed=seed).chunks(duration_s, 60.0):
            t = chunk.t + T0
            ns = np.round(t * 1e9 + 5e5).astype(np.int64).tolist()
            raws = []
            for k in range(len(conns)):
                xyz = chunk.data[:, 3 * k:3 * k + 3]
                raws.append(encoders[k].encode_many(stamps(k, t.copy()) if stamps else t,
                                                    values(k, t, xyz.copy()) if values else xyz))
            for i, n in enumerate(ns):
                if t[i] < T0 + skip_s - 1e-9:
                    continue
                for k, conn in enumerate(conns):
                    if k not in mute:
                        writer.write(conn, n + k, raws[k][i])
    return path


def at(t: np.ndarray, when_s: float) -> np.ndarray:
    """Mask of the sample at data time `when_s` after the first stamp."""
    return np.abs(t - (T0 + when_s)) < 1e-6
