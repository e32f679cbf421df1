"""Scenarios as data: loading, validation, random suites, round-trips (envs.scenarios)."""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from envs import intersection_v0
from envs.scenarios import (
    EgoInit,
    Scenario,
    ScenarioError,
    TargetInit,
    builtin_suites,
    dump_scenarios,
    load_scenarios,
    parse_scenarios,
    random_suite,
    scenario_from_dict,
)

GOOD = '''
[[scenario]]
name = "good"
ego = { distance_to_conflict_m = 40.0, speed_mps = 10.0 }
target = { distance_to_conflict_m = 52.8, speed_mps = 13.2 }
'''


def write(tmp_path, text, name="suite.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def one(name="bad", ego="distance_to_conflict_m = 40.0, speed_mps = 10.0",
        target="distance_to_conflict_m = 52.8, speed_mps = 13.2", extra=""):
    return f'''
[[scenario]]
name = "{name}"
ego = {{ {ego} }}
target = {{ {target} }}
{extra}
'''


def collides_holding_speed(sc: Scenario) -> bool:
    env = intersection_v0.parallel_env(scenarios=sc)
    env.reset(seed=0)
    hold = {a: env.accelerations(a).index(0.0) for a in env.possible_agents}  # per agent: their grids differ
    while env.agents:
        env.step({a: hold[a] for a in env.agents})
    return env.collided


# -- the paper's cases ------------------------------------------------------------

def test_paper_suite_is_built_in():
    assert "paper" in builtin_suites()
    names = [s.name for s in load_scenarios("paper")]
    assert names == ["case_a", "case_b", "case_c", "case_d_25", "case_d_50"]


@pytest.mark.parametrize("sc", load_scenarios("paper"), ids=lambda s: s.name)
def test_paper_cases_create_a_real_conflict(sc):
    # SPEC §7: with both vehicles holding their initial speeds, they collide
    assert sc.arrival_gap_s() == pytest.approx(0.0)
    assert collides_holding_speed(sc)


def test_paper_case_speeds():
    cases = {s.name: s for s in load_scenarios("paper")}
    assert cases["case_a"].target.speed_mps == pytest.approx(12.0 * 1.1)
    assert cases["case_d_25"].target.speed_mps == pytest.approx(12.0 * 1.25)
    assert cases["case_d_50"].target.speed_mps == pytest.approx(12.0 * 1.5)
    assert cases["case_a"].ego.speed_mps == 10.0 and cases["case_d_25"].ego.speed_mps == 12.0
    assert all(s.target.behavior == "malicious" for s in cases.values())


# -- random suites ------------------------------------------------------------------

def test_random_suite_is_seeded():
    assert random_suite(20, seed=4) == random_suite(20, seed=4)
    assert random_suite(20, seed=4) != random_suite(20, seed=5)
    assert random_suite(5, seed=4) == random_suite(20, seed=4)[:5]


def test_random_suite_respects_its_ranges():
    kw = dict(target_speed_mps=(11.0, 16.0), ego_speed_mps=(8.0, 10.0), ego_time_to_conflict_s=(3.0, 4.0),
              arrival_gap_s=(-0.5, 0.5), behaviors={"lawful": 1.0, "deceptive": 3.0, "aggressive": 0.0})
    suite = random_suite(300, seed=1, duration_s=9.0, prefix="r", **kw)
    assert len({s.name for s in suite}) == 300 and suite[0].name == "r_0000"
    for s in suite:
        assert 8.0 <= s.ego.speed_mps <= 10.0
        assert 11.0 <= s.target.speed_mps <= 16.0
        t_e = s.ego.distance_to_conflict_m / s.ego.speed_mps
        assert 3.0 - 1e-3 <= t_e <= 4.0 + 1e-3  # distances are rounded to 1 mm
        assert -0.5 - 1e-3 <= s.arrival_gap_s() <= 0.5 + 1e-3
        assert s.duration_s == 9.0 and s.seed is not None
        assert s.target.behavior in {"lawful", "deceptive"}  # weight 0 never drawn
    share = sum(s.target.behavior == "deceptive" for s in suite) / len(suite)
    assert 0.65 < share < 0.85  # weights 1 : 3


def test_random_suite_scenarios_run_in_the_env():
    suite = random_suite(10, seed=2, behaviors={"malicious": 1, "lawful": 1, "aggressive": 1, "deceptive": 1})
    env = intersection_v0.parallel_env(scenarios=suite)  # validates every one
    env.reset(seed=0)
    assert env.scenario in suite


