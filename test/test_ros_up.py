"""`isolation-monitor up`: starts the suite in one process, shows the diagnostics, stops cleanly on Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("isolation_monitor.core.oma.pipeline", reason="needs the identification core")


def test_up_simulated_shows_statuses_and_stops_on_sigint():
    cmd = [sys.executable, "-m", "isolation_monitor.cli", "up", "--simulate", "--speed", "10", "--rate", "20",
           "--window", "240", "--use-sim-time"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 40.0  # start-up (imports, the diagnosis' hypotheses) is slow on a busy machine
        while time.monotonic() < deadline and not any("isolation_monitor: mode 1 (pitch)" in s for s in lines):
            assert proc.poll() is None, "".join(lines)
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        reader.join(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    out = "".join(lines)
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
    assert "isolation_monitor: isolation" in out and "isolation_monitor: mode 1 (pitch)" in out
    assert "isolation_monitor: identifier" in out and "stopping" in out
    # a simulation runs in its own namespace and says so
    assert "isolation_monitor up /sim" in out and "SIMULATED" in out and "[simulated]" in out


@pytest.mark.parametrize(("args", "start"), [
    (["--simulate", "--speed", "0"], "isolation-monitor up: error: --speed"),
    (["--simulate", "--namespace", "/"], "isolation-monitor up: error: --simulate never runs in the root"),
])
def test_up_bad_option_is_one_line_exit_2(args, start):
    proc = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "up", *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith(start)
    assert len(proc.stderr.strip().splitlines()) == 1
