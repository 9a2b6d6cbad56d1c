"""The Diagnoser end to end on synthetic identified windows with known truth (fixed seeds)."""

import json

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.diagnoser import Diagnoser, DiagnosisConfig
from isolation_monitor.core.monitor.trend import BaselineConfig
from isolation_monitor.core.results import ChannelQuality, DataQuality, Level
from isolation_monitor.testing import scaled_support, synthetic_windows

STEP = 300.0
CONFIG = DiagnosisConfig(baseline=BaselineConfig(min_windows=48))


def learnt(model, localiser, rng, n=60):
    d = Diagnoser(model, CONFIG, localiser)
    results = [d.update(w) for w in synthetic_windows(model, STEP * np.arange(1, n + 1), rng)]
    assert d.baseline.ready
    return d, results


def later(n, after=60):
    return STEP * np.arange(after + 1, after + n + 1)


def test_healthy_windows_raise_nothing(model, localiser):
    rng = np.random.default_rng(11)
    d, results = learnt(model, localiser, rng)
    level = np.exp(0.3 * rng.standard_normal(150))  # excitation changing window to window
    results += [d.update(w) for w in synthetic_windows(model, later(150), rng, level=level)]
    assert {r.level for r in results} == {Level.OK}
    assert {r.kind for r in results} == {"none"}
    assert all(np.isnan(r.since_s) for r in results)  # no change, so no "since when"
    assert results[-1].reference == "baseline"


def test_softened_support_is_found_and_named(model, localiser):
    rng = np.random.default_rng(4)
    d, _ = learnt(model, localiser, rng)
    faulty = scaled_support(model, "S13", "z", 0.7)
    results = [d.update(w) for w in synthetic_windows(faulty, later(24), rng)]
    first = next(i for i, r in enumerate(results) if r.level != Level.OK)
    assert first < 18  # within 1.5 h
    last = results[-1]
    assert last.kind == "support"
    top = last.supports[0]
    assert (top.name, top.axis) == ("S13", "z")
    assert top.change_pct == pytest.approx(-30, abs=5)
    assert 1 < top.interval_pct[1] - top.interval_pct[0] < 10
    assert last.level == Level.ERROR and not last.isolation_ok
    # Since when: the first softened window ends at 61 steps; the estimated change point is within two of it.
    assert abs(last.since_s - 61 * STEP) <= 2 * STEP
    assert last.to_dict()["since_s"] == pytest.approx(last.since_s)


def test_bridge_is_an_error_in_the_first_window(model, localiser):
    rng = np.random.default_rng(5)
    d, _ = learnt(model, localiser, rng)
    bridge = next(g[0] for g in localiser.groups if g[0].family == "bridge" and g[0].name.startswith("-x end")
                  and g[0].axis == "y")
    bridged = RigidBodyModel(model.facility, model.mass_properties, model.M, model.K + 0.2 * bridge.d_k, model.C)
    first = d.update(synthetic_windows(bridged, later(1), rng, p_missing=0.0)[0])
    assert first.kind == "bridge" and first.level == Level.ERROR and not first.isolation_ok
    assert first.supports[0].axis == "y"


def test_payload_change_is_not_blamed_on_a_support(model, localiser):
    rng = np.random.default_rng(6)
    d, _ = learnt(model, localiser, rng)
    heavier = RigidBodyModel(model.facility, model.mass_properties, model.M * 1.03, model.K, model.C)
    results = [d.update(w) for w in synthetic_windows(heavier, later(12), rng)]
    assert results[-1].kind == "payload"
    assert results[-1].payload.change_pct == pytest.approx(3.0, abs=1.0)


@pytest.mark.parametrize("used, reason", [(True, "polarity"), (False, "dead")])
def test_sensor_fault_is_never_a_structural_change(model, localiser, used, reason):
    rng = np.random.default_rng(7)
    d, _ = learnt(model, localiser, rng)
    q = DataQuality(channels=(ChannelQuality("A1", True), ChannelQuality("A2", True),
                              ChannelQuality("A3", used, reason), ChannelQuality("A4", True)))
    # A sensor still in use corrupts the shapes: scatter them heavily.
    ws = synthetic_windows(model, later(12), rng, shape_std=0.3 if used else 0.05, quality=q)
    results = [d.update(w) for w in ws]
    assert {r.kind for r in results} == {"sensor"}
    assert all(r.sensors[0].name == "A3" and r.supports == () for r in results)