def test_random_suite_rejects_bad_behaviours():
    with pytest.raises(ScenarioError, match="behaviour name must be an identifier"):
        random_suite(3, seed=0, behaviors={"no such": 1.0})
    with pytest.raises(ScenarioError, match="weight of 'lawful' must be >= 0"):
        random_suite(3, seed=0, behaviors={"lawful": -1.0})
    with pytest.raises(ScenarioError, match="sum to 0"):
        random_suite(3, seed=0, behaviors={"lawful": 0.0})


# -- round trip -------------------------------------------------------------------------

def test_dump_then_parse_round_trips_exactly(tmp_path):
    suite = load_scenarios("paper") + random_suite(25, seed=9, behaviors={"lawful": 1, "deceptive": 1}) + [
        Scenario(name="with params", ego=EgoInit(30.0, 9.5, accel_mps2=-1.5),
                 target=TargetInit(41.25, 14.0, behavior="malicious", params={"overspeed": 0.25, "accel_mps2": 2}),
                 duration_s=7.5, seed=17, description='quotes " and \\ backslash\nand a second line, ünïcode'),
    ]
    text = dump_scenarios(suite)
    assert parse_scenarios(tomllib.loads(text)) == suite
    path = write(tmp_path, text)
    assert load_scenarios(path) == suite
    assert load_scenarios(str(path)) == suite


_SAFE_NAMES = st.text(st.characters(blacklist_categories=("Cc", "Cs"), blacklist_characters="/\\:"),
                      min_size=1, max_size=20).filter(lambda s: s.strip() == s and not s.startswith("."))


@given(st.text(max_size=40), _SAFE_NAMES)
def test_dump_round_trips_any_text(description, name):
    """Any description and any name that is safe as a file name (envs.scenarios.check_name)."""
    sc = Scenario(name=name, ego=EgoInit(10.0, 5.0), target=TargetInit(12.0, 6.0), description=description)
    assert parse_scenarios(tomllib.loads(dump_scenarios([sc]))) == [sc]


def test_to_dict_omits_an_unset_seed():
    sc = load_scenarios("paper")[0]
    d = sc.to_dict()
    assert "seed" not in d and d["target"]["behavior"] == "malicious"
    assert scenario_from_dict(d) == sc


# -- bad files: one test per case, the message names scenario and field ---------------------

def test_negative_speed_is_rejected(tmp_path):
    p = write(tmp_path, one(ego="distance_to_conflict_m = 40.0, speed_mps = -10.0"))
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'ego\.speed_mps' must be >= 0.0 m/s, got -10\.0"):
        load_scenarios(p)


def test_negative_distance_is_rejected(tmp_path):
    p = write(tmp_path, one(target="distance_to_conflict_m = -3.0, speed_mps = 13.2"))
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'target\.distance_to_conflict_m' must be >= 0"):
        load_scenarios(p)


def test_non_numeric_and_non_finite_values_are_rejected(tmp_path):
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'ego\.speed_mps' must be a number, got '10'"):
        load_scenarios(write(tmp_path, one(ego='distance_to_conflict_m = 40.0, speed_mps = "10"')))
    with pytest.raises(ScenarioError, match=r"field 'ego\.distance_to_conflict_m' must be a number, got nan"):
        load_scenarios(write(tmp_path, one(ego="distance_to_conflict_m = nan, speed_mps = 10.0")))
    with pytest.raises(ScenarioError, match=r"field 'target\.speed_mps' must be finite, got inf"):
        load_scenarios(write(tmp_path, one(target="distance_to_conflict_m = 5.0, speed_mps = inf")))
    with pytest.raises(ScenarioError, match=r"field 'duration_s' must be > 0 s"):
        load_scenarios(write(tmp_path, one(extra="duration_s = 0.0")))


def test_behaviour_is_an_opaque_name_here(tmp_path):
    """The worlds know no policies: any identifier loads; the agents layer checks it (tests/agents/test_registry.py)."""
    p = write(tmp_path, one(target='distance_to_conflict_m = 52.8, speed_mps = 13.2, behavior = "kamikaze"'))
    assert load_scenarios(p)[0].target.behavior == "kamikaze"
    p = write(tmp_path, one(target='distance_to_conflict_m = 52.8, speed_mps = 13.2, behavior = "../x"'))
    with pytest.raises(ScenarioError, match=r"field 'target.behavior' must be a behaviour name"):
        load_scenarios(p)
    p = write(tmp_path, one(target='distance_to_conflict_m = 52.8, speed_mps = 13.2, params = { a = [1, 2] }'))
    with pytest.raises(ScenarioError, match=r"field 'target.params.a' must be a number"):
        load_scenarios(p)


