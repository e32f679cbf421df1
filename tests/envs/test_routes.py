"""Routes on a junction: names, paths, and the conflict of every pair."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aseq_marl.model.config import WorldConfig
from envs.routes import ROUTES, Junction, RouteError, conflicting_routes, exit_arm, parse_route
from envs.world import IntersectionWorld, RoundaboutWorld

LAYOUTS = ("intersection", "roundabout")


def test_twelve_routes_and_their_exits():
    assert len(ROUTES) == 12 == len(set(ROUTES))
    assert exit_arm("S:straight") == "N" and exit_arm("S:left") == "W" and exit_arm("S:right") == "E"
    assert exit_arm("N:left") == "E" and exit_arm("E:right") == "N" and exit_arm("W:left") == "N"


@pytest.mark.parametrize("bad", ["S", "S:", "X:left", "S:uturn", "S:left:1", 3, None, "s:left"])
def test_bad_route_names_are_refused_by_name(bad):
    with pytest.raises(RouteError, match="route"):
        parse_route(bad)


@pytest.mark.parametrize("layout,world", [("intersection", IntersectionWorld), ("roundabout", RoundaboutWorld)])
def test_the_papers_paths_are_two_routes_bit_for_bit(layout, world):
    cfg = WorldConfig(layout=layout)
    j, w = Junction(cfg), world(cfg)
    assert j.path("S:straight").segments == w.paths["ego"].segments
    assert j.path("N:left").segments == w.paths["target"].segments
    c = j.conflict("S:straight", "N:left")
    assert (c.s_a, c.s_b) == (w.s_conflict["ego"], w.s_conflict["target"])
    assert c.kind == ("crossing" if layout == "intersection" else "merging")


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_route_starts_on_its_arm_enters_the_junction_and_keeps_right(layout):
    cfg = WorldConfig(layout=layout)
    j = Junction(cfg)
    heading_in = {"S": math.pi / 2, "N": -math.pi / 2, "E": math.pi, "W": 0.0}
    for r in ROUTES:
        p = j.path(r)
        x, y, h = p.pose(0.0)
        assert math.isclose(math.cos(h), math.cos(heading_in[r[0]]), abs_tol=1e-9)
        # right-hand traffic: the lane is to the right of the road's centre line
        right = (math.sin(h), -math.cos(h))
        assert x * right[0] + y * right[1] == pytest.approx(cfg.lane_width_m / 2, abs=1e-9)
        inside = j.inside(*p.poses(np.linspace(0, p.length, 2000))[:2])
        assert inside.any() and not inside[0] and not inside[-1]


def test_intersection_conflict_kinds():
    j = Junction(WorldConfig())
    kind = lambda a, b: (j.conflict(a, b) or type("none", (), {"kind": None})).kind  # noqa: E731
    assert kind("S:straight", "S:left") == "following"  # one approach lane: a queue
    assert kind("S:straight", "S:straight") == "following"
    assert kind("S:straight", "E:straight") == "crossing"
    assert kind("S:straight", "E:right") == "merging"  # both leave north
    assert kind("S:left", "E:straight") == "merging"  # both leave west
    assert kind("S:straight", "N:straight") is None  # opposite lanes, apart
    assert kind("S:right", "N:right") is None
    c = j.conflict("S:left", "E:straight")
    lo, hi = c.shared_a
    assert lo == pytest.approx(c.s_a, abs=0.1) and hi == pytest.approx(j.path("S:left").length, abs=0.1)
    # conflicts are symmetric: the same point seen from either route
    for a in ROUTES:
        for b in ROUTES:
            ca, cb = j.conflict(a, b), j.conflict(b, a)
            assert (ca is None) == (cb is None), (a, b)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_route_conflicts_with_some_but_not_all(layout):
    cfg = WorldConfig(layout=layout)
    for r in ROUTES:
        n = len(conflicting_routes(cfg, r))
        assert 4 <= n <= 10, (r, n)
