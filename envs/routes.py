"""Routes on a junction: every movement of the four-arm intersection and of the roundabout,
and the conflict of every pair of routes.

A route is written ``APPROACH:MOVEMENT``: ``APPROACH`` is the arm a vehicle comes from
(``S``, ``N``, ``E``, ``W``) and ``MOVEMENT`` one of ``left``, ``straight``, ``right``;
each is a :class:`envs.geometry.Path` by arc length from the start of its approach road.
Traffic keeps right. Dimensions come from :class:`aseq_marl.model.config.WorldConfig`:
lane width ``w``, ``approach_length_m`` and ``exit_length_m``, and at the roundabout
``ring_radius_m`` and ``ring_entry_radius_m``.

**Intersection** (``world.layout = "intersection"``; centre at the origin, x east, y north,
box ``|x|, |y| <= w``). Written for the south arm and turned by quarter turns (exactly: no
rounding) for the others. From the south a vehicle drives north in the lane ``x = +w/2``:

* ``straight`` — one straight line through the box to the north exit;
* ``left`` — a quarter circle of radius ``1.5 w`` around ``(-w, -w)`` into the westbound
  lane ``y = +w/2``;
* ``right`` — a quarter circle of radius ``0.5 w`` around ``(w, -w)`` into the eastbound
  lane ``y = -w/2``.

The paper's ego is ``S:straight`` and its target ``N:left``: the same segments as
:class:`envs.world.IntersectionWorld`'s paths, bit for bit.

**Roundabout** (``world.layout = "roundabout"``, :class:`envs.world.RoundaboutWorld`'s
dimensions): counter-clockwise circulation, so from an arm ``right`` is the first exit,
``straight`` the second and ``left`` the third. The paper's ego is ``S:straight`` and its
target ``N:left``.

**Conflicts** (:meth:`Junction.conflict`): two routes conflict when footprints on them can
overlap. The kind is

* ``following`` — they share the approach lane from its start (a queue; a rear-end collision
  is a collision), and the conflict point is where they part (or, for one route with itself,
  where it leaves the box);
* ``merging`` — they join a shared stretch after their starts (the same exit lane, or the same
  part of the ring); the conflict point is where the shared stretch begins;
* ``crossing`` — their centre lines cross; the conflict point is the first crossing along the
  first route (:func:`envs.geometry.conflict_point`, as the two-vehicle world has it).

A shared stretch is given as arc-length intervals on both routes, so a car-following model
reads the gap along it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aseq_marl.model.config import WorldConfig
from aseq_marl.model.ops import ARRAY as _ARRAY
from envs.geometry import Arc, Line, Path, conflict_point, rectangle_gap, square_region

APPROACHES = ("S", "E", "N", "W")
"""the arms, counter-clockwise from the south (the order of their quarter turns)"""
MOVEMENTS = ("left", "straight", "right")
ROUTES = tuple(f"{a}:{m}" for a in ("S", "N", "E", "W") for m in MOVEMENTS)
"""every route name: 12 movements"""
CONFLICT_KINDS = ("crossing", "merging", "following")


class RouteError(ValueError):
    """A route name that is not ``APPROACH:MOVEMENT``."""


def parse_route(name: object) -> tuple[str, str]:
    """``"S:straight"`` -> ``("S", "straight")``; :class:`RouteError` naming the text otherwise."""
    if not isinstance(name, str) or name.count(":") != 1:
        raise RouteError(f"route {name!r} must read APPROACH:MOVEMENT, e.g. 'S:straight' "
                         f"(APPROACH one of S, N, E, W; MOVEMENT one of {', '.join(MOVEMENTS)})")
    arm, move = name.split(":")
    if arm not in APPROACHES:
        raise RouteError(f"route {name!r}: approach {arm!r} is not one of S, N, E, W")
    if move not in MOVEMENTS:
        raise RouteError(f"route {name!r}: movement {move!r} is not one of {', '.join(MOVEMENTS)}")
    return arm, move


def exit_arm(name: str) -> str:
    """The arm a route leaves by (right-hand traffic: ``S:left`` leaves west)."""
    arm, move = parse_route(name)
    turn = {"right": 1, "straight": 2, "left": 3}[move]
    return APPROACHES[(APPROACHES.index(arm) + turn) % 4]


@dataclass(frozen=True)
class Conflict:
    """How two routes ``a`` and ``b`` meet (:meth:`Junction.conflict`)."""

    kind: str
    """``crossing``, ``merging`` or ``following``"""
    point: tuple[float, float]
    """the conflict point (m)"""
    s_a: float
    """arc length of the conflict point along ``a`` (m)"""
    s_b: float
    """arc length of the conflict point along ``b`` (m)"""
    shared_a: tuple[float, float] | None = None
    """the stretch of ``a`` that ``b`` drives too (arc lengths on ``a``, m), None when they only cross"""
    shared_b: tuple[float, float] | None = None
    """the same stretch on ``b``"""
    stretches: tuple = ()
    """every stretch both drive, in order along ``a``, as ``((lo_a, hi_a), (lo_b, hi_b))``: two
    left turns at the roundabout share two parts of the ring"""


# -- the intersection -----------------------------------------------------------


def _quarter(p: tuple[float, float], k: int) -> tuple[float, float]:
    """``p`` turned by ``k`` quarter turns counter-clockwise (exact)."""
    x, y = p
    for _ in range(k % 4):
        x, y = -y, x
    return (x, y)


def _turned(seg, k: int):
    if isinstance(seg, Line):
        return Line(_quarter(seg.start, k), _quarter(seg.end, k))
    return Arc(center=_quarter(seg.center, k), radius=seg.radius, theta0=seg.theta0 + k * math.pi / 2, sweep=seg.sweep)


def intersection_route(cfg: WorldConfig, name: str) -> Path:
    """The path of route ``name`` at the four-arm intersection (module docstring)."""
    arm, move = parse_route(name)
    w, L, E = cfg.lane_width_m, cfg.approach_length_m, cfg.exit_length_m
    start = (w / 2, -w - L)
    if move == "straight":
        segs = [Line(start, (w / 2, w + E))]
    elif move == "left":
        segs = [Line(start, (w / 2, -w)), Arc(center=(-w, -w), radius=1.5 * w, theta0=0.0, sweep=math.pi / 2),
                Line((-w, w / 2), (-w - E, w / 2))]
    else:
        segs = [Line(start, (w / 2, -w)), Arc(center=(w, -w), radius=0.5 * w, theta0=math.pi, sweep=-math.pi / 2),
                Line((w, -w / 2), (w + E, -w / 2))]
    k = APPROACHES.index(arm)
    return Path([_turned(s, k) for s in segs] if k else segs)


# -- the roundabout ---------------------------------------------------------------


def _rotate(p: tuple[float, float], beta: float) -> tuple[float, float]:
    c, s = math.cos(beta), math.sin(beta)
    return (c * p[0] - s * p[1], s * p[0] + c * p[1])


def _rotated(seg, beta: float):
    if isinstance(seg, Line):
        return Line(_rotate(seg.start, beta), _rotate(seg.end, beta))
    return Arc(center=_rotate(seg.center, beta), radius=seg.radius, theta0=seg.theta0 + beta, sweep=seg.sweep)


_ARM_ANGLE = {"S": 0.0, "E": math.pi / 2, "N": math.pi, "W": 3 * math.pi / 2}
"""rotation of each roundabout arm from the south arm (rad)"""


def roundabout_route(cfg: WorldConfig, name: str) -> Path:
    """The path of route ``name`` at the roundabout (:class:`envs.world.RoundaboutWorld`)."""
    parse_route(name)
    w, R, r = cfg.lane_width_m, cfg.ring_radius_m, cfg.ring_entry_radius_m
    # the south arm's entry curve: centre (w/2 + r, y_c) with |centre| = R + r (tangent to the ring)
    cx = w / 2 + r
    y_c = -math.sqrt((R + r) ** 2 - cx ** 2)
    phi = math.atan2(y_c, cx)  # polar angle (on the ring) where the entry curve joins it; < 0
    entry = [Line((w / 2, y_c - cfg.approach_length_m), (w / 2, y_c)),
             Arc(center=(cx, y_c), radius=r, theta0=math.pi, sweep=phi)]
    exit_ = [Arc(center=(-cx, y_c), radius=r, theta0=-phi, sweep=phi),
             Line((-w / 2, y_c), (-w / 2, y_c - cfg.exit_length_m))]
    b_in, b_out = _ARM_ANGLE[name.split(":")[0]], _ARM_ANGLE[exit_arm(name)]
    theta_in = phi + b_in  # where the entry joins the ring
    theta_out = math.pi - phi + b_out  # where the exit leaves it
    sweep = (theta_out - theta_in) % (2 * math.pi)
    return Path([_rotated(s, b_in) for s in entry]
                + [Arc(center=(0.0, 0.0), radius=R, theta0=theta_in, sweep=sweep)]
                + [_rotated(s, b_out) for s in exit_])


def _disc(radius: float):
    """The disc ``hypot(x, y) <= radius`` around the origin, as ``inside(x, y) -> bool array``."""
    def inside(x, y):
        return np.hypot(x, y) <= radius + 1e-9
    return inside


# -- the junction ----------------------------------------------------------------


class Junction:
    """The routes of one layout and their conflicts.

    Parameters
    ----------
    cfg : the world's config; ``cfg.layout`` picks the intersection or the roundabout
    """

    def __init__(self, cfg: WorldConfig | None = None):
        self.cfg = cfg = cfg or WorldConfig()
        self.layout = cfg.layout
        w = cfg.lane_width_m
        if cfg.layout == "roundabout":
            self.half_box = cfg.ring_radius_m + w / 2
            self.inside = _disc(self.half_box)
            self._route = roundabout_route
        else:
            self.half_box = w
            self.inside = square_region(w)
            self._route = intersection_route
        self._paths: dict[str, Path] = {}

    def path(self, route: str) -> Path:
        """The :class:`Path` of ``route`` (built once)."""
        if route not in self._paths:
            self._paths[route] = self._route(self.cfg, route)
        return self._paths[route]

    @property
    def routes(self) -> dict[str, Path]:
        """Every route's path, by name."""
        return {r: self.path(r) for r in ROUTES}

    def conflict(self, a: str, b: str, length_m: tuple[float, float] = (4.5, 4.5),
                 width_m: tuple[float, float] = (1.8, 1.8)) -> Conflict | None:
        """How routes ``a`` and ``b`` meet, or None when footprints of the given sizes on them
        can never overlap (module docstring: the kinds)."""
        return _conflict(self, a, b, tuple(length_m), tuple(width_m))


