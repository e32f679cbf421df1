"""PPO with the clipped surrogate (Schulman et al. 2017) for the ego, from torchrl's parts.

A torchrl :class:`~torchrl.collectors.Collector` steps :func:`agents.baselines.common.make_env`
with a :class:`~torchrl.modules.ProbabilisticActor` (categorical over the ego's
accelerations, 19 by default); :class:`~torchrl.objectives.value.GAE` computes advantages with a
:class:`~torchrl.modules.ValueOperator` critic; :class:`~torchrl.objectives.ClipPPOLoss`
is minimised for ``epochs`` passes of minibatches drawn without replacement from a
:class:`~torchrl.data.ReplayBuffer` holding the batch. The greedy policy is the
argmax of the actor's logits.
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
class PPOConfig(_Config):
    """PPO's run: the shared :class:`BaselineConfig` and the clipped-loss hyper-parameters."""

    base: BaselineConfig = param(BaselineConfig(frames=150_000, frames_per_batch=2000, lr=3e-4), "-", "shared run config")
    epochs: int = param(4, "passes", "optimisation passes over each batch", low=1, high=10_000)
    minibatch: int = param(250, "frames", "minibatch size", low=1, high=1_000_000)
    clip_epsilon: float = param(0.2, "-", "clip range of the probability ratio", low=0.0, low_open=True)
    gae_lambda: float = param(0.95, "-", "GAE lambda", low=0.0, high=1.0)
    entropy_coeff: float = param(0.01, "-", "entropy bonus weight", low=0.0)
    critic_coeff: float = param(0.5, "-", "value-loss weight", low=0.0)
    max_grad_norm: float = param(1.0, "-", "gradient-norm clip", low=0.0, low_open=True)


Config = PPOConfig


def make_actor_critic(b: BaselineConfig, action_spec):
    """(actor logits net, ProbabilisticActor, ValueOperator) for the ego."""
    import torch
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor, ValueOperator
    space = ego_space(b)
    net = make_net(b, space, n_actions(b))
    actor = ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
                               in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                               spec=action_spec, return_log_prob=True)
    critic = ValueOperator(make_net(b, space, 1), in_keys=["observation"])
    return net, actor, critic


def make_loss(cfg: PPOConfig, actor, critic):
    """``(advantage, loss, optimiser)`` of a PPO run: torchrl's :class:`~torchrl.objectives.value.GAE`
    on ``critic``, :class:`~torchrl.objectives.ClipPPOLoss` of ``actor`` and ``critic`` with
    ``cfg``'s coefficients, and Adam over the loss's parameters (the ego's run here, a learned
    target's in :mod:`agents.learned_target_ppo`)."""
    import torch
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE
    advantage = GAE(gamma=cfg.base.gamma, lmbda=cfg.gae_lambda, value_network=critic, average_gae=False)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                       critic_coeff=cfg.critic_coeff, normalize_advantage=True)
    return advantage, loss, torch.optim.Adam(loss.parameters(), lr=cfg.base.lr)


def make_buffer(cfg: PPOConfig, fpb: int):
    """The replay buffer one batch of ``fpb`` frames is optimised from (minibatches without replacement)."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers import SamplerWithoutReplacement
    return ReplayBuffer(storage=LazyTensorStorage(fpb), sampler=SamplerWithoutReplacement(),
                        batch_size=min(cfg.minibatch, fpb))


def optimise(cfg: PPOConfig, batch, advantage, loss, optim, buffer, fpb: int):
    """One PPO update on a collected ``batch``: GAE advantages, then ``cfg.epochs`` passes of
    clipped-loss minibatches (gradient norm clipped); returns the last minibatch's losses."""
    import torch
    with torch.no_grad():
        advantage(batch)
    buffer.empty()
    buffer.extend(batch.reshape(-1))
    for _ in range(cfg.epochs):
        for _ in range(max(1, fpb // buffer.batch_size)):
            out = loss(buffer.sample())
            total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            optim.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.max_grad_norm)
            optim.step()
    return out


def train(cfg: PPOConfig = PPOConfig(), out_dir=None, progress: bool = True, scenarios=None) -> dict:
    """Train; write the run to ``out_dir`` if given; return the summary."""
    from torchrl.collectors import Collector
    from torchrl.envs import RewardSum, TransformedEnv

    b = cfg.base
    setup_torch(b)
    env = TransformedEnv(make_env(b, scenarios), RewardSum())
    seed_env(env, b.seed)
    net, actor, critic = make_actor_critic(b, env.action_spec_unbatched)
    advantage, loss, optim = make_loss(cfg, actor, critic)
    fpb = frames_per_batch(b, env)
    collector = Collector(env, actor, frames_per_batch=fpb, total_frames=b.frames,
                          auto_register_policy_transforms=False)
    buffer = make_buffer(cfg, fpb)
    log = RunLog("ppo", out_dir, b.frames, progress, b.log_every_s)
    frames = 0
    for batch in collector:
        frames += batch.numel()
        log.add(episode_returns(batch), frames)
        out = optimise(cfg, batch, advantage, loss, optim, buffer, fpb)
        collector.update_policy_weights_()
        recent = log.episode_returns[-50:]
        log.update(frames, {"episode_return": sum(recent) / len(recent) if recent else 0.0,
                            "loss_objective": out["loss_objective"].item(), "loss_critic": out["loss_critic"].item()})
    collector.shutdown()
    return finish("ppo", cfg, net, log, out_dir, frames, state={"critic": critic.state_dict()})
