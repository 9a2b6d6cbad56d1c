"""core/monitor/assess.py on windows built from the model's own modes with known perturbations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.errors import ConfigError
from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.assess import PredictedModes, Thresholds, assess, stale_statuses
from isolation_monitor.core.results import ChannelQuality, DataQuality, IdentifiedMode, Level, WindowResult
from isolation_monitor.status_names import ISOLATION_STATUS_NAME, mode_status_name, sensor_status_name


def window_from_modes(model: RigidBodyModel, modes, scale=None, extra=(), channels=None) -> WindowResult:
    scale = scale or {}
    ident = [IdentifiedMode(frequency_hz=m.frequency_hz * scale.get(m.index, 1.0), damping_ratio=m.damping_ratio,
                            shape=m.shape, frequency_std_hz=0.001) for m in modes]
    chans = channels or tuple(ChannelQuality(s, True) for s in model.facility.sensor_names)
    return WindowResult(0.0, 600.0, (*ident, *extra), DataQuality(channels=chans, n_samples=1000))


def by_name(assessment):
    return {s.name: s for s in assessment.statuses}


def test_model_modes_assess_ok_with_stable_names(model):
    a = assess(model, window_from_modes(model, model.damped_modes()))
    assert a.isolation_ok
    names = [s.name for s in a.statuses]
    assert names[0] == mode_status_name(1, "pitch")
    assert sensor_status_name("A3") in names and names[-1] == ISOLATION_STATUS_NAME
    assert all(s.level == Level.OK for s in a.statuses)
    for m in a.matches:
        assert m.deviation_pct == pytest.approx(0.0, abs=1e-9)
        assert m.mac == pytest.approx(1.0, abs=1e-9)
    # every key-value names its unit or is dimensionless by name
    keys = {k for s in a.statuses for k in s.values}
    assert "frequency deviation (%)" in keys and "identified frequency (Hz)" in keys


def test_order_of_identified_modes_does_not_matter(model):
    modes = model.damped_modes()
    rng = np.random.default_rng(3)
    shuffled = [modes[i] for i in rng.permutation(len(modes))]
    a = assess(model, window_from_modes(model, shuffled))
    assert [m.identified.frequency_hz for m in a.matches] == pytest.approx([m.frequency_hz for m in modes])


def test_close_modes_are_paired_by_shape_not_frequency(model):
    """Roll (1.366 Hz) and heave (1.400 Hz) swap frequencies: the MAC must keep each with its own shape."""
    modes = model.damped_modes()
    roll, heave = modes[1], modes[2]
    swapped = [*modes[:1], replace(roll, frequency_hz=heave.frequency_hz),
               replace(heave, frequency_hz=roll.frequency_hz), *modes[3:]]
    a = assess(model, window_from_modes(model, swapped), Thresholds(close_modes_pct=0.0))
    assert a.matches[1].mac == pytest.approx(1.0) and a.matches[2].mac == pytest.approx(1.0)
    assert a.matches[1].deviation_pct == pytest.approx(100 * (heave.frequency_hz / roll.frequency_hz - 1))


@pytest.mark.parametrize(("std_hz", "level"), [(0.002, Level.WARN), (0.008, Level.OK), (float("nan"), Level.WARN)])
def test_a_deviation_must_also_stand_out_from_its_own_uncertainty(model, std_hz, level):
    """-1.7 % on roll (1.366 Hz): 0.023 Hz off. WARN when σ = 0.002 Hz (11σ); OK when σ = 0.008 Hz (< 4σ)."""
    modes = model.damped_modes()
    window = window_from_modes(model, modes, scale={2: 0.983})
    idm = list(window.modes)
    idm[1] = replace(idm[1], frequency_std_hz=std_hz)
    a = assess(model, replace(window, modes=tuple(idm)))
    assert by_name(a)[mode_status_name(2, "roll")].level == level
    assert a.isolation_ok


@pytest.mark.parametrize(("factor", "level", "ok"), [(1.005, Level.OK, True), (1.03, Level.WARN, True),
                                                     (0.93, Level.ERROR, False)])
def test_frequency_deviation_levels(model, factor, level, ok):
    a = assess(model, window_from_modes(model, model.damped_modes(), scale={1: factor}))
    status = by_name(a)[mode_status_name(1, "pitch")]
    assert status.level == level
    assert float(status.values["frequency deviation (%)"]) == pytest.approx(100 * (factor - 1), rel=1e-3)
    assert a.isolation_ok is ok
    assert by_name(a)[ISOLATION_STATUS_NAME].level == level


def test_degraded_support_deviation_matches_the_degraded_model(model):
    """Identified = the modes of the model with weaker supports: deviations are exactly the frequency ratios."""
    fac = model.facility
    weak = [replace(s, stiffness=s.stiffness * np.array([1, 1, 0.3])) if s.name in ("S01", "S03", "S05") else s
            for s in fac.supports]
    degraded = RigidBodyModel.from_facility(fac.with_supports(weak))
    a = assess(model, window_from_modes(degraded, degraded.damped_modes()))
    expected = {m.label: m.frequency_hz for m in degraded.damped_modes()}
    for m in a.matches:
        if m.identified is not None and m.label in expected and m.mac > 0.95:
            assert m.deviation_pct == pytest.approx(100 * (m.identified.frequency_hz / m.predicted_hz - 1))
    assert max(abs(m.deviation_pct) for m in a.matches if m.identified) > 5.0
    assert not a.isolation_ok


def test_mode_above_limit_is_a_bridge(model):
    modes = model.damped_modes()
    bridged = IdentifiedMode(frequency_hz=4.5, damping_ratio=0.02, shape=modes[0].shape)
    a = assess(model, window_from_modes(model, modes[1:], extra=(bridged,)))
    iso = by_name(a)[ISOLATION_STATUS_NAME]
    assert iso.level == Level.ERROR and "bridged" in iso.message
    assert not a.isolation_ok
    assert by_name(a)[mode_status_name(1, "pitch")].level == Level.WARN  # not found near 1.25 Hz
    assert a.unpaired and a.unpaired[0].frequency_hz == 4.5


def test_missing_mode_uses_missing_level(model):
    modes = model.damped_modes()
    a = assess(model, window_from_modes(model, modes[:-1]), Thresholds(missing_level=Level.ERROR))
    assert by_name(a)[mode_status_name(6, "yaw")].level == Level.ERROR
    assert "not identified" in by_name(a)[mode_status_name(6, "yaw")].message


def test_sensor_quality_statuses(model):
    names = model.facility.sensor_names
    chans = (ChannelQuality(names[0], True), ChannelQuality(names[1], True, gap_fraction=0.2),
             ChannelQuality(names[2], False, reason="dead"), ChannelQuality(names[3], True, reason="polarity"))
    a = assess(model, window_from_modes(model, model.damped_modes(), channels=chans))
    st = by_name(a)
    assert st[sensor_status_name("A1")].level == Level.OK
    assert st[sensor_status_name("A2")].level == Level.WARN
    a3 = st[sensor_status_name("A3")]
    assert a3.level == Level.ERROR and "dead" in a3.message
    assert st[sensor_status_name("A4")].level == Level.WARN
    assert st[sensor_status_name("A3")].hardware_id.endswith("/A3")
    assert a.isolation_ok  # a bad sensor is not a bad isolation


def test_reference_with_modes_and_stale(model):
    ref = PredictedModes.from_model(model)
    moved = ref.with_modes(ref.frequency_hz * 1.1, ref.damping_ratio, ref.sensor_shapes)
    a = assess(moved, window_from_modes(model, model.damped_modes()))
    assert all(m.deviation_pct == pytest.approx(100 * (1 / 1.1 - 1)) for m in a.matches)
    stale = stale_statuses(ref, "no data for 30 s", a.statuses)
    assert {s.level for s in stale} == {Level.STALE}
    assert [s.name for s in stale] == [s.name for s in a.statuses]
    assert stale[0].values == a.statuses[0].values


def test_mac_matrix_is_scale_and_sign_invariant():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 12))
    m = mac_matrix(a, -2.5 * a)
    assert np.diag(m) == pytest.approx(1.0)
    assert np.all((m >= 0) & (m <= 1 + 1e-12))


@pytest.mark.parametrize("kwargs", [{"frequency_warn_pct": -1}, {"frequency_error_pct": 0.5},
                                    {"mac_warn": 1.5}, {"mac_error": 0.95}, {"gap_warn_pct": float("nan")}])
def test_bad_thresholds_are_refused(kwargs):
    with pytest.raises(ConfigError):
        Thresholds(**kwargs)


def test_reference_update_keeps_names_on_the_same_motions(model):
    """A payload that swaps surge and sway in frequency order must not swap what the names refer to."""
    ref = PredictedModes.from_model(model)
    perm = [0, 1, 2, 4, 3, 5]
    moved = ref.with_modes(ref.frequency_hz[perm], ref.damping_ratio[perm], ref.sensor_shapes[perm])
    np.testing.assert_array_equal(moved.frequency_hz, ref.frequency_hz)
    np.testing.assert_array_equal(moved.sensor_shapes, ref.sensor_shapes)


def test_shaker_log_tags_and_policies():
    from isolation_monitor.core.oma.shaker import RUNNING_TAG, ShakerLog

    log = ShakerLog("skip_running")
    log.set_running(0.0, False)
    log.set_phase(0.0, "setup")
    log.set_running(100.0, True)
    log.set_phase(100.0, "sine sweep")
    log.set_running(200.0, False)
    assert log.tags(10.0, 90.0) == ("phase:setup",)
    assert log.tags(50.0, 150.0) == (RUNNING_TAG, "phase:setup", "phase:sine sweep")
    assert log.tags(210.0, 300.0) == ("phase:sine sweep",)
    assert log.tags(0.0, 100.0) == ("phase:setup",)  # ends as the test starts: [start, end) saw no shaker
    assert log.tags(200.0, 300.0) == ("phase:sine sweep",)  # starts as it stops
    assert not log.keep(log.tags(150.0, 250.0)) and log.keep(log.tags(210.0, 300.0))
    assert ShakerLog("only_running").keep((RUNNING_TAG,)) and not ShakerLog("only_running").keep(())
    assert ShakerLog().keep(())
    with pytest.raises(ConfigError, match="shaker_policy"):
        ShakerLog("sometimes")


def test_an_uncertain_mode_above_the_limit_warns_a_certain_one_errs(model):
    modes = model.damped_modes()
    vague = IdentifiedMode(frequency_hz=3.5, damping_ratio=0.02, shape=modes[5].shape, frequency_std_hz=0.14)
    sharp = replace(vague, frequency_std_hz=0.03)
    for extra, level in ((vague, Level.WARN), (sharp, Level.ERROR)):
        a = assess(model, window_from_modes(model, modes, extra=(extra,)))
        assert by_name(a)[ISOLATION_STATUS_NAME].level == level
        assert a.isolation_ok is (level < Level.ERROR)
    a = assess(model, window_from_modes(model, modes, extra=(vague,)), Thresholds(bridge_max_std_pct=0.0))
    assert not a.isolation_ok


def test_mixed_shapes_of_close_modes_are_not_a_shape_error(model):
    """Surge (1.899 Hz) and sway (1.913 Hz) may be identified as any mix of their shapes: graded on their span."""
    modes = model.damped_modes()
    surge, sway = modes[3].shape, modes[4].shape
    c = np.cos(np.pi / 5)
    mixed = [replace(modes[3], shape=c * surge + np.sqrt(1 - c * c) * sway),
             replace(modes[4], shape=-np.sqrt(1 - c * c) * surge + c * sway)]
    w = window_from_modes(model, [*modes[:3], *mixed, modes[5]])
    plain = assess(model, w, Thresholds(close_modes_pct=0.0))
    assert by_name(plain)[mode_status_name(4, "surge")].level > Level.OK
    a = assess(model, w)
    st = by_name(a)[mode_status_name(4, "surge")]
    assert st.level == Level.OK and st.values["MAC on the shapes of modes"] == "4,5"
    assert a.matches[3].mac == pytest.approx(1.0, abs=0.02)
    # a shape outside the pair's span is still caught
    odd = replace(modes[3], shape=modes[0].shape)
    b = assess(model, window_from_modes(model, [*modes[:3], odd, modes[4], modes[5]]))
    assert by_name(b)[mode_status_name(4, "surge")].level > Level.OK


def test_close_groups_chain_neighbours():
    from isolation_monitor.core.modal import close_groups

    assert close_groups(np.array([1.0, 1.015, 1.5, 1.52, 1.54, 3.0]), 2.0) == [
        (0, 1), (0, 1), (2, 3, 4), (2, 3, 4), (2, 3, 4), (5,)]
    assert close_groups(np.array([1.0, 1.01]), 0.0) == [(0,), (1,)]
