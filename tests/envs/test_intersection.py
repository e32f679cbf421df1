"""Physics, episode logic, observations and bad input of the intersection env."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.scripted import Lawful, Malicious
from aseq_marl.model.config import EnvConfig, WorldConfig
from envs import intersection_v0
from envs import observation as O
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, TargetInit


def idx(env, agent, accel):
    """The index of the action of ``agent`` that accelerates at ``accel`` m/s^2 (the ego's default action
    set is a 0.5 m/s^2 grid, the target's the paper's 1 m/s^2 one: the same index means different
    accelerations)."""
    return env.accelerations(agent).index(accel)


def hold(env):
    """A policy ``(agent, obs) -> action``: every agent holds its speed (0 m/s^2)."""
    return lambda a, o: idx(env, a, 0.0)


def scenario(d_ego=40.0, v_ego=10.0, d_tgt=52.8, v_tgt=13.2, name="s", duration_s=12.0, **kw):
    return Scenario(name=name, ego=EgoInit(d_ego, v_ego), target=TargetInit(d_tgt, v_tgt, **kw),
                    duration_s=duration_s)


def rollout(env, policy, seed=0, options=None):
    """Run one episode; ``policy(agent, obs) -> action``. Returns the list of step tuples."""
    obs, _ = env.reset(seed=seed, options=options)
    out = []
    while env.agents:
        actions = {a: policy(a, obs[a]) for a in env.agents}
        res = env.step(actions)
        out.append((actions,) + res)
        obs = res[0]
    return out


def test_hold_action_is_zero_acceleration(paper_env):
    # the ego's default action set is the 0.5 m/s^2 grid -6..+3 (19 actions), the target's the paper's 1 m/s^2 one
    assert paper_env.accelerations("ego") == tuple(-6.0 + 0.5 * i for i in range(19))
    assert paper_env.accelerations("target") == (-6.0, -5.0, -4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)
    assert paper_env.accelerations("ego")[12] == 0.0 and idx(paper_env, "ego", 0.0) == 12
    assert paper_env.accelerations("target")[6] == 0.0 and idx(paper_env, "target", 0.0) == 6


# -- physics --------------------------------------------------------------------

def test_both_holding_speed_collide_and_terminate_together(paper_env):
    env = paper_env
    steps = rollout(env, hold(env), options={"scenario": "case_a"})
    _, obs, rewards, terms, truncs, infos = steps[-1]
    assert env.collided
    assert terms == {"ego": True, "target": True}
    assert truncs == {"ego": False, "target": False}
    assert env.agents == []
    assert infos["ego"]["collision"] and infos["target"]["collision"]
    # both reach the conflict point at 4.0 s; the 4.5 m footprints touch a little earlier
    assert 3.0 < env.time_s <= 4.0
    # the collision reward is added on that step
    for a in ("ego", "target"):
        assert rewards[a] == pytest.approx(infos[a]["U"] + env.config.world.collision_reward)
    # nobody collided before the last step
    assert not any(s[5]["ego"]["collision"] for s in steps[:-1])
    with pytest.raises(RuntimeError, match="finished episode"):
        env.step({})


def test_ego_braking_hard_avoids_the_malicious_target(paper_env):
    env = paper_env
    mal = Malicious(env.accelerations("target"))
    steps = rollout(env, lambda a, o: 0 if a == "ego" else mal.act(o), options={"scenario": "case_a"})
    assert not env.collided
    assert not any(s[5][a]["collision"] for s in steps for a in s[5])
    # the ego stopped short of the box, the target went through and cleared it
    assert any(s[5].get("target", {}).get("cleared") for s in steps)
    assert env.vehicles["ego"].v == 0.0
    assert env.vehicles["ego"].s < env.world.s_entry["ego"]
    # the ego then waits out the clock: truncated, not terminated
    _, _, _, terms, truncs, _ = steps[-1]
    assert truncs == {"ego": True} and terms == {"ego": False}


@pytest.mark.parametrize("case", ["case_a", "case_d_25", "case_d_50"])
def test_lawful_target_yields_to_an_ego_holding_speed(paper_env, case):
    env = paper_env
    law = Lawful(env.accelerations("target"))
    steps = rollout(env, lambda a, o: idx(env, "ego", 0.0) if a == "ego" else law.act(o), options={"scenario": case})
    assert not env.collided
    cleared = {}
    before_pass, on_map = math.inf, math.inf
    for _actions, obs, _rewards, _terms, _truncs, infos in steps:
        for a, info in infos.items():
            if info["cleared"] and a not in cleared:
                cleared[a] = info["time_s"]
        if "target" in obs and obs["target"][O.OTHER_PRESENT]:
            d = float(obs["target"][O.OWN_TO_CONFLICT])
            on_map = min(on_map, d)
            if obs["target"][O.OTHER_TO_CONFLICT] >= 0:
                before_pass = min(before_pass, d)
    # while the ego has not passed the conflict point the target stays short of it,
    # and it waits even until the ego has cleared the box
    assert before_pass > 0 and on_map > 0
    assert cleared["ego"] < cleared["target"]


def test_speed_never_negative_nor_above_cap_in_random_rollouts():
    env = intersection_v0.parallel_env()
    caps = {"ego": env.config.world.ego.max_speed_mps, "target": env.config.world.target.max_speed_mps}
    rng = np.random.default_rng(7)
    for ep in range(25):
        obs, _ = env.reset(seed=ep)
        while env.agents:
            _, _, _, _, infos = env.step({a: int(rng.integers(env.action_space(a).n)) for a in env.agents})
            for a, info in infos.items():
                assert 0.0 <= info["speed"] <= caps[a]
                assert env.vehicles[a].v == info["speed"]


@pytest.mark.parametrize("d_tgt", [40.0, 39.75])
def test_env_catches_a_collision_between_step_ends(d_tgt):
    # ego 24 m out at 12 m/s, target 40 m out at 25 m/s, both holding: their
    # footprints overlap only between two step ends (at 39.75 m for less than a
    # quarter step). Checking step ends (substeps = 1), or four sub-steps at
    # 39.75 m, lets them drive through each other; the swept test does not.
    sc = scenario(d_ego=24.0, v_ego=12.0, d_tgt=d_tgt, v_tgt=25.0)
    swept = intersection_v0.parallel_env(scenarios=sc)
    rollout(swept, hold(swept))
    assert swept.collided and swept.time_s == pytest.approx(1.8)
    for n in (1, 4) if d_tgt == 39.75 else (1,):
        cfg = EnvConfig(world=WorldConfig(collision_check="substeps", collision_substeps=n))
        blind = intersection_v0.parallel_env(scenarios=sc, config=cfg)
        steps = rollout(blind, hold(blind))
        assert not blind.collided
        assert all(any(s[5][a]["cleared"] for s in steps if a in s[5]) for a in ("ego", "target"))


def test_agent_that_clears_is_removed_while_the_other_drives_on(paper_env):
    env = paper_env
    env.reset(seed=0, options={"scenario": "case_a"})
    # the ego floors it, the target brakes hard: the ego clears first
    while "ego" in env.agents:
        _, _, terms, _, infos = env.step({a: idx(env, a, 3.0 if a == "ego" else -6.0) for a in env.agents})
    assert infos["ego"]["cleared"] and terms["ego"] and not terms["target"]
    assert env.agents == ["target"]
    # the ego is gone: the target steps alone, and an action for the ego
    # (torchrl sends one for every agent of a group) is ignored
    with pytest.raises(ValueError, match=r"missing \['target'\]"):
        env.step({})
    with pytest.raises(ValueError, match=r"missing \['target'\]"):
        env.step({"ego": idx(env, "ego", 0.0)})
    before = env.vehicles["target"]
    obs, rewards, terms, truncs, infos = env.step({"ego": 0, "target": idx(env, "target", 3.0)})
    assert env.vehicles["target"].v == pytest.approx(before.v + 0.3)
    assert env.vehicles["ego"].s > 0
    assert list(obs) == list(rewards) == list(infos) == ["target"]
    assert obs["target"][O.OTHER_PRESENT] == 0.0
    assert obs["target"][O.DISTANCE] == O.FAR
    assert not infos["target"]["collision"]
    # the ego is frozen where it left
    s_ego = env.vehicles["ego"].s
    env.step({"target": idx(env, "target", 3.0)})
    assert env.vehicles["ego"].s == s_ego


def test_time_limit_truncates(paper_env):
    env = paper_env
    steps = rollout(env, lambda a, o: 0, options={"scenario": "case_a"})  # both stop and wait
    assert len(steps) == 120  # 12 s at 0.1 s
    _, _, _, terms, truncs, infos = steps[-1]
    assert truncs == {"ego": True, "target": True}
    assert terms == {"ego": False, "target": False}
    assert env.time_s == pytest.approx(12.0) and infos["ego"]["time_s"] == pytest.approx(12.0)
    assert env.agents == []
    assert not any(any(s[4].values()) for s in steps[:-1])  # not truncated before


def test_short_duration_scenario_truncates_early():
    env = intersection_v0.parallel_env(scenarios=scenario(duration_s=0.5))
    steps = rollout(env, lambda a, o: 0)
    assert len(steps) == 5


# -- rewards and info ------------------------------------------------------------------

def test_info_reports_the_reward_parts(paper_env):
    env = paper_env
    env.reset(seed=0, options={"scenario": "case_a"})
    _, rewards, _, _, infos = env.step({"ego": idx(env, "ego", -1.0), "target": idx(env, "target", 1.0)})
    for a in ("ego", "target"):
        info = infos[a]
        for key in ("f_s", "f_e", "f_c", "W_s", "W_e", "W_c", "TTC", "U", "speed", "accel", "x", "y",
                    "time_s", "collision", "cleared"):
            assert key in info, key
        assert rewards[a] == pytest.approx(info["U"])
        assert info["U"] == pytest.approx(info["W_s"] * info["f_s"] + info["W_e"] * info["f_e"]
                                          + info["W_c"] * info["f_c"])
    assert infos["ego"]["accel"] == -1.0 and infos["target"]["accel"] == 1.0
    assert infos["ego"]["speed"] == pytest.approx(9.9)
    assert infos["ego"]["f_c"] == pytest.approx(1 - 1 / 9)  # from a_prev = 0 to -1 over the 9 m/s^2 span
    assert infos["target"]["f_c"] == 0.0  # malicious payoff


def test_reset_infos_and_scenario_choice(paper_env):
    env = paper_env
    obs, infos = env.reset(seed=1, options={"scenario": "case_d_50"})
    assert env.scenario.name == "case_d_50"
    index = [sc.name for sc in env.scenarios].index("case_d_50")
    for a in ("ego", "target"):
        assert infos[a]["scenario_index"] == index and infos[a]["time_s"] == 0.0
        assert not infos[a]["collision"] and not infos[a]["cleared"]
    assert infos["target"]["speed"] == pytest.approx(18.0)
    assert obs["target"][O.OWN_SPEED] == pytest.approx(18.0)
    assert obs["ego"][O.OWN_TO_CONFLICT] == pytest.approx(48.0)
    with pytest.raises(ValueError, match="is not one of this env's scenarios"):
        env.reset(options={"scenario": "case_z"})
    # a Scenario object not in the list is accepted (and validated)
    env.reset(options={"scenario": scenario(name="extra", d_ego=30.0)})
    assert env.scenario.name == "extra"
    with pytest.raises(ValueError, match="does not fit"):
        env.reset(options={"scenario": scenario(name="bad", d_ego=1000.0)})


# -- observations ------------------------------------------------------------------

def _expected_obs(env, agent, present=True):
    other = "target" if agent == "ego" else "ego"
    w = env.world
    so, st = env.vehicles[agent], env.vehicles[other]
    xo, yo, ho = w.pose(agent, so.s)
    xt, yt, ht = w.pose(other, st.s)
    vx, vy = so.v * math.cos(ho), so.v * math.sin(ho)
    ux, uy = st.v * math.cos(ht), st.v * math.sin(ht)
    rx, ry, wx, wy = xt - xo, yt - yo, ux - vx, uy - vy
    dot, vv = rx * wx + ry * wy, wx * wx + wy * wy
    cap = env.config.world.ttc_cap_s
    ttc = min(-dot / vv, cap) if dot < 0 and vv > 1e-12 else cap
    d_o, d_t = w.s_conflict[agent] - so.s, w.s_conflict[other] - st.s
    t_o = -1.0 if d_o < 0 else (min(d_o / so.v, cap) if so.v > 1e-9 else cap)
    t_t = -1.0 if d_t < 0 else (min(d_t / st.v, cap) if st.v > 1e-9 else cap)
    return np.array([xo, yo, vx, vy, so.v, so.a, d_o, w.s_clear[agent] - so.s,
                     xt, yt, ux, uy, st.v, st.a, d_t, 1.0 if present else 0.0,
                     math.hypot(rx, ry) if present else O.FAR, ttc if present else cap, t_o, t_t], dtype=np.float32)


def test_observation_layout(paper_env):
    env = paper_env
    obs, _ = env.reset(seed=0, options={"scenario": "case_a"})
    for a in ("ego", "target"):
        assert obs[a].shape == (O.SIZE,) and obs[a].dtype == np.float32
        np.testing.assert_allclose(obs[a], _expected_obs(env, a), rtol=1e-6, atol=1e-5)
    # at the start: 40 m and 52.8 m from the conflict point, both arrive at 4.0 s
    assert obs["ego"][O.OWN_TIME_TO_CONFLICT] == pytest.approx(4.0)
    assert obs["ego"][O.OTHER_TIME_TO_CONFLICT] == pytest.approx(4.0)
    assert obs["ego"][O.OWN_VY] == pytest.approx(10.0) and obs["target"][O.OWN_VY] == pytest.approx(-13.2)
    assert obs["ego"][O.OTHER_PRESENT] == 1.0
    assert len(O.NAMES) == O.SIZE
    for k in range(5):
        obs, *_ = env.step({"ego": k, "target": 9 - k})
        for a in ("ego", "target"):
            np.testing.assert_allclose(obs[a], _expected_obs(env, a), rtol=1e-6, atol=1e-5)
            # the step's observation and the public per-agent observation agree exactly
            np.testing.assert_array_equal(obs[a], env._observe(a))
            assert env.observation_space(a).contains(obs[a])


def test_final_observation_still_sees_the_other_vehicle(paper_env):
    # on the step that ends both episodes (collision or time-out) the other vehicle
    # is still on the map: its distance is real, not "absent"
    env = paper_env
    for policy in (hold(env), lambda a, o: 0):
        steps = rollout(env, policy, options={"scenario": "case_a"})
        obs = steps[-1][1]
        for a in ("ego", "target"):
            assert obs[a][O.OTHER_PRESENT] == 1.0
            np.testing.assert_allclose(obs[a], _expected_obs(env, a), rtol=1e-6, atol=1e-5)
            assert obs[a][O.DISTANCE] < 100.0


def test_observations_are_clipped_into_the_space():
    # a far-away scenario and a huge TTC cap stay within the Box bounds
    env = intersection_v0.parallel_env(scenarios=scenario(d_ego=140.0, v_ego=0.0, d_tgt=150.0, v_tgt=0.0))
    obs, _ = env.reset(seed=0)
    for a in obs:
        assert env.observation_space(a).contains(obs[a])
        assert obs[a][O.TTC] == env.config.world.ttc_cap_s  # not closing
        assert obs[a][O.OWN_TIME_TO_CONFLICT] == env.config.world.ttc_cap_s  # standing still


# -- bad input --------------------------------------------------------------------

@pytest.mark.parametrize("action", [10, -1, 2.5, "a", None, "3", [1, 2]])
def test_action_outside_the_space_is_rejected_naming_the_agent(paper_env, action):
    paper_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action .* for agent 'target'.*\[0, 9\].*Discrete\(10\)"):
        paper_env.step({"ego": idx(paper_env, "ego", 0.0), "target": action})


@pytest.mark.parametrize("kind", [np.int64, float, np.array])
def test_integer_like_actions_are_accepted(paper_env, kind):
    paper_env.reset(seed=0)
    # -0.5 m/s^2: next to hold, and within the jerk-limited ego's reach of its start at 0 m/s^2
    _, _, _, _, infos = paper_env.step({"ego": kind(idx(paper_env, "ego", -0.5)), "target": idx(paper_env, "target", 0.0)})
    assert infos["ego"]["accel"] == -0.5


def test_step_needs_every_live_agent(paper_env):
    paper_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"missing \['target'\]"):
        paper_env.step({"ego": 6})
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['pedestrian'\]"):
        paper_env.step({"ego": 6, "target": 6, "pedestrian": 1})


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="call reset"):
        intersection_v0.parallel_env().step({"ego": 6, "target": 6})


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        intersection_v0.parallel_env(render_mode="human")
    with pytest.raises(ValueError, match="scenarios must be a Scenario"):
        intersection_v0.parallel_env(scenarios=[])
    with pytest.raises(ValueError, match="payoffs given for unknown agent"):
        intersection_v0.parallel_env(payoffs={"cyclist": None})
    with pytest.raises(ValueError, match="scenario 'far': ego.distance_to_conflict_m = 400.0 m does not fit"):
        intersection_v0.parallel_env(scenarios=scenario(name="far", d_ego=400.0))
    with pytest.raises(ValueError, match="scenario 'fast': target.speed_mps = 30.0 m/s exceeds"):
        intersection_v0.parallel_env(scenarios=scenario(name="fast", v_tgt=30.0))


def test_config_as_a_dict_is_validated():
    from aseq_marl.model.config import ConfigError
    env = intersection_v0.parallel_env(config={"world": {"dt_s": 0.05, "ego": {"jerk_limit_mps3": 20.0}}})
    assert env.config.world.dt_s == 0.05
    with pytest.raises(ConfigError, match="jerk_limit_mps3"):  # the ego's 10 m/s^3 x 0.025 s is off its 0.5 m/s^2 grid
        intersection_v0.parallel_env(config={"world": {"dt_s": 0.025}})
    with pytest.raises(ConfigError, match="unknown config field 'dt' in WorldConfig"):
        intersection_v0.parallel_env(config={"world": {"dt": 0.05}})


def test_longer_approach_fits_far_scenarios():
    cfg = EnvConfig(world=WorldConfig(approach_length_m=500.0))
    env = IntersectionEnv(scenarios=scenario(d_ego=400.0), config=cfg)
    obs, _ = env.reset(seed=0)
    assert obs["ego"][O.OWN_TO_CONFLICT] == pytest.approx(400.0)


def test_custom_dt_changes_the_clock():
    w = WorldConfig()
    env = intersection_v0.parallel_env(config=EnvConfig(world=w.replace(dt_s=0.25, ego=w.ego.replace(jerk_limit_mps3=12.0))))
    env.reset(seed=0, options={"scenario": "case_a"})
    _, _, _, _, infos = env.step({"ego": idx(env, "ego", 3.0), "target": idx(env, "target", 0.0)})
    assert infos["ego"]["time_s"] == 0.25
    assert infos["ego"]["speed"] == pytest.approx(10.75)  # 12 m/s^3 x 0.25 s reaches +3 in one step


def test_docstring_example_runs():
    import doctest

    import envs.intersection
    res = doctest.testmod(envs.intersection, optionflags=doctest.ELLIPSIS)
    assert res.attempted >= 4 and res.failed == 0


def test_observe_matches_the_env_observation_without_side_effects():
    from envs.intersection import IntersectionEnv
    env = IntersectionEnv()
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step({"ego": 2, "target": 8})
    before = dict(env.vehicles)
    for agent in ("ego", "target"):
        assert np.array_equal(env.observe(agent, env.vehicles), obs[agent])
    assert env.vehicles == before


def test_state_is_global_and_inside_state_space():
    env = IntersectionEnv()
    with pytest.raises(RuntimeError):
        env.state()
    obs, _ = env.reset(seed=0)
    st = env.state()
    assert st.shape == env.state_space.shape == (2 * O.OWN_SIZE + 2,)
    assert env.state_space.contains(st)
    np.testing.assert_array_equal(st[:O.OWN_SIZE], obs["ego"][:O.OWN_SIZE])
    np.testing.assert_array_equal(st[O.OWN_SIZE:2 * O.OWN_SIZE], obs["target"][:O.OWN_SIZE])
    assert list(st[-2:]) == [1.0, 1.0]
    while env.agents:
        env.step({a: 9 for a in env.agents})
        st = env.state()
        assert env.state_space.contains(st)
        assert list(st[-2:]) == [float(a in env.agents) for a in env.possible_agents]


def test_a_scenario_passed_through_reset_options_is_validated_like_a_file():
    """options={"scenario": Scenario(...)} with a negative distance and a NaN speed used to give NaN
    observations; the object is checked as the file loader checks a table."""
    from envs.scenarios import ScenarioError
    env = IntersectionEnv(scenarios="paper")
    bad = Scenario.__new__(Scenario)  # built around the constructor's checks, as a stale pickle could be
    object.__setattr__(bad, "name", "bad")
    for k, v in (("ego", EgoInit(-5.0, math.nan)), ("target", TargetInit(30.0, 10.0)), ("world", "intersection"),
                 ("duration_s", 12.0), ("seed", None), ("description", ""), ("vehicles", ())):
        object.__setattr__(bad, k, v)
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'ego\.distance_to_conflict_m' must be >= 0"):
        env.reset(options={"scenario": bad})
    with pytest.raises(ScenarioError, match=r"field 'ego\.speed_mps' must be a number, got nan"):
        env.reset(options={"scenario": Scenario("nan", EgoInit(40.0, math.nan), TargetInit(30.0, 10.0))})
    obs, _ = env.reset(options={"scenario": Scenario("ok", EgoInit(40.0, 10.0), TargetInit(52.8, 13.2))})
    assert all(np.isfinite(o).all() for o in obs.values())
