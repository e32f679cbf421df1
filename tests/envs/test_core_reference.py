"""The world core equals the two-vehicle env transition by transition.

``traffic_v0`` with one observed vehicle, run on the paper's two-vehicle scenarios, replays
the actions of the reference transitions (``reference_transitions.py``: recorded from the
duel env before the core existed) and must give the same path states to the last bit, the
same terminations, truncations and collisions, and the same observations and rewards (to
float32 / float rounding)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import reference_transitions as R  # noqa: E402

from aseq_marl.model.config import TrafficConfig  # noqa: E402
from envs.traffic import TrafficEnv  # noqa: E402

REF = R.load()


@pytest.mark.parametrize("name", list(R.CASES))
def test_traffic_env_replays_the_reference(name):
    case, ref = R.CASES[name], REF[name]
    env = TrafficEnv(case["suite"], R.make_config(case["layout"], case["jerk"]), traffic=TrafficConfig(observed_vehicles=1))
    k = 0
    for ep, sc in enumerate(env.scenarios):
        env.reset(options={"scenario": sc.name})
        while env.agents:
            assert ref["episode"][k] == ep
            act = {a: int(ref["action"][k][i]) for i, a in enumerate(R.AGENTS) if a in env.agents}
            assert [a in act for a in R.AGENTS] == list(ref["live"][k])
            obs, rew, te, tr, inf = env.step(act)
            for i, a in enumerate(R.AGENTS):
                if a not in act:
                    continue
                assert (env.s[0, i], env.v[0, i], env.a[0, i]) == tuple(ref["state"][k][i]), (k, a)
                np.testing.assert_allclose(obs[a], ref["obs"][k][i], rtol=1e-6, atol=1e-5, err_msg=f"{k} {a}")
                assert rew[a] == pytest.approx(ref["reward"][k][i], rel=1e-9, abs=1e-12)
                assert (te[a], tr[a], inf[a]["cleared"]) == (ref["term"][k][i], ref["trunc"][k][i], ref["cleared"][k][i])
                assert inf[a]["accel"] == ref["accel"][k][i]
            assert bool(env.collided.any()) == bool(ref["collided"][k])
            k += 1
    assert k == len(ref["episode"])


def test_the_reference_covers_every_ending():
    """The recorded transitions hold collisions, clearances, time-outs and one-vehicle steps."""
    for name, ref in REF.items():
        assert ref["collided"].any() and ref["cleared"].any() and ref["trunc"].any(), name
        assert (ref["live"].sum(axis=1) == 1).any(), name
