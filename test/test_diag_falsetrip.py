"""Issue 21: a healthy block never trips the interlock. A missed mode whose place a spurious pole takes (a high
projected MAC, a frequency no physical change reaches) is "not found in this window", never an ERROR; a mode ERROR
needs a second window or several modes moving together; a gross change still trips at once or in two windows.

Known truth: synthetic identified windows (`testing.synthetic_windows`) of generated facilities, graded by the
drivers' one grading chain (`MonitorService`, assessment only: the diagnosis has its own tests)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from isolation_monitor.core.modal import PairingGates, pair_modes
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.service import MonitorService, diagnosis_config
from isolation_monitor.core.results import IdentifiedMode, Level
from isolation_monitor.core.sim.generator import generate_facility
from isolation_monitor.status_names import ISOLATION_STATUS_NAME, MODE_STATUS_PREFIX
from isolation_monitor.testing import synthetic_windows
from isolation_monitor.testing.synthetic import scaled_support

CASES = [(3000, "random"), (3001, "heavy_damping"), (3002, "close_damped"), (3003, "three_sensors"),
         (3004, "rotated_sensors")]
STEP = 300.0


@pytest.fixture(scope="module", params=CASES, ids=[k for _, k in CASES])
def facility(request):
    seed, kind = request.param
    return generate_facility(seed, kind)


def _times(n: int, t0: float = 600.0) -> np.ndarray:
    return t0 + STEP * np.arange(n)


def _windows(model: RigidBodyModel, n: int, seed: int, t0: float = 600.0, frequency_std_pct: float = 0.3):
    return [replace(w, step_s=STEP) for w in synthetic_windows(model, _times(n, t0), np.random.default_rng(seed),
                                                               p_missing=0.0, frequency_std_pct=frequency_std_pct)]


def _spurious(window, k: int, factor: float):
    """The window with mode k missed and a pole at `factor` x its frequency in its place, with its very shape
    (the projected MAC of such a pole is 1) and a small σ (6.5 σ away, as in the issue)."""
    modes = list(window.modes)  # one per predicted mode, in their order (no mode missing)
    m = modes[k]
    f = m.frequency_hz * factor
    modes[k] = IdentifiedMode(frequency_hz=f, damping_ratio=1.5 * m.damping_ratio, shape=m.shape,
                              frequency_std_hz=abs(f - m.frequency_hz) / 6.5)
    return replace(window, modes=tuple(modes))


def _isolation(graded):
    return next(s for s in graded.statuses if s.name == ISOLATION_STATUS_NAME)


def _mode_status(graded, k: int):
    return next(s for s in graded.statuses if s.name.startswith(f"{MODE_STATUS_PREFIX}{k + 1} "))


def test_a_spurious_pole_in_a_missed_modes_place_is_not_paired_and_never_trips(facility):
    """Every mode in turn is missed in one window and replaced by a pole of its shape 14 % above (+17.6 % for the
    top mode, where no mode of the block lies): not paired, the mode 'not found in this window', never ERROR,
    isolation_ok stays true, and the next (healthy) window is OK again."""
    model = facility.model
    n_modes = len(model.damped_modes())
    service = MonitorService(model)
    for k in range(n_modes):
        factor = 1.176 if k == n_modes - 1 else 1.14
        base = _windows(model, 3, seed=k, t0=600.0 + 3 * k * STEP)
        assert service.grade(base[0]).isolation_ok
        graded = service.grade(_spurious(base[1], k, factor))
        st = _mode_status(graded, k)
        assert graded.isolation_ok, st.message
        assert st.level < Level.ERROR and "not found in this window" in st.message
        assert graded.assessment.matches[k].identified is None
        after = service.grade(base[2])
        assert after.isolation_ok and _mode_status(after, k).level == Level.OK


def _without(window, k: int):
    """The window with mode k not identified at all (no pole in its place)."""
    return replace(window, modes=tuple(m for i, m in enumerate(window.modes) if i != k))


def test_a_mode_missed_in_one_window_is_ok_and_a_warning_when_the_next_misses_it_too(facility):
    """Each mode in turn goes unidentified: in one window it is OK ('one window', the isolation OK, as under
    ambient excitation a window that lost a mode says nothing about the block); missed again in the next
    overlapping window it is at its missing level (WARN), and never ERROR or a trip."""
    model = facility.model
    n_modes = len(model.damped_modes())
    service = MonitorService(model)
    for k in range(n_modes):
        base = _windows(model, 4, seed=40 + k, t0=600.0 + 4 * k * STEP)
        assert _isolation(service.grade(base[0])).level == Level.OK
        once = service.grade(_without(base[1], k))
        st = _mode_status(once, k)
        assert once.isolation_ok and "not identified" in st.message and "one window" in st.message
        assert st.level == Level.OK and _isolation(once).level == Level.OK, _isolation(once).message
        twice = service.grade(_without(base[2], k))
        assert twice.isolation_ok and _mode_status(twice, k).level == Level.WARN
        assert _isolation(twice).level == Level.WARN
        assert _isolation(service.grade(base[3])).level == Level.OK


def test_spurious_poles_scattered_over_half_a_day_never_trip_the_interlock(facility):
    """12 h of healthy windows, about one in seven with a random mode missed and a pole of its shape 8-20 % off in
    its place (either way; never the same mode in two consecutive windows: a pole that stays in one mode's place
    across overlapping windows is what a change looks like, docs/diagnosis.md): no window is ERROR or
    isolation_ok false."""
    model = facility.model
    n_modes = len(model.damped_modes())
    service = MonitorService(model)
    rng = np.random.default_rng(21)
    trips, last = 0, -1
    for w in _windows(model, 144, seed=5):
        k = int(rng.integers(n_modes))
        if rng.random() < 0.15 and k != last:
            w = _spurious(w, k, float(1 + rng.choice([-1, 1]) * rng.uniform(0.08, 0.2)))
            last = k
        else:
            last = -1
        g = service.grade(w)
        trips += (not g.isolation_ok) or max(s.level for s in g.statuses) >= Level.ERROR
    assert trips == 0


def _beyond_reach(window, k: int, factor: float):
    """`_spurious` with a 1 % σ: far beyond the mode's σ and its physical reach."""
    w = _spurious(window, k, factor)
    modes = list(w.modes)
    modes[k] = replace(modes[k], frequency_std_hz=0.01 * modes[k].frequency_hz)
    return replace(w, modes=tuple(modes))


