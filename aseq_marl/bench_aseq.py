"""Benchmarks of the ASEQ learner (figures printed, never asserted in tests).

* ``train``: wall time of 200 training episodes of the full ASEQ (case C) on one core;
* ``reward``: cost of one step's reward — the bimatrix look-ahead, the game
  solve (eq15–eq17) and the ToM update (eq18) — separately and together;
* ``decision``: greedy decision latency including the belief update.
"""

from __future__ import annotations

import time

import numpy as np


def _cfg(episodes: int):
    from agents.aseq_agent import AgentConfig
    cfg = AgentConfig(ablation="C")
    return cfg.replace(qlearning=cfg.qlearning.replace(episodes=episodes))


def bench_train(episodes: int = 200, seed: int = 0) -> dict:
    """Seconds for ``episodes`` training episodes (ToM model fitted/loaded beforehand),
    without model selection; one validation pass (the greedy table on the validation
    suite, no rewards) is timed separately."""
    import torch
    torch.set_num_threads(1)
    from aseq_marl import tom_fit
    from aseq_marl.training import Validator, make_learner, train
    from envs.intersection import IntersectionEnv
    cfg = _cfg(episodes)
    every = cfg.qlearning.validate_every
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(validate_every=0))
    tom_fit.default_model(cfg=cfg.tom)  # fit or load the cached network outside the timing
    res = train(cfg, seed=seed, progress=False)
    steps = sum(c["steps"] for c in res.curve)
    learner = make_learner(cfg, IntersectionEnv(scenarios=cfg.suite.scenarios(), config=cfg.env), seed, res.q)
    val = Validator(cfg, learner)
    t0 = time.perf_counter()
    val.evaluate()
    t_val = time.perf_counter() - t0
    return {"episodes": episodes, "seconds": round(res.seconds, 3), "steps": steps,
            "us_per_step": round(1e6 * res.seconds / max(steps, 1), 1),
            f"validation_pass_s ({cfg.qlearning.validation_scenarios} greedy episodes, one per {every} "
            f"training episodes)": round(t_val, 3)}


def bench_reward(n: int = 2000, seed: int = 0) -> dict:
    """Microseconds per step for each part of the ASEQ reward on case-A-like states."""
    from aseq_marl.method.game import solve_game
    from aseq_marl.method.reward import ASEQReward, bimatrix
    from aseq_marl.training import make_learner
    from envs.intersection import IntersectionEnv
    cfg = _cfg(1)
    env = IntersectionEnv(config=cfg.env)
    learner = make_learner(cfg, env, seed)
    rng = np.random.default_rng(seed)
    states, obs_list = [], []
    obs, _ = env.reset()
    while len(states) < n:
        if not env.agents or "target" not in env.agents or "ego" not in env.agents:
            obs, _ = env.reset()
        states.append((env.vehicles["ego"], env.vehicles["target"]))
        obs_list.append(obs["ego"])
        obs, *_ = env.step({a: int(rng.integers(3, 10)) for a in env.agents})
    rw: ASEQReward = learner.reward
    t0 = time.perf_counter()
    mats = [bimatrix(env.world, e, t, rw.ego_payoff, rw.target_payoff) for e, t in states]
    t1 = time.perf_counter()
    for A, B in mats:
        solve_game(A, B, (3, 6), rw.ego_acc, rw.target_acc)
    t2 = time.perf_counter()
    learner.belief.reset()
    for o in obs_list:
        learner.belief.update(o)
    t3 = time.perf_counter()
    for (e, t) in states:
        rw.step(e, t, (3, 6), 0.5)
    t4 = time.perf_counter()
    per = lambda a, b: round(1e6 * (b - a) / n, 2)  # noqa: E731
    return {"steps": n, "bimatrix_us": per(t0, t1), "game_solve_us": per(t1, t2), "tom_update_us": per(t2, t3),
            "reward_total_us (bimatrix+game+eq18/19)": per(t3, t4)}


def bench_decision(n: int = 20000, seed: int = 0) -> dict:
    """Greedy decision latency: belief update + discretisation + argmax (µs)."""
    from aseq_marl.training import make_learner
    from envs.intersection import IntersectionEnv
    cfg = _cfg(1)
    env = IntersectionEnv(config=cfg.env)
    learner = make_learner(cfg, env, seed)
    obs, _ = env.reset()
    o = obs["ego"]
    learner.belief.reset()
    t0 = time.perf_counter()
    for _ in range(n):
        p = learner.belief.update(o)
        learner.table.greedy(learner.disc.index(o, p))
    dt = time.perf_counter() - t0
    return {"decisions": n, "us_per_decision": round(1e6 * dt / n, 2)}
