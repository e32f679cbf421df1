"""Hostile config input (issue 12): non-finite and huge values, wrong types, inverted
ranges — every input builds a valid config or raises one ConfigError line naming the field."""

from __future__ import annotations

import dataclasses
import math
import typing

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.aseq_agent import AgentConfig, SuiteConfig
from aseq_marl.model.config import MAX_MAGNITUDE, ActionSetConfig, Config, ConfigError, EnvConfig, WorldConfig


def float_fields(cls: type, prefix: tuple = ()) -> list[tuple[tuple[str, ...], type, str]]:
    """(path, owning class, type kind) of every float, optional float and float-tuple field."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            out += float_fields(typ, prefix + (f.name,))
        elif typ is float or typ == (float | None) or typing.get_origin(typ) is tuple:
            out.append((prefix + (f.name,), cls, "tuple" if typing.get_origin(typ) is tuple else "float"))
    return out


def nested(path: tuple[str, ...], value) -> dict:
    d = value
    for key in reversed(path):
        d = {key: d}
    return d


FLOATS = float_fields(AgentConfig)


def test_every_float_field_is_found():
    names = {p[-1] for p, _, _ in FLOATS}
    assert {"init_q", "collision_penalty", "a_min", "target_speed_max_mps", "dt_s", "fixed_weights"} <= names
    assert len(FLOATS) > 60


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_non_finite_values_are_rejected_for_every_float_field(bad):
    for path, owner, kind in FLOATS:
        value = [bad, bad, bad] if kind == "tuple" else bad
        with pytest.raises(ConfigError) as info:
            AgentConfig.from_dict(nested(path, value))
        msg = str(info.value)
        assert f"{owner.__name__}.{path[-1]}" in msg and ("NaN" in msg or "infinit" in msg), (path, msg)
        assert "\n" not in msg


def test_huge_values_are_rejected_for_every_float_field():
    for path, owner, kind in FLOATS:
        for huge in (1e308, -1e308, 10 * MAX_MAGNITUDE):
            value = [huge] * 3 if kind == "tuple" else huge
            with pytest.raises(ConfigError, match=rf"{owner.__name__}\.{path[-1]}"):
                AgentConfig.from_dict(nested(path, value))


@pytest.mark.parametrize("data,match", [
    ({"actions_step": 1}, "unknown config field"),
    ({"qlearning": {"init_q": 1e308}}, r"QLearningConfig\.init_q must be <= 1000000"),
    ({"reward": {"collision_penalty": -1e308}}, r"collision_penalty must be >= -1000000"),
    ({"env": {"world": {"ego": {"actions": {"a_min": -math.inf}}}}}, r"ActionSetConfig\.a_min must not be infinities"),
    ({"suite": {"target_speed_max_mps": math.inf}}, r"SuiteConfig\.target_speed_max_mps must not be infinities"),
    ({"suite": {"n": 10**9}}, r"SuiteConfig\.n must be <= 100000"),
    ({"qlearning": {"validation_scenarios": 10**9}}, r"validation_scenarios must be <= 10000"),
    ({"qlearning": {"episodes": 10**12}}, r"episodes must be <= 100000000"),
    ({"env": {"world": {"dt_s": 1e-9}}}, r"WorldConfig\.dt_s must be >= 0.001"),
    ({"env": {"world": {"approach_length_m": math.inf}}}, r"approach_length_m must not be infinities"),
    ({"env": {"world": {"approach_length_m": 1e12}}}, r"approach_length_m must be <= 10000"),
    ({"env": None}, r"AgentConfig\.env must be a table"),
    ({"env": [1]}, r"AgentConfig\.env must be a table"),
    ({"env": {"world": 3}}, r"EnvConfig\.world must be a table"),
])
def test_named_errors(data, match):
    with pytest.raises(ConfigError, match=match):
        AgentConfig.from_dict(data)


def test_tiny_action_step_fails_fast_without_building_the_grid():
    with pytest.raises(ConfigError, match=r"ActionSetConfig\.step gives \d+ actions, more than the 64 allowed"):
        ActionSetConfig(step=1e-9)
    with pytest.raises(ConfigError, match=r"ActionSetConfig\.values gives 65 actions"):
        ActionSetConfig(values=tuple(float(i) / 10 for i in range(65)))
    assert len(ActionSetConfig(a_min=-6.0, a_max=3.0, step=0.5).accelerations) == 19


def test_inverted_speed_range_names_both_fields():
    with pytest.raises(ConfigError, match=r"SuiteConfig\.target_speed_min_mps \(18.0 m/s\) must not exceed "
                                          r"SuiteConfig\.target_speed_max_mps \(10.0 m/s\)"):
        SuiteConfig(target_speed_min_mps=18.0, target_speed_max_mps=10.0)


@pytest.mark.parametrize("data", [None, {}])
def test_from_dict_of_nothing_is_the_default(data):
    assert EnvConfig.from_dict(data) == EnvConfig()


@pytest.mark.parametrize("data", [[1, 2], 3, "world", 2.5, True])
def test_from_dict_needs_a_mapping(data):
    with pytest.raises(ConfigError, match="must be given as a table of fields"):
        WorldConfig.from_dict(data)


# -- fuzzing -------------------------------------------------------------------------------------

_LEAVES = [(p, o, k) for p, o, k in FLOATS]
_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
                    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))
_ALL_PATHS = [tuple(r[0].split(".")) for r in AgentConfig.describe()]


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(out.get(k), dict) and isinstance(v, dict) else v
    return out


@settings(max_examples=50, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(_ALL_PATHS), _VALUES), min_size=1, max_size=5))
def test_fuzz_agent_config(changes):
    data: dict = {}
    for path, value in changes:
        data = _merge(data, nested(path, value))
    try:
        cfg = AgentConfig.from_dict(data)
    except ConfigError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 600
        return
    for path, _, kind in FLOATS:  # whatever was accepted is finite and bounded
        v = cfg
        for key in path:
            v = getattr(v, key)
        for x in (v if kind == "tuple" else (v,)):
            assert x is None or (math.isfinite(x) and abs(x) <= MAX_MAGNITUDE)
    assert AgentConfig.from_dict(cfg.to_dict()) == cfg


@settings(max_examples=50, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from([f.name for f in dataclasses.fields(WorldConfig)] + ["junk"]), _VALUES,
                       max_size=4))
def test_fuzz_world_config(data):
    try:
        cfg = WorldConfig.from_dict(data)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    assert isinstance(cfg, Config)


def test_suite_behaviour_shares_are_checked_and_mix_the_suite():
    """The behaviour shares may not exceed 1 together (the error names the fields); lawful gets the
    rest; the default mix draws exactly the malicious/lawful suite it always drew."""
    from envs.scenarios import random_suite
    with pytest.raises(ConfigError, match=r"suite\.malicious_fraction \+ suite\.aggressive_fraction"):
        SuiteConfig(malicious_fraction=0.7, aggressive_fraction=0.4)
    mixed = SuiteConfig(n=400, malicious_fraction=0.5, aggressive_fraction=0.2, deceptive_fraction=0.1)
    assert mixed.mix() == pytest.approx({"malicious": 0.5, "aggressive": 0.2, "deceptive": 0.1, "lawful": 0.2})
    counts = {}
    for sc in mixed.scenarios():
        counts[sc.target.behavior] = counts.get(sc.target.behavior, 0) + 1
    assert set(counts) == {"malicious", "aggressive", "deceptive", "lawful"} and 50 < counts["aggressive"] < 110
    default = SuiteConfig()
    assert default.mix() == pytest.approx({"malicious": 0.7, "lawful": 0.3})
    assert default.scenarios() == random_suite(400, 1, behaviors={"malicious": 0.7, "lawful": 0.3}, prefix="train")


def test_suite_ego_time_range_draws_the_suite_and_is_checked():
    """``suite.ego_time_min_s``/``ego_time_max_s`` bound the ego's time to the conflict point
    (distance / initial speed) of every training scenario; an inverted range names both fields; the
    defaults give the suite drawn before the fields existed (checked just above)."""
    with pytest.raises(ConfigError, match=r"SuiteConfig\.ego_time_min_s \(6.0 s\) must not exceed "
                                          r"SuiteConfig\.ego_time_max_s \(3.0 s\)"):
        SuiteConfig(ego_time_min_s=6.0, ego_time_max_s=3.0)
    with pytest.raises(ConfigError, match=r"SuiteConfig\.ego_time_min_s must be >= 0.5"):
        SuiteConfig(ego_time_min_s=0.0)
    wide = SuiteConfig(n=300, ego_time_min_s=2.3, ego_time_max_s=6.3).scenarios()
    times = [sc.ego.distance_to_conflict_m / sc.ego.speed_mps for sc in wide]
    assert 2.3 - 1e-3 <= min(times) < 2.6 and 6.0 < max(times) <= 6.3 + 1e-3
    default = [sc.ego.distance_to_conflict_m / sc.ego.speed_mps for sc in SuiteConfig().scenarios()]
    assert 3.0 - 1e-3 <= min(default) and max(default) <= 5.0 + 1e-3
