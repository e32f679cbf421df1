"""The roundabout world (envs.world.RoundaboutWorld, envs.roundabout): geometry, collisions,
scripted targets and the oracle on the ring. Its PettingZoo, torchrl and batched-kernel checks
are the intersection's, parametrised over the worlds (test_pettingzoo_api, test_torchrl_wrapper,
test_batched)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.oracle import OraclePolicy
from agents.scripted import make_ego_policy
from aseq_marl.episode import run_episode
from aseq_marl.metrics import episode_metrics
from aseq_marl.model.config import ConfigError, WorldConfig
from envs import intersection_v0, roundabout_v0
from envs import observation as O
from envs.geometry import Arc, conflict_point
from envs.scenarios import EgoInit, Scenario, TargetInit, load_scenarios, random_suite
from envs.world import IntersectionWorld, RoundaboutWorld, make_world

CFG = WorldConfig(layout="roundabout")
WORLD = RoundaboutWorld(CFG)


def _scenario(d_ego=30.0, v_ego=10.0, d_tgt=30.0, v_tgt=10.0, behavior="malicious", duration_s=10.0):
    return Scenario("probe", EgoInit(d_ego, v_ego), TargetInit(d_tgt, v_tgt, behavior=behavior),
                    duration_s=duration_s)


def _distance_to_path(path, x, y):
    s = np.linspace(0.0, path.length, 200_001)
    px, py, _ = path.poses(s)
    return float(np.min(np.hypot(px - x, py - y)))


# -- geometry -------------------------------------------------------------------------------------

def test_make_world_picks_the_layout():
    assert isinstance(make_world(CFG), RoundaboutWorld)
    assert isinstance(make_world(WorldConfig()), IntersectionWorld)
    assert type(roundabout_v0.parallel_env().world) is RoundaboutWorld
    assert roundabout_v0.parallel_env().metadata["name"] == "roundabout_v0"
    # the intersection env's constructor builds the same world from the config
    env = intersection_v0.parallel_env(config={"world": {"layout": "roundabout"}})
    assert type(env.world) is RoundaboutWorld and env.metadata["name"] == "roundabout_v0"
    assert intersection_v0.parallel_env().metadata["name"] == "intersection_v0"
    with pytest.raises(ConfigError, match="layout"):
        WorldConfig(layout="cloverleaf")
    with pytest.raises(ConfigError, match="ring_radius_m"):
        WorldConfig(layout="roundabout", ring_radius_m=3.0)


@pytest.mark.parametrize("radius", [10.0, 13.0, 20.0])
def test_conflict_point_lies_on_both_paths_and_on_the_ring(radius):
    world = RoundaboutWorld(CFG.replace(ring_radius_m=radius))
    x, y = world.conflict_xy
    assert math.hypot(x, y) == pytest.approx(radius, abs=1e-9)  # where the ego's entry joins the ring
    for a in ("ego", "target"):
        assert _distance_to_path(world.paths[a], x, y) < 1e-3
        px, py, _ = world.paths[a].pose(world.s_conflict[a])
        assert math.hypot(px - x, py - y) < 1e-6
    assert (x, y, world.s_conflict["ego"], world.s_conflict["target"]) == conflict_point(
        world.paths["ego"], world.paths["target"])
    # the ego enters from the south-east, ahead of the target that comes round the west and south
    assert x > 0 and y < 0


def test_paths_join_smoothly_and_use_the_ring():
    for a, path in WORLD.paths.items():
        for s in path.starts[1:-1]:  # position and heading continuous at every join
            x0, y0, h0 = path.pose(s - 1e-7)
            x1, y1, h1 = path.pose(s + 1e-7)
            assert math.hypot(x1 - x0, y1 - y0) < 1e-6
            assert math.cos(h1 - h0) > 1 - 1e-9, (a, s)
        ring = [seg for seg in path.segments if isinstance(seg, Arc) and seg.center == (0.0, 0.0)]
        assert len(ring) == 1 and ring[0].radius == CFG.ring_radius_m and ring[0].sweep > 0  # counter-clockwise
    # ego: south arm in, north arm out; target: north arm in, east arm out
    ego, tgt = WORLD.paths["ego"], WORLD.paths["target"]
    assert ego.pose(0.0)[1] < -100 and ego.pose(ego.length)[1] > 40 and abs(ego.pose(ego.length)[2] - math.pi / 2) < 1e-9
    assert tgt.pose(0.0)[1] > 100 and tgt.pose(tgt.length)[0] > 40 and abs(math.sin(tgt.pose(tgt.length)[2])) < 1e-9


def test_entry_and_clear_are_the_ring_disc():
    outer = CFG.ring_radius_m + CFG.lane_width_m / 2
    for a, path in WORLD.paths.items():
        half = WORLD.vehicles[a].length_m / 2
        xe, ye, _ = path.pose(WORLD.s_entry[a] + half)  # the centre where the front... reaches the disc
        assert math.hypot(xe, ye) == pytest.approx(outer, abs=0.05)
        xc, yc, _ = path.pose(WORLD.s_clear[a] - half)
        assert math.hypot(xc, yc) == pytest.approx(outer, abs=0.05)
        assert WORLD.s_entry[a] < WORLD.s_conflict[a] < WORLD.s_clear[a] < path.length
    assert WORLD.half_box == outer


def test_a_scenario_means_the_same_in_both_worlds():
    """Distances to the conflict point, speeds and times in the observation are the scenario's."""
    sc = _scenario(d_ego=40.0, v_ego=10.0, d_tgt=52.8, v_tgt=13.2)
    for mod in (intersection_v0, roundabout_v0):
        obs, _ = mod.parallel_env(scenarios=sc).reset(seed=0)
        assert obs["ego"][O.OWN_TO_CONFLICT] == pytest.approx(40.0)
        assert obs["ego"][O.OTHER_TO_CONFLICT] == pytest.approx(52.8, rel=1e-6)
        assert obs["ego"][O.OWN_TIME_TO_CONFLICT] == pytest.approx(4.0)
        assert obs["target"][O.OWN_TIME_TO_CONFLICT] == pytest.approx(4.0)
    env = roundabout_v0.parallel_env(scenarios=load_scenarios("paper"))  # the paper's suite runs unchanged
    assert [s.name for s in env.scenarios][:3] == ["case_a", "case_b", "case_c"]


