"""The Diagnoser end to end on synthetic identified windows with known truth (fixed seeds; where a seed's noise
can change the winner, a property over 20 seeds)."""

import json

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.diagnoser import Diagnoser, DiagnosisConfig
from isolation_monitor.core.monitor.trend import BaselineConfig
from isolation_monitor.core.oma.worker import single_threaded_blas
from isolation_monitor.core.results import ChannelQuality, DataQuality, Level
from isolation_monitor.testing import diagnose_until_alarm, scaled_support, synthetic_windows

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


def softened_runs(model, localiser, seeds, faulty_windows, config=CONFIG):
    """Per seed: the diagnoses of 60 healthy windows (the baseline learnt) and then `faulty_windows` windows of
    S13 z at -30 %. OpenBLAS on one thread meanwhile, as the offline driver grades: the localiser's many small
    products run faster so on 2 busy cores, and the results are the same to rounding."""
    faulty = scaled_support(model, "S13", "z", 0.7)
    runs = []
    with single_threaded_blas():
        for seed in seeds:
            rng = np.random.default_rng(seed)
            d = Diagnoser(model, config, localiser)
            healthy = [d.update(w) for w in synthetic_windows(model, STEP * np.arange(1, 61), rng)]
            # The windows after the first alarm but the last are only observed (`diagnose_until_alarm`: the same
            # first alarm and last diagnosis as updating each, without localising windows nobody looks at).
            runs.append((healthy, diagnose_until_alarm(d, synthetic_windows(faulty, later(faulty_windows), rng))))
    return runs


def named(diagnosis, n=None):
    """The (name, axis) of the diagnosis' leading `n` localised changes, most probable first."""
    return [(s.name, s.axis) for s in diagnosis.supports[:n]]


# S13's neighbours on its side of the block (x = 0.44, 1.33, 2.21 m at y = -1.72 m): the vertical modes see a
# softening at S11, S13 or S15 nearly alike, so some seeds' noise names a neighbour (issue 20: S11 in 2 of seeds
# 4-9). The properties below are what the diagnoser honestly guarantees whatever the seed or BLAS kernel.
NEIGHBOURS = {("S11", "z"), ("S13", "z"), ("S15", "z")}
SEEDS = range(100, 120)  # 20 seeds, none used by another test here


def test_softened_support_is_found_and_named(model, localiser):
    # 8 windows (40 min) of S13 z at -30 % after a learnt baseline, over 20 seeds.
    runs = softened_runs(model, localiser, SEEDS, 8)
    errors, leading, top2, near, covered = 0, 0, 0, 0, 0
    for healthy, results in runs:
        assert {r.level for r in healthy} == {Level.OK}
        first = next(i for i, r in enumerate(results) if r is not None and r.level != Level.OK)
        # A 30 % loss moves the vertical modes by several % against a 0.3 % scatter: seen at once, every seed.
        assert first <= 2
        last = results[-1]
        assert last.kind == "support" and last.level != Level.OK
        errors += last.level == Level.ERROR and not last.isolation_ok
        # Since when: the first softened window ends at 61 steps; the estimated change point is within two.
        assert abs(last.since_s - 61 * STEP) <= 2 * STEP
        top = last.supports[0]
        leading += named(last, 1) == [("S13", "z")]
        top2 += ("S13", "z") in named(last, 2)
        near += named(last, 1)[0] in NEIGHBOURS
        covered += top.interval_pct[0] <= -30 <= top.interval_pct[1]
    counts = {"errors": errors, "leading": leading, "top2": top2, "near": near, "covered": covered}
    # ERROR (the interlock trips) needs the change's support probable whichever hypothesis names it: where S13 and
    # a neighbour share it about evenly (or a pair of neighbours explains it as well) the -30 % is a WARN.
    # At least 3/4 of the seeds are ERROR (19 of these 20 before issue 23's hypotheses of several sizes, 17 after).
    assert errors >= 0.75 * len(runs), counts
    # The truth is among the two leading changes and the leading one is S13 or a neighbour, in all seeds but at
    # most one (a seed whose second change is held at a few % can change places with a third on another machine).
    assert top2 >= len(runs) - 1 and near >= len(runs) - 1, counts
    # Chance among the three neighbours would lead with S13 in 1/3 of seeds; the diagnoser does in at least half
    # (14 of these 20).
    assert leading >= len(runs) / 2, counts
    # The leading change's 95 % interval holds the true -30 % (whichever neighbour it names: they share the
    # magnitude) in at least 15 of 20 seeds: P(X <= 14 | n=20, p=0.95) = 0.03 % (18 of these 20).
    assert covered >= 15, counts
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
    results = diagnose_until_alarm(d, synthetic_windows(heavier, later(12), rng))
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
    r = diagnose_until_alarm(d, synthetic_windows(faulty, later(12), rng))[-1]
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
    results = diagnose_until_alarm(d, synthetic_windows(faulty, later(12), rng))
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
    windows = [w for k in range(288) for w in synthetic_windows(scaled_support(model, "S05", "z", 1.0 - 0.3 * k / 287),
                                                                later(1, after=60 + k), rng)]
    results = diagnose_until_alarm(d, windows)
    first = next(i for i, r in enumerate(results) if r is not None and r.level != Level.OK)
    assert 288 * 0.1 < first < 288 * 0.75  # seen once the loss reaches 3-22 %
    assert results[-1].kind == "support" and results[-1].supports[0].name == "S05"


def test_likelihood_ratio_detector_uses_the_shapes(model, localiser):
    # Enabled, it sees a 30 % loss within two windows (the charts alone need about ten), over 20 seeds.
    cfg = DiagnosisConfig(baseline=BaselineConfig(min_windows=48), glr_spans=(1, 2, 4))
    runs = softened_runs(model, localiser, SEEDS, 2, cfg)
    vertical, near, covered = 0, 0, 0
    for healthy, results in runs:
        assert {r.level for r in healthy} == {Level.OK}  # 60 healthy windows a seed: no false alarm
        second = results[1]
        assert second.kind == "support" and second.level != Level.OK
        # Two windows name the side: a support on S13's side of the block (y = -1.72 m: S01, S03, ..., S19).
        top = second.supports[0]
        assert int(top.name[1:]) % 2 == 1
        vertical += top.axis == "z"
        near += abs(int(top.name[1:]) - 13) <= 4  # S13 or one of the two next supports each way along the side
        covered += top.interval_pct[0] <= -30 <= top.interval_pct[1]
    # Two windows tell less than eight (test above). The axis: vertical in all seeds but two (a softening of the
    # support on all its axes moves the vertical modes nearly alike: "xyz" in 1 of these 20). Which support along
    # the side: within two supports of S13 in 3/4 of the seeds (20 of these 20; S13 itself leads in 10). The
    # leading change's 95 % interval holds the magnitude in 15 of 20, as above (18 of these 20).
    assert vertical >= len(runs) - 2
    assert near >= 0.75 * len(runs)
    assert covered >= 15
