"""Live vs offline, deterministic: the same recording through the live nodes' translations and through `analyze`
gives identical windows, statuses, diagnoses and history rows.

No DDS timing is compared: the nodes are built in a private context and their callbacks are called directly
with real messages (raw Imu CDR from the bag into the identifier's reception lists and its pump, the window JSON
it publishes into the deviation_monitor's window callback, the model's predicted-modes message into its
predicted callback). What is compared is what each path computed.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.service import Graded
from isolation_monitor.core.oma.pipeline import PipelineConfig
from isolation_monitor.core.oma.shaker import RUNNING_TAG
from isolation_monitor.core.results import Level
from isolation_monitor.io.config import default_facility_path, load_facility, share_dir
from isolation_monitor.io.history import History
from isolation_monitor.io.layout import predicted_table
from isolation_monitor.io.schema import window_to_dict, window_to_json
from isolation_monitor.offline import Hooks, Options, analyze
from isolation_monitor.ros.common import init_context
from isolation_monitor.ros.convert import table_to_msg
from isolation_monitor.ros.identifier_node import ModalIdentifierNode
from isolation_monitor.ros.monitor_node import DeviationMonitorNode
from isolation_monitor.topics import absolute

BAGS = share_dir() / "bags"
FLOOR_FILE = share_dir() / "config" / "facilities" / "spacecraft_shaker_350t_floor.yaml"


@contextmanager
def nodes(*specs: tuple[type, str, dict]) -> Iterator[list]:
    """Nodes in a private context, never spun: the test calls their callbacks itself."""
    ctx = init_context(["live_offline"])
    made: list = []
    try:
        for cls, name, params in specs:
            made.append(cls(name, context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in
                                                                     {"autostart": True, **params}.items()]))
            made[-1].start()  # configure and activate (managed nodes; autostart is false by default)
        yield made
    finally:
        for node in made:
            getattr(node, "close", lambda: None)()
            node.destroy_node()
        ctx.try_shutdown()


def offline(bag: Path, model: RigidBodyModel, config: PipelineConfig, history: Path) -> list[Graded]:
    """`analyze`'s path: the bag through WindowStream and MonitorService, graded windows as they come."""
    graded: list[Graded] = []
    with History(history, model.facility.name) as h:
        analyze(bag, model, config, Options(reference="model"), hooks=Hooks(on_window=graded.append), history=h)
    return graded


def monitor_params(facility: Path, history: Path) -> dict:
    # fed windows only, no identifier status: sensor data not watched, so the interlock is the grading's verdict
    return {"facility_file": str(facility), "diagnosis_reference": "model", "history_file": str(history),
            "input_timeout_s": 0.0}


def grade_live(monitor: DeviationMonitorNode, model: RigidBodyModel, texts: Sequence[str]) -> list[tuple]:
    """The deviation_monitor's path: the predicted-modes message, then each window message into its callbacks."""
    monitor._on_predicted(table_to_msg(predicted_table(model.damped_modes(), model.sensor_map(),
                                                       model.facility.sensor_names)))
    out = []
    for text in texts:
        n = monitor.windows
        monitor._on_window(String(data=text))
        assert monitor.windows == n + 1, "the window was refused"
        out.append((monitor.statuses, monitor.isolation_ok, monitor.diagnosis))
    return out


def assert_same_grading(graded: Sequence[Graded], live: Sequence[tuple], history_a: Path, history_b: Path,
                        facility: str) -> None:
    for g, (statuses, ok, diagnosis) in zip(graded, live, strict=True):
        assert statuses == g.statuses
        assert ok is g.isolation_ok
        assert repr(diagnosis) == repr(g.diagnosis)  # repr: NaN fields compare unequal
    with History(history_a, facility) as a, History(history_b, facility) as b:
        assert len(a) == len(graded) and a.documents() == b.documents()
        assert a.diagnoses() == b.diagnoses()


