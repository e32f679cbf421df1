"""Path geometry: straight lines, circular arcs, paths built from them, the
conflict point of two paths, and oriented-rectangle overlap.

Vehicles move along a :class:`Path` parametrised by arc length ``s`` (m).
Poses are evaluated with either math backend of :mod:`aseq_marl.model.ops`, so the
same code serves the env (one float) and the game look-ahead (arrays).
Beyond either end a path extends along its first/last segment, so a vehicle
that has left the map still has a well-defined pose.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from aseq_marl.model.ops import ARRAY, SCALAR


@dataclass(frozen=True)
class Line:
    """Straight segment from ``start`` to ``end`` (m)."""

    start: tuple[float, float]
    end: tuple[float, float]

    def __post_init__(self) -> None:
        # constant per segment: cache once, not on every pose (the env's hot path)
        h = math.atan2(self.end[1] - self.start[1], self.end[0] - self.start[0])
        object.__setattr__(self, "_length", math.dist(self.start, self.end))
        object.__setattr__(self, "_heading", h)
        object.__setattr__(self, "_cos", math.cos(h))
        object.__setattr__(self, "_sin", math.sin(h))

    @property
    def length(self) -> float:
        return self._length

    @property
    def heading(self) -> float:
        """Direction of travel (rad, from +x, counter-clockwise)."""
        return self._heading

    @property
    def cos(self) -> float:
        """Cosine of the heading (cached: every pose on the line uses this one value)."""
        return self._cos

    @property
    def sin(self) -> float:
        """Sine of the heading (cached)."""
        return self._sin

    def pose(self, ls, ops=SCALAR):
        """Pose ``(x, y, heading)`` at local arc length ``ls`` (m; may lie outside [0, length])."""
        return self.start[0] + self._cos * ls, self.start[1] + self._sin * ls, self._heading + 0.0 * ls

    def pose_cs(self, ls: float) -> tuple[float, float, float, float, float]:
        """Scalar pose with the heading's cosine and sine: ``(x, y, h, cos h, sin h)``."""
        c, s = self._cos, self._sin
        return self.start[0] + c * ls, self.start[1] + s * ls, self._heading, c, s


@dataclass(frozen=True)
class Arc:
    """Circular arc around ``center`` (m) of ``radius`` (m), from angle ``theta0``
    (rad, polar angle of the start point) sweeping ``sweep`` rad
    (positive: counter-clockwise = a left turn)."""

    center: tuple[float, float]
    radius: float
    theta0: float
    sweep: float

    def __post_init__(self) -> None:
        turn = 1.0 if self.sweep > 0 else -1.0
        object.__setattr__(self, "_turn", turn)
        object.__setattr__(self, "_quarter", turn * math.pi / 2)  # heading minus polar angle

    @property
    def length(self) -> float:
        return abs(self.sweep) * self.radius

    @property
    def turn(self) -> float:
        """+1 for a left (counter-clockwise) arc, -1 for a right one."""
        return self._turn

    @property
    def quarter(self) -> float:
        """Heading minus polar angle along the arc (rad): ``turn * pi / 2``."""
        return self._quarter

    def pose(self, ls, ops=SCALAR):
        theta = self.theta0 + self._turn * ls / self.radius
        x = self.center[0] + self.radius * ops.cos(theta)
        y = self.center[1] + self.radius * ops.sin(theta)
        return x, y, theta + self._quarter

    def pose_cs(self, ls: float) -> tuple[float, float, float, float, float]:
        """Scalar pose with the heading's cosine and sine: ``(x, y, h, cos h, sin h)``."""
        theta = self.theta0 + self._turn * ls / self.radius
        h = theta + self._quarter
        return (self.center[0] + self.radius * math.cos(theta), self.center[1] + self.radius * math.sin(theta),
                h, math.cos(h), math.sin(h))


Segment = Line | Arc


