"""DQN (Mnih et al. 2015), with the double-DQN target as an option (van Hasselt et al. 2016),
for the ego, from torchrl's parts.

A :class:`~torchrl.modules.QValueActor` (one Q-value per acceleration) followed by an
:class:`~torchrl.modules.EGreedyModule` (epsilon annealed linearly over
``eps_decay_frames``) is the collector's policy; transitions go to a uniform
:class:`~torchrl.data.ReplayBuffer`; :class:`~torchrl.objectives.DQNLoss` (``double_dqn``
option; a delayed target network kept by :class:`~torchrl.objectives.SoftUpdate`) gives
the TD loss. The greedy policy is the argmax of the Q-values.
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
class DQNConfig(_Config):
    """DQN's run: the shared :class:`BaselineConfig` and the replay / target-network settings."""

    base: BaselineConfig = param(BaselineConfig(frames=80_000, frames_per_batch=100, lr=1e-3), "-", "shared run config")
    double_dqn: bool = param(True, "-", "double-DQN target (online net picks, target net evaluates)")
    buffer_frames: int = param(50_000, "frames", "replay capacity", low=1, high=10_000_000)
    batch_size: int = param(128, "frames", "minibatch size", low=1, high=1_000_000)
    updates_per_batch: int = param(25, "updates", "gradient steps per collected batch", low=1, high=100_000)
    init_random_frames: int = param(2000, "frames", "uniformly random frames before learning", low=0)
    eps_start: float = param(1.0, "-", "initial exploration epsilon", low=0.0, high=1.0)
    eps_end: float = param(0.05, "-", "final exploration epsilon", low=0.0, high=1.0)
    eps_decay_frames: int = param(30_000, "frames", "frames over which epsilon anneals", low=1)
    target_tau: float = param(0.01, "-", "soft target update rate per gradient step", low=0.0, low_open=True, high=1.0)
    max_grad_norm: float = param(10.0, "-", "gradient-norm clip", low=0.0, low_open=True)


Config = DQNConfig


def train(cfg: DQNConfig = DQNConfig(), out_dir=None, progress: bool = True, scenarios=None) -> dict:
    """Train; write the run to ``out_dir`` if given; return the summary."""
    import torch
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.modules import EGreedyModule, QValueActor
    from torchrl.objectives import DQNLoss, SoftUpdate

    b = cfg.base
    setup_torch(b)
    env = TransformedEnv(make_env(b, scenarios), RewardSum())
    seed_env(env, b.seed)
    net = make_net(b, ego_space(b), n_actions(b))
    qnet = QValueActor(net, in_keys=["observation"], spec=env.action_spec_unbatched)
    greedy = EGreedyModule(env.action_spec_unbatched, eps_init=cfg.eps_start, eps_end=cfg.eps_end,
                           annealing_num_steps=cfg.eps_decay_frames)
    policy = TensorDictSequential(qnet, greedy)
    loss = DQNLoss(qnet, action_space=env.action_spec_unbatched, double_dqn=cfg.double_dqn, delay_value=True)
    loss.make_value_estimator(gamma=b.gamma)
    target = SoftUpdate(loss, tau=cfg.target_tau)
    optim = torch.optim.Adam(loss.parameters(), lr=b.lr)
    fpb = frames_per_batch(b, env)
    collector = Collector(env, policy, frames_per_batch=fpb, total_frames=b.frames,
                          init_random_frames=min(cfg.init_random_frames, b.frames), auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer_frames), batch_size=cfg.batch_size)
    log = RunLog("dqn", out_dir, b.frames, progress, b.log_every_s)
    frames, last_loss = 0, float("nan")
    for batch in collector:
        n = batch.numel()
        frames += n
        log.add(episode_returns(batch), frames)
        buffer.extend(batch.reshape(-1))
        greedy.step(n)
        if frames >= cfg.init_random_frames and len(buffer) >= cfg.batch_size:
            for _ in range(cfg.updates_per_batch):
                out = loss(buffer.sample())
                optim.zero_grad()
                out["loss"].backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.max_grad_norm)
                optim.step()
                target.step()
            last_loss = out["loss"].item()
        collector.update_policy_weights_()
        recent = log.episode_returns[-50:]
        log.update(frames, {"episode_return": sum(recent) / len(recent) if recent else 0.0, "loss": last_loss,
                            "epsilon": float(greedy.eps)})
    collector.shutdown()
    return finish("dqn", cfg, net, log, out_dir, frames)
