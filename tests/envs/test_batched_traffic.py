"""The batched traffic kernel equals traffic_v0 transition by transition."""

from __future__ import annotations

import numpy as np
import pytest

from envs.batched import BatchedTraffic
from envs.scenarios import load_scenarios
from envs.traffic import TrafficEnv


@pytest.mark.parametrize("spec", ["traffic:8:1:4", "traffic:8:2:8", "traffic:6:3:2"])
def test_every_slot_equals_the_env(spec):
    env = TrafficEnv(load_scenarios(spec))
    B = len(env.scenarios)
    kern = BatchedTraffic(env, B)
    rng = np.random.default_rng(0)
    obs0 = kern.reset(np.arange(B), np.arange(B))
    A = len(env.possible_agents)
    n = [env.action_space(a).n for a in env.possible_agents]
    actions = []
    steps = 0
    while kern.alive[np.arange(B)[:, None], kern.slot].any() and steps < 400:
        act = np.stack([rng.integers(0, n[k], B) for k in range(A)])
        actions.append(act)
        kern_out = kern.step(act)
        actions[-1] = (act, kern_out, kern.s.copy(), kern.v.copy())
        steps += 1
    seen = {"collided": 0, "cleared": 0, "truncated": 0}
    for b, sc in enumerate(env.scenarios):
        obs, _ = env.reset(options={"scenario": sc.name})
        for k, a in enumerate(env.possible_agents):
            np.testing.assert_array_equal(obs[a], obs0[k, b])
        for act, out, s, v in actions:
            if not env.agents:
                assert not out.live[:, b].any()
                continue
            assert [out.live[k, b] for k in range(A)] == [a in env.agents for a in env.possible_agents]
            o, _, te, tr, inf = env.step({a: int(act[k, b]) for k, a in enumerate(env.possible_agents) if a in env.agents})
            n_veh = len(env.vehicles)
            np.testing.assert_array_equal(env.s[0], s[b, :n_veh])
            np.testing.assert_array_equal(env.v[0], v[b, :n_veh])
            for k, a in enumerate(env.possible_agents):
                if a in o:
                    np.testing.assert_allclose(o[a], out.obs[k, b], rtol=1e-6, atol=1e-5)
                    assert (te[a], tr[a]) == (out.terminated[k, b], out.truncated[k, b])
                    assert inf[a]["collision"] == out.collided[k, b] and inf[a]["cleared"] == out.cleared[k, b]
                    seen["collided"] += int(inf[a]["collision"])
                    seen["cleared"] += int(inf[a]["cleared"])
                    seen["truncated"] += int(tr[a])
    assert seen["collided"] + seen["cleared"] + seen["truncated"] > 0


def test_slots_reset_one_at_a_time():
    env = TrafficEnv(load_scenarios("traffic:4:5:6"))
    kern = BatchedTraffic(env, 3)
    first = kern.reset(np.arange(3), np.array([0, 1, 2]))
    kern.step(np.zeros((2, 3), dtype=int))
    again = kern.reset(np.array([1]), np.array([3]))
    fresh = BatchedTraffic(env, 1).reset(np.array([0]), np.array([3]))
    np.testing.assert_array_equal(again, fresh)
    assert not np.array_equal(first[:, 1], again[:, 0])
