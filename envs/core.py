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
* :func:`entry_and_clear` and :meth:`Fleet.cleared` — entering and clearing the junction;
* :func:`observe` — the fixed-size observation: the vehicle's own state, then its ``K``
  most relevant others (:func:`relevance`), padded, with a presence flag;
* :func:`lookahead` — the post-decision kinematics of every action of a vehicle (the game's
  one-step look-ahead, eq15–eq17).

The PettingZoo env with any number of vehicles (:mod:`envs.traffic`) is a batch of one;
with two vehicles on the paper's routes it equals the two-vehicle env transition by
transition (``tests/envs/test_core_reference.py``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from aseq_marl.model.config import VehicleConfig, WorldConfig
from aseq_marl.model.ops import ARRAY, SCALAR
from aseq_marl.model.payoffs import Kin, time_to_collision
from envs import observation as O
from envs.geometry import Arc, Line, Path, rectangle_gap
from envs.kinematics import advance
from envs.routes import ROUTES, Junction

KINDS = ("none", "crossing", "merging", "following")
"""conflict kinds of a pair of vehicles (:attr:`Fleet.kind` indexes this); see :mod:`envs.routes`"""
NO_CONFLICT = np.nan
"""the conflict arc length of a pair of vehicles whose footprints can never touch"""
MAX_STRETCHES = 2
"""the most shared stretches one pair of routes has (two left turns at the roundabout)"""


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
        self.M = M
        self.joins = np.full((R, max(M - 1, 1)), np.inf)
        start = np.zeros((R, M))
        is_arc = np.zeros((R, M), dtype=bool)
        # a line: origin (x0, y0) and heading cos/sin; an arc: centre, radius, theta0, turn, quarter
        p = np.zeros((7, R, M))
        for r, path in enumerate(paths):
            self.joins[r, :len(path.segments) - 1] = path.starts[1:-1]
            for m, seg in enumerate(path.segments):
                start[r, m] = path.starts[m]
                if isinstance(seg, Line):
                    p[:4, r, m] = (seg.start[0], seg.start[1], seg.cos, seg.sin)
                else:
                    is_arc[r, m] = True
                    p[:, r, m] = (seg.center[0], seg.center[1], seg.radius, seg.theta0, 0.0, seg.turn, seg.quarter)
        self.any_arc = bool(is_arc.any())
        # segment (r, m) at flat index r * M + m
        self._p_flat = [q.reshape(-1) for q in p]
        self._start_flat = start.reshape(-1)
        self._arc_flat = is_arc.reshape(-1)

    def poses_cs(self, route: np.ndarray, s: np.ndarray):
        """``(x, y, cos h, sin h)`` of vehicles on routes ``route`` (int array) at arc lengths
        ``s`` (same shape)."""
        s = np.asarray(s, dtype=float)
        joins = self.joins[route]
        m = (s >= joins[..., 0]).astype(np.int64)
        for q in range(1, joins.shape[-1]):
            m += s >= joins[..., q]
        flat = route * self.M + m
        ls = s - self._start_flat[flat]
        p0, p1, p2, p3 = (self._p_flat[q][flat] for q in range(4))
        x, y = p0 + p2 * ls, p1 + p3 * ls
        if not self.any_arc:
            return x, y, p2, p3
        arc = self._arc_flat[flat]
        if arc.any():
            f, la = flat[arc], ls[arc]
            rad = self._p_flat[2][f]
            theta = self._p_flat[3][f] + self._p_flat[5][f] * la / rad
            x[arc] = self._p_flat[0][f] + rad * np.cos(theta)
            y[arc] = self._p_flat[1][f] + rad * np.sin(theta)
            h = theta + self._p_flat[6][f]
            p2, p3 = p2.copy(), p3.copy()
            p2[arc], p3[arc] = np.cos(h), np.sin(h)
        return x, y, p2, p3

    def poses(self, route: np.ndarray, s: np.ndarray):
        """``(x, y, heading)``: :meth:`poses_cs` with the heading angle."""
        x, y, c, sn = self.poses_cs(route, s)
        return x, y, np.arctan2(sn, c)


def route_table(junction: Junction) -> RouteTable:
    """The :class:`RouteTable` of every route of ``junction`` (:data:`envs.routes.ROUTES` order),
    built once per junction."""
    if "_route_table" not in junction.__dict__:
        junction.__dict__["_route_table"] = RouteTable([junction.path(r) for r in ROUTES])
    return junction.__dict__["_route_table"]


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

    @classmethod
    def build(cls, cfg: WorldConfig, junction: Junction, routes: list[list[str]],
              vehicles: list[list[VehicleConfig]]) -> "Fleet":
        """The fleet of ``len(routes)`` episodes: ``routes[b][i]`` is vehicle i's route name and
        ``vehicles[b][i]`` its :class:`VehicleConfig`; shorter episodes are padded."""
        B, N = len(routes), max(len(r) for r in routes)
        table = route_table(junction)
        index = {r: k for k, r in enumerate(ROUTES)}
        shape = (B, N)
        f = {k: np.zeros(shape) for k in ("half_length", "half_width", "cap", "reach", "spin", "half_diag",
                                          "s_entry", "s_clear")}
        route = np.zeros(shape, dtype=np.int64)
        present = np.zeros(shape, dtype=bool)
        s_conf = np.full((B, N, N), NO_CONFLICT)
        kind = np.zeros((B, N, N), dtype=np.int64)
        shared = np.full((MAX_STRETCHES, 3, B, N, N), np.nan)
        for b, (ep_routes, ep_cfgs) in enumerate(zip(routes, vehicles)):
            for i, (r, vc) in enumerate(zip(ep_routes, ep_cfgs)):
                path = junction.path(r)
                route[b, i], present[b, i] = index[r], True
                f["half_length"][b, i], f["half_width"][b, i] = vc.length_m / 2, vc.width_m / 2
                f["cap"][b, i], f["reach"][b, i] = vc.max_speed_mps, vc.reach_mps2(cfg.dt_s)
                f["half_diag"][b, i] = math.hypot(vc.length_m, vc.width_m) / 2
                f["spin"][b, i] = footprint_spin(path, vc)
                f["s_entry"][b, i], f["s_clear"][b, i] = entry_and_clear(path, junction.inside, vc.length_m)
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
        return cls(cfg, table, route, present, s_conflict=s_conf, kind=kind, shared=shared, **f)

    ROWS = ("route", "present", "half_length", "half_width", "cap", "reach", "spin", "half_diag", "s_entry", "s_clear")
    """the per-vehicle arrays (B, N); :attr:`s_conflict`, :attr:`kind` and :attr:`shared` are per pair"""

    def assign(self, slots: np.ndarray, other: "Fleet", rows: np.ndarray) -> None:
        """Put ``other``'s episodes ``rows`` into this fleet's episodes ``slots`` (a batched
        kernel's reset; both fleets on one route table, ``other`` no wider than this one)."""
        n = other.route.shape[1]
        for name in self.ROWS:
            dst = getattr(self, name)
            dst[slots] = 0
            dst[slots, :n] = getattr(other, name)[rows]
        self.s_conflict[slots] = np.nan
        self.s_conflict[slots, :n, :n] = other.s_conflict[rows]
        self.kind[slots] = 0
        self.kind[slots, :n, :n] = other.kind[rows]
        self.shared[:, :, slots] = np.nan
        self.shared[:, :, slots, :n, :n] = other.shared[:, :, rows]

    @classmethod
    def empty(cls, cfg: WorldConfig, junction: Junction, batch_size: int, n: int) -> "Fleet":
        """A fleet of ``batch_size`` episodes of ``n`` slots holding no vehicle yet (:meth:`assign`)."""
        shape = (batch_size, n)
        f = {k: np.zeros(shape) for k in cls.ROWS if k not in ("route", "present")}
        f["reach"][:] = np.inf
        return cls(cfg, route_table(junction), np.zeros(shape, dtype=np.int64), np.zeros(shape, dtype=bool),
                   s_conflict=np.full((batch_size, n, n), np.nan), kind=np.zeros((batch_size, n, n), dtype=np.int64),
                   shared=np.full((MAX_STRETCHES, 3, batch_size, n, n), np.nan), **f)

    def poses_cs(self, s: np.ndarray):
        """``(x, y, cos h, sin h)`` of every vehicle at arc lengths ``s`` (B, N)."""
        return self.routes.poses_cs(self.route, s)

    def cleared(self, s: np.ndarray) -> np.ndarray:
        """Whose rear has left the junction (at arc lengths ``s``)."""
        return s >= self.s_clear


# -- the actuator and the kinematics (eq1-eq4) ------------------------------------


def applied(a_prev, command, reach):
    """The acceleration a jerk-limited actuator applies for ``command`` after ``a_prev`` (m/s^2):
    ``clip(command, a_prev - reach, a_prev + reach)`` with ``reach = J dt``, the command itself
    where ``reach`` is inf (no limit). Floats or arrays."""
    if isinstance(command, np.ndarray) or isinstance(a_prev, np.ndarray) or isinstance(reach, np.ndarray):
        limited = np.asarray(reach) != np.inf
        if not limited.any():
            return command
        return np.where(limited, np.clip(command, np.asarray(a_prev) - reach, np.asarray(a_prev) + reach), command)
    if reach == math.inf:
        return command
    return min(max(command, a_prev - reach), a_prev + reach)


def settled(v, accel, reach, cap):
    """The acceleration a jerk-limited actuator goes on from after a step that ended at speed
    ``v`` under ``accel``: 0 once braking has stopped the vehicle or accelerating brought it to
    its ``cap`` (its brakes hold it still; its speed is held), else ``accel``; without a limit
    (``reach`` inf) the command itself, the paper's model. Floats or arrays."""
    if isinstance(v, np.ndarray) or isinstance(accel, np.ndarray) or isinstance(reach, np.ndarray):
        rest = ((v <= 0.0) & (accel < 0.0)) | ((v >= cap) & (accel > 0.0))
        return np.where((np.asarray(reach) != np.inf) & rest, 0.0, accel)
    if reach == math.inf:
        return accel
    return 0.0 if (v <= 0.0 and accel < 0.0) or (v >= cap and accel > 0.0) else accel


def move(fleet: Fleet, s, v, a, accel, live, dt: float):
    """``(s, v, a)`` after one step of ``dt`` under the applied ``accel`` for the ``live``
    vehicles (the others keep their state ``s, v, a``), eq1–eq4."""
    ds, v_new = advance(v, accel, dt, fleet.cap, ARRAY)
    s1 = np.where(live, s + ds, s)
    v1 = np.where(live, v_new, v)
    return s1, v1, np.where(live, settled(v1, accel, fleet.reach, fleet.cap), a)


def entry_and_clear(path: Path, inside, length_m: float) -> tuple[float, float]:
    """``(s_entry, s_clear)`` of a vehicle of ``length_m`` on ``path``: its front reaches the
    region ``inside`` at ``s_entry`` and its rear leaves it for the last time at ``s_clear``."""
    return path.project_region_entry(inside) - length_m / 2, path.project_region_exit(inside) + length_m / 2


def footprint_spin(path: Path, vc: VehicleConfig) -> float:
    """No point of a footprint on ``path`` moves faster than this many times its centre (the
    footprint turns with the path's tangent): ``1 + half-diagonal x the largest curvature``."""
    curv = max((1.0 / seg.radius for seg in path.segments if isinstance(seg, Arc)), default=0.0)
    return 1.0 + math.hypot(vc.length_m, vc.width_m) / 2 * curv


# -- the swept collision test ------------------------------------------------------

SCALAR_TAIL = 16
"""When at most this many pairs of :func:`swept_pairs`' conservative advancement are still
undecided, they are finished one at a time by :func:`advance_to_contact` from where the array
loop left them (one numpy iteration costs as much as dozens of scalar ones): the same steps,
so the same answers."""


def travel(v0, a0, v1, a1, dt: float, ops=ARRAY):
    """The most two vehicles close in within a step of ``dt`` at speeds ``v0, v1`` and
    accelerations ``a0, a1`` (m): the swept test's quick rejection subtracts it from the
    centre distance. It only grows with the accelerations."""
    return v0 * dt + 0.5 * ops.maximum(a0, 0.0) * dt * dt + v1 * dt + 0.5 * ops.maximum(a1, 0.0) * dt * dt


def speed_bound(v0, a, cap, dt: float, ops=ARRAY):
    """The larger end speed of a step (speed is monotone within it): bounds the speed in it."""
    return ops.maximum(v0, ops.minimum(ops.maximum(v0 + a * dt, 0.0), cap))


def advance_to_contact(gap_at, s0, v0, a0, cap0, s1, v1, a1, cap1, bound: float, tau: float, gap: float,
                       dt: float, tol: float) -> bool:
    """The conservative advancement of one pair (floats) from time ``tau`` of the step, where
    the separating-axis gap is ``gap``: ``gap_at(s0, s1)`` gives the gap at arc lengths
    ``s0, s1``; ``bound`` bounds the speed of any footprint point (m/s). True at a contact."""
    while gap > 0.0:
        if gap > bound * (dt - tau):
            return False  # no contact possible before the step ends
        tau = min(tau + max(gap, tol) / bound, dt)
        ds0, _ = advance(v0, a0, tau, cap0, SCALAR)
        ds1, _ = advance(v1, a1, tau, cap1, SCALAR)
        gap = gap_at(s0 + ds0, s1 + ds1)
    return True


def swept_pairs(gap_at, s0, v0, a, cap, spin, dt: float, cfg: WorldConfig, gap=None, scalar_gap_at=None) -> np.ndarray:
    """Do the footprints of each pair overlap at any time of the coming step? (bool (P,))

    The pairs' states are arrays ``(2, P)`` (row 0 one vehicle, row 1 the other): arc lengths
    ``s0``, speeds ``v0``, the accelerations ``a`` both hold over the step (the exact motion
    of :func:`envs.kinematics.advance`), speed caps ``cap`` and footprint spins ``spin``
    (:func:`footprint_spin`; arrays or floats). ``gap_at(s, rows)`` is the separating-axis gap
    of pairs ``rows`` at arc lengths ``s`` (2, len(rows)); ``gap`` the gap at the start if known.
    With ``world.collision_check``:

    * ``"swept"`` (default) — conservative advancement: the separating-axis gap ``g`` is a lower
      bound on the distance between the footprints, and no footprint point moves faster than a
      known bound ``V``, so no contact happens within ``g / V``; the test jumps ahead by
      ``max(g, collision_tolerance_m) / V`` until the footprints overlap or the step ends. No
      overlap deeper than ``collision_tolerance_m`` is missed, however fast the vehicles move.
      The last :data:`SCALAR_TAIL` pairs finish in :func:`advance_to_contact` when
      ``scalar_gap_at(row, s0, s1)`` (floats) is given.
    * ``"substeps"`` — only the poses at ``collision_substeps`` evenly spaced times in
      ``(0, dt]`` are checked; a graze between them is missed.

    Callers skip pairs that :func:`travel` rules out first (the quick rejection).
    """
    P = s0.shape[1]
    rows = np.arange(P)
    cap0, cap1 = (np.broadcast_to(np.asarray(c, dtype=float), (P,)) for c in cap)

    def at(tau, live):
        ds0, _ = advance(v0[0, live], a[0, live], tau, cap0[live], ARRAY)
        ds1, _ = advance(v0[1, live], a[1, live], tau, cap1[live], ARRAY)
        return gap_at(np.stack((s0[0, live] + ds0, s0[1, live] + ds1)), live)

    if cfg.collision_check == "substeps":
        n = cfg.collision_substeps
        hit = np.zeros(P, dtype=bool)
        for m in range(1, n + 1):
            hit |= at(dt * m / n, rows) <= 0.0
        return hit
    gap = gap_at(s0, rows) if gap is None else gap
    bound = speed_bound(v0[0], a[0], cap0, dt) * spin[0] + speed_bound(v0[1], a[1], cap1, dt) * spin[1]
    bound = np.broadcast_to(bound, (P,))
    tol = cfg.collision_tolerance_m
    hit = gap <= 0.0
    live = np.flatnonzero(~hit & ~(gap > bound * dt))
    tail = SCALAR_TAIL if scalar_gap_at is not None else 0
    if live.size > tail:
        # overlapping at the step's end: the advancement is bound to reach a contact (it stops
        # early only when no contact is possible before the end), so decide those at once
        end = at(dt, live) <= 0.0
        hit[live[end]] = True
        live = live[~end]
    g, tau = gap[live], np.zeros(live.size)
    while live.size:
        if live.size <= tail:
            args = zip(live.tolist(), *(x[live].tolist() for x in (s0[0], v0[0], a[0], cap0, s0[1], v0[1], a[1], cap1,
                                                                     bound)), tau.tolist(), g.tolist())
            hit[live] = [advance_to_contact(lambda p, q, r=row: scalar_gap_at(r, p, q), *rest, dt, tol)
                         for row, *rest in args]
            break
        t = np.minimum(tau + np.maximum(g, tol) / bound[live], dt)
        g = at(t, live)
        touching = g <= 0.0
        hit[live[touching]] = True
        go_on = ~touching & ~(g > bound[live] * (dt - t))
        live, g, tau = live[go_on], g[go_on], t[go_on]
    return hit


@functools.lru_cache(maxsize=None)
def pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i, j)`` of every pair ``i < j`` of ``n`` vehicles (built once per ``n``; read-only)."""
    i, j = (q.astype(np.int64) for q in np.triu_indices(n, 1))
    i.flags.writeable = j.flags.writeable = False
    return i, j


def swept_route_pairs(table: RouteTable, route, s0, v0, a, halves, cap, spin, dt: float, cfg: WorldConfig,
                      gap) -> np.ndarray:
    """:func:`swept_pairs` of pairs of vehicles on the routes ``route`` (2, P) of ``table``, with
    footprint half sizes ``halves`` (half-length and half-width of row 0, then row 1; arrays (P,))
    and the gap at the start ``gap``; the last pairs finish one at a time on the paths' scalar poses."""
    def gap_at(ss, rows):
        xx, yy, cc, ssn = table.poses_cs(route[:, rows], ss)
        return rectangle_gap(xx[0], yy[0], cc[0], ssn[0], xx[1], yy[1], cc[1], ssn[1], *(h[rows] for h in halves),
                             ops=ARRAY)

    path_a, path_b = ([table.paths[r] for r in rr.tolist()] for rr in route)
    hla, hwa, hlb, hwb = (h.tolist() for h in halves)  # Python floats, as the scalar tail computes

    def scalar_gap_at(row, p, q):
        pa, pb = path_a[row].pose_cs(p), path_b[row].pose_cs(q)
        return rectangle_gap(pa[0], pa[1], pa[3], pa[4], pb[0], pb[1], pb[3], pb[4], hla[row], hwa[row], hlb[row],
                             hwb[row])

    return swept_pairs(gap_at, s0, v0, a, cap, spin, dt, cfg, gap, scalar_gap_at)


