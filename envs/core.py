"""The world core: every equation of the world, once, on arrays shaped (episodes, vehicles).

A :class:`Fleet` is what does not change within an episode: each vehicle's route (an
index into a :class:`RouteTable` of :class:`envs.geometry.Path`), footprint, speed cap,
actuator and the arc lengths where it enters and clears the junction, and the conflict
point of every pair of vehicles. A state is three arrays ``s, v, a`` of shape ``(B, N)``
(arc length along the route, m; speed, m/s; the acceleration the vehicle goes on with,
m/s^2) and a bool array ``alive``. The functions here are the world's equations:

* :func:`applied` and :func:`move` — the jerk-limited actuator and the kinematics
  (eq1–eq4, :func:`envs.kinematics.advance`) with what the actuator settles on;
* :func:`swept_collision` — the swept oriented-box test of every live pair (conservative
  advancement on :func:`envs.geometry.rectangle_gap`);
* :meth:`Fleet.cleared` / :meth:`Fleet.entered` — entering and clearing the junction;
* :func:`observe` — the fixed-size observation: the vehicle's own state, then its ``K``
  most relevant others (:func:`relevance`), padded, with a presence flag;
* :func:`lookahead` — the post-decision kinematics of every action of a vehicle (the game's
  one-step look-ahead, eq15–eq17).

The PettingZoo env with any number of vehicles (:mod:`envs.traffic`) is a batch of one;
with two vehicles on the paper's routes it equals the two-vehicle env transition by
transition (``tests/envs/test_core_reference.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aseq_marl.model.config import VehicleConfig, WorldConfig
from aseq_marl.model.ops import ARRAY
from aseq_marl.model.payoffs import Kin, time_to_collision
from envs import observation as O
from envs.geometry import Arc, Line, Path, rectangle_gap
from envs.kinematics import advance
from envs.routes import Junction

KINDS = ("none", "crossing", "merging", "following")
"""conflict kinds of a pair of vehicles (:attr:`Fleet.kind` indexes this); see :mod:`envs.routes`"""
NO_CONFLICT = np.nan
MAX_STRETCHES = 2
"""the most shared stretches one pair of routes has (two left turns at the roundabout)"""
"""the conflict arc length of a pair of vehicles whose footprints can never touch"""


class RouteTable:
    """Paths packed into arrays, so that poses of vehicles on different routes come in one call.

    Segment ``m`` of path ``r`` covers arc lengths from ``start[r, m]``; a path's last
    segment extends beyond its end (and its first before its start), as
    :meth:`envs.geometry.Path.poses_cs` does. Lines keep their cached cosine and sine, so
    poses equal the path's own to the last bit on them.
    """

    def __init__(self, paths: list[Path]):
        self.paths = list(paths)
        R, M = len(paths), max(len(p.segments) for p in paths)
        self.joins = np.full((R, max(M - 1, 1)), np.inf)
        self.start = np.zeros((R, M))
        self.is_arc = np.zeros((R, M), dtype=bool)
        # a line: origin (x0, y0) and heading cos/sin; an arc: centre, radius, theta0, turn, quarter
        self.p = np.zeros((7, R, M))
        for r, path in enumerate(paths):
            self.joins[r, :len(path.segments) - 1] = path.starts[1:-1]
            for m, seg in enumerate(path.segments):
                self.start[r, m] = path.starts[m]
                if isinstance(seg, Line):
                    self.p[:4, r, m] = (seg.start[0], seg.start[1], seg._cos, seg._sin)
                else:
                    self.is_arc[r, m] = True
                    self.p[:, r, m] = (seg.center[0], seg.center[1], seg.radius, seg.theta0, 0.0, seg._turn,
                                       seg._quarter)
        self.any_arc = bool(self.is_arc.any())

    def poses_cs(self, route: np.ndarray, s: np.ndarray):
        """``(x, y, cos h, sin h)`` of vehicles on routes ``route`` (int array) at arc lengths
        ``s`` (same shape)."""
        s = np.asarray(s, dtype=float)
        m = (s[..., None] >= self.joins[route]).sum(axis=-1)
        ls = s - self.start[route, m]
        p = self.p[:, route, m]
        if not self.any_arc:
            return p[0] + p[2] * ls, p[1] + p[3] * ls, p[2].copy(), p[3].copy()
        arc = self.is_arc[route, m]
        x = p[0] + p[2] * ls
        y = p[1] + p[3] * ls
        c, sn = p[2].copy(), p[3].copy()
        if arc.any():
            cx, cy, rad, th0, turn, quarter = (q[arc] for q in (p[0], p[1], p[2], p[3], p[5], p[6]))
            theta = th0 + turn * ls[arc] / rad
            x[arc] = cx + rad * np.cos(theta)
            y[arc] = cy + rad * np.sin(theta)
            h = theta + quarter
            c[arc], sn[arc] = np.cos(h), np.sin(h)
        return x, y, c, sn

    def poses(self, route: np.ndarray, s: np.ndarray):
        """``(x, y, heading)``: :meth:`poses_cs` with the heading angle."""
        x, y, c, sn = self.poses_cs(route, s)
        return x, y, np.arctan2(sn, c)


@dataclass
class Fleet:
    """The vehicles of B episodes: static per-vehicle arrays ``(B, N)`` and per-pair conflicts.

    Build one with :meth:`build`. A slot that holds no vehicle (episodes with fewer vehicles
    than ``N``) has ``present`` False and never moves.
    """

    cfg: WorldConfig
    routes: RouteTable
    route: np.ndarray
    """(B, N) route index of each vehicle into :attr:`routes`"""
    present: np.ndarray
    """(B, N) whether the slot holds a vehicle"""
    half_length: np.ndarray
    half_width: np.ndarray
    cap: np.ndarray
    """speed cap (m/s)"""
    reach: np.ndarray
    """largest change of the applied acceleration per step (m/s^2; inf without a jerk limit)"""
    spin: np.ndarray
    """bound on a footprint point's speed over its centre's (1 + half-diagonal x curvature)"""
    half_diag: np.ndarray
    s_entry: np.ndarray
    """arc length at which the vehicle's front reaches the junction (m)"""
    s_clear: np.ndarray
    """arc length at which its rear has left the junction for the last time (m)"""
    s_conflict: np.ndarray
    """(B, N, N): arc length along vehicle i's route of its conflict point with vehicle j (m;
    NaN where they cannot touch or j is i)"""
    kind: np.ndarray
    """(B, N, N) int: the pair's conflict kind, an index into :data:`KINDS`"""
    shared: np.ndarray
    """(S, 3, B, N, N): the stretches where i and j drive the same lane (at most S per pair):
    each as the interval ``[lo, hi]`` of i's arc lengths and the offset that maps j's arc
    length into i's (``s_j + offset``); NaN where there is none"""
    vehicles: list | None = None
    """each episode's :class:`VehicleConfig` per vehicle, as built"""

    @property
    def shape(self) -> tuple[int, int]:
        return self.route.shape

    @classmethod
    def build(cls, cfg: WorldConfig, junction: Junction, routes: list[list[str]],
              vehicles: list[list[VehicleConfig]]) -> "Fleet":
        """The fleet of ``len(routes)`` episodes: ``routes[b][i]`` is vehicle i's route name and
        ``vehicles[b][i]`` its :class:`VehicleConfig`; shorter episodes are padded."""
        B, N = len(routes), max(len(r) for r in routes)
        names = sorted({r for ep in routes for r in ep})
        table = RouteTable([junction.path(r) for r in names])
        index = {r: k for k, r in enumerate(names)}
        shape = (B, N)
        f = {k: np.zeros(shape) for k in ("half_length", "half_width", "cap", "reach", "spin", "half_diag",
                                          "s_entry", "s_clear")}
        route = np.zeros(shape, dtype=np.int64)
        present = np.zeros(shape, dtype=bool)
        s_conf = np.full((B, N, N), NO_CONFLICT)
        kind = np.zeros((B, N, N), dtype=np.int64)
        shared = np.full((MAX_STRETCHES, 3, B, N, N), np.nan)
        entry = {r: junction.path(r).project_region_entry(junction.inside) for r in names}
        exit_ = {r: junction.path(r).project_region_exit(junction.inside) for r in names}
        curv = {r: max((1.0 / seg.radius for seg in junction.path(r).segments if isinstance(seg, Arc)), default=0.0)
                for r in names}
        for b, (ep_routes, ep_cfgs) in enumerate(zip(routes, vehicles)):
            for i, (r, vc) in enumerate(zip(ep_routes, ep_cfgs)):
                hd = math.hypot(vc.length_m, vc.width_m) / 2
                route[b, i], present[b, i] = index[r], True
                f["half_length"][b, i], f["half_width"][b, i] = vc.length_m / 2, vc.width_m / 2
                f["cap"][b, i], f["reach"][b, i] = vc.max_speed_mps, vc.reach_mps2(cfg.dt_s)
                f["half_diag"][b, i], f["spin"][b, i] = hd, 1.0 + hd * curv[r]
                f["s_entry"][b, i] = entry[r] - vc.length_m / 2
                f["s_clear"][b, i] = exit_[r] + vc.length_m / 2
            for i in range(len(ep_routes)):
                for j in range(i + 1, len(ep_routes)):
                    c = junction.conflict(ep_routes[i], ep_routes[j], (ep_cfgs[i].length_m, ep_cfgs[j].length_m),
                                          (ep_cfgs[i].width_m, ep_cfgs[j].width_m))
                    if c is None:
                        continue
                    s_conf[b, i, j], s_conf[b, j, i] = c.s_a, c.s_b
                    kind[b, i, j] = kind[b, j, i] = KINDS.index(c.kind)
                    for m, (sa, sb) in enumerate(c.stretches[:MAX_STRETCHES]):
                        off = sa[0] - sb[0]
                        shared[m, :, b, i, j] = (sa[0], sa[1], off)
                        shared[m, :, b, j, i] = (sb[0], sb[1], -off)
        return cls(cfg, table, route, present, s_conflict=s_conf, kind=kind, shared=shared,
                   vehicles=[list(v) for v in vehicles], **f)

    def poses_cs(self, s: np.ndarray):
        """``(x, y, cos h, sin h)`` of every vehicle at arc lengths ``s`` (B, N)."""
        return self.routes.poses_cs(self.route, s)

    def cleared(self, s: np.ndarray) -> np.ndarray:
        """Whose rear has left the junction (at arc lengths ``s``)."""
        return s >= self.s_clear

    def entered(self, s: np.ndarray) -> np.ndarray:
        """Whose front has reached the junction."""
        return s >= self.s_entry


