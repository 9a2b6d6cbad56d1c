"""`isolation-monitor up`: starts the suite in one process, shows the diagnostics, stops cleanly on Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

import pytest

from isolation_monitor.status_names import IDENTIFIER_STATUS_NAME, ISOLATION_STATUS_NAME, mode_status_name

pytest.importorskip("isolation_monitor.core.oma.pipeline", reason="needs the identification core")


def test_up_simulated_shows_statuses_and_stops_on_sigint():
    cmd = [sys.executable, "-m", "isolation_monitor.cli", "up", "--simulate", "--speed", "10", "--rate", "20",
           "--window", "240", "--use-sim-time"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    seen: list[str] = []
    try:
        # until the statuses show (a fixed sleep was too short on a loaded machine), at most 60 s
        timer = threading.Timer(60.0, proc.send_signal, (signal.SIGINT,))
        timer.start()
        for line in proc.stdout:
            seen.append(line)
            if IDENTIFIER_STATUS_NAME in "".join(seen[-40:]) and "mode 1 (pitch)" in "".join(seen[-40:]):
                break
        timer.cancel()
        assert proc.poll() is None, "".join(seen) + proc.communicate()[0]
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=20)
        out = "".join(seen) + rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
    assert ISOLATION_STATUS_NAME in out and mode_status_name(1, "pitch") in out
    assert IDENTIFIER_STATUS_NAME in out and "stopping" in out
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