def swept_collision(fleet: Fleet, s, v, accel, live, dt: float, frames=None) -> np.ndarray:
    """``(B, N, N)`` bool: do footprints i and j overlap at any time of the coming step?

    Every pair of ``live`` vehicles at ``s, v`` (B, N) under the held accelerations ``accel``:
    the quick rejection (the centres end further apart than touching distance however both
    move, :func:`travel`), then :func:`swept_pairs` on the rest. ``frames``: the vehicles'
    ``(x, y, cos h, sin h)`` (B, N) at ``s`` (:meth:`Fleet.poses_cs`), if known: poses are a
    function of the arc length alone, so the pairs read theirs from it (the same numbers)."""
    B, N = s.shape
    hit = np.zeros((B, N, N), dtype=bool)
    pi, pj = pairs(N)
    # routes whose footprints can never touch (no conflict, envs.routes) are skipped
    b, k = np.nonzero(live[:, pi] & live[:, pj] & (fleet.kind[:, pi, pj] != 0))
    if not b.size:
        return hit
    i, j = pi[k], pj[k]
    X, Y, C, SN = fleet.poses_cs(s) if frames is None else frames
    # the quick rejection reads only what it needs of every candidate pair; the rest is gathered for the near ones
    near = (np.hypot(X[b, i] - X[b, j], Y[b, i] - Y[b, j]) - travel(v[b, i], accel[b, i], v[b, j], accel[b, j], dt)
            <= fleet.half_diag[b, i] + fleet.half_diag[b, j])
    if not near.any():
        return hit
    b, i, j = b[near], i[near], j[near]
    s0, v0, a = np.stack((s[b, i], s[b, j])), np.stack((v[b, i], v[b, j])), np.stack((accel[b, i], accel[b, j]))
    route = np.stack((fleet.route[b, i], fleet.route[b, j]))
    halves = (fleet.half_length[b, i], fleet.half_width[b, i], fleet.half_length[b, j], fleet.half_width[b, j])
    gap = rectangle_gap(X[b, i], Y[b, i], C[b, i], SN[b, i], X[b, j], Y[b, j], C[b, j], SN[b, j], *halves, ops=ARRAY)
    found = swept_route_pairs(fleet.routes, route, s0, v0, a, halves, (fleet.cap[b, i], fleet.cap[b, j]),
                              (fleet.spin[b, i], fleet.spin[b, j]), dt, fleet.cfg, gap)
    hit[b[found], i[found], j[found]] = True
    hit[b[found], j[found], i[found]] = True
    return hit


