"""simulator: publishes the simulated facility's accelerometers as sensor_msgs/Imu, in real time or faster.

    ros2 run isolation_monitor simulator --ros-args -p speed:=10.0 -p publish_clock:=true \
        -p faults:="['S07:kz=0.6']"

Pacing runs on the steady (wall) clock whatever use_sim_time says, because with `publish_clock` this node is
the clock: it then publishes /clock at the time of the newest sample and stamps messages on that time line
(starting at `clock_start_s`); without it, messages are stamped on the node's clock at start-up plus sample time.

Simulated data must never drive a facility's real interlock: the node announces itself on
`isolation_monitor/sim_truth` (latched; the identifier then tags every window `simulated`), and it refuses to
publish where other publishers already serve its sensor topics (real sensors are live): checked at configure and
every second while active. Run it in its own namespace (`--ros-args -r __ns:=/sim`; `up --simulate` does).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from ..core import limits
from ..core.errors import ConfigError
from ..core.frames import sensor_frame
from ..core.model.rigid_body import RigidBodyModel
from ..io.imu_cdr import ImuEncoder
from ..topics import CLOCK_TOPIC, SIM_TRUTH_TOPIC
from .common import LATCHED_QOS, ParamSpec, ShellNode, nonnegative, positive, require, run_node, sensor_qos, within
from .model_node import FACILITY_PARAM, facility_from_param

_MAX_BACKLOG_S = 2.0  # of data time: beyond this behind schedule, skip ahead instead of bursting


def build_simulation(values: Mapping[str, Any]):
    """The core Simulator for these parameter values, faults included; ConfigError on bad values."""
    from ..core.sim.faults import parse_faults
    from ..core.sim.simulate import Simulator

    facility = facility_from_param(values["facility_file"])
    faults = parse_faults([f for f in values["faults"] if f.strip()], facility)
    return Simulator(RigidBodyModel.from_facility(facility), values["rate_hz"], seed=int(values["seed"]),
                     faults=faults)


class SimulatorNode(ShellNode):
    """Thin shell around core.simulate: pulls chunks ahead of time, publishes them on schedule."""

    DEFAULT_NAME = "simulator"
    PARAMS = (
        FACILITY_PARAM,
        ParamSpec("rate_hz", 200.0, "accelerometer output rate, Hz", low=1.0, high=5000.0),
        ParamSpec("speed", 1.0, "speed-up over real time (10.0 = ten simulated seconds per wall second)", low=0.001,
                  high=1000.0),
        ParamSpec("publish_clock", False, "publish /clock (the simulated time line) for use_sim_time nodes",
                  read_only=True),
        ParamSpec("clock_start_s", 1000.0, "simulated time of the first sample when publish_clock is on, s",
                  low=0.0, high=4e9),
        ParamSpec("seed", 0, "random seed of the excitation and sensor noise", low=0, high=2**31 - 1),
        ParamSpec("duration_s", 0.0, "stop publishing after this much simulated time, s (0: run until stopped)",
                  low=0.0, high=1e9),
        ParamSpec("faults", Parameter.Type.STRING_ARRAY,
                  "fault specs as for `isolation-monitor simulate --fault`, e.g. ['S07:kz=0.6']"),
        ParamSpec("mute", Parameter.Type.STRING_ARRAY,
                  "sensors that publish nothing at all (an unplugged cable), e.g. ['A3']"),
        ParamSpec("sensor_reliable", True, "publish sensors RELIABLE (REP-2003: sensor publishers reliable, so "
                  "both reliable and best-effort subscribers match; false: the sensor-data best-effort QoS)",
                  read_only=True),
        ParamSpec("qos_depth", 0, "history depth of the sensor publishers (0: the profile's default)",
                  read_only=True, limit=limits.QOS_DEPTH),
        ParamSpec("chunk_s", 0.5, "simulated seconds computed ahead per step of the core simulator, s", low=0.01,
                  high=60.0),
        ParamSpec("sim_truth_topic", SIM_TRUTH_TOPIC, "where the simulator announces itself and its truth (latched "
                  "std_msgs/String JSON)", read_only=True),
    )

    def __init__(self, name: str | None = None, **kwargs: Any) -> None:
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.published = 0
        self.finished = False
        self.refused: str | None = None  # why it stopped publishing (real publishers on its topics)
        self._timer = self._check_timer = self._clock_pub = self._truth_pub = None
        self._pubs: list = []
        self._sim = None
        self._sim_t = 0.0
        super().__init__(name or self.DEFAULT_NAME, **kwargs)

    # -- parameters ----------------------------------------------------------------------------------------
    def validate(self, values: Mapping[str, Any]) -> None:
        positive(values, "rate_hz", "speed", "chunk_s")
        nonnegative(values, "duration_s", "clock_start_s", "qos_depth")
        require(values["seed"] >= 0, f"seed must be >= 0, got {values['seed']}")
        require(values["rate_hz"] <= 5000.0, f"rate_hz above 5000 Hz is not supported, got {values['rate_hz']}")
        within(values, limits.PERIOD_S, "chunk_s")
        within(values, limits.QOS_DEPTH, "qos_depth")
        if values["duration_s"]:  # 0: run until stopped
            within(values, limits.DURATION_S, "duration_s")
        require(values["speed"] <= 1e4, f"speed above x10000 is not supported, got {values['speed']}")
        facility = facility_from_param(values["facility_file"])
        if self.configured and values["facility_file"] != self.get_parameter("facility_file").value:
            require([(s.name, s.topic) for s in facility.all_sensors]
                    == [(s.name, s.topic) for s in self._facility.all_sensors],
                    "a new facility_file must have the same sensors and topics (reload_facility otherwise)")
        names = [s.name for s in facility.all_sensors]
        unknown = [m for m in values["mute"] if m not in names]
        require(not unknown, f"mute names unknown sensors {unknown}; sensors are {', '.join(names)}")
        build_simulation(values)  # the facility loads, the faults parse, the rate suits the simulator

    def apply(self, values: Mapping[str, Any], changed: set[str]) -> None:
        self._set(values, restart=bool(changed - {"speed", "duration_s", "mute"}))

    def _set(self, values: Mapping[str, Any], restart: bool) -> None:
        self.speed = float(values["speed"])
        self.duration_s = float(values["duration_s"])
        names = [s.name for s in self._facility.all_sensors]
        self._muted = {names.index(m) for m in values["mute"]}
        if restart or self._sim is None:
            self._facility = facility_from_param(values["facility_file"])  # same sensors and topics (validated)
            self._sim = build_simulation(values)
            self._chunk_n = max(1, round(values["chunk_s"] * values["rate_hz"]))
            if values["publish_clock"]:
                self._epoch = float(values["clock_start_s"])
            else:
                self._epoch = self.get_clock().now().nanoseconds * 1e-9
            self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
            self._next_idx: list[int] = []
            self._sim_t = 0.0  # simulated time published so far
            self.finished = False
            self.get_logger().info(f"simulating {self._facility.name} at {values['rate_hz']:g} Hz, "
                                   f"speed x{self.speed:g}" + (f", faults {values['faults']}"
                                                               if values["faults"] else ""))
            if self._truth_pub is not None:
                self._announce(values)
        self._anchor_wall = self._steady.now().nanoseconds * 1e-9
        self._anchor_sim = self._sim_t
        if self.active:
            self._start_timer(values)

    # -- lifecycle -----------------------------------------------------------------------------------------
    def configure(self, values: Mapping[str, Any]) -> None:
        self._facility = facility_from_param(values["facility_file"])
        self.refused = None
        live = self._live_topics(own=0)
        if live:
            raise ConfigError(f"refusing to simulate: {live}; the facility's real sensors are live here. Run the "
                              f"simulation in its own namespace (--ros-args -r __ns:=/sim)")
        self._encoders = [ImuEncoder(sensor_frame(s)) for s in self._facility.all_sensors]  # core/frames.py
        self._truth_pub = self.create_publisher(String, values["sim_truth_topic"], LATCHED_QOS)
        self._sim = None
        self._set(values, restart=True)

    def activate(self, values: Mapping[str, Any]) -> None:
        qos = sensor_qos(values["sensor_reliable"], values["qos_depth"])
        # block sensors, then floor sensors (the SimChunk.messages numbering)
        self._pubs = [self.create_publisher(Imu, s.topic, qos) for s in self._facility.all_sensors]
        self._clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, 10) if values["publish_clock"] else None
        self._anchor_wall = self._steady.now().nanoseconds * 1e-9
        self._anchor_sim = self._sim_t
        self._start_timer(values)
        self._check_timer = self.create_timer(1.0, self._check_live, clock=self._steady)

    def deactivate(self) -> None:
        for timer in (self._timer, self._check_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._timer = self._check_timer = None
        for pub in (*self._pubs, *([self._clock_pub] if self._clock_pub is not None else [])):
            self.destroy_publisher(pub)
        self._pubs, self._clock_pub = [], None

    def cleanup(self) -> None:
        if self._truth_pub is not None:
            self.destroy_publisher(self._truth_pub)
            self._truth_pub = None
        self._sim = None

    def _start_timer(self, values: Mapping[str, Any]) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        period = max(1.0 / (values["rate_hz"] * self.speed), 0.001)
        self._timer = self.create_timer(period, self._tick, clock=self._steady)

    def _announce(self, values: Mapping[str, Any]) -> None:
        """The truth document on sim_truth: this is a simulation, of what, with which faults."""
        from ..io.bagwrite import truth_document

        doc = truth_document(self._sim, float(values["duration_s"]), int(self._epoch * 1e9),
                             {"node": self.get_fully_qualified_name()})
        self._truth_pub.publish(String(data=json.dumps(doc)))

    def _live_topics(self, own: int) -> str:
        """Which sensor topics have publishers besides this node's `own` (one each once active), as text."""
        busy = [f"{self.resolve_topic_name(s.topic)} has {n - own} other publisher(s)"
                for s in self._facility.all_sensors if (n := self.count_publishers(s.topic)) > own]
        return "; ".join(busy)

    def _check_live(self) -> None:
        live = self._live_topics(own=1)
        if live and not self.finished:
            self.finished = True
            self.refused = f"stopped: {live} (real sensors?); run the simulation in its own namespace"
            self.get_logger().error(self.refused)

    # -- publishing ----------------------------------------------------------------------------------------
    def _refill(self) -> None:
        chunk = self._sim.step(self._chunk_n)
        msgs = [chunk.messages(i) for i in range(len(self._pubs))]
        self._pending = [(m.send_t, m.stamp, m.xyz) for m in msgs]
        self._next_idx = [0] * len(self._pubs)
        self._chunk_end = float(chunk.t[-1]) + 1.0 / self._sim.fs

    def _tick(self) -> None:
        if self.finished:
            return
        wall = self._steady.now().nanoseconds * 1e-9
        target = self._anchor_sim + (wall - self._anchor_wall) * self.speed
        if self.duration_s > 0:
            target = min(target, self.duration_s)
        if target - self._sim_t > _MAX_BACKLOG_S:  # stalled (debugger, overload): resynchronise
            self._anchor_wall, self._anchor_sim = wall, self._sim_t
            target = self._sim_t
        while True:
            if not self._pending:
                self._refill()
            exhausted = True
            for k, (send_t, stamps, xyz) in enumerate(self._pending):
                i0 = self._next_idx[k]
                i1 = int(np.searchsorted(send_t, target, side="right"))
                if i1 > i0 and k not in self._muted:
                    for buf in self._encoders[k].encode_many(stamps[i0:i1] + self._epoch, xyz[i0:i1]):
                        self._pubs[k].publish(buf)
                    self.published += i1 - i0
                self._next_idx[k] = max(i0, i1)
                exhausted = exhausted and i1 >= len(send_t)
            if not (exhausted and self._chunk_end <= target):
                break
            self._refill()
        self._sim_t = target
        if self._clock_pub is not None:
            msg = ClockMsg()
            ns = round((self._epoch + target) * 1e9)
            msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
            self._clock_pub.publish(msg)
        if self.duration_s > 0 and target >= self.duration_s:
            self.finished = True
            self.get_logger().info(f"finished: {self.duration_s:g} s simulated, {self.published} messages")

    @property
    def sim_time_s(self) -> float:
        """Simulated seconds published so far."""
        return self._sim_t


def main(args: list[str] | None = None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
