"""Path geometry, the conflict point and oriented-rectangle overlap (envs.geometry)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from aseq_marl.model.config import WorldConfig
from envs.geometry import (
    Arc,
    Line,
    Path,
    conflict_point,
    rectangle_corners,
    rectangle_gap,
    rectangles_overlap,
)
from envs.world import IntersectionWorld

WORLD = IntersectionWorld()


def angle_diff(a: float, b: float) -> float:
    """|a - b| modulo 2 pi, in [0, pi]."""
    d = (a - b) % (2 * math.pi)
    return min(d, 2 * math.pi - d)


# -- conflict point -----------------------------------------------------------

@pytest.mark.parametrize("lane_width", [2.0, 3.5, 6.0])
def test_conflict_point_lies_on_both_paths(lane_width):
    world = IntersectionWorld(WorldConfig(lane_width_m=lane_width))
    pe, pt = world.paths["ego"], world.paths["target"]
    x, y, s_e, s_t = conflict_point(pe, pt)
    for path, s in ((pe, s_e), (pt, s_t)):
        px, py, _ = path.pose(s)
        assert math.hypot(px - x, py - y) < 1e-6
    # and it is where the geometry says: the ego's lane x = w/2 meets the target's
    # quarter circle (x - w)^2 + (y - w)^2 = (1.5 w)^2 below its centre: y = w - sqrt(2) w
    assert x == pytest.approx(lane_width / 2, abs=1e-9)
    assert y == pytest.approx(lane_width * (1 - math.sqrt(2)), abs=1e-9)
    assert world.conflict_xy == (x, y)
    assert world.s_conflict == {"ego": s_e, "target": s_t}


def test_conflict_point_is_the_first_crossing():
    # a straight line crossing a U-shaped path twice: the earlier crossing along p
    p = Path([Line((0.0, -10.0), (0.0, 10.0))])
    q = Path([Line((-5.0, 5.0), (5.0, 5.0)), Line((5.0, 5.0), (5.0, -5.0)), Line((5.0, -5.0), (-5.0, -5.0))])
    x, y, s_p, s_q = conflict_point(p, q)
    assert (x, y) == pytest.approx((0.0, -5.0))
    assert s_p == pytest.approx(5.0)
    assert s_q == pytest.approx(25.0)


def test_paths_that_do_not_cross_raise():
    p = Path([Line((0.0, 0.0), (10.0, 0.0))])
    q = Path([Line((0.0, 1.0), (10.0, 1.0))])
    with pytest.raises(ValueError, match="do not cross"):
        conflict_point(p, q)


def test_line_arc_intersection_both_roots():
    # a horizontal line through a full-circle-ish arc hits it twice; the first along the line wins
    p = Path([Line((-10.0, 0.0), (10.0, 0.0))])
    q = Path([Arc(center=(0.0, 0.0), radius=2.0, theta0=-math.pi / 2, sweep=1.5 * math.pi)])
    x, y, s_p, s_q = conflict_point(p, q)
    assert (x, y) == pytest.approx((-2.0, 0.0), abs=1e-9)
    assert s_p == pytest.approx(8.0)
    assert s_q == pytest.approx(3.0 * math.pi, abs=1e-9)  # 270 deg of arc (3 pi / 2) at radius 2


# -- paths ---------------------------------------------------------------------

@pytest.mark.parametrize("agent", ["ego", "target"])
def test_poses_are_continuous_at_segment_joins(agent):
    path = WORLD.paths[agent]
    for a, b in zip(path.segments, path.segments[1:]):
        xa, ya, ha = a.pose(a.length)
        xb, yb, hb = b.pose(0.0)
        assert math.hypot(xa - xb, ya - yb) < 1e-9
        assert angle_diff(ha, hb) < 1e-9  # tangent-continuous (G1), headings equal mod 2 pi
    for s in path.starts[1:-1]:
        for eps in (1e-6, 1e-3):
            x0, y0, h0 = path.pose(s - eps)
            x1, y1, h1 = path.pose(s + eps)
            assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(2 * eps, rel=1e-3)
            assert angle_diff(h0, h1) < 10 * eps


def test_target_path_turns_left_into_the_eastbound_lane():
    w = WORLD.cfg.lane_width_m
    path = WORLD.paths["target"]
    x0, y0, h0 = path.pose(0.0)
    x1, y1, h1 = path.pose(path.length)
    assert (x0, y0) == pytest.approx((-w / 2, w + WORLD.cfg.approach_length_m))
    assert angle_diff(h0, -math.pi / 2) < 1e-12  # southbound
    assert (x1, y1) == pytest.approx((w + WORLD.cfg.exit_length_m, -w / 2))
    assert angle_diff(h1, 0.0) < 1e-12  # eastbound
    arc = path.segments[1]
    assert arc.length == pytest.approx(1.5 * w * math.pi / 2)
    assert path.length == pytest.approx(sum(seg.length for seg in path.segments))


def test_pose_beyond_the_ends_extends_the_end_segments():
    path = WORLD.paths["target"]
    x, y, h = path.pose(-10.0)
    x0, y0, _ = path.pose(0.0)
    assert (x, y) == pytest.approx((x0, y0 + 10.0))  # backwards along the southbound line
    x, y, h = path.pose(path.length + 5.0)
    x1, y1, _ = path.pose(path.length)
    assert (x, y) == pytest.approx((x1 + 5.0, y1))


@given(st.lists(st.floats(-60.0, 260.0), min_size=1, max_size=30), st.sampled_from(["ego", "target"]))
def test_vectorised_poses_equal_scalar_pose(ss, agent):
    path = WORLD.paths[agent]
    assert path.length < 260.0  # the strategy reaches past both ends
    x, y, h = path.poses(np.array(ss))
    assert x.shape == y.shape == h.shape == (len(ss),)
    for i, s in enumerate(ss):
        px, py, ph = path.pose(s)
        assert x[i] == pytest.approx(px, abs=1e-9)
        assert y[i] == pytest.approx(py, abs=1e-9)
        assert h[i] == pytest.approx(ph, abs=1e-12)


@given(st.floats(-60.0, 260.0), st.sampled_from(["ego", "target"]))
def test_pose_cs_gives_the_heading_cosine_and_sine(s, agent):
    path = WORLD.paths[agent]
    x, y, h, c, sn = path.pose_cs(s)
    assert (x, y, h) == path.pose(s)
    assert c == pytest.approx(math.cos(h), abs=1e-15)
    assert sn == pytest.approx(math.sin(h), abs=1e-15)


def test_path_segments_must_join():
    with pytest.raises(ValueError, match="do not join"):
        Path([Line((0.0, 0.0), (1.0, 0.0)), Line((2.0, 0.0), (3.0, 0.0))])
    with pytest.raises(ValueError, match="at least one segment"):
        Path([])


def test_box_entry_and_exit():
    w = WORLD.half_box
    path = WORLD.paths["ego"]
    assert path.project_box_entry(w) == pytest.approx(WORLD.cfg.approach_length_m, abs=0.011)
    assert path.project_box_exit(w) == pytest.approx(WORLD.cfg.approach_length_m + 2 * w, abs=0.011)
    # cleared = rear out of the box
    assert WORLD.s_clear["ego"] == pytest.approx(path.project_box_exit(w) + WORLD.cfg.ego.length_m / 2)
    far = Path([Line((100.0, 100.0), (110.0, 100.0))])
    with pytest.raises(ValueError, match="never enters"):
        far.project_box_exit(w)


# -- rectangle overlap ----------------------------------------------------------

SQ = ((2.0, 2.0), (2.0, 2.0))  # two 2 m x 2 m squares (half-size 1)
CAR = ((4.5, 4.5), (1.8, 1.8))


@pytest.mark.parametrize("a, b, sizes, expected", [
    ((0, 0, 0), (1.0, 0.5, 0.3), CAR, True),                         # overlapping
    ((0, 0, 0), (10.0, 0.0, 0.0), CAR, False),                       # separated along x
    ((0, 0, 0), (0.0, 1.81, 0.0), CAR, False),                       # side by side, 1 cm apart
    ((0, 0, 0), (0.0, 1.8, 0.0), CAR, True),                         # side by side, touching
    ((3, -2, 1.1), (3, -2, 1.1), CAR, True),                         # identical
    ((0, 0, 0), (4.0, 0.0, 0.0), SQ, False),                         # squares 2 m apart
    ((0, 0, 0), (2.0, 0.0, 0.0), SQ, True),                          # squares touching edges
    ((0, 0, 0), (2.0, 2.0, 0.0), SQ, True),                          # squares touching corners
    # a square rotated 45 deg whose corner touches the other's edge: corner at 1 + sqrt(2) - sqrt(2) = 1
    # (1e-9 inside: exact touching is a matter of the last bit of cos/sin(pi/4))
    ((0, 0, 0), (1 + math.sqrt(2) - 1e-9, 0.0, math.pi / 4), SQ, True),
    ((0, 0, 0), (1 + math.sqrt(2) + 1e-6, 0.0, math.pi / 4), SQ, False),
    # diagonal: the rotated square's edge faces the corner (1, 1); they touch at
    # d = 1 + 1/sqrt(2) along each axis. Only the rotated square's axes separate them,
    # so a test that used the first rectangle's axes alone would call this an overlap.
    ((0, 0, 0), (1 + 1 / math.sqrt(2) + 1e-6, 1 + 1 / math.sqrt(2) + 1e-6, math.pi / 4), SQ, False),
    ((0, 0, 0), (1 + 1 / math.sqrt(2) - 1e-3, 1 + 1 / math.sqrt(2) - 1e-3, math.pi / 4), SQ, True),
    # crossing at right angles, like the ego and the turning target at the conflict point
    ((1.75, -1.45, math.pi / 2), (1.75 + 3.0, -1.45, 0.0), CAR, True),
    ((1.75, -1.45, math.pi / 2), (1.75 + 3.2, -1.45, 0.0), CAR, False),
])
def test_rectangles_overlap_known_cases(a, b, sizes, expected):
    assert rectangles_overlap(a, b, *sizes) is expected
    assert rectangles_overlap(b, a, (sizes[0][1], sizes[0][0]), (sizes[1][1], sizes[1][0])) is expected


def _clip_area(p: np.ndarray, q: np.ndarray) -> float:
    """Area of the intersection of convex polygons p and q (Sutherland–Hodgman),
    an independent reference for the separating-axis test."""
    out = [tuple(v) for v in p]
    n = len(q)
    for i in range(n):
        ax, ay = q[i]
        bx, by = q[(i + 1) % n]
        inside = lambda v: (bx - ax) * (v[1] - ay) - (by - ay) * (v[0] - ax) >= 0  # noqa: E731, B023 (used within the iteration)
        src, out = out, []
        for j in range(len(src)):
            cur, prev = src[j], src[j - 1]
            if inside(cur):
                if not inside(prev):
                    out.append(_cross(prev, cur, (ax, ay), (bx, by)))
                out.append(cur)
            elif inside(prev):
                out.append(_cross(prev, cur, (ax, ay), (bx, by)))
        if not out:
            return 0.0
    return 0.5 * abs(sum(out[k][0] * out[k - 1][1] - out[k - 1][0] * out[k][1] for k in range(len(out))))


def _cross(p1, p2, a, b):
    x1, y1 = p1
    x2, y2 = p2
    dx, dy = x2 - x1, y2 - y1
    ex, ey = b[0] - a[0], b[1] - a[1]
    den = ey * dx - ex * dy
    if abs(den) < 1e-12:  # the segment runs along the clip line (rounding made it "cross")
        return p1
    t = (ex * (y1 - a[1]) - ey * (x1 - a[0])) / den
    return (x1 + t * dx, y1 + t * dy)


def _polygon_distance(p: np.ndarray, q: np.ndarray) -> float:
    """Distance between disjoint convex polygons: min over vertex–edge pairs."""
    def seg_dist(v, a, b):
        ab, av = b - a, v - a
        t = np.clip(np.dot(av, ab) / np.dot(ab, ab), 0.0, 1.0)
        return float(np.linalg.norm(v - (a + t * ab)))
    best = math.inf
    for P, Q in ((p, q), (q, p)):
        for v in P:
            for i in range(len(Q)):
                best = min(best, seg_dist(v, Q[i], Q[(i + 1) % len(Q)]))
    return best


pose_st = st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(-math.pi, math.pi))
size_st = st.tuples(st.floats(0.5, 6.0), st.floats(0.3, 3.0))


@given(pose_st, pose_st, size_st, size_st)
def test_rectangles_overlap_matches_polygon_clipping(a, b, sa, sb):
    pa = rectangle_corners(*a, *sa)
    pb = rectangle_corners(*b, *sb)
    area = _clip_area(pa, pb)
    ca, sna, cb, snb = math.cos(a[2]), math.sin(a[2]), math.cos(b[2]), math.sin(b[2])
    gap = rectangle_gap(a[0], a[1], ca, sna, b[0], b[1], cb, snb, sa[0] / 2, sa[1] / 2, sb[0] / 2, sb[1] / 2)
    if abs(gap) < 1e-3:
        return  # (nearly) touching: a corner poking in 1e-6 deep has an area of ~1e-12
    overlap = rectangles_overlap(a, b, (sa[0], sb[0]), (sa[1], sb[1]))
    assert overlap == (gap <= 0)
    assert overlap == (area > 1e-9), (gap, area)
    if gap > 0:
        # the swept collision test relies on this: the gap never overstates the distance
        assert gap <= _polygon_distance(pa, pb) + 1e-9


def test_rectangle_corners_counter_clockwise():
    c = rectangle_corners(0.0, 0.0, 0.0, 4.0, 2.0)
    assert c.tolist() == [[2.0, 1.0], [-2.0, 1.0], [-2.0, -1.0], [2.0, -1.0]]
    c = rectangle_corners(1.0, 2.0, math.pi / 2, 4.0, 2.0)
    assert c[0] == pytest.approx([0.0, 4.0])


def test_rectangle_gap_on_arrays_matches_the_scalar_test():
    from aseq_marl.model.ops import ARRAY
    rng = np.random.default_rng(0)
    n = 200
    ax, ay, bx, by = rng.uniform(-6, 6, (4, n))
    ha, hb = rng.uniform(-math.pi, math.pi, (2, n))
    ca, sa, cb, sb = np.cos(ha), np.sin(ha), np.cos(hb), np.sin(hb)
    gaps = rectangle_gap(ax, ay, ca, sa, bx, by, cb, sb, 2.25, 0.9, 2.0, 0.8, ops=ARRAY)
    scalar = [rectangle_gap(*(float(v[k]) for v in (ax, ay, ca, sa, bx, by, cb, sb)), 2.25, 0.9, 2.0, 0.8)
              for k in range(n)]
    assert np.array_equal(gaps, np.array(scalar))
    assert (gaps <= 0).any() and (gaps > 0).any()


@pytest.mark.parametrize("agent", ["ego", "target"])
def test_poses_cs_equals_scalar_pose_cs_on_each_segment_and_across_joins(agent):
    """Arc lengths all on one segment take the fast path of Path.poses_cs, a mix takes
    the masked one; both equal the scalar pose_cs bit for bit, in any array shape."""
    path = WORLD.paths[agent]
    rng = np.random.default_rng(1)
    bounds = [-20.0, *path.starts[1:-1], path.length + 20.0]
    groups = [rng.uniform(lo, hi, (7, 3)) for lo, hi in zip(bounds, bounds[1:])]
    groups.append(rng.uniform(bounds[0], bounds[-1], (5, 4)))  # across joins
    groups.append(np.array(path.starts[1]))  # 0-d, on a join
    for s in groups:
        got = path.poses_cs(s)
        for k in np.ndindex(np.shape(s)):
            ref = path.pose_cs(float(np.asarray(s)[k]))
            assert tuple(float(np.asarray(g)[k]) for g in got) == (ref[0], ref[1], ref[3], ref[4])
    # a NaN among arc lengths on different segments: the others still get their own segment
    s = np.array([bounds[0] + 1.0, np.nan, bounds[-1] - 1.0])
    x, y, c, sn = path.poses_cs(s)
    for k in (0, 2):
        ref = path.pose_cs(float(s[k]))
        assert (x[k], y[k], c[k], sn[k]) == (ref[0], ref[1], ref[3], ref[4])


def test_arc_arc_crossing_tangent_and_coincident():
    """Arc–arc intersections in closed form (the roundabout's merges need them)."""
    from envs.geometry import _arc_arc
    # two unit circles 1 apart cross at (0.5, ±sqrt(3)/2); the upper point lies on both upper halves
    a = Arc(center=(0.0, 0.0), radius=1.0, theta0=0.0, sweep=math.pi)
    b = Arc(center=(1.0, 0.0), radius=1.0, theta0=0.0, sweep=math.pi)
    [(la, lb)] = _arc_arc(a, b)
    assert la == pytest.approx(math.pi / 3) and lb == pytest.approx(2 * math.pi / 3)
    # externally tangent circles touch once, at (1, 0)
    c = Arc(center=(2.0, 0.0), radius=1.0, theta0=math.pi / 2, sweep=math.pi)
    full = Arc(center=(0.0, 0.0), radius=1.0, theta0=-math.pi / 2, sweep=math.pi)
    [(la, lb)] = _arc_arc(full, c)
    assert la == pytest.approx(math.pi / 2) and lb == pytest.approx(math.pi / 2)
    # arcs of one circle meet where the later one starts on the earlier one; disjoint ones do not meet
    late = Arc(center=(0.0, 0.0), radius=1.0, theta0=0.0, sweep=math.pi)
    assert _arc_arc(full, late) == [(pytest.approx(math.pi / 2), 0.0)]
    far = Arc(center=(0.0, 0.0), radius=1.0, theta0=math.pi, sweep=math.pi / 4)
    assert _arc_arc(late, far) == [(pytest.approx(math.pi), 0.0)]
    assert _arc_arc(Arc((0.0, 0.0), 1.0, 0.0, 1.0), Arc((5.0, 0.0), 1.0, 0.0, 1.0)) == []
