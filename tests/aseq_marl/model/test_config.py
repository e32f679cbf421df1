"""Typed, validated configuration (aseq_marl.model.config)."""

from __future__ import annotations

import dataclasses
import doctest
import json

import pytest

import aseq_marl.model.config as config_module
from aseq_marl.model.config import (
    ActionSetConfig,
    ConfigError,
    EnvConfig,
    MaliciousPayoffConfig,
    PayoffConfig,
    VehicleConfig,
    WorldConfig,
)


def test_defaults_follow_the_spec():
    cfg = EnvConfig()
    w = cfg.world
    assert (w.lane_width_m, w.dt_s, w.speed_limit_mps) == (3.5, 0.1, 12.0)
    assert (w.ego.length_m, w.ego.width_m) == (4.5, 1.8)
    assert w.ego.max_speed_mps == 12.0 and w.target.max_speed_mps == 25.0
    # SPEC eq4's set is the target's; the ego's default is the same range on a 0.5 m/s^2 grid
    # (issue 11's comfort, docs/model.md "A finer action grid"), and step=1 restores the paper's
    assert w.target.actions.accelerations == (-6.0, -5.0, -4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)
    assert w.ego.actions.accelerations == tuple(-6.0 + 0.5 * k for k in range(19))
    assert w.ego.actions.replace(step=1.0).accelerations == w.target.actions.accelerations
    assert w.collision_check == "swept"
    assert cfg.standard.fixed_weights == (0.4, 0.3, 0.3)
    assert (cfg.ego_payoff, cfg.target_payoff) == ("standard", "malicious")


def test_round_trip_through_json():
    cfg = EnvConfig(world=WorldConfig(dt_s=0.05, ego=VehicleConfig(actions=ActionSetConfig(values=(-2.0, 0.0, 1.5)))),
                    standard=PayoffConfig(adaptive_weights=False, fixed_weights=(0.5, 0.25, 0.25)))
    data = json.loads(json.dumps(cfg.to_dict()))
    assert EnvConfig.from_dict(data) == cfg
    assert EnvConfig.from_dict(None) == EnvConfig()
    assert EnvConfig.from_dict({}) == EnvConfig()


def test_replace_validates_again():
    cfg = WorldConfig()
    assert cfg.replace(dt_s=0.2).dt_s == 0.2
    with pytest.raises(ConfigError, match="dt_s must be > 0.0 s"):
        cfg.replace(dt_s=0.0)


def test_configs_are_frozen_and_hashable():
    cfg = EnvConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.world = WorldConfig()  # type: ignore[misc]
    assert hash(cfg) == hash(EnvConfig())


