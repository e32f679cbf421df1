"""Lawful traffic on the world core: IDM, the priority rule, and collisions among several vehicles."""

from __future__ import annotations

import numpy as np
import pytest

from aseq_marl.model.config import TrafficConfig, WorldConfig
from envs import core
from envs.drivers import COMMITTED_KEY, idm, lawful_accel, priority
from envs.routes import Junction

TC = TrafficConfig()
JUNCTIONS = {lay: Junction(WorldConfig(layout=lay)) for lay in ("intersection", "roundabout")}
DT = WorldConfig().dt_s


def start(routes, to_entry, speed, layout="intersection"):
    j = JUNCTIONS[layout]
    fleet = core.Fleet.build(j.cfg, j, [routes], [[TC.vehicle] * len(routes)])
    entry = np.array([[j.path(r).project_region_entry(j.inside) for r in routes]])
    return fleet, entry - np.array([to_entry], float), np.array([speed], float)


def drive(routes, to_entry, speed, steps=600, accel=None, layout="intersection"):
    """Every vehicle driven by the ``idm`` driver (or held at ``accel``); the outcome and the
    step it happened at: ``("cleared", t)``, ``("collision", t, pairs)`` or ``("stuck", t)``."""
    fleet, s, v = start(routes, to_entry, speed, layout)
    a = np.zeros_like(s)
    alive = np.ones_like(s, dtype=bool)
    for t in range(steps):
        cmd = lawful_accel(fleet, s, v, alive, TC, (-6.0, 3.0)) if accel is None else np.full_like(s, accel)
        acc = np.where(alive, core.applied(a, cmd, fleet.reach), 0.0)
        hit = core.swept_collision(fleet, s, v, acc, alive, DT)[0]
        if hit.any():
            return "collision", t, sorted({tuple(sorted(p)) for p in np.argwhere(hit).tolist()})
        s, v, a = core.move(fleet, s, v, a, acc, alive, DT)
        alive &= ~fleet.cleared(s)
        if not alive.any():
            return "cleared", t
    return "stuck", steps


def test_idm_free_road_and_standstill():
    v = np.array([0.0, 6.0, 12.0])
    np.testing.assert_allclose(idm(TC, v, np.inf, 0.0), TC.max_accel_mps2 * (1 - (v / TC.desired_speed_mps) ** 4))
    # at standstill exactly the jam distance behind a stopped leader: no creeping forward
    assert idm(TC, np.array(0.0), np.array(TC.min_gap_m), np.array(0.0)) == pytest.approx(0.0, abs=1e-12)
    # closing in fast on a short gap brakes hard
    assert idm(TC, np.array(12.0), np.array(10.0), np.array(12.0)) < -6.0


@pytest.mark.parametrize("layout", list(JUNCTIONS))
@pytest.mark.parametrize("movement", ["straight", "left", "right"])
def test_four_way_simultaneous_arrival_does_not_deadlock(movement, layout):
    routes = [f"{arm}:{movement}" for arm in "SENW"]
    out = drive(routes, [20.0] * 4, [10.0] * 4, layout=layout, steps=1500)
    assert out[0] == "cleared", out


@pytest.mark.parametrize("layout", list(JUNCTIONS))
def test_eight_vehicles_from_every_arm_all_cross_without_collision(layout):
    routes = [f"{arm}:{m}" for m in ("straight", "left") for arm in "SENW"]
    out = drive(routes, [20.0] * 4 + [35.0] * 4, [10.0] * 8, steps=2000, layout=layout)
    assert out[0] == "cleared", out


def test_priority_goes_first_come_first_served_and_committed_first():
    fleet, s, v = start(["S:straight", "E:straight", "S:straight"], [5.0, 30.0, 20.0], [10.0, 10.0, 12.0])
    key, committed = priority(fleet, s, v, np.ones_like(s, dtype=bool), -6.0, TC)
    assert committed[0, 0] and not committed[0, 1] and not committed[0, 2]  # 5 m at 10 m/s cannot stop
    assert key[0, 0] < COMMITTED_KEY + 100 < key[0, 1]
    # the follower never ranks before its leader, even though it is faster
    assert key[0, 2] >= key[0, 0]


def test_the_later_vehicle_yields_at_a_crossing():
    fleet, s, v = start(["S:straight", "E:straight"], [30.0, 40.0], [10.0, 10.0])
    acc = lawful_accel(fleet, s, v, np.ones_like(s, dtype=bool), TC, (-6.0, 3.0))
    free = idm(TC, v, np.inf, 0.0)
    assert acc[0, 0] == pytest.approx(free[0, 0]) and acc[0, 1] < free[0, 1]


def test_a_queue_does_not_rear_end_under_idm_but_does_when_held():
    # a slow leader and a fast follower 15 m behind in one lane
    assert drive(["S:straight", "S:straight"], [10.0, 25.0], [2.0, 12.0])[0] == "cleared"
    out = drive(["S:straight", "S:straight"], [10.0, 25.0], [2.0, 12.0], accel=0.0)
    assert out[0] == "collision" and out[2] == [(0, 1)]  # a rear-end collision is a collision


def test_a_merge_conflict_is_a_collision_when_both_hold_speed_and_resolved_by_the_rule():
    # S:left and E:straight both leave west; arriving together they meet at the merge
    routes, d, v = ["S:left", "E:straight"], [20.0, 23.0], [10.0, 10.0]
    fleet, s, _ = start(routes, d, v)
    assert core.KINDS[fleet.kind[0, 0, 1]] == "merging"
    held = drive(routes, d, v, accel=0.0)
    assert held[0] == "collision" and held[2] == [(0, 1)]
    assert drive(routes, d, v)[0] == "cleared"


def test_pairs_that_cannot_touch_never_collide():
    # opposite straight lanes pass side by side
    assert drive(["S:straight", "N:straight"], [20.0, 20.0], [10.0, 10.0], accel=0.0)[0] == "cleared"