def test_unknown_world_is_rejected(tmp_path):
    p = write(tmp_path, one(extra='world = "spaghetti_junction"'))
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'world' is 'spaghetti_junction', which is not a "
                                            r"known world \(known: intersection, roundabout\)"):
        load_scenarios(p)
    assert load_scenarios(write(tmp_path, one(extra='world = "roundabout"')))[0].world == "roundabout"


def test_unknown_scenario_field_is_rejected(tmp_path):
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'durationn_s' is not a known field"):
        load_scenarios(write(tmp_path, one(extra="durationn_s = 3.0")))
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'ego\.speed' is not a known field"):
        load_scenarios(write(tmp_path, one(ego="distance_to_conflict_m = 40.0, speed = 10.0")))
    with pytest.raises(ScenarioError, match=r"top-level key 'scenarios' is not known"):
        load_scenarios(write(tmp_path, GOOD.replace("[[scenario]]", "[[scenarios]]")))


def test_missing_fields_are_rejected(tmp_path):
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'ego\.speed_mps' is missing"):
        load_scenarios(write(tmp_path, one(ego="distance_to_conflict_m = 40.0")))
    with pytest.raises(ScenarioError, match=r"scenario #1: field 'name' must be a non-empty string"):
        load_scenarios(write(tmp_path, GOOD.replace('name = "good"', "")))
    with pytest.raises(ScenarioError, match=r"scenario 'x': field 'target' is missing"):
        parse_scenarios({"scenario": [{"name": "x", "ego": {"distance_to_conflict_m": 1.0, "speed_mps": 1.0}}]})
    with pytest.raises(ScenarioError, match="no \\[\\[scenario\\]\\] tables found"):
        load_scenarios(write(tmp_path, "# empty\n"))


def test_bad_seed_and_description_are_rejected():
    base = tomllib.loads(GOOD)["scenario"][0]
    with pytest.raises(ScenarioError, match="field 'seed' must be a non-negative integer, got -1"):
        scenario_from_dict({**base, "seed": -1})
    with pytest.raises(ScenarioError, match="field 'seed' must be a non-negative integer, got True"):
        scenario_from_dict({**base, "seed": True})
    with pytest.raises(ScenarioError, match="field 'description' must be a string"):
        scenario_from_dict({**base, "description": 3})


def test_malformed_toml_is_rejected(tmp_path):
    p = write(tmp_path, GOOD + "\n[[scenario]\nname = ")
    with pytest.raises(ScenarioError, match=r"suite\.toml: not valid TOML"):
        load_scenarios(p)


def test_duplicate_names_are_rejected(tmp_path):
    p = write(tmp_path, GOOD + GOOD)
    with pytest.raises(ScenarioError, match=r"scenario name 'good' appears more than once"):
        load_scenarios(p)


def test_one_bad_scenario_rejects_the_whole_file(tmp_path):
    p = write(tmp_path, GOOD + one(name="broken", ego="distance_to_conflict_m = 40.0, speed_mps = -1.0")
              + GOOD.replace('"good"', '"also_good"'))
    with pytest.raises(ScenarioError, match=r"suite\.toml: scenario 'broken': field 'ego\.speed_mps'"):
        load_scenarios(p)


