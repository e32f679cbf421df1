"""The oracle among several vehicles: the ego's fastest collision-free crossing against every
other vehicle's realised trajectory.

Given a traffic episode as it happened (:func:`aseq_marl.episode.run_traffic_episode`), the
oracle replays every other vehicle — targets and traffic — exactly as it moved (its arc
length, speed and applied acceleration at each step) and searches for the ego's fastest
crossing that touches none of them, under the ego's own limits: its action set, speed cap
and actuator, the world core's kinematics and swept collision test (:mod:`envs.core`). The
other vehicles do not react to the oracle (their trajectories are the realised ones), so the
oracle answers "could this ego have crossed without a collision, given what the others did?":
an evaluated collision is **avoidable** when the oracle crosses.

Search: breadth-first over decision steps (with a jerk-limited actuator, over the commands it
applies as they are: any other command applies one of those), as the two-vehicle oracle (:mod:`agents.oracle`)
does against a target that ignores the ego. A layer holds the ego states reachable after
``k`` steps without a collision; among states of the same speed and the same applied
acceleration (the speed alone without a jerk limit, where the applied acceleration does not
carry over) only the furthest along the route is kept (further at the same speed is never
worse for reaching the box first; it can be worse behind a slow leader in the same lane,
where the search may then miss a plan), and at most ``beam`` states survive a step, the
furthest first. The first step at which a state has cleared the junction is the crossing
time.

The recorded episode may end before the oracle's search does (the evaluated ego crossed or
collided early); past its end each other vehicle still on the map goes on at its last speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aseq_marl.model.ops import ARRAY
from envs import core
from envs.geometry import rectangle_gap
from envs.kinematics import advance

DEFAULT_BEAM = 10_000
"""states kept per step by default, as the two-vehicle oracle keeps (agents.oracle.DEFAULT_BEAM): with the
ego's jerk limit a layer holds a state per (speed, acceleration), and a smaller beam drops slow, yielding plans"""


@dataclass(frozen=True)
class TrafficPlan:
    """The oracle's answer for one episode."""

    crossing_time_s: float | None
    """when the ego's rear clears the junction (None: no collision-free crossing found in time)"""
    actions: list[int]
    """the ego's action indices of the plan (empty without one)"""


