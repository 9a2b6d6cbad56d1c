"""Issue 21: one window alone trips the interlock only when one harmful change of the model family explains it
(core/monitor/coherence.py). Known truth: synthetic identified windows (`testing.synthetic_windows`) of generated
facilities and of the same facilities with a bridge (a spring from the +x end to the ground), graded by the
drivers' one grading chain (`MonitorService`, assessment only). The lone-shift case (one mode off, its shape and
the others as they were: WARN, then ERROR in the next window) is test_diag_falsetrip's."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.coherence import one_change
from isolation_monitor.core.monitor.localise import Localiser
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config, diagnosis_status
from isolation_monitor.core.sim.faults import apply_structural, parse_faults
from isolation_monitor.core.sim.generator import generate_facility
from isolation_monitor.status_names import ISOLATION_STATUS_NAME
from isolation_monitor.testing import synthetic_windows

STEP = 300.0


def _bridged(model: RigidBodyModel, share: float) -> RigidBodyModel:
    """`share` of the total x stiffness from the block's +x end (at the supports' height) to the ground."""
    fac = model.facility
    k_tot = np.sum([np.diag(s.stiffness_matrix()) for s in fac.supports], axis=0)
    pts = np.array([s.position for s in fac.supports])
    at = f"{pts[:, 0].max():.6g}/{pts[:, 1].mean():.6g}/{pts[:, 2].mean():.6g}"
    spec = f"bridge:at={at},kx={share * k_tot[0]:.6g}"
    return RigidBodyModel.from_facility(apply_structural(fac, parse_faults([spec], fac)))


def _windows(model: RigidBodyModel, n: int, seed: int, t0: float):
    times = t0 + STEP * np.arange(n)
    return [replace(w, step_s=STEP) for w in synthetic_windows(model, times, np.random.default_rng(seed),
                                                               p_missing=0.0)]


@pytest.fixture(scope="module")
def block():
    """A generated block whose bridge of 20 % of the x stiffness moves a mode beyond the error limit."""
    for seed in range(3100, 3140):
        model = generate_facility(seed, "random").model
        f0 = np.array([m.frequency_hz for m in model.damped_modes()])
        f1 = np.array([m.frequency_hz for m in _bridged(model, 0.2).damped_modes()])
        if np.max(np.abs(f1 / f0 - 1)) > 0.06:
            return model, Localiser(model)
    pytest.skip("no generated block in the range has a bridge moving a mode beyond the error limit")


def test_a_bridge_that_moves_a_mode_far_trips_in_its_first_window(block):
    """Over three noise seeds: healthy windows never trip; the first bridged window does, and the isolation
    status names a bridge (the change the model family finds)."""
    model, loc = block
    for seed in range(3):
        service = MonitorService(model, localiser=loc)
        for w in _windows(model, 3, seed, 600.0):
            assert service.grade(w).isolation_ok
        graded = service.grade(_windows(_bridged(model, 0.2), 1, 50 + seed, 600.0 + 3 * STEP)[0])
        iso = next(s for s in graded.statuses if s.name == ISOLATION_STATUS_NAME)
        assert not graded.isolation_ok and "bridge" in iso.values.get("one change", ""), iso.message


def test_healthy_windows_and_a_lone_spurious_pole_have_no_single_change_to_explain(block):
    """Healthy windows (every mode within its noise of the model): no change is named, over 40 windows; nor when
    one mode, in turn, is replaced by a pole 14 % above it with its very shape and a small σ (a spurious pole
    in a missed mode's place: one frequency far off, nothing else as a change would leave it)."""
    model, loc = block
    service = MonitorService(model, localiser=loc)
    windows = _windows(model, 40, 7, 600.0)
    for w in windows:
        assert one_change(w, service.reference, service.thresholds, loc) is None
    for k, w in enumerate(windows[:len(windows[0].modes)]):
        modes = list(w.modes)
        f = 1.14 * modes[k].frequency_hz
        modes[k] = replace(modes[k], frequency_hz=f, frequency_std_hz=0.14 * f / 6.5)
        assert one_change(replace(w, modes=tuple(modes)), service.reference, service.thresholds, loc) is None


def test_a_diagnosis_from_one_window_alone_waits_for_the_next():
    """Against the model (reference 'model': one window can carry a verdict), a bridge that moves no mode beyond
    the error limit (nothing for the single-window rule) but is far beyond the noise: the diagnosis' first
    window is WARN "not confirmed" (isolation OK), the next overlapping window confirms it (isolation not OK)."""
    model = generate_facility(3000, "random").model
    f0 = np.array([m.frequency_hz for m in model.damped_modes()])
    share = next((s for s in (0.05, 0.08, 0.12, 0.16) if 0.02 < np.max(np.abs(np.array(
        [m.frequency_hz for m in _bridged(model, s).damped_modes()]) / f0 - 1)) < 0.04), None)
    if share is None:
        pytest.skip("no bridge of this block moves its modes by 2-4 %")
    service = MonitorService(model, diagnosis=diagnosis_config("model", window_step_s=STEP))
    for w in _windows(model, 2, 1, 600.0):
        assert service.grade(w).isolation_ok
    first, second = (service.grade(w) for w in _windows(_bridged(model, share), 2, 2, 600.0 + 2 * STEP))
    assert first.diagnosis is not None and first.diagnosis.kind == "bridge", first.diagnosis
    assert first.isolation_ok and "not confirmed" in first.diagnosis.message
    assert not second.isolation_ok and second.diagnosis.kind == "bridge"


@pytest.mark.parametrize(("seed", "kind"), [(3000, "random"), (3001, "heavy_damping"), (3002, "close_damped"),
                                            (3003, "three_sensors"), (3004, "rotated_sensors")])
def test_a_broken_spring_far_beyond_a_learnt_baseline_in_several_modes_trips_in_its_first_window(seed, kind):
    """Against a learnt baseline (6 h of windows, σ 0.3 %), the most influential support losing half its stiffness
    on every axis (a broken spring) where that moves at least two modes by more than 3 % (beyond `gross_z` σ): the
    diagnosis' one window is coherent (several modes far beyond the noise, all where that loss puts them), so
    isolation_ok is false in the loss' first window, with no overlapping window to wait for; three noise seeds."""
    from test_diag_falsetrip import _learnt, _loss_case

    g = generate_facility(seed, kind)
    faulted, _ = _loss_case(g, 0.5)
    f0 = np.array([m.frequency_hz for m in g.model.damped_modes()])
    f1 = np.array([m.frequency_hz for m in faulted.damped_modes()])
    if np.sum(np.abs(f1 / f0 - 1) > 0.03) < 2:
        pytest.skip("this block's 50 % loss moves fewer than two modes by 3 %")
    for noise in range(3):
        service, healthy = _learnt(g.model)
        assert service.grade(healthy[0]).isolation_ok
        w = _windows(faulted, 1, 70 + noise, float(healthy[0].end_s) + STEP)[0]
        graded = service.grade(w)
        d = graded.diagnosis
        assert d is not None and d.kind == "support" and d.coherent, d
        assert not graded.isolation_ok, d.message
        assert d.to_dict()["coherent"] is True  # said in --json and in the diagnosis status
        assert diagnosis_status(d, "block").values["one window suffices"] == "true"


def test_two_modes_far_off_in_opposite_directions_are_no_single_change_and_wait():
    """Two modes of a healthy block 4 % off in one window, one up and one down (what no one support change or
    bridge does: a stiffness change moves every mode the same way): not coherent, so whatever the diagnosis
    says of that window it does not trip alone; over three noise seeds."""
    from test_diag_falsetrip import _learnt

    model = generate_facility(3000, "random").model
    for noise in range(3):
        service, healthy = _learnt(model)
        assert service.grade(healthy[0]).isolation_ok
        w = _windows(model, 1, 80 + noise, float(healthy[0].end_s) + STEP)[0]
        modes = list(w.modes)
        for k, factor in ((3, 1.04), (4, 0.96)):
            modes[k] = replace(modes[k], frequency_hz=modes[k].frequency_hz * factor)
        g = service.grade(replace(w, modes=tuple(modes)))
        assert g.diagnosis is not None and not g.diagnosis.coherent, g.diagnosis
        assert g.isolation_ok, g.diagnosis.message
        assert g.diagnosis.to_dict()["coherent"] is False
