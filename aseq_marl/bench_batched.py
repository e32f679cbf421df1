"""Benchmarks of the batched path (figures printed, never asserted in tests).

Each function returns a dict of figures with the sequential figure beside the
batched ones, measured in the same process:

* :func:`bench_env_batched`: episode-steps per second of the batched kernel
  (:class:`envs.batched.BatchedIntersection`) for several B, and of the PettingZoo env;
* :func:`bench_train_batched`: seconds for 200 training episodes of the full ASEQ
  (case C) one at a time (B = 1, Algorithm 1) and in lockstep batches;
* :func:`bench_reward_batched`: µs per episode-step of the full ASEQ reward
  (bimatrix, equilibria, eq15–eq19), scalar vs :meth:`ASEQReward.step_batch`.
"""

from __future__ import annotations

import time

import numpy as np


def _suite_env():
    from agents.aseq_agent import AgentConfig
    from envs.intersection import IntersectionEnv
    cfg = AgentConfig()
    return IntersectionEnv(scenarios=cfg.suite.scenarios(), config=cfg.env)


def bench_env_batched(batch_sizes=(1, 64, 256), seconds: float = 2.0, seed: int = 0) -> dict:
    """Episode-steps/s of the kernel for each B (random actions, finished slots reset at once,
    on the training suite) and of the PettingZoo env stepped the same way."""
    from envs.batched import BatchedIntersection
    env = _suite_env()
    n_sc = len(env.scenarios)
    rng = np.random.default_rng(seed)
    out = {}
    steps, t0 = 0, time.perf_counter()
    env.reset(seed=seed)
    while time.perf_counter() - t0 < seconds:
        if not env.agents:
            env.reset()
        env.step({a: int(rng.integers(10)) for a in env.agents})
        steps += 1
    out["env_steps_per_s (PettingZoo, one episode)"] = round(steps / (time.perf_counter() - t0))
    for B in batch_sizes:
        kern = BatchedIntersection(env, B)
        kern.reset(np.arange(B), rng.integers(0, n_sc, B))
        steps, calls, t0 = 0, 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            res = kern.step(rng.integers(0, 10, (2, B)))
            steps += int(res.live.any(axis=0).sum())
            calls += 1
            done = np.nonzero(~kern.alive.any(axis=0))[0]
            if done.size:
                kern.reset(done, rng.integers(0, n_sc, done.size))
        dt = time.perf_counter() - t0
        out[f"kernel_B{B}_episode_steps_per_s"] = round(steps / dt)
        out[f"kernel_B{B}_us_per_call"] = round(1e6 * dt / calls, 1)
    return out


def bench_train_batched(episodes: int = 200, batch_sizes=(1, 64, 256), seed: int = 0) -> dict:
    """Seconds (wall and CPU) for ``episodes`` training episodes of case C (no validation):
    B = 1 is :meth:`agents.aseq_agent.Learner.episode` one at a time (Algorithm 1), larger B
    :class:`agents.batched.BatchedLearner` on the same learner setup. (``train`` itself caps
    the batch at 1 % of the budget, which would make a 200-episode run sequential.)"""
    import torch
    torch.set_num_threads(1)
    from agents.aseq_agent import AgentConfig
    from agents.batched import BatchedLearner
    from aseq_marl import tom_fit as tom
    from aseq_marl.training import make_learner as Learner
    from envs.intersection import IntersectionEnv
    cfg = AgentConfig(ablation="C")
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=episodes, validate_every=0))
    tom.default_model(cfg=cfg.tom)  # fit or load the cached network outside the timing
    out = {"episodes": episodes}
    for B in batch_sizes:
        env = IntersectionEnv(scenarios=cfg.suite.scenarios(), config=cfg.env)
        learner = Learner(cfg, env, seed)
        env.reset(seed=seed)
        t0, c0 = time.perf_counter(), time.process_time()
        if B == 1:
            steps = sum(learner.episode(learner.table.epsilon(ep))["steps"] for ep in range(episodes))
        else:
            steps = sum(o["steps"] for _, o in BatchedLearner(learner, B).train(0, episodes))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        out[f"B{B}_seconds"] = round(wall, 3)
        out[f"B{B}_cpu_seconds"] = round(cpu, 3)
        out[f"B{B}_us_per_step"] = round(1e6 * wall / max(steps, 1), 1)
    return out


def bench_reward_batched(n: int = 2048, batch_sizes=(64, 256), seed: int = 0) -> dict:
    """µs per episode-step of the full ASEQ reward (eq15–eq19) on states of random
    rollouts: :meth:`ASEQReward.step` one at a time, and :meth:`ASEQReward.step_batch`
    over batches of each size; also the share of games without a pure equilibrium
    (those take the per-game mixed solver in both paths)."""
    from aseq_marl.method.reward import ASEQReward
    from aseq_marl.model.payoffs import make_payoff
    env = _suite_env()
    rw = ASEQReward(env.world, make_payoff("standard", env.config, "ego"), env.payoffs["target"])
    rng = np.random.default_rng(seed)
    states = []
    env.reset(seed=seed)
    while len(states) < n:
        if len(env.agents) < 2:
            env.reset()
        states.append((env.vehicles["ego"], env.vehicles["target"], int(rng.integers(10)), int(rng.integers(10))))
        env.step({a: int(rng.integers(3, 10)) for a in env.agents})
    p = rng.uniform(0.0, 1.0, n)
    t0 = time.perf_counter()
    for k, (e, t, i, j) in enumerate(states):
        rw.step(e, t, (i, j), float(p[k]))
    out = {"steps": n, "scalar_us_per_step": round(1e6 * (time.perf_counter() - t0) / n, 2)}
    ego = tuple(np.array([getattr(s[0], f) for s in states]) for f in "sva")
    tgt = tuple(np.array([getattr(s[1], f) for s in states]) for f in "sva")
    pi, pj = np.array([s[2] for s in states]), np.array([s[3] for s in states])
    mixed = 0
    for B in batch_sizes:
        t0 = time.perf_counter()
        mixed = 0
        for lo in range(0, n, B):
            sl = slice(lo, lo + B)
            res = rw.step_batch(tuple(x[sl] for x in ego), tuple(x[sl] for x in tgt), pi[sl], pj[sl], p[sl])
            mixed += int((~res.pure_exists).sum())
        out[f"batch_B{B}_us_per_step"] = round(1e6 * (time.perf_counter() - t0) / n, 2)
    out["games_without_pure_equilibrium"] = round(mixed / n, 4)
    return out


def bench_batched() -> dict:
    """All three, as one dict."""
    return {"env": bench_env_batched(), "train": bench_train_batched(), "reward": bench_reward_batched()}
