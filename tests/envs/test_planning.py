"""envs.planning: the array versions equal the world's scalar operations element by element."""

import numpy as np
import pytest

from aseq_marl.model.config import EnvConfig, WorldConfig
from envs import core, planning
from envs.intersection import IntersectionEnv
from envs.kinematics import VehicleState


def _states(env, n=4000, seed=0):
    """Random joint states, half of them within 8 m of the conflict point (where collisions happen)."""
    rng = np.random.default_rng(seed)
    w = env.world
    se = rng.uniform(0, w.s_end["ego"], n)
    st = rng.uniform(0, w.s_end["target"], n)
    se[: n // 2] = w.s_conflict["ego"] + rng.uniform(-8, 8, n // 2)
    st[: n // 2] = w.s_conflict["target"] + rng.uniform(-8, 8, n // 2)
    ve, vt = rng.uniform(0, 12, n), rng.uniform(0, 25, n)
    ve[:50], vt[50:100] = 0.0, 0.0
    ae, at = (rng.integers(-6, 4, n).astype(float) for _ in range(2))
    return se, ve, ae, st, vt, at


@pytest.mark.parametrize("agent", ["ego", "target"])
def test_observe_equals_env_observe(agent):
    env = IntersectionEnv()
    env.reset()
    se, ve, ae, st, vt, at = _states(env, 1500)
    got = planning.observe(env, agent, {"ego": se, "target": st}, {"ego": ve, "target": vt}, {"ego": ae, "target": at})
    ref = np.array([env.observe(agent, {"ego": VehicleState(se[k], ve[k], ae[k]),
                                        "target": VehicleState(st[k], vt[k], at[k])}) for k in range(len(se))])
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("check", ["swept", "substeps"])
def test_swept_collision_equals_the_world_test(check):
    env = IntersectionEnv(config=EnvConfig(world=WorldConfig(collision_check=check)))
    se, ve, ae, st, vt, at = _states(env)
    got = planning.swept_collision(env.world, se, ve, st, vt, ae, at)
    ref = np.array([env.world.swept_collision(VehicleState(se[k], ve[k]), VehicleState(st[k], vt[k]), ae[k], at[k])
                    for k in range(len(se))])
    assert ref.sum() > 100  # the sample holds real collisions
    np.testing.assert_array_equal(got, ref)


def test_swept_collision_broadcasts_nodes_against_actions():
    env = IntersectionEnv()
    se, ve, _, st, vt, at = _states(env, 300)
    acc = np.array(env.accelerations("ego"))
    grid = planning.swept_collision(env.world, se[:, None], ve[:, None], st[:, None], vt[:, None], acc[None, :],
                                 at[:, None])
    flat = planning.swept_collision(env.world, np.repeat(se, len(acc)), np.repeat(ve, len(acc)), np.repeat(st, len(acc)),
                                 np.repeat(vt, len(acc)), np.tile(acc, len(se)), np.repeat(at, len(acc)))
    np.testing.assert_array_equal(grid.ravel(), flat)


@pytest.mark.parametrize("check", ["swept", "substeps"])
def test_swept_collision_of_states_by_rows_equals_the_world_test(check):
    """``rows``: states given once, each element a state (by row) under its own accelerations,
    as the suite oracle passes a layer's nodes and their children."""
    env = IntersectionEnv(config=EnvConfig(world=WorldConfig(collision_check=check)))
    se, ve, _, st, vt, _ = _states(env, 1500, seed=7)
    rng = np.random.default_rng(8)
    rows = np.sort(rng.integers(0, se.size, 4000))
    ae, at = (rng.integers(-6, 4, rows.size).astype(float) for _ in range(2))
    got = planning.swept_collision(env.world, se, ve, st, vt, ae, at, rows=rows)
    ref = np.array([env.world.swept_collision(VehicleState(se[r], ve[r]), VehicleState(st[r], vt[r]), ae[k], at[k])
                    for k, r in enumerate(rows)])
    assert ref.sum() > 100
    np.testing.assert_array_equal(got, ref)
    assert not planning.swept_collision(env.world, se, ve, st, vt, ae[:0], at[:0], rows=rows[:0]).size


@pytest.mark.parametrize("tail", [0, 16, 10_000])
def test_swept_collision_scalar_tail_gives_the_same_answers(tail, monkeypatch):
    """The array loop, the scalar finish (core.SCALAR_TAIL) and any mix of both give
    the world's answer: 0 never finishes by scalar calls, 10,000 always does."""
    env = IntersectionEnv()
    se, ve, ae, st, vt, at = _states(env, 3000, seed=3)
    ref = np.array([env.world.swept_collision(VehicleState(se[k], ve[k]), VehicleState(st[k], vt[k]), ae[k], at[k])
                    for k in range(len(se))])
    monkeypatch.setattr(core, "SCALAR_TAIL", tail)
    np.testing.assert_array_equal(planning.swept_collision(env.world, se, ve, st, vt, ae, at), ref)


def test_swept_collision_with_one_target_state_for_many_nodes():
    """The oracle's layer against a target that ignores the ego: (n, 1) nodes, one (1, 1) target state."""
    env = IntersectionEnv()
    se, ve, _, st, vt, at = _states(env, 400, seed=5)
    acc = np.array(env.accelerations("ego"))
    for k in range(0, 400, 37):
        one = planning.swept_collision(env.world, se[:, None], ve[:, None], st[k:k + 1, None], vt[k:k + 1, None],
                                    acc[None, :], at[k:k + 1, None])
        ref = np.array([[env.world.swept_collision(VehicleState(se[i], ve[i]), VehicleState(st[k], vt[k]), a, at[k])
                         for a in acc] for i in range(len(se))])
        np.testing.assert_array_equal(one, ref)


def test_apart_clears_only_pairs_the_swept_test_clears_for_every_smaller_acceleration():
    """A pair apart under an ego acceleration is collision-free under it and every smaller one
    (the oracle clears a node for all its actions by one test under the strongest)."""
    env = IntersectionEnv()
    se, ve, _, st, vt, at = _states(env)
    acc = np.array(env.accelerations("ego"))
    far = planning.apart(env.world, se, ve, st, vt, acc.max(), at)
    assert 0 < far.sum() < far.size
    for a in acc:
        hit = planning.swept_collision(env.world, se, ve, st, vt, np.full(se.size, a), at)
        assert not (hit & far).any()
        assert (planning.apart(env.world, se, ve, st, vt, a, at) >= far).all()  # monotone in the acceleration
