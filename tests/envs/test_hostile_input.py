"""Hostile input to the scenario loader and to ``env.step``/``env.reset`` (issue 12).

Every input either works or raises the project's own one-line error
(:class:`envs.scenarios.ScenarioError`, :class:`envs.errors.EnvError`); nothing
leaks a TypeError/OverflowError from deep inside numpy, and no observation or
reward is NaN.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.errors import EnvError
from envs.intersection import IntersectionEnv
from envs.scenarios import (
    MAX_NAME_LENGTH,
    EgoInit,
    Scenario,
    ScenarioError,
    TargetInit,
    check_name,
    parse_scenarios,
    random_suite,
    scenario_from_dict,
)

PROJECT_ERRORS = (ScenarioError, EnvError)

_ACC = {a: IntersectionEnv().accelerations(a) for a in ("ego", "target")}
N_ACTIONS = {a: len(acc) for a, acc in _ACC.items()}


def idx(agent, accel):
    """The index of the action of ``agent`` that accelerates at ``accel`` m/s^2 (the ego's action set
    is finer than the target's, so the same index means different accelerations)."""
    return _ACC[agent].index(accel)


HOLD = {a: idx(a, 0.0) for a in _ACC}
SMALL = idx("ego", -0.5)  # reachable from 0 m/s^2 by the ego's jerk-limited actuator, next to hold


def raw(name="s", **kw):
    d = {"name": name, "ego": {"distance_to_conflict_m": 40.0, "speed_mps": 10.0},
         "target": {"distance_to_conflict_m": 52.8, "speed_mps": 13.2}}
    d.update(kw)
    return d


def one_line(exc: BaseException) -> bool:
    return "\n" not in str(exc) and len(str(exc)) < 400


# -- scenario names: safe as file names ----------------------------------------------------

@pytest.mark.parametrize("name", ["../x/evil", "/abs/path/owned", "a/b", "a\\b", "..", ".", ".hidden",
                                  "nul\x00byte", "tab\tname", "new\nline", "esc\x1b[31m", "del\x7f",
                                  "c:evil", " padded", "x" * (MAX_NAME_LENGTH + 1), "", "   ",
                                  "invoice\u202egpj.rrd", "a\u2066b\u2069", "rtl\u200fmark"])
def test_unsafe_scenario_names_are_rejected(name):
    with pytest.raises(ScenarioError, match=r"field 'name'") as info:
        parse_scenarios({"scenario": [raw(name)]})
    assert one_line(info.value)


@pytest.mark.parametrize("name", ["case_a", "rand_0001", "Fall A (malicious)", "x" * MAX_NAME_LENGTH, "ü-ß"])
def test_ordinary_names_pass(name):
    assert check_name(name) == name
    assert parse_scenarios({"scenario": [raw(name)]})[0].name == name


def test_random_suite_prefix_is_checked_too():
    with pytest.raises(ScenarioError, match="prefix"):
        random_suite(2, 0, prefix="../up")


def test_inverted_ranges_name_the_argument():
    with pytest.raises(ScenarioError, match=r"target_speed_mps minimum \(18.0\) must not exceed its maximum \(10.0\)"):
        random_suite(3, 0, target_speed_mps=(18.0, 10.0))
    with pytest.raises(ScenarioError, match="finite"):
        random_suite(3, 0, arrival_gap_s=(-math.inf, 1.0))


@pytest.mark.parametrize("field,value", [("duration_s", 1e9), ("duration_s", math.inf)])
def test_huge_durations_are_rejected(field, value):
    with pytest.raises(ScenarioError, match=field):
        scenario_from_dict(raw(**{field: value}))


@pytest.mark.parametrize("key,value", [("speed_mps", 1e300), ("accel_mps2", -1e300),
                                       ("distance_to_conflict_m", 1e12)])
def test_extreme_vehicle_values_are_rejected(key, value):
    ego = {"distance_to_conflict_m": 40.0, "speed_mps": 10.0, key: value}
    with pytest.raises(ScenarioError, match=f"ego.{key}"):
        scenario_from_dict(raw(ego=ego))


@pytest.mark.parametrize("data", [None, [1], 3, "text"])
def test_a_document_that_is_no_table_is_rejected(data):
    with pytest.raises(ScenarioError):
        parse_scenarios(data)


def test_duplicate_check_is_linear():
    """10,000 scenarios (issue 12 measured 3.9 s for the quadratic check): the check is
    one pass, so doubling n about doubles the time; printed, not asserted."""
    base = [raw(f"s{i:05d}") for i in range(10_000)]
    t0 = time.perf_counter()
    out = parse_scenarios({"scenario": base})
    print(f"\nparse 10,000 scenarios: {time.perf_counter() - t0:.3f} s")
    assert len(out) == 10_000
    with pytest.raises(ScenarioError, match="'s00007' appears more than once"):
        parse_scenarios({"scenario": base + [raw("s00007")]})


# -- env: actions ----------------------------------------------------------------------------

@pytest.mark.parametrize("action", [True, False, np.True_, 1.5, math.inf, -math.inf, math.nan, None, "3",
                                    [3], np.array([1, 2]), -1, N_ACTIONS["ego"], 2**70, np.float64("nan"),
                                    object()])
def test_invalid_actions_raise_one_env_error(paper_env, action):
    paper_env.reset(seed=0)
    with pytest.raises(EnvError, match=r"invalid action .* for agent 'ego'") as info:
        paper_env.step({"ego": action, "target": HOLD["target"]})
    assert one_line(info.value)


def test_the_first_index_past_each_agents_action_set_is_invalid(paper_env):
    paper_env.reset(seed=0)
    paper_env.step({"ego": N_ACTIONS["ego"] - 1, "target": N_ACTIONS["target"] - 1})  # the last ones are valid
    with pytest.raises(EnvError, match=r"invalid action .* for agent 'target'"):
        paper_env.step({"ego": HOLD["ego"], "target": N_ACTIONS["target"]})


@pytest.mark.parametrize("kind", [int, np.int64, np.uint8, np.array, lambda i: np.array([i]), float, np.float32])
def test_integer_indices_are_accepted(paper_env, kind):
    paper_env.reset(seed=0)
    _, _, _, _, infos = paper_env.step({"ego": kind(SMALL), "target": HOLD["target"]})
    assert infos["ego"]["accel"] == -0.5  # the action's own acceleration (within the actuator's reach)


def test_torch_integer_tensors_are_indices(paper_env):
    torch = pytest.importorskip("torch")
    paper_env.reset(seed=0)
    _, _, _, _, infos = paper_env.step({"ego": torch.tensor(SMALL), "target": torch.tensor([HOLD["target"]])})
    assert infos["ego"]["accel"] == -0.5
    with pytest.raises(EnvError):
        paper_env.step({"ego": torch.tensor(True), "target": HOLD["target"]})


@pytest.mark.parametrize("actions", [None, [6, 6], 6, "ego", (("ego", 6), ("target", 6))])
def test_actions_must_be_a_mapping(paper_env, actions):
    paper_env.reset(seed=0)
    with pytest.raises(EnvError, match="mapping"):
        paper_env.step(actions)


# -- env: reset ------------------------------------------------------------------------------

@pytest.mark.parametrize("options", [[1], 1, "scenario", (("scenario", "case_a"),)])
def test_reset_options_must_be_a_mapping(paper_env, options):
    with pytest.raises(EnvError, match="options must be a mapping"):
        paper_env.reset(seed=0, options=options)


@pytest.mark.parametrize("chosen", [1, ["case_a"], 2.5])
def test_reset_scenario_option_must_be_a_name(paper_env, chosen):
    with pytest.raises(EnvError, match=r"options\['scenario'\]"):
        paper_env.reset(options={"scenario": chosen})


@pytest.mark.parametrize("seed", [-1, 1.5, "0", True])
def test_reset_seed_must_be_a_non_negative_integer(paper_env, seed):
    with pytest.raises(EnvError, match="seed"):
        paper_env.reset(seed=seed)


def test_reset_accepts_numpy_seeds(paper_env):
    a, _ = paper_env.reset(seed=np.int64(3))
    b, _ = paper_env.reset(seed=3)
    assert np.array_equal(a["ego"], b["ego"])


# -- env: scenarios it cannot run ------------------------------------------------------------

def _sc(d_e=40.0, v_e=10.0, d_t=52.8, v_t=13.2, duration_s=12.0):
    return Scenario("s", EgoInit(d_e, v_e), TargetInit(d_t, v_t), duration_s=duration_s)


def test_scenario_shorter_than_one_step_is_rejected():
    with pytest.raises(ScenarioError, match=r"shorter than one step .*dt_s = 0.1"):
        IntersectionEnv(scenarios=_sc(duration_s=0.05))
    IntersectionEnv(scenarios=_sc(duration_s=0.1))  # exactly one step runs


def test_both_vehicles_at_the_conflict_point_are_rejected():
    with pytest.raises(ScenarioError, match="overlap at the start"):
        IntersectionEnv(scenarios=_sc(0.0, 0.0, 0.0, 0.0))


def test_a_forced_scenario_is_checked_at_reset(paper_env):
    with pytest.raises(ScenarioError, match="overlap at the start"):
        paper_env.reset(options={"scenario": _sc(0.0, 0.0, 0.0, 0.0)})


def test_both_stopped_short_of_the_conflict_point_runs_to_the_time_limit():
    env = IntersectionEnv(scenarios=_sc(10.0, 0.0, 10.0, 0.0, duration_s=1.0))
    env.reset(seed=0)
    steps = 0
    while env.agents:
        obs, rew, *_ = env.step({a: HOLD[a] for a in env.agents})  # hold: nobody moves
        assert all(np.isfinite(o).all() for o in obs.values())
        assert all(math.isfinite(r) for r in rew.values())
        steps += 1
    assert steps == 10 and not env.collided


# -- fuzzing -----------------------------------------------------------------------------------

_ANY = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                 st.lists(st.integers(-3, 3), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))
_NUM = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(), st.none(),
                 st.text(max_size=3))
