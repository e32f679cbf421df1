"""Longitudinal kinematics (envs.kinematics, paper eq1–eq4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from aseq_marl.model.ops import ARRAY, SCALAR
from envs.kinematics import VehicleState, advance

cap_st = st.floats(0.5, 40.0)
acc_st = st.floats(-10.0, 10.0)
tau_st = st.floats(0.0, 2.0)


@st.composite
def motion(draw):
    cap = draw(cap_st)
    v = draw(st.floats(0.0, 1.0)) * cap
    return v, draw(acc_st), draw(tau_st), cap


@given(motion())
def test_scalar_and_array_backends_agree(m):
    v, a, tau, cap = m
    ds, v1 = advance(v, a, tau, cap, SCALAR)
    ds_a, v1_a = advance(np.array([v]), np.array([a]), tau, cap, ARRAY)
    assert ds_a[0] == pytest.approx(ds, rel=1e-12, abs=1e-12)
    assert v1_a[0] == pytest.approx(v1, rel=1e-12, abs=1e-12)


@given(motion())
def test_speed_stays_in_range_and_distance_is_never_negative(m):
    v, a, tau, cap = m
    ds, v1 = advance(v, a, tau, cap)
    assert 0.0 <= v1 <= cap
    assert ds >= 0.0
    # no faster than the cap, no slower than standing still
    assert ds <= cap * tau + 1e-9


@given(motion(), st.floats(0.0, 1.0))
def test_motion_composes_exactly(m, split):
    # exact piecewise-constant-acceleration motion: two half steps = one whole step
    v, a, tau, cap = m
    t1 = split * tau
    ds1, v_mid = advance(v, a, t1, cap)
    ds2, v_end = advance(v_mid, a, tau - t1, cap)
    ds, v1 = advance(v, a, tau, cap)
    assert ds1 + ds2 == pytest.approx(ds, rel=1e-9, abs=1e-9)
    assert v_end == pytest.approx(v1, rel=1e-9, abs=1e-9)


@given(motion(), st.floats(0.0, 1.0))
def test_distance_grows_with_time(m, frac):
    v, a, tau, cap = m
    assert advance(v, a, frac * tau, cap)[0] <= advance(v, a, tau, cap)[0] + 1e-12


def test_braking_to_a_stop_is_exact():
    # 10 m/s at -5 m/s^2 stops after 2 s, having covered v^2 / (2|a|) = 100 / 10 = 10 m
    ds, v = advance(10.0, -5.0, 3.0, 12.0)
    assert (ds, v) == (pytest.approx(10.0), 0.0)
    # and stays stopped however long the interval
    assert advance(10.0, -5.0, 100.0, 12.0) == (pytest.approx(10.0), 0.0)
    # exactly at the stop time: same distance
    assert advance(10.0, -5.0, 2.0, 12.0)[0] == pytest.approx(10.0)


def test_saturating_at_the_cap_is_exact():
    # 10 m/s at +2 m/s^2 with cap 12: reaches 12 after t_sat = 1 s, covering
    # 10*1 + 0.5*2*1^2 = 11 m, then 12 m/s for the remaining 1 s: 11 + 12 = 23 m
    ds, v = advance(10.0, 2.0, 2.0, 12.0)
    assert (ds, v) == (pytest.approx(23.0), 12.0)
    # at the cap already: just cruises
    assert advance(12.0, 3.0, 0.5, 12.0) == (pytest.approx(6.0), 12.0)


def test_free_motion():
    # 5 m/s at +1 m/s^2 for 2 s: 5*2 + 0.5*1*4 = 12 m, 7 m/s
    assert advance(5.0, 1.0, 2.0, 12.0) == (pytest.approx(12.0), pytest.approx(7.0))
    # holding speed
    assert advance(10.0, 0.0, 0.1, 12.0) == (pytest.approx(1.0), 10.0)
    # standing still and braking: nothing happens, nothing divides by zero
    assert advance(0.0, -6.0, 0.1, 12.0) == (0.0, 0.0)


def test_array_backend_broadcasts_over_actions():
    acc = np.arange(-6.0, 4.0)
    ds, v = advance(10.0, acc, 0.1, 12.0, ARRAY)
    assert ds.shape == v.shape == (10,)
    assert np.all(np.diff(ds) > 0)  # more acceleration, more distance
    for i, a in enumerate(acc):
        assert (ds[i], v[i]) == pytest.approx(advance(10.0, float(a), 0.1, 12.0))


def test_vehicle_state_copy_is_independent():
    s = VehicleState(1.0, 2.0, 3.0)
    c = s.copy()
    c.s = 5.0
    assert s == VehicleState(1.0, 2.0, 3.0) and c.v == 2.0 and c.a == 3.0


def test_scalar_advance_equals_the_array_path_bit_for_bit():
    """The scalar fast path (neither stopping nor saturating) and the full formulas agree with the
    array backend element by element, over the usual, stopping and saturating cases."""
    from aseq_marl.model.ops import ARRAY, SCALAR
    from envs.kinematics import advance as adv
    rng = np.random.default_rng(4)
    v = rng.uniform(0.0, 15.0, 3000)
    a = rng.integers(-6, 4, 3000).astype(float)
    tau = rng.uniform(0.0, 0.1, 3000)
    ds, vn = adv(v, a, tau, 13.9, ARRAY)
    ref = [adv(float(v[k]), float(a[k]), float(tau[k]), 13.9, SCALAR) for k in range(3000)]
    np.testing.assert_array_equal(ds, [r[0] for r in ref])
    np.testing.assert_array_equal(vn, [r[1] for r in ref])
    assert (v + a * tau < 0).sum() > 10 and (v + a * tau > 13.9).sum() > 10  # both branches were taken


def test_advance_free_equals_advance_bit_for_bit():
    """advance_free (the limit formulas on the elements at a limit only) gives advance's values."""
    from envs.kinematics import advance_free
    rng = np.random.default_rng(3)
    v = rng.uniform(0.0, 20.0, 5000)
    v[:200] = 0.0
    v[200:400] = 20.0
    a = rng.choice(np.arange(-6.0, 3.01, 0.5), v.size)
    for tau in (0.1, 0.37):
        want = advance(v, a, tau, 20.0, ARRAY)
        got = advance_free(v, a, tau, 20.0, v + a * tau, v * tau + 0.5 * a * tau * tau)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)
    free = rng.uniform(1.0, 2.0, 10)  # nobody at a limit: the free motion itself
    ds, v1 = advance_free(free, np.zeros(10), 0.1, 20.0, free + 0.0, free * 0.1)
    np.testing.assert_array_equal(ds, free * 0.1)
    np.testing.assert_array_equal(v1, free)
