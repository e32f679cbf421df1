import dataclasses
import math

import numpy as np
import pytest

from agents.margins import MarginGeometry, margins, time_to_travel
from envs import observation as O
from envs.kinematics import VehicleState
from envs.world import IntersectionWorld


def _obs(d_e, v_e, d_t, v_t, present=True):
    return O.make(own_to_conflict=d_e, own_speed=v_e, other_to_conflict=d_t, other_speed=v_t,
                  other_present=1.0 if present else 0.0)


@pytest.fixture(scope="module")
def world():
    """The paper's instant actuator (the jerk-limited ramp has its own test below)."""
    from aseq_marl.model.config import WorldConfig
    w = WorldConfig()
    return IntersectionWorld(w.replace(ego=w.ego.replace(jerk_limit_mps3=None)))


@pytest.fixture(scope="module")
def geom(world):
    return MarginGeometry.from_world(world)


def test_time_to_travel_matches_the_kinematics():
    assert time_to_travel(20.0, 10.0, 0.0, 12.0) == pytest.approx(2.0)
    # 3 m/s^2 from 6 m/s: 2 s to the 12 m/s cap (18 m), then 12 m at 12 m/s
    assert time_to_travel(30.0, 6.0, 3.0, 12.0) == pytest.approx(3.0)
    assert time_to_travel(7.5, 6.0, 3.0, 12.0) == pytest.approx(1.0)
    # braking at 6 m/s^2 from 12 m/s stops after 12 m
    assert time_to_travel(13.0, 12.0, -6.0, 12.0) == math.inf
    assert time_to_travel(9.0, 12.0, -6.0, 12.0) == pytest.approx(1.0)
    assert time_to_travel(0.0, 0.0, 0.0, 12.0) == 0.0
    assert time_to_travel(1.0, 0.0, 0.0, 12.0) == math.inf


def test_conflict_windows_bound_every_contact(world):
    """Inside its window a vehicle can touch the other somewhere; well outside it, nowhere."""
    win = world.conflict_windows()
    before, after = win["ego"]
    assert 2.0 < before < 6.0 and 2.0 < after < 6.0
    tgt_d = np.arange(-12.0, 12.0, 0.05)

    def touches(d_e):
        e = VehicleState(world.s_conflict["ego"] - d_e, 0.0, 0.0)
        return any(world.overlap(e, VehicleState(world.s_conflict["target"] - d, 0.0, 0.0)) for d in tgt_d)

    assert touches(before - 0.15) and touches(-after + 0.15)
    assert not touches(before + 0.05) and not touches(-after - 0.05)


def test_go_margin_sign_follows_who_gets_there_first(geom):
    # ego close and fast, target far: going is open
    early = margins(_obs(10.0, 12.0, 60.0, 12.0), geom)
    assert early.go_s > 1.0
    # target about to enter: going is closed
    late = margins(_obs(30.0, 8.0, 6.0, 12.0), geom)
    assert late.go_s < 0.0
    # a stopped target short of the conflict, or one gone: nothing in the way
    assert margins(_obs(30.0, 8.0, 20.0, 0.0), geom).go_s == math.inf
    assert margins(_obs(30.0, 8.0, -10.0, 12.0), geom).go_s == math.inf
    assert margins(_obs(30.0, 8.0, 20.0, 12.0, present=False), geom).go_s == math.inf


def test_yield_side_slack_then_margin_then_committed(geom):
    far = margins(_obs(40.0, 10.0, 30.0, 12.0), geom)
    assert far.can_stop and far.slack_s > 1.0
    # 12 m/s needs 12 m to stop; 14 m to the window: stoppable with little slack
    near = margins(_obs(14.0 + geom.ego_before_m, 12.0, 30.0, 12.0), geom)
    assert near.can_stop and 0.0 < near.slack_s < 0.3
    # 9 m to the window at 12 m/s: can no longer stop; braking enters after 1 s
    # (9 = 12 t - 3 t^2 -> t = 1), the target (10 m/s) leaves its window after (d_t + after)/10 s
    m = margins(_obs(9.0 + geom.ego_before_m, 12.0, 2.0, 10.0), geom)
    assert not m.can_stop
    assert m.yield_s == pytest.approx(1.0 - (2.0 + geom.target_after_m) / 10.0, abs=1e-6)
    inside = margins(_obs(0.0, 5.0, 20.0, 12.0), geom)
    assert not inside.can_stop and inside.yield_s == -math.inf


