"""Archive analysis: many recordings identified in parallel and graded in time order (issue 16).

An archive of nightly recordings (default 48 of 1 h, 4 sensors at 25 Hz, the bundled facility, one seed per
night) is analysed by `offline.analyze` serially (--jobs 1), with worker processes (--jobs 2) and on a
local Dask cluster (2 worker processes of 1 thread), alternating, --repeat times. Printed: wall time of each (median)
and the speed-ups, whether every run graded exactly the serial run's windows (the --json document, window for
window), the peak resident memory of each worker and of the client, and the machine's load meanwhile (the machine
is shared: the ratios are steadier than the times). Then resumable runs with --history: a run into a fresh
history, the same run again (every recording already in it: skipped), and a run interrupted half-way then rerun;
printed: their times against the first and whether the resumed history holds the uninterrupted one's rows.
The recordings are simulated once into --cache (CPU-heavy: use a modest rate) and reused.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import json
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.pipeline import PipelineConfig
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.analysis import document
from isolation_monitor.io.bagwrite import DEFAULT_START_NS, sidecar_path, write_simulation
from isolation_monitor.io.config import default_facility_path, load_facility
from isolation_monitor.io.history import History
from isolation_monitor.offline import Hooks, Options, analyze

DAY_NS = 86_400 * 10**9


def _night(args: tuple[Path, int, float, float]) -> str:
    """Simulate night `k` (its own seed and start) into `path` unless it is there (written under a temporary name)."""
    path, k, duration_s, fs = args
    if path.exists():
        return "cached"
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    partial = path.with_name(path.stem + ".writing.mcap")
    partial.unlink(missing_ok=True)
    write_simulation(Simulator(model, fs, seed=100 + k), partial, duration_s, start_ns=DEFAULT_START_NS + k * DAY_NS,
                     force=True)
    partial.replace(path)
    sidecar_path(partial).unlink(missing_ok=True)  # the truth is inside the bag too
    return "written"


def archive(cache: Path, n: int, duration_s: float, fs: float, jobs: int) -> list[Path]:
    """The archive's recordings, simulated into `cache` where missing (in `jobs` processes)."""
    folder = cache / f"nights_{int(duration_s)}s_{fs:g}hz"
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"night_{k:03d}.mcap" for k in range(n)]
    todo = [(p, k, duration_s, fs) for k, p in enumerate(paths) if not p.exists()]
    if todo:
        t0 = time.perf_counter()
        with cf.ProcessPoolExecutor(jobs) as pool:
            for _ in pool.map(_night, todo):
                pass
        print(f"simulated {len(todo)} recordings into {folder} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return paths


def _cluster_executor(workers: int) -> tuple[cf.Executor, Callable[[], None], float] | None:
    """A Dask LocalCluster of `workers` processes (1 thread each), its executor, how to close it, its start time."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        return None
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=40)
    client = Client(cluster)
    client.run(lambda: None)  # every worker up
    started = time.perf_counter() - t0

    def close() -> None:
        client.close()
        cluster.close()

    return client.get_executor(), close, started


def run(paths: list[Path], model: RigidBodyModel, jobs: int, executor: cf.Executor | None = None) -> dict:
    """One analysis of the archive: wall and CPU time, its --json document, the workers' peak memory."""
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    result = analyze([str(p) for p in paths], model, PipelineConfig(), Options(reference="auto", jobs=jobs),
                     executor=executor)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    doc = document(result, model)
    workers: dict[str, float] = {}
    for r in result.recordings:
        if r.worker is not None:
            workers[r.worker] = max(workers.get(r.worker, 0.0), r.peak_rss_mb)
    return {"wall": wall, "cpu": cpu, "load": 0.5 * (load0 + os.getloadavg()[0]), "windows": len(result.records),
            "doc": json.dumps({k: doc[k] for k in ("windows", "summary", "diagnosis") if k in doc}, sort_keys=True),
            "workers": workers, "identify_cpu": sum(r.cpu_s for r in result.recordings if r.worker is not None)}


def resumed(paths: list[Path], model: RigidBodyModel, jobs: int, folder: Path) -> dict:
    """--history runs: into a fresh history, the same again, and interrupted after half the windows then rerun."""
    def timed(history: Path, stop_after: int | None = None) -> float:
        seen = 0

        def on_window(_graded: object) -> None:
            nonlocal seen
            seen += 1
            if stop_after is not None and seen >= stop_after:
                raise KeyboardInterrupt  # what Ctrl-C does, at a known window

        t0 = time.perf_counter()
        with History(history, model.facility.name) as h, contextlib.suppress(KeyboardInterrupt):
            analyze([str(p) for p in paths], model, PipelineConfig(), Options(reference="auto", jobs=jobs),
                    history=h, hooks=Hooks(on_window=on_window))
        return time.perf_counter() - t0

    def rows(history: Path) -> tuple[list, list]:
        with History(history, model.facility.name) as h:
            return h.documents(), h.diagnoses()

    for name in ("full", "cut"):
        (folder / f"{name}.sqlite").unlink(missing_ok=True)
    full = timed(folder / "full.sqlite")
    again = timed(folder / "full.sqlite")
    windows = len(rows(folder / "full.sqlite")[0])
    cut = timed(folder / "cut.sqlite", stop_after=windows // 2)
    rest = timed(folder / "cut.sqlite")
    return {"full": full, "again": again, "cut": cut, "rest": rest, "windows": windows,
            "same": rows(folder / "cut.sqlite") == rows(folder / "full.sqlite")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="8 recordings of 20 min, 1 repeat (a few minutes)")
    p.add_argument("--recordings", type=int, default=48)
    p.add_argument("--duration", type=float, default=3600.0, help="length of each recording, s (default 3600)")
    p.add_argument("--rate", type=float, default=25.0, help="sample rate, Hz (default 25, as the bundled bags)")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--jobs", type=int, default=2, help="worker processes and Dask workers (default 2)")
    p.add_argument("--no-dask", action="store_true", help="skip the local Dask cluster")
    p.add_argument("--cache", type=Path, default=Path("/tmp/archive_bench"))
    args = p.parse_args(argv)
    n, duration = (8, 1200.0) if args.quick else (args.recordings, args.duration)
    repeat = 1 if args.quick else args.repeat
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    paths = archive(args.cache, n, duration, args.rate, args.jobs)
    size_mb = sum(q.stat().st_size for q in paths) / 1e6
    cluster = None if args.no_dask else _cluster_executor(args.jobs)
    runs: dict[str, list[dict]] = {"serial": [], "jobs": [], "dask": []}
    try:
        for _ in range(repeat):
            runs["serial"].append(run(paths, model, 1))
            runs["jobs"].append(run(paths, model, args.jobs))
            if cluster is not None:
                runs["dask"].append(run(paths, model, args.jobs, cluster[0]))
    finally:
        if cluster is not None:
            cluster[1]()
    ref = runs["serial"][0]
    print(f"archive: {n} recordings of {duration:.0f} s, 4 sensors at {args.rate:g} Hz, {size_mb:.0f} MB MCAP, "
          f"{ref['windows']} windows of 600 s (50 % overlap); {repeat} run(s) of each, alternating")
    wall = {k: statistics.median(r["wall"] for r in v) for k, v in runs.items() if v}
    for name, label in (("serial", "serial (--jobs 1)"), ("jobs", f"--jobs {args.jobs} worker processes"),
                        ("dask", f"Dask LocalCluster, {args.jobs} workers x 1 thread")):
        if not runs[name]:
            continue
        rs = runs[name]
        same = all(r["doc"] == ref["doc"] for r in rs)
        line = (f"{label:<40} wall {wall[name]:7.1f} s (median), speed-up {wall['serial'] / wall[name]:.2f}x, "
                f"load {statistics.median(r['load'] for r in rs):.1f}, results {'== serial' if same else 'DIFFER'}")
        peaks = [mb for r in rs for mb in r["workers"].values()]
        if peaks:
            line += f"; worker peak memory {min(peaks):.0f}-{max(peaks):.0f} MB ({len(rs[0]['workers'])} workers)"
        print(line)
    if cluster is not None:
        print(f"Dask LocalCluster start (not in the times above): {cluster[2]:.1f} s")
    client_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"client (grading, this process) peak resident memory: {client_mb:.0f} MB over all runs")
    print(f"faster than real time: serial {n * duration / wall['serial']:.0f}x, --jobs {args.jobs} "
          f"{n * duration / wall['jobs']:.0f}x; machine: {os.cpu_count()} cores")
    identical = all(r["doc"] == ref["doc"] for v in runs.values() for r in v)
    print("parallel == serial: identical" if identical else "parallel == serial: DIFFERENT RESULTS")
    r = resumed(paths, model, args.jobs, args.cache)
    print(f"--history, --jobs {args.jobs}: first run {r['full']:.1f} s ({r['windows']} windows stored); the same run "
          f"again {r['again']:.1f} s ({r['again'] / r['full']:.3f} of it: every recording already in the history); "
          f"interrupted after half the windows {r['cut']:.1f} s + rerun {r['rest']:.1f} s "
          f"({(r['cut'] + r['rest']) / r['full']:.2f} of one run); history rows "
          f"{'== uninterrupted run' if r['same'] else 'DIFFER from the uninterrupted run'}")
    return 0 if identical and r["same"] else 1


if __name__ == "__main__":
    sys.exit(main())