class Path:
    """A vehicle's pre-planned route: segments joined end to end, by arc length.

    Parameters
    ----------
    segments : the pieces in travel order; each must start where the last ended.
    """

    def __init__(self, segments: list[Segment]):
        if not segments:
            raise ValueError("a path needs at least one segment")
        self.segments = list(segments)
        self.starts = [0.0]
        for seg in self.segments:
            self.starts.append(self.starts[-1] + seg.length)
        self.length = self.starts[-1]
        self._joins = tuple(self.starts[1:-1])
        for a, b, s in zip(self.segments, self.segments[1:], self.starts[1:]):
            xa, ya, _ = a.pose(a.length)
            xb, yb, _ = b.pose(0.0)
            if math.hypot(xa - xb, ya - yb) > 1e-6:
                raise ValueError(f"path segments do not join at s={s:.3f} m: ({xa:.3f},{ya:.3f}) vs ({xb:.3f},{yb:.3f})")

    def pose(self, s: float) -> tuple[float, float, float]:
        """Pose ``(x, y, heading)`` at arc length ``s`` (float, m)."""
        i = bisect.bisect_right(self._joins, s)
        return self.segments[i].pose(s - self.starts[i], SCALAR)

    def pose_cs(self, s: float) -> tuple[float, float, float, float, float]:
        """:meth:`pose` plus the heading's cosine and sine, ``(x, y, h, cos h, sin h)``
        (the cosine and sine of a straight segment are cached)."""
        i = bisect.bisect_right(self._joins, s)
        return self.segments[i].pose_cs(s - self.starts[i])

    def poses(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`pose` for an array of arc lengths."""
        s = np.asarray(s, dtype=float)
        if len(self.segments) == 1:
            x, y, h = self.segments[0].pose(s - self.starts[0], ARRAY)
            return np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(h, dtype=float)
        if s.ndim == 1 and s.size:
            # the look-ahead's arc lengths lie within centimetres: usually one segment
            i0 = bisect.bisect_right(self._joins, float(s.min()))
            if i0 == bisect.bisect_right(self._joins, float(s.max())):
                x, y, h = self.segments[i0].pose(s - self.starts[i0], ARRAY)
                return np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.broadcast_to(h, s.shape) + 0.0
        x = np.empty_like(s)
        y = np.empty_like(s)
        h = np.empty_like(s)
        idx = np.searchsorted(self._joins, s, side="right")
        for i, seg in enumerate(self.segments):
            m = idx == i
            if m.any():
                xi, yi, hi = seg.pose(s[m] - self.starts[i], ARRAY)
                x[m], y[m], h[m] = xi, yi, hi
        return x, y, h

    def poses_cs(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`pose_cs` without the heading: ``(x, y, cos h, sin h)`` for an
        array of arc lengths (any shape). A straight segment's cosine and sine are its cached
        ones, as in the scalar :meth:`pose_cs`, so both agree to the last bit there."""
        s = np.asarray(s, dtype=float)
        if len(self.segments) == 1:
            seg = self.segments[0]
            x, y, h = seg.pose(s - self.starts[0], ARRAY)
            c, sn = (seg._cos, seg._sin) if isinstance(seg, Line) else (np.cos(h), np.sin(h))
            return x, y, np.full(s.shape, c), np.full(s.shape, sn)
        lo, hi = (float(s.min()), float(s.max())) if s.size else (math.nan, math.nan)
        if lo == lo and hi == hi:  # no NaN (a NaN min/max would hide where the others lie)
            # a planner's layer or a swept test's elements often lie on one segment: no masks then
            i0 = bisect.bisect_right(self._joins, lo)
            if i0 == bisect.bisect_right(self._joins, hi):
                seg = self.segments[i0]
                x, y, h = seg.pose(s - self.starts[i0], ARRAY)
                if isinstance(seg, Line):
                    return x, y, np.full(s.shape, seg._cos), np.full(s.shape, seg._sin)
                return x, y, np.cos(h), np.sin(h)
        x, y, c, sn = (np.empty(s.shape) for _ in range(4))
        idx = np.searchsorted(self._joins, s, side="right")
        for i, seg in enumerate(self.segments):  # each segment on the arc lengths that lie on it
            m = idx == i
            if not m.any():
                continue
            xi, yi, hi = seg.pose(s[m] - self.starts[i], ARRAY)
            x[m], y[m] = xi, yi
            if isinstance(seg, Line):
                c[m], sn[m] = seg._cos, seg._sin
            else:
                c[m], sn[m] = np.cos(hi), np.sin(hi)
        return x, y, c, sn

    def points(self, n: int = 200) -> np.ndarray:
        """``(n, 2)`` points along the path, for drawing."""
        x, y, _ = self.poses(np.linspace(0.0, self.length, n))
        return np.stack([x, y], axis=1)

    def extent(self) -> float:
        """Largest ``|x|`` or ``|y|`` the path reaches (m; an arc counts as its whole circle)."""
        out = 0.0
        for seg in self.segments:
            if isinstance(seg, Line):
                out = max(out, *map(abs, seg.start), *map(abs, seg.end))
            else:
                out = max(out, abs(seg.center[0]) + seg.radius, abs(seg.center[1]) + seg.radius)
        return out

    def _inside(self, inside, step: float) -> tuple[np.ndarray, np.ndarray]:
        s = np.arange(0.0, self.length + step, step)
        x, y, _ = self.poses(s)
        hit = inside(x, y)
        if not hit.any():
            raise ValueError("path never enters the intersection box")
        return s, hit

    def project_region_exit(self, inside, step: float = 0.01) -> float:
        """Arc length at which the path's reference point leaves the region
        ``inside(x, y) -> bool array`` for the last time (m, on a grid of ``step``)."""
        s, hit = self._inside(inside, step)
        return float(s[np.nonzero(hit)[0][-1]])

    def project_region_entry(self, inside, step: float = 0.01) -> float:
        """Arc length at which the path's reference point first enters the region (m)."""
        s, hit = self._inside(inside, step)
        return float(s[np.nonzero(hit)[0][0]])

    def project_box_exit(self, half_size: float, step: float = 0.01) -> float:
        """Arc length at which the path's reference point leaves the square
        ``|x|, |y| <= half_size`` for the last time (m)."""
        return self.project_region_exit(square_region(half_size), step)

    def project_box_entry(self, half_size: float, step: float = 0.01) -> float:
        """Arc length at which the path's reference point first enters the box (m)."""
        return self.project_region_entry(square_region(half_size), step)


def square_region(half_size: float):
    """The region ``|x|, |y| <= half_size`` (with 1e-9 m of slack), as ``inside(x, y) -> bool array``."""
    def inside(x, y):
        return (np.abs(x) <= half_size + 1e-9) & (np.abs(y) <= half_size + 1e-9)
    return inside


def _segment_intersections(a: Segment, b: Segment) -> list[tuple[float, float]]:
    """Local arc lengths ``(la, lb)`` where segments ``a`` and ``b`` cross."""
    if isinstance(a, Arc) and isinstance(b, Line):
        return [(la, lb) for lb, la in _segment_intersections(b, a)]
    if isinstance(a, Line) and isinstance(b, Line):
        (x1, y1), (x2, y2) = a.start, a.end
        (x3, y3), (x4, y4) = b.start, b.end
        den = (x1 - x2) * (y3 - y4) - (y1 - y2) * (x3 - x4)
        if abs(den) < 1e-12:
            return []
        t = ((x1 - x3) * (y3 - y4) - (y1 - y3) * (x3 - x4)) / den
        u = ((x1 - x3) * (y1 - y2) - (y1 - y3) * (x1 - x2)) / den
        if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
            return [(t * a.length, u * b.length)]
        return []
    if isinstance(a, Line) and isinstance(b, Arc):
        (x1, y1), (x2, y2) = a.start, a.end
        dx, dy = x2 - x1, y2 - y1
        fx, fy = x1 - b.center[0], y1 - b.center[1]
        qa = dx * dx + dy * dy
        qb = 2 * (fx * dx + fy * dy)
        qc = fx * fx + fy * fy - b.radius ** 2
        disc = qb * qb - 4 * qa * qc
        if disc < 0:
            return []
        out = []
        for t in {(-qb - math.sqrt(disc)) / (2 * qa), (-qb + math.sqrt(disc)) / (2 * qa)}:
            if not 0.0 <= t <= 1.0:
                continue
            px, py = x1 + t * dx, y1 + t * dy
            lb = _arc_local(b, px, py)
            if lb is not None:
                out.append((t * a.length, lb))
        return out
    return _arc_arc(a, b)


def _arc_arc(a: Arc, b: Arc, tol: float = 1e-9) -> list[tuple[float, float]]:
    """Local arc lengths where two arcs meet: the circle–circle intersection
    (tangent circles meet once, within ``tol`` m); for arcs of one circle, the first
    point of ``a`` on ``b`` (where they begin to overlap)."""
    dx, dy = b.center[0] - a.center[0], b.center[1] - a.center[1]
    d = math.hypot(dx, dy)
    if d < tol and abs(a.radius - b.radius) < tol:  # the same circle
        out = []
        xa, ya, _ = a.pose(0.0)
        lb = _arc_local(b, xa, ya)
        if lb is not None:
            out.append((0.0, lb))
        xb, yb, _ = b.pose(0.0)
        la = _arc_local(a, xb, yb)
        if la is not None:
            out.append((la, 0.0))
        return out
    if d < tol or d > a.radius + b.radius + tol or d < abs(a.radius - b.radius) - tol:
        return []
    along = (a.radius ** 2 - b.radius ** 2 + d * d) / (2 * d)
    h = math.sqrt(max(a.radius ** 2 - along ** 2, 0.0))
    mx, my = a.center[0] + along * dx / d, a.center[1] + along * dy / d
    out = []
    for sign in ((1.0,) if h < 1e-6 else (1.0, -1.0)):  # tangent: one point
        px, py = mx - sign * h * dy / d, my + sign * h * dx / d
        la, lb = _arc_local(a, px, py), _arc_local(b, px, py)
        if la is not None and lb is not None:
            out.append((la, lb))
    return out


def _arc_local(arc: Arc, px: float, py: float, tol: float = 1e-6) -> float | None:
    """Local arc length of point ``(px, py)`` on ``arc``, or None if it is not on it."""
    if abs(math.hypot(px - arc.center[0], py - arc.center[1]) - arc.radius) > max(tol, 1e-6):
        return None
    ang = math.atan2(py - arc.center[1], px - arc.center[0])
    turn = 1.0 if arc.sweep > 0 else -1.0
    d = (turn * (ang - arc.theta0)) % (2 * math.pi)
    if d <= abs(arc.sweep) + 1e-9:
        return d * arc.radius
    return None


def conflict_point(p: Path, q: Path) -> tuple[float, float, float, float]:
    """First crossing of two paths.

    Returns
    -------
    (x, y, s_p, s_q) : the point (m) and its arc length along each path (m).

    Raises
    ------
    ValueError if the paths do not cross.
    """
    best = None
    for i, a in enumerate(p.segments):
        for j, b in enumerate(q.segments):
            for la, lb in _segment_intersections(a, b):
                sp, sq = p.starts[i] + la, q.starts[j] + lb
                if best is None or sp < best[0]:
                    best = (sp, sq)
    if best is None:
        raise ValueError("the two paths do not cross")
    x, y, _ = p.pose(best[0])
    return x, y, best[0], best[1]


def rectangle_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """The 4 corners (counter-clockwise) of a rectangle centred at ``(x, y)``."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = length / 2, width / 2
    local = ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
    return np.array([(x + c * u - s * v, y + s * u + c * v) for u, v in local])


def rectangle_gap(ax, ay, ca, sa, bx, by, cb, sb, hla: float, hwa: float, hlb: float, hwb: float, ops=SCALAR):
    """Separating-axis gap of two oriented rectangles (m).

    Rectangle A is centred at ``(ax, ay)`` with heading cosine/sine ``ca, sa``
    and half-length/half-width ``hla, hwa``; likewise B. Returns the largest
    separation of the two projections over the four edge normals: ``> 0``
    means disjoint, and then the true distance between the rectangles is at
    least this much; ``<= 0`` means they overlap or touch, and ``-gap`` is the
    penetration depth. With ``ops=ARRAY`` the poses may be broadcastable
    arrays (every pair at once).
    """
    dx, dy = bx - ax, by - ay
    gaps = []
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = hla * abs(ca * ux + sa * uy) + hwa * abs(-sa * ux + ca * uy)
        rb = hlb * abs(cb * ux + sb * uy) + hwb * abs(-sb * ux + cb * uy)
        gaps.append(abs(dx * ux + dy * uy) - (ra + rb))
    return ops.largest(*gaps)


def rectangles_overlap(a: tuple[float, float, float], b: tuple[float, float, float],
                       length: tuple[float, float], width: tuple[float, float]) -> bool:
    """Separating-axis test for two oriented rectangles.

    ``a`` and ``b`` are poses ``(x, y, heading)``; ``length``/``width`` give each
    rectangle's size (m). Touching edges count as overlap.
    """
    ha, hb = a[2], b[2]
    return rectangle_gap(a[0], a[1], math.cos(ha), math.sin(ha), b[0], b[1], math.cos(hb), math.sin(hb),
                         length[0] / 2, width[0] / 2, length[1] / 2, width[1] / 2) <= 0.0