def test_large_rigid_body_residual_accuses_the_sensor(model, localiser):
    rng = np.random.default_rng(8)
    d = Diagnoser(model, CONFIG, localiser)
    q = DataQuality(channels=(ChannelQuality("A1", True, residual_ratio=0.02), ChannelQuality("A2", True,
                                                                                               residual_ratio=0.9)))
    r = d.update(synthetic_windows(model, later(1), rng, quality=q)[0])
    assert r.kind == "sensor" and r.sensors[0].name == "A2"


def test_to_dict_has_the_agreed_keys(model, localiser):
    rng = np.random.default_rng(9)
    d, _ = learnt(model, localiser, rng)
    faulty = scaled_support(model, "S02", "z", 0.6)
    r = [d.update(w) for w in synthetic_windows(faulty, later(12), rng)][-1]
    out = json.loads(json.dumps(r.to_dict()))
    assert out["kind"] == "support"
    assert {"kind", "supports", "residual", "level", "isolation_ok", "sensors"} <= set(out)
    assert set(out["supports"][0]) >= {"name", "axis", "change_pct", "interval_pct", "probability"}
    assert out["supports"][0]["name"] == "S02"
    probs = [s["probability"] for s in out["supports"]]
    assert probs == sorted(probs, reverse=True)


def test_model_reference_mode_needs_no_baseline(model, localiser):
    rng = np.random.default_rng(10)
    cfg = DiagnosisConfig(use_model_reference=True, model_uncertainty_pct=0.0)
    d = Diagnoser(model, cfg, localiser)
    faulty = scaled_support(model, "S19", "z", 0.6)
    results = [d.update(w) for w in synthetic_windows(faulty, later(12), rng)]
    assert results[-1].reference == "model"
    assert results[-1].supports[0].name == "S19"


def test_rebaseline_accepts_the_present_state(model, localiser):
    rng = np.random.default_rng(12)
    d, _ = learnt(model, localiser, rng)
    d.rebaseline()
    assert not d.baseline.ready and d.status is None


def test_bad_configuration_is_refused():
    with pytest.raises(ConfigError):
        DiagnosisConfig(shape_std=0.0)
    with pytest.raises(ConfigError):
        DiagnosisConfig(families=("support", "ghost"))


def test_slow_drift_is_seen_by_the_rolling_baseline(model, localiser):
    # S05 loses 30 % of its vertical stiffness linearly over 24 h: no single window stands out.
    rng = np.random.default_rng(13)
    d, _ = learnt(model, localiser, rng)
    results = []
    for k in range(288):
        drifted = scaled_support(model, "S05", "z", 1.0 - 0.3 * k / 287)
        results += [d.update(w) for w in synthetic_windows(drifted, later(1, after=60 + k), rng)]
    first = next(i for i, r in enumerate(results) if r.level != Level.OK)
    assert 288 * 0.1 < first < 288 * 0.75  # seen once the loss reaches 3-22 %
    assert results[-1].kind == "support" and results[-1].supports[0].name == "S05"


def test_likelihood_ratio_detector_uses_the_shapes(model, localiser):
    # Enabled, it sees a 30 % loss within two windows (the charts alone need about ten).
    rng = np.random.default_rng(4)
    cfg = DiagnosisConfig(baseline=BaselineConfig(min_windows=48), glr_spans=(1, 2, 4))
    d = Diagnoser(model, cfg, localiser)
    for w in synthetic_windows(model, STEP * np.arange(1, 61), rng):
        assert d.update(w).level == Level.OK
    results = [d.update(w) for w in synthetic_windows(scaled_support(model, "S13", "z", 0.7), later(3), rng)]
    assert results[1].kind == "support" and results[1].supports[0].name == "S13"