# -- observation -----------------------------------------------------------------------


BLOCK = O.SIZE - O.OWN_SIZE
"""entries per other vehicle in an observation: other x .. other time to conflict (12)"""


def observation_size(k: int) -> int:
    """Length of an observation with ``k`` other-vehicle slots."""
    return O.OWN_SIZE + BLOCK * k


def time_to_point(d, v, cap: float, ops=ARRAY):
    """Time to a point ``d`` ahead along the path at speed ``v`` (s): -1 once past it, at most
    ``cap``, the cap when stopped."""
    return ops.where(d < 0, -1.0, ops.where(v > 1e-9, ops.minimum(d / ops.maximum(v, 1e-9), cap), cap))


def observation_entries(own, other, present, cap: float, ops=ARRAY):
    """The 20 entries of the two-vehicle observation (:mod:`envs.observation`), floats or arrays.

    ``own`` and ``other`` are ``(x, y, cos h, sin h, v, a, to_conflict, to_clear)`` of the
    observing vehicle and of the other (``to_clear`` of the other is not read); ``present``:
    whether the other is on the map (else distance :data:`envs.observation.FAR`, TTC at the
    cap). Entries 0-7 describe the observing vehicle, 8-19 the other one and the pair."""
    xo, yo, co, so, vo, ao, d_own, clear = own
    xt, yt, ct, st, vt, at, d_oth, _ = other
    vx, vy, ux, uy = vo * co, vo * so, vt * ct, vt * st
    ttc = ops.minimum(time_to_collision(Kin(xo, yo, vx, vy, vo, 0.0, 0.0, 0.0), Kin(xt, yt, ux, uy, vt, 0.0, 0.0, 0.0),
                                        ops), cap)
    dist = ops.hypot(xt - xo, yt - yo)
    return (xo, yo, vx, vy, vo, ao, d_own, clear,
            xt, yt, ux, uy, vt, at, d_oth, ops.where(present, 1.0, 0.0),
            ops.where(present, dist, O.FAR), ops.where(present, ttc, cap),
            time_to_point(d_own, vo, cap, ops), time_to_point(d_oth, vt, cap, ops))