def test_action_sets():
    grid = ActionSetConfig(a_min=-2.0, a_max=2.0, step=0.5).accelerations
    assert grid == (-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
    assert ActionSetConfig(values=(1.0, -3.0, 0.0)).accelerations == (-3.0, 0.0, 1.0)  # sorted
    assert ActionSetConfig(a_min=-6, a_max=3, step=4).accelerations == (-6.0, -2.0, 2.0)  # the grid stops below a_max


def test_ints_are_accepted_for_floats():
    w = WorldConfig(dt_s=1, lane_width_m=3)
    assert isinstance(w.dt_s, float) and w.dt_s == 1.0


# -- bad input, one per case: the message names the field -----------------------------------------

def test_unknown_nested_field():
    with pytest.raises(ConfigError, match=r"unknown config field 'dt' in WorldConfig \(known: lane_width_m, "):
        EnvConfig.from_dict({"world": {"dt": 0.1}})


def test_unknown_top_level_field():
    with pytest.raises(ConfigError, match=r"unknown config field 'wrld' in EnvConfig"):
        EnvConfig.from_dict({"wrld": {}})
    with pytest.raises(ConfigError, match=r"unknown config field 'betta' in PayoffConfig"):
        EnvConfig.from_dict({"standard": {"betta": 0.1}})
    with pytest.raises(ConfigError, match=r"unknown config field 'speed' in VehicleConfig"):
        EnvConfig.from_dict({"world": {"ego": {"speed": 3}}})


def test_negative_dt():
    with pytest.raises(ConfigError, match=r"WorldConfig\.dt_s must be > 0\.0 s, got -0\.1"):
        WorldConfig(dt_s=-0.1)
    with pytest.raises(ConfigError, match=r"WorldConfig\.dt_s must be > 0\.0 s, got -0\.1"):
        EnvConfig.from_dict({"world": {"dt_s": -0.1}})


@pytest.mark.parametrize("cls, kw, match", [
    (WorldConfig, {"dt_s": 2.0}, r"WorldConfig\.dt_s must be <= 1\.0 s, got 2\.0"),
    (WorldConfig, {"dt_s": float("nan")}, r"WorldConfig\.dt_s must not be NaN"),
    (WorldConfig, {"dt_s": "fast"}, r"WorldConfig\.dt_s must be a number, got 'fast'"),
    (WorldConfig, {"dt_s": True}, r"WorldConfig\.dt_s must be a number, got True"),
    (WorldConfig, {"collision_substeps": 0}, r"WorldConfig\.collision_substeps must be >= 1"),
    (WorldConfig, {"collision_substeps": 2.0}, r"WorldConfig\.collision_substeps must be an integer"),
    (WorldConfig, {"ego": "car"}, r"WorldConfig\.ego must be a VehicleConfig, got str"),
    (WorldConfig, {"collision_check": "magic"}, r"WorldConfig\.collision_check must be one of \['swept', 'substeps'\]"),
    (VehicleConfig, {"length_m": 0.1}, r"VehicleConfig\.length_m must be >= 0\.5 m, got 0\.1"),
    (VehicleConfig, {"max_speed_mps": 0.0}, r"VehicleConfig\.max_speed_mps must be > 0\.0 m/s"),
    (ActionSetConfig, {"a_min": 1.0}, r"ActionSetConfig\.a_min must be <= 0\.0 m/s\^2"),
    (ActionSetConfig, {"values": (1.0, 1.0)}, r"ActionSetConfig\.values contains duplicates"),
    (ActionSetConfig, {"values": (1.0,)}, r"ActionSetConfig\.values must give at least 2 actions, got 1"),
    (ActionSetConfig, {"values": "abc"}, r"ActionSetConfig\.values must be a list of numbers"),
    (ActionSetConfig, {"values": (0.0, float("nan"))}, r"ActionSetConfig\.values must not contain NaN"),
    (PayoffConfig, {"beta": 0.0}, r"PayoffConfig\.beta must be > 0\.0 1/m"),
    (PayoffConfig, {"fixed_weights": (0.5, 0.5, 0.5)}, r"PayoffConfig\.fixed_weights must sum to 1, got 1\.5"),
    (PayoffConfig, {"fixed_weights": (0.5, 0.5)}, r"PayoffConfig\.fixed_weights must have 3 entries"),
    (PayoffConfig, {"adaptive_weights": 1}, r"PayoffConfig\.adaptive_weights must be true, false or null"),
    (MaliciousPayoffConfig, {"fixed_weights": (1.0, 0.5, -0.5)}, r"MaliciousPayoffConfig\.fixed_weights must be >= 0"),
    (EnvConfig, {"ego_payoff": "greedy"}, r"EnvConfig\.ego_payoff must be a registered payoff model \['standard', 'malicious'\]"),
])
def test_invalid_values(cls, kw, match):
    with pytest.raises(ConfigError, match=match):
        cls(**kw)


def test_ego_may_not_exceed_the_speed_limit():
    with pytest.raises(ConfigError, match=r"WorldConfig\.ego\.max_speed_mps \(15\.0 m/s\) must not exceed "
                                          r"speed_limit_mps \(12\.0 m/s\)"):
        WorldConfig(ego=VehicleConfig(max_speed_mps=15.0))
    assert WorldConfig(speed_limit_mps=15.0, ego=VehicleConfig(max_speed_mps=15.0)).ego.max_speed_mps == 15.0


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_describe_lists_every_leaf_with_its_unit():
    rows = EnvConfig.describe()
    names = [r[0] for r in rows]
    assert "world.dt_s" in names and "world.ego.actions.a_min" in names and "standard.beta" in names
    units = {r[0]: r[2] for r in rows}
    assert units["world.dt_s"] == "s" and units["standard.beta"] == "1/m"
    assert units["world.collision_tolerance_m"] == "m"
    assert all(r[3] for r in rows)  # every field documented


def test_module_docstring_example_runs():
    res = doctest.testmod(config_module, optionflags=doctest.ELLIPSIS)
    assert res.attempted >= 1 and res.failed == 0


def test_describe_reads_nested_defaults_from_the_parent():
    """The target's speed cap defaults to 25 m/s inside WorldConfig, though a bare VehicleConfig says 12."""
    rows = {name: default for name, default, _, _ in EnvConfig.describe()}
    assert rows["world.target.max_speed_mps"] == "25.0"
    assert rows["world.ego.max_speed_mps"] == "12.0"


def test_nested_table_overrides_only_its_fields_on_the_fields_default():
    """A partial nested table keeps the field's own default value for what it leaves out, not the
    nested type's defaults: the target's 25 m/s cap survives a change of its length, and an
    algorithm's base (frames, learning rate) survives a change of the world."""
    from agents.baselines.dqn import DQNConfig
    from aseq_marl.model.config import VehicleConfig, WorldConfig

    assert WorldConfig().target.max_speed_mps != VehicleConfig().max_speed_mps  # the case that matters
    w = WorldConfig.from_dict({"target": {"length_m": 5.0}})
    assert w.target.length_m == 5.0 and w.target.max_speed_mps == WorldConfig().target.max_speed_mps
    assert w.ego == WorldConfig().ego
    d = DQNConfig.from_dict({"base": {"env": {"world": {"layout": "roundabout"}}, "seed": 3}})
    assert (d.base.frames, d.base.lr, d.base.frames_per_batch) == (DQNConfig().base.frames, DQNConfig().base.lr,
                                                                  DQNConfig().base.frames_per_batch)
    assert d.base.seed == 3 and d.base.env.world.layout == "roundabout"
    assert DQNConfig.from_dict(d.to_dict()) == d  # a full mapping still round-trips


# -- bounds and fields without effect (issue 29) ----------------------------------------------------

def test_a_list_field_longer_than_the_bound_is_refused_naming_it():
    with pytest.raises(ConfigError, match=r"ActionSetConfig\.values must have at most 256 entries, got 100000"):
        ActionSetConfig(values=tuple(float(i) for i in range(100_000)))
    with pytest.raises(ConfigError, match=r"PayoffConfig\.fixed_weights must have at most 256 entries"):
        PayoffConfig.from_dict({"fixed_weights": [0.001] * 1000})


@pytest.mark.parametrize("data,field,why", [
    ({"ring_radius_m": 20.0}, "ring_radius_m", "layout = 'intersection'"),
    ({"ring_entry_radius_m": 10.0}, "ring_entry_radius_m", "layout = 'intersection'"),
    ({"collision_substeps": 8}, "collision_substeps", "collision_check = 'swept'"),
    ({"collision_check": "substeps", "collision_tolerance_m": 0.01}, "collision_tolerance_m",
     "collision_check = 'substeps'"),
])
def test_a_world_field_without_effect_in_the_chosen_mode_is_refused(data, field, why):
    with pytest.raises(ConfigError, match=rf"WorldConfig\.{field} has no effect with {why}"):
        WorldConfig.from_dict(data)


def test_a_field_without_effect_passes_at_its_old_value_in_its_mode_and_when_read_back():
    assert WorldConfig.from_dict({"layout": "roundabout", "ring_radius_m": 20.0}).ring_radius_m == 20.0
    assert WorldConfig.from_dict({"collision_check": "substeps", "collision_substeps": 8}).collision_substeps == 8
    # a saved config names every field: the inert ones at the values they had pass
    assert WorldConfig.from_dict(WorldConfig().to_dict()) == WorldConfig()
    assert EnvConfig.from_dict(EnvConfig().to_dict()) == EnvConfig()
    # code that reads back what it saved loads it as it was
    odd = dataclasses.replace(WorldConfig(), ring_radius_m=20.0)
    assert WorldConfig.from_dict(odd.to_dict(), check_inert=False) == odd
    with pytest.raises(ConfigError, match="ring_radius_m has no effect"):
        WorldConfig.from_dict(odd.to_dict())


def test_inert_fields_are_checked_in_nested_tables():
    with pytest.raises(ConfigError, match=r"WorldConfig\.ring_radius_m has no effect"):
        EnvConfig.from_dict({"world": {"ring_radius_m": 20.0}})
