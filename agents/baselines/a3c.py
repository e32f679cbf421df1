"""A3C (Mnih et al. 2016): asynchronous workers computing advantage actor-critic
gradients on one shared model, Hogwild-style, for the ego, from torchrl's parts.

torchrl has no A3C. Here ``workers`` ``torch.multiprocessing`` processes each hold a
local copy of the actor (categorical over the ego's accelerations) and the critic, its
own env (:func:`~agents.baselines.common.make_env`: one episode at a time, or with
``base.backend = "batched"`` a batched env of ``base.num_envs`` sub-envs), a
:class:`~torchrl.collectors.Collector` and an
:class:`~torchrl.objectives.A2CLoss`. Each round a worker copies the shared weights,
collects ``rollout_frames`` frames, computes n-step advantages with
:class:`~torchrl.objectives.value.GAE` (``gae_lambda = 1``: the n-step return
bootstrapped by the critic, as in A3C), back-propagates the A2C loss locally, writes its
gradients into the shared parameters and steps a shared Adam (its moments live in shared
memory) without a lock — the Hogwild update. A shared counter stops every worker at the
frame budget. The greedy policy is the argmax of the shared actor's logits.
"""

from __future__ import annotations

from dataclasses import dataclass

from agents.baselines.common import (
    BaselineConfig,
    RunLog,
    episode_returns,
    finish,
    frames_per_batch,
    make_env,
    seed_env,
)
from aseq_marl.model.config import Config as _Config
from aseq_marl.model.config import param


@dataclass(frozen=True)
class A3CConfig(_Config):
    """A3C's run: the shared :class:`BaselineConfig` and the asynchronous workers."""

    base: BaselineConfig = param(BaselineConfig(frames=120_000, lr=5e-4), "-", "shared run config")
    workers: int = param(2, "processes", "asynchronous workers (2 on a 2-core machine)", low=1, high=256)
    rollout_frames: int = param(50, "frames", "frames per worker update (the n of the n-step return; with the batched "
                                "backend they span the worker's sub-envs: n = rollout_frames / num_envs)", low=1, high=1_000_000)
    gae_lambda: float = param(1.0, "-", "GAE lambda (1: n-step returns, as in A3C)", low=0.0, high=1.0)
    entropy_coeff: float = param(0.01, "-", "entropy bonus weight", low=0.0)
    critic_coeff: float = param(0.5, "-", "value-loss weight", low=0.0)
    max_grad_norm: float = param(1.0, "-", "gradient-norm clip", low=0.0, low_open=True)


Config = A3CConfig


def _shared_adam(params, lr: float):
    """Adam whose state tensors are allocated now and moved to shared memory, so every
    worker's ``step`` updates the same moments (the optimiser of Hogwild A3C)."""
    import torch
    opt = torch.optim.Adam(params, lr=lr)
    for group in opt.param_groups:
        for p in group["params"]:
            st = opt.state[p]
            st["step"] = torch.zeros(())
            st["exp_avg"] = torch.zeros_like(p.data)
            st["exp_avg_sq"] = torch.zeros_like(p.data)
            for t in st.values():
                t.share_memory_()
    return opt


def _modules(b: BaselineConfig, action_spec):
    from agents.baselines.ppo import make_actor_critic
    return make_actor_critic(b, action_spec)


def _worker(rank: int, cfg: A3CConfig, shared_actor, shared_critic, optim, counter, queue, scenarios) -> None:
    import torch
    from torchrl.collectors import Collector
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.objectives import A2CLoss
    from torchrl.objectives.value import GAE

    b = cfg.base
    torch.set_num_threads(b.torch_threads)
    torch.manual_seed(b.seed * 1000 + rank)
    env = TransformedEnv(make_env(b, scenarios), RewardSum())
    seed_env(env, b.seed * 1000 + rank)
    net, actor, critic = _modules(b, env.action_spec_unbatched)
    cnet = critic.module
    advantage = GAE(gamma=b.gamma, lmbda=cfg.gae_lambda, value_network=critic, average_gae=False)
    loss = A2CLoss(actor, critic, entropy_coeff=cfg.entropy_coeff, critic_coeff=cfg.critic_coeff)
    collector = Collector(env, actor, frames_per_batch=frames_per_batch(b, env, cfg.rollout_frames), total_frames=-1,
                          auto_register_policy_transforms=False)
    pairs = list(zip(list(net.parameters()) + list(cnet.parameters()),
                     list(shared_actor.parameters()) + list(shared_critic.parameters())))
    try:
        net.load_state_dict(shared_actor.state_dict())
        cnet.load_state_dict(shared_critic.state_dict())
        for batch in collector:
            with counter.get_lock():
                counter.value += batch.numel()
                done = counter.value >= b.frames
            queue.put(episode_returns(batch))
            with torch.no_grad():
                advantage(batch)
            out = loss(batch)
            total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            for p, _ in pairs:
                p.grad = None
            total.backward()
            torch.nn.utils.clip_grad_norm_([p for p, _ in pairs], cfg.max_grad_norm)
            for p, sp in pairs:
                sp.grad = p.grad.clone() if p.grad is not None else None
            optim.step()  # Hogwild: no lock around the shared update
            net.load_state_dict(shared_actor.state_dict())
            cnet.load_state_dict(shared_critic.state_dict())
            if done:
                break
    finally:
        collector.shutdown()
        queue.put(None)


def train(cfg: A3CConfig = A3CConfig(), out_dir=None, progress: bool = True, scenarios=None) -> dict:
    """Train with ``cfg.workers`` processes; write the run to ``out_dir`` if given; return the summary."""
    import queue as _queue

    import torch
    import torch.multiprocessing as mp

    b = cfg.base
    torch.set_num_threads(b.torch_threads)
    torch.manual_seed(b.seed)
    probe = make_env(b, scenarios)
    net, _, critic = _modules(b, probe.action_spec_unbatched)
    probe.close()
    shared_actor, shared_critic = net.share_memory(), critic.module.share_memory()
    optim = _shared_adam(list(shared_actor.parameters()) + list(shared_critic.parameters()), b.lr)
    ctx = mp.get_context("fork")
    counter = ctx.Value("l", 0)
    q = ctx.Queue()
    scen = scenarios if scenarios is not None else b.suite.scenarios()
    procs = [ctx.Process(target=_worker, args=(r, cfg, shared_actor, shared_critic, optim, counter, q, scen),
                         daemon=True) for r in range(cfg.workers)]
    log = RunLog("a3c", out_dir, b.frames, progress, b.log_every_s)
    for p in procs:
        p.start()
    running = len(procs)
    try:
        while running:
            try:
                item = q.get(timeout=1.0)
            except _queue.Empty:
                if not any(p.is_alive() for p in procs):
                    break
                continue
            if item is None:
                running -= 1
                continue
            log.add(item, counter.value)
            recent = log.episode_returns[-50:]
            log.update(min(counter.value, b.frames), {"episode_return": sum(recent) / len(recent) if recent else 0.0})
    finally:
        for p in procs:
            p.join(timeout=30)
            if p.is_alive():
                p.terminate()
    bad = [p.exitcode for p in procs if p.exitcode]
    if bad:
        raise RuntimeError(f"A3C worker(s) failed with exit code(s) {bad}")
    return finish("a3c", cfg, shared_actor, log, out_dir, counter.value, state={"critic": shared_critic.state_dict()})
