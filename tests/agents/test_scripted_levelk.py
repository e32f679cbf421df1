"""Targets that reason at an order (agents.scripted.LEVEL_K_BEHAVIORS): the belief-dependent
'reactive' target, through the registry, with parameters; and the deceptive target's feint."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agents.oracle import OraclePolicy
from agents.registry import behaviors, check_scenarios, make_target_policy
from agents.scripted import LEVEL_K_BEHAVIORS, Reactive
from aseq_marl.episode import run_episode
from aseq_marl.metrics import episode_metrics
from envs import observation as O
from envs.intersection import IntersectionEnv
from envs.scenarios import ScenarioError, random_suite

ACC = IntersectionEnv().accelerations("target")


def _obs(**kw):
    base = dict(own_speed=10.0, own_to_conflict=30.0, other_speed=10.0, other_to_conflict=25.0,
                other_time_to_conflict=2.5)
    return O.make(**{**base, **kw})


def test_reactive_is_registered_with_parameters():
    assert "reactive" in behaviors() and set(LEVEL_K_BEHAVIORS) == {"reactive"}
    pol = make_target_policy("reactive", ACC, yield_accel_mps2=-1.5, cruise_speed_mps=11.0)
    assert isinstance(pol, Reactive) and pol.ego_yield_a == -1.5 and pol.cruise == 11.0
    with pytest.raises(ValueError, match="yield_accel_mps2"):
        make_target_policy("reactive", ACC, yield_accel_mps2=1.0)
    sc = random_suite(1, 1, behaviors={"reactive": 1.0})[0]
    bad = [replace(sc, target=replace(sc.target, params={"nerve": 1.0}))]
    with pytest.raises(ScenarioError, match="target.params"):
        check_scenarios(bad)


def test_reactive_goes_when_it_believes_the_ego_yields_and_yields_otherwise():
    pol = make_target_policy("reactive", ACC)
    lawful = make_target_policy("lawful", ACC)
    ego_brakes = _obs(other_accel=-2.0)
    ego_holds = _obs(other_accel=0.0)
    ego_stopped = _obs(other_speed=0.0, other_accel=0.0)
    assert pol.believes_ego_yields(ego_brakes) and pol.believes_ego_yields(ego_stopped)
    assert not pol.believes_ego_yields(ego_holds)
    assert ACC[pol.act(ego_brakes)] >= 0.0 and ACC[pol.act(ego_stopped)] >= 0.0  # goes, never brakes
    assert pol.act(ego_holds) == lawful.act(ego_holds)  # otherwise it is lawful
    assert ACC[pol.act(ego_holds)] < 0.0  # ... and that lawful target yields here
    # an ego already past its conflict point is not yielding, whatever it does
    assert not pol.believes_ego_yields(_obs(other_accel=-3.0, other_to_conflict=-2.0))


def test_reactive_act_batch_equals_act():
    rng = np.random.default_rng(5)
    obs = rng.uniform(-30, 60, (2000, O.SIZE)).astype(np.float32)
    obs[:, O.OWN_SPEED] = rng.uniform(0, 20, 2000)
    obs[:, O.OTHER_SPEED] = rng.uniform(0, 20, 2000)
    obs[:, O.OTHER_ACCEL] = rng.uniform(-6, 3, 2000)
    obs[:, O.OTHER_PRESENT] = rng.random(2000) < 0.9
    for params in ({}, {"yield_accel_mps2": -2.0, "cruise_speed_mps": 9.0}):
        pol = make_target_policy("reactive", ACC, **params)
        np.testing.assert_array_equal(pol.act_batch(obs), [pol.act(o) for o in obs])


def test_the_oracle_crosses_reactive_targets_without_collision():
    suite = random_suite(6, 23, behaviors={"reactive": 1.0})
    env = IntersectionEnv(scenarios=suite)
    for sc in suite:
        log = run_episode(env, {"ego": OraclePolicy(env)}, seed=0, scenario=sc.name)
        m = episode_metrics(log)
        assert not m.collided and m.crossing_time_s is not None


def test_reactive_exploits_a_yielding_ego_where_lawful_waits():
    """Against an ego that brakes, 'reactive' goes first; 'lawful' yields to the same ego."""
    from agents.scripted import make_ego_policy
    suite = random_suite(8, 29, behaviors={"reactive": 1.0})
    first = {}
    for behavior in ("reactive", "lawful"):
        sc = [replace(s, target=replace(s.target, behavior=behavior)) for s in suite]
        env = IntersectionEnv(scenarios=sc)
        n = 0
        for s in sc:
            log = run_episode(env, {"ego": make_ego_policy("yielding", env.accelerations("ego"))}, seed=0, scenario=s.name)
            past = {a: np.flatnonzero(log.vehicles[a]["s"] > env.world.s_conflict[a]) for a in ("ego", "target")}
            t_first = past["target"][0] if past["target"].size else np.inf
            e_first = past["ego"][0] if past["ego"].size else np.inf
            n += int(t_first < e_first)
        first[behavior] = n
    assert first["reactive"] > first["lawful"]