# -- collisions -------------------------------------------------------------------------------------

def test_equal_arrival_without_braking_collides():
    env = roundabout_v0.parallel_env(scenarios=_scenario())
    log = run_episode(env, {"ego": make_ego_policy("constant", env.accelerations("ego"))}, seed=0)
    assert log.collided
    # as they close in on the conflict point, reached at 3 s by both (the footprints touch ~7 m before it:
    # the paths merge at a shallow angle)
    assert 1.5 < log.collision_time_s <= 3.0


def test_no_collision_when_the_ego_stops():
    env = roundabout_v0.parallel_env(scenarios=_scenario())
    log = run_episode(env, {"ego": make_ego_policy("brake", env.accelerations("ego"))}, seed=0)
    assert not log.collided


def test_no_collision_when_the_target_stops():
    env = roundabout_v0.parallel_env(scenarios=_scenario(behavior="lawful"))
    env.reset(seed=0)
    brake = 0
    collided = False
    for _ in range(100):
        if not env.agents:
            break
        acts = {"ego": 6, "target": brake}
        *_, infos = env.step({a: acts[a] for a in env.agents})
        collided |= any(i["collision"] for i in infos.values())
    assert not collided


# -- scripted targets and the oracle --------------------------------------------------------------------

def _target_trace(behavior, ego="constant", **kw):
    env = roundabout_v0.parallel_env(scenarios=_scenario(behavior=behavior, **kw))
    log = run_episode(env, {"ego": make_ego_policy(ego, env.accelerations("ego"))}, seed=0)
    return log, log.vehicles["target"]