# -- the actuator and the kinematics (eq1-eq4) ------------------------------------


def applied(fleet: Fleet, a_prev: np.ndarray, command: np.ndarray) -> np.ndarray:
    """The acceleration the actuator applies for ``command`` after ``a_prev`` (m/s^2):
    ``clip(command, a_prev - J dt, a_prev + J dt)``, the command itself without a limit."""
    limited = fleet.reach != np.inf
    if not limited.any():
        return command
    return np.where(limited, np.clip(command, a_prev - fleet.reach, a_prev + fleet.reach), command)


def settled(fleet: Fleet, v: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """The acceleration a jerk-limited actuator goes on from after a step that ended at speed
    ``v`` under ``accel``: 0 once braking has stopped the vehicle or accelerating brought it to
    its cap, else ``accel``; without a limit the command itself (the paper's model)."""
    rest = ((v <= 0.0) & (accel < 0.0)) | ((v >= fleet.cap) & (accel > 0.0))
    return np.where((fleet.reach != np.inf) & rest, 0.0, accel)


def move(fleet: Fleet, s, v, a, accel, live, dt: float):
    """``(s, v, a)`` after one step of ``dt`` under the applied ``accel`` for the ``live``
    vehicles (the others keep their state ``s, v, a``), eq1–eq4."""
    ds, v_new = advance(v, accel, dt, fleet.cap, ARRAY)
    s1 = np.where(live, s + ds, s)
    v1 = np.where(live, v_new, v)
    return s1, v1, np.where(live, settled(fleet, v1, accel), a)


# -- the swept collision test ------------------------------------------------------


def pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i, j)`` of every pair ``i < j`` of ``n`` vehicles."""
    i, j = np.triu_indices(n, 1)
    return i.astype(np.int64), j.astype(np.int64)


def swept_collision(fleet: Fleet, s, v, accel, live, dt: float) -> np.ndarray:
    """``(B, N, N)`` bool: do footprints i and j overlap at any time of the coming step?

    Both vehicles hold their accelerations ``accel`` over the interval (the exact motion of
    :func:`envs.kinematics.advance`), from ``s, v`` (B, N); only pairs of ``live`` vehicles are
    tested. A pair is skipped at once when the centres cannot come within touching distance
    (centre distance minus the distance both can travel exceeds the sum of half-diagonals).
    Otherwise, with ``world.collision_check``:

    * ``"swept"`` (default) — conservative advancement: the separating-axis gap ``g`` is a
      lower bound on the distance between the footprints, and no footprint point moves faster
      than a known bound ``V`` (:attr:`Fleet.spin`), so no contact happens within ``g / V``; the
      test jumps ahead by ``max(g, collision_tolerance_m) / V`` until the footprints overlap or
      the interval ends. No overlap deeper than ``collision_tolerance_m`` is missed.
    * ``"substeps"`` — only the poses at ``collision_substeps`` evenly spaced times in
      ``(0, dt]`` are checked.
    """
    B, N = s.shape
    hit = np.zeros((B, N, N), dtype=bool)
    pi, pj = pairs(N)
    both = live[:, pi] & live[:, pj]
    b, k = np.nonzero(both)
    if not b.size:
        return hit
    i, j = pi[k], pj[k]
    route = np.stack((fleet.route[b, i], fleet.route[b, j]))
    s0, v0, a = np.stack((s[b, i], s[b, j])), np.stack((v[b, i], v[b, j])), np.stack((accel[b, i], accel[b, j]))
    cap = np.stack((fleet.cap[b, i], fleet.cap[b, j]))
    halves = (fleet.half_length[b, i], fleet.half_width[b, i], fleet.half_length[b, j], fleet.half_width[b, j])
    x, y, c, sn = fleet.routes.poses_cs(route, s0)
    travel = v0[0] * dt + 0.5 * np.maximum(a[0], 0.0) * dt * dt + v0[1] * dt + 0.5 * np.maximum(a[1], 0.0) * dt * dt
    near = np.hypot(x[0] - x[1], y[0] - y[1]) - travel <= fleet.half_diag[b, i] + fleet.half_diag[b, j]
    if not near.any():
        return hit
    b, i, j = b[near], i[near], j[near]
    route, s0, v0, a, cap = route[:, near], s0[:, near], v0[:, near], a[:, near], cap[:, near]
    halves = tuple(h[near] for h in halves)
    x, y, c, sn = x[:, near], y[:, near], c[:, near], sn[:, near]

    def gap_at(tau, rows):
        ds, _ = advance(v0[:, rows], a[:, rows], tau, cap[:, rows], ARRAY)
        xx, yy, cc, ss = fleet.routes.poses_cs(route[:, rows], s0[:, rows] + ds)
        return rectangle_gap(xx[0], yy[0], cc[0], ss[0], xx[1], yy[1], cc[1], ss[1], *(h[rows] for h in halves), ops=ARRAY)

    found = np.zeros(b.size, dtype=bool)
    if fleet.cfg.collision_check == "substeps":
        n = fleet.cfg.collision_substeps
        rows = np.arange(b.size)
        for m in range(1, n + 1):
            found |= gap_at(dt * m / n, rows) <= 0.0
    else:
        # speed is monotone within the interval, so its bound is the larger end value
        vb = np.maximum(v0, np.minimum(np.maximum(v0 + a * dt, 0.0), cap))
        bound = vb[0] * fleet.spin[b, i] + vb[1] * fleet.spin[b, j]
        tol = fleet.cfg.collision_tolerance_m
        gap = rectangle_gap(x[0], y[0], c[0], sn[0], x[1], y[1], c[1], sn[1], *halves, ops=ARRAY)
        tau = np.zeros(b.size)
        todo = np.arange(b.size)
        while todo.size:
            g = gap[todo]
            touch = g <= 0.0
            found[todo[touch]] = True
            todo = todo[~touch & ~(g > bound[todo] * (dt - tau[todo]))]
            if not todo.size:
                break
            tau[todo] = np.minimum(tau[todo] + np.maximum(gap[todo], tol) / bound[todo], dt)
            gap[todo] = gap_at(tau[todo], todo)
    hit[b[found], i[found], j[found]] = True
    hit[b[found], j[found], i[found]] = True
    return hit


# -- observation -----------------------------------------------------------------------


BLOCK = O.SIZE - O.OWN_SIZE
"""entries per other vehicle in an observation: other x .. other time to conflict (12)"""


def observation_size(k: int) -> int:
    """Length of an observation with ``k`` other-vehicle slots."""
    return O.OWN_SIZE + BLOCK * k


def relevance(fleet: Fleet, s, x, y, alive) -> np.ndarray:
    """``(B, N, N)`` sort key of vehicle j for vehicle i (smaller: more relevant).

    The nearest conflict first: a vehicle j that conflicts with i's route and has not passed
    the conflict point together with i ranks by the centre-to-centre distance; a vehicle with
    no conflict ahead follows (``1e4 +`` the distance); an absent one comes after all present
    ones (``2e4 +`` its index); i itself is last (inf)."""
    B, N = s.shape
    dist = np.hypot(x[:, None, :] - x[:, :, None], y[:, None, :] - y[:, :, None])
    d_own = fleet.s_conflict - s[:, :, None]
    d_oth = np.swapaxes(fleet.s_conflict, 1, 2) - s[:, None, :]
    active = ~np.isnan(fleet.s_conflict) & ~((d_own < 0) & (d_oth < 0))
    key = np.where(active, dist, 1e4 + dist)
    key = np.where(alive[:, None, :], key, 2e4 + np.arange(N)[None, None, :])
    key[:, np.arange(N), np.arange(N)] = np.inf
    return key


def observe(fleet: Fleet, s, v, a, present, k: int, ttc_cap: float, low: np.ndarray, high: np.ndarray,
            order: np.ndarray | None = None, frames=None) -> np.ndarray:
    """Observations ``(B, N, 8 + 12 k)`` float32 of every vehicle (layout: :mod:`envs.observation`
    for the own entries 0-7 and, per other slot, the entries 8-19 of the two-vehicle layout).

    ``present`` (B, N): whether each vehicle is seen as on the map (its last state stays
    visible with ``OTHER_PRESENT = 0``, distance :data:`envs.observation.FAR` and TTC at the
    cap once it has left). ``order`` (B, N, N-1): the others of each vehicle, most relevant
    first (default: :func:`relevance`); the first ``k`` fill the slots, and slots beyond the
    others are padding (zeros, not present, ``FAR``, TTC at the cap, times -1). The own
    distance to conflict (entry 6) is to the conflict point with the first slot's vehicle.
    A pair that cannot touch has its distances to conflict at ``-FAR`` and times -1. Values
    are clipped into ``[low, high]``."""
    B, N = s.shape
    x, y, c, sn = fleet.poses_cs(s) if frames is None else frames
    vx, vy = v * c, v * sn
    if order is None:
        order = np.argsort(relevance(fleet, s, x, y, present), axis=-1, kind="stable")[:, :, :N - 1]
    kk = min(k, N - 1)
    j = order[:, :, :kk]  # (B, N, kk)
    bi = np.arange(B)[:, None, None]
    ii = np.arange(N)[None, :, None]
    s_own_c = fleet.s_conflict[bi, ii, j]
    s_oth_c = fleet.s_conflict[bi, j, ii]
    none = np.isnan(s_own_c)
    d_own = np.where(none, -O.FAR, s_own_c - s[:, :, None])
    d_oth = np.where(none, -O.FAR, s_oth_c - s[bi, j])
    own_kin = Kin(x[:, :, None], y[:, :, None], vx[:, :, None], vy[:, :, None], v[:, :, None], 0.0, 0.0, 0.0)
    oth_kin = Kin(x[bi, j], y[bi, j], vx[bi, j], vy[bi, j], v[bi, j], 0.0, 0.0, 0.0)
    seen = present[bi, j]
    ttc = np.minimum(time_to_collision(own_kin, oth_kin, ARRAY), ttc_cap)
    dist = np.hypot(oth_kin.x - own_kin.x, oth_kin.y - own_kin.y)
    vo, vt = v[:, :, None], v[bi, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_own = np.where(d_own < 0, -1.0, np.where(vo > 1e-9, np.minimum(d_own / np.where(vo > 1e-9, vo, 1.0), ttc_cap), ttc_cap))
        t_oth = np.where(d_oth < 0, -1.0, np.where(vt > 1e-9, np.minimum(d_oth / np.where(vt > 1e-9, vt, 1.0), ttc_cap), ttc_cap))
    obs = np.zeros((B, N, observation_size(k)))
    d_first = d_own[:, :, 0] if kk else np.full((B, N), -O.FAR)
    obs[:, :, :O.OWN_SIZE] = np.stack((x, y, vx, vy, v, a, d_first, fleet.s_clear - s), axis=-1)
    block = np.stack((oth_kin.x, oth_kin.y, oth_kin.vx, oth_kin.vy, vt, a[bi, j], d_oth, seen.astype(float),
                      np.where(seen, dist, O.FAR), np.where(seen, ttc, ttc_cap), t_own, t_oth), axis=-1)
    obs[:, :, O.OWN_SIZE:O.OWN_SIZE + BLOCK * kk] = block.reshape(B, N, BLOCK * kk)
    if k > kk:  # padding slots
        pad = np.zeros(BLOCK)
        pad[O.DISTANCE - O.OWN_SIZE], pad[O.TTC - O.OWN_SIZE] = O.FAR, ttc_cap
        pad[O.OWN_TIME_TO_CONFLICT - O.OWN_SIZE] = pad[O.OTHER_TIME_TO_CONFLICT - O.OWN_SIZE] = -1.0
        obs[:, :, O.OWN_SIZE + BLOCK * kk:] = np.tile(pad, k - kk)
    obs = obs.astype(np.float32)
    np.maximum(obs, low, out=obs)
    return np.minimum(obs, high, out=obs)


def observation_bounds(cfg: WorldConfig, extent_m: float, max_speed: float, max_accel: float,
                       k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` float32 of an observation with ``k`` slots (the two-vehicle env's bounds
    per entry, the block repeated)."""
    pos = extent_m + 10.0
    dmax = pos * 3
    own = [(-pos, pos), (-pos, pos), (-max_speed, max_speed), (-max_speed, max_speed), (0, max_speed),
           (-max_accel, max_accel), (-dmax, dmax), (-dmax, dmax)]
    other = own[:7] + [(0, 1)]
    rel = [(0, O.FAR), (0, cfg.ttc_cap_s), (-1, cfg.ttc_cap_s), (-1, cfg.ttc_cap_s)]
    b = np.array(own + (other + rel) * k, dtype=np.float32)
    return b[:, 0].copy(), b[:, 1].copy()


