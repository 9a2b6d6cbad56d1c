"""Builders shared by the diagnosis tests (no tests here): the reference model and its localiser, built once."""

from functools import cache

from isolation_monitor.core.diagnosis import Localiser
from isolation_monitor.core.model import RigidBodyModel
from isolation_monitor.io.config import default_facility_path, load_facility


@cache
def reference_model() -> RigidBodyModel:
    return RigidBodyModel.from_facility(load_facility(default_facility_path()))


@cache
def reference_localiser() -> Localiser:
    return Localiser(reference_model())
