"""The jerk-limited actuator (``world.<agent>.jerk_limit_mps3``): closed forms and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aseq_marl.model.config import ConfigError, EnvConfig, WorldConfig
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, ScenarioError, TargetInit
from envs.world import make_world


def _cfg(j_ego=10.0, j_target=None, ego_step=None, **world):
    """The default world with these jerk limits (and, given ``ego_step``, the ego's action grid spacing:
    by default the ego's is 0.5 m/s^2, the target's the paper's 1 m/s^2)."""
    w = WorldConfig()
    ego = w.ego.replace(jerk_limit_mps3=j_ego)
    if ego_step is not None:
        ego = ego.replace(actions=ego.actions.replace(step=ego_step))
    w = w.replace(ego=ego, target=w.target.replace(jerk_limit_mps3=j_target), **world)
    return EnvConfig().replace(world=w)


def _idx(env, agent, accel):
    """The index of ``agent``'s action of ``accel`` m/s^2 (the agents' grids differ)."""
    return env.accelerations(agent).index(accel)


def _scenario(ego_accel=0.0, ego_d=60.0, target_d=80.0, name="far"):
    return Scenario(name=name, ego=EgoInit(distance_to_conflict_m=ego_d, speed_mps=10.0, accel_mps2=ego_accel),
                    target=TargetInit(distance_to_conflict_m=target_d, speed_mps=10.0, behavior="constant"),
                    duration_s=20.0)


def test_applied_acceleration_ramps_by_j_dt_and_matches_the_closed_form():
    env = IntersectionEnv(scenarios=[_scenario()], config=_cfg(10.0))
    env.reset()
    hard_brake, hold_t = _idx(env, "ego", -6.0), _idx(env, "target", 0.0)
    s0, v0 = env.vehicles["ego"].s, env.vehicles["ego"].v
    applied = []
    for _ in range(8):
        _, _, _, _, info = env.step({"ego": hard_brake, "target": hold_t})
        applied.append(info["ego"]["accel"])
    reach = 10.0 * 0.1  # J dt: two steps of the ego's 0.5 m/s^2 grid per step
    assert applied == [max(-reach * n, -6.0) for n in range(1, 9)] == [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0, -6.0, -6.0]
    # closed form of the piecewise-constant ramp: v_n = v0 + dt sum a_k, s_n = s0 + sum(v_{k-1} dt + a_k dt^2 / 2)
    dt, v, s = 0.1, v0, s0
    for a in applied:
        s += v * dt + 0.5 * a * dt * dt
        v += a * dt
    assert env.vehicles["ego"].v == pytest.approx(v, abs=1e-12)
    assert env.vehicles["ego"].s == pytest.approx(s, abs=1e-12)
    # the target has no limit: its command applies at once
    _, _, _, _, info = env.step({"ego": _idx(env, "ego", 0.0), "target": _idx(env, "target", 3.0)})
    assert info["target"]["accel"] == 3.0 and info["ego"]["accel"] == -5.0


def test_no_limit_means_the_command_applies_at_once():
    env = IntersectionEnv(scenarios=[_scenario()], config=_cfg(None))
    env.reset()
    _, _, _, _, info = env.step({"ego": 0, "target": 6})
    assert info["ego"]["accel"] == -6.0


@pytest.mark.parametrize("layout", ["intersection", "roundabout"])
def test_feasible_and_applied_index(layout):
    w = make_world(_cfg(20.0, layout=layout).world)
    acc = list(w.accelerations["ego"])
    assert w.feasible("ego", 0.0).tolist() == [abs(a) <= 2.0 for a in acc]
    assert w.feasible("ego", np.array([0.0, 3.0])).shape == (2, len(acc))
    assert w.applied_index("ego", 0.0, acc.index(-6.0)) == acc.index(-2.0)
    assert w.applied_index("ego", 2.0, acc.index(3.0)) == acc.index(3.0)
    assert list(w.applied_index("ego", np.array([0.0, -6.0]), np.array([0, acc.index(3.0)]))) == [acc.index(-2.0),
                                                                                                 acc.index(-4.0)]
    assert w.feasible("target", 0.0).all() and w.applied_index("target", 0.0, 0) == 0


@pytest.mark.parametrize("ego_step, j", [(1.0, 5.0), (1.0, 15.0), (None, 2.5), (None, 7.5)],
                         ids=["paper-grid-5", "paper-grid-15", "default-grid-2.5", "default-grid-7.5"])
def test_a_limit_that_leaves_the_action_grid_is_refused_naming_the_field(ego_step, j):
    # J dt = 0.5 or 1.5 m/s^2 leaves the paper's 1 m/s^2 grid; 0.25 or 0.75 the default 0.5 m/s^2 one
    with pytest.raises(ConfigError, match=r"ego\.jerk_limit_mps3"):
        _cfg(j, ego_step=ego_step)
    with pytest.raises(ConfigError, match=r"target\.jerk_limit_mps3"):  # the target's grid is the paper's
        _cfg(None, j_target=5.0)


def test_a_finer_grid_takes_a_finer_limit():
    w = WorldConfig()
    fine = w.ego.actions.replace(step=0.5)
    cfg = w.replace(ego=w.ego.replace(actions=fine, jerk_limit_mps3=5.0))
    assert make_world(cfg).jerk_reach["ego"] == pytest.approx(0.5)
    with pytest.raises(ConfigError, match="jerk_limit_mps3"):  # the same limit on the paper's 1 m/s^2 grid
        w.replace(ego=w.ego.replace(actions=fine.replace(step=1.0), jerk_limit_mps3=5.0))
    with pytest.raises(ConfigError, match="jerk_limit_mps3"):
        WorldConfig.from_dict({"ego": {"jerk_limit_mps3": -1.0}})
    with pytest.raises(ConfigError, match="jerk_limit_mps3"):
        WorldConfig.from_dict({"ego": {"jerk_limit_mps3": math.inf}})


def test_a_scenario_starting_off_the_action_set_is_refused():
    with pytest.raises(ScenarioError, match="accel_mps2"):  # off the default 0.5 m/s^2 grid
        IntersectionEnv(scenarios=[_scenario(ego_accel=0.25)], config=_cfg(10.0))
    with pytest.raises(ScenarioError, match="accel_mps2"):  # off the paper's 1 m/s^2 grid
        IntersectionEnv(scenarios=[_scenario(ego_accel=0.5)], config=_cfg(10.0, ego_step=1.0))
    IntersectionEnv(scenarios=[_scenario(ego_accel=0.5)], config=_cfg(10.0))  # one of the default grid's actions
    IntersectionEnv(scenarios=[_scenario(ego_accel=0.25)], config=_cfg(None))  # fine without a limit


def test_holding_speed_collides_and_the_ramp_lengthens_the_stop():
    """Both vehicles reach the conflict together: holding speed collides with or without the
    limit. Braking from 10 m/s takes v^2 / 12 m without a limit; with a limit the ramp's steps
    (-J dt, -2 J dt, ..., -6 m/s^2) come first, in the closed form of piecewise-constant steps."""
    sc = Scenario(name="late", ego=EgoInit(distance_to_conflict_m=14.0, speed_mps=12.0),
                  target=TargetInit(distance_to_conflict_m=14.0, speed_mps=12.0, behavior="constant"),
                  duration_s=6.0)
    for j in (None, 10.0):
        env = IntersectionEnv(scenarios=[sc], config=_cfg(j))
        env.reset()
        while "ego" in env.agents and not env.collided:
            env.step({"ego": _idx(env, "ego", 0.0), "target": _idx(env, "target", 0.0)})
        assert env.collided

    def closed_form(ramp):
        v, s, dt = 10.0, 0.0, 0.1
        for a in ramp:
            s, v = s + v * dt + 0.5 * a * dt * dt, v + a * dt
        return s + v * v / 12.0

    assert _stop_distance(None) == pytest.approx(closed_form([]), abs=1e-9)
    assert _stop_distance(10.0) == pytest.approx(closed_form([-1, -2, -3, -4, -5]), abs=1e-9)
    assert _stop_distance(20.0) == pytest.approx(closed_form([-2, -4]), abs=1e-9)
    assert _stop_distance(None) < _stop_distance(20.0) < _stop_distance(10.0)


def _stop_distance(j):
    env = IntersectionEnv(scenarios=[_scenario(ego_d=60.0, target_d=140.0)], config=_cfg(j))
    env.reset()
    s0 = env.vehicles["ego"].s
    for _ in range(40):
        env.step({"ego": 0, "target": 6})
    assert env.vehicles["ego"].v == 0.0
    return env.vehicles["ego"].s - s0


def test_a_stopped_or_capped_vehicle_ramps_on_from_zero():
    """Braking to a standstill leaves the actuator at 0 (the brakes hold the car), so driving off
    takes one step, not a ramp back up through the negative accelerations; likewise at the cap."""
    env = IntersectionEnv(scenarios=[_scenario(ego_d=60.0, target_d=140.0)], config=_cfg(10.0))
    env.reset()
    brake, floor, hold_t = _idx(env, "ego", -6.0), _idx(env, "ego", 3.0), _idx(env, "target", 0.0)
    for _ in range(40):
        env.step({"ego": brake, "target": hold_t})
    assert env.vehicles["ego"].v == 0.0 and env.vehicles["ego"].a == 0.0
    _, _, _, _, info = env.step({"ego": floor, "target": hold_t})
    assert info["ego"]["accel"] == 1.0 and env.vehicles["ego"].v == pytest.approx(0.1)
    for _ in range(60):
        env.step({"ego": floor, "target": hold_t})
    assert env.vehicles["ego"].v == 12.0 and env.vehicles["ego"].a == 0.0
    _, _, _, _, info = env.step({"ego": brake, "target": hold_t})
    assert info["ego"]["accel"] == -1.0


def test_settled_is_the_identity_without_a_limit():
    w = make_world(_cfg(None).world)
    assert w.settled("ego", 0.0, -6.0) == -6.0
    w = make_world(_cfg(10.0).world)
    np.testing.assert_array_equal(w.settled("ego", np.array([0.0, 0.0, 5.0, 12.0, 12.0]),
                                            np.array([-3.0, 2.0, -3.0, 2.0, -1.0])), [0.0, 2.0, -3.0, 0.0, -1.0])
