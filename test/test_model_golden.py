"""Same numbers on every machine: the reference facility's model and a short seeded simulation against stored
values, to 1e-9 relative whatever BLAS kernel or thread count OpenBLAS picks (never set OPENBLAS_* to get there).

Relative is per array, against the array's own scale (a zero that rounds to 1e-20 is not a relative error of 1):
|got - want| <= 1e-9 x max|want|; the simulated samples per channel against that channel's vibration (its
samples less their mean, as gravity on z would otherwise hide the vibration under 9.81 m/s²).
Regenerate after an intended change of the model or the simulator: `python test/test_model_golden.py` (then
review why the numbers moved, and commit test/data/reference_golden.npz).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.oma.worker import single_threaded_blas
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.io.config import default_facility_path, load_facility

GOLDEN = Path(__file__).parent / "data" / "reference_golden.npz"
RTOL = 1e-9
SIM_SECONDS, SIM_RATE, SIM_SEED = 4.0, 100.0, 3


def figures(model: RigidBodyModel) -> dict[str, np.ndarray]:
    """Every number the golden file holds, computed now."""
    und, dmp = model.undamped_modes(), model.damped_modes()
    rec = simulate(model, SIM_SECONDS, fs=SIM_RATE, seed=SIM_SEED)
    return {
        "M": model.M, "K": model.K, "C": model.C,
        "undamped_hz": np.array([m.frequency_hz for m in und]), "undamped_shapes": np.array([m.shape for m in und]),
        "damped_hz": np.array([m.frequency_hz for m in dmp]), "damped_zeta": np.array([m.damping_ratio for m in dmp]),
        "damped_shapes": np.array([m.shape for m in dmp]),
        "sim_t": rec.t, "sim_data": rec.data,
    }


def assert_same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert set(got) == set(want)
    for key, w in want.items():
        g = got[key]
        assert g.shape == w.shape, key
        # the simulated samples per channel, against the channel's vibration
        scale = np.max(np.abs(w - w.mean(axis=0)), axis=0) if key == "sim_data" else np.max(np.abs(w))
        err = np.max(np.abs(g - w) / scale)
        assert err <= RTOL, f"{key}: off by {err:.2e} of its scale (allowed {RTOL:g})"


@pytest.fixture(scope="module")
def reference_model() -> RigidBodyModel:
    return RigidBodyModel.from_facility(load_facility(default_facility_path()))


def test_model_and_simulation_match_the_stored_values(reference_model):
    with np.load(GOLDEN) as stored:
        want = {k: stored[k] for k in stored.files}
    assert_same(figures(reference_model), want)


def test_the_numbers_do_not_depend_on_blas_threads(reference_model):
    """OpenBLAS on one thread against its default (one per core): the same numbers to 1e-9."""
    default = figures(reference_model)
    with single_threaded_blas():
        single = figures(reference_model)
    assert_same(single, default)


def test_rounding_is_not_amplified(reference_model):
    """What another BLAS kernel does (other summation orders, FMA or not) is to round differently in the last
    bits: M, K, C perturbed by a few ulp (symmetric, seeded) must move no figure by more than 1e-9 of its scale,
    or a near tie (a sign convention, an ordering) would make the numbers depend on the machine."""
    rng = np.random.default_rng(0)

    def nudged(a: np.ndarray) -> np.ndarray:
        e = 4 * np.finfo(float).eps * rng.standard_normal(a.shape)
        return a * (1 + 0.5 * (e + e.T))

    m = reference_model
    other = RigidBodyModel(m.facility, m.mass_properties, nudged(m.M), nudged(m.K), nudged(m.C))
    base, moved = figures(m), figures(other)
    assert_same(moved, base)


if __name__ == "__main__":
    model = RigidBodyModel.from_facility(load_facility(default_facility_path()))
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, **figures(model))
    print(f"wrote {GOLDEN}", file=sys.stderr)
