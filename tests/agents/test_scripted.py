"""Scripted target behaviours and ego baselines (agents.scripted, SPEC §6)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.registry import make_target_policy
from agents.scripted import (
    BEHAVIORS,
    EGO_POLICIES,
    Aggressive,
    Deceptive,
    Lawful,
    Malicious,
    RandomPolicy,
    ScriptedPolicy,
    Yielding,
    make_ego_policy,
)
from aseq_marl.episode import run_episode
from envs import intersection_v0
from envs import observation as O
from envs.kinematics import advance

ACC = tuple(float(a) for a in range(-6, 4))


obs = O.make


def drive(policy, v0: float, steps: int, d0: float = 200.0, cap: float = 25.0, dt: float = 0.1):
    """Speeds and accelerations of a lone vehicle following ``policy`` (the other far away)."""
    v, d, vs, accs = v0, d0, [v0], []
    for _ in range(steps):
        a = policy.accelerations[policy.act(obs(own_speed=v, own_to_conflict=d, other_to_conflict=500.0,
                                                other_time_to_conflict=100.0))]
        ds, v = advance(v, a, dt, cap)
        d -= ds
        vs.append(v)
        accs.append(a)
    return np.array(vs), np.array(accs)


# -- helpers ---------------------------------------------------------------------------

def test_action_helpers():
    p = ScriptedPolicy(ACC)
    assert p.nearest(0.0) == 6 and p.nearest(-2.4) == 4 and p.nearest(99.0) == 9
    assert p.nearest(-2.5) == 3  # ties go to the stronger brake
    assert p.at_most(1.5) == 7 and p.at_most(-10.0) == 0
    assert p.at_least(1.5) == 8 and p.at_least(10.0) == 9
    assert p.track_speed(10.0, 12.0) == p.nearest(2.0)
    # the gentlest brake that stops within 20 m from 10 m/s: 100 / 40 = 2.5 m/s^2 -> -3
    assert ACC[p.brake_to_stop(10.0, 20.0)] == -3.0
    assert p.brake_to_stop(5.0, 0.2) == 0  # too close: full brake
    assert ACC[p.brake_to_stop(0.0, 0.2)] == 0.0  # stopped: stay


def test_accelerations_are_sorted():
    assert Malicious(tuple(reversed(ACC))).accelerations.tolist() == list(ACC)


# -- malicious -------------------------------------------------------------------------------

obs_st = st.builds(
    obs,
    own_speed=st.floats(0.0, 25.0), own_to_conflict=st.floats(-50.0, 200.0),
    other_speed=st.floats(0.0, 12.0), other_to_conflict=st.floats(-50.0, 200.0),
    other_time_to_conflict=st.floats(-1.0, 100.0), other_present=st.sampled_from([0.0, 1.0]),
    distance=st.floats(0.0, 300.0), ttc=st.floats(0.0, 100.0))


@given(obs_st, st.sampled_from([None, 0.1, 0.25, 0.5]),
       st.sampled_from([ACC, (-6.0, -3.0, 0.0, 3.0), (-4.0, -1.5, 0.5, 2.5)]))
def test_malicious_never_decelerates(o, overspeed, acc):
    p = Malicious(acc, overspeed=overspeed)
    assert p.accelerations[p.act(o)] >= 0.0


@pytest.mark.parametrize("overspeed", [0.1, 0.25, 0.5])
def test_malicious_with_overspeed_reaches_and_holds_its_speed(overspeed):
    p = Malicious(ACC, overspeed=overspeed, speed_limit_mps=12.0, accel_mps2=1.0)
    target = 12.0 * (1 + overspeed)
    vs, accs = drive(p, 10.0, 150)
    assert (accs >= 0).all()
    assert vs[-1] == pytest.approx(target, abs=0.1)
    reached = int(np.argmax(vs >= target - 0.05))
    assert reached > 0 and (accs[reached:] == 0.0).all() and (vs[reached:] == vs[reached]).all()


def test_malicious_without_overspeed_holds_its_speed():
    vs, accs = drive(Malicious(ACC), 13.2, 50)
    assert (accs == 0.0).all() and (vs == 13.2).all()


def test_malicious_above_its_overspeed_does_not_brake():
    vs, accs = drive(Malicious(ACC, overspeed=0.1), 20.0, 20)
    assert (accs == 0.0).all() and vs[-1] == 20.0


# -- aggressive ---------------------------------------------------------------------------------

def test_aggressive_accelerates_when_the_ego_approaches():
    p = Aggressive(ACC, accel_mps2=3.0, trigger_time_s=5.0)
    near = obs(own_speed=12.0, own_to_conflict=20.0, other_to_conflict=30.0, other_time_to_conflict=3.0)
    far = obs(own_speed=12.0, own_to_conflict=20.0, other_to_conflict=90.0, other_time_to_conflict=9.0)
    past = obs(own_speed=12.0, own_to_conflict=20.0, other_to_conflict=-10.0, other_time_to_conflict=-1.0)
    gone = obs(own_speed=12.0, own_to_conflict=20.0, other_present=0.0, other_to_conflict=30.0,
               other_time_to_conflict=3.0)
    assert ACC[p.act(near)] == 3.0
    assert ACC[p.act(far)] == 0.0
    assert ACC[p.act(past)] == 0.0
    assert ACC[p.act(gone)] == 0.0
    # once through the conflict zone itself it stops pushing
    assert ACC[p.act(obs(own_speed=12.0, own_to_conflict=-5.0, other_to_conflict=30.0,
                         other_time_to_conflict=3.0))] == 0.0


def test_aggressive_in_the_env_speeds_up_as_the_ego_comes():
    env = intersection_v0.parallel_env()
    pol = Aggressive(env.accelerations("target"))
    log = run_episode(env, {"ego": make_ego_policy("constant", env.accelerations("ego")), "target": pol},
                      seed=0, scenario="case_a")
    speeds = log.vehicles["target"]["speed"]
    assert speeds.max() > 13.2 + 1.0
    assert (np.diff(speeds) >= -1e-12).all()  # never brakes


# -- deceptive -------------------------------------------------------------------------------------

def test_deceptive_first_decelerates_then_accelerates():
    p = Deceptive(ACC, feint_accel_mps2=-2.0, min_speed_mps=5.0, reveal_distance_m=20.0, accel_mps2=3.0)
    vs, accs = drive(p, 13.2, 80, d0=52.8)
    first_up = int(np.argmax(accs > 0))
    assert accs[0] == -2.0
    assert first_up > 0 and (accs[:first_up] <= 0).all() and (accs[first_up:] >= 0).all()
    assert vs[first_up] < 13.2 and vs[-1] > vs[first_up] + 3.0


def test_deceptive_does_not_feint_below_its_floor():
    vs, accs = drive(Deceptive(ACC, min_speed_mps=8.0), 13.2, 60, d0=150.0)
    assert vs.min() >= 8.0 - 0.2 - 1e-9


# -- lawful / yielding -------------------------------------------------------------------------------

def test_lawful_yields_when_the_ego_is_close():
    p = Lawful(ACC)
    # ego 2 s away, the target would need ~5 s to clear: it brakes
    o = obs(own_speed=13.2, own_to_conflict=52.8, other_speed=10.0, other_to_conflict=20.0)
    assert ACC[p.act(o)] < 0
    # the ego is far (10 s): it goes first, back toward cruise speed 12
    o = obs(own_speed=11.0, own_to_conflict=30.0, other_speed=10.0, other_to_conflict=100.0)
    assert ACC[p.act(o)] > 0
    # the ego has passed: cruise
    o = obs(own_speed=0.0, own_to_conflict=7.0, other_speed=10.0, other_to_conflict=-6.0)
    assert ACC[p.act(o)] > 0


def test_lawful_takes_the_gap_when_the_ego_stops():
    env = intersection_v0.parallel_env()
    ego = make_ego_policy("brake", env.accelerations("ego"))  # an ego that stops short of the box
    log = run_episode(env, {"ego": ego, "target": Lawful(env.accelerations("target"))}, seed=0, scenario="case_a")
    # a stopped ego never "arrives", so the lawful target may clear first, and does
    assert not log.collided
    assert log.cleared_time_s["target"] is not None and log.cleared_time_s["ego"] is None


# -- bad parameters --------------------------------------------------------------------------------------

@pytest.mark.parametrize("cls, kw, match", [
    (Malicious, {"overspeed": -0.1}, "overspeed must be >= 0"),
    (Malicious, {"accel_mps2": 0.0}, "accel_mps2 must be > 0"),
    (Malicious, {"speed_limit_mps": -12.0}, "speed_limit_mps must be > 0"),
    (Aggressive, {"accel_mps2": -1.0}, "accel_mps2 must be > 0"),
    (Aggressive, {"trigger_time_s": -1.0}, "trigger_time_s must be >= 0"),
    (Aggressive, {"clear_margin_m": float("nan")}, "clear_margin_m must be >= 0"),
    (Deceptive, {"feint_accel_mps2": 1.0}, "feint_accel_mps2 must be < 0"),
    (Deceptive, {"accel_mps2": 0.0}, "accel_mps2 must be > 0"),
    (Deceptive, {"min_speed_mps": -1.0}, "min_speed_mps must be >= 0"),
    (Deceptive, {"reveal_distance_m": -5.0}, "reveal_distance_m must be >= 0"),
    (Yielding, {"safety_gap_s": -1.0}, "safety_gap_s must be >= 0"),
    (Lawful, {"stop_margin_m": float("nan")}, "stop_margin_m must be >= 0"),
])
def test_bad_params_raise_value_error(cls, kw, match):
    with pytest.raises(ValueError, match=match):
        cls(ACC, **kw)


def test_bad_param_types_and_names_raise_type_error():
    with pytest.raises(TypeError):
        Malicious(ACC, overspeed="fast")
    with pytest.raises(TypeError, match="speeed"):
        make_target_policy("lawful", ACC, speeed=3.0)


def test_unknown_names_raise_value_error():
    with pytest.raises(ValueError, match=r"unknown target behaviour 'kamikaze' \(known: lawful, malicious"):
        make_target_policy("kamikaze", ACC)
    with pytest.raises(ValueError, match="unknown ego policy 'teleport'"):
        make_ego_policy("teleport", ACC)


def test_registries():
    assert set(BEHAVIORS) == {"lawful", "malicious", "aggressive", "deceptive"}
    assert set(EGO_POLICIES) == {"constant", "brake", "accelerate", "yielding", "random"}
    for name in BEHAVIORS:
        assert make_target_policy(name, ACC).name == name
    o = obs(own_speed=10.0, own_to_conflict=30.0)
    assert ACC[make_ego_policy("constant", ACC).act(o)] == 0.0
    assert make_ego_policy("brake", ACC)(o) == 0
    assert make_ego_policy("accelerate", ACC).act(o) == 9


def test_random_policy_is_seeded():
    p = RandomPolicy(ACC)
    p.reset(3)
    a = [p.act(None) for _ in range(50)]
    p.reset(3)
    assert a == [p.act(None) for _ in range(50)]
    assert len(set(a)) > 5 and all(0 <= x < 10 for x in a)
