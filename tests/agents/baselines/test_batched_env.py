"""The batched torch-native ego env against EgoEnv (the wrapped PettingZoo env), transition by transition."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.baselines.batched_env import BatchedEgoEnv
from agents.baselines.common import BaselineConfig, DrivingRewardConfig, EgoEnv, driving_reward, make_env
from envs.intersection import IntersectionEnv
from envs.scenarios import load_scenarios, random_suite

EGO_ACC = IntersectionEnv().accelerations("ego")
BEHAVIOURS = {"malicious": 1.0, "lawful": 1.0, "aggressive": 1.0, "deceptive": 1.0, "wobbly": 1.0}


@pytest.fixture(autouse=True)
def _wobbly():
    """A stateful target behaviour (random actions from a generator seeded at each reset),
    registered for these tests only: it takes the one-policy-per-slot path."""
    from agents import registry
    from agents.scripted import RandomPolicy
    registry.register_behavior("wobbly", RandomPolicy)
    yield
    registry._BEHAVIORS.pop("wobbly", None)


def _suite():
    """The paper's cases and seeded random scenarios of every behaviour (wobbly: a stateful target)."""
    return load_scenarios("paper") + random_suite(20, 5, behaviors=BEHAVIOURS, arrival_gap_s=(-1.0, 1.0), prefix="r")


def _ego_actions(rng, B: int, t: int) -> np.ndarray:
    """Slot 0 full throttle (collides with malicious targets), slot 1 brakes to a stand (times
    out), slot 2 holds its speed; the others random, biased to accelerate."""
    n, hold = len(EGO_ACC), EGO_ACC.index(0.0)
    a = np.where(rng.random(B) < 0.6, rng.integers(n, size=B), rng.integers(hold, n, size=B))
    a[:3] = [n - 1, 0, hold][:B]
    return a


def _compare(scenarios, B: int, steps: int, seed: int, reward: str = "driving", tom_model=None) -> dict:
    """Step one BatchedEgoEnv (auto-reset through torchrl's step_and_maybe_reset) and B EgoEnvs
    seeded ``seed + b`` with the same actions; every observation, reward and done flag must be
    equal. Returns counts of the episode ends seen."""
    env = BatchedEgoEnv(scenarios, reward=reward, tom_model=tom_model, num_envs=B)
    refs = [EgoEnv(scenarios, reward=reward, tom_model=tom_model) for _ in range(B)]
    env.set_seed(seed)
    td = env.reset()
    ref_obs = np.stack([r.reset(seed=seed + b)[0] for b, r in enumerate(refs)])
    np.testing.assert_array_equal(td["observation"].numpy(), ref_obs)
    rng = np.random.default_rng(seed)
    seen = {"collided": 0, "terminated": 0, "truncated": 0, "episodes": 0}
    names = set()
    for t in range(steps):
        a = _ego_actions(rng, B, t)
        td["action"] = torch.as_tensor(a)
        td, td_next = env.step_and_maybe_reset(td)
        nxt = td["next"]
        for b, ref in enumerate(refs):
            names.add(ref.inner.scenario.name)
            obs, r, term, trunc, _ = ref.step(int(a[b]))
            np.testing.assert_array_equal(nxt["observation"][b].numpy(), obs, err_msg=f"slot {b} step {t}")
            ref_obs[b] = obs
            assert nxt["reward"][b].item() == np.float32(r), (b, t)
            assert (nxt["terminated"][b].item(), nxt["truncated"][b].item(), nxt["done"][b].item()) == \
                (term, trunc, term or trunc), (b, t)
            if term or trunc:
                seen["episodes"] += 1
                seen["collided"] += bool(ref.inner.collided)
                seen["terminated"] += term
                seen["truncated"] += trunc
                ref_obs[b] = ref.reset()[0]  # the next draw of the same generator
        np.testing.assert_array_equal(td_next["observation"].numpy(), ref_obs, err_msg=f"after the resets of step {t}")
        td = td_next
    seen["scenarios"] = len(names)
    return seen


def test_transitions_equal_the_ego_env():
    """Several scenarios and behaviours, episodes that collide, clear and time out, auto-reset per slot."""
    seen = _compare(_suite(), B=6, steps=400, seed=3)
    assert seen["collided"] >= 3 and seen["truncated"] >= 2 and seen["terminated"] - seen["collided"] >= 5, seen
    assert seen["scenarios"] >= 12, seen


def test_one_scenario_draws_nothing():
    """A suite of one scenario: no scenario draw, as the env's ``_pick_scenario``."""
    sc = load_scenarios("paper")[:1]
    seen = _compare(sc, B=2, steps=120, seed=0)
    assert seen["episodes"] >= 2


