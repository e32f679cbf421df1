"""Every benchmark of the project, behind ``aseq bench`` (issues #2, #8, #12).

Each benchmark is a function returning a flat ``dict`` of figures for *one*
repetition; :func:`run_benchmark` runs it once to warm up (imports, caches,
the ToM model), once under :mod:`tracemalloc` for the peak memory, then
``repeats`` times, and reports the **median** of every numeric figure.
Timings are never asserted in tests; they are printed.

================  =============================================================
name              what one repetition measures
================  =============================================================
``env``           env steps/s through the PettingZoo parallel API, one env, one
                  core, random actions; and simulated seconds per CPU-second
``train``         wall time of 200 ASEQ (case C) training episodes
``reward``        the ASEQ reward per step: bimatrix look-ahead, game solve
                  (eq15–eq17), ToM update (eq18), all of eq19
``game``          :func:`aseq_marl.method.game.solve_game` on random games
``tom``           ToM queries: pgmpy VE, the numpy table, evidence, filter
``decision``      greedy decision latency (belief update + argmax)
``oracle``        the oracle's planning time per scenario (paper suite)
``recording``     cost of a rerun recording per step, against the episode's compute
                  (as ``aseq eval --record`` writes it, and with an embedded blueprint)
``highway_env``   highway-env's ``intersection-v0`` beside ours: the ratio of
                  simulated seconds per CPU-second (extra ``bench``)
``env_batched``   the batched world kernel's episode-steps/s for several B
``train_batched`` 200 ASEQ training episodes one at a time and in lockstep batches
``reward_batched`` the full ASEQ reward per episode-step, scalar and batched
``oracle_methods`` the oracle's suite and per-scenario vectorised searches against the node-by-node one
``baselines``     the torchrl baselines' collection frames/s (wrapped single env and batched
                  env, B = 16, 64, 256) and training frames/s per algorithm and backend
``core_scaling``  the world core's µs per vehicle-step at N = 2, 4, 8, 16 vehicles (batched
                  traffic kernel, B = 256) and each one's ratio to N = 2's
``traffic_batched`` the batched traffic kernel's vehicle-steps per CPU-second (B = 256, N = 8)
``traffic_highway`` ``traffic_v0`` with 8 vehicles beside highway-env's ``intersection-v0`` at its
                  default traffic: the ratio of simulated seconds per CPU-second (extra ``bench``)
================  =============================================================

Hooks: :data:`BENCHMARKS` maps a name to a zero-argument-callable returning a
dict of figures (keyword arguments optional); :func:`register` adds one, with a check. ``aseq bench NAME`` runs one,
``aseq bench`` all, ``--json`` prints one JSON object.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any, Callable

import numpy as np

Figures = dict[str, Any]


def _check_steps(steps, name: str = "steps") -> int:
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"{name} must be a positive integer, got {steps!r}")
    return steps


# -----------------------------------------------------------------------------
# env: steps/s and simulated seconds per CPU-second
# -----------------------------------------------------------------------------

def bench_env(steps: int = 200_000, seed: int = 0) -> Figures:
    """Steps per second of one intersection env through the parallel API.

    The actions are drawn up front from a seeded numpy generator, so what is
    timed is the env (and the minimal loop any caller needs), not action
    sampling; resets are included.

    Parameters
    ----------
    steps : number of ``env.step`` calls to time (``>= 1``)
    seed : seeds the env's first ``reset`` and the pre-drawn random actions

    Returns
    -------
    dict with ``steps``, ``seconds`` (wall time of the loop), ``steps_per_s``,
    ``episodes`` (finished or started within the loop), ``cpu_seconds``
    (process CPU time of the loop) and ``sim_s_per_cpu_s`` (simulated
    seconds, ``steps * dt``, per CPU-second).
    """
    from envs import intersection_v0

    _check_steps(steps)
    env = intersection_v0.parallel_env()
    dt = float(env.config.world.dt_s)
    agents = tuple(env.possible_agents)
    rng = np.random.default_rng(seed)
    # one column per agent, each within its own action space; Python ints so the
    # env's index check is the same work a policy's int output would cost
    cols = [rng.integers(env.action_space(a).n, size=steps).tolist() for a in agents]
    env.reset(seed=seed)
    episodes = 1
    step = env.step
    reset = env.reset
    c0 = time.process_time()
    t0 = time.perf_counter()
    for i in range(steps):
        if not env.agents:
            reset()
            episodes += 1
        live = env.agents
        if len(live) == 2:
            actions = {agents[0]: cols[0][i], agents[1]: cols[1][i]}
        else:
            actions = {a: cols[agents.index(a)][i] for a in live}
        step(actions)
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    env.close()
    return {"steps": steps, "seconds": seconds, "steps_per_s": steps / seconds, "episodes": episodes,
            "cpu_seconds": cpu, "sim_s_per_cpu_s": steps * dt / max(cpu, 1e-9)}


# -----------------------------------------------------------------------------
# the ASEQ learner: training, reward, decisions
# -----------------------------------------------------------------------------

def _aseq():
    """``AgentConfig`` and a ``Learner`` factory that brings the ToM model the config needs."""
    from types import SimpleNamespace

    from agents.aseq_agent import AgentConfig
    from aseq_marl.training import make_learner
    return SimpleNamespace(AgentConfig=AgentConfig, Learner=make_learner)


def _agent_cfg(episodes: int):
    cfg = _aseq().AgentConfig(ablation="C")
    return cfg.replace(qlearning=cfg.qlearning.replace(episodes=episodes))


def bench_train(episodes: int = 200, seed: int = 0) -> Figures:
    """Seconds for ``episodes`` training episodes of the full ASEQ (case C) on one core.

    The ToM model is fitted or loaded beforehand and model selection is off;
    one validation pass (the greedy table on the validation suite, no rewards)
    is timed separately (``validation_pass_s``).
    """
    import torch
    torch.set_num_threads(1)
    from aseq_marl import tom_fit as tom
    from aseq_marl.training import Validator, train
    Learner = _aseq().Learner
    from envs.intersection import IntersectionEnv

    _check_steps(episodes, "episodes")
    cfg = _agent_cfg(episodes)
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(validate_every=0))
    tom.default_model(cfg=cfg.tom)  # fit or load the cached network outside the timing
    res = train(cfg, seed=seed, progress=False)
    steps = sum(c["steps"] for c in res.curve)
    learner = Learner(cfg, IntersectionEnv(scenarios=cfg.suite.scenarios(), config=cfg.env), seed, res.q)
    val = Validator(cfg, learner)
    t0 = time.perf_counter()
    val.evaluate()
    t_val = time.perf_counter() - t0
    return {"episodes": episodes, "seconds": res.seconds, "steps": steps,
            "us_per_step": 1e6 * res.seconds / max(steps, 1),
            "validation_pass_s": t_val, "validation_episodes": cfg.qlearning.validation_scenarios}


def bench_reward(n: int = 2000, seed: int = 0) -> Figures:
    """Microseconds per step of each part of the ASEQ reward (eq15–eq19) on states of random play."""
    from aseq_marl.method.game import solve_game
    from aseq_marl.method.reward import bimatrix
    from envs.intersection import IntersectionEnv

    _check_steps(n, "n")
    cfg = _agent_cfg(1)
    env = IntersectionEnv(config=cfg.env)
    learner = _aseq().Learner(cfg, env, seed)
    rng = np.random.default_rng(seed)
    states, obs_list = [], []
    obs, _ = env.reset(seed=seed)
    while len(states) < n:
        if "target" not in env.agents or "ego" not in env.agents:
            obs, _ = env.reset()
        states.append((env.vehicles["ego"], env.vehicles["target"]))
        obs_list.append(obs["ego"])
        obs, *_ = env.step({a: int(rng.integers(3, 10)) for a in env.agents})
    rw = learner.reward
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
    for e, t in states:
        rw.step(e, t, (3, 6), 0.5)
    t4 = time.perf_counter()

    def per(a, b):
        return 1e6 * (b - a) / n

    return {"steps": n, "bimatrix_us": per(t0, t1), "game_solve_us": per(t1, t2), "tom_update_us": per(t2, t3),
            "reward_total_us": per(t3, t4)}


def bench_decision(n: int = 20000, seed: int = 0) -> Figures:
    """Greedy decision latency: belief update (eq18) + discretisation + argmax, in µs."""
    from envs.intersection import IntersectionEnv

    _check_steps(n, "n")
    cfg = _agent_cfg(1)
    env = IntersectionEnv(config=cfg.env)
    learner = _aseq().Learner(cfg, env, seed)
    obs, _ = env.reset(seed=seed)
    o = obs["ego"]
    learner.belief.reset()
    t0 = time.perf_counter()
    for _ in range(n):
        p = learner.belief.update(o)
        learner.table.greedy(learner.disc.index(o, p))
    dt = time.perf_counter() - t0
    return {"decisions": n, "us_per_decision": 1e6 * dt / n}


# -----------------------------------------------------------------------------
# the method's parts: game (eq15–eq17), ToM (eq18)
# -----------------------------------------------------------------------------

def bench_game(n_games: int = 2000, n: int = 10, seed: int = 0) -> Figures:
    """Time :func:`~aseq_marl.method.game.solve_game` on random ``n x n`` games.

    Payoffs are i.i.d. uniform on ``[-1, 1]`` from ``default_rng(seed)``;
    accelerations are ``linspace(-6, 3, n)`` and the played action is uniform.

    Returns ``us_per_game_pure`` / ``us_per_game_mixed`` (mean µs per game with /
    without a pure equilibrium, NaN if none of that kind), ``frac_no_pure``,
    ``worst_regret`` (largest regret of any returned equilibrium),
    ``n_approximate`` (games that fell back to the approximate solver),
    ``n_games`` and ``n``.
    """
    from aseq_marl.method.game import solve_game

    _check_steps(n_games, "n_games")
    rng = np.random.default_rng(seed)
    accels = np.linspace(-6.0, 3.0, n)
    times: dict[bool, list[float]] = {True: [], False: []}
    worst = 0.0
    n_approx = 0
    for _ in range(n_games):
        A = rng.uniform(-1.0, 1.0, (n, n))
        B = rng.uniform(-1.0, 1.0, (n, n))
        played = (int(rng.integers(n)), int(rng.integers(n)))
        start = time.perf_counter()
        out = solve_game(A, B, played, accels, accels)
        times[out.pure_exists].append(time.perf_counter() - start)
        worst = max(worst, max(e.regret for e in out.equilibria))
        n_approx += any(e.method == "approximate" for e in out.equilibria)

    def mean_us(ts):
        return 1e6 * float(np.mean(ts)) if ts else math.nan

    return {"us_per_game_pure": mean_us(times[True]), "us_per_game_mixed": mean_us(times[False]),
            "frac_no_pure": len(times[False]) / n_games, "worst_regret": worst, "n_approximate": n_approx,
            "n_games": n_games, "n": n}


def bench_tom(n: int = 2000, seed: int = 0, model=None) -> Figures:
    """Per-query times in µs of the ToM belief (eq18): pgmpy variable elimination,
    the numpy posterior table, evidence extraction and one filter update.
    ``model`` defaults to :func:`aseq_marl.tom_fit.default_model`."""
    from aseq_marl.method.tom import BeliefFilter
    from aseq_marl.tom_fit import default_model
    from envs import observation as O

    _check_steps(n, "n")
    model = model or default_model()
    rng = np.random.default_rng(seed)
    evs = [tuple(int(rng.integers(k)) for k in model.shape) for _ in range(n)]
    model.posterior_pgmpy(evs[0])
    n_ve = max(n // 10, 50)
    t = time.perf_counter()
    for e in evs[:n_ve]:
        model.posterior_pgmpy(e)
    ve = (time.perf_counter() - t) / n_ve * 1e6
    t = time.perf_counter()
    for e in evs:
        model.posterior(e)
    tab = (time.perf_counter() - t) / n * 1e6
    obs = O.make(other_speed=13.2, other_accel=0.0, other_to_conflict=30.0, own_to_conflict=25.0,
                 own_time_to_conflict=2.5, other_time_to_conflict=2.3)
    t = time.perf_counter()
    for _ in range(n):
        model.evidence(obs)
    ev_us = (time.perf_counter() - t) / n * 1e6
    filt = BeliefFilter(model)
    t = time.perf_counter()
    for _ in range(n):
        filt.update(obs)
    up = (time.perf_counter() - t) / n * 1e6
    return {"ve_query_us": ve, "table_query_us": tab, "evidence_us": ev_us, "filter_update_us": up}


# -----------------------------------------------------------------------------
# the oracle
# -----------------------------------------------------------------------------

def bench_oracle(scenarios: str = "paper", seed: int = 0, limit: int | None = None) -> Figures:
    """Planning time of :func:`agents.oracle.plan_crossing` per scenario of ``scenarios``
    (reset excluded), against each scenario's scripted target.

    Returns ``scenarios`` (count), ``ms_per_scenario`` (mean), ``ms_max``,
    ``expanded_per_scenario`` (search nodes) and ``crossed`` (scenarios with a
    collision-free crossing)."""
    from agents.oracle import plan_crossing
    from envs.intersection import IntersectionEnv

    env = IntersectionEnv(scenarios=scenarios)
    names = [sc.name for sc in env.scenarios][:limit]
    times, expanded, crossed = [], 0, 0
    for name in names:
        env.reset(seed=seed, options={"scenario": name})
        t0 = time.perf_counter()
        plan = plan_crossing(env)  # against the scenario's own scripted target
        times.append(time.perf_counter() - t0)
        expanded += plan.expanded
        crossed += plan.crossing_time_s is not None
    n = max(len(names), 1)
    return {"scenarios": len(names), "ms_per_scenario": 1e3 * sum(times) / n, "ms_max": 1e3 * max(times, default=0.0),
            "expanded_per_scenario": expanded / n, "crossed": crossed}


# -----------------------------------------------------------------------------
# recording
# -----------------------------------------------------------------------------

class _SyntheticDiagnostics:
    """An ego policy with ASEQ-shaped ``diagnostics`` (Q-values, belief, rewards,
    bimatrix, equilibria), made up from a seeded generator: the logging cost
    of a real ASEQ episode without the agent."""

    def __init__(self, base, acc_ego, acc_target, seed: int = 0, orders: int = 2):
        self.base, self.acc_e, self.acc_t = base, np.asarray(acc_ego, float), np.asarray(acc_target, float)
        self.rng = np.random.default_rng(seed)
        self.orders = orders
        self.diagnostics: dict = {}
        self._t = 0

    def reset(self, seed=None):
        self._t = 0
        if hasattr(self.base, "reset"):
            self.base.reset(seed)

    def act(self, obs):
        self._action = int(self.base.act(obs))
        return self._action

    def after_step(self, actions, obs, rewards, infos):
        rng, n, m = self.rng, len(self.acc_e), len(self.acc_t)
        self._t += 1
        p = 1.0 / (1.0 + math.exp(-(self._t - 15) / 4.0))
        eq = np.stack([rng.choice(self.acc_e, size=2), rng.choice(self.acc_t, size=2)], axis=1)
        played = np.array([self.acc_e[self._action], float(infos.get("target", {}).get("accel", 0.0))])
        self.diagnostics = {
            "q_values": rng.normal(size=n), "p_malicious": p,
            "beliefs": np.clip(p + rng.normal(scale=0.05, size=self.orders), 0, 1),
            "R_ToM": rng.random(), "R_Game": rng.random(), "R": rng.random(),
            "game_distance": float(np.abs(eq[0] - played).sum()),
            "payoff_ego": rng.normal(size=(n, m)), "payoff_target": rng.normal(size=(n, m)),
            "equilibria": eq, "nearest": eq[0], "played": played,
            "decision": f"a = {self.acc_e[self._action]:+g} m/s^2"}


def _slice_log(log, steps: int):
    from dataclasses import replace
    k = steps + 1
    return replace(log, time_s=log.time_s[:k],
                   vehicles={a: {c: v[:k] for c, v in cols.items()} for a, cols in log.vehicles.items()},
                   actions={a: v[:steps] for a, v in log.actions.items()},
                   extras={key: col[:steps] for key, col in log.extras.items()},
                   collided=log.collided and steps == log.steps, truncated=log.truncated and steps == log.steps)


def _per_call_log(log, path: Path, series: int = 10) -> None:
    """The slow way, for comparison: ``series`` ``rr.log`` Scalars calls a step."""
    import uuid

    import rerun as rr

    from aseq_marl.recording.scene import SIM_TIME, STEP
    from envs.world import AGENTS
    rec = rr.RecordingStream("aseq_marl_bench", recording_id=uuid.uuid4())
    rec.save(path)
    cols = [(a, c) for a in AGENTS for c in ("speed", "accel", "TTC", "U", "reward")][:series]
    try:
        for k in range(1, log.steps + 1):
            rec.set_time(STEP, sequence=k)
            rec.set_time(SIM_TIME, duration=float(log.time_s[k]))
            for a, c in cols:
                rec.log(f"plots/{c}/{a}", rr.Scalars(float(log.vehicles[a][c][k])))
    finally:
        rec.disconnect()


def _timed_recording(env, ego, seed: int, scenario: str, path: Path, **record_kw):
    """One episode of ``ego`` on ``scenario``, then its recording at ``path``:
    ``(log, file, (episode CPU s, episode wall s, recording CPU s, recording wall s))``."""
    from aseq_marl.episode import run_episode
    from aseq_marl.recording import record_episode
    c0, t0 = time.process_time(), time.perf_counter()
    log = run_episode(env, {"ego": ego}, seed=seed, scenario=scenario)
    c1, t1 = time.process_time(), time.perf_counter()
    out = record_episode(log, env.world, path, **record_kw)
    c2, t2 = time.process_time(), time.perf_counter()
    return log, out, (c1 - c0, t1 - t0, c2 - c1, t2 - t1)


def bench_recording(steps: int = 2000, seed: int = 0, scenario: str = "case_a",
                    directory: str | os.PathLike | None = None) -> Figures:
    """Cost of recording: logging time per step, its share of the episode's compute, and file size.

    Runs episodes of ``scenario`` (a yielding scripted ego wrapped in
    synthetic ASEQ-shaped diagnostics, so every entity is written) until
    ``steps`` env steps are done; times :func:`aseq_marl.episode.run_episode`
    (the compute) and :func:`aseq_marl.recording.record_episode` (the
    logging) separately. Each episode is recorded twice: as ``aseq eval --record``
    writes a folder of episodes (``blueprint="shared"``: one ``.rbl`` per layout beside the
    files, written by the first timed file, so its cost is in the figures), and as a
    single file that opens with its own layout (``blueprint="embedded"``, the default
    of :func:`~aseq_marl.recording.record_episode`).

    Returns
    -------
    dict with ``steps``, ``episodes``, ``steps_per_episode``,
    ``episode_us_per_step`` (compute), ``logging_us_per_step`` (everything
    ``record_episode`` does, per-file work included), ``logging_fraction``
    (logging / compute; the goal of issue #12 is at most 1), ``logging_cpu_fraction``
    (the same in CPU time of the process, rerun's writer threads included: steadier
    than wall time on a loaded machine); the same three for the embedded blueprint
    (``embedded_logging_us_per_step``, ``embedded_logging_fraction``,
    ``embedded_logging_cpu_fraction``);
    ``logging_marginal_us_per_step`` and ``marginal_bytes_per_100_steps``
    (what one more step costs: an episode against its first step alone),
    ``fixed_ms_per_file`` and ``fixed_bytes_per_file`` (a one-step episode:
    geometry, chunk headers, footer), ``bytes_per_100_steps``
    (file size over steps), and ``per_call_us_per_step``: 10 ``rr.log``
    calls a step, for comparison; ``chunks_per_file`` (of the warm-up episode's file: rerun's
    cost is mostly per chunk) and ``blueprint_chunks_per_file`` (of its embedded blueprint).
    """
    import tempfile

    from agents.scripted import make_ego_policy
    from aseq_marl.episode import run_episode
    from aseq_marl.recording import record_episode
    from envs import intersection_v0

    _check_steps(steps)
    env = intersection_v0.parallel_env()
    acc_e, acc_t = env.accelerations("ego"), env.accelerations("target")
    ego = _SyntheticDiagnostics(make_ego_policy("yielding", acc_e), acc_e, acc_t, seed=seed)
    total = episodes = 0
    t_episode = t_record = c_episode = c_record = t_embedded = c_embedded = 0.0
    size = 0
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        tmp = Path(tmp)
        (tmp / "warm").mkdir()
        (tmp / "shared").mkdir()
        (tmp / "embedded").mkdir()
        # the first recording of a process imports rerun's blueprint machinery (~0.5 s): not a per-step cost
        warm = run_episode(env, {"ego": ego}, seed=seed, scenario=scenario)
        record_episode(warm, env.world, tmp / "warm" / "warm_up.rrd", blueprint="shared")
        embedded_warm = record_episode(warm, env.world, tmp / "warm" / "warm_up_embedded.rrd")
        while total < steps:
            log, out, (c_ep, t_ep, c_rec, t_rec) = _timed_recording(
                env, ego, seed + episodes, scenario, tmp / "shared" / f"ep{episodes}.rrd", blueprint="shared")
            c0, t0 = time.process_time(), time.perf_counter()
            record_episode(log, env.world, tmp / "embedded" / f"ep{episodes}.rrd")
            c_embedded += time.process_time() - c0
            t_embedded += time.perf_counter() - t0
            t_episode += t_ep
            t_record += t_rec
            c_episode += c_ep
            c_record += c_rec
            size += out.stat().st_size
            total += log.steps
            episodes += 1
        # marginal cost and size of a step: the warm-up episode against its first step alone
        one = _slice_log(warm, 1)
        reps = 5
        t_full = t_one = 0.0
        for _ in range(reps):
            t0 = time.perf_counter()
            full_file = record_episode(warm, env.world, tmp / "warm" / "full.rrd", blueprint="shared")
            t1 = time.perf_counter()
            one_file = record_episode(one, env.world, tmp / "warm" / "one_step.rrd", blueprint="shared")
            t2 = time.perf_counter()
            t_full += (t1 - t0) / reps
            t_one += (t2 - t1) / reps
        marginal_bytes = (full_file.stat().st_size - one_file.stat().st_size) / max(warm.steps - 1, 1)
        fixed_bytes = one_file.stat().st_size
        t3 = time.perf_counter()
        _per_call_log(warm, tmp / "per_call.rrd")
        t_per_call = time.perf_counter() - t3
        chunks, _ = _chunk_counts(full_file)
        _, blueprint_chunks = _chunk_counts(embedded_warm)
    env.close()
    return {"steps": total, "episodes": episodes, "steps_per_episode": total / episodes,
            "episode_us_per_step": 1e6 * t_episode / total,
            "logging_us_per_step": 1e6 * t_record / total,
            "logging_fraction": t_record / t_episode,
            "logging_cpu_fraction": c_record / max(c_episode, 1e-12),
            "embedded_logging_us_per_step": 1e6 * t_embedded / total,
            "embedded_logging_fraction": t_embedded / t_episode,
            "embedded_logging_cpu_fraction": c_embedded / max(c_episode, 1e-12),
            "logging_marginal_us_per_step": 1e6 * (t_full - t_one) / max(warm.steps - 1, 1),
            "fixed_ms_per_file": 1e3 * t_one,
            "bytes_per_100_steps": 100.0 * size / total,
            "marginal_bytes_per_100_steps": 100.0 * marginal_bytes,
            "fixed_bytes_per_file": fixed_bytes,
            "per_call_us_per_step": 1e6 * t_per_call / warm.steps,
            "chunks_per_file": chunks, "blueprint_chunks_per_file": blueprint_chunks}


def bench_recording_aseq(episodes: int = 20, train_episodes: int = 300, seed: int = 0,
                         directory: str | os.PathLike | None = None) -> Figures:
    """Cost of recording what ``aseq eval --record`` records: ASEQ episodes.

    :func:`bench_recording` measures the logging against a scripted ego's episode (the
    cheapest episode there is); here the episode is the full ASEQ ego's (case C config, a
    table trained for ``train_episodes`` episodes, greedy, with the diagnostics
    :class:`agents.aseq_agent.ASEQPolicy` computes for every step: belief, Q-values, the
    step's bimatrix game and its equilibria) on ``episodes`` seeded random malicious
    scenarios, each recorded as ``aseq eval --record`` does
    (:func:`aseq_marl.recording.record_episode` with the action grids and the shared
    blueprint, the first timed file writing it). Returns
    ``episode_us_per_step``, ``logging_us_per_step``, ``logging_cpu_fraction`` (CPU time of
    the process, logging / episode) and ``logging_fraction`` (wall)."""
    import tempfile

    import torch
    torch.set_num_threads(1)
    from agents.aseq_agent import ASEQPolicy
    from aseq_marl import tom_fit as tom
    from aseq_marl.training import train
    from envs.intersection import IntersectionEnv
    from envs.scenarios import random_suite

    _check_steps(episodes, "episodes")
    cfg = _agent_cfg(train_episodes)
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(validate_every=0))
    res = train(cfg, seed=seed, progress=False)
    suite = random_suite(episodes + 1, seed + 101)
    env = IntersectionEnv(scenarios=suite, config=cfg.env)
    pol = ASEQPolicy(cfg, res.q, env, tom_model=tom.default_model(cfg=cfg.tom))
    acc = {a: env.accelerations(a) for a in ("ego", "target")}
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        tmp = Path(tmp)
        (tmp / "warm").mkdir()
        (tmp / "eval").mkdir()
        _timed_recording(env, pol, seed, suite[0].name, tmp / "warm" / "warm_up.rrd", accelerations=acc,
                         blueprint="shared")  # rerun's imports
        runs = [_timed_recording(env, pol, seed + k, sc.name, tmp / "eval" / f"ep{k}.rrd", accelerations=acc,
                                 blueprint="shared")
                for k, sc in enumerate(suite[1:])]
    env.close()
    total = sum(log.steps for log, _, _ in runs)
    c_ep, t_ep, c_rec, t_rec = (sum(t[i] for _, _, t in runs) for i in range(4))
    return {"episodes": episodes, "steps": total, "steps_per_episode": total / episodes,
            "episode_us_per_step": 1e6 * t_ep / total, "logging_us_per_step": 1e6 * t_rec / total,
            "logging_fraction": t_rec / max(t_ep, 1e-12), "logging_cpu_fraction": c_rec / max(c_ep, 1e-12)}


def _chunk_counts(path: Path) -> tuple[int, int]:
    """Chunks of a recording's data and of its blueprint (rerun's cost is mostly per chunk)."""
    import rerun as rr

    reader = rr.chunk.RrdReader(str(path))
    data = sum(1 for _ in reader.stream())
    blueprint = sum(sum(1 for _ in reader.stream(store=b)) for b in reader.blueprints())
    return data, blueprint


# -----------------------------------------------------------------------------
# highway-env side by side (optional extra "bench")
# -----------------------------------------------------------------------------

HIGHWAY_POLICY_HZ = 10
"""highway-env decision frequency (Hz) in the comparison: our decision interval, dt = 0.1 s."""
HIGHWAY_SIMULATION_HZ = 10
"""highway-env simulation frequency (Hz): one simulation step per decision, as our env integrates
one kinematic step per decision (its swept collision test has no highway-env counterpart)."""


def highway_config() -> dict:
    """highway-env ``intersection-v0`` configured as close to our world as it allows:
    two vehicles (the ego and highway-env's one "challenger", no other traffic:
    ``initial_vehicle_count=0``, ``spawn_probability=0``), decisions every 0.1 s,
    longitudinal actions only (its default for this env), no rendering."""
    return {"initial_vehicle_count": 0, "spawn_probability": 0.0, "controlled_vehicles": 1,
            "policy_frequency": HIGHWAY_POLICY_HZ, "simulation_frequency": HIGHWAY_SIMULATION_HZ,
            "offscreen_rendering": True, "real_time_rendering": False, "duration": 13}


def highway_env_version() -> str | None:
    """The installed highway-env version, or None when the extra ``bench`` is not installed."""
    try:
        from importlib.metadata import PackageNotFoundError, version
        return version("highway-env")
    except PackageNotFoundError:
        return None


def bench_highway_steps(steps: int = 2000, seed: int = 0, config: dict | None = None) -> Figures:
    """highway-env ``intersection-v0`` alone: env steps/s and simulated seconds per CPU-second,
    seeded random actions, resets included. Raises ImportError without highway-env."""
    import gymnasium as gym
    import highway_env  # noqa: F401 - registers the envs

    _check_steps(steps)
    cfg = highway_config() if config is None else dict(config)
    env = gym.make("intersection-v0", config=cfg, render_mode=None)
    uw = env.unwrapped
    sim_dt = 1.0 / float(uw.config["policy_frequency"])
    n_vehicles = []
    rng = np.random.default_rng(seed)
    acts = rng.integers(env.action_space.n, size=steps).tolist()
    env.reset(seed=seed)
    n_vehicles.append(len(uw.road.vehicles))
    episodes = 1
    c0 = time.process_time()
    t0 = time.perf_counter()
    alive = 0
    for i in range(steps):
        alive += len(uw.road.vehicles)
        _, _, term, trunc, _ = env.step(acts[i])
        if term or trunc:
            env.reset()
            episodes += 1
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    env.close()
    return {"steps": steps, "steps_per_s": steps / seconds, "cpu_seconds": cpu, "episodes": episodes,
            "sim_s_per_step": sim_dt, "sim_s_per_cpu_s": steps * sim_dt / max(cpu, 1e-9),
            "vehicles": n_vehicles[0], "vehicles_mean": alive / steps}


def bench_highway_env(steps: int = 2000, our_steps: int = 50_000, seed: int = 0) -> Figures:
    """Ours against highway-env's ``intersection-v0`` (:func:`highway_config`) in the same run.

    ``ratio`` = our simulated seconds per CPU-second / highway-env's (issue
    #12's goal: at least 100), highway-env deciding every 0.1 s like ours;
    ``ratio_at_highway_default_hz`` is the same against highway-env's default
    frequencies (1 Hz decisions, 15 simulation steps each), which observe less
    often per simulated second. Without highway-env installed the figures say
    so (``installed: False``, ``ratio: None``) instead of failing.
    """
    version = highway_env_version()
    if version is None:
        return {"installed": False, "ratio": None,
                "note": "highway-env is not installed: pip install -e '.[bench]'"}
    ours = bench_env(our_steps, seed)
    theirs = bench_highway_steps(steps, seed)
    # highway-env's own frequencies (1 Hz decisions, 15 simulation steps each): fewer observations
    # per simulated second, so a lower ratio; reported beside the matched one
    default = bench_highway_steps(max(steps // 10, 1), seed, {**highway_config(), "policy_frequency": 1,
                                                              "simulation_frequency": 15})
    return {"installed": True, "version": version, "ratio": ours["sim_s_per_cpu_s"] / theirs["sim_s_per_cpu_s"],
            "ratio_at_highway_default_hz": ours["sim_s_per_cpu_s"] / default["sim_s_per_cpu_s"],
            "ours_sim_s_per_cpu_s": ours["sim_s_per_cpu_s"], "highway_sim_s_per_cpu_s": theirs["sim_s_per_cpu_s"],
            "ours_steps_per_s": ours["steps_per_s"], "highway_steps_per_s": theirs["steps_per_s"],
            "highway_vehicles": theirs["vehicles"], "highway_policy_hz": HIGHWAY_POLICY_HZ,
            "highway_simulation_hz": HIGHWAY_SIMULATION_HZ,
            "highway_default_hz_sim_s_per_cpu_s": default["sim_s_per_cpu_s"]}


# -----------------------------------------------------------------------------
# the batched path: kernel, training and reward beside their sequential figures
# -----------------------------------------------------------------------------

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


# -----------------------------------------------------------------------------
# the oracle's two methods, side by side
# -----------------------------------------------------------------------------

def bench_oracle_methods(n: int = 50, seed: int = 7, beam: int | None = None, suite_repeats: int = 3,
                         malicious_n: int = 200, malicious_beam_sample: int = 10) -> Figures:
    """CPU seconds per scenario of the oracle's three searches on the same scenarios: the
    suite search (:func:`agents.oracle_suite.plan_suite`, all scenarios of a group at once),
    :func:`agents.oracle.plan_crossing` with ``method="dp"`` (vectorised, per scenario) and
    ``"beam"`` (node by node, the original), on the paper cases and ``n`` seeded random
    scenarios of every scripted behaviour; with the speed-ups against ``beam`` and how many
    plans (and crossing times) agree.

    dp and beam are interleaved on each scenario so both see the same load; the suite search
    is timed per group (and over all) as the median of ``suite_repeats`` runs after a warm-up.
    Then the same on ``malicious_n`` random malicious scenarios (``big_malicious_*`` figures),
    where beam is timed on the first ``malicious_beam_sample`` of them only (it takes about a
    second each): its figure is that sample's mean, and the speed-ups there divide it by the
    suite's and dp's means over all ``malicious_n``."""
    from agents.oracle import DEFAULT_BEAM, plan_crossing
    from agents.oracle_suite import plan_suite
    from agents.scripted import BEHAVIORS
    from envs.intersection import IntersectionEnv
    from envs.scenarios import load_scenarios, random_suite
    beam = DEFAULT_BEAM if beam is None else beam

    def suite_time(env, scs):
        plan_suite(env, scs, beam=beam)  # warm-up
        times = []
        for _ in range(suite_repeats):
            t0 = time.process_time()
            plans = plan_suite(env, scs, beam=beam)
            times.append(time.process_time() - t0)
        return statistics.median(times) / len(scs), plans

    suite = load_scenarios("paper") + random_suite(n, seed, behaviors={b: 1.0 for b in BEHAVIORS}, prefix="mix")
    env = IntersectionEnv(scenarios=suite)
    rows = []
    for sc in suite:
        env.reset(options={"scenario": sc.name})
        row = {"group": "paper" if not sc.name.startswith("mix") else sc.target.behavior}
        for method in ("dp", "beam"):
            t0 = time.process_time()
            plan = plan_crossing(env, beam=beam, method=method)
            row[method] = (time.process_time() - t0, plan.crossing_time_s, plan.actions)
        rows.append(row)
    out: Figures = {"scenarios": len(rows)}
    for group in ("paper", *BEHAVIORS, "all"):
        pick = [i for i, r in enumerate(rows) if group in ("all", r["group"])]
        if not pick:
            continue
        sel = [rows[i] for i in pick]
        per_suite, plans = suite_time(env, [suite[i] for i in pick])
        dp, bm = (sum(r[k][0] for r in sel) / len(sel) for k in ("dp", "beam"))
        out[f"{group}_suite_s_per_scenario"] = per_suite
        out[f"{group}_dp_s_per_scenario"] = dp
        out[f"{group}_beam_s_per_scenario"] = bm
        out[f"{group}_suite_speedup"] = bm / max(per_suite, 1e-12)
        out[f"{group}_speedup"] = bm / max(dp, 1e-12)
        out[f"{group}_same_plan"] = sum(r["dp"][2] == r["beam"][2] for r in sel)
        out[f"{group}_same_crossing"] = sum(r["dp"][1] == r["beam"][1] for r in sel)
        out[f"{group}_suite_same_plan"] = sum(p.actions == r["dp"][2] and p.crossing_time_s == r["dp"][1]
                                              for p, r in zip(plans, sel))
    if malicious_n:
        mal = random_suite(malicious_n, seed + 1, prefix="mal")
        env = IntersectionEnv(scenarios=mal)
        per_suite, plans = suite_time(env, mal)
        dp_plans, t_dp = [], 0.0
        for sc in mal:
            env.reset(options={"scenario": sc.name})
            t0 = time.process_time()
            dp_plans.append(plan_crossing(env, beam=beam))
            t_dp += time.process_time() - t0
        t_bm, same_bm = 0.0, 0
        sample = mal[:max(1, min(malicious_beam_sample, malicious_n))]
        for sc, p in zip(sample, dp_plans):
            env.reset(options={"scenario": sc.name})
            t0 = time.process_time()
            ref = plan_crossing(env, beam=beam, method="beam")
            t_bm += time.process_time() - t0
            same_bm += ref.actions == p.actions and ref.crossing_time_s == p.crossing_time_s
        dp, bm = t_dp / malicious_n, t_bm / len(sample)
        out.update({"big_malicious_scenarios": malicious_n, "big_malicious_beam_sampled": len(sample),
                    "big_malicious_suite_s_per_scenario": per_suite, "big_malicious_dp_s_per_scenario": dp,
                    "big_malicious_beam_s_per_scenario": bm, "big_malicious_suite_speedup": bm / max(per_suite, 1e-12),
                    "big_malicious_speedup": bm / max(dp, 1e-12), "big_malicious_suite_vs_dp": dp / max(per_suite, 1e-12),
                    "big_malicious_suite_same_plan": sum(a.actions == b.actions and a.crossing_time_s == b.crossing_time_s
                                                     for a, b in zip(plans, dp_plans)),
                    "big_malicious_sample_same_plan": same_bm})
    return out


# -----------------------------------------------------------------------------
# the world core with any number of vehicles: scaling, throughput, the env beside highway-env
# -----------------------------------------------------------------------------

TRAFFIC_VEHICLES = (2, 4, 8, 16)
"""vehicles per episode (an ego, a malicious target, the rest lawful traffic) of :func:`bench_core_scaling`"""
TRAFFIC_BATCH = 256
"""episodes stepped at once by :func:`bench_core_scaling` and :func:`bench_traffic_batched`"""
_TRAFFIC_ENVS: dict[str, Any] = {}


def _traffic_env(spec: str):
    """The :class:`envs.traffic.TrafficEnv` of suite ``spec`` (``traffic:N:SEED:K``), built once per
    process (building checks every scenario; it is not what is timed)."""
    if spec not in _TRAFFIC_ENVS:
        from envs.scenarios import load_scenarios
        from envs.traffic import TrafficEnv
        _TRAFFIC_ENVS[spec] = TrafficEnv(load_scenarios(spec))
    return _TRAFFIC_ENVS[spec]


def _time_traffic_kernel(vehicles: int, batch_size: int, steps: int, scenarios: int, seed: int) -> Figures:
    """:class:`envs.batched.BatchedTraffic` with ``batch_size`` episodes of ``vehicles`` vehicles
    (suite ``traffic:scenarios:seed:vehicles``) for ``steps`` calls of ``step``, every agent holding
    0 m/s^2, a slot whose agents are all done reset at once on a random scenario (continuous
    collection, resets timed). CPU time of the process."""
    from envs.batched import BatchedTraffic

    env = _traffic_env(f"traffic:{scenarios}:{seed}:{vehicles}")
    B, n_sc = batch_size, len(env.scenarios)
    kern = BatchedTraffic(env, B)
    rng = np.random.default_rng(seed)
    hold = np.array([env.accelerations(a).index(0.0) for a in env.possible_agents], dtype=np.int64)
    actions = np.repeat(hold[:, None], B, axis=1)
    picks = rng.integers(0, n_sc, B * (steps + 1)).tolist()
    kern.reset(np.arange(B), np.array(picks[:B]))
    used = B
    rows = np.arange(B)[:, None]
    live = episodes = 0
    c0 = time.process_time()
    for _ in range(steps):
        live += int(np.count_nonzero(kern.alive))
        kern.step(actions)
        done = np.flatnonzero(~kern.alive[rows, kern.slot].any(axis=1))
        if done.size:
            kern.reset(done, np.array(picks[used:used + done.size]))
            used += done.size
            episodes += done.size
    cpu = time.process_time() - c0
    slots = steps * B * kern.N
    return {"vehicles": kern.N, "agents": len(env.possible_agents), "batch_size": B, "steps": steps,
            "cpu_seconds": cpu, "ms_per_step": 1e3 * cpu / steps, "us_per_vehicle_step": 1e6 * cpu / slots,
            "us_per_live_vehicle_step": 1e6 * cpu / max(live, 1), "live_vehicles_per_step": live / steps / B,
            "vehicle_steps_per_s": slots / max(cpu, 1e-9), "live_vehicle_steps_per_s": live / max(cpu, 1e-9),
            "episode_steps_per_s": steps * B / max(cpu, 1e-9), "episodes_finished": episodes}


def bench_core_scaling(vehicles=TRAFFIC_VEHICLES, batch_size: int = TRAFFIC_BATCH, steps: int = 200,
                       scenarios: int = 64, seed: int = 0) -> Figures:
    """The world core's cost per vehicle-step against the number of vehicles.

    For each ``N`` of ``vehicles``, :class:`envs.batched.BatchedTraffic` steps ``batch_size``
    episodes of suite ``traffic:scenarios:seed:N`` (an ego, a malicious target, ``N - 2`` lawful
    traffic vehicles) ``steps`` times, the agents holding 0 m/s^2 and finished slots reset
    (:func:`_time_traffic_kernel`). Per ``N``: ``N{N}_us_per_vehicle_step`` (CPU time per step over
    the ``B * N`` vehicle slots), ``N{N}_us_per_live_vehicle_step`` (over the vehicles still in the
    world), ``N{N}_ms_per_step``, ``N{N}_live_vehicles_per_step`` (mean per episode) and
    ``N{N}_ratio_to_N{first}`` (µs per vehicle-step against the first ``N``'s; goal: within 2x
    at 8 and 16 vehicles), ``N{N}_live_ratio_to_N{first}`` (the same per live vehicle)."""
    _check_steps(steps)
    vehicles = tuple(int(n) for n in vehicles)
    if not vehicles:
        raise ValueError("vehicles must name at least one vehicle count")
    out: Figures = {"batch_size": batch_size, "steps": steps, "vehicle_counts": ",".join(map(str, vehicles))}
    first = None
    for n in vehicles:
        r = _time_traffic_kernel(n, batch_size, steps, scenarios, seed)
        first = first or r
        p = f"N{n}_"
        out[p + "vehicles"] = r["vehicles"]
        for key in ("us_per_vehicle_step", "us_per_live_vehicle_step", "ms_per_step", "live_vehicles_per_step"):
            out[p + key] = r[key]
        out[f"{p}ratio_to_N{vehicles[0]}"] = r["us_per_vehicle_step"] / first["us_per_vehicle_step"]
        out[f"{p}live_ratio_to_N{vehicles[0]}"] = r["us_per_live_vehicle_step"] / first["us_per_live_vehicle_step"]
    return out


def bench_traffic_batched(vehicles: int = 8, batch_size: int = TRAFFIC_BATCH, steps: int = 300, scenarios: int = 64,
                          seed: int = 0) -> Figures:
    """Throughput of the batched kernel: vehicle-steps per CPU-second on one core.

    :class:`envs.batched.BatchedTraffic` at ``batch_size`` episodes of ``vehicles`` vehicles, as
    :func:`bench_core_scaling` steps it. ``vehicle_steps_per_s`` counts the ``B * N`` vehicle
    slots of each step (goal: at least 1 M at B = 256, N = 8), ``live_vehicle_steps_per_s`` the
    vehicles still in the world, ``episode_steps_per_s`` the ``B`` episodes."""
    _check_steps(steps)
    return _time_traffic_kernel(vehicles, batch_size, steps, scenarios, seed)


def bench_traffic_env(steps: int = 3000, vehicles: int = 8, scenarios: int = 32, seed: int = 0) -> Figures:
    """``traffic_v0`` through the parallel API: one env of ``vehicles`` vehicles (suite
    ``traffic:scenarios:seed:vehicles``), seeded random actions drawn up front, resets included,
    as :func:`bench_env` steps the two-vehicle env. Returns ``steps``, ``steps_per_s``,
    ``cpu_seconds``, ``episodes``, ``sim_s_per_cpu_s`` (``steps * dt`` per CPU-second),
    ``vehicles`` (per episode) and ``vehicles_mean`` (still in the world, mean over the steps)."""
    _check_steps(steps)
    env = _traffic_env(f"traffic:{scenarios}:{seed}:{vehicles}")
    dt = float(env.config.world.dt_s)
    agents = tuple(env.possible_agents)
    rng = np.random.default_rng(seed)
    cols = {a: rng.integers(env.action_space(a).n, size=steps).tolist() for a in agents}
    env.reset(seed=seed)
    n_vehicles = len(env.vehicles)
    episodes, alive = 1, 0
    c0 = time.process_time()
    t0 = time.perf_counter()
    for i in range(steps):
        if not env.agents:
            env.reset()
            episodes += 1
        alive += int(np.count_nonzero(env.alive))
        env.step({a: cols[a][i] for a in env.agents})
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {"steps": steps, "steps_per_s": steps / seconds, "cpu_seconds": cpu, "episodes": episodes,
            "sim_s_per_cpu_s": steps * dt / max(cpu, 1e-9), "vehicles": n_vehicles, "vehicles_mean": alive / steps}


def highway_traffic_config() -> dict:
    """highway-env ``intersection-v0`` at its default traffic (its own ``initial_vehicle_count``,
    ``spawn_probability`` and ``duration``), deciding and simulating at our rate (every 0.1 s:
    :data:`HIGHWAY_POLICY_HZ`, :data:`HIGHWAY_SIMULATION_HZ`), no rendering."""
    return {"controlled_vehicles": 1, "policy_frequency": HIGHWAY_POLICY_HZ, "simulation_frequency": HIGHWAY_SIMULATION_HZ,
            "offscreen_rendering": True, "real_time_rendering": False}


def bench_traffic_highway(steps: int = 300, our_steps: int = 3000, vehicles: int = 8, seed: int = 0) -> Figures:
    """``traffic_v0`` with ``vehicles`` vehicles (:func:`bench_traffic_env`) against highway-env's
    ``intersection-v0`` at its default traffic (:func:`highway_traffic_config`) in the same run, both
    deciding every 0.1 s. ``ratio`` = our simulated seconds per CPU-second / highway-env's (goal:
    at least 100). ``ours_vehicles`` / ``highway_vehicles``: vehicles at the start of an episode
    (highway-env's: its road's vehicles after the first reset), ``*_vehicles_mean`` the mean over the
    steps (vehicles leave ours when they clear the junction; highway-env spawns and removes its
    own). Without highway-env, ``installed: False`` and ``ratio: None``."""
    version = highway_env_version()
    ours = bench_traffic_env(our_steps, vehicles, seed=seed)
    head = {"ours_sim_s_per_cpu_s": ours["sim_s_per_cpu_s"], "ours_steps_per_s": ours["steps_per_s"],
            "ours_vehicles": ours["vehicles"], "ours_vehicles_mean": ours["vehicles_mean"]}
    if version is None:
        return {"installed": False, "ratio": None, **head,
                "note": "highway-env is not installed: pip install -e '.[bench]'"}
    theirs = bench_highway_steps(steps, seed, highway_traffic_config())
    return {"installed": True, "version": version, "ratio": ours["sim_s_per_cpu_s"] / theirs["sim_s_per_cpu_s"], **head,
            "highway_sim_s_per_cpu_s": theirs["sim_s_per_cpu_s"], "highway_steps_per_s": theirs["steps_per_s"],
            "highway_vehicles": theirs["vehicles"], "highway_vehicles_mean": theirs["vehicles_mean"],
            "policy_hz": HIGHWAY_POLICY_HZ, "highway_simulation_hz": HIGHWAY_SIMULATION_HZ}


def bench_baselines(**kw) -> Figures:
    """The torchrl baselines: collection frames/s (the ego env, wrapped, and the batched env through a
    collector for several B, in the same run) and training frames/s per algorithm and backend."""
    from agents.baselines.common import benchmark
    out = benchmark(**kw)
    return {k: v for k, v in _flatten(out).items()}


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# -----------------------------------------------------------------------------
# the registry and the runner
# -----------------------------------------------------------------------------

BENCHMARKS: dict[str, Callable[..., Figures]] = {
    "env": bench_env,
    "train": bench_train,
    "reward": bench_reward,
    "game": bench_game,
    "tom": bench_tom,
    "decision": bench_decision,
    "oracle": bench_oracle,
    "recording": bench_recording,
    "recording_aseq": bench_recording_aseq,
    "highway_env": bench_highway_env,
    "env_batched": bench_env_batched,
    "train_batched": bench_train_batched,
    "reward_batched": bench_reward_batched,
    "oracle_methods": bench_oracle_methods,
    "baselines": bench_baselines,
    "core_scaling": bench_core_scaling,
    "traffic_batched": bench_traffic_batched,
    "traffic_highway": bench_traffic_highway,
}
"""Benchmark name -> function returning a dict of figures for one repetition.
Plug-in hooks, one line each (the functions live with their code):
``register(name, fn)`` for a benchmark that lives with its own code."""

QUICK: dict[str, dict] = {
    "env": {"steps": 3000}, "train": {"episodes": 5}, "reward": {"n": 100}, "game": {"n_games": 100},
    "tom": {"n": 200}, "decision": {"n": 500}, "oracle": {"limit": 2}, "recording": {"steps": 100},
    "recording_aseq": {"episodes": 2, "train_episodes": 5},
    "highway_env": {"steps": 50, "our_steps": 2000},
    "env_batched": {"batch_sizes": (1, 8), "seconds": 0.2}, "train_batched": {"episodes": 4, "batch_sizes": (1, 2)},
    "reward_batched": {"n": 64, "batch_sizes": (8,)},
    "oracle_methods": {"n": 2, "beam": 200, "suite_repeats": 1, "malicious_n": 3, "malicious_beam_sample": 1},
    "baselines": {"seconds": 0.2, "batch_sizes": (16,), "train_frames": 2000},
    "core_scaling": {"steps": 5, "scenarios": 8}, "traffic_batched": {"steps": 5, "scenarios": 8},
    "traffic_highway": {"steps": 20, "our_steps": 200},
}
"""Small sizes for ``aseq bench --quick`` (checks that every benchmark runs; figures are noisy)."""

DEFAULT_REPEATS = 5
"""Timed repetitions of each benchmark; the median of each figure is reported."""
REPEATS: dict[str, int] = {"train": 3, "recording": 3, "recording_aseq": 3, "highway_env": 3, "env_batched": 3, "train_batched": 3,
                           "reward_batched": 3, "oracle_methods": 1, "baselines": 1,
                           "core_scaling": 3, "traffic_batched": 3, "traffic_highway": 3}
"""Fewer repetitions for the long ones (seconds each)."""


def register(name: str, fn: Callable[..., Figures], *, quick: dict | None = None, repeats: int | None = None) -> None:
    """Add a benchmark (the hook for other modules); a name may not be taken twice."""
    if not name or not isinstance(name, str) or name in BENCHMARKS:
        raise ValueError(f"benchmark name {name!r} is empty or already registered")
    if not callable(fn):
        raise ValueError(f"benchmark {name!r}: {fn!r} is not callable")
    BENCHMARKS[name] = fn
    if quick is not None:
        QUICK[name] = dict(quick)
    if repeats is not None:
        REPEATS[name] = int(repeats)


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def median_figures(runs: list[Figures]) -> Figures:
    """The median of every numeric figure over ``runs``; other values from the first run.
    Non-finite values are left out of the median (a NaN figure stays NaN only if all are)."""
    if not runs:
        raise ValueError("median_figures needs at least one run")
    out: Figures = {}
    for key, first in runs[0].items():
        vals = [r.get(key) for r in runs]
        if all(_is_number(v) for v in vals):
            finite = [float(v) for v in vals if math.isfinite(float(v))]
            out[key] = statistics.median(finite) if finite else math.nan
            if all(isinstance(v, (int, np.integer)) for v in vals) and float(out[key]).is_integer():
                out[key] = int(out[key])
        else:
            out[key] = first
    return out


def run_benchmark(name: str, *, repeats: int | None = None, warmup: int = 1, memory: bool = True,
                  quick: bool = False, **kwargs) -> Figures:
    """Run one benchmark of :data:`BENCHMARKS`: ``warmup`` untimed runs, the last of them
    under :mod:`tracemalloc` (``peak_memory_mib``: peak of the Python heap, numpy arrays
    included, native libraries' own allocations not; with ``warmup = 0`` an extra untimed
    run), then ``repeats`` runs whose figures are reduced to their medians (``repeats`` is
    added to the figures). Tracing slows Python-heavy code several times over (the
    node-by-node oracle most), so the traced run is never a timed one and is not added to one."""
    if name not in BENCHMARKS:
        raise ValueError(f"unknown benchmark {name!r}; choose from {', '.join(BENCHMARKS)}")
    repeats = REPEATS.get(name, DEFAULT_REPEATS) if repeats is None else repeats
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
        raise ValueError(f"warmup must be a non-negative integer, got {warmup!r}")
    fn = BENCHMARKS[name]
    args = {**(QUICK.get(name, {}) if quick else {}), **kwargs}
    for _ in range(warmup - 1 if memory and warmup else warmup):
        fn(**args)
    peak = None
    if memory:
        was = tracemalloc.is_tracing()
        if not was:
            tracemalloc.start()
        tracemalloc.reset_peak()
        try:
            first = fn(**args)
            peak = tracemalloc.get_traced_memory()[1] / 2**20
        finally:
            if not was:
                tracemalloc.stop()
        if first.get("installed") is False:  # an optional benchmark that is not installed: nothing to time
            return {**first, "repeats": 0}
    runs = [fn(**args) for _ in range(repeats)]
    out = median_figures(runs)
    out["repeats"] = repeats
    if peak is not None:
        out["peak_memory_mib"] = peak
    return out


def machine() -> dict:
    """The machine the figures come from: core count, platform, library versions."""
    import platform
    from importlib.metadata import PackageNotFoundError, version
    libs = {}
    for lib in ("numpy", "pettingzoo", "gymnasium", "rerun-sdk", "torch", "highway-env", "ray"):
        try:
            libs[lib] = version(lib)
        except PackageNotFoundError:
            libs[lib] = None
    return {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(), "libraries": libs}


def run_all(names: list[str] | None = None, *, repeats: int | None = None, warmup: int = 1, quick: bool = False,
            on_result: Callable[[str, Figures], None] | None = None) -> dict:
    """Run ``names`` (default: all of :data:`BENCHMARKS`, in order) and return
    ``{"machine": ..., name: figures, ...}``; ``on_result(name, figures)`` after each."""
    names = list(BENCHMARKS) if not names else list(names)
    for n in names:
        if n not in BENCHMARKS:
            raise ValueError(f"unknown benchmark {n!r}; choose from {', '.join(BENCHMARKS)}")
    out: dict = {"machine": machine()}
    for n in names:
        out[n] = run_benchmark(n, repeats=repeats, warmup=warmup, quick=quick)
        if on_result is not None:
            on_result(n, out[n])
    return out


def _fmt(v) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:,.0f}"
    return str(v)


def format_table(result: dict) -> str:
    """A plain-text table: one line per figure (``benchmark  figure  value``)."""
    rows = []
    m = result.get("machine")
    if m:
        rows.append(("machine", "cpu_count", str(m["cpu_count"])))
        rows.append(("machine", "platform", m["platform"]))
    for name, figs in result.items():
        if name == "machine":
            continue
        for key, v in figs.items():
            rows.append((name, key, _fmt(v)))
    w0 = max((len(r[0]) for r in rows), default=0)
    w1 = max((len(r[1]) for r in rows), default=0)
    lines = [f"{'benchmark':{w0}s}  {'figure':{w1}s}  value", "-" * (w0 + w1 + 12)]
    prev = None
    for a, b, c in rows:
        lines.append(f"{a if a != prev else '':{w0}s}  {b:{w1}s}  {c}")
        prev = a
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    """``python -m aseq_marl.bench [NAME ...] [--json] [--quick]``: the same as ``aseq bench``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    as_json = "--json" in argv
    quick = "--quick" in argv
    names = [a for a in argv if not a.startswith("--")]
    result = run_all(names or None, quick=quick)
    print(json.dumps(result, indent=2, default=float) if as_json else format_table(result))
    return result


