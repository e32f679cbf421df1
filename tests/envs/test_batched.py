"""The batched kernel (envs.batched) against the reference PettingZoo env, transition by transition."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.registry import make_target_policy
from aseq_marl.model.config import EnvConfig
from envs.batched import BatchedIntersection
from envs.intersection import IntersectionEnv
from envs.scenarios import load_scenarios, random_suite
from envs.world import AGENTS

RTOL, ATOL = 1e-9, 1e-9  # float64 parts; observations are float32 and compared to 1 ulp-ish below


def _suite():
    beh = {"malicious": 1.0, "lawful": 1.0, "aggressive": 1.0, "deceptive": 1.0}
    return load_scenarios("paper") + random_suite(24, 3, behaviors=beh, arrival_gap_s=(-1.0, 1.0))


def _rollout(env: IntersectionEnv, B: int, n_episodes: int, seed: int, scripted: bool):
    """Step B reference envs and one kernel side by side; every episode slot is reset on its own
    as soon as it ends. Returns counts of what was seen (to check the test covered it)."""
    kern = BatchedIntersection(env, B)
    rng = np.random.default_rng(seed)
    refs = [IntersectionEnv(scenarios=env.scenarios, config=env.config) for _ in range(B)]
    n_sc = len(env.scenarios)
    started = 0
    pols = [None] * B
    seen = {"collided": 0, "cleared": 0, "truncated": 0, "steps": 0, "target_gone": 0}
    ref_obs = [None] * B

    def start(b):
        nonlocal started
        k = started % n_sc
        started += 1
        sc = env.scenarios[k]
        ref_obs[b], _ = refs[b].reset(options={"scenario": sc.name})
        pols[b] = make_target_policy(sc.target.behavior, env.accelerations("target"), **sc.target.params)
        pols[b].reset(sc.seed)
        return k

    ks = [start(b) for b in range(B)]
    obs = kern.reset(np.arange(B), ks)
    for b in range(B):
        for i, a in enumerate(AGENTS):
            np.testing.assert_array_equal(obs[i, b], ref_obs[b][a])
    # action indices per agent: all of them, and the ones at or above a threshold (the ego's
    # action set is finer than the target's, so the same index means different accelerations)
    acc = {a: np.asarray(env.accelerations(a)) for a in AGENTS}
    n_ego, n_tgt = len(acc["ego"]), len(acc["target"])
    ego_fast = np.nonzero(acc["ego"] >= 1.0)[0]  # +1..+3 m/s^2
    tgt_fast = np.nonzero(acc["target"] >= 0.0)[0]  # hold..+3 m/s^2
    active = np.ones(B, dtype=bool)
    while active.any():
        actions = np.zeros((2, B), dtype=np.int64)
        for b in np.nonzero(active)[0]:
            # random ego actions biased to accelerate (so collisions happen); scripted or random targets
            actions[0, b] = rng.integers(n_ego) if rng.random() < 0.6 else rng.choice(ego_fast)
            if "target" in refs[b].agents:
                if scripted:
                    actions[1, b] = pols[b].act(ref_obs[b]["target"])
                else:
                    actions[1, b] = rng.integers(n_tgt) if rng.random() < 0.5 else rng.choice(tgt_fast)
        out = kern.step(actions)
        for b in np.nonzero(active)[0]:
            ref = refs[b]
            live = list(ref.agents)
            assert [a for i, a in enumerate(AGENTS) if out.live[i, b]] == live
            o, r, te, tr, inf = ref.step({a: int(actions[AGENTS.index(a), b]) for a in live})
            assert bool(out.collided[b]) == ref.collided
            for a in live:
                i = AGENTS.index(a)
                np.testing.assert_allclose(out.obs[i, b], o[a], rtol=1e-6, atol=1e-5, err_msg=f"obs {a} slot {b}")
                np.testing.assert_allclose(out.reward[i, b], r[a], rtol=RTOL, atol=ATOL)
                assert bool(out.terminated[i, b]) == te[a] and bool(out.truncated[i, b]) == tr[a]
                assert bool(out.cleared[i, b]) == inf[a]["cleared"]
                assert out.time_s[b] == inf[a]["time_s"]
                for f in out.parts[i]._fields:
                    np.testing.assert_allclose(getattr(out.parts[i], f)[b], inf[a][f], rtol=RTOL, atol=ATOL,
                                               err_msg=f"{f} of {a}")
            for i, a in enumerate(AGENTS):  # the state itself, bit for bit
                st = kern.vehicle_state(i, b)
                assert (st.s, st.v, st.a) == (ref.vehicles[a].s, ref.vehicles[a].v, ref.vehicles[a].a)
            ref_obs[b] = o
            seen["steps"] += 1
            seen["collided"] += ref.collided
            seen["cleared"] += bool(inf["ego"]["cleared"]) if "ego" in inf else 0
            seen["truncated"] += bool(tr.get("ego", False))
            seen["target_gone"] += "ego" in ref.agents and "target" not in ref.agents
            if not ref.agents:
                if started < n_episodes:
                    k = start(b)
                    obs = kern.reset([b], [k])
                    for i, a in enumerate(AGENTS):
                        np.testing.assert_array_equal(obs[i, 0], ref_obs[b][a])
                else:
                    active[b] = False
                    assert not kern.alive[:, b].any()
    return seen


@pytest.mark.parametrize("layout", ["intersection", "roundabout"])
@pytest.mark.parametrize("scripted", [True, False], ids=["scripted-targets", "random-targets"])
def test_transitions_equal_the_reference_env(scripted, layout):
    cfg = EnvConfig().replace(world=EnvConfig().world.replace(layout=layout))
    env = IntersectionEnv(scenarios=_suite(), config=cfg)
    seen = _rollout(env, B=7, n_episodes=40, seed=11, scripted=scripted)
    assert seen["collided"] > 0 and seen["cleared"] > 0
    assert seen["target_gone"] > 0 or not scripted


@pytest.mark.parametrize("jerk", [10.0, 20.0])
def test_transitions_equal_the_reference_env_with_a_jerk_limited_ego(jerk):
    """The actuator (applied = clip(command, a +- J dt), settled at a stop or the cap) in the kernel
    is the env's, bit for bit, with random commands that are mostly out of the limit's reach."""
    w = EnvConfig().world
    cfg = EnvConfig().replace(world=w.replace(ego=w.ego.replace(jerk_limit_mps3=jerk),
                                              target=w.target.replace(jerk_limit_mps3=jerk)))
    env = IntersectionEnv(scenarios=_suite(), config=cfg)
    seen = _rollout(env, B=5, n_episodes=30, seed=4, scripted=False)
    assert seen["collided"] > 0 and seen["cleared"] > 0


def test_truncation_and_substep_collisions_match():
    short = [dataclasses.replace(s, duration_s=2.0) for s in load_scenarios("paper")]
    env = IntersectionEnv(scenarios=short, config=EnvConfig().replace(
        world=EnvConfig().world.replace(collision_check="substeps")))
    seen = _rollout(env, B=3, n_episodes=8, seed=5, scripted=False)
    assert seen["truncated"] > 0


def test_invalid_action_names_the_agent():
    kern = BatchedIntersection(IntersectionEnv(), 2)
    kern.reset([0, 1], [0, 0])
    with pytest.raises(ValueError, match="target"):
        kern.step(np.array([[1, 1], [1, 12]]))


def test_finished_slots_are_inert():
    kern = BatchedIntersection(IntersectionEnv(), 2)
    kern.reset([0], [0])  # slot 1 never started
    before = (kern.s[:, 1].copy(), kern.v[:, 1].copy())
    out = kern.step(np.full((2, 2), 9))
    assert not out.live[:, 1].any() and (out.reward[:, 1] == 0).all()
    np.testing.assert_array_equal(kern.s[:, 1], before[0])
    np.testing.assert_array_equal(kern.v[:, 1], before[1])


def _lockstep(B=6, steps=60, seed=2):
    """Two kernels on the same suite and actions, one stepped with payoffs and one without;
    slots restart as they end. Yields both steps' results."""
    env = IntersectionEnv(scenarios=_suite())
    kerns = [BatchedIntersection(env, B) for _ in range(2)]
    rng = np.random.default_rng(seed)
    n_sc = len(env.scenarios)
    for kern in kerns:
        kern.reset(np.arange(B), np.arange(B) % n_sc)
    for _ in range(steps):
        actions = np.stack([rng.integers(19, size=B), rng.integers(10, size=B)])
        outs = kerns[0].step(actions), kerns[1].step(actions, payoffs=False)
        yield outs
        done = ~kerns[0].alive.any(axis=0)
        if done.any():
            sc = rng.integers(n_sc, size=int(done.sum()))
            for kern in kerns:
                kern.reset(np.nonzero(done)[0], sc)


