"""Offline analysis speed: `analyze` on an hour of 4 sensors at 200 Hz against rosbags' bare raw iteration.

Targets (issue 6): analysis time <= 2x the time rosbags needs merely to iterate the bag's raw messages, and at
least 300x faster than real time. Both are measured in this one run, alternating, median of --repeat runs.
The bag (simulated response of the bundled facility) is written once and cached in --cache.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.pipeline import PipelineConfig
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.analysis import Analysis
from isolation_monitor.io.bagread import IMU_TYPE, bag_paths
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.offline import analyze


def write_bag(path: Path, model: RigidBodyModel, duration_s: float, fs: float, storage: str) -> None:
    """Simulated Imu messages of every sensor, interleaved in time, streamed chunk by chunk."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    sensors = model.facility.sensors
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = [writer.add_connection(s.topic, IMU_TYPE, typestore=ts) for s in sensors]
        for chunk in Simulator(model, fs, seed=1).chunks(duration_s, 60.0):
            raws = [ImuEncoder(s.name.lower()).encode_many(chunk.t + 1000.0, chunk.data[:, 3 * k:3 * k + 3])
                    for k, s in enumerate(sensors)]
            log = np.round((chunk.t + 1000.0) * 1e9).astype(np.int64)
            for i, t in enumerate(log.tolist()):
                for k, conn in enumerate(conns):
                    writer.write(conn, t, raws[k][i])


def iterate_raw(path: Path, topics: set[str]) -> tuple[float, float]:
    """Wall and CPU seconds rosbags needs to hand out every raw sensor message, doing nothing with them."""
    t0, c0 = time.perf_counter(), time.process_time()
    with AnyReader(bag_paths(path)) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for _ in reader.messages(connections=conns):
            pass
    return time.perf_counter() - t0, time.process_time() - c0


def run_analysis(path: Path, model: RigidBodyModel) -> tuple[float, float, Analysis]:
    t0, c0 = time.perf_counter(), time.process_time()
    result = analyze(path, model, PipelineConfig())
    return time.perf_counter() - t0, time.process_time() - c0, result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="20 minutes of data, 1 repeat (< 60 s)")
    p.add_argument("--duration", type=float, default=3600.0, help="recording length in s (default 3600)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.add_argument("--cache", type=Path, default=Path("/tmp/isolation_monitor_bench"))
    args = p.parse_args(argv)
    duration = 1200.0 if args.quick else args.duration
    repeat = 1 if args.quick else args.repeat
    fs = 200.0
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    path = args.cache / f"imu_{int(duration)}s_{args.storage}"
    if not (path / "metadata.yaml").is_file():
        args.cache.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        write_bag(path, model, duration, fs, args.storage)
        print(f"wrote {path} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    size_mb = sum(f.stat().st_size for f in path.iterdir()) / 1e6
    topics = {s.topic for s in model.facility.sensors}
    raw_times, analysis_times, raw_cpu, analysis_cpu = [], [], [], []
    result = None
    for _ in range(repeat):
        wall, cpu = iterate_raw(path, topics)
        raw_times.append(wall)
        raw_cpu.append(cpu)
        wall, cpu, result = run_analysis(path, model)
        analysis_times.append(wall)
        analysis_cpu.append(cpu)
    raw, ana = statistics.median(raw_times), statistics.median(analysis_times)
    n_msgs = result.messages if result else 0
    print(f"bag: {duration:.0f} s, 4 sensors at {fs:.0f} Hz, {n_msgs} messages, {size_mb:.0f} MB, {args.storage}")
    print(f"rosbags raw iteration: median {raw:.2f} s over {repeat} runs ({n_msgs / raw / 1e6:.2f} M msg/s)")
    print(f"analyze:               median {ana:.2f} s over {repeat} runs, {len(result.records)} windows")
    print(f"ratio analyze / raw iteration: {ana / raw:.2f}  (target <= 2.0); CPU time "
          f"{statistics.median(analysis_cpu):.2f} s vs {statistics.median(raw_cpu):.2f} s "
          f"(ratio {statistics.median(analysis_cpu) / statistics.median(raw_cpu):.2f})")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak_mb:.0f} MB for a {size_mb:.0f} MB bag (streaming)")
    print(f"machine load (1-min average) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"faster than real time: {duration / ana:.0f}x wall  (target >= 300x); "
          f"{duration / statistics.median(analysis_cpu):.0f}x per CPU second (steadier on a shared machine)")
    ok = ana / raw <= 2.0 and duration / ana >= 300
    print("targets met" if ok else "targets NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
