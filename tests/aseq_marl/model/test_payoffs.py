"""Payoff models (aseq_marl.model.payoffs, paper eq5–eq14 and the malicious payoff of §III)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from aseq_marl.model.config import EnvConfig, MaliciousPayoffConfig, PayoffConfig
from aseq_marl.model.ops import ARRAY, SCALAR
from aseq_marl.model.payoffs import (
    Kin,
    MaliciousPayoff,
    PayoffParts,
    StandardPayoff,
    adaptive_safety_weight,
    distance_to_centre,
    make_payoff,
    time_to_collision,
)
from envs import intersection_v0

STD = StandardPayoff(PayoffConfig(), speed_limit_mps=12.0, a_min=-6.0, a_max=3.0)
STD_FIXED = StandardPayoff(PayoffConfig(adaptive_weights=False), speed_limit_mps=12.0, a_min=-6.0, a_max=3.0)
MAL = MaliciousPayoff(MaliciousPayoffConfig(), speed_limit_mps=12.0)
MAL_FIXED = MaliciousPayoff(MaliciousPayoffConfig(adaptive_weights=False), speed_limit_mps=12.0)
MODELS = [STD, STD_FIXED, MAL, MAL_FIXED]

# documented point: the ego 20 m south of the centre driving north at 10 m/s,
# braking at -3 after holding (a_prev = 0), 30 m left to clear; the other vehicle
# 20 m north of the centre driving south at 10 m/s.
EGO = Kin(x=0.0, y=-20.0, vx=0.0, vy=10.0, v=10.0, a=-3.0, a_prev=0.0, remaining=30.0)
ONCOMING = Kin(x=0.0, y=20.0, vx=0.0, vy=-10.0, v=10.0, a=0.0, a_prev=0.0, remaining=50.0)


# -- hand-computed values -------------------------------------------------------------------

def test_ttc_at_the_documented_point():
    # r = (0, 40), v_rel = (0, -10) - (0, 10) = (0, -20): r.v_rel = -800 < 0 (closing),
    # |v_rel|^2 = 400, TTC = 800 / 400 = 2 s, the same seen from either vehicle
    assert time_to_collision(EGO, ONCOMING) == pytest.approx(2.0)
    assert time_to_collision(ONCOMING, EGO) == pytest.approx(2.0)


def test_standard_payoff_terms_at_the_documented_point():
    p = STD.evaluate(EGO, ONCOMING)
    # f_s, moving branch (v = 10 > v_- = 2): 1 - exp(-k1 (TTC - TTC_min)) = 1 - e^-1 = 0.632121
    assert p.f_s == pytest.approx(0.6321206, abs=1e-6)
    # f_e: (t - t_min)/t_min = v_max/v - 1 = 12/10 - 1 = 0.2, exp(-0.2) = 0.818731
    assert p.f_e == pytest.approx(0.8187308, abs=1e-6)
    # f_c: 1 - k3 |a - a_prev| / (a_max - a_min) = 1 - 3/9 = 0.666667
    assert p.f_c == pytest.approx(0.6666667, abs=1e-6)
    # W_s: TTC = 2 <= TTC_crit = 3: 1/3 + 2/3 (1 - exp(-k * 3/2)) = 1/3 + 2/3 * 0.776870 = 0.851247
    assert p.W_s == pytest.approx(0.8512466, abs=1e-6)
    # W_e = W_c = (1 - W_s)/2 = 0.074377
    assert p.W_e == p.W_c == pytest.approx(0.0743767, abs=1e-6)
    # U = 0.851247*0.632121 + 0.074377*0.818731 + 0.074377*0.666667 = 0.648569
    assert p.U == pytest.approx(0.6485694, abs=1e-6)
    assert p.TTC == pytest.approx(2.0)


def test_standard_payoff_with_fixed_weights():
    p = STD_FIXED.evaluate(EGO, ONCOMING)
    # Case A: (0.4, 0.3, 0.3) regardless of TTC: 0.4*0.632121 + 0.3*0.818731 + 0.3*0.666667 = 0.698467
    assert (p.W_s, p.W_e, p.W_c) == (0.4, 0.3, 0.3)
    assert p.U == pytest.approx(0.6984674, abs=1e-6)


def test_safety_payoff_slow_branch_is_the_distance_decay():
    slow = EGO._replace(x=1.75, v=1.0)
    # v = 1 <= v_- = 2: f_s = E(t+1) = exp(-beta d), d = sqrt(1.75^2 + 20^2) = 20.0764 m,
    # exp(-0.05 * 20.0764) = 0.366477
    assert STD.evaluate(slow, ONCOMING).f_s == pytest.approx(0.3664765, abs=1e-6)
    # exactly at the threshold speed the slow branch applies too
    assert STD.evaluate(slow._replace(v=2.0), ONCOMING).f_s == pytest.approx(0.3664765, abs=1e-6)
    assert distance_to_centre(slow) == pytest.approx(20.0764165, abs=1e-6)


def test_safety_payoff_is_clipped_below():
    # TTC = 0.1 s: 1 - exp(-(0.1 - 1)) = 1 - e^0.9 = -1.46, clipped to -1
    close = ONCOMING._replace(y=-18.0)  # r = (0, 2), v_rel = (0, -20): TTC = 40/400 = 0.1
    p = STD.evaluate(EGO, close)
    assert p.TTC == pytest.approx(0.1)
    assert p.f_s == -1.0
    # TTC = 0.5 s: 1 - e^0.5 = -0.648721 (inside [-1, 1], not clipped)
    assert STD.evaluate(EGO, ONCOMING._replace(y=-10.0)).f_s == pytest.approx(-0.6487213, abs=1e-6)


def test_efficiency_payoff_edge_cases():
    assert STD.evaluate(EGO._replace(remaining=0.0), ONCOMING).f_e == 1.0  # cleared
    assert STD.evaluate(EGO._replace(remaining=-3.0), ONCOMING).f_e == 1.0
    assert STD.evaluate(EGO._replace(v=12.0), ONCOMING).f_e == pytest.approx(1.0)  # at the limit
    # v = 1: exp(-(12 - 1)) = 1.67e-5; standing still: 0, not NaN
    assert STD.evaluate(EGO._replace(v=1.0), ONCOMING).f_e == pytest.approx(1.670170e-5, rel=1e-5)
    assert STD.evaluate(EGO._replace(v=0.0), ONCOMING).f_e == 0.0
    # a speeding (target) vehicle: 12/15 - 1 = -0.2, exp(0.2) = 1.2214 > 1
    assert STD.evaluate(EGO._replace(v=15.0), ONCOMING).f_e == pytest.approx(1.2214028, abs=1e-6)


def test_adaptive_weight_values():
    # above TTC_crit the floor 1/3; at it the rising branch: 1/3 + 2/3 (1 - e^-1) = 0.754747
    # (eq13 as printed is discontinuous at TTC_crit; kept literal)
    assert adaptive_safety_weight(3.0 + 1e-9, 3.0, 1.0) == pytest.approx(1 / 3)
    assert adaptive_safety_weight(3.0, 3.0, 1.0) == pytest.approx(0.7547470, abs=1e-6)
    assert adaptive_safety_weight(math.inf, 3.0, 1.0) == pytest.approx(1 / 3)
    # TTC = 0.5: 1/3 + 2/3 (1 - e^-6) = 0.998347; TTC -> 0: 1
    assert adaptive_safety_weight(0.5, 3.0, 1.0) == pytest.approx(0.9983475, abs=1e-6)
    assert adaptive_safety_weight(0.0, 3.0, 1.0) == pytest.approx(1.0)


def test_malicious_payoff_terms_at_the_documented_point():
    p = MAL.evaluate(ONCOMING, EGO)
    # d = 40 m, TTC = 2 s: f_s = exp(-d/D)(1 - exp(-TTC/T)) = e^-4 (1 - e^-1) = 0.0183156 * 0.632121 = 0.0115777
    assert p.f_s == pytest.approx(0.0115777, abs=1e-6)
    # f_e = v / v_max = 10 / 12
    assert p.f_e == pytest.approx(10 / 12)
    assert p.f_c == 0.0
    # same adaptive weights as above: U = 0.851247*0.0115777 + 0.074377*0.833333 = 0.0718361
    assert p.W_s == pytest.approx(0.8512466, abs=1e-6)
    assert p.U == pytest.approx(0.0718361, abs=1e-6)
    # not closing: TTC = inf, f_s = exp(-d/D) = e^-4
    away = ONCOMING._replace(vy=10.0)
    assert MAL.evaluate(away, EGO._replace(vy=10.0)).f_s == pytest.approx(math.exp(-4.0))
    assert MAL_FIXED.evaluate(ONCOMING, EGO).U == pytest.approx(0.4 * 0.0115777 + 0.3 * 10 / 12, abs=1e-6)


def test_make_payoff():
    cfg = EnvConfig()
    assert isinstance(make_payoff("standard", cfg, "ego"), StandardPayoff)
    m = make_payoff("malicious", cfg, "target")
    assert isinstance(m, MaliciousPayoff) and m.v_max == 12.0
    assert make_payoff("standard", cfg, "ego").a_span == 9.0
    with pytest.raises(ValueError, match="unknown payoff model 'greedy' for ego"):
        make_payoff("greedy", cfg, "ego")


# -- properties over random post-decision states -------------------------------------------------

finite = st.floats(-1e6, 1e6)
speed = st.one_of(st.just(0.0), st.floats(0.0, 30.0))
heading = st.floats(-math.pi, math.pi)
accel = st.floats(-6.0, 3.0)


@st.composite
def kin(draw, near=None):
    if near is None:
        x, y = draw(finite), draw(finite)
    else:
        how = draw(st.sampled_from(["coincident", "close", "huge", "random"]))
        x, y = {"coincident": (near.x, near.y),
                "close": (near.x + draw(st.floats(-3, 3)), near.y + draw(st.floats(-3, 3))),
                "huge": (near.x + 1e9, near.y - 1e9),
                "random": (draw(finite), draw(finite))}[how]
    if near is not None and draw(st.booleans()):
        v, vx, vy = near.v, near.vx, near.vy  # zero relative velocity
    else:
        v, h = draw(speed), draw(heading)
        vx, vy = v * math.cos(h), v * math.sin(h)
    return Kin(x, y, vx, vy, v, draw(accel), draw(accel), draw(st.floats(-50.0, 300.0)))


@st.composite
def pair(draw):
    own = draw(kin())
    return own, draw(kin(near=own))


def _all_finite_or_inf(parts: PayoffParts):
    for name, val in parts._asdict().items():
        arr = np.asarray(val, dtype=float)
        assert not np.isnan(arr).any(), name
        if name != "TTC":
            assert np.isfinite(arr).all(), name


@given(pair(), st.sampled_from(MODELS))
def test_no_nan_ever(kp, model):
    own, other = kp
    _all_finite_or_inf(model.evaluate(own, other, SCALAR))
    arr = lambda k: Kin(*[np.array([f]) for f in k])  # noqa: E731
    _all_finite_or_inf(model.evaluate(arr(own), arr(other), ARRAY))


@given(pair())
def test_ttc_is_inf_exactly_when_not_closing(kp):
    own, other = kp
    ttc = time_to_collision(own, other)
    rx, ry = other.x - own.x, other.y - own.y
    wx, wy = other.vx - own.vx, other.vy - own.vy
    dot, vv = rx * wx + ry * wy, wx * wx + wy * wy
    if dot >= 0 or vv <= 1e-12:
        assert ttc == math.inf
    else:
        assert 0 < ttc < math.inf
        assert ttc == pytest.approx(-dot / vv)
    assert time_to_collision(other, own) == ttc  # symmetric


def test_ttc_special_cases():
    assert time_to_collision(EGO, EGO) == math.inf  # coincident, same velocity
    assert time_to_collision(EGO, ONCOMING._replace(vx=0.0, vy=10.0)) == math.inf  # parallel, same speed
    assert time_to_collision(EGO, ONCOMING._replace(x=0.0, y=-20.0)) == math.inf  # coincident: r = 0
    assert time_to_collision(EGO, ONCOMING._replace(vy=20.0)) == math.inf  # ahead and faster: opening


@given(pair(), st.sampled_from([STD, MAL]))
def test_weights_are_in_range_and_sum_to_one(kp, model):
    p = model.evaluate(*kp)
    assert 1 / 3 - 1e-12 <= p.W_s <= 1.0 + 1e-12
    assert p.W_e == p.W_c
    assert p.W_s + p.W_e + p.W_c == pytest.approx(1.0, abs=1e-12)


@given(pair())
def test_safety_payoff_range(kp):
    p = STD.evaluate(*kp)
    assert -1.0 <= p.f_s <= 1.0
    assert 0.0 <= p.f_e
    m = MAL.evaluate(*kp)
    assert 0.0 <= m.f_s <= 1.0


@given(st.floats(0.0, 9.0), st.floats(0.0, 9.0), st.floats(-6.0, 3.0))
def test_comfort_decreases_with_the_acceleration_change(d1, d2, a_prev):
    if abs(d1 - d2) < 1e-9:
        return
    lo, hi = sorted((d1, d2))
    f = lambda d: STD.comfort(EGO._replace(a=a_prev + d, a_prev=a_prev))  # noqa: E731
    assert f(lo) > f(hi)
    assert f(-lo) == pytest.approx(f(lo))  # only |Δa| matters
    assert f(0.0) == 1.0 and f(9.0) == pytest.approx(0.0)


@given(st.lists(pair(), min_size=1, max_size=8), st.sampled_from(MODELS))
def test_scalar_and_array_backends_agree(kps, model):
    own = Kin(*[np.array([k[0][i] for k in kps]) for i in range(8)])
    other = Kin(*[np.array([k[1][i] for k in kps]) for i in range(8)])
    arr = model.evaluate(own, other, ARRAY)
    for j, (o, t) in enumerate(kps):
        sca = model.evaluate(o, t, SCALAR)
        for name in PayoffParts._fields:
            a = float(np.broadcast_to(getattr(arr, name), (len(kps),))[j])
            s = float(getattr(sca, name))
            if math.isinf(s):
                assert a == s, name
            else:
                assert a == pytest.approx(s, rel=1e-9, abs=1e-12), name


# -- the game's look-ahead agrees with the env --------------------------------------------------------

@pytest.mark.parametrize("scenario", ["case_a", "case_d_50"])
@pytest.mark.parametrize("ego_payoff", ["standard", "malicious"])
def test_lookahead_payoff_equals_the_env_info(scenario, ego_payoff):
    # the paper's instant actuator: every random action applies as chosen (the jerk-limited
    # world's reachable rows are checked in tests/aseq_marl/method/test_reward_batch.py)
    env = intersection_v0.parallel_env(config={"ego_payoff": ego_payoff, "target_payoff": "malicious",
                                               "world": {"ego": {"jerk_limit_mps3": None}}})
    world = env.world
    rng = np.random.default_rng(1)
    env.reset(seed=0, options={"scenario": scenario})
    checked = 0
    n_e, n_t = len(env.accelerations("ego")), len(env.accelerations("target"))
    while len(env.agents) == 2:
        e0, t0 = env.vehicles["ego"], env.vehicles["target"]
        ke = world.lookahead("ego", e0, axis=0)
        kt = world.lookahead("target", t0, axis=1)
        parts_e = env.payoffs["ego"].evaluate(ke, kt, ARRAY)
        parts_t = env.payoffs["target"].evaluate(kt, ke, ARRAY)
        i, j = int(rng.integers(n_e)), int(rng.integers(n_t))
        _, _, _, _, infos = env.step({"ego": i, "target": j})
        for parts, agent in ((parts_e, "ego"), (parts_t, "target")):
            for name in PayoffParts._fields:
                got = float(np.broadcast_to(getattr(parts, name), (n_e, n_t))[i, j])
                want = infos[agent][name]
                if math.isinf(want):
                    assert got == want, (agent, name)
                else:
                    assert got == pytest.approx(want, rel=1e-9, abs=1e-12), (agent, name)
        checked += 1
    assert checked >= 10
