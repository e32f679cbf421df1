"""traffic_v0: the junction with any number of vehicles, under PettingZoo's and torchrl's own checks."""

from __future__ import annotations

import doctest
import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from aseq_marl.model.config import TrafficConfig
from envs import traffic, traffic_v0
from envs.errors import EnvError
from envs.scenarios import Scenario, ScenarioError, VehicleInit, load_scenarios


@pytest.fixture(autouse=True)
def _quiet_agent_name_warning():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="We recommend agents to be named")
        yield


def several_agents(n_traffic: int = 0) -> list[Scenario]:
    """Two egos and two targets (and some traffic): agents numbered per role."""
    v = [VehicleInit("ego", "S:straight", 30.0, 10.0), VehicleInit("ego", "S:straight", 48.0, 10.0),
         VehicleInit("target", "N:left", 35.0, 12.0, behavior="malicious"),
         VehicleInit("target", "E:straight", 30.0, 9.0, behavior="lawful")]
    lanes = [("W:straight", 25.0), ("W:left", 45.0), ("E:left", 50.0), ("N:straight", 60.0)]
    v += [VehicleInit("traffic", lanes[i % 4][0], lanes[i % 4][1] + 40.0 * (i // 4), 8.0, behavior="idm")
          for i in range(n_traffic)]
    return [Scenario(name=f"four_agents_{n_traffic}", vehicles=tuple(v), duration_s=15.0)]


SUITES = {
    "2": lambda: load_scenarios("traffic:6:1:2"),
    "4": lambda: load_scenarios("traffic:6:2:4"),
    "8": lambda: load_scenarios("traffic:6:3:8"),
    "4_agents": lambda: several_agents(0),
    "4_agents_8": lambda: several_agents(4),
}


def test_docstring_example():
    assert doctest.testmod(traffic, raise_on_error=False).failed == 0


def test_agent_names_per_role():
    assert traffic_v0.parallel_env(scenarios=SUITES["4"]()).possible_agents == ["ego", "target"]
    env = traffic_v0.parallel_env(scenarios=several_agents(4))
    assert env.possible_agents == ["ego_0", "ego_1", "target_0", "target_1"]
    assert env.state_space.shape == (8 * 8 + 8,)


@pytest.mark.parametrize("suite", sorted(SUITES))
def test_parallel_api(suite):
    parallel_api_test(traffic_v0.parallel_env(scenarios=SUITES[suite]()), num_cycles=400)


@pytest.mark.parametrize("suite", ["4", "4_agents_8"])
def test_aec_api(suite):
    api_test(traffic_v0.env(scenarios=SUITES[suite]()), num_cycles=300)


@pytest.mark.parametrize("suite", sorted(SUITES))
def test_parallel_seed(suite):
    sc = SUITES[suite]()
    parallel_seed_test(lambda: traffic_v0.parallel_env(scenarios=sc))


@pytest.mark.parametrize("k", [1, 3, 7])
def test_observation_holds_k_slots_most_relevant_first_and_padding(k):
    env = traffic_v0.parallel_env(scenarios=load_scenarios("traffic:3:4:4"), traffic=TrafficConfig(observed_vehicles=k))
    obs, _ = env.reset(seed=0)
    o = obs["ego"]
    assert o.shape == (8 + 12 * k,)
    present = o[8 + 7::12]
    assert present.tolist() == [1.0] * min(k, 3) + [0.0] * max(k - 3, 0)  # 3 others, then padding
    dist = o[8 + 8::12][:min(k, 3)]
    assert (dist > 0).all()


def test_traffic_is_driven_by_the_env_and_leaves_when_it_clears():
    env = traffic_v0.parallel_env(scenarios=load_scenarios("traffic:1:5:6"))
    env.reset(seed=0)
    traffic_slots = np.flatnonzero(env._traffic)
    s0 = env.s[0, traffic_slots].copy()
    hold = {a: env.accelerations(a).index(0.0) for a in env.agents}
    env.step(hold)
    assert (env.s[0, traffic_slots] > s0).all()  # it moved without any action of ours
    while env.agents:
        env.step({a: hold[a] for a in env.agents})
    assert env.time_s <= env.scenario.duration_s + 1e-9


def test_bad_actions_and_scenarios_are_refused_by_name():
    env = traffic_v0.parallel_env(scenarios=SUITES["4"]())
    env.reset(seed=0)
    with pytest.raises(EnvError, match="invalid action"):
        env.step({"ego": 99, "target": 0})
    with pytest.raises(EnvError, match="unknown agent"):
        env.action_space("ego_7")
    clash = Scenario(name="clash", vehicles=(VehicleInit("ego", "S:straight", 30.0, 10.0),
                                              VehicleInit("target", "S:left", 31.0, 10.0)))
    with pytest.raises(ScenarioError, match="overlap at the start"):
        traffic_v0.parallel_env(scenarios=[clash])
    far = Scenario(name="far", vehicles=(VehicleInit("ego", "S:straight", 30.0, 10.0),
                                         VehicleInit("target", "N:left", 149.9, 30.0)))
    with pytest.raises(ScenarioError, match="speed"):
        traffic_v0.parallel_env(scenarios=[far])


@pytest.mark.parametrize("suite", ["2", "4", "8", "4_agents_8"])
def test_torchrl_check_env_specs_masked_with_state(suite):
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(env=traffic_v0.parallel_env(scenarios=SUITES[suite]()), use_mask=True,
                            done_on_any=False, return_state=True)
    check_env_specs(env, seed=0)
    td = env.rollout(60)
    assert td["next", "state"].shape[-1] == env.state_space.shape[0]
