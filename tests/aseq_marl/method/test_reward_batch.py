"""The batched ASEQ reward (bimatrix_batch, pure_distances, ASEQReward.step_batch) equals the scalar path."""

from __future__ import annotations

import numpy as np
import pytest

from aseq_marl.method.game import pure_distances, solve_game
from aseq_marl.method.reward import ASEQReward, ASEQRewardConfig, bimatrix, bimatrix_batch
from aseq_marl.model.payoffs import make_payoff
from envs.intersection import IntersectionEnv
from envs.scenarios import random_suite


def _states(n: int, seed: int):
    """Pre-step states from random rollouts (both vehicles live), with stops and caps."""
    env = IntersectionEnv(scenarios=random_suite(20, seed, behaviors={"malicious": 1, "lawful": 1}))
    rng = np.random.default_rng(seed)
    out = []
    env.reset(seed=seed)
    while len(out) < n:
        if len(env.agents) < 2:
            env.reset()
        out.append((env.vehicles["ego"], env.vehicles["target"], int(rng.integers(10)), int(rng.integers(10))))
        env.step({a: int(rng.integers(10)) if rng.random() < 0.5 else int(rng.integers(0, 3)) for a in env.agents})
    return env, out


def _arrays(states):
    ego = tuple(np.array([getattr(e, f) for e, *_ in states]) for f in "sva")
    tgt = tuple(np.array([getattr(t, f) for _, t, *_ in states]) for f in "sva")
    return ego, tgt


@pytest.mark.parametrize("ablation_adaptive", [True, False])
def test_bimatrix_batch_equals_bimatrix(ablation_adaptive):
    env, states = _states(300, 1)
    cfg = env.config.replace(standard=env.config.standard.replace(adaptive_weights=ablation_adaptive))
    ego_pay, tgt_pay = make_payoff("standard", cfg, "ego"), env.payoffs["target"]
    A, B = bimatrix_batch(env.world, *_arrays(states), ego_pay, tgt_pay)
    for k, (e, t, _, _) in enumerate(states):
        a, b = bimatrix(env.world, e, t, ego_pay, tgt_pay)
        np.testing.assert_allclose(A[k], a, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(B[k], b, rtol=1e-12, atol=1e-12)


def test_step_batch_equals_step():
    env, states = _states(400, 2)
    rw = ASEQReward(env.world, make_payoff("standard", env.config, "ego"), env.payoffs["target"],
                    ASEQRewardConfig(), epsilon=1.3)
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, len(states))
    ego, tgt = _arrays(states)
    pi = np.array([s[2] for s in states])
    pj = np.array([s[3] for s in states])
    out = rw.step_batch(ego, tgt, pi, pj, p)
    for k, (e, t, i, j) in enumerate(states):
        ref = rw.step(e, t, (i, j), float(p[k]))
        assert out.pure_exists[k] == ref.game.pure_exists
        np.testing.assert_allclose(out.distance[k], ref.game.distance, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([out.R_ToM[k], out.R_Game[k], out.R[k]], [ref.R_ToM, ref.R_Game, ref.R],
                                   rtol=1e-12, atol=1e-12)


def test_pure_distances_with_ties_and_mixed_only_games():
    """Small-integer payoffs: many ties, and games without any pure equilibrium."""
    rng = np.random.default_rng(3)
    k, n, m = 600, 4, 3
    A = rng.integers(0, 3, (k, n, m)).astype(float)
    B = rng.integers(0, 3, (k, n, m)).astype(float)
    A[:50] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]]  # matching-pennies-like: no pure equilibrium
    B[:50] = [[0, 1, 0], [0, 0, 1], [1, 0, 0], [0, 0, 0]]
    ego, tgt = np.array([-2.0, -1.0, 0.0, 1.5]), np.array([-1.0, 0.0, 2.0])
    pi, pj = rng.integers(0, n, k), rng.integers(0, m, k)
    dist, pure = pure_distances(A, B, pi, pj, ego, tgt)
    assert (~pure).sum() >= 50
    for g in range(k):
        ref = solve_game(A[g], B[g], (int(pi[g]), int(pj[g])), ego, tgt)
        assert pure[g] == ref.pure_exists
        if pure[g]:
            assert dist[g] == ref.distance
        else:
            assert dist[g] == np.inf


def _limited_env(jerk=10.0):
    from aseq_marl.model.config import EnvConfig
    w = EnvConfig().world
    cfg = EnvConfig().replace(world=w.replace(ego=w.ego.replace(jerk_limit_mps3=jerk)))
    return IntersectionEnv(scenarios=random_suite(20, 3, behaviors={"malicious": 1, "lawful": 1}), config=cfg)


def test_a_jerk_limited_ego_plays_the_game_of_its_reachable_actions():
    """Unreachable rows are strictly dominated: the pure equilibria of the masked game are
    exactly those of the sub-game of reachable rows, and a command out of reach is rewarded as
    the bound it applies."""
    from aseq_marl.method.game import pure_equilibria
    env = _limited_env()
    free_env = IntersectionEnv(scenarios=env.scenarios)
    env.reset(seed=0)
    free_env.reset(seed=0)
    ego_pay, tgt_pay = make_payoff("standard", env.config, "ego"), env.payoffs["target"]
    acc = np.array(env.accelerations("ego"))
    checked = 0
    for a_prev in (-6.0, -2.0, 0.0, 3.0):
        e = env.vehicles["ego"].copy()
        e.a = a_prev
        t = env.vehicles["target"]
        A, B = bimatrix(env.world, e, t, ego_pay, tgt_pay)
        A0, B0 = bimatrix(free_env.world, e, t, ego_pay, tgt_pay)
        reach = np.abs(acc - a_prev) <= 1.0 + 1e-9
        np.testing.assert_array_equal(A[reach], A0[reach])  # reachable rows are the plain look-ahead
        assert (A[~reach] < A[reach].min(axis=0)).all()  # strictly dominated
        sub = {(int(np.flatnonzero(reach)[i]), j) for i, j in pure_equilibria(A0[reach], B0[reach])}
        assert {(int(i), int(j)) for i, j in pure_equilibria(A, B)} == sub
        checked += len(sub)
        rw = ASEQReward(env.world, ego_pay, tgt_pay)
        far = 0 if a_prev > -5 else 9  # a command the actuator cannot reach
        bound = int(np.flatnonzero(reach)[0] if far == 0 else np.flatnonzero(reach)[-1])
        assert rw.step(e, t, (far, 5), 0.3).R == rw.step(e, t, (bound, 5), 0.3).R
    assert checked > 0


def test_step_batch_equals_step_with_a_jerk_limited_ego():
    env = _limited_env()
    rng = np.random.default_rng(2)
    env.reset(seed=2)
    states = []
    while len(states) < 150:
        if len(env.agents) < 2:
            env.reset()
        states.append((env.vehicles["ego"], env.vehicles["target"], int(rng.integers(10)), int(rng.integers(10))))
        env.step({a: int(rng.integers(10)) for a in env.agents})
    ego_pay, tgt_pay = make_payoff("standard", env.config, "ego"), env.payoffs["target"]
    rw = ASEQReward(env.world, ego_pay, tgt_pay)
    p = rng.random(len(states))
    ego, tgt = _arrays(states)
    batch = rw.step_batch(ego, tgt, [s[2] for s in states], [s[3] for s in states], p)
    for k, (e, t, i, j) in enumerate(states):
        assert batch.R[k] == pytest.approx(rw.step(e, t, (i, j), float(p[k])).R, abs=1e-12)