@pytest.mark.parametrize(("bag", "facility", "window_s"), [
    ("degraded_S07.mcap", default_facility_path(), 600.0),  # a support change: diagnosis 'support', ERROR
    ("shaker_run", FLOOR_FILE, 300.0),  # floor sensors and the shaker: measured isolation, effectiveness, tags
])
def test_analyze_and_the_deviation_monitor_grade_the_same_windows_identically(tmp_path, bag, facility, window_s):
    model = RigidBodyModel.from_facility(load_facility(facility))
    config = PipelineConfig(window_s=window_s)
    graded = offline(BAGS / bag, model, config, tmp_path / "offline.sqlite")
    assert len(graded) >= 3
    if model.facility.floor_sensors:  # graded on a measured isolation during a shaker test
        assert any(RUNNING_TAG in g.window.tags and g.window.isolation is not None for g in graded)
    else:  # not all trivially OK
        assert any(s.level > Level.OK for g in graded for s in g.statuses)
    texts = [window_to_json(g.window, model.sensor_map()) for g in graded]  # what modal_identifier publishes
    with nodes((DeviationMonitorNode, "live_offline_monitor", monitor_params(facility, tmp_path / "live.sqlite"))) \
            as (monitor,):
        live = grade_live(monitor, model, texts)
    assert_same_grading(graded, live, tmp_path / "offline.sqlite", tmp_path / "live.sqlite", model.facility.name)


def raw_messages(bag: Path, topics: Sequence[str]) -> list[tuple[int, int, bytes]]:
    """(sensor index, bag time ns, raw Imu CDR) of the facility's sensors, in bag order."""
    index = {t: i for i, t in enumerate(topics)}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in index]
        return [(index[c.topic], t, raw) for c, t, raw in reader.messages(connections=conns)]


def test_the_same_samples_through_the_live_chain_and_analyze_give_the_same_windows_and_grading(tmp_path):
    """Raw Imu messages into modal_identifier's reception in 0.1 s batches (as its pump takes them from DDS), its
    window JSON into the deviation_monitor; against `analyze` of the same bag."""
    bag = BAGS / "degraded_S07.mcap"
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    graded = offline(bag, model, PipelineConfig(), tmp_path / "offline.sqlite")
    ident = {"rate_hz": 25.0, "window_s": 600.0, "overlap": 0.5, "worker": "thread", "pump_period_s": 3600.0,
             "qos_depth": 10, "max_backlog_s": 86400.0}  # the test pumps; no row is dropped however fast it feeds
    specs = [(ModalIdentifierNode, "live_offline_identifier", ident),
             (DeviationMonitorNode, "live_offline_monitor", monitor_params(default_facility_path(),
                                                                           tmp_path / "live.sqlite"))]
    with nodes(*specs) as (identifier, monitor):
        messages = raw_messages(bag, [absolute(s.topic) for s in model.facility.all_sensors])
        step = 100_000_000  # 0.1 s of bag time per pump
        t_end = messages[0][1] + step
        batches: list[list[bytes]] = [[] for _ in model.facility.all_sensors]
        for sensor, t, raw in messages:
            if t >= t_end:
                identifier.ingest(batches)
                batches = [[] for _ in batches]
                t_end += step
            batches[sensor].append(raw)
        identifier.ingest(batches)
        deadline = time.monotonic() + 120.0  # waiting for the worker thread to finish, not comparing timing
        while identifier.stream.counts.pending_rows and time.monotonic() < deadline:
            time.sleep(0.05)
            identifier.ingest([])
        assert not identifier.errors
        windows = list(identifier.windows)
        # The live aligner releases a row once 1 s newer data arrived (offline: at the end of the bag), so a
        # window ending with the recording may stay open live.
        assert 2 <= len(windows) <= len(graded)
        for w_live, g in zip(windows, graded, strict=False):
            assert window_to_dict(w_live) == window_to_dict(g.window)
        live = grade_live(monitor, model, [window_to_json(w, model.sensor_map()) for w in windows])
    for g, (statuses, ok, diagnosis) in zip(graded, live, strict=False):
        assert statuses == g.statuses and ok is g.isolation_ok and repr(diagnosis) == repr(g.diagnosis)
    with History(tmp_path / "offline.sqlite", model.facility.name) as a, \
            History(tmp_path / "live.sqlite", model.facility.name) as b:
        assert a.documents()[:len(live)] == b.documents()
        assert a.diagnoses()[:len(live)] == b.diagnoses()
    assert np.isfinite([m.frequency_hz for w in windows for m in w.modes]).all()