def test_margin_discretiser_bins(geom):
    from agents.aseq import DiscretisationConfig, Discretiser, state_shape
    cfg = DiscretisationConfig(scheme="margins")
    d = Discretiser(cfg, tom_order=1, n_actions=19, geometry=geom)
    # 10 x 11 x 7 x 19 x 2: one acceleration bin per action of the ego's 0.5 m/s^2 grid
    assert d.n_states == int(np.prod(state_shape(cfg, 1, 19)[:-1])) == 29260

    def bins(o, p=0.9):
        return np.unravel_index(d.index(o, p), d.shape)

    open_ = bins(_obs(10.0, 12.0, 60.0, 12.0))
    closed = bins(_obs(30.0, 8.0, 6.0, 12.0))
    assert open_[1] > closed[1]  # the go-margin bin orders with the margin
    gone, stopped = bins(_obs(30.0, 8.0, -10.0, 12.0)), bins(_obs(30.0, 8.0, 20.0, 0.0))
    n_go = len(cfg.go_edges_s) + 1
    assert (gone[0], gone[1]) == (0, n_go) and (stopped[0], stopped[1]) == (0, n_go + 1)
    # yield side: stoppable (slack bins) above the cannot-stop bins
    assert bins(_obs(40.0, 10.0, 30.0, 12.0))[0] > bins(_obs(9.0 + geom.ego_before_m, 12.0, 2.0, 10.0))[0]
    assert bins(_obs(10.0, 12.0, 60.0, 12.0), p=0.1)[4] == 0 and open_[4] == 1
    with pytest.raises(ValueError, match="MarginGeometry"):
        Discretiser(cfg, tom_order=1, n_actions=10)


def test_a_target_stopped_inside_its_window_blocks_the_way(geom):
    m = margins(_obs(30.0, 8.0, 1.0, 0.0), geom)
    assert m.go_s < 0.0 and m.can_stop
    m = margins(_obs(geom.ego_before_m + 5.0, 12.0, 1.0, 0.0), geom)
    assert not m.can_stop and m.yield_s < -100.0


def test_a_jerk_limited_ego_margins_count_the_ramp():
    """With world.ego.jerk_limit_mps3 the margins start full throttle / braking after the ramp
    from the observed acceleration: going first from -6 m/s^2 leaves less margin than from +3
    (where there is no ramp and the margin is the unlimited one), and the ramped stopping
    distance is the env's own within the equivalent-delay approximation (0-0.25 m longer here)."""
    from agents.margins import MarginGeometry, margins, ramped_stop
    from aseq_marl.model.config import EnvConfig
    from envs import observation as O
    from envs.intersection import IntersectionEnv
    from envs.scenarios import EgoInit, Scenario, TargetInit
    w = EnvConfig().world
    cfg = EnvConfig().replace(world=w.replace(ego=w.ego.replace(jerk_limit_mps3=10.0)))
    sc = Scenario("m", EgoInit(40.0, 10.0), TargetInit(50.0, 10.0, behavior="constant"), duration_s=20.0)
    env = IntersectionEnv(scenarios=[sc], config=cfg)
    obs, _ = env.reset()
    g = MarginGeometry.from_world(env.world)
    g_free = MarginGeometry.from_world(IntersectionEnv(scenarios=[sc]).world)
    o = obs["ego"].copy()
    by_a = {}
    for a0 in (-6.0, 0.0, 3.0):
        o[O.OWN_ACCEL] = a0
        by_a[a0] = margins(o, g)
    assert by_a[-6.0].go_s < by_a[0.0].go_s < by_a[3.0].go_s
    assert by_a[3.0].go_s == pytest.approx(margins(o, g_free).go_s)
    assert by_a[-6.0].slack_s > by_a[0.0].slack_s  # already braking: less ramp before the full brake
    for a0 in (0.0, 2.0):
        env.reset()
        env.vehicles["ego"].a = a0
        s0 = env.vehicles["ego"].s
        while env.vehicles["ego"].v > 0.0:
            env.step({"ego": 0, "target": 6})
        true = env.vehicles["ego"].s - s0
        assert true - 1e-9 <= ramped_stop(10.0, a0, g) <= true + 0.25  # never shorter: a cautious feature


