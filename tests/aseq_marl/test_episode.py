"""Running and recording episodes (aseq_marl.episode)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.scripted import Deceptive, Malicious, RandomPolicy, make_ego_policy
from aseq_marl.episode import PART_COLUMNS, VEHICLE_COLUMNS, run_episode
from envs import intersection_v0
from envs.scenarios import EgoInit, Scenario, TargetInit


@pytest.fixture
def env():
    return intersection_v0.parallel_env()


def test_log_shapes_and_columns(env):
    steps = []
    log = run_episode(env, {"ego": make_ego_policy("brake", env.accelerations("ego"))}, seed=0,
                      scenario="case_a", on_step=steps.append)
    T = log.steps
    assert T == 120 and len(steps) == T  # braked and waited out the 12 s
    assert log.time_s.shape == (T + 1,) and log.time_s[0] == 0.0 and log.time_s[-1] == pytest.approx(12.0)
    for a in ("ego", "target"):
        assert set(log.vehicles[a]) == set(VEHICLE_COLUMNS) | set(PART_COLUMNS)
        for col in log.vehicles[a].values():
            assert col.shape == (T + 1,)
        assert log.actions[a].shape == (T,)
        assert all(math.isnan(log.vehicles[a][c][0]) for c in PART_COLUMNS)  # no reward at t = 0
    assert log.truncated and not log.collided and log.collision_time_s is None
    assert (log.actions["ego"] == 0).all()
    # the target (the scenario's malicious behaviour) cleared and is recorded as gone after
    t_clear = log.cleared_time_s["target"]
    assert t_clear is not None and log.cleared_time_s["ego"] is None
    k = int(round(t_clear / log.dt_s))
    assert log.vehicles["target"]["alive"][k - 1] == 1.0 and log.vehicles["target"]["alive"][k] == 0.0
    assert (log.actions["target"][k:] == -1).all()
    assert np.isnan(log.vehicles["target"]["U"][k + 1:]).all()
    assert set(steps[0]) == {"obs", "rewards", "infos", "actions"}


def test_log_matches_the_env(env):
    log = run_episode(env, {"ego": make_ego_policy("constant", env.accelerations("ego"))}, seed=0, scenario="case_a")
    assert log.collided and log.collision_time_s == pytest.approx(env.time_s)
    assert not log.truncated and log.scenario == "case_a" and log.dt_s == 0.1
    for a in ("ego", "target"):
        assert log.vehicles[a]["s"][-1] == env.vehicles[a].s
        assert log.vehicles[a]["speed"][-1] == env.vehicles[a].v
        x, y, h = env.world.pose(a, env.vehicles[a].s)
        assert (log.vehicles[a]["x"][-1], log.vehicles[a]["y"][-1], log.vehicles[a]["heading"][-1]) == (x, y, h)
    # the ego held 10 m/s, the malicious target 13.2 m/s
    assert (log.vehicles["ego"]["speed"] == 10.0).all()
    assert np.allclose(log.vehicles["target"]["speed"], 13.2)
    # reward = U + the collision reward on the last step
    r, u = log.vehicles["ego"]["reward"], log.vehicles["ego"]["U"]
    assert np.allclose(r[1:-1], u[1:-1]) and r[-1] == pytest.approx(u[-1] - 1.0)


def test_default_target_is_the_scenario_behaviour():
    sc = Scenario(name="dec", ego=EgoInit(40.0, 10.0), target=TargetInit(52.8, 13.2, behavior="deceptive"))
    env = intersection_v0.parallel_env(scenarios=sc)
    ego = make_ego_policy("brake", env.accelerations("ego"))
    log = run_episode(env, {"ego": ego}, seed=0)
    ref = run_episode(env, {"ego": ego, "target": Deceptive(env.accelerations("target"))}, seed=0)
    np.testing.assert_array_equal(log.actions["target"], ref.actions["target"])
    mal = run_episode(env, {"ego": ego, "target": Malicious(env.accelerations("target"))}, seed=0)
    assert not np.array_equal(log.actions["target"], mal.actions["target"])


def test_seeded_random_policies_replay(env):
    def go():
        return run_episode(env, {"ego": RandomPolicy(env.accelerations("ego")),
                                 "target": RandomPolicy(env.accelerations("target"))}, seed=3)
    a, b = go(), go()
    assert a.scenario == b.scenario
    np.testing.assert_array_equal(a.actions["ego"], b.actions["ego"])
    np.testing.assert_array_equal(a.vehicles["target"]["s"], b.vehicles["target"]["s"])


class _Diag:
    """A policy exposing per-step diagnostics, like the ASEQ agent."""

    def __init__(self, full_throttle: int):
        self.k = 0
        self.diagnostics = {}
        self.full = full_throttle

    def act(self, obs):
        self.k += 1
        self.diagnostics = {"k": self.k}
        return self.full


def test_diagnostics_are_recorded(env):
    ego = _Diag(len(env.accelerations("ego")) - 1)
    log = run_episode(env, {"ego": ego, "target": make_ego_policy("brake", env.accelerations("target"))},
                      seed=0, scenario="case_a")
    col = log.extras["ego/k"]
    assert len(col) == log.steps
    n = log.cleared_time_s["ego"] / log.dt_s
    assert col[: int(round(n))] == list(range(1, int(round(n)) + 1))
    assert all(v is None for v in col[int(round(n)):])  # padded once the ego is gone


def test_missing_ego_policy(env):
    with pytest.raises(ValueError, match="needs an ego policy"):
        run_episode(env, {})