def _learnt(model: RigidBodyModel, seed: int = 7, frequency_std_pct: float = 0.3):
    """A service with the diagnosis against a learnt baseline (6 h of windows), and 12 windows after them."""
    service = MonitorService(model, diagnosis=diagnosis_config("baseline", window_step_s=STEP))
    windows = _windows(model, 72 + 12, seed, frequency_std_pct=frequency_std_pct)
    for w in windows[:72]:
        service.grade(w)
    assert service.diagnoser is not None and service.diagnoser.baseline.ready
    return service, windows[72:]


def test_a_pole_beyond_reach_that_stays_for_two_window_lengths_is_diagnosed(facility):
    """The top mode's pole 13 % above, window after window (a bridge moving one mode beyond any support change's
    reach, as bench_soak's bridges on heavily damped and shaker blocks do): no evidence in the first two
    (overlapping) windows, seen by the diagnosis in the third, once it has stayed over windows spanning two window
    lengths (no shared data), with those windows counted. Whether it trips is the localisation's call (here the
    pole keeps the mode's very shape, which a real bridge does not)."""
    model = facility.model
    top = len(model.damped_modes()) - 1
    service, after = _learnt(model)
    graded = [service.grade(_beyond_reach(w, top, 1.13)) for w in after[:3]]
    assert [g.isolation_ok for g in graded[:2]] == [True, True]
    assert [g.diagnosis.kind for g in graded[:2]] == ["none", "none"]
    third = graded[2].diagnosis
    assert third.kind in ("bridge", "support") and third.level >= Level.WARN and third.n_windows >= 3, third.message


def test_a_spurious_pole_in_two_overlapping_windows_is_no_evidence_for_the_diagnosis(facility):
    """With the diagnosis against a learnt baseline (6 h): the top mode missed in two consecutive (overlapping)
    windows and a pole of its shape 13 % above in its place, with a 1 % σ, as bench_soak found on a heavily damped
    block (read before as "bridge ...: isolation short-circuited", the overlapping window confirming it, then in
    every span holding those windows). The diagnosis pairs within the assessment's physical reach too: no ERROR,
    isolation_ok stays true there and in the healthy windows after."""
    model = facility.model
    top = len(model.damped_modes()) - 1
    service, after = _learnt(model)
    for i, w in enumerate(after):
        g = service.grade(_beyond_reach(w, top, 1.13) if i < 2 else w)
        worst = max(s.level for s in g.statuses)
        assert g.isolation_ok and worst < Level.ERROR, [s.message for s in g.statuses if s.level == worst]


