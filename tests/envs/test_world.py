"""The intersection world: states, stepping, the swept collision test, look-ahead."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from aseq_marl.model.config import VehicleConfig, WorldConfig
from envs.kinematics import VehicleState
from envs.world import IntersectionWorld

WORLD = IntersectionWorld()
SUBSTEPS_1 = IntersectionWorld(WorldConfig(collision_check="substeps", collision_substeps=1))
SUBSTEPS_4 = IntersectionWorld(WorldConfig(collision_check="substeps", collision_substeps=4))
DENSE = IntersectionWorld(WorldConfig(collision_check="substeps", collision_substeps=100))


def first_collision(world, d_ego, v_ego, d_tgt, v_tgt, a_ego=0.0, a_tgt=0.0, steps=100):
    """Step index of the first detected collision, both holding their accelerations, or None."""
    e = world.initial_state("ego", d_ego, v_ego)
    t = world.initial_state("target", d_tgt, v_tgt)
    for k in range(steps):
        if world.swept_collision(e, t, a_ego, a_tgt):
            return k
        e, t = world.advance("ego", e, a_ego), world.advance("target", t, a_tgt)
    return None


def test_initial_state_is_measured_back_from_the_conflict_point():
    st_ = WORLD.initial_state("target", 20.0, 13.2, 1.0)
    assert st_ == VehicleState(WORLD.s_conflict["target"] - 20.0, 13.2, 1.0)
    with pytest.raises(ValueError, match=r"target\.distance_to_conflict_m = 500.0 m does not fit on the approach"):
        WORLD.initial_state("target", 500.0, 10.0)
    with pytest.raises(ValueError, match=r"ego\.speed_mps = 13.0 m/s exceeds the vehicle's cap 12.0"):
        WORLD.initial_state("ego", 20.0, 13.0)


def test_kin_reports_post_decision_kinematics():
    st_ = VehicleState(WORLD.s_conflict["ego"] - 10.0, 8.0, -2.0)
    k = WORLD.kin("ego", st_, a_prev=1.0)
    x, y, _ = WORLD.pose("ego", st_.s)
    assert (k.x, k.y) == (x, y)
    assert k.vx == pytest.approx(0.0, abs=1e-12) and k.vy == pytest.approx(8.0)  # northbound
    assert (k.v, k.a, k.a_prev) == (8.0, -2.0, 1.0)
    assert k.remaining == pytest.approx(WORLD.s_clear["ego"] - st_.s)
    assert WORLD.kin("ego", st_).a_prev == -2.0  # defaults to the state's own acceleration


def test_speed_caps_are_per_vehicle():
    e = WORLD.advance("ego", VehicleState(0.0, 11.9, 0.0), 3.0)
    t = WORLD.advance("target", VehicleState(0.0, 11.9, 0.0), 3.0)
    assert e.v == 12.0  # the ego obeys the limit
    assert t.v == pytest.approx(12.2)  # the target may speed (cap 25 m/s)
    assert WORLD.advance("target", VehicleState(0.0, 24.9, 0.0), 3.0).v == 25.0


# -- the swept collision test -----------------------------------------------------

def test_both_holding_speed_collide_in_the_paper_case():
    k = first_collision(WORLD, 40.0, 10.0, 52.8, 13.2)
    assert k is not None and 30 <= k <= 40  # both reach the conflict point at t = 4.0 s


def test_swept_test_catches_what_end_of_step_poses_miss():
    # ego 12 m/s, target at its 25 m/s cap, crossing at the conflict point: in one
    # 0.1 s step the target moves 2.5 m and the ego 1.2 m, and the footprints overlap
    # only between two step ends (a corner passes through). Poses at step ends
    # (substeps = 1) see no overlap at any step; the default swept test does.
    case = (24.0, 12.0, 40.0, 25.0)
    assert first_collision(SUBSTEPS_1, *case) is None
    assert first_collision(WORLD, *case) == 17
    assert first_collision(DENSE, *case) == 17


def test_swept_test_catches_a_graze_that_four_substeps_miss():
    # the same crossing 0.3 m later: the corner of the target clips the ego's
    # front corner for less than a sub-step of 0.025 s; four sub-steps (the
    # former default) miss an overlap about 4 cm deep, which 100 sub-steps see
    case = (24.0, 12.0, 39.75, 25.0)
    assert first_collision(SUBSTEPS_4, *case) is None
    assert first_collision(DENSE, *case) == 17
    assert first_collision(WORLD, *case) == 17


def test_swept_test_with_tiny_vehicles_that_would_tunnel():
    # 0.5 m x 0.3 m vehicles: at 12 and 25 m/s they pass through each other
    # within one step; sub-steps at step ends see nothing
    tiny = VehicleConfig(length_m=0.5, width_m=0.3)
    kw = dict(ego=tiny, target=VehicleConfig(length_m=0.5, width_m=0.3, max_speed_mps=25.0))
    swept = IntersectionWorld(WorldConfig(**kw))
    ends = IntersectionWorld(WorldConfig(collision_check="substeps", collision_substeps=1, **kw))
    hits = [d for d in np.arange(45.0, 55.0, 0.05)
            if first_collision(swept, 24.0, 12.0, d, 25.0) is not None]
    assert hits
    missed = [d for d in hits if first_collision(ends, 24.0, 12.0, d, 25.0) is None]
    assert missed  # most of them, in fact


def test_far_apart_vehicles_are_skipped_early():
    e = WORLD.initial_state("ego", 100.0, 12.0)
    t = WORLD.initial_state("target", 100.0, 25.0)
    assert not WORLD.swept_collision(e, t, 3.0, 3.0)


def test_overlap_at_the_conflict_point():
    e = WORLD.initial_state("ego", 0.0, 0.0)
    t = WORLD.initial_state("target", 0.0, 0.0)
    assert WORLD.overlap(e, t)
    # standing still on top of each other is a collision too
    assert WORLD.swept_collision(e, t, 0.0, 0.0)
    assert not WORLD.overlap(WORLD.initial_state("ego", 10.0, 0.0), t)


@st.composite
def encounter(draw):
    d_e = draw(st.floats(-8.0, 12.0))
    d_t = draw(st.floats(-8.0, 25.0))
    v_e = draw(st.floats(0.0, 12.0))
    v_t = draw(st.floats(0.0, 25.0))
    a_e = draw(st.sampled_from(WORLD.accelerations["ego"].tolist()))
    a_t = draw(st.sampled_from(WORLD.accelerations["target"].tolist()))
    return d_e, v_e, d_t, v_t, a_e, a_t


def _states(world, d_e, v_e, d_t, v_t):
    return (VehicleState(world.s_conflict["ego"] - d_e, v_e), VehicleState(world.s_conflict["target"] - d_t, v_t))


@given(encounter())
def test_swept_test_never_misses_what_dense_sampling_finds(enc):
    d_e, v_e, d_t, v_t, a_e, a_t = enc
    e, t = _states(WORLD, d_e, v_e, d_t, v_t)
    if DENSE.swept_collision(e, t, a_e, a_t):
        assert WORLD.swept_collision(e, t, a_e, a_t)


@given(encounter())
def test_swept_test_reports_only_real_overlaps(enc):
    # a hit means an overlap at some time in (0, dt]: find it by dense sampling
    # unless it is shallower than the test's tolerance (then 100 sub-steps may miss it)
    d_e, v_e, d_t, v_t, a_e, a_t = enc
    e, t = _states(WORLD, d_e, v_e, d_t, v_t)
    if WORLD.swept_collision(e, t, a_e, a_t) and not DENSE.swept_collision(e, t, a_e, a_t):
        fine = IntersectionWorld(WorldConfig(collision_check="substeps", collision_substeps=100,
                                             ego=VehicleConfig(length_m=4.5 + 0.1, width_m=1.8 + 0.1),
                                             target=VehicleConfig(length_m=4.5 + 0.1, width_m=1.8 + 0.1,
                                                                  max_speed_mps=25.0)))
        assert fine.swept_collision(e, t, a_e, a_t)


def test_collision_check_is_validated():
    from aseq_marl.model.config import ConfigError
    with pytest.raises(ConfigError, match="collision_check must be one of"):
        WorldConfig(collision_check="psychic")
    with pytest.raises(ConfigError, match="collision_tolerance_m must be > 0"):
        WorldConfig(collision_tolerance_m=0.0)


# -- look-ahead -------------------------------------------------------------------

def test_lookahead_matches_stepping_each_action():
    st_ = VehicleState(WORLD.s_conflict["target"] - 30.0, 13.2, 1.0)
    k = WORLD.lookahead("target", st_, axis=1)
    n_t = len(WORLD.accelerations["target"])
    assert n_t == 10 and k.v.shape == (1, n_t) and k.x.shape == (1, n_t)
    for j, a in enumerate(WORLD.accelerations["target"]):
        nxt = WORLD.advance("target", st_, float(a))
        kin = WORLD.kin("target", nxt, a_prev=st_.a)
        for field in ("x", "y", "vx", "vy", "v", "a", "remaining"):
            assert np.asarray(getattr(k, field))[0, j] == pytest.approx(getattr(kin, field), abs=1e-9), field
        assert k.a_prev == st_.a
    ke = WORLD.lookahead("ego", VehicleState(10.0, 5.0), axis=0)
    assert ke.v.shape == (len(WORLD.accelerations["ego"]), 1) == (19, 1)  # the ego's finer grid


def test_world_constants():
    w = WORLD.cfg.lane_width_m
    assert WORLD.half_box == w
    assert WORLD.spin[0] == 1.0  # the ego's path is straight: its footprint does not turn
    assert WORLD.spin[1] == pytest.approx(1.0 + math.hypot(4.5, 1.8) / 2 / (1.5 * w))
    assert WORLD.s_entry["ego"] < WORLD.s_conflict["ego"] < WORLD.s_clear["ego"] < WORLD.s_end["ego"]
    assert WORLD.s_entry["target"] < WORLD.s_conflict["target"] < WORLD.s_clear["target"] < WORLD.s_end["target"]
