"""The worlds (intersection, roundabout) under torchrl's own ``PettingZooWrapper``, as a new user would wrap them."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from envs import intersection_v0, roundabout_v0
from envs.scenarios import load_scenarios

SETTINGS = {
    "default": {},
    "masked": {"use_mask": True, "done_on_any": False},
    "state": {"return_state": True},
    "masked_state": {"use_mask": True, "done_on_any": False, "return_state": True},
}


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="We recommend agents to be named")
        yield


WORLDS = {"intersection": intersection_v0, "roundabout": roundabout_v0}


def wrap(scenario: str = "case_a", world: str = "intersection", **kw) -> PettingZooWrapper:
    sc = [s for s in load_scenarios("paper") if s.name == scenario]
    return PettingZooWrapper(env=WORLDS[world].parallel_env(scenarios=sc), **kw)


@pytest.mark.parametrize("world", sorted(WORLDS))
@pytest.mark.parametrize("setting", sorted(SETTINGS))
def test_check_env_specs_and_rollout(setting, world):
    env = wrap(world=world, **SETTINGS[setting])
    check_env_specs(env, seed=0)
    td = env.rollout(300)
    assert td["next", "done"][-1].item()
    assert td["ego", "observation"].shape[-1] == 20
    if SETTINGS[setting].get("return_state"):
        assert td["next", "state"].shape[-1] == env.state_space.shape[0]


def test_info_keys_are_numeric_and_the_same_at_reset_and_step():
    raw = intersection_v0.parallel_env()
    _, reset_info = raw.reset(seed=0)
    *_, step_info = raw.step({"ego": 6, "target": 6})
    for a in raw.possible_agents:
        assert set(reset_info[a]) == set(step_info[a])
        for key, value in list(reset_info[a].items()) + list(step_info[a].items()):
            assert isinstance(value, (bool, int, float, np.floating, np.integer)), (key, value)
    assert reset_info["ego"]["scenario_index"] == raw.scenarios.index(raw.scenario)
    assert reset_info["ego"]["time_s"] == 0.0 and reset_info["ego"]["collision"] is False
    assert reset_info["ego"]["speed"] == raw.scenario.ego.speed_mps


def test_masked_episode_runs_on_after_the_target_clears():
    """With ``use_mask=True, done_on_any=False`` the ego's episode is not cut off when
    the target leaves: the target's mask drops, the ego drives on to its own end."""
    env = wrap("case_a", use_mask=True, done_on_any=False)
    env.set_seed(0)
    td = env.reset()
    # each agent's own action set (the ego's is finer than the target's): its strongest brake and throttle
    brake = 0
    floor = env.full_action_spec["target", "action"].space.n - 1
    rows = []
    while True:
        td["ego", "action"] = torch.tensor([brake])  # the ego waits
        td["target", "action"] = torch.tensor([floor])  # the target hurries through
        td = env.step(td)
        rows.append(td["next"].clone())
        if td["next", "done"].item():
            break
        td = td["next"]
    target_done = [bool(r["target", "done"].item()) for r in rows]
    first = target_done.index(True)
    assert first < len(rows) - 1, "the episode must go on after the target has left"
    assert all(target_done[first:])
    assert not rows[first + 1]["target", "mask"].item()
    assert all(r["ego", "mask"].item() for r in rows[:-1])
    assert rows[-1]["ego", "done"].item()
    # once the target is gone, the ego's observation shows it absent
    assert rows[first + 1]["ego", "observation"][0, 15].item() == 0.0


def test_wrapper_transitions_match_the_raw_env():
    """The same seed and actions give the same observations and rewards, wrapped or raw."""
    env = wrap("case_c", use_mask=True, done_on_any=False)
    raw = intersection_v0.parallel_env(scenarios=[s for s in load_scenarios("paper") if s.name == "case_c"])
    env.set_seed(5)
    td = env.reset()
    obs, _ = raw.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        acts = {a: int(rng.integers(raw.action_space(a).n)) for a in raw.possible_agents}
        for a in acts:
            td[a, "action"] = torch.tensor([acts[a]])
        td = env.step(td)
        obs, rew, *_ = raw.step({a: acts[a] for a in raw.agents})
        for a in obs:
            np.testing.assert_allclose(td["next", a, "observation"][0].numpy(), obs[a], rtol=1e-6)
            assert td["next", a, "reward"].item() == pytest.approx(rew[a], rel=1e-6)
        if td["next", "done"].item() or not raw.agents:
            break
        td = td["next"]
