"""act_batch of the scripted policies equals act row by row, on random and on real observations."""

import numpy as np
import pytest

from agents.registry import make_target_policy
from agents.scripted import BEHAVIORS, EGO_POLICIES, make_ego_policy
from envs import observation as O
from envs.intersection import IntersectionEnv

ACC = IntersectionEnv().accelerations("target")
EGO_PLUS_2 = int(np.argmin(np.abs(np.asarray(IntersectionEnv().accelerations("ego")) - 2.0)))
"""the ego's +2 m/s^2 action (the ego's grid is finer than the target's)"""


def _random_obs(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-30, 60, (n, O.SIZE)).astype(np.float32)
    obs[:, O.OWN_SPEED] = rng.uniform(0, 20, n)
    obs[:, O.OTHER_SPEED] = rng.uniform(0, 20, n)
    obs[:, O.OTHER_PRESENT] = rng.random(n) < 0.9
    obs[:, O.OTHER_TIME_TO_CONFLICT] = rng.uniform(-1, 10, n)
    obs[:100, O.OWN_SPEED] = 0.0
    obs[100:200, O.OWN_TO_CONFLICT] = rng.uniform(-1, 8, 100)  # around the stop line and the brake-to-stop branch
    return obs


def _rollout_obs():
    env = IntersectionEnv()
    out = []
    for scenario in ("case_a", "case_d_50"):
        obs, _ = env.reset(options={"scenario": scenario})
        pol = make_target_policy("lawful", ACC)
        while env.agents:
            out.append(obs["target"])
            obs, *_ = env.step({a: (pol.act(obs[a]) if a == "target" else EGO_PLUS_2) for a in env.agents})
    return np.array(out)


PARAMS = {"malicious": [{}, {"overspeed": 0.25}], "lawful": [{}, {"safety_gap_s": 0.0, "cruise_speed_mps": 8.0}],
          "aggressive": [{}, {"trigger_time_s": 2.0}], "deceptive": [{}, {"reveal_distance_m": 5.0}]}


@pytest.mark.parametrize("name", sorted(BEHAVIORS))
def test_target_act_batch_equals_act(name):
    for params in PARAMS[name]:
        pol = make_target_policy(name, ACC, **params)
        for obs in (_random_obs(), _rollout_obs()):
            got = pol.act_batch(obs)
            assert got.dtype == np.int64 and got.shape == (len(obs),)
            np.testing.assert_array_equal(got, [pol.act(o) for o in obs])


@pytest.mark.parametrize("name", sorted(set(EGO_POLICIES) - {"random"}))
def test_ego_act_batch_equals_act(name):
    pol = make_ego_policy(name, ACC)
    obs = _random_obs(500)
    np.testing.assert_array_equal(pol.act_batch(obs), [pol.act(o) for o in obs])


def test_choice_helpers_on_arrays():
    pol = make_target_policy("malicious", ACC)
    a = np.linspace(-8, 5, 200, dtype=np.float32)
    np.testing.assert_array_equal(pol.nearest_batch(a), [pol.nearest(x) for x in a])
    np.testing.assert_array_equal(pol.at_most_batch(a), [pol.at_most(x) for x in a])
    np.testing.assert_array_equal(pol.at_least_batch(a), [pol.at_least(x) for x in a])


def _scramble_other(obs, seed):
    """The same observations with every column about the other vehicle (and the pair) redrawn."""
    other = _random_obs(len(obs), seed)
    out = obs.copy()
    cols = list(range(O.OTHER_X, O.TTC + 1)) + [O.OTHER_TIME_TO_CONFLICT]
    out[:, cols] = other[:, cols]
    return out


@pytest.mark.parametrize("name", sorted(BEHAVIORS) + sorted(set(EGO_POLICIES) - {"random"}))
def test_ignores_other_is_true_exactly_when_the_other_vehicle_does_not_matter(name):
    """``ignores_other`` (the oracle shares one target state per layer on it) holds for a
    policy whose actions never change when the other vehicle's columns do; the reactive
    ones (lawful, aggressive, yielding) react on these samples, so they must not claim it."""
    pols = ([make_target_policy(name, ACC, **p) for p in PARAMS[name]] if name in BEHAVIORS
            else [make_ego_policy(name, ACC)])
    for pol in pols:
        obs = np.concatenate([_random_obs(), _rollout_obs()])
        same = all(np.array_equal(pol.act_batch(obs), pol.act_batch(_scramble_other(obs, seed))) and
                   [pol.act(o) for o in obs[:300]] == [pol.act(o) for o in _scramble_other(obs, seed)[:300]]
                   for seed in (1, 2, 3))
        assert pol.ignores_other == same, (name, pol.ignores_other)


def test_nearest_batch_is_the_argmin_of_the_scalar_formula():
    """The in-place nearest_batch picks what ``argmin(|acc - a| - 1e-9 * (acc < a))`` picks, also
    on the grid, just beside it, halfway between (ties) and at infinities."""
    pol = make_target_policy("lawful", ACC)
    acc = np.asarray(pol.accelerations)
    rng = np.random.default_rng(3)
    a = np.concatenate([rng.normal(0.0, 3.0, 5000), acc, acc + 1e-10, acc - 1e-10, (acc[1:] + acc[:-1]) / 2,
                        [np.inf, -np.inf, 0.0, -0.0]])
    for x in (a, a.astype(np.float32)):
        ref = np.argmin(np.abs(acc - x[:, None]) - 1e-9 * (acc < x[:, None]), axis=-1)
        np.testing.assert_array_equal(pol.nearest_batch(x), ref)
    assert [int(i) for i in pol.nearest_batch(a[:300])] == [pol.nearest(float(v)) for v in a[:300]]