def test_missing_file_is_rejected(tmp_path):
    with pytest.raises(ScenarioError, match=r"does not exist \(built-in: .*paper"):
        load_scenarios(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenarios("no_such_suite")


def test_distance_that_does_not_fit_on_the_approach(tmp_path):
    # valid as data, but the default 150 m approach cannot hold it: the env says so at construction
    p = write(tmp_path, one(name="far", ego="distance_to_conflict_m = 400.0, speed_mps = 10.0"))
    suite = load_scenarios(p)
    with pytest.raises(ValueError, match=r"scenario 'far': ego\.distance_to_conflict_m = 400\.0 m does not fit on "
                                         r"the approach road \(at most 15\d\.\d m; raise world\.approach_length_m\)"):
        intersection_v0.parallel_env(scenarios=suite)
    with pytest.raises(ValueError, match=r"scenario 'far'"):
        intersection_v0.parallel_env(scenarios=str(p))


def test_speed_above_the_cap_is_rejected_by_the_env(tmp_path):
    p = write(tmp_path, one(name="speeding_ego", ego="distance_to_conflict_m = 40.0, speed_mps = 15.0"))
    with pytest.raises(ValueError, match=r"scenario 'speeding_ego': ego\.speed_mps = 15\.0 m/s exceeds the "
                                         r"vehicle's cap 12\.0 m/s"):
        intersection_v0.parallel_env(scenarios=str(p))


def test_arrival_gap():
    sc = Scenario(name="g", ego=EgoInit(40.0, 10.0), target=TargetInit(30.0, 10.0))
    assert sc.arrival_gap_s() == pytest.approx(-1.0)  # the target arrives 1 s earlier
    stopped = Scenario(name="z", ego=EgoInit(40.0, 0.0), target=TargetInit(30.0, 10.0))
    assert math.isfinite(stopped.arrival_gap_s())


def test_wide_suite_draws_beyond_the_training_ranges():
    from envs.scenarios import (
        EGO_SPEED_RANGE_MPS,
        WIDE_ARRIVAL_GAP_RANGE_S,
        WIDE_DURATION_S,
        WIDE_EGO_TIME_TO_CONFLICT_RANGE_S,
        WIDE_TARGET_SPEED_RANGE_MPS,
        wide_suite,
    )
    suite = wide_suite(400, seed=3)
    assert suite == wide_suite(400, seed=3) and suite[0].name == "wide_0000"
    t_e = [s.ego.distance_to_conflict_m / s.ego.speed_mps for s in suite]
    for s, t in zip(suite, t_e):
        assert WIDE_TARGET_SPEED_RANGE_MPS[0] <= s.target.speed_mps <= WIDE_TARGET_SPEED_RANGE_MPS[1]
        assert EGO_SPEED_RANGE_MPS[0] <= s.ego.speed_mps <= EGO_SPEED_RANGE_MPS[1]
        assert WIDE_EGO_TIME_TO_CONFLICT_RANGE_S[0] - 1e-3 <= t <= WIDE_EGO_TIME_TO_CONFLICT_RANGE_S[1] + 1e-3
        assert WIDE_ARRIVAL_GAP_RANGE_S[0] - 1e-3 <= s.arrival_gap_s() <= WIDE_ARRIVAL_GAP_RANGE_S[1] + 1e-3
        assert s.duration_s == WIDE_DURATION_S and s.target.behavior == "malicious"
    # it really leaves the training distribution: ego times outside 3-5 s and targets below 10 m/s
    assert sum(t < 3.0 or t > 5.0 for t in t_e) > 100
    assert any(s.target.speed_mps < 10.0 for s in suite)
    env = intersection_v0.parallel_env(scenarios=suite)  # every one fits on the map
    env.reset(seed=0)


def test_suite_specs_name_generated_suites():
    from envs.scenarios import suite_from_spec, wide_suite
    assert suite_from_spec("random:5:4") == random_suite(5, 4, prefix="random_mal")
    assert suite_from_spec("wide:6:2:deceptive") == wide_suite(6, 2, behaviors={"deceptive": 1.0}, prefix="wide_dec")
    assert load_scenarios("wide:6:2:deceptive") == suite_from_spec("wide:6:2:deceptive")
    env = intersection_v0.parallel_env(scenarios="wide:3:1:lawful")  # the env takes a spec as well
    assert [s.name for s in env.scenarios] == ["wide_law_0000", "wide_law_0001", "wide_law_0002"]
    for bad, msg in (("wide:3", "KIND:N:SEED"), ("narrow:3:1", "does not exist"), ("wide:x:1", "integers"),
                     ("wide:0:1", "1..100000"), ("wide:3:-1", "SEED >= 0"), ("wide:3:1:not a name", "identifier")):
        with pytest.raises(ScenarioError, match=msg):
            load_scenarios(bad)


def test_a_file_named_like_a_spec_is_loaded_as_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "wide:1:1").write_text(GOOD)
    assert [s.name for s in load_scenarios("wide:1:1")] == ["good"]


# -- files are bounded, special files refused, keys unique (issue 29) ---------------------------------