def relevance(fleet: Fleet, s, x, y, alive, who: np.ndarray | None = None) -> np.ndarray:
    """``(B, N, N)`` sort key of vehicle j for vehicle i (smaller: more relevant).

    The nearest conflict first: a vehicle j that conflicts with i's route and has not passed
    the conflict point together with i ranks by the centre-to-centre distance; a vehicle with
    no conflict ahead follows (``1e4 +`` the distance); an absent one comes after all present
    ones (``2e4 +`` its index); i itself is last (inf). ``who`` (B, M): the rows of these
    vehicles i only (``(B, M, N)``, the same numbers as those rows of the whole)."""
    B, N = s.shape
    if who is None:
        xi, yi, si, s_conf = x[:, :, None], y[:, :, None], s[:, :, None], fleet.s_conflict
        s_conf_t = np.swapaxes(fleet.s_conflict, 1, 2)
    else:
        sel = (np.arange(B)[:, None], who)
        xi, yi, si, s_conf = x[sel][:, :, None], y[sel][:, :, None], s[sel][:, :, None], fleet.s_conflict[sel]
        s_conf_t = np.swapaxes(fleet.s_conflict, 1, 2)[sel]
    dist = np.hypot(x[:, None, :] - xi, y[:, None, :] - yi)
    d_own = s_conf - si
    d_oth = s_conf_t - s[:, None, :]
    active = ~np.isnan(s_conf) & ~((d_own < 0) & (d_oth < 0))
    key = np.where(active, dist, 1e4 + dist)
    key = np.where(alive[:, None, :], key, 2e4 + np.arange(N)[None, None, :])
    if who is None:
        key[:, np.arange(N), np.arange(N)] = np.inf
    else:
        key[np.arange(B)[:, None], np.arange(who.shape[1])[None, :], who] = np.inf
    return key