def test_a_close_group_the_baseline_knew_as_one_pole_is_no_change_when_resolved():
    """A block with three modes within 2.4 % (bench_soak's family 'random (2)'): the learnt baseline saw the
    group as its lowest pole only, and so do later windows, but with that pole's shape mixed with the next mode's
    (MAC ~0.93, as identified). How the group shares its span was never learnt: no change, over 3 noise seeds
    (before: a likelihood ratio of 266 against 42 and an ERROR naming two or three supports)."""
    model = generate_facility(2111, "random").model
    f = np.array([m.frequency_hz for m in model.damped_modes()])
    assert f[5] / f[3] - 1 < 0.03  # the triple this case is about
    for seed in range(3):
        service = MonitorService(model, diagnosis=diagnosis_config("baseline", window_step_s=STEP))
        windows = _windows(model, 72 + 6, seed=10 + seed)
        for w in windows[:72]:
            service.grade(replace(w, modes=w.modes[:4]))
        assert service.diagnoser is not None and service.diagnoser.baseline.ready
        for w in windows[72:]:
            modes = list(w.modes)
            mixed = 0.93 * np.real(modes[3].shape) + 0.37 * np.real(modes[4].shape)
            modes[3] = replace(modes[3], shape=mixed / np.linalg.norm(mixed))
            g = service.grade(replace(w, modes=tuple(modes[:4])))
            assert g.isolation_ok and g.diagnosis.level < Level.ERROR, g.diagnosis.message


def test_a_subspace_mac_alone_never_admits_a_pole_far_from_its_group():
    """Two modes 1 % apart share a subspace: a pole with a mix of their shapes pairs inside the group's span, but
    not 14 % above it, where only the subspace MAC (not its own-shape MAC) would admit it."""
    ref_f = [1.0, 1.01]
    ref_s = np.eye(3)[:2]
    mixed = np.array([[0.6, 0.8, 0.0]])  # own-shape MACs 0.36, 0.64 with min_mac 0.7; subspace MAC 1
    gates = PairingGates(min_mac=0.7, close_modes_pct=3.0, group_span_pct=3.0)
    assert len(pair_modes(ref_f, ref_s, [1.005], mixed, gates)) == 1
    assert pair_modes(ref_f, ref_s, [1.14], mixed, gates) == []
    assert len(pair_modes(ref_f, ref_s, [1.14], mixed, replace(gates, group_span_pct=0.0))) == 1  # the old gate


def _loss_case(facility, factor: float):
    """The support whose stiffness change on all axes moves the modes most, and the faulted model."""
    model = facility.model
    f0 = np.array([m.frequency_hz for m in model.damped_modes()])
    best, shift = None, -1.0
    for s in model.facility.supports:
        faulted = model
        for axis in "xyz":
            if s.stiffness["xyz".index(axis)] > 0:
                faulted = scaled_support(faulted, s.name, axis, factor)
        f = np.array([m.frequency_hz for m in faulted.damped_modes()])
        moved = float(np.max(np.abs(f / f0 - 1)))
        if moved > shift:
            best, shift = faulted, moved
    return best, shift


def test_a_gross_support_loss_still_trips_within_two_windows(facility):
    """A support losing 30 % of its stiffness (the most influential one): when it moves a mode beyond the error
    limit the interlock falls within two windows, at once when it moves several; over three noise seeds."""
    model = facility.model
    faulted, largest = _loss_case(facility, 0.7)
    f0 = np.array([m.frequency_hz for m in model.damped_modes()])
    f1 = np.array([m.frequency_hz for m in faulted.damped_modes()])
    beyond = int(np.sum(np.abs(f1 / f0 - 1) > 0.06))  # beyond the 5 % error limit with margin for the noise
    if beyond == 0:
        pytest.skip("this block's 30 % loss moves no mode beyond the error limit (the diagnosis' case)")
    for seed in range(3):
        service = MonitorService(model)
        for w in _windows(model, 4, seed):
            assert service.grade(w).isolation_ok
        after = [service.grade(w).isolation_ok for w in _windows(faulted, 3, 100 + seed, t0=600.0 + 4 * STEP)]
        first = after.index(False) + 1 if False in after else None
        assert first is not None and first <= (1 if beyond >= 2 else 2), (after, beyond, largest)


