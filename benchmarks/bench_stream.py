"""One long continuous recording on every core: serial vs --jobs 2 vs a 2-worker Dask LocalCluster (issue 26).

The recording (default 24 h of 4 sensors at 50 Hz, the bundled facility) is written as rosbag2 splits it: MCAP files
of --file-mb each (default 1 GB), continuing each other. An hour is simulated once and repeated with the stamps moved
on (the data are a valid response, the seams are steps the identification sees once per hour). Printed, in one run:
rosbags' bare raw iteration of every sensor message (one core), `offline.analyze` serially (--jobs 1), with 2
worker processes and on a LocalCluster of 2 workers x 1 thread (the recording cut into parts, `isolation_monitor.
split`), the speed-ups, whether each parallel run graded exactly the serial run's windows (the --json document),
analyze / raw iteration (wall, and per core: wall x cores), x real time, the peak resident memory of each worker and
of the client, and the load average meanwhile (the machine may be shared: the ratios are steadier than the times).
"""

from __future__ import annotations

import argparse
import contextlib
import json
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
from isolation_monitor.io.analysis import document
from isolation_monitor.io.bagread import IMU_TYPE
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.imu_cdr import ImuEncoder
from isolation_monitor.offline import Options, analyze
from isolation_monitor.topics import absolute

T0_S = 1_767_225_600.0  # 2026-01-01 00:00 UTC


