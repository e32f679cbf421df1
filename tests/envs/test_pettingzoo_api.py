"""PettingZoo's own compliance checks, and determinism rollouts (same seed, same trajectory)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from envs import intersection_v0, roundabout_v0
from envs.scenarios import load_scenarios, random_suite


def multi_scenarios():
    """The paper's cases plus a randomized suite with every scripted behaviour."""
    return load_scenarios("paper") + random_suite(
        12, seed=3, behaviors={"lawful": 1, "malicious": 1, "aggressive": 1, "deceptive": 1})


@pytest.fixture(autouse=True)
def _quiet_agent_name_warning():
    # PettingZoo recommends names like "player_0"; ours are the paper's roles
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="We recommend agents to be named")
        yield


WORLDS = {"intersection": intersection_v0, "roundabout": roundabout_v0}
both_worlds = pytest.mark.parametrize("world", sorted(WORLDS))


@both_worlds
def test_parallel_api(world):
    parallel_api_test(WORLDS[world].parallel_env(), num_cycles=1000)


@both_worlds
def test_parallel_api_multi_scenario(world):
    parallel_api_test(WORLDS[world].parallel_env(scenarios=multi_scenarios()), num_cycles=1000)


@both_worlds
def test_parallel_seed(world):
    parallel_seed_test(WORLDS[world].parallel_env)


@both_worlds
def test_parallel_seed_multi_scenario(world):
    suite = multi_scenarios()
    parallel_seed_test(lambda: WORLDS[world].parallel_env(scenarios=suite))


@both_worlds
def test_aec_api(world):
    api_test(WORLDS[world].env(), num_cycles=1000)


def test_aec_api_multi_scenario():
    api_test(intersection_v0.env(scenarios=multi_scenarios()), num_cycles=1000)


def test_spaces_are_cached_and_metadata_declared():
    env = intersection_v0.parallel_env()
    assert env.possible_agents == ["ego", "target"]
    assert env.agents == []
    assert env.observation_space("ego") is env.observation_space("ego")
    assert env.action_space("target") is env.action_space("target")
    # the ego's 0.5 m/s^2 action grid (19 actions) and the target's paper grid (10)
    assert env.action_space("ego").n == len(env.accelerations("ego")) == 19
    assert env.action_space("target").n == len(env.accelerations("target")) == 10
    assert env.observation_space("ego").shape == (20,)
    assert env.metadata["name"] == "intersection_v0"
    assert "rgb_array" in env.metadata["render_modes"]
    env.reset(seed=0)
    assert env.agents == ["ego", "target"]


def trajectory(env, seed, n_episodes=3):
    """Observations, rewards and flags of a few episodes with pre-drawn random actions."""
    rng = np.random.default_rng(seed)
    out = []
    for ep in range(n_episodes):
        obs, infos = env.reset(seed=seed + ep)
        out.append(("reset", env.scenario.name, {a: o.copy() for a, o in obs.items()}))
        while env.agents:
            actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
            obs, rew, term, trunc, infos = env.step(actions)
            out.append((actions, {a: o.copy() for a, o in obs.items()}, rew, term, trunc,
                        {a: (i["U"], i["TTC"], i["speed"]) for a, i in infos.items()}))
    return out


def assert_same(t1, t2):
    assert len(t1) == len(t2)
    for a, b in zip(t1, t2):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            if isinstance(x, dict) and x and isinstance(next(iter(x.values())), np.ndarray):
                assert x.keys() == y.keys()
                for k in x:
                    np.testing.assert_array_equal(x[k], y[k])
            else:
                assert x == y


@pytest.mark.parametrize("multi", [False, True])
def test_same_seed_same_trajectory(multi):
    suite = multi_scenarios() if multi else None
    make = lambda: intersection_v0.parallel_env(scenarios=suite)  # noqa: E731
    assert_same(trajectory(make(), 11), trajectory(make(), 11))
    # the same env instance replays too: reset(seed) re-seeds everything
    env = make()
    assert_same(trajectory(env, 5), trajectory(env, 5))


def test_different_seeds_pick_different_scenarios():
    env = intersection_v0.parallel_env(scenarios=multi_scenarios())
    picks = []
    for seed in range(20):
        env.reset(seed=seed)
        picks.append(env.scenario.name)
    assert len(set(picks)) >= 5
    again = []
    for seed in range(20):
        env.reset(seed=seed)
        again.append(env.scenario.name)
    assert picks == again
    # without a seed, successive resets draw from the generator seeded last
    env.reset(seed=0)
    unseeded = [env.reset()[1]["ego"]["scenario_index"] for _ in range(10)]
    env.reset(seed=0)
    assert unseeded == [env.reset()[1]["ego"]["scenario_index"] for _ in range(10)]


def test_default_env_plays_the_paper_cases():
    env = intersection_v0.parallel_env()
    assert [s.name for s in env.scenarios] == ["case_a", "case_b", "case_c", "case_d_25", "case_d_50"]
    names = set()
    for seed in range(30):
        env.reset(seed=seed)
        names.add(env.scenario.name)
    assert names == {s.name for s in env.scenarios}
    single = intersection_v0.parallel_env(scenarios=env.scenarios[3])
    for seed in range(5):
        single.reset(seed=seed)
        assert single.scenario.name == "case_d_25"
