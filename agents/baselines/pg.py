"""PG: REINFORCE with Monte-Carlo returns (Williams 1992) for the ego, from torchrl's parts.

The loss is ``-log pi(a_t | o_t) * G_t`` with ``G_t`` the discounted return-to-go of
the episode (torchrl's :func:`~torchrl.objectives.value.functional.reward2go`),
standardised over each batch when ``normalize_returns`` (a variance reduction that
needs no learned critic).

**The critic.** torchrl's :class:`~torchrl.objectives.ReinforceLoss` demands a critic
network at construction, and would otherwise estimate the advantage with it. Plain
REINFORCE has none, so we give it a *parameter-free constant-zero critic* and write the
Monte-Carlo return into the batch as both the ``advantage`` (the loss then skips its
value estimator) and the ``value_target``. Its ``loss_value`` is ``|0 - G|``, which has
no parameters and is not optimised: only ``loss_actor``, the REINFORCE gradient, is.

Monte-Carlo returns need complete episodes: the collector resets the env at each batch
(``reset_at_each_iter``) and the unfinished episode at the end of each sub-env's row of
the batch is dropped (its frames still count against the budget). With the batched
backend each row is ``frames_per_batch / num_envs`` steps, which must hold the longest
episode (otherwise the batch would keep only the episodes that end early: an error).
"""

from __future__ import annotations

from dataclasses import dataclass

from agents.baselines.common import (
    BaselineConfig,
    RunLog,
    ego_space,
    episode_returns,
    finish,
    frames_per_batch,
    make_env,
    make_net,
    n_actions,
    seed_env,
    setup_torch,
)
from aseq_marl.model.config import Config as _Config
from aseq_marl.model.config import param


@dataclass(frozen=True)
class PGConfig(_Config):
    """REINFORCE's run: the shared :class:`BaselineConfig` and the return handling."""

    base: BaselineConfig = param(BaselineConfig(frames=150_000, frames_per_batch=2000, lr=1e-3), "-", "shared run config")
    normalize_returns: bool = param(True, "-", "standardise the returns of each batch")
    entropy_coeff: float = param(0.0, "-", "entropy bonus weight (0: plain REINFORCE)", low=0.0)
    max_grad_norm: float = param(1.0, "-", "gradient-norm clip", low=0.0, low_open=True)


Config = PGConfig


def _zero_critic():
    from tensordict.nn import TensorDictModule
    from torch import nn

    class Zero(nn.Module):
        def forward(self, obs):
            return obs.new_zeros(obs.shape[:-1] + (1,))

    return TensorDictModule(Zero(), in_keys=["observation"], out_keys=["state_value"])


def complete_mask(batch):
    """The steps of a batch collected from a reset (batch dims ``(..., T)``, time last) that
    belong to complete episodes: in each sub-env's row, those up to its last done step."""
    import torch
    done = batch["next", "done"].reshape(batch.batch_size)
    # a step is complete when a done comes at it or later in its row
    return torch.flip(torch.cummax(torch.flip(done.to(torch.int8), (-1,)), -1).values, (-1,)).bool()


def complete_episodes(batch):
    """The steps of a batch (collected from a reset) in complete episodes (:func:`complete_mask`),
    flattened in row order; None when no episode ended."""
    mask = complete_mask(batch)
    return batch[mask] if mask.any() else None


def _check_rows(steps: int, scenarios, dt_s: float) -> None:
    """Each sub-env's row of a batch must hold the longest episode: a shorter row would keep
    only the episodes that end early (collisions, fast crossings) and bias the returns."""
    longest = max(int(round(sc.duration_s / dt_s)) for sc in scenarios)
    if steps < longest:
        raise ValueError(f"pg: base.frames_per_batch / base.num_envs gives {steps} steps per sub-env, fewer than the "
                         f"longest episode ({longest} steps): raise base.frames_per_batch or lower base.num_envs")


def train(cfg: PGConfig = PGConfig(), out_dir=None, progress: bool = True, scenarios=None) -> dict:
    """Train; write the run to ``out_dir`` if given; return the summary."""
    import torch
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.modules import ProbabilisticActor
    from torchrl.objectives import ReinforceLoss
    from torchrl.objectives.value.functional import reward2go

    b = cfg.base
    setup_torch(b)
    scen = scenarios if scenarios is not None else b.suite.scenarios()
    env = TransformedEnv(make_env(b, scen), RewardSum())
    seed_env(env, b.seed)
    fpb = frames_per_batch(b, env)
    _check_rows(fpb // env.batch_size.numel(), scen, b.env.world.dt_s)
    net = make_net(b, ego_space(b), n_actions(b))
    actor = ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
                               in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                               spec=env.action_spec_unbatched, return_log_prob=True)
    loss = ReinforceLoss(actor, _zero_critic())
    optim = torch.optim.Adam(net.parameters(), lr=b.lr)
    collector = Collector(env, actor, frames_per_batch=fpb, total_frames=b.frames, reset_at_each_iter=True,
                          auto_register_policy_transforms=False)
    log = RunLog("pg", out_dir, b.frames, progress, b.log_every_s)
    frames, last = 0, float("nan")
    for batch in collector:
        frames += batch.numel()
        log.add(episode_returns(batch), frames)
        mask = complete_mask(batch)
        if mask.any():
            # returns-to-go along each sub-env's row (time is the last batch dim), then its complete steps
            G = reward2go(batch["next", "reward"], batch["next", "done"], b.gamma, time_dim=-2)[mask]
            data = batch[mask]
            adv = (G - G.mean()) / (G.std() + 1e-8) if cfg.normalize_returns and G.numel() > 1 else G
            data.set("advantage", adv)
            data.set("value_target", G)
            out = loss(data)
            total = out["loss_actor"]
            if cfg.entropy_coeff:
                total = total - cfg.entropy_coeff * actor.get_dist(data).entropy().mean()
            optim.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            optim.step()
            last = total.item()
        collector.update_policy_weights_()
        recent = log.episode_returns[-50:]
        log.update(frames, {"episode_return": sum(recent) / len(recent) if recent else 0.0, "loss_actor": last})
    collector.shutdown()
    return finish("pg", cfg, net, log, out_dir, frames)