_VEH = st.fixed_dictionaries({"distance_to_conflict_m": _NUM, "speed_mps": _NUM},
                             optional={"accel_mps2": _NUM, "junk": _ANY})


@settings(max_examples=50, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.one_of(st.text(max_size=12), _ANY), ego=st.one_of(_VEH, _ANY), target=st.one_of(_VEH, _ANY),
       duration=_NUM, seed=_ANY)
def test_fuzz_scenario_loader(name, ego, target, duration, seed):
    data = {"scenario": [{"name": name, "ego": ego, "target": target, "duration_s": duration, "seed": seed}]}
    try:
        out = parse_scenarios(data)
    except ScenarioError as exc:
        assert one_line(exc)
        return
    sc = out[0]
    assert math.isfinite(sc.duration_s) and math.isfinite(sc.ego.speed_mps) and math.isfinite(sc.target.accel_mps2)
    check_name(sc.name)


_START = st.tuples(st.floats(0.0, 160.0), st.floats(0.0, 12.0), st.floats(0.0, 160.0), st.floats(0.0, 25.0),
                   st.floats(-30.0, 30.0), st.floats(-30.0, 30.0))


@settings(max_examples=50, suppress_health_check=[HealthCheck.too_slow])
@given(start=_START, actions=st.lists(st.tuples(st.one_of(st.integers(0, N_ACTIONS["ego"] - 1), _ANY),
                                                st.one_of(st.integers(0, N_ACTIONS["target"] - 1), _ANY)),
                                      min_size=1, max_size=60))
