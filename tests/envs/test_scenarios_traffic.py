"""Vehicle-list scenarios and traffic suites (envs.scenarios): loading, validation, round trips,
agent names, the generator and ``aseq scenarios --vehicles``."""

from __future__ import annotations

import math
import tomllib

import pytest

from aseq_marl.model.config import WorldConfig
from envs.routes import Junction, conflicting_routes, parse_route
from envs.scenarios import (
    MAX_VEHICLES,
    SUITE_SPEC_KINDS,
    EgoInit,
    Scenario,
    ScenarioError,
    TargetInit,
    VehicleInit,
    agent_names,
    dump_scenarios,
    load_scenarios,
    parse_scenarios,
    random_suite,
    scenario_from_dict,
    suite_from_spec,
    traffic_suite,
)

EXAMPLE = '''
[[scenario]]
name = "t1"
duration_s = 15.0
[[scenario.vehicle]]
role = "ego"
route = "S:straight"
distance_to_entry_m = 30.0
speed_mps = 10.0
[[scenario.vehicle]]
role = "target"
route = "N:left"
distance_to_entry_m = 38.0
speed_mps = 13.0
behavior = "malicious"
[[scenario.vehicle]]
role = "traffic"
route = "E:straight"
distance_to_entry_m = 25.0
speed_mps = 9.0
'''

EGO = {"role": "ego", "route": "S:straight", "distance_to_entry_m": 30.0, "speed_mps": 10.0}
TARGET = {"role": "target", "route": "N:left", "distance_to_entry_m": 38.0, "speed_mps": 13.0}
TRAFFIC = {"role": "traffic", "route": "E:straight", "distance_to_entry_m": 25.0, "speed_mps": 9.0}


def listed(*vehicles, **extra):
    return {"name": "v", "vehicle": [dict(v) if isinstance(v, dict) else v for v in vehicles], **extra}


