"""rigid_body_model: publishes the facility's predicted modes (latched) and republishes when the payload changes.

A managed node: configure builds the model, activate publishes it (and every change while active).

    ros2 run isolation_monitor rigid_body_model --ros-args -p facility_file:=my_facility.yaml \
        -p payload_mass_kg:=1200.0 -p payload_position_m:="[0.0, 0.0, 5.5]"
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np
from std_msgs.msg import Float64MultiArray

from ..core import limits
from ..core.model.facility import Body, Facility
from ..core.model.rigid_body import RigidBodyModel
from ..io.config import default_facility_path, load_facility
from ..io.layout import predicted_table
from ..topics import PREDICTED_TOPIC
from .common import LATCHED_QOS, ParamSpec, ShellNode, nonnegative, require, run_node, topic_names, within
from .convert import table_to_msg

FACILITY_PARAM = ParamSpec("facility_file", "", "facility YAML file; empty: the bundled 350 t reference facility")


def facility_from_param(path: str) -> Facility:
    """Load the facility a `facility_file` parameter names (ConfigError/FacilityError on a bad file)."""
    return load_facility(path or default_facility_path())


def with_payload(facility: Facility, mass_kg: float, position_m, inertia_kgm2) -> Facility:
    """The facility with an extra rigid payload body (none when mass_kg is 0)."""
    if mass_kg <= 0:
        return facility
    body = Body("payload", float(mass_kg), np.asarray(position_m, float), np.diag(np.asarray(inertia_kgm2, float)))
    return facility.with_bodies((*facility.bodies, body))


class RigidBodyModelNode(ShellNode):
    """Loads the facility, adds the configured payload, publishes the predicted modes table."""

    DEFAULT_NAME = "rigid_body_model"
    PARAMS = (
        FACILITY_PARAM,
        ParamSpec("payload_mass_kg", 0.0, "added payload mass on the block, kg (0: none)", low=0.0,
                  high=limits.BODY_MASS_KG.high),
        ParamSpec("payload_position_m", [0.0, 0.0, 0.0], "payload centre of gravity [x, y, z], m, facility frame"),
        ParamSpec("payload_inertia_kgm2", [0.0, 0.0, 0.0],
                  "payload principal inertia about its own CG [Ixx, Iyy, Izz], kg·m² (0: point mass)"),
        ParamSpec("predicted_topic", PREDICTED_TOPIC, "topic of the predicted modes (Float64MultiArray, latched)",
                  read_only=True),
    )

    def __init__(self, name: str | None = None, **kwargs: Any) -> None:
        self.model: RigidBodyModel | None = None
        self._pub = None
        super().__init__(name or self.DEFAULT_NAME, **kwargs)

    def _build(self, values: Mapping[str, Any]) -> RigidBodyModel:
        facility = facility_from_param(values["facility_file"])
        return RigidBodyModel.from_facility(with_payload(facility, values["payload_mass_kg"],
                                                         values["payload_position_m"],
                                                         values["payload_inertia_kgm2"]))

    def validate(self, values: Mapping[str, Any]) -> None:
        nonnegative(values, "payload_mass_kg")
        if values["payload_mass_kg"]:  # 0: no payload
            within(values, limits.BODY_MASS_KG, "payload_mass_kg")
        for key, limit in (("payload_position_m", limits.POSITION_M), ("payload_inertia_kgm2", limits.INERTIA_KGM2)):
            v = values[key]
            require(len(v) == 3 and all(math.isfinite(x) for x in v), f"{key} must be 3 finite numbers, got {v!r}")
            for x in v:
                limit.check(x, key)
        require(min(values["payload_inertia_kgm2"]) >= 0, "payload_inertia_kgm2 must not be negative")
        topic_names(values, "predicted_topic")
        self._build(values)  # the facility must load and the model must be restrained

    def configure(self, values: Mapping[str, Any]) -> None:
        self.model = self._build(values)

    def activate(self, values: Mapping[str, Any]) -> None:
        self._pub = self.create_publisher(Float64MultiArray, values["predicted_topic"], LATCHED_QOS)
        self._publish()

    def deactivate(self) -> None:
        if self._pub is not None:
            self.destroy_publisher(self._pub)
            self._pub = None

    def cleanup(self) -> None:
        self.model = None

    def apply(self, values: Mapping[str, Any], changed: set[str]) -> None:
        self.model = self._build(values)
        if self.active:
            self._publish()

    def _publish(self) -> None:
        modes = self.model.damped_modes()
        self._pub.publish(table_to_msg(predicted_table(modes, self.model.sensor_map(),
                                                       self.model.facility.sensor_names)))
        summary = ", ".join(f"{m.frequency_hz:.3f} Hz {m.label}" for m in modes)
        self.get_logger().info(f"predicted modes of {self.model.facility.name} "
                               f"({self.model.mass_properties.mass:.0f} kg, {self.model.facility.describe_model()}): "
                               f"{summary}")


def main(args: list[str] | None = None) -> int:
    return run_node(RigidBodyModelNode, args)


if __name__ == "__main__":
    sys.exit(main())
