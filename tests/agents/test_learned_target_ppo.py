"""The PPO-trained target (agents/learned_target_ppo.py): greedy play, speed cap, checkpoint,
its single-agent env, and a small PPO budget that learns."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from agents import learned_target_ppo as P
from agents.aseq import CheckpointError
from agents.learned_target import LearnedTargetConfig, learned_behavior, load_target, save_target
from agents.registry import make_target_policy
from aseq_marl.episode import run_episode
from aseq_marl.experiments import make_policy
from envs import observation as O
from envs import scenarios as S
from envs.intersection import IntersectionEnv

ACC = tuple(float(a) for a in range(-6, 4))


def random_arrays(seed: int = 0, hidden=(16, 16), n_out: int = len(ACC), scale: float = 0.7) -> dict:
    """A network in make_net's layout (input scaling, mlp.<i> linear layers with tanh between)."""
    rng = np.random.default_rng(seed)
    space = IntersectionEnv().observation_space("target")
    out = {"centre": ((space.low + space.high) / 2).astype(np.float32),
           "half_width": np.maximum((space.high - space.low) / 2, 1e-6).astype(np.float32)}
    width = O.SIZE
    for k, h in enumerate((*hidden, n_out)):
        out[f"mlp.{2 * k}.weight"] = rng.normal(0, scale, (h, width)).astype(np.float32)
        out[f"mlp.{2 * k}.bias"] = rng.normal(0, scale, h).astype(np.float32)
        width = h
    return out


def test_greedy_policy_is_the_argmax_deterministic_stateless_and_batched(random_obs):
    pol = P.PPOTarget(random_arrays(), P.PPOTargetConfig(), ACC)
    obs = random_obs(np.random.default_rng(1), 400)
    one = [pol.act(o) for o in obs]
    assert len(set(one)) > 2  # a real function of the observation, not a constant
    assert pol.act_batch(obs).tolist() == one
    assert one == np.argmax(pol.logits(obs), axis=1).tolist()
    perm = np.random.default_rng(2).permutation(len(obs))
    assert pol.act_batch(obs[perm]).tolist() == [one[k] for k in perm]
    pol.reset(5)
    assert [pol.act(o) for o in obs] == one
    assert P.PPOTarget.stateless  # the batched env may share one instance between slots


def test_speed_cap_is_kept(random_obs):
    arrays = random_arrays()
    last = max(int(k.split(".")[1]) for k in arrays if k.endswith(".weight"))
    arrays[f"mlp.{last}.bias"][-1] = 1e4  # it wants full throttle everywhere
    cfg = P.PPOTargetConfig(target=LearnedTargetConfig(max_speed_mps=15.0))
    pol = P.PPOTarget(arrays, cfg, ACC, 0.1)
    obs = random_obs(np.random.default_rng(3), 400)
    acts = np.asarray(ACC)[pol.act_batch(obs)]
    v = obs[:, O.OWN_SPEED]
    assert ((v + acts * 0.1 <= 15.0 + 1e-9) | (acts <= 0)).all()
    assert (acts[v < 14.0] == ACC[-1]).all()  # below the cap it does accelerate


def test_checkpoint_round_trip_and_registry_dispatch(tmp_path, random_obs):
    arrays = random_arrays(4)
    cfg = P.PPOTargetConfig(target=LearnedTargetConfig(objective="payoff"))
    ck = P.save_ppo_target(tmp_path / "t", arrays, cfg, ACC, 0.1, frames=123)
    assert ck == tmp_path / "t" / "checkpoint.npz"
    with zipfile.ZipFile(ck) as z:  # plain arrays only: nothing to unpickle
        assert all(n.endswith(".npy") for n in z.namelist())
    got = P.load_ppo_target(tmp_path / "t")
    obs = random_obs(np.random.default_rng(5), 300)
    want = P.PPOTarget(arrays, cfg, ACC, 0.1).act_batch(obs)
    assert got.act_batch(obs).tolist() == want.tolist()
    assert got.cfg == cfg
    # the registry's 'learned' behaviour dispatches on the checkpoint's role
    for pol in (learned_behavior(ACC, str(ck)), make_target_policy("learned", ACC, checkpoint=str(tmp_path / "t"))):
        assert isinstance(pol, P.PPOTarget) and pol.act_batch(obs).tolist() == want.tolist()
    with pytest.raises(ValueError, match="trained with actions"):
        learned_behavior(ACC[:-1], str(ck))
    # and each loader refuses the other's file in one line
    with pytest.raises(CheckpointError, match="is a PPO learned target, not a tabular one"):
        load_target(ck)
    tab = save_target(tmp_path / "tab", np.zeros((3024, len(ACC))), LearnedTargetConfig(), ACC, 0.1)
    with pytest.raises(CheckpointError, match="not a PPO learned target"):
        P.load_ppo_target(tab)


