"""End to end, launch-free: simulator (x20, /clock) -> identifier -> monitor, in one process via bringup.

20 Hz sensors and 240 s windows keep each run near 15 s of wall time; 240 s of 20 Hz data identifies all six
modes of the reference facility within the default thresholds (seeds checked offline against core/assess).
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest

pytest.importorskip("isolation_monitor.core.oma.pipeline", reason="needs the identification core")
pytest.importorskip("isolation_monitor.core.sim.faults", reason="needs the simulator's faults")

from isolation_monitor.bringup import NodeSpec, bringup
from isolation_monitor.core.results import Level
from isolation_monitor.status_names import ISOLATION_STATUS_NAME, mode_status_name, sensor_status_name

RATE_HZ = 20.0
WINDOW_S = 240.0
SPEED = 20.0
WALL_TIMEOUT_S = 60.0


@dataclass
class Outcome:
    statuses: dict
    isolation_ok: list[bool]
    published: int
    received: list[int]
    dropped: int
    sim_time_s: float
    diagnostics_stamp_s: float


def run_chain(faults=(), mute=(), seed=5, worker="thread", suffix="") -> Outcome:
    """One window through the whole suite; the simulator stops just after it so reception can be counted."""
    sim = {"rate_hz": RATE_HZ, "speed": SPEED, "publish_clock": True, "faults": list(faults), "mute": list(mute),
           "seed": seed, "sensor_reliable": True, "qos_depth": 10000, "duration_s": WINDOW_S + 5.0}
    ident = {"rate_hz": RATE_HZ, "window_s": WINDOW_S, "sensor_reliable": True, "qos_depth": 10000,
             "worker": worker}
    # a simulation suite: its own namespace (and /clock), a monitor that accepts simulated data
    monitor = {"stale_timeout_s": 3 * WINDOW_S, "accept_simulated": True}
    specs = [NodeSpec("simulator", parameters=sim), NodeSpec("model"), NodeSpec("identifier", parameters=ident),
             NodeSpec("monitor", parameters=monitor), NodeSpec("probe")]
    with bringup(specs, use_sim_time=True, name_suffix=suffix, namespace="/e2e") as suite:
        monitor, probe = suite.node("monitor"), suite.node("probe")
        simulator, identifier = suite.node("simulator"), suite.node("identifier")
        assert suite.wait_until(lambda: monitor.windows >= 1, WALL_TIMEOUT_S), (
            f"no window: simulated {simulator.sim_time_s:.0f} s, received {identifier.received.tolist()}, "
            f"errors {identifier.errors}")
        iso = ISOLATION_STATUS_NAME
        assert suite.wait_until(lambda: iso in probe.statuses and probe.statuses[iso].level != Level.STALE, 10.0)
        graded_ok = probe.statuses[iso].level < Level.ERROR
        assert suite.wait_until(lambda: probe.isolation_ok is graded_ok, 5.0)
        interlock = list(probe.isolation_ok_history)  # as graded (once the simulator stops, data starve it)
        assert suite.wait_until(lambda: simulator.finished, WALL_TIMEOUT_S)
        expected = simulator.published // max(1, len(simulator._pubs) - len(mute))
        suite.wait_until(lambda: min(int(identifier.received[i]) for i in range(4)
                                     if f"A{i + 1}" not in mute) >= expected, 5.0)
        return Outcome(probe.statuses, interlock, simulator.published,
                       identifier.received.tolist(), identifier.dropped_rows, simulator.sim_time_s,
                       probe.diagnostics_stamp_s)


def levels(outcome: Outcome) -> dict[str, Level]:
    return {name.split(": ", 1)[1]: st.level for name, st in outcome.statuses.items()}


def test_healthy_facility_all_ok_and_lossless():
    out = run_chain(worker="process", suffix="_healthy")
    lv = levels(out)
    modes = {k: v for k, v in lv.items() if k.startswith("mode ")}
    assert len(modes) == 6
    assert all(v == Level.OK for v in modes.values()), out.statuses
    assert all(lv[f"sensor A{i}"] == Level.OK for i in range(1, 5))
    assert lv["isolation"] == Level.OK
    assert out.isolation_ok[-1] is True
    # nothing lost between the simulator and the identifier, nothing dropped inside it
    assert sum(out.received) == out.published and out.dropped == 0
    dev = float(out.statuses[mode_status_name(1, "pitch")].values["frequency deviation (%)"])
    assert abs(dev) < 2.0
    # use_sim_time: diagnostics are stamped on the simulator's /clock (which starts at 1000 s), not wall time
    assert 1000.0 + WINDOW_S <= out.diagnostics_stamp_s <= 1000.0 + WINDOW_S + 10.0


def test_degraded_supports_error_and_nan_sensor_does_not_stop_identification():
    out = run_chain(faults=("S01:k=0.2", "S02:k=0.2", "A2:nan=0.3,burst=2"), suffix="_degraded")
    lv = levels(out)
    assert lv["mode 1 (pitch)"] == Level.ERROR  # the model predicts -13.8 % for these supports
    dev = float(out.statuses[mode_status_name(1, "pitch")].values["frequency deviation (%)"])
    assert -18.0 < dev < -9.0
    assert lv["sensor A2"] >= Level.WARN and "A2" in out.statuses[sensor_status_name("A2")].hardware_id
    assert lv["sensor A1"] == Level.OK
    assert lv["isolation"] == Level.ERROR
    assert out.isolation_ok[-1] is False


def test_bridge_opens_the_interlock_and_silent_sensor_is_reported():
    out = run_chain(faults=("bridge:at=S20,k=2e7",), mute=("A3",), suffix="_bridge")
    lv = levels(out)
    iso = out.statuses[ISOLATION_STATUS_NAME]
    assert iso.level == Level.ERROR
    assert out.isolation_ok[-1] is False
    assert lv["sensor A3"] >= Level.WARN  # silent: identified from A1, A2, A4 alone
    assert int(iso.values["modes identified"]) >= 4
    assert out.received[2] == 0


@pytest.mark.parametrize("bad", [{"speed": -1.0}, {"faults": ["S99:kz=0.5"]}, {"mute": ["A9"]}])
def test_simulator_refuses_bad_parameters_and_keeps_running(bad):
    from rclpy.parameter import Parameter

    with bringup([NodeSpec("simulator", parameters={"rate_hz": RATE_HZ})], name_suffix="_simbad") as suite:
        node = suite.node("simulator")
        (name, value), = bad.items()
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful and res.reason
        n = node.published
        assert suite.wait_until(lambda: node.published > n, 5.0)