if __name__ == "__main__":
    main()


def traffic_tables(result: dict) -> str:
    """The markdown tables of ``docs/benchmarks.md``'s world-core section, from the JSON of
    ``aseq bench core_scaling traffic_batched traffic_highway --json`` (``result``)."""
    cs, tb, th = result["core_scaling"], result["traffic_batched"], result["traffic_highway"]
    lines = ["| N | µs per vehicle-step | ratio to N = 2 | µs per live vehicle-step | ratio to N = 2 | ms per step | "
             "live vehicles per episode |", "|---|---|---|---|---|---|---|"]
    counts = cs["vehicle_counts"]
    for n in (counts.split(",") if isinstance(counts, str) else counts):
        p = f"N{n}_"
        lines.append(f"| {n} | {cs[p + 'us_per_vehicle_step']:.2f} | {cs[p + 'ratio_to_N2']:.2f} | "
                     f"{cs[p + 'us_per_live_vehicle_step']:.2f} | {cs[p + 'live_ratio_to_N2']:.2f} | "
                     f"{cs[p + 'ms_per_step']:.2f} | {cs[p + 'live_vehicles_per_step']:.2f} |")
    lines += ["", "| benchmark | figure | value |", "|---|---|---|",
              f"| traffic_batched | vehicle-steps per CPU-second (B = {tb['batch_size']}, N = {tb['vehicles']}) | "
              f"{tb['vehicle_steps_per_s']:,.0f} |",
              f"| traffic_batched | live vehicle-steps per CPU-second | {tb['live_vehicle_steps_per_s']:,.0f} |",
              f"| traffic_batched | ms per step | {tb['ms_per_step']:.2f} |"]
    if th.get("installed", True) and "ratio" in th:
        lines += [f"| traffic_highway | ours: simulated s per CPU-s ({th['ours_vehicles']} vehicles, "
                  f"{th['ours_vehicles_mean']:.1f} on average) | {th['ours_sim_s_per_cpu_s']:.1f} |",
                  f"| traffic_highway | highway-env {th['version']}: simulated s per CPU-s ({th['highway_vehicles']} vehicles "
                  f"at the first reset, {th['highway_vehicles_mean']:.1f} on average) | {th['highway_sim_s_per_cpu_s']:.2f} |",
                  f"| traffic_highway | ratio | {th['ratio']:.1f}× |"]
    return "\n".join(lines) + "\n"
