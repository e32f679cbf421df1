"""An oracle reference ego (beyond the paper).

It knows the target's behaviour exactly — it simulates the scripted target
forward, reacting to the oracle's own moves — and searches for the
**fastest collision-free crossing** under exactly the ego's limits (its
action set and speed cap, the same kinematics and swept collision test as
the env). It is the limit against which decision quality is judged: an
agent's crossing time divided by the oracle's is its efficiency ratio.

Search: breadth-first over decision steps with dominance pruning — among
nodes with the same ego speed and the same target state, only the one
furthest along the ego's path is kept (further and equally fast is never
worse for the earliest crossing), and at most ``beam`` nodes (furthest first)
survive each step. The first step at which any node clears the
intersection gives the crossing time; with ``beam`` large enough for the
target's state variety the result is the exact optimum on the action grid.
"""

from __future__ import annotations

from dataclasses import dataclass

from agents.registry import make_target
from agents.scripted import RandomPolicy


@dataclass
class Plan:
    """The oracle's answer for one scenario."""

    actions: list[int]
    """ego action index per step until it clears"""
    crossing_time_s: float | None
    """None when no collision-free crossing exists within the time limit"""
    expanded: int
    """search nodes expanded"""


def plan_crossing(env, target_policy=None, beam: int = 2000) -> Plan:
    """Plan from ``env``'s current state (call right after ``env.reset``).

    ``target_policy`` defaults to the scenario's scripted behaviour; it must be
    deterministic given the observation (not :class:`agents.scripted.RandomPolicy`).
    """
    sc = env.scenario
    world = env.world
    tpol = target_policy or make_target(sc.target, env.accelerations("target"))
    if isinstance(tpol, RandomPolicy):
        raise ValueError("the oracle needs a deterministic target policy, not 'random'")
    acc_e = env.accelerations("ego")
    acc_t = env.accelerations("target")
    dt = world.cfg.dt_s
    s_clear_e, s_clear_t = world.s_clear["ego"], world.s_clear["target"]
    max_steps = int(round(sc.duration_s / dt))
    # node: (ego state, target state, parent index, action)
    layers: list[list[tuple]] = [[(env.vehicles["ego"], env.vehicles["target"], -1, -1)]]
    expanded = 0
    for step in range(max_steps):
        best: dict[tuple, tuple] = {}
        done_node = None
        for k, (e, t, _, _) in enumerate(layers[-1]):
            t_gone = t.s >= s_clear_t
            if t_gone:
                j, t2 = None, t
            else:
                j = int(tpol.act(env.observe("target", {"ego": e, "target": t})))
                t2 = world.advance("target", t, acc_t[j])
            for i in range(len(acc_e) - 1, -1, -1):
                expanded += 1
                if not t_gone and world.swept_collision(e, t, acc_e[i], acc_t[j]):
                    continue
                e2 = world.advance("ego", e, acc_e[i])
                node = (e2, t2, k, i)
                if e2.s >= s_clear_e:
                    if done_node is None or e2.s > done_node[0].s:
                        done_node = node
                    continue
                key = (round(e2.v, 6), round(t2.s, 3), round(t2.v, 6))
                if key not in best or e2.s > best[key][0].s:
                    best[key] = node
        if done_node is not None:
            layers.append([done_node])
            return Plan(_backtrack(layers), round((step + 1) * dt, 9), expanded)
        nxt = sorted(best.values(), key=lambda n: -n[0].s)[:beam]
        if not nxt:
            return Plan([], None, expanded)
        layers.append(nxt)
    return Plan([], None, expanded)


def _backtrack(layers) -> list[int]:
    actions = []
    k = 0
    for depth in range(len(layers) - 1, 0, -1):
        _, _, parent, a = layers[depth][k]
        actions.append(a)
        k = parent
    return actions[::-1]


class OraclePolicy:
    """Replays the oracle's plan open-loop (the world is deterministic).

    Bound to an env; plans on the first ``act`` of each episode. When no
    collision-free crossing exists it brakes (index 0).
    """

    name = "oracle"

    def __init__(self, env, beam: int = 2000):
        self.env, self.beam = env, beam
        self.plan: Plan | None = None
        self._k = 0

    def reset(self, seed=None):
        self.plan, self._k = None, 0

    def act(self, obs) -> int:
        if self.plan is None:
            self.plan = plan_crossing(self.env, beam=self.beam)
        a = self.plan.actions[self._k] if self._k < len(self.plan.actions) else (
            len(self.env.accelerations("ego")) - 1 if self.plan.actions else 0)
        self._k += 1
        return a


__all__ = ["Plan", "plan_crossing", "OraclePolicy"]
