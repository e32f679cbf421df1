"""The oracle among several vehicles."""

from __future__ import annotations

import numpy as np
import pytest

from agents.oracle import plan_crossing
from agents.oracle_traffic import plan_traffic_crossing
from agents.policy import Leading
from agents.scripted import make_ego_policy
from aseq_marl.episode import run_traffic_episode
from envs.intersection import IntersectionEnv
from envs.kinematics import VehicleState
from envs.scenarios import load_scenarios
from envs.traffic import TrafficEnv
from envs.world import World


def ego(env, name="constant"):
    return {"ego": Leading(make_ego_policy(name, env.accelerations("ego")))}


def test_equals_the_two_vehicle_oracle_against_malicious_targets():
    """A malicious target ignores the ego, so its realised trajectory is the one the duel oracle simulates."""
    suite = load_scenarios("random:5:5")[:3]
    env, duel = TrafficEnv(suite), IntersectionEnv(suite)
    for sc in suite:
        log = run_traffic_episode(env, ego(env), seed=0, scenario=sc.name)
        duel.reset(options={"scenario": sc.name})
        assert plan_traffic_crossing(env, log).crossing_time_s == plan_crossing(duel).crossing_time_s


def replay_is_collision_free(env, log, plan) -> bool:
    """Step the plan and test it against every other vehicle's realised motion with the
    two-vehicle world's own swept test, one pair at a time."""
    env.reset(options={"scenario": log.scenario})
    names, me = env.vehicle_names(), env.vehicle_of("ego")
    ego_path = env.junction.path(env.vehicles[me].route)
    acc = env.accelerations("ego")
    st = VehicleState(env.s[0, me], env.v[0, me], env.a[0, me])
    cfg = env.config.world
    worlds = {}
    for j in range(len(names)):
        try:  # a two-vehicle world needs paths that cross or merge (a pair that only queues is left out)
            worlds[j] = World(cfg, {"ego": ego_path, "target": env.junction.path(env.vehicles[j].route)},
                              env.junction.inside, env.junction.half_box)
        except ValueError:
            pass
    assert len(worlds) >= 2
    any_world = next(iter(worlds.values()))
    for k, i in enumerate(plan.actions):
        u = any_world.applied("ego", st.a, acc[i])  # the ego's jerk-limited actuator
        for j, w in worlds.items():
            col = log.vehicles[names[j]]
            if j == me or k >= len(col["s"]) - 1 or not col["alive"][k]:
                continue
            if w.swept_collision(st, VehicleState(col["s"][k], col["speed"][k]), u, col["applied"][k + 1]):
                return False
        st = any_world.advance("ego", st, u)
    return st.s >= env.fleet.s_clear[0, me]


@pytest.mark.parametrize("policy", ["constant", "yielding"])
def test_never_slower_than_a_safe_crossing_and_its_plan_is_collision_free(policy):
    env = TrafficEnv(load_scenarios("traffic:4:7:4"))
    crossed = 0
    for sc in env.scenarios:
        log = run_traffic_episode(env, ego(env, policy), seed=0, scenario=sc.name)
        plan = plan_traffic_crossing(env, log)
        t_ego = log.cleared_time_s["ego"]
        if t_ego is not None and not log.collided:  # the ego's own run is a collision-free plan
            assert plan.crossing_time_s is not None and plan.crossing_time_s <= t_ego + 1e-9
        if plan.crossing_time_s is not None:
            crossed += 1
            assert len(plan.actions) == round(plan.crossing_time_s / env.config.world.dt_s)
            assert replay_is_collision_free(env, log, plan)
    assert crossed > 0


def test_no_plan_when_the_junction_is_blocked():
    """A vehicle stopped across the ego's path for the whole episode: no crossing exists."""
    from envs.scenarios import Scenario, VehicleInit
    sc = Scenario(name="blocked", duration_s=6.0, vehicles=(
        VehicleInit("ego", "S:straight", 20.0, 10.0), VehicleInit("target", "E:straight", 0.0, 0.0, behavior="lawful")))
    env = TrafficEnv([sc])
    log = run_traffic_episode(env, ego(env), seed=0)
    # pin the target in the junction: its recorded motion is a standstill just past its entry line
    tgt = log.vehicles["target"]
    entry = env.junction.path("E:straight").project_region_entry(env.junction.inside)
    tgt["s"][:] = entry + 3.0
    tgt["speed"][:] = 0.0
    tgt["applied"][:] = 0.0
    tgt["alive"][:] = 1.0
    assert plan_traffic_crossing(env, log).crossing_time_s is None
    with pytest.raises(ValueError, match="beam"):
        plan_traffic_crossing(env, log, beam=0)
    assert np.isfinite(log.vehicles["ego"]["s"]).all()