def write(tmp_path, text, name="suite.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# -- the file form --------------------------------------------------------------------------

def test_the_example_loads_to_its_vehicles(tmp_path):
    (sc,) = load_scenarios(write(tmp_path, EXAMPLE))
    assert not sc.is_duel and sc.ego is None and sc.target is None
    assert sc.name == "t1" and sc.duration_s == 15.0 and sc.world == "intersection" and sc.seed is None
    assert sc.vehicles == (
        VehicleInit("ego", "S:straight", 30.0, 10.0, 0.0, "", {}),
        VehicleInit("target", "N:left", 38.0, 13.0, 0.0, "malicious", {}),
        VehicleInit("traffic", "E:straight", 25.0, 9.0, 0.0, "idm", {}),
    )
    assert sc.arrival_gap_s() == pytest.approx(38.0 / 13.0 - 3.0)  # at the entry lines


def test_behaviour_defaults_per_role():
    sc = scenario_from_dict(listed(EGO, {**TARGET, "behavior": "lawful"}, TARGET, TRAFFIC,
                                   {**TRAFFIC, "behavior": "gipps", "params": {"a": 1.5}}))
    assert [v.behavior for v in sc.vehicles] == ["", "lawful", "malicious", "idm", "gipps"]
    assert sc.vehicles[4].params == {"a": 1.5}


def test_a_relative_checkpoint_is_resolved_against_the_files_folder(tmp_path):
    text = EXAMPLE.replace('behavior = "malicious"', 'behavior = "learned"\ncheckpoint = "runs/t.npz"')
    (sc,) = load_scenarios(write(tmp_path, text))
    assert sc.vehicles[1].params == {"checkpoint": str(tmp_path.resolve() / "runs" / "t.npz")}
    again = parse_scenarios(tomllib.loads(dump_scenarios([sc])))
    assert again == [sc]  # an absolute path stays as it is


def test_a_duel_is_still_a_duel():
    (sc,) = parse_scenarios({"scenario": [{"name": "d", "ego": {"distance_to_conflict_m": 40.0, "speed_mps": 10.0},
                                           "target": {"distance_to_conflict_m": 52.8, "speed_mps": 13.2}}]})
    assert sc.is_duel and sc.vehicles == () and sc.target.behavior == "malicious"
    assert Scenario("p", EgoInit(1.0, 1.0), TargetInit(2.0, 1.0)).is_duel  # positional, as before


def test_a_scenario_object_is_one_form_or_the_other():
    v = VehicleInit("ego", "S:straight", 10.0, 5.0)
    with pytest.raises(ScenarioError, match="not both"):
        Scenario("x", EgoInit(1.0, 1.0), TargetInit(1.0, 1.0), vehicles=(v,))
    with pytest.raises(ScenarioError, match="needs both an ego and a target"):
        Scenario("x", EgoInit(1.0, 1.0))
    assert Scenario("x", vehicles=[v]).vehicles == (v,)  # a list becomes a tuple


# -- bad vehicle tables: the message names scenario and field --------------------------------

@pytest.mark.parametrize("vehicle,message", [
    ({**EGO, "role": "pedestrian"}, r"field 'vehicle\[0\]\.role' is 'pedestrian', which is not a known role "
                                    r"\(known: ego, target, traffic\)"),
    ({**EGO, "route": "S:uturn"}, r"field 'vehicle\[0\]\.route' is not a route: route 'S:uturn': movement 'uturn'"),
    ({**EGO, "route": "south"}, r"field 'vehicle\[0\]\.route' is not a route: route 'south' must read APPROACH:MOVEMENT"),
    ({**EGO, "route": 3}, r"field 'vehicle\[0\]\.route' is not a route"),
    ({**EGO, "distance_to_entry_m": -1.0}, r"field 'vehicle\[0\]\.distance_to_entry_m' must be >= 0\.0 m, got -1\.0"),
    ({**EGO, "speed_mps": math.nan}, r"field 'vehicle\[0\]\.speed_mps' must be a number, got nan"),
    ({**EGO, "speed_mps": math.inf}, r"field 'vehicle\[0\]\.speed_mps' must be finite"),
    ({**EGO, "accel_mps2": 100.0}, r"field 'vehicle\[0\]\.accel_mps2' must be <= 30"),
    ({**EGO, "distance_to_conflict_m": 3.0}, r"field 'vehicle\[0\]\.distance_to_conflict_m' is not a known field"),
    ({k: v for k, v in EGO.items() if k != "route"}, r"field 'vehicle\[0\]\.route' is missing"),
    ({k: v for k, v in EGO.items() if k != "role"}, r"field 'vehicle\[0\]\.role' is missing"),
    ({**EGO, "behavior": "malicious"}, r"field 'vehicle\[0\]\.behavior' cannot be given for an ego"),
    ({**EGO, "params": {"a": 1}}, r"field 'vehicle\[0\]\.params' cannot be given for an ego"),
    ("ego", r"field 'vehicle\[0\]' must be a table"),
])
def test_a_bad_first_vehicle_names_its_field(vehicle, message):
    with pytest.raises(ScenarioError, match=r"^scenario 'v': " + message):
        scenario_from_dict(listed(vehicle, TARGET))


@pytest.mark.parametrize("vehicle,message", [
    ({**TRAFFIC, "behavior": "../x"}, r"field 'vehicle\[2\]\.behavior' must be a behaviour name"),
    ({**TRAFFIC, "params": {"a": [1]}}, r"field 'vehicle\[2\]\.params\.a' must be a number, a boolean or a string"),
    ({**TRAFFIC, "checkpoint": ""}, r"field 'vehicle\[2\]\.checkpoint' must be a non-empty path string"),
    ({**TRAFFIC, "speed_mps": -2.0}, r"field 'vehicle\[2\]\.speed_mps' must be >= 0\.0 m/s"),
])
def test_a_bad_later_vehicle_is_named_by_its_index(vehicle, message):
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(listed(EGO, TARGET, vehicle))


def test_a_file_names_the_file_the_scenario_and_the_field(tmp_path):
    p = write(tmp_path, EXAMPLE.replace('route = "E:straight"', 'route = "E:sideways"'))
    with pytest.raises(ScenarioError, match=r"suite\.toml: scenario 't1': field 'vehicle\[2\]\.route' is not a route"):
        load_scenarios(p)


@pytest.mark.parametrize("key", ["ego", "target"])
def test_ego_or_target_beside_a_vehicle_list_is_refused(tmp_path, key):
    table = {"distance_to_conflict_m": 40.0, "speed_mps": 10.0}
    with pytest.raises(ScenarioError, match=rf"scenario 'v': field '{key}' cannot be given with \[\[scenario\.vehicle\]\] "
                                            rf"tables \(list the {key} as a vehicle with role = '{key}'\)"):
        scenario_from_dict(listed(EGO, TARGET, **{key: table}))
    text = EXAMPLE.replace('duration_s = 15.0', 'duration_s = 15.0\nego = { distance_to_conflict_m = 40.0, speed_mps = 10.0 }')
    with pytest.raises(ScenarioError, match=r"scenario 't1': field 'ego' cannot be given"):
        load_scenarios(write(tmp_path, text))


def test_a_vehicle_list_needs_an_agent():
    with pytest.raises(ScenarioError, match=r"field 'vehicle' must list at least one vehicle with role 'ego' or 'target'"):
        scenario_from_dict(listed(TRAFFIC, TRAFFIC))
    with pytest.raises(ScenarioError, match=r"field 'vehicle' must list at least one vehicle"):
        scenario_from_dict(listed())
    assert agent_names(scenario_from_dict(listed(TARGET, TRAFFIC))) == ["target_0"]  # a target alone will do


def test_too_many_vehicles_are_refused():
    ok = scenario_from_dict(listed(EGO, *[TRAFFIC] * (MAX_VEHICLES - 1)))
    assert len(ok.vehicles) == MAX_VEHICLES
    with pytest.raises(ScenarioError, match=rf"field 'vehicle' lists {MAX_VEHICLES + 1} vehicles, more than the "
                                            rf"{MAX_VEHICLES} allowed"):
        scenario_from_dict(listed(EGO, *[TRAFFIC] * MAX_VEHICLES))


def test_vehicle_must_be_an_array_of_tables():
    with pytest.raises(ScenarioError, match=r"field 'vehicle' must be an array of tables"):
        scenario_from_dict({"name": "v", "vehicle": EGO})


def test_a_scenario_with_neither_form_says_what_is_missing():
    with pytest.raises(ScenarioError, match=r"field 'ego' is missing \(give ego and target, or list \[\[scenario\.vehicle"):
        scenario_from_dict({"name": "v"})


def test_arrival_gap_needs_an_ego_and_a_target():
    with pytest.raises(ScenarioError, match="arrival_gap_s needs an ego and a target"):
        scenario_from_dict(listed(EGO, TRAFFIC)).arrival_gap_s()


def test_the_duel_env_refuses_a_vehicle_list_clearly():
    from envs.intersection import IntersectionEnv
    with pytest.raises(ScenarioError, match=r"scenario 'traffic_0000' lists vehicles on routes .* runs duels"):
        IntersectionEnv(scenarios="traffic:2:1:3")


# -- round trips ----------------------------------------------------------------------------

def test_both_forms_round_trip_through_dump_and_load(tmp_path):
    suite = (load_scenarios("paper")[:2] + load_scenarios(write(tmp_path, EXAMPLE, "ex.toml"))
             + traffic_suite(3, 1, vehicles=5) + traffic_suite(2, 2, vehicles=4, layout="roundabout", prefix="rb")
             + [Scenario("full", world="roundabout", seed=3, description='two "lines"\nhere', duration_s=9.5, vehicles=(
                 VehicleInit("ego", "W:right", 0.0, 0.0, accel_mps2=-1.5),
                 VehicleInit("target", "E:left", 12.25, 8.0, behavior="deceptive", params={"x": True, "k": 2, "s": "a"}),
                 VehicleInit("traffic", "N:straight", 50.0, 7.0, behavior="idm", params={"checkpoint": "/abs/c.npz"}))),
                random_suite(2, seed=4)[1]])
    text = dump_scenarios(suite)
    assert "[[scenario.vehicle]]" in text
    doc = tomllib.loads(text)
    assert [len(s.get("vehicle", [])) for s in doc["scenario"]][:4] == [0, 0, 3, 5]
    assert parse_scenarios(doc) == suite
    assert load_scenarios(write(tmp_path, text)) == suite
    assert all(scenario_from_dict(s.to_dict()) == s for s in suite)


def test_to_dict_writes_the_vehicle_list_form():
    (sc,) = parse_scenarios(tomllib.loads(EXAMPLE))
    d = sc.to_dict()
    assert "ego" not in d and "target" not in d and "vehicles" not in d and "seed" not in d
    assert d["vehicle"][0] == {"role": "ego", "route": "S:straight", "distance_to_entry_m": 30.0, "speed_mps": 10.0,
                               "accel_mps2": 0.0}
    assert d["vehicle"][2]["behavior"] == "idm"


# -- agent names -----------------------------------------------------------------------------

@pytest.mark.parametrize("roles,names", [
    (["ego", "target"], ["ego", "target"]),
    (["ego", "traffic", "target", "traffic"], ["ego", "target"]),
    (["target", "ego"], ["ego", "target"]),
    (["ego"], ["ego_0"]),
    (["ego", "traffic"], ["ego_0"]),
    (["target", "ego", "target"], ["ego_0", "target_0", "target_1"]),
    (["ego", "ego", "target", "traffic"], ["ego_0", "ego_1", "target_0"]),
])
def test_agent_names(roles, names):
    table = {"ego": EGO, "target": TARGET, "traffic": TRAFFIC}
    assert agent_names(scenario_from_dict(listed(*[table[r] for r in roles]))) == names


def test_agent_names_of_a_duel():
    assert agent_names(load_scenarios("paper")[0]) == ["ego", "target"]


# -- traffic suites ----------------------------------------------------------------------------

def test_traffic_suite_is_seeded():
    a = traffic_suite(20, 7, vehicles=5)
    assert a == traffic_suite(20, 7, vehicles=5)
    assert a != traffic_suite(20, 8, vehicles=5)
    assert traffic_suite(5, 7, vehicles=5) == a[:5]
    assert [s.name for s in a[:2]] == ["traffic_0000", "traffic_0001"]
    assert len({s.seed for s in a}) == 20


@pytest.mark.parametrize("layout", ["intersection", "roundabout"])
@pytest.mark.parametrize("k", [2, 4, 12, MAX_VEHICLES])
def test_traffic_suite_scenarios(layout, k):
    cfg = WorldConfig(layout=layout)
    conflicting = set(conflicting_routes(cfg, "S:straight"))
    road = cfg.approach_length_m
    for sc in traffic_suite(40, k, vehicles=k, layout=layout):
        assert sc.world == layout and sc.duration_s == 15.0 and not sc.is_duel
        roles = [v.role for v in sc.vehicles]
        assert len(roles) == k and roles == ["ego", "target"] + ["traffic"] * (k - 2)
        ego, target, *traffic = sc.vehicles
        assert ego.route == "S:straight" and ego.behavior == ""
        assert target.route in conflicting and parse_route(target.route)[0] != "S" and target.behavior == "malicious"
        assert all(v.route in conflicting and v.behavior == "idm" for v in traffic)
        assert agent_names(sc) == ["ego", "target"]
        by_lane: dict[str, list[float]] = {}
        for v in sc.vehicles:
            assert 0.0 <= v.distance_to_entry_m <= road
            by_lane.setdefault(parse_route(v.route)[0], []).append(v.distance_to_entry_m)
        for arm, ds in by_lane.items():  # a vehicle length and 3 m apart, bumper to bumper
            ds.sort()
            assert all(b - a >= 4.5 + 3.0 - 1e-9 for a, b in zip(ds, ds[1:])), (sc.name, arm, ds)


def test_traffic_suite_draws_the_random_suites_ranges():
    suite = traffic_suite(200, 3, vehicles=3)
    for sc in suite:
        ego, target, traffic = sc.vehicles
        assert 8.0 <= ego.speed_mps <= 12.0 and 3.0 - 1e-3 <= ego.distance_to_entry_m / ego.speed_mps <= 5.0 + 1e-3
        assert 10.0 <= target.speed_mps <= 18.0
        assert -1.5 - 1e-3 <= sc.arrival_gap_s() <= 1.5 + 1e-3  # the target's lane is its own: drawn as is
        assert 6.0 <= traffic.speed_mps <= 12.0
    # traffic on the ego's lane is drawn again or queued behind, elsewhere its start is as drawn
    free = [sc.vehicles[2] for sc in suite if parse_route(sc.vehicles[2].route)[0] not in
            (parse_route(sc.vehicles[1].route)[0], "S")]
    assert free and all(1.5 - 1e-3 <= v.distance_to_entry_m / v.speed_mps <= 7.0 + 1e-3 for v in free)
    assert {parse_route(sc.vehicles[1].route)[0] for sc in suite} == {"N", "E", "W"}
    assert any(parse_route(sc.vehicles[2].route)[0] == "S" for sc in suite)  # queues behind or before the ego


def test_traffic_suite_targets_enter_the_junction_where_the_routes_meet():
    """Every target's route really meets the ego's inside the junction (not only near it)."""
    j = Junction(WorldConfig())
    for sc in traffic_suite(10, 5, vehicles=2):
        c = j.conflict("S:straight", sc.vehicles[1].route)
        assert c is not None and c.kind in ("crossing", "merging")


@pytest.mark.parametrize("kwargs,message", [
    ({"vehicles": 1}, r"vehicles must be an integer in \[2, 64\]"),
    ({"vehicles": MAX_VEHICLES + 1}, r"vehicles must be an integer"),
    ({"vehicles": True}, r"vehicles must be an integer"),
    ({"layout": "spaghetti"}, r"layout is 'spaghetti'"),
    ({"behavior": "no such"}, r"behaviour name must be an identifier"),
    ({"prefix": "../x"}, r"prefix"),
    ({"duration_s": 0.0}, r"duration_s must be > 0 s"),
])
def test_traffic_suite_refuses_bad_arguments(kwargs, message):
    with pytest.raises(ScenarioError, match=r"traffic_suite: " + message):
        traffic_suite(2, 0, **{"vehicles": 3, **kwargs})


# -- the spec ----------------------------------------------------------------------------------

def test_traffic_spec_through_load_scenarios():
    assert "traffic" in SUITE_SPEC_KINDS
    suite = load_scenarios("traffic:5:3:4")
    assert suite == traffic_suite(5, 3, vehicles=4) == suite_from_spec("traffic:5:3:4")
    assert len(suite) == 5 and all(len(s.vehicles) == 4 for s in suite)
    assert suite_from_spec("traffic:2:3:4", prefix="tx")[0].name == "tx_0000"


@pytest.mark.parametrize("spec,message", [
    ("traffic:5:3", r"must read traffic:N:SEED:K"),
    ("traffic:5:3:many", r"K \(the vehicles of each scenario\) must be an integer"),
    ("traffic:5:3:1", r"K \(the vehicles of each scenario\) must be in 2\.\.64"),
    ("traffic:5:3:65", r"must be in 2\.\.64"),
    ("traffic:0:3:4", r"N must be in 1\.\."),
    ("traffic:5:x:4", r"N and SEED must be integers"),
    ("traffic:5:3:4:5", r"KIND:N:SEED\[:BEHAVIOUR\] .*or traffic:N:SEED:K"),
])
def test_bad_traffic_specs(spec, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenarios(spec)


def test_the_old_specs_are_unchanged():
    assert suite_from_spec("random:3:4") == random_suite(3, 4, prefix="random_mal")
    assert suite_from_spec("wide:2:1:lawful")[0].name == "wide_law_0000"


# -- the command line --------------------------------------------------------------------------

def test_cli_writes_a_traffic_suite_that_loads(tmp_path, capsys):
    from aseq_marl.cli import main
    out = tmp_path / "sub" / "traffic.toml"
    assert main(["scenarios", "--n", "6", "--seed", "3", "--vehicles", "4", "--out", str(out)]) == 0
    assert load_scenarios(out) == traffic_suite(6, 3, vehicles=4)
    assert "wrote 6 scenarios" in capsys.readouterr().out
    assert main(["scenarios", "--n", "2", "--vehicles", "3", "--behaviors", "lawful", "--prefix", "tl"]) == 0
    printed = parse_scenarios(tomllib.loads(capsys.readouterr().out))
    assert printed == traffic_suite(2, 2024, vehicles=3, behavior="lawful", prefix="tl")


def test_cli_default_is_the_duel_suite(tmp_path):
    from aseq_marl.cli import main
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    assert main(["scenarios", "--n", "4", "--seed", "2", "--out", str(a)]) == 0
    assert main(["scenarios", "--n", "4", "--seed", "2", "--vehicles", "2", "--out", str(b)]) == 0
    assert a.read_text() == b.read_text() == dump_scenarios(random_suite(4, 2))


@pytest.mark.parametrize("flags,message", [
    (["--vehicles", "65"], "--vehicles must be <= 64"),
    (["--vehicles", "1"], "argument --vehicles: must be >= 2"),
    (["--vehicles", "4", "--gap", "0.5"], "--gap applies to duel suites"),
    (["--vehicles", "4", "--behaviors", "malicious:1,lawful:1"], "takes one target behaviour"),
    (["--vehicles", "4", "--behaviors", "kamikaze"], "'kamikaze' is not a known behaviour"),
])
def test_cli_refuses_bad_traffic_options(tmp_path, capsys, flags, message):
    from aseq_marl.cli import main
    out = tmp_path / "x.toml"
    try:
        rc = main(["scenarios", "--n", "2", "--out", str(out), *flags])
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and err.count("\n") <= 1
    assert not out.exists()


def test_cli_help_describes_vehicles(capsys):
    from aseq_marl.cli import main
    with pytest.raises(SystemExit):
        main(["scenarios", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--vehicles K" in text and "traffic" in text


def test_the_documented_example_loads():
    """The module docstring's vehicle-list example is a valid file: the one these tests load."""
    import textwrap

    import envs.scenarios as S
    doc = S.__doc__
    block = doc[doc.index("the junction's entry line::") + len("the junction's entry line::"):doc.index("Each vehicle table")]
    assert parse_scenarios(tomllib.loads(textwrap.dedent(block))) == parse_scenarios(tomllib.loads(EXAMPLE))