# -- the one-step look-ahead (eq15-eq17) ---------------------------------------------------


def lookahead(path: Path, accelerations: np.ndarray, cap: float, s_clear: float, dt: float,
              s, v, a_prev, axis: int) -> Kin:
    """Post-decision kinematics of a vehicle on ``path`` for each of its ``accelerations``
    from ``k`` states ``(s, v, a_prev)`` (arrays (k,)), shaped to broadcast into ``(k, n_ego,
    n_target)`` bimatrices (``axis=0``: ``(k, n, 1)``; ``axis=1``: ``(k, 1, m)``). Per state
    the plain constant-acceleration motion where no action reaches a stop or the cap within
    the step, else :func:`envs.kinematics.advance` (the same numbers either way)."""
    acc = np.asarray(accelerations, dtype=float)
    s, v = np.asarray(s, dtype=float)[:, None], np.asarray(v, dtype=float)[:, None]
    lo, hi = float(acc.min()), float(acc.max())
    plain = (v + lo * dt >= 0.0) & (v + hi * dt <= cap)
    ds, v1 = v * dt + 0.5 * acc * dt ** 2, v + acc * dt
    if not plain.all():
        ds_adv, v_adv = advance(v, acc[None, :], dt, cap, ARRAY)
        ds, v1 = np.where(plain, ds, ds_adv), np.where(plain, v1, v_adv)
    s1 = s + ds
    x, y, h = path.poses(s1)
    block = (x, y, v1 * np.cos(h), v1 * np.sin(h), v1, s_clear - s1)
    cols = [q[:, :, None] if axis == 0 else q[:, None, :] for q in block]
    a = acc[None, :, None] if axis == 0 else acc[None, None, :]
    ap = np.asarray(a_prev, dtype=float)[:, None, None]
    return Kin(cols[0], cols[1], cols[2], cols[3], cols[4], a, ap, cols[5])
