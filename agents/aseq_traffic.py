"""The ASEQ ego among traffic: a game and a belief per vehicle it conflicts with.

A table trained in the two-vehicle world (:class:`agents.aseq_agent.TablePlayer`) plays every
vehicle whose route crosses or merges with the ego's, each in its own two-vehicle world
(:class:`envs.world.World` of the ego's route and that vehicle's: the conflict point, the
margins and the shield of that pair) and on its own duel observation
(:meth:`envs.traffic.TrafficEnv.duel_observation`), with its own theory-of-mind belief and its
own held decision. A vehicle joins when it is on the map and its conflict with the ego is still
ahead of both, and leaves once either has passed it.

**The rule that combines them** (``rule``): the most cautious command — the lowest acceleration
among the players' (``cautious``, the default) — or the command of the player whose vehicle is
the most critical by time to collision, lowered to any player's shield brake (``critical``); and,
for a vehicle ahead in the ego's own lane (a queue, or after a merge), no more
than the car-following acceleration of :func:`envs.drivers.idm` with the ego's limits (the
table has never seen a leader). With no vehicle in play the ego accelerates towards its speed
cap through its planner's ramp.

This plays a table trained on duels among traffic; it does not train one there.
"""

from __future__ import annotations

import numpy as np

from agents.aseq_agent import Learner
from envs import observation as O
from envs.drivers import FOLLOWING, MERGING, idm, leaders
from envs.world import World


class _PairView:
    """What a :class:`Learner` reads of an env, for the two-vehicle world of one pair."""

    def __init__(self, env, world: World):
        self.world, self.payoffs, self._env = world, env.payoffs, env

    def accelerations(self, agent: str):
        return self._env.accelerations_of("ego" if agent == "ego" else "target")


class ASEQTrafficPolicy:
    """A duel-trained ASEQ table among traffic (module docstring), bound to a
    :class:`envs.traffic.TrafficEnv`, for the ego ``agent``."""

    name = "aseq"

    RULES = ("cautious", "critical")
    """how the players' commands combine: the lowest acceleration (``cautious``, the default) or
    the command of the player whose vehicle has the smallest time to collision (``critical``)"""

    def __init__(self, cfg, q: np.ndarray, env, *, tom_model=None, agent: str = "ego", rule: str = "cautious"):
        if rule not in self.RULES:
            raise ValueError(f"rule must be one of {self.RULES}, got {rule!r}")
        self.cfg, self.q, self.env, self.agent, self.tom_model, self.rule = cfg, q, env, agent, tom_model, rule
        self._worlds: dict[str, World | None] = {}
        self.players: dict[int, object] = {}
        self.diagnostics: dict = {}
        self.acc = np.asarray(env.accelerations(agent), dtype=float)

    def _world(self, route: str) -> World | None:
        if route not in self._worlds:
            j = self.env.junction
            me = self.env.vehicles[self.env.vehicle_of(self.agent)].route
            try:
                self._worlds[route] = World(self.env.config.world, {"ego": j.path(me), "target": j.path(route)},
                                            j.inside, j.half_box)
            except ValueError:  # one route with itself: a queue, not a game
                self._worlds[route] = None
        return self._worlds[route]

    def _player(self, i: int):
        w = self._world(self.env.vehicles[i].route)
        if w is None:
            return None
        learner = Learner(self.cfg, _PairView(self.env, w), seed=0, q=self.q, tom_model=self.tom_model)
        learner.player.start(self.env.duel_observation(self.agent, i))
        return learner.player

    def reset(self, seed=None) -> None:
        self.players = {}
        self.diagnostics = {}

    def _in_play(self) -> list[int]:
        env = self.env
        me = env.vehicle_of(self.agent)
        fleet, s, alive = env.fleet, env.s[0], env.alive[0]
        out = []
        for i in range(len(env.vehicles)):
            if i == me or not alive[i] or fleet.kind[0, me, i] not in (1, MERGING):  # crossing or merging
                continue
            ahead_me = fleet.s_conflict[0, me, i] - s[me] > -fleet.half_length[0, me]
            ahead_it = fleet.s_conflict[0, i, me] - s[i] > -fleet.half_length[0, i]
            if ahead_me and ahead_it:
                out.append(i)
        return out

    def act(self, obs) -> int:
        env = self.env
        live = set(self._in_play())
        for i in list(self.players):
            if i not in live:
                del self.players[i]
        for i in live:
            if i not in self.players:
                p = self._player(i)
                if p is not None:
                    self.players[i] = p
        a_now = float(obs[O.OWN_ACCEL])
        choices = {i: p.decide(0.0) for i, p in self.players.items()}
        if choices and self.rule == "critical":
            ttc = {i: float(env.duel_observation(self.agent, i)[O.TTC]) for i in choices}
            a = choices[min(ttc, key=ttc.get)]
            # a shield that brakes for its own conflict stands, whichever game is the most critical
            braked = [c for i, c in choices.items()
                      if self.acc[c] < self.acc[self.players[i].command(self.players[i].a, a_now)]]
            if braked:
                a = min([a, *braked], key=lambda k: self.acc[k])
        elif choices:
            a = min(choices.values(), key=lambda k: self.acc[k])
        else:
            a = self._towards(a_now, self.acc.max())
        # a vehicle ahead in the ego's own lane: no faster than car following allows
        cap = self._following_cap()
        if cap is not None and self.acc[a] > cap:
            a = self._towards(a_now, cap, below=True)
        # p_malicious: the belief about each vehicle in play (what a traffic recording plots per target)
        self.diagnostics = {"players": len(self.players), "action": a,
                            "p_malicious": {env.vehicle_names()[i]: float(p.p) for i, p in self.players.items()}}
        return int(a)

    def _towards(self, a_now: float, goal: float, below: bool = False) -> int:
        """The action nearest ``goal`` (with ``below``: the largest not above it, else the lowest)
        within the planner's reach of ``a_now``."""
        reach = next(iter(self.players.values())).command_reach if self.players else np.inf
        lo, hi = a_now - reach - 1e-9, a_now + reach + 1e-9
        ok = (self.acc >= lo) & (self.acc <= hi)
        cand = np.flatnonzero(ok & (self.acc <= goal + 1e-9)) if below else np.flatnonzero(ok)
        if not cand.size:
            return int(np.flatnonzero(ok)[0]) if ok.any() else int(np.argmin(self.acc))
        return int(cand[np.argmax(self.acc[cand])] if below else cand[np.argmin(np.abs(self.acc[cand] - goal))])

    def _following_cap(self) -> float | None:
        env = self.env
        me = env.vehicle_of(self.agent)
        gap, dv, ahead = leaders(env.fleet, env.s, env.v, env.alive)
        kinds = env.fleet.kind[0, me]
        if not np.isfinite(gap[0, me]) or not (ahead[0, me] & np.isin(kinds, (FOLLOWING, MERGING))).any():
            return None
        return float(idm(env.traffic, env.v[0, me], gap[0, me], dv[0, me]))

    def after_step(self, actions, obs, rewards, infos) -> None:
        env = self.env
        done = self.agent not in env.agents
        for i, p in self.players.items():
            p.observe(env.duel_observation(self.agent, i), target_seen=True, done=done)