def test_a_step_without_payoffs_moves_and_observes_the_same():
    """``step(payoffs=False)`` (the ASEQ learner scores steps itself) leaves out the payoffs
    only: the same motion, observations, flags and collisions, bit for bit."""
    n_done = 0
    for full, bare in _lockstep():
        assert bare.reward is None and bare.parts is None
        for f in ("obs", "terminated", "truncated", "cleared", "collided", "live", "accel", "time_s"):
            np.testing.assert_array_equal(getattr(bare, f), getattr(full, f), err_msg=f)
        n_done += int(full.terminated.sum())
    assert n_done > 0


def test_a_restarted_scenario_starts_from_the_same_fresh_observation():
    """The first observations are computed once per scenario: a later start on it returns the
    same numbers in an array of its own (a caller that writes to one does not change the next)."""
    env = IntersectionEnv(scenarios=_suite())
    kern, fresh = BatchedIntersection(env, 3), BatchedIntersection(env, 3)
    first = kern.reset([0, 1, 2], [4, 5, 4])
    np.testing.assert_array_equal(first[:, 0], first[:, 2])
    first[:] = 0.0
    again = kern.reset([1], [4])
    np.testing.assert_array_equal(again, fresh.reset([1], [4]))
    assert again.any()


def test_swept_collision_reads_the_arc_lengths_a_caller_set():
    """The swept test reuses the frames the last step or reset computed only while the arc
    lengths still hold: set by hand, they are posed again (here: the vehicles on top of each
    other collide, which the frames of their starting places would not say)."""
    env = IntersectionEnv(scenarios=_suite())
    kern = BatchedIntersection(env, 2)
    kern.reset([0, 1], [0, 1])
    w = env.world
    kern.s[0, 0], kern.s[1, 0] = w.s_conflict["ego"], w.s_conflict["target"]
    hit = kern.swept_collision(np.zeros((2, 2)), np.ones(2, dtype=bool))
    assert hit[0] and not hit[1]