def test_fuzz_env_step(start, actions):
    """Arbitrary starts (stopped, at the line, at full speed, wild previous accelerations)
    and arbitrary actions: each step works or raises EnvError; no NaN anywhere."""
    d_e, v_e, d_t, v_t, a_e, a_t = start
    sc = Scenario("f", EgoInit(d_e, v_e, a_e), TargetInit(d_t, v_t, a_t), duration_s=3.0)
    try:
        env = IntersectionEnv(scenarios=sc)
    except ScenarioError as exc:
        assert one_line(exc)
        return
    obs, _ = env.reset(seed=0)
    assert all(np.isfinite(o).all() for o in obs.values())
    for a_ego, a_tgt in actions:
        if not env.agents:
            break
        acts = {"ego": a_ego, "target": a_tgt}
        acts = {k: v for k, v in acts.items() if k in env.agents}
        try:
            obs, rew, terms, truncs, infos = env.step(acts)
        except EnvError as exc:
            assert one_line(exc)
            continue
        for a in obs:
            assert np.isfinite(obs[a]).all(), obs[a]
            assert math.isfinite(rew[a]), rew
            assert env.observation_space(a).contains(obs[a])


# -- the second probe: loader edge cases, random-suite ranges, env construction and spaces ---

def test_an_empty_scenario_path_says_so():
    from envs.scenarios import load_scenarios
    with pytest.raises(ScenarioError, match="scenario file name is empty"):
        load_scenarios("")


def test_a_scenario_file_nested_too_deeply_is_a_scenario_error(tmp_path):
    from envs.scenarios import load_scenarios
    f = tmp_path / "deep.toml"
    f.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ScenarioError, match="deep.toml: not valid TOML: nested too deeply"):
        load_scenarios(f)


@pytest.mark.parametrize("kw,match", [({"target_speed_mps": (10.0, 1e300)}, "target_speed_mps maximum must be <= 100"),
                                      ({"ego_speed_mps": (8.0, 101.0)}, "ego_speed_mps maximum"),
                                      ({"arrival_gap_s": (-1e9, 1e9)}, "more than 10000 m"),
                                      ({"ego_time_to_conflict_s": (3.0, 5000.0)}, "more than 10000 m")])
def test_random_suite_refuses_ranges_the_loader_would_refuse(kw, match):
    with pytest.raises(ScenarioError, match=match):
        random_suite(2, 0, **kw)


def test_the_widest_accepted_random_suite_loads_back(tmp_path):
    from envs.scenarios import dump_scenarios, load_scenarios
    suite = random_suite(20, 0, target_speed_mps=(0.0, 100.0), ego_speed_mps=(0.0, 100.0),
                         ego_time_to_conflict_s=(3.0, 50.0), arrival_gap_s=(-1.5, 50.0))
    f = tmp_path / "s.toml"
    f.write_text(dump_scenarios(suite))
    assert load_scenarios(f) == suite


@pytest.mark.parametrize("agent", ["ghost", 0, None, ("ego",)])
def test_spaces_of_an_unknown_agent_raise_env_error(paper_env, agent):
    for space in (paper_env.observation_space, paper_env.action_space):
        with pytest.raises(EnvError, match="unknown agent .* agents are \\['ego', 'target'\\]"):
            space(agent)


@pytest.mark.parametrize("kw", [{"scenarios": 123}, {"scenarios": 1.5}, {"config": 5}, {"config": "world"}])
def test_construction_with_wrong_types_is_a_value_error(kw):
    with pytest.raises(ValueError, match="scenarios must be|config must be"):
        IntersectionEnv(**kw)
