"""The bundled reference facility reproduces the seed paper's Table 1 ("Math Mod." column within 3 %)."""

import numpy as np
import pytest
from model_builders import frequencies, model_of, reference_mapping

from isolation_monitor.core.model.paper import MATH_TOLERANCE, REFERENCE_FACILITY_NAME, TABLE1, math_frequencies_hz
from isolation_monitor.io.config import default_facility_path, load_facility


def test_table1_is_the_papers():
    assert math_frequencies_hz() == (1.233, 1.36, 1.42, 1.882, 1.893, 2.242)
    assert [m.test_hz for m in TABLE1] == [(1.27, 1.27), (1.32, 1.32), (1.36, 1.40), (1.84, 1.84), (1.97, 1.97),
                                           (1.97, 1.97)]


def test_each_frequency_within_3_percent_of_the_math_model():
    facility = load_facility(default_facility_path())
    assert facility.name == REFERENCE_FACILITY_NAME
    ours = frequencies(model_of(reference_mapping()))
    deviation = ours / np.array(math_frequencies_hz()) - 1
    assert np.all(np.abs(deviation) < MATH_TOLERANCE), deviation


def test_reference_facility_matches_the_papers_text():
    facility = load_facility(default_facility_path())
    model = model_of(reference_mapping())
    mp = model.mass_properties
    assert mp.mass == pytest.approx(350_000.0)
    block = [b for b in facility.bodies if b.name.startswith("block")]
    assert sum(b.mass for b in block) == pytest.approx(293_000.0)
    assert len(facility.supports) == 20
    assert {tuple(s.stiffness) for s in facility.supports} == {(2.47e6, 2.47e6, 1.35e6)}  # 2470 / 1350 N/mm
    damped = [s.name for s in facility.supports if np.any(s.damping > 0)]
    assert len(damped) == 4
    xs = np.array([facility.support(n).position[0] for n in damped])
    assert np.all(np.abs(xs) == np.abs(xs).max())  # the corner systems
    assert len({round(s.position[0], 6) for s in facility.supports}) == 10  # 10 lines of 2
    assert mp.cg[0] < 0  # slip table on the −x side
    assert abs(mp.cg[2] - facility.supports[0].position[2]) < 0.3  # CG near the spring level
    ok, top = model.frequency_limit_ok()
    assert ok and top < 3.0