def observe(fleet: Fleet, s, v, a, present, k: int, ttc_cap: float, low: np.ndarray, high: np.ndarray,
            order: np.ndarray | None = None, frames=None, who: np.ndarray | None = None) -> np.ndarray:
    """Observations ``(B, N, 8 + 12 k)`` float32 of every vehicle: its own entries 0-7 of
    :mod:`envs.observation`, then per other slot the entries 8-19 of the two-vehicle layout
    (:func:`observation_entries`).

    ``present`` (B, N): whether each vehicle is seen as on the map (its last state stays
    visible with ``OTHER_PRESENT = 0``, distance :data:`envs.observation.FAR` and TTC at the
    cap once it has left). ``order`` (B, N, N-1): the others of each vehicle, most relevant
    first (default: :func:`relevance`); the first ``k`` fill the slots, and slots beyond the
    others are padding (zeros, not present, ``FAR``, TTC at the cap, times -1). The own
    distance to conflict (entry 6) is to the conflict point with the first slot's vehicle.
    A pair that cannot touch has its distances to conflict at ``-FAR`` and times -1. Values
    are clipped into ``[low, high]``. ``who`` (B, M): observe only these vehicles (the result is
    then ``(B, M, D)``; ``order``, if given, is theirs)."""
    B, N = s.shape
    x, y, c, sn = fleet.poses_cs(s) if frames is None else frames
    ii = np.broadcast_to(np.arange(N)[None, :], (B, N)) if who is None else np.asarray(who)
    M = ii.shape[1]
    bi = np.arange(B)[:, None, None]
    if order is None:
        key = relevance(fleet, s, x, y, present, who=ii)
        order = np.argsort(key, axis=-1, kind="stable")[:, :, :N - 1]
    kk = min(k, N - 1)
    j = order[:, :, :max(kk, 1)] if N > 1 else np.zeros((B, M, 1), dtype=np.int64)
    own_sel = (np.arange(B)[:, None], ii)
    ii = ii[:, :, None]
    s_own_c, s_oth_c = fleet.s_conflict[bi, ii, j], fleet.s_conflict[bi, j, ii]
    none = np.isnan(s_own_c)
    d_own = np.where(none, -O.FAR, s_own_c - s[own_sel][:, :, None])
    d_oth = np.where(none, -O.FAR, s_oth_c - s[bi, j])
    zero = np.zeros(j.shape)
    own = tuple(np.broadcast_to(q[own_sel][:, :, None], j.shape) for q in (x, y, c, sn, v, a)) + (
        d_own, np.broadcast_to((fleet.s_clear - s)[own_sel][:, :, None], j.shape))
    other = (x[bi, j], y[bi, j], c[bi, j], sn[bi, j], v[bi, j], a[bi, j], d_oth, zero)
    cols = observation_entries(own, other, present[bi, j], ttc_cap)
    obs = np.empty((B, M, observation_size(k)))
    for e in range(O.OWN_SIZE):
        obs[:, :, e] = cols[e][:, :, 0]
    if N == 1:
        obs[:, :, O.OWN_TO_CONFLICT] = -O.FAR
    for e in range(BLOCK):
        obs[:, :, O.OWN_SIZE + e:O.OWN_SIZE + BLOCK * kk:BLOCK] = cols[O.OWN_SIZE + e][:, :, :kk]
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