def _obs_a(d_e, v_e, d_t, v_t, a_t):
    o = _obs(d_e, v_e, d_t, v_t)
    o[O.OTHER_ACCEL] = a_t
    return o


def test_target_motion_accel_predicts_the_target_holding_its_acceleration(geom, world):
    """target_accel=True: the target's entry and exit times are time_to_travel at its observed
    acceleration (speed capped at its max), so a target accelerating into the gap closes the go
    margin at once, one holding its speed reads as before, and one braking to a stop short of its
    window is never in the way (a large finite go margin, the yield side open)."""
    from agents.margins import _FAR_S
    d_e, v_e, d_t, v_t = 30.0, 10.0, 40.0, 12.0
    assert margins(_obs_a(d_e, v_e, d_t, v_t, 0.0), geom, target_accel=True) == margins(_obs(d_e, v_e, d_t, v_t), geom)
    held = margins(_obs_a(d_e, v_e, d_t, v_t, 3.0), geom)
    fast = margins(_obs_a(d_e, v_e, d_t, v_t, 3.0), geom, target_accel=True)
    assert held == margins(_obs(d_e, v_e, d_t, v_t), geom)  # the default ignores the acceleration
    t_in = time_to_travel(d_t - geom.target_before_m, v_t, 3.0, geom.target_v_cap)
    assert fast.go_s == pytest.approx(held.go_s - ((d_t - geom.target_before_m) / v_t - t_in))
    assert fast.go_s < held.go_s - 0.3
    assert geom.target_v_cap == world.vehicles["target"].max_speed_mps
    # braking at 3 m/s^2 from 12 m/s stops within 24 m, short of a window 40 m away
    stops = margins(_obs_a(geom.ego_before_m + 1.0, 12.0, 40.0, 12.0, -3.0), geom, target_accel=True)
    assert 0.9 * _FAR_S < stops.go_s < _FAR_S and not stops.can_stop and stops.yield_s == math.inf
    # a target braking gently still gets there, later than at its speed
    later = margins(_obs_a(d_e, v_e, d_t, v_t, -1.0), geom, target_accel=True)
    assert held.go_s < later.go_s < _FAR_S / 2


def test_discretiser_target_motion_reads_the_targets_acceleration(geom):
    """discretisation.target_motion = 'accel': the same scene with a target accelerating into the
    gap falls into a lower go-margin bin than with 'speed', and a target holding its speed into
    the same bin as before."""
    from agents.aseq import DiscretisationConfig, Discretiser
    by = {m: Discretiser(DiscretisationConfig(target_motion=m), tom_order=1, n_actions=10, geometry=geom)
          for m in ("speed", "accel")}
    go = {m: np.unravel_index(d.index(_obs_a(27.0, 8.3, 62.0, 17.9, 3.0), 0.9), d.shape)[1] for m, d in by.items()}
    assert go["accel"] < go["speed"]
    o = _obs_a(27.0, 8.3, 62.0, 17.9, 0.0)
    assert by["accel"].index(o, 0.9) == by["speed"].index(o, 0.9)
    with pytest.raises(Exception, match="target_motion"):
        DiscretisationConfig(target_motion="jerk")


