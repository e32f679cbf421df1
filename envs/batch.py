"""Array versions of the world's per-state operations, for planners that expand many states at once.

The oracle (:mod:`agents.oracle`) expands every node of a search layer in one
go. These functions do on arrays exactly what their scalar originals do on one
state, with the same formulas in the same order (tests compare them element by
element on random states). The kinematics are :func:`envs.kinematics.advance` on the
array backend and the poses :meth:`envs.geometry.Path.poses_cs`; nothing is written twice:

* :func:`observe` — :meth:`envs.intersection.IntersectionEnv.observe` for arrays
  of both vehicles' states (both vehicles present), float32 and clipped into
  the observation space;
* :func:`swept_collision` — :meth:`envs.world.IntersectionWorld.swept_collision`
  (the conservative-advancement swept test, or the sub-step test) for arrays of
  state pairs and accelerations.

Only ``numpy`` and this package are needed; nothing here touches an env's state.
"""

from __future__ import annotations

import numpy as np

from aseq_marl.model.ops import ARRAY
from envs import observation as O
from envs.geometry import rectangle_gap
from envs.kinematics import advance

SCALAR_TAIL = 16
"""When at most this many elements of :func:`swept_collision`'s conservative
advancement are still undecided, they are finished one at a time by the scalar
loop (:meth:`envs.world.IntersectionWorld._advance_to_contact`) from where the
array loop left them: the same steps, so the same answers."""


def observe(env, agent: str, s: dict, v: dict, a: dict) -> np.ndarray:
    """Observations ``(N, 20)`` of ``agent`` for ``N`` joint states, both vehicles present.

    ``s``, ``v``, ``a`` map each agent (``"ego"``, ``"target"``) to arrays
    (broadcastable to one shape ``(N,)``) of arc length (m), speed (m/s) and
    last acceleration (m/s^2). The rows equal ``env.observe(agent, states)``
    (layout :mod:`envs.observation`). The array is column-major (a view of the
    ``(20, N)`` columns): its columns, which batched policies read, are contiguous.
    """
    world = env.world
    other = "target" if agent == "ego" else "ego"
    cols_in = [np.asarray(d[k], dtype=float) for d in (s, v, a) for k in (agent, other)]
    n = cols_in[0].shape
    if any(c.shape != n for c in cols_in):
        n = np.broadcast_shapes(*(c.shape for c in cols_in))
        cols_in = [np.broadcast_to(c, n) for c in cols_in]
    so, st, vo, vt, ao, at = cols_in
    xo, yo, co, sno = world.paths[agent].poses_cs(so)
    xt, yt, ct, snt = world.paths[other].poses_cs(st)
    d_own = world.s_conflict[agent] - so
    d_oth = world.s_conflict[other] - st
    vx, vy = vo * co, vo * sno
    ux, uy = vt * ct, vt * snt
    cap = env.config.world.ttc_cap_s
    rx, ry = xt - xo, yt - yo
    dist = np.hypot(rx, ry)
    wx, wy = ux - vx, uy - vy
    dot, vv = rx * wx + ry * wy, wx * wx + wy * wy
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where((dot < 0) & (vv > 1e-12), -dot / np.where(vv > 1e-12, vv, 1.0), cap)
        t_own = np.where(d_own < 0, -1.0, np.where(vo > 1e-9, np.minimum(d_own / np.where(vo > 1e-9, vo, 1.0), cap), cap))
        t_oth = np.where(d_oth < 0, -1.0, np.where(vt > 1e-9, np.minimum(d_oth / np.where(vt > 1e-9, vt, 1.0), cap), cap))
    cols = (xo, yo, vx, vy, vo, ao, d_own, world.s_clear[agent] - so,
            xt, yt, ux, uy, vt, at, d_oth, np.ones(n), dist, ttc, t_own, t_oth)
    obs = np.empty((O.SIZE,) + n, dtype=np.float32)  # column by column, each contiguous
    for k, col in enumerate(cols):
        obs[k] = col
    space = env.observation_space(agent)
    bounds = (O.SIZE,) + (1,) * len(n)
    np.maximum(obs, space.low.reshape(bounds), out=obs)
    np.minimum(obs, space.high.reshape(bounds), out=obs)
    return np.moveaxis(obs, 0, -1)


