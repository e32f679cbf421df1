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
    roles: dict[str, str] = field(default_factory=dict)
    """each vehicle's role (``ego``, ``target``, ``traffic``); empty for a duel (ego and target)"""
    routes: dict[str, str] = field(default_factory=dict)
    """each vehicle's route (``APPROACH:MOVEMENT``); empty for a duel"""
    behaviors: dict[str, str] = field(default_factory=dict)
    """each vehicle's behaviour name (the ego's policy name); empty for a duel"""
    collisions: list = field(default_factory=list)
    """``(time_s, vehicle, vehicle)`` of every collision (traffic episodes)"""

    @property
    def steps(self) -> int:
        return len(self.time_s) - 1

    def on_map(self, agent: str) -> np.ndarray:
        """Whether ``agent`` is on the map at each time: at t = 0, while alive, and
        in the pose of the step that ended its episode (it is removed after it)."""
        alive = self.vehicles[agent]["alive"].astype(bool)
        return alive | np.concatenate([[True], alive[:-1]])

    def distance(self) -> np.ndarray:
        """Centre-to-centre distance of the ego to the nearest other vehicle at each time while
        both are on the map (:meth:`on_map`), NaN when none is (a duel: to the target)."""
        e = self.vehicles["ego"]
        out = np.full(len(self.time_s), np.nan)
        for name, t in self.vehicles.items():
            if name == "ego":
                continue
            d = np.where(self.on_map("ego") & self.on_map(name), np.hypot(e["x"] - t["x"], e["y"] - t["y"]), np.nan)
            out = np.fmin(out, d)
        return out


def _snapshot(env, agent: str) -> dict[str, float]:
    st = env.vehicles[agent]
    x, y, h = env.world.pose(agent, st.s)
    return {"x": x, "y": y, "heading": h, "s": st.s, "speed": st.v, "accel": st.a}


def _play(env, policies, obs, extras: dict[str, list], times: list) -> tuple[dict, list, tuple]:
    """One step of every live agent's policy: ``(actions, live agents, env.step's 5-tuple)``;
    each policy's ``after_step`` is called and its ``diagnostics`` appended to ``extras`` (None
    for a step without), and the env's clock to ``times``."""
    act = {a: int(policies[a].act(obs[a])) for a in env.agents}
    live = list(env.agents)
    out = env.step(act)
    for a in live:
        pol = policies[a]
        if hasattr(pol, "after_step"):
            pol.after_step(act, out[0], out[1], out[4])
        for k, v in (getattr(pol, "diagnostics", None) or {}).items():
            extras.setdefault(f"{a}/{k}", [None] * (len(times) - 1)).append(v)
    times.append(env.time_s)
    for col in extras.values():
        if len(col) < len(times) - 1:
            col.append(None)
    return act, live, out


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
        act, live, (obs, rewards, terms, truncs, infos) = _play(env, policies, obs, extras, times)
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


def run_traffic_episode(env, policies: Mapping[str, Any] | None = None, *, seed: int | None = None,
                        scenario=None, on_step: Callable[[dict], None] | None = None) -> EpisodeLog:
    """Play one episode of a :class:`envs.traffic.TrafficEnv` (any number of vehicles).

    ``policies`` maps agent names to policies; every ego needs one. A target without one is
    its scenario behaviour (:func:`agents.registry.make_target`), watching the first ego
    (:func:`agents.policy.watching`). Traffic is driven by the env. The log holds every
    vehicle (traffic as ``traffic_0``, ...), with :attr:`EpisodeLog.roles`, ``routes``,
    ``behaviors`` and ``collisions`` and, per vehicle, the column ``applied`` (the acceleration
    applied in the step that led to each time; 0 at t = 0); ``collided`` and
    ``collision_time_s`` are the ego's (the first ego's, with several)."""
    from agents.policy import watching
    policies = dict(policies or {})
    obs, _ = env.reset(seed=seed, options={"scenario": scenario} if scenario is not None else None)
    sc = env.scenario
    names = env.vehicle_names()
    egos = [a for a in env.possible_agents if env.role(a) == "ego"]
    for a in env.possible_agents:
        vh = env.vehicles[env.vehicle_of(a)]
        if a not in policies:
            if env.role(a) == "ego":
                raise ValueError(f"run_traffic_episode needs a policy for {a!r}")
            pol = make_target(vh, env.accelerations(a))
            policies[a] = watching(pol, env, a, egos[0]) if egos else pol
    target_seed = sc.seed if sc.seed is not None else int(env.np_random.integers(2**31 - 1))
    for agent, pol in policies.items():
        if hasattr(pol, "reset"):
            pol.reset(target_seed if env.role(agent) == "target" else seed)
    rows = {n: {c: [] for c in VEHICLE_COLUMNS + ("applied",) + PART_COLUMNS} for n in names}
    times, actions = [0.0], {a: [] for a in env.possible_agents}
    cleared = {n: None for n in names}
    collisions, truncated = [], False
    extras: dict[str, list] = {}

    def snapshot(infos=None, rewards=None):
        x, y, h = env.poses()
        alive = env.alive[0]
        applied = env.applied if infos is not None else np.zeros(len(names))
        for i, n in enumerate(names):
            rows[n]["applied"].append(float(applied[i]))
            for c, v in zip(("x", "y", "heading", "s", "speed", "accel", "alive"),
                            (x[i], y[i], h[i], env.s[0, i], env.v[0, i], env.a[0, i], float(alive[i]))):
                rows[n][c].append(float(v))
            info = (infos or {}).get(n)
            for c in PART_COLUMNS:
                rows[n][c].append(rewards[n] if c == "reward" and rewards and n in rewards else
                                  (info[c] if info is not None and c in info else np.nan))

    snapshot()
    was = env.alive[0].copy()
    while env.agents:
        act, live, (obs, rewards, terms, truncs, infos) = _play(env, policies, obs, extras, times)
        snapshot(infos, rewards)
        for a in env.possible_agents:
            actions[a].append(act.get(a, -1))
        hit = env.hits
        for i, j in zip(*np.nonzero(np.triu(hit))):
            collisions.append((env.time_s, names[i], names[j]))
        for i, n in enumerate(names):
            if was[i] and env.fleet.cleared(env.s)[0, i]:
                cleared[n] = env.time_s if cleared[n] is None else cleared[n]
        was = env.alive[0].copy()
        truncated = truncated or any(truncs.values())
        if on_step is not None:
            on_step({"obs": obs, "rewards": rewards, "infos": infos, "actions": act})
    first = egos[0] if egos else env.possible_agents[0]
    hit_t = [t for t, a, b in collisions if first in (a, b)]
    roles = {n: env.vehicles[i].role for i, n in enumerate(names)}
    behaviors = {n: (env.vehicles[i].behavior or getattr(policies.get(n), "name", "")) for i, n in enumerate(names)}
    return EpisodeLog(
        scenario=sc.name, dt_s=env.config.world.dt_s, time_s=np.asarray(times),
        vehicles={n: {c: np.asarray(v, dtype=float) for c, v in rows[n].items()} for n in names},
        actions={a: np.asarray(v, dtype=int) for a, v in actions.items()},
        collided=bool(hit_t), collision_time_s=hit_t[0] if hit_t else None, cleared_time_s=cleared,
        truncated=truncated, extras=extras, roles=roles,
        routes={n: env.vehicles[i].route for i, n in enumerate(names)}, behaviors=behaviors, collisions=collisions)