def write_recording(folder: Path, model: RigidBodyModel, hours: float, fs: float, file_mb: float) -> list[Path]:
    """`hours` of one continuous recording in MCAP files of about `file_mb` MB (cached in `folder`)."""
    done = folder / "complete"
    if done.is_file():
        return sorted(p for p in folder.iterdir() if p.is_dir())
    folder.mkdir(parents=True, exist_ok=True)
    sensors = model.facility.sensors
    t0 = time.perf_counter()
    sim = next(iter(Simulator(model, fs, seed=7).chunks(3600.0, 3600.0)))
    encoders = [ImuEncoder(s.name.lower()) for s in sensors]
    per_file = max(1, int(file_mb * 1e6 / (encoders[0].size + 40) / len(sensors)))  # rows per file
    ts = get_typestore(Stores.ROS2_JAZZY)
    rows = round(hours * 3600.0 * fs)
    hour = sim.t.size
    paths, start, k = [], 0, 0
    while start < rows:
        stop = min(rows, start + per_file)
        path = folder / f"rec_{k:04d}"
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns = [writer.add_connection(absolute(s.topic), IMU_TYPE, typestore=ts) for s in sensors]
            a = start
            while a < stop:  # up to the next hour's start at a time
                b = min(stop, (a // hour + 1) * hour)
                idx = np.arange(a, b) % hour
                t = T0_S + np.arange(a, b) / fs
                ns = np.round(t * 1e9).astype(np.int64).tolist()
                raws = [encoders[j].encode_many(t, sim.data[idx, 3 * j:3 * j + 3]) for j in range(len(sensors))]
                for i, n in enumerate(ns):
                    for j, conn in enumerate(conns):
                        writer.write(conn, n + j, raws[j][i])
                a = b
        paths.append(path)
        start, k = stop, k + 1
    done.write_text("ok\n")
    print(f"wrote {len(paths)} files into {folder} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return paths


def iterate_raw(paths: list[Path], topics: set[str]) -> tuple[float, float]:
    """Wall and CPU seconds rosbags needs to hand out every raw sensor message (one core)."""
    t0, c0 = time.perf_counter(), time.process_time()
    with AnyReader(paths) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for _ in reader.messages(connections=conns):
            pass
    return time.perf_counter() - t0, time.process_time() - c0


def run(paths: list[Path], model: RigidBodyModel, jobs: int, executor=None) -> dict:
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    result = analyze([str(p) for p in paths], model, PipelineConfig(), Options(reference="auto", jobs=jobs),
                     executor=executor)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    doc = document(result, model)
    keep = {k: doc[k] for k in ("windows", "summary", "diagnosis") if k in doc}
    return {"wall": wall, "cpu": cpu, "load": 0.5 * (load0 + os.getloadavg()[0]), "windows": len(result.records),
            "messages": result.messages, "doc": json.dumps(keep, sort_keys=True, default=str),
            "workers_mb": max((r.peak_rss_mb for r in result.recordings if r.worker), default=float("nan")),
            "workers_cpu": sum(r.cpu_s for r in result.recordings if r.worker),
            "client_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _cluster(workers: int):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        return None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=40)
    client = Client(cluster)
    client.run(lambda: None)
    return cluster, client


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="3 h in 100 MB files, 1 repeat")
    p.add_argument("--hours", type=float, default=24.0, help="recording length (h, default 24)")
    p.add_argument("--file-mb", type=float, default=1000.0, help="size of each file of the recording (MB)")
    p.add_argument("--rate", type=float, default=50.0, help="sample rate of the 4 sensors (Hz, default 50)")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--no-dask", action="store_true")
    p.add_argument("--cache", type=Path, default=Path("/tmp/isolation_monitor_bench"))
    args = p.parse_args(argv)
    hours, file_mb = (3.0, 100.0) if args.quick else (args.hours, args.file_mb)
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    folder = args.cache / f"stream_{hours:g}h_{args.rate:g}hz_{file_mb:g}mb"
    paths = write_recording(folder, model, hours, args.rate, file_mb)
    size_gb = sum(f.stat().st_size for p in paths for f in p.iterdir()) / 1e9
    topics = {absolute(s.topic) for s in model.facility.sensors}
    raws, raw_cpu, serial, jobs2, dask = [], [], [], [], []
    for _ in range(args.repeat):
        wall, cpu = iterate_raw(paths, topics)
        raws.append(wall)
        raw_cpu.append(cpu)
        serial.append(run(paths, model, 1))
        jobs2.append(run(paths, model, 2))
    # the cluster only now: its idle processes and the scheduler's loop in this process cost the other runs a
    # third of their speed-up when they were up alongside (measured: --jobs 2 1.03x with, 1.44x without)
    cluster = None if args.no_dask else _cluster(2)
    try:
        for _ in range(args.repeat if cluster is not None else 0):
            dask.append(run(paths, model, 2, executor=cluster[1].get_executor()))
    finally:
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster[1].close()
                cluster[0].close()
    raw, rcpu = statistics.median(raws), statistics.median(raw_cpu)
    s = statistics.median(r["wall"] for r in serial)
    scpu = statistics.median(r["cpu"] for r in serial)
    data_s = hours * 3600.0
    print(f"recording: {hours:g} h continuous, 4 sensors at {args.rate:g} Hz, {serial[0]['messages']} messages, "
          f"{len(paths)} MCAP files of <= {file_mb:g} MB ({size_gb:.2f} GB), {serial[0]['windows']} windows of 600 s")
    rate = serial[0]["messages"] / rcpu / 1e6
    print(f"rosbags raw iteration (1 core): {raw:.1f} s wall, {rcpu:.1f} s CPU ({rate:.2f} M msg/s of CPU)")
    print(f"serial   : {s:.1f} s wall, {scpu:.1f} s CPU, {data_s / s:.0f}x real time ({data_s / scpu:.0f}x per CPU "
          f"second), analyze / raw {s / raw:.2f} wall, {scpu / rcpu:.2f} CPU, peak RSS {serial[0]['client_mb']:.0f} MB,"
          f" load {serial[0]['load']:.1f}")
    for name, runs in (("--jobs 2", jobs2), ("dask 2x1", dask)):
        if not runs:
            continue
        w = statistics.median(r["wall"] for r in runs)
        total = statistics.median(r["cpu"] + r["workers_cpu"] for r in runs)
        same = all(r["doc"] == serial[0]["doc"] for r in runs)
        # the serial run already keeps ~1.3 cores busy (its identification thread), so its CPU time is the one-core
        # reference too
        print(f"{name:9}: {w:.1f} s wall, speed-up {s / w:.2f}x (over one core, the serial CPU time: {scpu / w:.2f}x), "
              f"{data_s / w:.0f}x real time, analyze / raw "
              f"{w / raw:.2f} (x 2 cores: {2 * w / raw:.2f}); CPU client + workers {total:.1f} s = "
              f"{total / scpu:.2f} x serial "
              f"(2 free cores: speed-up <= {2 * scpu / total:.2f}x, x 2 cores / raw CPU >= {total / rcpu:.2f}); "
              f"results {'identical' if same else 'DIFFERENT'}, peak RSS per worker {runs[0]['workers_mb']:.0f} MB, "
              f"client {runs[0]['client_mb']:.0f} MB, load {runs[0]['load']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
