"""The policy interface every agent implements: scripted targets and egos, the ASEQ
table, the oracle, the torchrl baselines and learned adversaries.

A policy maps one agent's observation (layout :mod:`envs.observation`) to an
action index of that agent's ``Discrete`` action space::

    policy.reset(seed)            # start of an episode (seeds any randomness)
    action = policy.act(obs)      # every step the agent is live

Optional hooks, called by :func:`aseq_marl.episode.run_episode` when present:

* ``after_step(actions, obs, rewards, infos)`` — after each env step, with the
  step's dicts (a learner or a diagnostic policy updates itself here);
* ``diagnostics`` — a mapping read after each step and stored in the episode
  log under ``"<agent>/<key>"`` (Q-values, beliefs, reward terms for recordings).

Policies take no env internals through this interface; the few that plan
(the oracle) or report the game of the step (:class:`agents.aseq_agent.ASEQPolicy`)
are bound to an env at construction and read its documented public state
(``env.vehicles``, ``env.observe``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    """``reset(seed)`` then ``act(obs) -> int`` per step."""

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, obs: np.ndarray) -> int: ...


class Watching:
    """A policy written for a duel, among traffic: it sees the duel observation of ``agent``
    against the vehicle of agent ``focus`` (:meth:`envs.traffic.TrafficEnv.duel_observation`),
    whatever the env's own observation ranks first. A malicious target watches the ego."""

    def __init__(self, policy, env, agent: str, focus: str):
        self.policy, self.env, self.agent, self.focus = policy, env, agent, focus
        self.name = getattr(policy, "name", type(policy).__name__)

    def reset(self, seed: int | None = None) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset(seed)

    def act(self, obs: np.ndarray) -> int:
        return self.policy.act(self.env.duel_observation(self.agent, self.env.vehicle_of(self.focus)))


def watching(policy, env, agent: str, focus: str) -> Watching:
    """:class:`Watching`: ``policy`` of ``agent`` reading its duel against ``focus``."""
    return Watching(policy, env, agent, focus)


class Leading:
    """A policy written for a duel, among traffic: it reads the first 20 entries of the traffic
    observation, which are the duel layout against the most relevant vehicle."""

    def __init__(self, policy):
        self.policy = policy
        self.name = getattr(policy, "name", type(policy).__name__)

    def reset(self, seed: int | None = None) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset(seed)

    def act(self, obs: np.ndarray) -> int:
        return self.policy.act(obs[:20])