def plan_traffic_crossing(env, log, agent: str = "ego", beam: int = DEFAULT_BEAM) -> TrafficPlan:
    """The fastest collision-free crossing of ``agent`` in ``env``'s scenario ``log.scenario``
    against every other vehicle's trajectory in ``log`` (module docstring)."""
    if beam < 1:
        raise ValueError(f"beam must be >= 1, got {beam}")
    env.reset(options={"scenario": log.scenario})
    fleet, dt = env.fleet, env.config.world.dt_s
    names = env.vehicle_names()
    me = env.vehicle_of(agent)
    others = [i for i in range(len(names)) if i != me]
    acc = np.asarray(env.accelerations(agent), dtype=float)
    reach = float(fleet.reach[0, me])
    cap, s_clear = float(fleet.cap[0, me]), float(fleet.s_clear[0, me])
    steps = len(log.time_s) - 1
    horizon = int(round(env.scenario.duration_s / dt))
    # the others' realised motion: state at the start of each step and the acceleration applied in it
    track = {i: (log.vehicles[names[i]]["s"], log.vehicles[names[i]]["speed"], log.vehicles[names[i]]["applied"],
                 log.vehicles[names[i]]["alive"].astype(bool)) for i in others}
    table = fleet.routes
    route_me = int(fleet.route[0, me])
    half = (fleet.half_length[0], fleet.half_width[0])
    spin, hd = fleet.spin[0], fleet.half_diag[0]
    conflicting = [i for i in others if fleet.kind[0, me, i] != 0]
    s, v, a = np.array([env.s[0, me]]), np.array([env.v[0, me]]), np.array([env.a[0, me]])
    parents: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(horizon):
        # children: every state under every action the actuator can apply
        n, m = s.size, acc.size
        ps, pv, pa = np.repeat(s, m), np.repeat(v, m), np.tile(acc, n)
        # with a jerk limit only the commands the actuator applies as they are (the others apply one of those)
        ok = np.ones(n * m, dtype=bool) if reach == np.inf else np.abs(pa - np.repeat(a, m)) <= reach + 1e-9
        for j in conflicting:
            sj, vj, aj, alive = track[j]
            if k < steps:
                if not alive[k]:
                    continue  # gone: it no longer stands in the way
                sk, vk, ak = sj[k], vj[k], aj[k + 1]
            else:  # after the recorded episode: on at its last speed
                if not alive[steps]:
                    continue
                sk, vk, ak = sj[steps] + vj[steps] * (k - steps) * dt, vj[steps], 0.0
            ok &= ~_swept(table, route_me, int(fleet.route[0, j]), ps, pv, pa, sk, vk, ak,
                          (half[0][me], half[1][me], half[0][j], half[1][j]), (cap, float(fleet.cap[0, j])),
                          (spin[me], spin[j]), hd[me] + hd[j], dt, fleet.cfg)
        idx = np.flatnonzero(ok)
        if not idx.size:
            return TrafficPlan(None, [])
        ds, v1 = advance(pv[idx], pa[idx], dt, cap, ARRAY)
        s1 = ps[idx] + ds
        a1 = core.settled(v1, pa[idx], reach, cap)
        done = s1 >= s_clear
        if done.any():
            best = idx[np.flatnonzero(done)[np.argmax(s1[done])]]
            plan = _backtrack(parents, best, m)
            return TrafficPlan(round((k + 1) * dt, 9), plan)
        keep = _furthest(s1, v1, a1 if reach != np.inf else np.zeros_like(a1), beam)
        parents.append((idx[keep], np.arange(keep.size)))
        s, v, a = s1[keep], v1[keep], a1[keep]
    return TrafficPlan(None, [])


def _furthest(s, v, a, beam: int) -> np.ndarray:
    """Indices of the furthest state per (speed, applied acceleration), at most ``beam`` of them."""
    key = np.round(v, 6) * 1e3 + np.round(a, 6)
    order = np.lexsort((-s, key))
    first = np.ones(order.size, dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    keep = order[first]
    if keep.size > beam:
        keep = keep[np.argsort(-s[keep], kind="stable")[:beam]]
    return keep


def _backtrack(parents, child: int, m: int) -> list[int]:
    """The action indices from the start to ``child`` (an index into the last layer's children)."""
    actions = []
    for chosen, _ in reversed(parents):
        actions.append(int(child % m))
        child = int(chosen[child // m])
    actions.append(int(child % m))
    return actions[::-1]


def _swept(table, r0: int, r1: int, s0, v0, a0, s1: float, v1: float, a1: float, halves, caps, spins, touch: float, dt,
           cfg) -> np.ndarray:
    """:func:`envs.core.swept_pairs` of many ego states against one other vehicle's state."""
    P = s0.size
    route = np.stack((np.full(P, r0), np.full(P, r1)))
    ss = np.stack((s0, np.full(P, s1)))
    vv = np.stack((v0, np.full(P, v1)))
    aa = np.stack((a0, np.full(P, a1)))
    x, y, c, sn = table.poses_cs(route, ss)
    near = np.hypot(x[0] - x[1], y[0] - y[1]) - core.travel(vv[0], aa[0], vv[1], aa[1], dt) <= touch
    hit = np.zeros(P, dtype=bool)
    if not near.any():
        return hit
    route, ss, vv, aa = route[:, near], ss[:, near], vv[:, near], aa[:, near]
    halves = tuple(np.full(route.shape[1], h) for h in halves)
    xx, yy, cc, qs = x[:, near], y[:, near], c[:, near], sn[:, near]
    gap = rectangle_gap(xx[0], yy[0], cc[0], qs[0], xx[1], yy[1], cc[1], qs[1], *halves, ops=ARRAY)
    hit[near] = core.swept_route_pairs(table, route, ss, vv, aa, halves, caps, spins, dt, cfg, gap)
    return hit