def _random_ego_obs(rng, n):
    """``n`` random ego observations over every branch of :func:`margins`: the ego far, near,
    inside or past its window (stopped, slow or fast, any acceleration of the grid), the target
    absent, gone, stopped, braking or accelerating, before, inside or past its own."""
    obs = np.zeros((n, O.SIZE), dtype=np.float32)
    obs[:, O.OWN_TO_CONFLICT] = rng.choice([rng.uniform(-20, 60), -5.0, 0.0, 3.0, 12.0], n)
    obs[:, O.OWN_TO_CONFLICT] += rng.uniform(-2, 2, n)
    obs[:, O.OWN_SPEED] = rng.choice([0.0, 0.5, 1e-4], n) * (rng.random(n) < 0.2) + rng.uniform(0, 15, n) * (rng.random(n) >= 0.2)
    obs[:, O.OWN_ACCEL] = rng.choice(np.arange(-6.0, 3.5, 0.5), n)
    obs[:, O.OTHER_TO_CONFLICT] = rng.uniform(-25, 60, n)
    obs[:, O.OTHER_SPEED] = np.where(rng.random(n) < 0.2, rng.uniform(0, 1.5, n), rng.uniform(0, 16, n))
    obs[:, O.OTHER_ACCEL] = rng.choice([-6.0, -3.0, -0.5, 0.0, 1.0, 3.0], n)
    obs[:, O.OTHER_PRESENT] = rng.choice([0.0, 1.0], n, p=[0.1, 0.9])
    return obs


def _same(m1, m2) -> bool:
    """Two :class:`Margins` hold the same numbers (NaN equal to NaN: a flow margin of
    inf - inf, an ego stopped before a target predicted to stop inside its window)."""
    a, b = dataclasses.astuple(m1), dataclasses.astuple(m2)
    return all(x == y or (x != x and y != y) for x, y in zip(a, b))


@pytest.mark.parametrize("jerk", [None, 10.0])
@pytest.mark.parametrize("target_accel", [False, True])
def test_margins_of_a_row_of_python_floats_equal_those_of_the_float32_observation(jerk, target_accel):
    """The batched learner hands the margins each observation as Python floats (``tolist``);
    they are the very numbers of the float32 row, in every branch (ego past, target absent,
    stopped or gone, can stop or committed), with and without the jerk-limited ramp."""
    from aseq_marl.model.config import WorldConfig
    w = WorldConfig()
    g = MarginGeometry.from_world(IntersectionWorld(w.replace(ego=w.ego.replace(jerk_limit_mps3=jerk))))
    obs = _random_ego_obs(np.random.default_rng(11), 4000)
    branches = set()
    for o in obs:
        m = margins(o, g, 1.0, target_accel)
        assert _same(margins(o.tolist(), g, 1.0, target_accel), m)
        branches.add((m.go_s == math.inf, m.can_stop, m.yield_s == -math.inf, m.flow_s == math.inf))
    assert len(branches) >= 6  # nothing in the way / in the way x can stop / committed / inside


def test_the_discretiser_and_the_shield_take_margins_computed_before():
    """``Discretiser.index(obs, p, m)`` and ``Shield.verdict(obs, m)`` with the observation's
    margins given equal the calls that compute them."""
    from agents.aseq import DiscretisationConfig, Discretiser
    from agents.shield import Shield, ShieldConfig
    from aseq_marl.model.config import WorldConfig
    world = IntersectionWorld(WorldConfig())
    g = MarginGeometry.from_world(world)
    disc = Discretiser(DiscretisationConfig(), 1, len(world.accelerations["ego"]), g)
    shield = Shield(ShieldConfig(), g, world, stopped_speed_mps=1.0, target_accel=True)
    rng = np.random.default_rng(5)
    verdicts = set()
    for o in _random_ego_obs(rng, 3000):
        p = float(rng.random())
        m = disc.margins(o.tolist())
        assert _same(m, shield.margins(o.tolist()))
        assert disc.index(o, p, m) == disc.index(o, p)
        assert shield.verdict(o.tolist(), m) == shield.verdict(o)
        verdicts.add(shield.verdict(o))
        for a in (0, 9, 18):
            assert shield.action(o.tolist(), a, m) == shield.action(o, a)
    assert verdicts == {-1, 0, 1}