def test_a_special_file_is_refused_unread_naming_it(tmp_path):
    import os
    fifo = tmp_path / "suite.toml"
    os.mkfifo(fifo)
    with pytest.raises(ScenarioError, match=r"scenario file '.*suite\.toml' is a FIFO \(named pipe\), not a regular"):
        load_scenarios(fifo)
    if os.path.exists("/dev/zero"):
        with pytest.raises(ScenarioError, match="scenario file '/dev/zero' is a character device"):
            load_scenarios("/dev/zero")


def test_a_scenario_file_over_the_limit_is_refused_unread(tmp_path, monkeypatch):
    import envs.scenarios as S
    f = tmp_path / "big.toml"
    f.write_text(GOOD * 10)
    monkeypatch.setattr(S, "MAX_SCENARIO_FILE_BYTES", 100)
    with pytest.raises(ScenarioError, match=r"big\.toml' is \d+ bytes, more than the 100 bytes a scenario file may"):
        load_scenarios(f)


@pytest.mark.parametrize("text,key", [
    (GOOD.replace('name = "good"', 'name = "good"\nname = "bad"'), "name"),
    (GOOD.replace("speed_mps = 10.0 }", "speed_mps = 10.0, speed_mps = 20.0 }"), "speed_mps"),
])
def test_a_repeated_key_in_a_scenario_file_is_an_error_naming_it_and_the_file(tmp_path, text, key):
    f = tmp_path / "dup.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=rf"dup\.toml: duplicate key '{key}'"):
        load_scenarios(f)


# -- scenario objects are validated like files (issue 29) -------------------------------------------

@pytest.mark.parametrize("ego,target,match", [
    (EgoInit(-5.0, 10.0), TargetInit(30.0, 10.0), r"field 'ego\.distance_to_conflict_m' must be >= 0\.0 m, got -5\.0"),
    (EgoInit(40.0, math.nan), TargetInit(30.0, 10.0), r"field 'ego\.speed_mps' must be a number, got nan"),
    (EgoInit(40.0, 10.0), TargetInit(30.0, math.inf), r"field 'target\.speed_mps' must be finite"),
    (EgoInit(40.0, 10.0), TargetInit(30.0, 500.0), r"field 'target\.speed_mps' must be <= 100 m/s"),
    (EgoInit(40.0, 10.0, 99.0), TargetInit(30.0, 10.0), r"field 'ego\.accel_mps2' must be <= 30 m/s\^2"),
    (EgoInit(40.0, 10.0), TargetInit(30.0, 10.0, behavior="no such"), r"field 'target\.behavior' must be a behaviour"),
    (EgoInit(40.0, 10.0), TargetInit(30.0, 10.0, params={"k": [1]}), r"field 'target\.params\.k' must be a number"),
    (EgoInit(40.0, 10.0), TargetInit(30.0, "10"), r"field 'target\.speed_mps' must be a number"),
])
def test_a_scenario_object_gets_the_file_loaders_checks(ego, target, match):
    with pytest.raises(ScenarioError, match=r"scenario 'obj': " + match):
        Scenario("obj", ego, target)


def test_a_scenario_object_with_a_bad_name_duration_or_seed_is_refused():
    ego, tgt = EgoInit(40.0, 10.0), TargetInit(30.0, 10.0)
    with pytest.raises(ScenarioError, match="must not contain path separators"):
        Scenario("../x", ego, tgt)
    with pytest.raises(ScenarioError, match=r"field 'duration_s' must be > 0 s"):
        Scenario("d", ego, tgt, duration_s=0.0)
    with pytest.raises(ScenarioError, match=r"field 'duration_s' must be > 0 s and <= 3600 s, got 1000000000"):
        Scenario("d", ego, tgt, duration_s=1e9)
    with pytest.raises(ScenarioError, match=r"field 'seed' must be a non-negative integer"):
        Scenario("s", ego, tgt, seed=-3)
    with pytest.raises(ScenarioError, match=r"field 'world' is 'moon'"):
        Scenario("w", ego, tgt, world="moon")
    with pytest.raises(ScenarioError, match=r"field 'ego' must be an envs\.scenarios\.EgoInit"):
        Scenario("t", (40.0, 10.0), tgt)


def test_every_loaded_and_generated_scenario_passes_the_object_checks():
    from envs.scenarios import check_scenario
    for sc in load_scenarios("paper") + random_suite(50, 3):
        assert check_scenario(sc) is sc