@pytest.mark.slow
def test_aseq_reward_equals_the_ego_env():
    """``reward="aseq"``: the shaped eq19 reward with one ToM belief per slot, in one batched pass."""
    from aseq_marl.tom_fit import default_model
    seen = _compare(load_scenarios("paper") + random_suite(6, 2, prefix="r"), B=4, steps=150, seed=1,
                    reward="aseq", tom_model=default_model())
    assert seen["episodes"] >= 4


def test_check_env_specs_rollout_and_seeding():
    from torchrl.envs.utils import check_env_specs
    env = BatchedEgoEnv(_suite(), num_envs=5)
    check_env_specs(env, seed=0)
    env.set_seed(7)
    torch.manual_seed(0)
    a = env.rollout(150, break_when_any_done=False)
    env.set_seed(7)
    torch.manual_seed(0)
    b = env.rollout(150, break_when_any_done=False)
    assert a.batch_size == torch.Size([5, 150])
    assert torch.equal(a["next", "observation"], b["next", "observation"])  # same seed, same trajectory
    assert a["next", "done"].sum() >= 5  # the sub-envs end and restart on their own
    # the same spec as the wrapped single env, with a batch dimension
    single = make_env(BaselineConfig(), _suite())
    assert env.observation_spec["observation"].shape == (5,) + single.observation_spec["observation"].shape
    assert torch.equal(env.observation_spec["observation"].space.low[0], single.observation_spec["observation"].space.low)
    assert env.action_spec.space.n == single.action_spec.space.n


def test_make_env_backends_and_errors():
    cfg = BaselineConfig(backend="batched", num_envs=3)
    env = make_env(cfg, _suite())
    assert isinstance(env, BatchedEgoEnv) and env.batch_size == torch.Size([3])
    with pytest.raises(ValueError, match="num_envs"):
        BatchedEgoEnv(_suite(), num_envs=0)
    from aseq_marl.model.config import ConfigError
    with pytest.raises(ConfigError, match="BaselineConfig.backend"):
        BaselineConfig(backend="vector")
    with pytest.raises(ValueError, match="backend 'vector'"):
        make_env(BaselineConfig(), _suite(), backend="vector")


def test_driving_reward_on_arrays_equals_it_on_floats():
    cfg = DrivingRewardConfig()
    rng = np.random.default_rng(0)
    ds, da = rng.random(50) * 2, rng.normal(size=50) * 3
    flags = rng.random((3, 50)) < 0.3
    batch = driving_reward(cfg, ds, da, *flags)
    for k in range(50):
        one = driving_reward(cfg, float(ds[k]), float(da[k]), *(bool(f[k]) for f in flags))
        for name, v in one.items():
            assert isinstance(v, float) and v == batch[name][k], name
    assert driving_reward(cfg, 0.0, 0.0, False, False, False)["r_collision"] == 0.0


def test_cli_baselines_train_batched(tmp_path, capsys):
    import json

    from agents.baselines import common
    from aseq_marl.cli import main
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"base": {"frames_per_batch": 100, "suite": {"n": 4}}, "minibatch": 50}))
    assert main(["baselines", "train", "--algo", "ppo", "--frames", "200", "--backend", "batched", "--num-envs", "5",
                 "--config", str(cfg), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 200  # two batches of 100 frames: 20 steps of 5 sub-envs
    meta = json.loads((tmp_path / "run" / common.MARKER).read_text())
    assert meta["config"]["base"]["backend"] == "batched" and meta["config"]["base"]["num_envs"] == 5



def test_run_seeds_draw_disjoint_scenario_streams():
    """seed_env: sub-env b of run seed s draws from seed s * B + b (the gym env from s itself)."""
    from agents.baselines.common import seed_env
    suite = _suite()
    env = BatchedEgoEnv(suite, num_envs=4)
    for seed in (0, 2):
        seed_env(env, seed)
        env.reset()
        assert [env.scenarios[k].name for k in env.kernel.scenario] == [_name(suite, 4 * seed + b) for b in range(4)]


def _name(suite, seed: int) -> str:
    env = EgoEnv(suite)
    env.reset(seed=seed)
    return env.inner.scenario.name


def test_learned_targets_equal_the_ego_env(tmp_path):
    """A learned target (a checkpoint, behaviour ``learned``): one cached policy per slot and scenario."""
    import dataclasses

    from agents.aseq import Discretiser
    from agents.learned_target import LearnedTargetConfig, save_target
    acc = EgoEnv(load_scenarios("paper")).inner.accelerations("target")
    cfg = LearnedTargetConfig()
    q = np.random.default_rng(4).normal(size=(Discretiser(cfg.discretisation, 0, len(acc)).n_states, len(acc)))
    path = save_target(tmp_path / "t", q, cfg, acc, 0.1)
    suite = [dataclasses.replace(sc, target=dataclasses.replace(sc.target, behavior="learned",
                                                                params={"checkpoint": str(path)}))
             for sc in random_suite(6, 8, prefix="l")]
    seen = _compare(suite, B=3, steps=200, seed=2)
    assert seen["episodes"] >= 3
