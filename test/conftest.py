"""Test isolation: ROS traffic stays on this host and on a domain of this test process only."""
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# A domain per test process, so concurrent CI runs or developers' shells never see each other.
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.io.config import default_facility_path, load_facility


@pytest.fixture(scope="session")
def model() -> RigidBodyModel:
    """The bundled reference facility's model (the paper's 350 t block), built once for the whole run."""
    return RigidBodyModel.from_facility(load_facility(default_facility_path()))


@pytest.fixture(scope="session")
def localiser(model: RigidBodyModel):
    """The diagnosis' Localiser of the reference model (its hypothesis family), built once for the whole run."""
    from isolation_monitor.core.monitor.localise import Localiser

    return Localiser(model)