def test_lawful_target_yields_on_the_ring():
    log, tgt = _target_trace("lawful")
    assert not log.collided
    assert tgt["speed"].min() < 0.5 * 10.0  # it slows down for the entering ego ...
    ego = log.vehicles["ego"]
    t_ego = log.time_s[np.argmax(ego["s"] >= WORLD.s_conflict["ego"])]
    t_tgt = log.time_s[np.argmax(tgt["s"] >= WORLD.s_conflict["target"])]
    assert t_ego + 0.5 < t_tgt  # ... and lets it pass the conflict point first
    _, mal = _target_trace("malicious")
    assert mal["speed"].min() == 10.0  # the malicious one does not


def test_malicious_target_never_decelerates_on_the_ring():
    log, tgt = _target_trace("malicious", ego="brake")
    assert not log.collided
    assert (np.diff(tgt["speed"][tgt["alive"].astype(bool)]) >= -1e-9).all()


def test_oracle_crosses_the_roundabout_without_collision():
    suite = load_scenarios("paper") + random_suite(8, 5, behaviors={"malicious": 1, "aggressive": 1})
    env = roundabout_v0.parallel_env(scenarios=suite)
    oracle = OraclePolicy(env)
    for sc in suite:
        m = episode_metrics(run_episode(env, {"ego": oracle}, seed=0, scenario=sc.name))
        assert not m.collided and m.crossing_time_s is not None, sc.name


def test_render_draws_the_ring_and_its_island():
    from envs.render import _BOX, _GRASS, SIZE_PX, VIEW_M
    env = roundabout_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    px = lambda x, y: img[int((VIEW_M - y) * SIZE_PX / (2 * VIEW_M)), int((x + VIEW_M) * SIZE_PX / (2 * VIEW_M))]  # noqa: E731
    assert tuple(px(0.0, 0.0)) == _GRASS  # the central island
    assert tuple(px(-(CFG.ring_radius_m + 1.2), 0.0)) == _BOX  # the ring, beside the target's path
    far = (CFG.ring_radius_m + 3.0) / math.sqrt(2)
    assert tuple(px(-far, far)) == _GRASS  # outside its outer edge, between two arms
    assert tuple(px(0.0, -30.0)) != _GRASS  # the south arm


def test_docstring_example_runs():
    import doctest

    import envs.roundabout
    res = doctest.testmod(envs.roundabout, optionflags=doctest.ELLIPSIS)
    assert res.attempted >= 4 and res.failed == 0


@pytest.mark.parametrize("behavior", ["lawful", "malicious", "aggressive", "deceptive"])
def test_scripted_targets_drive_as_at_the_intersection(behavior):
    """The behaviours read the observation in terms of the conflict point, so against the same
    (braking) ego they drive the same speed profile in both worlds while they are on the map
    (the target leaves the intersection sooner: its way from the conflict point to clear is
    4.0 m there, 12.4 m on the ring): lawful slows, malicious holds, aggressive speeds up,
    deceptive slows as if yielding, then goes."""
    sc = Scenario("p", EgoInit(30.0, 10.0), TargetInit(33.0, 11.0, behavior=behavior), duration_s=10.0)
    speed, alive = {}, {}
    for mod in (intersection_v0, roundabout_v0):
        env = mod.parallel_env(scenarios=sc)
        log = run_episode(env, {"ego": make_ego_policy("brake", env.accelerations("ego"))}, seed=0)
        assert not log.collided
        speed[mod] = log.vehicles["target"]["speed"]
        alive[mod] = log.vehicles["target"]["alive"].astype(bool)
    a, b = speed[intersection_v0], speed[roundabout_v0]
    same = int(np.argmin(alive[intersection_v0]))  # steps until the target has left the intersection
    assert same > 20 and alive[roundabout_v0][:same].all()
    np.testing.assert_array_equal(a[:same], b[:same])
    if behavior == "lawful":
        assert b.min() < 11.0 - 2.0
    elif behavior == "malicious":
        assert (b == 11.0).all()
    elif behavior == "aggressive":
        assert b.max() > 11.0 + 2.0 and b.min() == 11.0
    else:
        assert b[:same].min() < 11.0 - 2.0 and b.max() > 11.0 + 2.0  # slows as if yielding, then goes
