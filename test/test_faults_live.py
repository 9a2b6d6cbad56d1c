"""Fault campaign, live: a recording whose clocks step back 120 s replayed over DDS into modal_identifier nodes,
one pumping every 0.1 s and one stalled to 1.5 s per pump (docs/reliability.md). Real processes: `replay` is a
child process, the nodes run in this one."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from fault_bags import FACILITY, T0, write_faulty_bag

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.oma.stream import CLOCK_BACK
from isolation_monitor.io.config import default_facility_path
from isolation_monitor.status_names import IDENTIFIER_STATUS_NAME

FS, DURATION_S, STEP_AT_S, STEP_S = 25.0, 600.0, 300.0, 120.0
CLI = [sys.executable, "-m", "isolation_monitor.cli"]


def test_a_live_clock_step_back_is_counted_and_a_stalled_pump_loses_nothing(tmp_path):
    bag = write_faulty_bag(tmp_path / "back", fs=FS, duration_s=DURATION_S,
                           stamps=lambda k, t: np.where(t >= T0 + STEP_AT_S, t - STEP_S, t))
    # the replay runs at 20x: the aligner's 1 s budget for a late sensor is 20 s of data here (else 50 ms of a
    # loaded machine's delivery jitter drop samples as late, which is not what this test is about)
    common = {"facility_file": str(default_facility_path()), "rate_hz": FS, "window_s": 150.0,
              "sensor_reliable": True, "qos_depth": 10000, "worker": "thread", "max_delay_s": 20.0}
    specs = [NodeSpec("identifier", parameters=common),
             NodeSpec("identifier", name="modal_identifier_stalled", parameters={**common, "pump_period_s": 1.5}),
             NodeSpec("probe")]
    with bringup(specs, name_suffix="_faults_live") as suite:
        live, stalled, probe = (suite.node("identifier"), suite.node("modal_identifier_stalled_faults_live"),
                                suite.node("probe"))
        proc = subprocess.run([*CLI, "replay", str(bag), "--rate", "20", "--wait", "10"], capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        total = 4 * round(DURATION_S * FS)
        assert suite.wait_until(lambda: int(live.received.sum()) == total == int(stalled.received.sum()), 30.0)
        assert suite.wait_until(lambda: live.stream.counts.pending_rows == 0 and
                                stalled.stream.counts.pending_rows == 0, 30.0)
        repeated = round(STEP_S * FS)
        for node in (live, stalled):
            c = node.stream.counts
            assert c.clock_steps == 1 and c.gaps == 0
            assert sorted(c.samples_dropped) == [(s.name, CLOCK_BACK, repeated) for s in FACILITY.sensors]
            assert all(n == 0 for _, n in c.missing_samples), c.missing_samples  # the stall NaN-ed nothing
        # the windows on either side of the step, from both nodes alike, with no sample missing in them
        assert [w.start_s for w in live.windows] == [w.start_s for w in stalled.windows]
        assert len(live.windows) >= 4 and all(w.quality.gaps == 0 for w in live.windows)
        assert all(c.gap_fraction == 0 for w in stalled.windows for c in w.quality.channels)

        def status():
            return probe.statuses.get(IDENTIFIER_STATUS_NAME)

        assert suite.wait_until(lambda: status() is not None and status().values.get("clock steps back") == "1",
                                10.0), status()
        assert status().values[f"samples dropped: {CLOCK_BACK}"] == str(4 * repeated)
