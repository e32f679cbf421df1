"""The ASEQ ego among traffic: a game and a belief per conflicting vehicle."""

from __future__ import annotations

import numpy as np
import pytest

from agents.aseq_agent import AgentConfig, Learner
from agents.aseq_traffic import ASEQTrafficPolicy
from aseq_marl.episode import run_traffic_episode
from envs.intersection import IntersectionEnv
from envs.scenarios import Scenario, VehicleInit, load_scenarios
from envs.traffic import TrafficEnv

CFG = AgentConfig(ablation="A")  # no ToM network needed


def table(seed: int = 0) -> np.ndarray:
    """A table of this config's shape with seeded values (a stand-in for a trained one)."""
    q = Learner(CFG, IntersectionEnv(), seed=0).table.q
    return np.random.default_rng(seed).normal(size=q.shape)


def test_a_player_per_conflicting_vehicle_and_the_cautious_command():
    env = TrafficEnv(load_scenarios("traffic:3:2:6"))
    pol = ASEQTrafficPolicy(CFG, table(), env)
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    a = pol.act(obs["ego"])
    me = env.vehicle_of("ego")
    for i in pol.players:  # each player plays a vehicle that crosses or merges with the ego's route
        assert env.fleet.kind[0, me, i] in (1, 2)
    decisions = [p.decide(0.0) for p in pol.players.values()]
    if decisions and pol._following_cap() is None:
        assert pol.acc[a] == min(pol.acc[d] for d in decisions)
    assert set(pol.diagnostics["p_malicious"]) == {env.vehicle_names()[i] for i in pol.players}


def test_plays_whole_episodes_and_the_critical_rule_too():
    env = TrafficEnv(load_scenarios("traffic:2:3:4"))
    for rule in ASEQTrafficPolicy.RULES:
        log = run_traffic_episode(env, {"ego": ASEQTrafficPolicy(CFG, table(1), env, rule=rule)}, seed=0)
        assert len(log.time_s) > 1 and "ego/players" in log.extras
    with pytest.raises(ValueError, match="rule"):
        ASEQTrafficPolicy(CFG, table(), env, rule="bravest")


def test_a_slow_leader_in_its_lane_caps_the_ego():
    """The table has never seen a leader: behind a crawling car in its own lane the ego follows it."""
    sc = Scenario(name="queue", duration_s=8.0, vehicles=(
        VehicleInit("ego", "S:straight", 40.0, 10.0), VehicleInit("target", "N:straight", 60.0, 10.0, behavior="lawful"),
        VehicleInit("traffic", "S:straight", 25.0, 1.0)))
    env = TrafficEnv([sc])
    eager = np.zeros_like(table())
    eager[:, -1] = 1.0  # a table that always wants full throttle
    log = run_traffic_episode(env, {"ego": ASEQTrafficPolicy(CFG, eager, env)}, seed=0)
    assert not any("ego" in pair for _, *pair in log.collisions)
    # the same table without the cap rear-ends the leader
    uncapped = ASEQTrafficPolicy(CFG, eager, env)
    uncapped._following_cap = lambda: None
    log = run_traffic_episode(env, {"ego": uncapped}, seed=0)
    assert ("ego", "traffic_0") in {tuple(sorted(pair)) for _, *pair in log.collisions}
