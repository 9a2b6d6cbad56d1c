"""Identifier load: N sensors x R Hz sensor_msgs/Imu from another process, while identifying.

Three processes on a private domain: a paced publisher (serialized Imu, RELIABLE), the modal_identifier node
(its console-script main, identification worker in its own child process) and this script, which reads the
identifier's own status on /diagnostics (messages per sensor, dropped samples, windows). Reported per rate:
messages lost, identifier CPU (node + worker, % of one core), resident memory at start and end.

    .venv/bin/python benchmarks/bench_ros.py           # 1, 2, 3, 4 kHz per sensor, 40 s each
    .venv/bin/python benchmarks/bench_ros.py --quick   # 1 and 2 kHz, 12 s each (< 60 s)
    .venv/bin/python benchmarks/bench_ros.py --footprint [--runs 3] [--duration 60]
        # beside shaker control: 4 sensors x 200 Hz, the identifier with its default parameters (sensor-data QoS,
        # 600 s windows, worker process); CPU of node + worker over each run, median of the runs
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
DEPTH = 4000


def publisher_main(rate: float, duration: float) -> None:
    """Publish every facility sensor at `rate` Hz for `duration` s, paced on the monotonic clock."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from sensor_msgs.msg import Imu

    from isolation_monitor.io.config import default_facility_path, load_facility
    from isolation_monitor.io.imu_cdr import ImuEncoder
    from isolation_monitor.ros.common import sensor_qos

    sensors = load_facility(default_facility_path()).sensors
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node("bench_publisher", context=ctx)
    pubs = [node.create_publisher(Imu, s.topic, sensor_qos(True, DEPTH)) for s in sensors]
    enc = [ImuEncoder(s.name) for s in sensors]
    deadline = time.monotonic() + 20
    while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    rng = np.random.default_rng(0)
    n = int(rate * duration)
    data = rng.normal(0, 1e-3, (n, 3 * len(sensors))) + np.tile([0, 0, 9.80665], len(sensors))
    t0 = time.monotonic()
    for k in range(n):
        wait = t0 + k / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        stamp = 1000.0 + k / rate
        sec = int(stamp)
        nsec = round((stamp - sec) * 1e9)
        for i, p in enumerate(pubs):
            p.publish(enc[i].encode_one(sec, nsec, *data[k, 3 * i:3 * i + 3]))
    print(f"published {n} per sensor in {time.monotonic() - t0:.2f} s", flush=True)
    time.sleep(2.0)
    node.destroy_node()
    ctx.try_shutdown()


