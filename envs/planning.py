"""The planners' face of the world core: the two-vehicle world's operations on many states at once.

The oracle (:mod:`agents.oracle`) expands every node of a search layer in one
go. These functions gather a layer's states and hand them to the world core's equations
(:mod:`envs.core`), the same ones the env steps with (tests compare them element by
element with the env on random states); nothing is written twice:

* :func:`observe` — :meth:`envs.intersection.IntersectionEnv.observe` for arrays
  of both vehicles' states (both vehicles present), float32 and clipped into
  the observation space (:func:`envs.core.observation_entries`);
* :func:`swept_collision` — :meth:`envs.world.World.swept_collision` for arrays of state
  pairs and accelerations: the quick rejection (:func:`envs.core.travel`) and the core's
  swept test (:func:`envs.core.swept_pairs`);
* :func:`apart` — the quick rejection alone.

Only ``numpy`` and this package are needed; nothing here touches an env's state.
"""

from __future__ import annotations

import numpy as np

from aseq_marl.model.ops import ARRAY
from envs import core
from envs import observation as O
from envs.geometry import rectangle_gap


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
    own = (xo, yo, co, sno, vo, ao, world.s_conflict[agent] - so, world.s_clear[agent] - so)
    oth = (xt, yt, ct, snt, vt, at, world.s_conflict[other] - st, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        cols = core.observation_entries(own, oth, True, env.config.world.ttc_cap_s)
    obs = np.empty((O.SIZE,) + n, dtype=np.float32)  # column by column, each contiguous
    for k, col in enumerate(cols):
        obs[k] = col
    space = env.observation_space(agent)
    bounds = (O.SIZE,) + (1,) * len(n)
    np.maximum(obs, space.low.reshape(bounds), out=obs)
    np.minimum(obs, space.high.reshape(bounds), out=obs)
    return np.moveaxis(obs, 0, -1)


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
    dt = world.dt
    if rows is not None:
        se, ve, st, vt = (np.asarray(x, dtype=float) for x in (se, ve, st, vt))
        a_ego, a_tgt, rows = np.asarray(a_ego, dtype=float), np.asarray(a_tgt, dtype=float), np.asarray(rows)
        xe, ye, ce, sne = world.paths["ego"].poses_cs(se)
        xt, yt, ct, snt = world.paths["target"].poses_cs(st)
        ve_k, vt_k = ve[rows], vt[rows]
        out = np.zeros(rows.shape, dtype=bool)
        near = np.flatnonzero(np.hypot(xe - xt, ye - yt)[rows] - core.travel(ve_k, a_ego, vt_k, a_tgt, dt) <= world.touch_reach)
        if not near.size:
            return out
        r = rows[near]
        gap = rectangle_gap(xe, ye, ce, sne, xt, yt, ct, snt, *world.halves, ops=ARRAY)[r]
        out[near] = _decide(world, se[r], ve_k[near], st[r], vt_k[near], a_ego[near], a_tgt[near], gap)
        return out
    args = [np.asarray(x, dtype=float) for x in (se, ve, st, vt, a_ego, a_tgt)]
    shape = np.broadcast_shapes(*(x.shape for x in args))
    se, ve, st, vt, a_ego, a_tgt = args
    # the quick rejection on the unbroadcast poses (a planner passes one pose per node, many actions)
    xe, ye, ce, sne = world.paths["ego"].poses_cs(se)
    xt, yt, ct, snt = world.paths["target"].poses_cs(st)
    out = np.zeros(shape, dtype=bool)
    near = np.nonzero(np.broadcast_to(np.hypot(xe - xt, ye - yt) - core.travel(ve, a_ego, vt, a_tgt, dt)
                                      <= world.touch_reach, shape))
    if not near[0].size:
        return out
    se, ve, st, vt, a_ego, a_tgt = (_pick(x, near, shape) for x in args)
    # the gap at the interval's start depends on the start poses only: taken on them, then spread
    gap = _pick(rectangle_gap(xe, ye, ce, sne, xt, yt, ct, snt, *world.halves, ops=ARRAY), near, shape)
    out[near] = _decide(world, se, ve, st, vt, a_ego, a_tgt, gap)
    return out


def apart(world, se, ve, st, vt, a_ego, a_tgt) -> np.ndarray:
    """Boolean array: True where :func:`swept_collision`'s quick rejection clears the pair (the
    centres end further apart than touching distance, however both move within the step), so
    the swept test is False there. Arguments as for :func:`swept_collision` without ``rows``.

    The reach it subtracts only grows with the accelerations (each of its float operations is
    monotone in them), so a pair apart under an ``a_ego`` is apart under every smaller one: a
    planner can clear a state for all its actions at once, under the largest."""
    xe, ye, _, _ = world.paths["ego"].poses_cs(se)
    xt, yt, _, _ = world.paths["target"].poses_cs(st)
    return np.hypot(xe - xt, ye - yt) - core.travel(ve, a_ego, vt, a_tgt, world.dt) > world.touch_reach


def _decide(world, se, ve, st, vt, a_ego, a_tgt, gap) -> np.ndarray:
    """The swept test of elements that passed the quick rejection (1-D arrays; ``gap``: the
    separating-axis gap at the interval's start): the world core's :func:`envs.core.swept_pairs`."""
    return world.swept_pairs(np.stack((se, st)), np.stack((ve, vt)), np.stack((a_ego, a_tgt)), gap=gap)


__all__ = ["apart", "observe", "swept_collision"]
