"""PG (REINFORCE) baseline: smoke run, Monte-Carlo returns on complete episodes, learning."""

import pytest


def test_smoke(smoke):
    smoke("pg", {"base": {"frames": 400, "frames_per_batch": 400}})


def test_complete_episodes_drops_the_unfinished_tail():
    import torch
    from tensordict import TensorDict

    from agents.baselines.pg import complete_episodes
    done = torch.tensor([0, 0, 1, 0, 1, 0, 0], dtype=torch.bool).unsqueeze(-1)
    td = TensorDict({"x": torch.arange(7), "next": TensorDict({"done": done}, [7])}, [7])
    assert complete_episodes(td)["x"].tolist() == [0, 1, 2, 3, 4]
    assert complete_episodes(td[:2]) is None


def test_zero_critic_leaves_the_reinforce_gradient():
    """With the MC return as advantage, ReinforceLoss's actor loss is -mean(log pi(a|o) G)."""
    import torch
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule
    from torchrl.data import Categorical
    from torchrl.modules import ProbabilisticActor
    from torchrl.objectives import ReinforceLoss

    from agents.baselines.pg import _zero_critic
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 4)
    actor = ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
                               in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                               spec=Categorical(4))
    loss = ReinforceLoss(actor, _zero_critic())
    obs, act, G = torch.randn(5, 3), torch.tensor([0, 1, 2, 3, 1]), torch.randn(5, 1)
    out = loss(TensorDict({"observation": obs, "action": act, "advantage": G, "value_target": G}, [5]))
    logp = torch.log_softmax(net(obs), -1).gather(-1, act[:, None])
    assert out["loss_actor"].item() == pytest.approx(-(logp * G).mean().item(), rel=1e-5)
    assert not list(_zero_critic().parameters())


def test_learns(learns):
    learns("pg", {"base": {"frames": 4000, "frames_per_batch": 500, "lr": 3e-3}})


def test_complete_episodes_per_sub_env_row():
    """A batch (B, T) from the batched env: each row keeps its steps up to its own last done."""
    import torch
    from tensordict import TensorDict

    from agents.baselines.pg import complete_episodes, complete_mask
    done = torch.tensor([[0, 1, 0, 0], [0, 0, 0, 0], [1, 0, 1, 0]], dtype=torch.bool).unsqueeze(-1)
    td = TensorDict({"x": torch.arange(12).reshape(3, 4), "next": TensorDict({"done": done}, [3, 4])}, [3, 4])
    assert complete_mask(td).tolist() == [[True, True, False, False], [False] * 4, [True, True, True, False]]
    assert complete_episodes(td)["x"].tolist() == [0, 1, 8, 9, 10]


def test_smoke_batched(smoke):
    smoke("pg", {"base": {"frames": 1000, "frames_per_batch": 500, "backend": "batched", "num_envs": 4}})


def test_batched_rows_must_hold_the_longest_episode(small_suite):
    from agents.baselines import pg
    cfg = pg.PGConfig.from_dict({"base": {"frames": 1000, "frames_per_batch": 500, "backend": "batched", "num_envs": 8}})
    with pytest.raises(ValueError, match="63 steps per sub-env, fewer than the longest episode"):
        pg.train(cfg, progress=False, scenarios=small_suite)


def test_learns_batched(learns):
    """The same budget per update as the gym test, in more frames: each sub-env's row drops
    its unfinished tail, so a batch holds fewer complete episodes."""
    learns("pg", {"base": {"frames": 8000, "frames_per_batch": 500, "lr": 3e-3, "backend": "batched", "num_envs": 4}})
