"""The cost of recording (:func:`bench_recording`, ``aseq bench recording``)."""

from __future__ import annotations

import math
import os
import time
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
import rerun as rr

from aseq_marl.episode import EpisodeLog
from aseq_marl.recording.constants import SIM_TIME, STEP
from aseq_marl.recording.recorder import record_episode
from envs.world import AGENTS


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


def _slice_log(log: EpisodeLog, steps: int) -> EpisodeLog:
    k = steps + 1
    return replace(log, time_s=log.time_s[:k],
                   vehicles={a: {c: v[:k] for c, v in cols.items()} for a, cols in log.vehicles.items()},
                   actions={a: v[:steps] for a, v in log.actions.items()},
                   extras={key: col[:steps] for key, col in log.extras.items()},
                   collided=log.collided and steps == log.steps, truncated=log.truncated and steps == log.steps)


def _per_call_log(log: EpisodeLog, path: Path, series: int = 10) -> None:
    """The slow way, for comparison: ``series`` ``rr.log`` Scalars calls a step."""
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


def bench_recording(steps: int = 2000, seed: int = 0, scenario: str = "case_a",
                    directory: str | os.PathLike | None = None) -> dict:
    """Cost of recording: logging time per step, its share of the episode's
    compute, and file size.

    Runs episodes of ``scenario`` (a yielding scripted ego wrapped in
    synthetic ASEQ-shaped diagnostics, so every entity is written) until
    ``steps`` env steps are done; times :func:`aseq_marl.episode.run_episode`
    (the compute) and :func:`record_episode` (the logging) separately.

    Returns
    -------
    dict with ``steps``, ``episodes``, ``steps_per_episode``,
    ``episode_us_per_step`` (compute), ``logging_us_per_step`` (everything
    :func:`record_episode` does, per-file work included), ``logging_fraction``
    (logging / compute), ``logging_marginal_us_per_step`` and
    ``marginal_bytes_per_100_steps`` (what one more step costs: an episode
    against its first step alone), ``fixed_ms_per_file`` and
    ``fixed_bytes_per_file`` (a one-step episode: geometry, blueprint, chunk
    headers, footer), ``bytes_per_100_steps`` (file size over steps), and
    ``per_call_us_per_step``: 10 ``rr.log`` calls a step, for comparison.
    """
    import tempfile

    from agents.scripted import make_ego_policy
    from aseq_marl.episode import run_episode
    from envs import intersection_v0

    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    env = intersection_v0.parallel_env()
    acc_e, acc_t = env.accelerations("ego"), env.accelerations("target")
    ego = _SyntheticDiagnostics(make_ego_policy("yielding", acc_e), acc_e, acc_t, seed=seed)
    total = episodes = 0
    t_episode = t_record = 0.0
    size = 0
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        tmp = Path(tmp)
        # the first recording of a process imports rerun's blueprint machinery (~0.5 s): not a per-step cost
        warm = run_episode(env, {"ego": ego}, seed=seed, scenario=scenario)
        record_episode(warm, env.world, tmp / "warm_up.rrd")
        while total < steps:
            t0 = time.perf_counter()
            log = run_episode(env, {"ego": ego}, seed=seed + episodes, scenario=scenario)
            t1 = time.perf_counter()
            out = record_episode(log, env.world, tmp / f"ep{episodes}.rrd")
            t2 = time.perf_counter()
            t_episode += t1 - t0
            t_record += t2 - t1
            size += out.stat().st_size
            total += log.steps
            episodes += 1
        # marginal cost and size of a step: the warm-up episode against its first step alone
        one = _slice_log(warm, 1)
        reps = 5
        t_full = t_one = 0.0
        for _ in range(reps):
            t0 = time.perf_counter()
            full_file = record_episode(warm, env.world, tmp / "full.rrd")
            t1 = time.perf_counter()
            one_file = record_episode(one, env.world, tmp / "one_step.rrd")
            t2 = time.perf_counter()
            t_full += (t1 - t0) / reps
            t_one += (t2 - t1) / reps
        marginal_bytes = (full_file.stat().st_size - one_file.stat().st_size) / max(warm.steps - 1, 1)
        fixed_bytes = one_file.stat().st_size
        t3 = time.perf_counter()
        _per_call_log(warm, tmp / "per_call.rrd")
        t_per_call = time.perf_counter() - t3
    env.close()
    return {"steps": total, "episodes": episodes, "steps_per_episode": total / episodes,
            "episode_us_per_step": 1e6 * t_episode / total,
            "logging_us_per_step": 1e6 * t_record / total,
            "logging_fraction": t_record / t_episode,
            "logging_marginal_us_per_step": 1e6 * (t_full - t_one) / max(warm.steps - 1, 1),
            "fixed_ms_per_file": 1e3 * t_one,
            "bytes_per_100_steps": 100.0 * size / total,
            "marginal_bytes_per_100_steps": 100.0 * marginal_bytes,
            "fixed_bytes_per_file": fixed_bytes,
            "per_call_us_per_step": 1e6 * t_per_call / warm.steps}