def _gap(world, se, st):
    xe, ye, ce, sne = world.paths["ego"].poses_cs(se)
    xt, yt, ct, snt = world.paths["target"].poses_cs(st)
    return rectangle_gap(xe, ye, ce, sne, xt, yt, ct, snt, *world._halves, ops=ARRAY)


def _pick(x: np.ndarray, near: tuple, shape: tuple) -> np.ndarray:
    """``np.broadcast_to(x, shape)[near]`` (``near``: index arrays, one per axis) without
    building the broadcast view: an axis of length 1 is indexed at 0."""
    x = np.asarray(x, dtype=float)
    if x.shape == shape:
        return x[near]
    if x.size == 1:
        return np.full(near[0].shape, x.reshape(-1)[0])
    x = x.reshape((1,) * (len(shape) - x.ndim) + x.shape)
    return x[tuple(i if d > 1 else 0 for i, d in zip(near, x.shape))]


def swept_collision(world, se, ve, st, vt, a_ego, a_tgt, rows=None) -> np.ndarray:
    """Boolean array: :meth:`IntersectionWorld.swept_collision` for each element.

    ``se, ve`` / ``st, vt`` are the ego's / target's arc length (m) and speed
    (m/s) at the start of the step; ``a_ego``, ``a_tgt`` the accelerations
    (m/s^2) held over it. All broadcast to one shape.

    With ``rows`` (an integer array, one entry per element) ``se, ve, st, vt``
    are given once per joint state (1-D) and ``a_ego, a_tgt`` per element (1-D,
    like ``rows``): element ``k`` is state ``rows[k]`` under ``a_ego[k], a_tgt[k]``.
    A planner that tries several accelerations per state then computes each
    state's poses once, and only the elements near a contact are gathered.
    """
    dt = world.cfg.dt_s
    if rows is not None:
        se, ve, st, vt = (np.asarray(x, dtype=float) for x in (se, ve, st, vt))
        a_ego, a_tgt, rows = np.asarray(a_ego, dtype=float), np.asarray(a_tgt, dtype=float), np.asarray(rows)
        xe, ye, ce, sne = world.paths["ego"].poses_cs(se)
        xt, yt, ct, snt = world.paths["target"].poses_cs(st)
        ve_k, vt_k = ve[rows], vt[rows]
        out = np.zeros(rows.shape, dtype=bool)
        near = np.flatnonzero(np.hypot(xe - xt, ye - yt)[rows] - _travel(dt, ve_k, vt_k, a_ego, a_tgt) <= world._reach)
        if not near.size:
            return out
        r = rows[near]
        gap = rectangle_gap(xe, ye, ce, sne, xt, yt, ct, snt, *world._halves, ops=ARRAY)[r]
        out[near] = _decide(world, se[r], ve_k[near], st[r], vt_k[near], a_ego[near], a_tgt[near], gap)
        return out
    args = [np.asarray(x, dtype=float) for x in (se, ve, st, vt, a_ego, a_tgt)]
    shape = np.broadcast_shapes(*(x.shape for x in args))
    se, ve, st, vt, a_ego, a_tgt = args
    # the quick rejection on the unbroadcast poses (a planner passes one pose per node, many actions)
    xe, ye, ce, sne = world.paths["ego"].poses_cs(se)
    xt, yt, ct, snt = world.paths["target"].poses_cs(st)
    out = np.zeros(shape, dtype=bool)
    near = np.nonzero(np.broadcast_to(np.hypot(xe - xt, ye - yt) - _travel(dt, ve, vt, a_ego, a_tgt) <= world._reach,
                                      shape))
    if not near[0].size:
        return out
    se, ve, st, vt, a_ego, a_tgt = (_pick(x, near, shape) for x in args)
    # the gap at the interval's start depends on the start poses only: taken on them, then spread
    gap = _pick(rectangle_gap(xe, ye, ce, sne, xt, yt, ct, snt, *world._halves, ops=ARRAY), near, shape)
    out[near] = _decide(world, se, ve, st, vt, a_ego, a_tgt, gap)
    return out


