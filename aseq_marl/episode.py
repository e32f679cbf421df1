"""Running and recording episodes.

:func:`run_episode` drives a parallel env with one policy per agent and
returns an :class:`EpisodeLog`: per-step columns for each vehicle (pose,
speed, acceleration, the reward parts from ``info``), the collision and
clearing times, and any per-step diagnostics the policies expose (for
example the ASEQ agent's Q-values and belief). Metrics
(:mod:`aseq_marl.metrics`), plots and rerun recordings read this log.

A policy is anything with ``act(obs) -> int``; ``reset(seed)`` is called at
the start if present; ``after_step(actions, obs, rewards, infos)`` is called
after every env step if present (a learner computes its own reward there);
then a ``diagnostics`` mapping, if present, is read and stored under
``"<agent>/<key>"`` (one entry per step).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from agents.registry import make_target
from envs.world import AGENTS

VEHICLE_COLUMNS = ("x", "y", "heading", "s", "speed", "accel", "alive")
"""Columns recorded for each vehicle at every time, t = 0 included."""
PART_COLUMNS = ("f_s", "f_e", "f_c", "W_s", "W_e", "W_c", "TTC", "U", "reward")
"""Reward parts recorded for each vehicle at every step (NaN at t = 0 and once gone)."""


@dataclass
class EpisodeLog:
    """Everything that happened in one episode, as numpy columns.

    ``time_s`` has T + 1 entries (t = 0 and after each of the T steps);
    ``vehicles[agent][col]`` align with it. ``actions[agent]`` has T entries
    (-1 once the agent is gone). ``extras`` hold per-step policy diagnostics
    (T entries each).
    """

    scenario: str
    dt_s: float
    time_s: np.ndarray
    vehicles: dict[str, dict[str, np.ndarray]]
    actions: dict[str, np.ndarray]
    collided: bool
    collision_time_s: float | None
    cleared_time_s: dict[str, float | None]
    truncated: bool
    extras: dict[str, list] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.time_s) - 1

    def on_map(self, agent: str) -> np.ndarray:
        """Whether ``agent`` is on the map at each time: at t = 0, while alive, and
        in the pose of the step that ended its episode (it is removed after it)."""
        alive = self.vehicles[agent]["alive"].astype(bool)
        return alive | np.concatenate([[True], alive[:-1]])

    def distance(self) -> np.ndarray:
        """Centre-to-centre distance at each time while both vehicles are on the map
        (:meth:`on_map`), NaN once either is gone."""
        e, t = self.vehicles["ego"], self.vehicles["target"]
        d = np.hypot(e["x"] - t["x"], e["y"] - t["y"])
        return np.where(self.on_map("ego") & self.on_map("target"), d, np.nan)


def _snapshot(env, agent: str) -> dict[str, float]:
    st = env.vehicles[agent]
    x, y, h = env.world.pose(agent, st.s)
    return {"x": x, "y": y, "heading": h, "s": st.s, "speed": st.v, "accel": st.a}


def run_episode(env, policies: Mapping[str, Any] | None = None, *, seed: int | None = None,
                scenario=None, on_step: Callable[[dict], None] | None = None) -> EpisodeLog:
    """Play one episode of ``env`` (a parallel intersection env).

    Parameters
    ----------
    policies : ``{"ego": policy, "target": policy}``; a missing target is the
        scripted behaviour the scenario names. The target policy's ``reset`` gets
        the scenario's seed, or when that is None a seed drawn from the env's
        generator (so ``seed`` fixes the whole episode); the ego's gets ``seed``
    seed : passed to ``env.reset``
    scenario : a scenario name or object to force (``options["scenario"]``)
    on_step : called after each step with ``{"obs", "rewards", "infos", "actions"}``
    """
    policies = dict(policies or {})
    obs, _ = env.reset(seed=seed, options={"scenario": scenario} if scenario is not None else None)
    sc = env.scenario
    if "target" not in policies:
        policies["target"] = make_target(sc.target, env.accelerations("target"))
    if "ego" not in policies:
        raise ValueError("run_episode needs an ego policy")
    # a stochastic target follows the scenario's seed, or (seed None) the env's
    # generator, which reset(seed) has just seeded: same seed, same episode
    target_seed = sc.seed if sc.seed is not None else int(env.np_random.integers(2**31 - 1))
    for agent, pol in policies.items():
        if hasattr(pol, "reset"):
            pol.reset(target_seed if agent == "target" else seed)
    rows = {a: {c: [v] for c, v in _snapshot(env, a).items()} for a in AGENTS}
    for a in AGENTS:
        rows[a]["alive"] = [1.0]
        for c in PART_COLUMNS:
            rows[a][c] = [np.nan]
    actions = {a: [] for a in AGENTS}
    extras: dict[str, list] = {}
    times = [0.0]
    cleared = {a: None for a in AGENTS}
    truncated = False
    while env.agents:
        act = {a: int(policies[a].act(obs[a])) for a in env.agents}
        live = list(env.agents)
        obs, rewards, terms, truncs, infos = env.step(act)
        for a in live:
            pol = policies[a]
            if hasattr(pol, "after_step"):
                pol.after_step(act, obs, rewards, infos)
            for k, v in (getattr(pol, "diagnostics", None) or {}).items():
                extras.setdefault(f"{a}/{k}", [None] * (len(times) - 1)).append(v)
        times.append(env.time_s)
        for _key, col in extras.items():
            if len(col) < len(times) - 1:
                col.append(None)
        for a in AGENTS:
            snap = _snapshot(env, a)
            for c, v in snap.items():
                rows[a][c].append(v)
            rows[a]["alive"].append(1.0 if a in env.agents else 0.0)
            info = infos.get(a)
            for c in PART_COLUMNS:
                rows[a][c].append(rewards[a] if c == "reward" and a in rewards else
                                  (info[c] if info is not None and c in info else np.nan))
            actions[a].append(act.get(a, -1))
            if a in live and infos[a]["cleared"]:
                cleared[a] = env.time_s
        truncated = truncated or any(truncs.values())
        if on_step is not None:
            on_step({"obs": obs, "rewards": rewards, "infos": infos, "actions": act})
    vehicles = {a: {c: np.asarray(v, dtype=float) for c, v in rows[a].items()} for a in AGENTS}
    return EpisodeLog(
        scenario=sc.name, dt_s=env.config.world.dt_s, time_s=np.asarray(times), vehicles=vehicles,
        actions={a: np.asarray(v, dtype=int) for a, v in actions.items()},
        collided=env.collided, collision_time_s=env.time_s if env.collided else None,
        cleared_time_s=cleared, truncated=truncated, extras=extras)