def _project(path: Path, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point ``(x, y)``, the nearest point of ``path``: ``(s, dist, (cos h, sin h))``,
    its arc length (m), the distance to it (m) and the path's heading there."""
    best_d = np.full(x.shape, np.inf)
    best_s = np.zeros(x.shape)
    for i, seg in enumerate(path.segments):
        if isinstance(seg, Line):
            c, s = seg.cos, seg.sin
            t = np.clip((x - seg.start[0]) * c + (y - seg.start[1]) * s, 0.0, seg.length)
        else:
            ang = np.arctan2(y - seg.center[1], x - seg.center[0])
            turn = 1.0 if seg.sweep > 0 else -1.0
            local = (turn * (ang - seg.theta0)) % (2 * math.pi)
            # beyond the arc's end: the nearer end
            past = local > abs(seg.sweep)
            local = np.where(past & (local - abs(seg.sweep) > (2 * math.pi - local)), 0.0, np.minimum(local, abs(seg.sweep)))
            t = local * seg.radius
        px, py, _ = seg.pose(t, _ARRAY)
        d = np.hypot(px - x, py - y)
        better = d < best_d
        best_d = np.where(better, d, best_d)
        best_s = np.where(better, path.starts[i] + t, best_s)
    _, _, h = path.poses(best_s)
    return best_s, best_d, (np.cos(h), np.sin(h))


_STEP_M = 0.05
"""sampling step along a path to find shared stretches and touching footprints (m)"""


def _shared(pa: Path, pb: Path) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """The stretches of ``pa`` that lie on ``pb`` in the same direction, each with the same
    stretch on ``pb``, in order along ``pa`` (empty: none)."""
    s = np.arange(0.0, pa.length + _STEP_M / 2, _STEP_M)
    x, y, h = pa.poses(s)
    sb, d, (cb, snb) = _project(pb, x, y)
    on = (d < 1e-6) & (np.cos(h) * cb + np.sin(h) * snb > 0.999)
    idx = np.flatnonzero(on)
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else []
    return [((float(s[r[0]]), float(s[r[-1]])), (float(sb[r[0]]), float(sb[r[-1]]))) for r in runs if r.size >= 2]


def _touch(pa: Path, pb: Path, length_m, width_m, junction: Junction) -> bool:
    """Can footprints on the two paths overlap near the junction (within reach of its box)?"""
    reach = junction.half_box + 2 * max(length_m) + 2.0

    def near(p: Path):
        s = np.arange(0.0, p.length + _STEP_M / 2, _STEP_M)
        x, y, h = p.poses(s)
        keep = (np.abs(x) <= reach) & (np.abs(y) <= reach)
        return x[keep], y[keep], np.cos(h[keep]), np.sin(h[keep])

    xa, ya, ca, sa = (v[:, None] for v in near(pa))
    xb, yb, cb, sb = (v[None, :] for v in near(pb))
    if not xa.size or not xb.size:
        return False
    gap = rectangle_gap(xa, ya, ca, sa, xb, yb, cb, sb, length_m[0] / 2, width_m[0] / 2, length_m[1] / 2,
                        width_m[1] / 2, ops=_ARRAY)
    return bool((gap <= 0.0).any())


def _conflict(junction: Junction, a: str, b: str, length_m, width_m) -> Conflict | None:
    cache = junction.__dict__.setdefault("_conflicts", {})
    key = (a, b, length_m, width_m)
    if key in cache:
        return cache[key]
    pa, pb = junction.path(a), junction.path(b)
    out = None
    if a == b:
        s = pa.project_region_exit(junction.inside)
        x, y, _ = pa.pose(s)
        out = Conflict("following", (x, y), s, s, (0.0, pa.length), (0.0, pb.length),
                       (((0.0, pa.length), (0.0, pb.length)),))
    else:
        runs = _shared(pa, pb)
        shared = runs[0] if runs else None
        try:
            cx, cy, sa, sb = conflict_point(pa, pb)
        except ValueError:
            cx = None
        if shared is not None and shared[0][0] == 0.0 and shared[1][0] == 0.0:
            # the same approach lane: they part where the shared stretch ends
            sa_, sb_ = shared[0][1], shared[1][1]
            if cx is not None and abs(sa - sa_) < 1.0:
                sa_, sb_ = sa, sb
            x, y, _ = pa.pose(sa_)
            out = Conflict("following", (x, y), sa_, sb_, shared[0], shared[1], tuple(runs))
        elif shared is not None:
            sa_, sb_ = shared[0][0], shared[1][0]
            if cx is not None and abs(sa - sa_) < 1.0:  # the exact merge point where the geometry finds it
                sa_, sb_ = sa, sb
            x, y, _ = pa.pose(sa_)
            out = Conflict("merging", (x, y), sa_, sb_, shared[0], shared[1], tuple(runs))
        elif cx is not None:
            out = Conflict("crossing", (cx, cy), sa, sb)
        elif _touch(pa, pb, length_m, width_m, junction):
            # footprints touch without the centre lines crossing: the closest approach
            s = np.arange(0.0, pa.length + _STEP_M / 2, _STEP_M)
            x, y, _ = pa.poses(s)
            sb_all, d, _ = _project(pb, x, y)
            i = int(np.argmin(d))
            out = Conflict("crossing", (float(x[i]), float(y[i])), float(s[i]), float(sb_all[i]))
    if out is not None and out.kind == "crossing" and not _touch(pa, pb, length_m, width_m, junction):
        out = None
    cache[key] = out
    return out


def conflicting_routes(cfg: WorldConfig, route: str) -> list[str]:
    """The routes (other than ``route`` itself) that conflict with ``route``, in :data:`ROUTES` order."""
    j = Junction(cfg)
    return [r for r in ROUTES if r != route and j.conflict(route, r) is not None]
