"""`isolation-monitor up`: starts the suite in one process, shows the diagnostics, stops cleanly on Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("isolation_monitor.core.oma.pipeline", reason="needs the identification core")


def test_up_simulated_shows_statuses_and_stops_on_sigint():
    cmd = [sys.executable, "-m", "isolation_monitor.cli", "up", "--simulate", "--speed", "10", "--rate", "20",
           "--window", "240", "--use-sim-time"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    try:
        time.sleep(8.0)
        assert proc.poll() is None, proc.communicate()[0]
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
    assert "isolation_monitor: isolation" in out and "isolation_monitor: mode 1 (pitch)" in out
    assert "isolation_monitor: identifier" in out and "stopping" in out


def test_up_bad_option_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "up", "--simulate", "--speed", "0"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("isolation-monitor up: error: --speed")
    assert len(proc.stderr.strip().splitlines()) == 1