def _flip_weight_byte(src, dst):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "mlp.2.weight.npy":
                data = data[:-5] + bytes([data[-5] ^ 0x40]) + data[-4:]
            zout.writestr(item, data)


@pytest.mark.parametrize("damage", ["tampered", "truncated", "missing"])
def test_damaged_checkpoints_are_rejected_in_one_line(tmp_path, damage):
    ck = P.save_ppo_target(tmp_path / "t.npz", random_arrays(), P.PPOTargetConfig(), ACC, 0.1)
    bad = tmp_path / "bad.npz"
    if damage == "tampered":
        _flip_weight_byte(ck, bad)
    elif damage == "truncated":
        bad.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    with pytest.raises(CheckpointError) as exc:
        P.load_ppo_target(bad)
    msg = str(exc.value)
    assert "\n" not in msg and "bad.npz" in msg
    if damage == "tampered":
        assert "checksum" in msg


def test_save_refuses_a_network_that_does_not_fit(tmp_path):
    with pytest.raises(ValueError, match="gives 7 scores"):
        P.save_ppo_target(tmp_path / "t.npz", random_arrays(n_out=7), P.PPOTargetConfig(), ACC, 0.1)
    bad = random_arrays()
    bad["mlp.2.weight"][0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        P.save_ppo_target(tmp_path / "t.npz", bad, P.PPOTargetConfig(), ACC, 0.1)
    assert not (tmp_path / "t.npz").exists()


def test_numpy_play_equals_the_torch_actor(random_obs):
    """The greedy play (numpy) computes the trained actor's masked logits (torch)."""
    import torch
    cfg = P.PPOTargetConfig(target=LearnedTargetConfig(objective="payoff", max_speed_mps=12.0))
    sc = S.random_suite(2, 3)
    env = P.TargetEnv(sc, lambda e: make_policy("constant", e), cfg.target)
    torch.manual_seed(0)
    net, actor, _ = P.make_actor_critic(cfg, env, None)
    pol = P.PPOTarget({k: v.numpy() for k, v in net.state_dict().items()}, cfg, env.inner.accelerations("target"))
    obs = random_obs(np.random.default_rng(6), 500)
    with torch.no_grad():
        want = actor.module[0].module(torch.as_tensor(obs)).numpy()
    got = pol.logits(obs)
    assert np.allclose(got, want, atol=1e-4)
    assert (got.argmax(1) == want.argmax(1)).all()
    assert (want[~pol.allowed(obs)] == P.MASKED).all()


class _Scripted:
    """A target policy for TargetEnv and run_episode alike."""

    def __init__(self, acc, k):
        self.k = k

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return self.k if obs[O.OWN_SPEED] < 11.0 else 6


@pytest.mark.parametrize("ego", ["constant", "yielding"])
def test_target_env_plays_the_episode_run_episode_plays(ego):
    """Same ego, same target actions: TargetEnv's payoff return is the sum of the target's U
    that run_episode logs, plus the collision term; the same collision and distance."""
    suite = S.random_suite(6, 11)
    cfg = LearnedTargetConfig(objective="payoff", payoff_collision_reward=-5.0)
    tenv = P.TargetEnv(suite, lambda e: make_policy(ego, e), cfg)
    env = IntersectionEnv(scenarios=suite)
    collided = 0
    for k, sc in enumerate(suite):
        tgt = _Scripted(ACC, 7 + k % 3)
        ep = P.play(tgt, tenv, [sc.name])[0]
        log = run_episode(env, {"ego": make_policy(ego, env), "target": tgt}, scenario=sc.name)
        live = log.actions["target"] >= 0
        u = log.vehicles["target"]["U"][1:][live]
        assert ep.steps == int(live.sum())
        assert ep.collided == log.collided
        assert ep.ret == pytest.approx(float(np.sum(u)) + (-5.0 if log.collided else 0.0))
        assert ep.min_distance_m == pytest.approx(float(np.nanmin(log.distance())))
        collided += log.collided
    if ego == "constant":
        assert collided >= 1  # the comparison covered a collision too


def test_adversarial_env_needs_a_judge_and_hands_it_the_realised_trajectory():
    suite = S.random_suite(3, 11)
    cfg = LearnedTargetConfig(objective="adversarial")
    with pytest.raises(ValueError, match="judge"):
        P.TargetEnv(suite, lambda e: make_policy("constant", e), cfg)
    seen = []

    def judge(sc, obs, actions, collided, d_min):
        seen.append((sc.name, obs.shape, len(actions), collided, d_min))
        return 0.5, True

    tenv = P.TargetEnv(suite, lambda e: make_policy("constant", e), cfg, judge)
    ep = P.play(_Scripted(ACC, 8), tenv, [suite[0].name])[0]
    name, shape, n, collided, d_min = seen[-1]
    assert name == suite[0].name and shape == (ep.steps, O.SIZE) and n == ep.steps
    assert ep.ret == 0.5 and ep.avoidable is True and d_min == ep.min_distance_m


def test_a_small_ppo_budget_learns_the_payoff_objective_against_the_yielding_ego():
    """Against the scripted 'yielding' ego, 4,000 PPO steps on the altered payoff (§III) raise the
    greedy target's mean return on fixed held-out scenarios well above that of a freshly
    initialised network of the same seed."""
    from aseq_marl.adversary import make_ego, target_training_suite
    cfg = P.PPOTargetConfig(target=LearnedTargetConfig(objective="payoff"))
    # a budget of a few seconds: small batches, a large step, more exploration than the default
    cfg = cfg.replace(ppo=cfg.ppo.replace(entropy_coeff=0.01,
                                          base=cfg.ppo.base.replace(frames=4000, frames_per_batch=500, lr=3e-3)))
    ego = lambda e: make_ego("yielding", e)  # noqa: E731
    res = P.train(cfg, ego, target_training_suite(50, 0, 1), seed=0)
    assert res.frames == 4000 and len(res.curve) > 30
    held_out = target_training_suite(20, 7, 1)
    env = P.TargetEnv(held_out, ego, cfg.target)
    acc = env.inner.accelerations("target")
    names = [sc.name for sc in held_out]
    trained = np.mean([e.ret for e in P.play(P.PPOTarget(res.arrays, cfg, acc), env, names)])
    before = np.mean([e.ret for e in P.play(P.untrained(cfg, acc, seed=0), env, names)])
    print(f"mean return on 20 held-out scenarios: untrained {before:.2f}, trained {trained:.2f}")
    assert trained > before + 2.0


def test_playing_a_ppo_checkpoint_does_not_import_torch(tmp_path):
    """Eval, the oracle and the batched env load a PPO target through the registry: numpy only."""
    import subprocess
    import sys
    from pathlib import Path
    ck = P.save_ppo_target(tmp_path / "t.npz", random_arrays(), P.PPOTargetConfig(), ACC, 0.1)
    code = ("import sys, numpy as np; from agents.registry import make_target_policy; "
            f"p = make_target_policy('learned', {list(ACC)!r}, checkpoint={str(ck)!r}); "
            "p.act_batch(np.zeros((3, 20), dtype=np.float32)); print('torch' in sys.modules)")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root,
                         env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"}, check=True)
    assert out.stdout.strip() == "False"