def apart(world, se, ve, st, vt, a_ego, a_tgt) -> np.ndarray:
    """Boolean array: True where :func:`swept_collision`'s quick rejection clears the pair (the
    centres end further apart than touching distance, however both move within the step), so
    the swept test is False there. Arguments as for :func:`swept_collision` without ``rows``.

    The reach it subtracts only grows with the accelerations (each of its float operations is
    monotone in them), so a pair apart under an ``a_ego`` is apart under every smaller one: a
    planner can clear a state for all its actions at once, under the largest."""
    dt = world.cfg.dt_s
    xe, ye, _, _ = world.paths["ego"].poses_cs(se)
    xt, yt, _, _ = world.paths["target"].poses_cs(st)
    return np.hypot(xe - xt, ye - yt) - _travel(dt, ve, vt, a_ego, a_tgt) > world._reach


def _travel(dt, ve, vt, a_ego, a_tgt):
    """The most both vehicles travel together within a step of ``dt`` s (the quick rejection's reach, m)."""
    return ve * dt + 0.5 * np.maximum(a_ego, 0.0) * dt * dt + vt * dt + 0.5 * np.maximum(a_tgt, 0.0) * dt * dt


def _decide(world, se, ve, st, vt, a_ego, a_tgt, gap) -> np.ndarray:
    """The swept test of elements that passed the quick rejection (1-D arrays; ``gap``: the
    separating-axis gap at the interval's start)."""
    dt = world.cfg.dt_s
    cap_e, cap_t = world._cap["ego"], world._cap["target"]
    if world.cfg.collision_check == "substeps":
        n = world.cfg.collision_substeps
        hit = np.zeros(se.shape, dtype=bool)
        for k in range(1, n + 1):
            tau = dt * k / n
            ds_e, _ = advance(ve, a_ego, tau, cap_e, ARRAY)
            ds_t, _ = advance(vt, a_tgt, tau, cap_t, ARRAY)
            hit |= _gap(world, se + ds_e, st + ds_t) <= 0.0
        return hit
    v_e = np.maximum(ve, np.minimum(np.maximum(ve + a_ego * dt, 0.0), cap_e))
    v_t = np.maximum(vt, np.minimum(np.maximum(vt + a_tgt * dt, 0.0), cap_t))
    bound = v_e * world._spin[0] + v_t * world._spin[1]
    tol = world.cfg.collision_tolerance_m
    hit = gap <= 0.0
    live = np.flatnonzero(~hit & ~(gap > bound * dt))
    if live.size > SCALAR_TAIL:  # (a few are left to the scalar loop below at once)
        # overlapping at the step's end: the advancement below is bound to reach a contact (it
        # stops early only when no contact is possible before the end), so decide those at once
        ds_e, _ = advance(ve[live], a_ego[live], dt, cap_e, ARRAY)
        ds_t, _ = advance(vt[live], a_tgt[live], dt, cap_t, ARRAY)
        end = _gap(world, se[live] + ds_e, st[live] + ds_t) <= 0.0
        hit[live[end]] = True
        live = live[~end]
    g, tau = gap[live], np.zeros(live.size)
    while live.size:
        if live.size <= SCALAR_TAIL:
            # a few elements left: one array iteration costs as much as dozens of scalar ones
            # (fixed cost per numpy call), so finish them one by one where the loop left them
            rows = zip(*(x[live].tolist() for x in (se, ve, a_ego, st, vt, a_tgt, bound)), tau.tolist(), g.tolist())
            hit[live] = [world._advance_to_contact(*row) for row in rows]
            break
        t = np.minimum(tau + np.maximum(g, tol) / bound[live], dt)
        ds_e, _ = advance(ve[live], a_ego[live], t, cap_e, ARRAY)
        ds_t, _ = advance(vt[live], a_tgt[live], t, cap_t, ARRAY)
        g = _gap(world, se[live] + ds_e, st[live] + ds_t)
        touching = g <= 0.0
        hit[live[touching]] = True
        go_on = ~touching & ~(g > bound[live] * (dt - t))
        live, g, tau = live[go_on], g[go_on], t[go_on]
    return hit


__all__ = ["apart", "observe", "swept_collision"]