def test_a_support_loss_the_diagnosis_finds_still_trips_within_two_windows():
    """Through the learnt baseline (the deviation_monitor's default): 6.7 h of healthy windows, then the most
    influential support of a heavily damped block loses 30 % on every axis: isolation_ok false within two windows
    (the diagnosis' trips are not delayed by the confirmation of mode ERRORs), two noise seeds."""
    g = generate_facility(3001, "heavy_damping")
    faulted, _ = _loss_case(g, 0.7)
    for seed in range(2):
        service = MonitorService(g.model, diagnosis=diagnosis_config("baseline", window_step_s=STEP))
        rng = np.random.default_rng(seed)
        for w in synthetic_windows(g.model, _times(80), rng):
            service.grade(replace(w, step_s=STEP))
        after = [service.grade(replace(w, step_s=STEP)).isolation_ok
                 for w in synthetic_windows(faulted, _times(2, 600.0 + 80 * STEP), rng)]
        assert False in after, after


def test_a_bridge_trips_in_its_first_window(facility):
    """A bridge whose stiffened mode rises above the facility's frequency limit: isolation_ok false in the first
    window after it, over two noise seeds (no confirmation is waited for)."""
    model = facility.model
    limit = model.facility.requirements.max_frequency_hz
    for seed in range(2):
        service = MonitorService(model)
        for w in _windows(model, 3, seed):
            assert service.grade(w).isolation_ok
        w = _windows(model, 1, 50 + seed, t0=600.0 + 3 * STEP)[0]
        m = w.modes[-1]
        bridged = replace(m, frequency_hz=1.3 * limit, frequency_std_hz=0.005 * limit)
        assert not service.grade(replace(w, modes=(*w.modes[:-1], bridged))).isolation_ok


def test_one_window_mode_error_is_a_warning_and_the_second_confirms_it(facility):
    """One mode 6-7 % off (within its physical reach, far beyond its σ) in one window: WARN 'not confirmed';
    the same in the next overlapping window: ERROR; a window that breaks the run starts it again."""
    model = facility.model
    fam = MonitorService(model).reference
    reach = fam.frequency_range_hz
    f0 = fam.frequency_hz
    k = int(np.argmax(f0 - reach[:, 0]))  # the mode that can fall the furthest
    drop = min(0.07, 0.9 * (1 - reach[k, 0] / f0[k]) + 0.05)
    if drop < 0.06:
        pytest.skip("no mode of this block can fall beyond the error limit")
    service = MonitorService(model)
    ws = _windows(model, 5, seed=9)
    service.grade(ws[0])

    def off(w):
        modes = list(w.modes)
        i = int(np.argmin([abs(m.frequency_hz - f0[k]) for m in modes]))
        modes[i] = replace(modes[i], frequency_hz=f0[k] * (1 - drop), frequency_std_hz=0.002 * f0[k])
        return replace(w, modes=tuple(modes))

    first = service.grade(off(ws[1]))
    assert first.isolation_ok and _mode_status(first, k).level == Level.WARN
    assert "not confirmed" in _mode_status(first, k).message
    second = service.grade(off(ws[2]))
    assert not second.isolation_ok and _mode_status(second, k).level == Level.ERROR
    assert service.grade(ws[3]).isolation_ok
    assert service.grade(off(ws[4])).isolation_ok  # a new run: one window again


def test_one_outlier_window_in_two_overlapping_spans_is_one_window_of_evidence():
    """One healthy window whose modes all read 0.7 % low (σ 0.1 %: the likelihood ratio over its limit, while no
    mode passes the assessment's warning limit) after a learnt baseline: the diagnosis suspects a change in that
    window and in the next, whose span shares it; neither verdict trips the interlock (the next window's rests on
    the same outlier: one window of evidence, not two). Five families x three noise seeds; the scenario must be hit
    in most of them."""
    hit = 0
    for seed, kind in CASES:
        model = generate_facility(seed, kind).model
        for noise in range(3):
            service, after = _learnt(model, seed=noise, frequency_std_pct=0.1)
            suspected = []
            for i, w in enumerate(after[:6]):
                if i == 3:
                    w = replace(w, modes=tuple(replace(m, frequency_hz=0.993 * m.frequency_hz) for m in w.modes))
                g = service.grade(w)
                assert g.isolation_ok, (kind, noise, i, g.diagnosis.message if g.diagnosis else "")
                if i in (3, 4):
                    suspected.append(g.diagnosis is not None and g.diagnosis.level >= Level.WARN)
            hit += all(suspected)
    assert hit >= 10, hit