def _family(pid: int) -> list[int]:
    """The process and its direct children (the identification worker)."""
    pids = [pid]
    with contextlib.suppress(OSError):
        pids += [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    return pids


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process and its children (worker)."""
    total = 0.0
    for p in _family(pid):
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError):
            pass
    return total


def _rss_mb(pid: int, children: bool = True) -> float:
    """Resident memory of a process, with its direct children (worker, resource tracker) unless `children` is
    false."""
    total = 0.0
    for p in _family(pid) if children else [pid]:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) / 1024
        except OSError:
            pass
    return total


def run_rate(rate: float, duration: float, window_s: float, params: tuple[str, ...] | None = None,
             profile: str | None = None) -> dict:
    """One run: the identifier in its own process (`params` replace the load-test parameters), fed `rate` Hz per
    sensor for `duration` s by a publisher process. `profile`: write a py-spy flame graph of the node there."""
    from isolation_monitor.bringup import bringup
    from isolation_monitor.status_names import IDENTIFIER_STATUS_NAME

    if params is None:
        params = (f"rate_hz:={rate:.1f}", "sensor_reliable:=true", f"qos_depth:={DEPTH}", f"window_s:={window_s:.1f}",
                  "worker:=process")
    args = [sys.executable, "-m", "isolation_monitor.ros.identifier_node", "--ros-args", "-r",
            "__node:=bench_identifier", "-p", "autostart:=true"]
    for p in params:
        args += ["-p", p]
    ident = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    spy = None
    try:
        with bringup(["probe"], name_suffix="_bench") as suite:
            probe = suite.node("probe")

            def status():
                return probe.statuses.get(IDENTIFIER_STATUS_NAME)

            suite.wait_until(lambda: status() is not None, 30)
            time.sleep(2.0)
            rss0 = _rss_mb(ident.pid)
            pub = subprocess.Popen([sys.executable, __file__, "--publisher", str(rate), str(duration)],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            if profile:
                fmt = "raw" if profile.endswith(".txt") else "flamegraph"
                spy = subprocess.Popen(["py-spy", "record", "--subprocesses", "-r", "50", "-o", profile, "-f", fmt,
                                        "-d", str(int(duration)), "-p", str(ident.pid)],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            cpu0, wall0 = _cpu_s(ident.pid), time.monotonic()
            pub_out, _ = pub.communicate(timeout=duration + 60)
            cpu1, wall1 = _cpu_s(ident.pid), time.monotonic()
            rss1, node_rss = _rss_mb(ident.pid), _rss_mb(ident.pid, children=False)
            expected = int(rate * duration)
            suite.wait_until(lambda: all(int(status().values.get(f"A{i} messages", 0)) >= expected
                                         for i in range(1, 5)), 10)
            st = status()
            got = [int(st.values.get(f"A{i} messages", 0)) for i in range(1, 5)]
            return {"rate": rate, "msgs_per_s": 4 * rate, "expected": expected, "received": got,
                    "lost_pct": 100.0 * (1 - sum(got) / (4 * expected)), "dropped": int(st.values["dropped samples"]),
                    "windows": int(st.values["windows"]), "cpu_pct": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
                    "rss_start_mb": rss0, "rss_end_mb": rss1, "node_rss_mb": node_rss,
                    "publisher": pub_out.strip().splitlines()[-1:]}
    finally:
        if spy is not None:
            spy.wait(timeout=duration + 30)
        ident.send_signal(2)
        try:
            ident.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            ident.kill()
            ident.communicate()


def footprint(runs: int, duration: float, profile: str | None, window_s: float | None) -> int:
    """The identifier beside shaker control: 4 x 200 Hz, default parameters; median CPU of `runs` runs.
    `window_s`: shorter windows, so identification (once per window step) happens within the runs."""
    params = () if window_s is None else (f"window_s:={window_s:.1f}",)
    what = "default parameters" if window_s is None else f"default parameters but {window_s:g} s windows"
    print(f"identifier footprint: 4 sensors x 200 Hz from another process, {what}, {duration:g} s per "
          f"run, {runs} runs (load average {os.getloadavg()[0]:.1f})")
    results = []
    for k in range(runs):
        r = run_rate(200.0, duration, 600.0, params=params, profile=profile if k == 0 else None)
        results.append(r)
        print(f"  run {k + 1}: CPU {r['cpu_pct']:5.1f} % of a core, lost {r['lost_pct']:.3f} % "
              f"({sum(r['received'])}/{4 * r['expected']}), windows {r['windows']}, RSS {r['rss_start_mb']:.0f} -> "
              f"{r['rss_end_mb']:.0f} MB with the worker ({r['node_rss_mb']:.0f} MB the node alone)", flush=True)
    cpu = float(np.median([r["cpu_pct"] for r in results]))
    lost = max(r["lost_pct"] for r in results)
    rss = float(np.median([r["rss_end_mb"] for r in results]))
    node = float(np.median([r["node_rss_mb"] for r in results]))
    print(f"median CPU {cpu:.1f} % of one core (target <= 10 %), worst loss {lost:.3f} %, median RSS {rss:.0f} MB "
          f"with the worker, {node:.0f} MB the node alone")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="1 and 2 kHz for 12 s each (< 60 s)")
    parser.add_argument("--footprint", action="store_true",
                        help="4 sensors x 200 Hz, the identifier's default parameters: CPU and memory beside shaker "
                             "control")
    parser.add_argument("--runs", type=int, default=3, help="with --footprint: runs (median reported)")
    parser.add_argument("--duration", type=float, default=60.0, help="with --footprint: seconds per run")
    parser.add_argument("--profile", metavar="SVG", help="with --footprint: py-spy flame graph of the first run "
                        "(.txt: raw collapsed stacks)")
    parser.add_argument("--window", type=float, default=None, metavar="S",
                        help="with --footprint: identification window (default: the node's 600 s)")
    parser.add_argument("--publisher", nargs=2, type=float, metavar=("RATE", "DURATION"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publisher:
        publisher_main(*args.publisher)
        return 0
    if args.footprint:
        return footprint(args.runs, args.duration, args.profile, args.window)
    rates, duration, window = (([1000.0, 2000.0], 12.0, 5.0) if args.quick
                               else ([1000.0, 2000.0, 3000.0, 4000.0], 40.0, 20.0))
    print(f"identifier load: 4 sensors, RELIABLE depth {DEPTH}, identification window {window:g} s "
          f"(so windows are identified during the run), {duration:g} s per rate")
    for rate in rates:
        r = run_rate(rate, duration, window)
        print(f"  {r['msgs_per_s']:6.0f} msg/s: lost {r['lost_pct']:6.3f} % "
              f"({sum(r['received'])}/{4 * r['expected']}), "
              f"dropped rows {r['dropped']}, windows {r['windows']}, identifier CPU {r['cpu_pct']:5.1f} % of a core, "
              f"RSS {r['rss_start_mb']:.0f} -> {r['rss_end_mb']:.0f} MB  {r['publisher']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