@dataclass(frozen=True)
class ActionSet:
    """A vehicle's actions and what the look-ahead needs of them, computed once."""

    acc: np.ndarray
    """the accelerations (m/s^2)"""
    lo: float
    hi: float
    a_dt: np.ndarray
    """``acc * dt`` (m/s)"""
    half_a_dt2: np.ndarray
    """``0.5 * acc * dt^2`` (m)"""

    @classmethod
    def of(cls, accelerations, dt: float) -> "ActionSet":
        acc = np.asarray(accelerations, dtype=float)
        return cls(acc, float(acc.min()), float(acc.max()), acc * dt, 0.5 * acc * dt ** 2)


def post_decision(path: Path, actions: ActionSet, cap: float, s_clear: float, dt: float, s, v) -> np.ndarray:
    """``(x, y, vx, vy, v, remaining)`` one step after each of ``actions`` from arc length ``s``
    and speed ``v`` on ``path`` (eq1–eq4): floats give ``(6, n)``, column arrays ``(k, 1)`` give
    ``(6, k, n)``. The plain constant-acceleration motion where no action reaches a stop or the
    cap within the step, else :func:`envs.kinematics.advance` (the same numbers either way)."""
    plain = (v + actions.lo * dt >= 0.0) & (v + actions.hi * dt <= cap)
    ds, v1 = v * dt + actions.half_a_dt2, v + actions.a_dt
    if not (plain if isinstance(plain, bool) else plain.all()):
        ds_adv, v_adv = advance(v, actions.acc, dt, cap, ARRAY)
        ds, v1 = np.where(plain, ds, ds_adv), np.where(plain, v1, v_adv)
    s1 = s + ds
    if s1.ndim == 1:
        x, y, h = path.poses(s1)
    else:
        x, y, h = (q.reshape(s1.shape) for q in path.poses(s1.ravel()))  # 1-D: the poses' one-segment fast path
    return np.stack((x, y, v1 * np.cos(h), v1 * np.sin(h), v1, s_clear - s1))


def lookahead(path: Path, actions: ActionSet, cap: float, s_clear: float, dt: float,
              s, v, a_prev, axis: int) -> Kin:
    """Post-decision kinematics (:func:`post_decision`) of a vehicle on ``path`` for each of its
    ``actions`` from ``k`` states ``(s, v, a_prev)`` (arrays (k,)), shaped to broadcast into
    ``(k, n_ego, n_target)`` bimatrices (``axis=0``: ``(k, n, 1)``; ``axis=1``: ``(k, 1, m)``)."""
    block = post_decision(path, actions, cap, s_clear, dt, np.asarray(s, dtype=float)[:, None],
                          np.asarray(v, dtype=float)[:, None])
    cols = block[:, :, :, None] if axis == 0 else block[:, :, None, :]
    acc = actions.acc
    a = acc[None, :, None] if axis == 0 else acc[None, None, :]
    ap = np.asarray(a_prev, dtype=float)[:, None, None]
    return Kin(cols[0], cols[1], cols[2], cols[3], cols[4], a, ap, cols[5])
