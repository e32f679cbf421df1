"""Typed, validated configuration.

Every constant of the model is a field of a frozen dataclass declared with
:func:`param`, which records its unit, its meaning and its valid range. A
config validates itself on construction and :meth:`Config.from_dict` rejects
unknown fields, so a typo in a file fails at load time with a message that
names the field::

    >>> PayoffConfig.from_dict({"betta": 0.1})
    Traceback (most recent call last):
    ...
    aseq_marl.model.config.ConfigError: unknown config field 'betta' in PayoffConfig (known: ...)

Units are written in the field metadata (``"m"``, ``"s"``, ``"1/m"``, ``"-"`` for
dimensionless) and in the field's docstring-like ``doc``; ``aseq config`` prints
them.

A field that has no effect given the others (``discretisation.time_edges_s`` with
``scheme = "margins"``) is named by the config's :meth:`Config.inert_fields`; a mapping
that sets such a field to anything but the value it would have had is refused by
:meth:`Config.from_dict`, so a setting that changes nothing never passes silently::

    >>> DiscretisationConfig.from_dict({"time_edges_s": []})     # doctest: +SKIP
    ConfigError: DiscretisationConfig.time_edges_s has no effect with scheme = 'margins' ...
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar


class ConfigError(ValueError):
    """A configuration value or field name is invalid. The message names the field."""


MAX_MAGNITUDE = 1e9
"""Every float field must be finite and at most this in magnitude (whatever its own
bounds): larger values overflow the payoffs, returns and Q-tables (``-1e308``
penalties overflow a sum of two steps) and never mean anything in this model."""

MIN_DT_S = 1e-3
"""Shortest decision interval (s): a 12 s episode at 1 ms is already 12,000 steps."""

MAX_ACTIONS = 64
"""The most actions an :class:`ActionSetConfig` may give (``step = 1e-9`` would build
a grid of billions of actions and exhaust the memory)."""

MAX_LIST_LENGTH = 256
"""The most entries a list field (bin edges, action values, weights) may hold: every list of
the model has at most a few dozen, and the tables and networks they shape grow with the
product of their lengths (100,000 edges would ask for a table of terabytes)."""


def param(default: Any, unit: str, doc: str, *, low: float | None = None,
          high: float | None = None, low_open: bool = False,
          choices: tuple | None = None) -> Any:
    """Declare a config field with its unit, meaning and valid range.

    Parameters
    ----------
    default : the default value (tuples for sequences, so configs stay hashable)
    unit : physical unit, ``"-"`` if dimensionless
    doc : one sentence saying what the field means
    low, high : inclusive bounds for numbers (``low_open`` makes ``low`` exclusive)
    choices : allowed values for strings
    """
    meta = {"unit": unit, "doc": doc, "low": low, "high": high,
            "low_open": low_open, "choices": choices}
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _type_of(cls: type, f: dataclasses.Field) -> Any:
    return _hints(cls)[f.name]


def _field_default(f: dataclasses.Field) -> Any:
    """A field's default value (calling its factory), or None when it has none."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


@dataclass(frozen=True)
class Config:
    """Base of all config dataclasses: validation, ``from_dict``, ``to_dict``."""

    _section: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            self._check_field(f)
        self.check()

    def check(self) -> None:
        """Cross-field checks; subclasses override. Raise :class:`ConfigError`."""

    def inert_fields(self) -> dict[str, str]:
        """``{field: why}`` for the fields that have no effect given the others (e.g. the
        kinematic scheme's bin edges under ``scheme = "margins"``); a name may reach one level
        down (``"qlearning.interrupt"``) for a field made inert by a sibling section; subclasses
        override. :meth:`from_dict` refuses a mapping that changes one of them."""
        return {}

    def _name(self, f: str) -> str:
        return f"{type(self).__name__}.{f}"

    def _check_field(self, f: dataclasses.Field) -> None:
        value = getattr(self, f.name)
        meta = f.metadata
        typ = _type_of(type(self), f)
        name = self._name(f.name)
        if dataclasses.is_dataclass(typ):
            if not isinstance(value, typ):
                raise ConfigError(f"{name} must be a {typ.__name__}, got {type(value).__name__}")
            return
        if typ is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{name} must be a number, got {value!r}")
            value = float(value)
            object.__setattr__(self, f.name, value)
            self._check_finite(name, value)
            self._check_range(name, value, meta)
        elif typ is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{name} must be an integer, got {value!r}")
            self._check_range(name, value, meta)
        elif typ is bool:
            if not isinstance(value, bool):
                raise ConfigError(f"{name} must be true or false, got {value!r}")
        elif typ is str:
            if not isinstance(value, str):
                raise ConfigError(f"{name} must be a string, got {value!r}")
            if meta.get("choices") and value not in meta["choices"]:
                raise ConfigError(f"{name} must be one of {list(meta['choices'])}, got {value!r}")
        elif typing.get_origin(typ) is tuple:
            if not isinstance(value, (tuple, list)):
                raise ConfigError(f"{name} must be a list of numbers, got {value!r}")
            if len(value) > MAX_LIST_LENGTH:
                raise ConfigError(f"{name} must have at most {MAX_LIST_LENGTH} entries, got {len(value)}")
            try:
                value = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(f"{name} must be a list of numbers, got {value!r}") from None
            object.__setattr__(self, f.name, value)
            for v in value:
                self._check_finite(name, v, "contain")
                self._check_range(name, v, meta)
        elif _is_optional(typ):
            if value is not None:
                inner = [a for a in typing.get_args(typ) if a is not type(None)][0]
                if inner is bool and not isinstance(value, bool):
                    raise ConfigError(f"{name} must be true, false or null, got {value!r}")
                if inner is int and (isinstance(value, bool) or not isinstance(value, int)):
                    raise ConfigError(f"{name} must be an integer or null, got {value!r}")
                if inner is float:
                    if isinstance(value, bool) or not isinstance(value, (int, float)):
                        raise ConfigError(f"{name} must be a number or null, got {value!r}")
                    object.__setattr__(self, f.name, float(value))
                    self._check_finite(name, float(value))
                if inner is not bool:
                    self._check_range(name, getattr(self, f.name), meta)

    @staticmethod
    def _check_finite(name: str, value: float, verb: str = "be") -> None:
        if math.isnan(value):
            raise ConfigError(f"{name} must not {verb} NaN")
        if not math.isfinite(value):
            raise ConfigError(f"{name} must not {verb} infinities, got {value}")

    def _check_order(self, low: str, high: str, unit: str = "") -> None:
        """Cross-field check of a range given by two fields: ``low <= high``."""
        lo, hi = getattr(self, low), getattr(self, high)
        if lo > hi:
            u = f" {unit}" if unit else ""
            raise ConfigError(f"{self._name(low)} ({lo}{u}) must not exceed {self._name(high)} ({hi}{u})")

    @staticmethod
    def _check_range(name: str, value: float, meta: typing.Mapping) -> None:
        low, high = meta.get("low"), meta.get("high")
        unit = meta.get("unit", "")
        unit = "" if unit in ("", "-") else f" {unit}"
        if low is not None:
            if meta.get("low_open") and not value > low:
                raise ConfigError(f"{name} must be > {low}{unit}, got {value}")
            if not meta.get("low_open") and not value >= low:
                raise ConfigError(f"{name} must be >= {low}{unit}, got {value}")
        if high is not None and not value <= high:
            raise ConfigError(f"{name} must be <= {high}{unit}, got {value}")
        if isinstance(value, float) and abs(value) > MAX_MAGNITUDE:
            raise ConfigError(f"{name} must be at most {MAX_MAGNITUDE:g} in magnitude, got {value:g}")

    @classmethod
    def from_dict(cls, data: typing.Mapping[str, Any] | None, base: "Config | None" = None, *,
                  check_inert: bool = True) -> "Config":
        """Build from a plain mapping (e.g. parsed TOML/JSON); unknown fields are errors, and so
        (``check_inert``, the default) is a field set to a new value that has no effect given the
        others (:meth:`inert_fields`). Code that reads back a config it saved itself (a checkpoint's)
        passes ``check_inert=False``: what was trained is loaded as it was.

        Fields the mapping leaves out keep ``base``'s values (default: the fields' defaults). A
        nested table overrides only the fields it names, on top of the field's own default value
        (e.g. ``{"base": {"seed": 1}}`` for a DQN config keeps DQN's frames and learning rate,
        and ``{"world": {"target": {"length_m": 5}}}`` keeps the target's 25 m/s speed cap), not
        on top of the nested type's defaults.
        """
        if data is None:
            data = {}
        if not isinstance(data, typing.Mapping):
            raise ConfigError(f"{cls.__name__} must be given as a table of fields, got {type(data).__name__} {_short(data)}")
        if not all(isinstance(k, str) for k in data):
            raise ConfigError(f"{cls.__name__}: field names must be strings, got {sorted(map(repr, data))[0]}")
        data = dict(data)
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(
                f"unknown config field '{unknown[0]}' in {cls.__name__} (known: {', '.join(known)})")
        kwargs = {}
        for key, value in data.items():
            typ = _type_of(cls, known[key])
            if dataclasses.is_dataclass(typ):
                if not isinstance(value, typing.Mapping):
                    raise ConfigError(f"{cls.__name__}.{key} must be a table of fields, got {_short(value)}")
                inner = getattr(base, key) if base is not None else _field_default(known[key])
                value = typ.from_dict(value, base=inner if isinstance(inner, typ) else None, check_inert=check_inert)
            kwargs[key] = value
        out = dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)
        if check_inert:
            out._refuse_inert(data, {k: getattr(base, k) if base is not None else _field_default(known[k])
                                     for k in data})
        return out

    def _refuse_inert(self, data: typing.Mapping[str, Any], before: dict[str, Any]) -> None:
        """:class:`ConfigError` when ``data`` sets a field of :meth:`inert_fields` to anything
        but the value it had before (``before``: the base's, or the default); a field named
        with its old value (a run's ``config.json`` names every field) passes."""
        for key, why in self.inert_fields().items():
            head, _, inner = key.partition(".")
            if head not in data:
                continue
            if not inner:
                changed, name = getattr(self, key) != before[key], self._name(key)
            elif isinstance(data[head], typing.Mapping) and inner in data[head]:
                sub = getattr(self, head)
                changed, name = getattr(sub, inner) != getattr(before[head], inner), sub._name(inner)
            else:
                continue
            if changed:
                raise ConfigError(f"{name} has no effect {why}; remove it, or change the setting that makes it count")

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable mapping (round-trips through :meth:`from_dict`)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, Config) else (list(v) if isinstance(v, tuple) else v)
        return out

    def replace(self, **changes: Any) -> "Config":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def describe(cls, prefix: str = "", default: "Config | None" = None) -> list[tuple[str, str, str, str]]:
        """Rows ``(field, default, unit, doc)`` for documentation and ``aseq config``.

        Defaults are read from the default instance itself, so a nested config whose
        parent sets it differently (the target's speed cap) shows the parent's value."""
        rows = []
        default = cls() if default is None else default
        for f in dataclasses.fields(cls):
            typ = _type_of(cls, f)
            if dataclasses.is_dataclass(typ):
                rows += typ.describe(prefix + f.name + ".", getattr(default, f.name))
            else:
                rows.append((prefix + f.name, repr(getattr(default, f.name)),
                             f.metadata.get("unit", ""), f.metadata.get("doc", "")))
        return rows


def _short(value: Any, n: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= n else text[:n] + "..."


def _is_optional(typ: Any) -> bool:
    return typing.get_origin(typ) in (typing.Union, types.UnionType) and type(None) in typing.get_args(typ)


# ----------------------------------------------------------------------------
# World
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class ActionSetConfig(Config):
    """Discrete longitudinal accelerations (paper eq4).

    Either an explicit ``values`` list or the grid ``a_min, a_min + step, ..., a_max``.
    """

    a_min: float = param(-6.0, "m/s^2", "strongest braking (most negative acceleration)", low=-30.0, high=0.0)
    a_max: float = param(3.0, "m/s^2", "strongest acceleration", low=0.0, high=30.0)
    step: float = param(1.0, "m/s^2", "grid spacing between actions (the grid may hold at most MAX_ACTIONS = 64)", low=0.0, low_open=True)
    values: tuple[float, ...] = param((), "m/s^2", "explicit action list (at most 64); overrides the grid when non-empty", low=-30.0, high=30.0)

    def check(self) -> None:
        n = len(self.values) if self.values else (self.a_max - self.a_min) / self.step + 1
        if n > MAX_ACTIONS:
            which = "values" if self.values else "step"
            raise ConfigError(f"{self._name(which)} gives {n:.0f} actions, more than the {MAX_ACTIONS} allowed "
                              f"(a_min={self.a_min}, a_max={self.a_max}, step={self.step} m/s^2)")
        vals = self.accelerations
        if len(vals) < 2:
            raise ConfigError(f"{self._name('values')} must give at least 2 actions, got {len(vals)}")
        if len(set(vals)) != len(vals):
            raise ConfigError(f"{self._name('values')} contains duplicates: {vals}")

    @property
    def accelerations(self) -> tuple[float, ...]:
        """The action set, ascending, in m/s^2."""
        if self.values:
            return tuple(sorted(self.values))
        n = int(math.floor((self.a_max - self.a_min) / self.step + 1e-9)) + 1
        return tuple(round(self.a_min + i * self.step, 9) for i in range(n))


@dataclass(frozen=True)
class VehicleConfig(Config):
    """One vehicle's footprint, speed cap and action set."""

    length_m: float = param(4.5, "m", "footprint length along the heading", low=0.5, high=30.0)
    width_m: float = param(1.8, "m", "footprint width", low=0.3, high=5.0)
    max_speed_mps: float = param(12.0, "m/s", "speed cap; speed is clipped to [0, max_speed_mps]", low=0.0, low_open=True, high=100.0)
    actions: ActionSetConfig = param(ActionSetConfig(), "-", "acceleration action set (eq4)")
    jerk_limit_mps3: float | None = param(None, "m/s^3", "actuator jerk limit: the applied acceleration moves towards the commanded one by at most jerk_limit_mps3 * dt per step (a = clip(u, a_prev - J dt, a_prev + J dt)); null: it jumps to the command (the paper). The action set must be closed under it (J dt a multiple of the grid spacing)", low=0.0, low_open=True, high=1000.0)

    def reach_mps2(self, dt_s: float) -> float:
        """The largest change of the applied acceleration in one step of ``dt_s`` (m/s^2; inf: none)."""
        return math.inf if self.jerk_limit_mps3 is None else self.jerk_limit_mps3 * dt_s


@dataclass(frozen=True)
class WorldConfig(Config):
    """The world (the four-way intersection or the roundabout) and the simulation clock (SPEC §1)."""

    lane_width_m: float = param(3.5, "m", "lane width; one lane per direction", low=2.0, high=6.0)
    approach_length_m: float = param(150.0, "m", "length of each approach road before the intersection box", low=10.0, high=10_000.0)
    exit_length_m: float = param(40.0, "m", "length of each exit road after the intersection box", low=5.0, high=10_000.0)
    dt_s: float = param(0.1, "s", "decision interval (eq1); at least MIN_DT_S = 1 ms", low=0.0, low_open=True, high=1.0)
    speed_limit_mps: float = param(12.0, "m/s", "legal speed limit v_max (43.2 km/h); caps the ego and enters the payoffs", low=0.0, low_open=True, high=100.0)
    collision_substeps: int = param(4, "-", "poses checked per step for overlap when collision_check is 'substeps'", low=1, high=100)
    ttc_cap_s: float = param(100.0, "s", "TTC reported in observations is clipped to this (the payoffs use the true, possibly infinite TTC)", low=1.0, high=10_000.0)
    collision_reward: float = param(-1.0, "-", "added to each agent's reward on the step a collision happens", low=-1e6, high=1e6)
    ego: VehicleConfig = param(VehicleConfig(actions=ActionSetConfig(step=0.5), jerk_limit_mps3=10.0), "-", "the ego (autonomous) vehicle; its speed cap must not exceed the speed limit; its actions are a 0.5 m/s^2 grid (19 from -6 to +3; the paper's is 1 m/s^2) and its actuator is jerk-limited (10 m/s^3: at most two 0.5 m/s^2 action steps per 0.1 s; docs/model.md, 'Comfort')")
    target: VehicleConfig = param(VehicleConfig(max_speed_mps=25.0), "-", "the target vehicle (may speed)")
    collision_check: str = param("swept", "-", "how overlaps within a step are found: 'swept' (conservative advancement; misses no overlap deeper than collision_tolerance_m) or 'substeps' (poses at collision_substeps times only; can miss a corner grazing through between them)", choices=("swept", "substeps"))
    collision_tolerance_m: float = param(1e-3, "m", "swept collision test: an overlap shallower than this may be missed (the smallest advance of the test)", low=0.0, low_open=True, high=0.5)
    layout: str = param("intersection", "-", "which world: 'intersection' (the paper's four-way crossing) or 'roundabout' (the single-lane roundabout of the paper's generalization test, envs.world.RoundaboutWorld)", choices=("intersection", "roundabout"))
    ring_radius_m: float = param(13.0, "m", "roundabout only: radius of the ring lane's centre line (13 m: a compact single-lane urban roundabout)", low=3.0, high=200.0)
    ring_entry_radius_m: float = param(12.0, "m", "roundabout only: radius of the entry and exit curves that join each arm tangentially to the ring", low=3.0, high=200.0)

    def inert_fields(self) -> dict[str, str]:
        """The roundabout's radii in the intersection, and each collision test's parameter under the other test."""
        out = {}
        if self.layout == "intersection":
            out.update(dict.fromkeys(("ring_radius_m", "ring_entry_radius_m"),
                                     "with layout = 'intersection' (the field is the roundabout's)"))
        if self.collision_check == "swept":
            out["collision_substeps"] = "with collision_check = 'swept' (the field is the 'substeps' test's)"
        else:
            out["collision_tolerance_m"] = "with collision_check = 'substeps' (the field is the 'swept' test's)"
        return out

    def check(self) -> None:
        if self.ring_radius_m <= self.lane_width_m:
            raise ConfigError(f"{self._name('ring_radius_m')} ({self.ring_radius_m} m) must exceed "
                              f"lane_width_m ({self.lane_width_m} m): the ring needs a central island")
        if self.dt_s < MIN_DT_S:
            raise ConfigError(f"{self._name('dt_s')} must be >= {MIN_DT_S} s, got {self.dt_s}")
        if self.ego.max_speed_mps > self.speed_limit_mps + 1e-9:
            raise ConfigError(
                f"{self._name('ego')}.max_speed_mps ({self.ego.max_speed_mps} m/s) must not exceed "
                f"speed_limit_mps ({self.speed_limit_mps} m/s): the ego obeys the limit")
        for agent in ("ego", "target"):
            veh = getattr(self, agent)
            if veh.jerk_limit_mps3 is None:
                continue
            r = veh.reach_mps2(self.dt_s)
            acc = veh.actions.accelerations
            off = [(a, u) for a in acc for u in acc
                   if min(abs(min(max(u, a - r), a + r) - x) for x in acc) > 1e-6]
            if off:
                a, u = off[0]
                raise ConfigError(
                    f"{self._name(agent)}.jerk_limit_mps3 = {veh.jerk_limit_mps3} m/s^3 gives a change of "
                    f"{r:g} m/s^2 per step of dt_s = {self.dt_s} s, which takes the applied acceleration off "
                    f"the action set (from {a:g} commanding {u:g}); make jerk_limit_mps3 * dt_s a multiple of "
                    f"the action spacing")


# ----------------------------------------------------------------------------
# Payoffs (paper §II.D and §III)
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class PayoffConfig(Config):
    """The standard safety/efficiency/comfort payoff U (paper eq5–eq14)."""

    beta: float = param(0.05, "1/m", "decay of E(t) = exp(-beta d) with distance to the intersection centre (eq6)", low=0.0, low_open=True)
    k1: float = param(1.0, "1/s", "sensitivity of the safety payoff to TTC (eq9)", low=0.0, low_open=True)
    ttc_min_s: float = param(1.0, "s", "TTC at which the safety payoff is 0 (eq9)", low=0.0)
    v_threshold_mps: float = param(2.0, "m/s", "threshold speed v_-: at or below it f_s = E(t+1) (eq9)", low=0.0)
    k2: float = param(1.0, "-", "sensitivity of the efficiency payoff to delay (eq10)", low=0.0, low_open=True)
    k3: float = param(1.0, "-", "sensitivity of the comfort payoff to acceleration change (eq12)", low=0.0)
    ttc_crit_s: float = param(3.0, "s", "critical TTC below which W_s rises from 1/3 toward 1 (eq13)", low=0.0, low_open=True)
    k_ws: float = param(1.0, "-", "steepness k of the adaptive safety weight (eq13)", low=0.0, low_open=True)
    adaptive_weights: bool | None = param(None, "-", "true: W_s(TTC) (eq13, eq14); false: fixed_weights (Case A); null (default): set by an agent's ablation, adaptive without one")
    fixed_weights: tuple[float, ...] = param((0.4, 0.3, 0.3), "-", "(W_s, W_e, W_c) when adaptive_weights is false", low=0.0, high=1.0)

    def check(self) -> None:
        if len(self.fixed_weights) != 3:
            raise ConfigError(f"{self._name('fixed_weights')} must have 3 entries (W_s, W_e, W_c), got {len(self.fixed_weights)}")
        if abs(sum(self.fixed_weights) - 1.0) > 1e-6:
            raise ConfigError(f"{self._name('fixed_weights')} must sum to 1, got {sum(self.fixed_weights)}")


@dataclass(frozen=True)
class MaliciousPayoffConfig(Config):
    """The malicious target's altered payoff (paper §III)."""

    distance_decay_m: float = param(10.0, "m", "D: distance decay of the safety term exp(-d/D)", low=0.0, low_open=True)
    ttc_decay_s: float = param(2.0, "s", "T: TTC decay of the safety term (1 - exp(-TTC/T))", low=0.0, low_open=True)
    adaptive_weights: bool = param(True, "-", "weight the terms with W_s(TTC) (eq13) like the standard payoff")
    fixed_weights: tuple[float, ...] = param((0.4, 0.3, 0.3), "-", "(W_s, W_e, W_c) when adaptive_weights is false", low=0.0, high=1.0)
    ttc_crit_s: float = param(3.0, "s", "critical TTC of the adaptive weight (eq13)", low=0.0, low_open=True)
    k_ws: float = param(1.0, "-", "steepness of the adaptive weight (eq13)", low=0.0, low_open=True)

    def check(self) -> None:
        PayoffConfig.check(self)  # same rule for fixed_weights


@dataclass(frozen=True)
class TrafficConfig(Config):
    """The junction with any number of vehicles (:mod:`envs.traffic`): what each agent observes,
    and the lawful traffic the env drives (:mod:`envs.drivers`)."""

    observed_vehicles: int = param(3, "-", "K: other vehicles in each agent's observation, the most relevant first (nearest conflict); missing ones are padding with a presence flag of 0", low=1, high=63)
    vehicle: VehicleConfig = param(VehicleConfig(), "-", "footprint, speed cap and acceleration range of a traffic vehicle (its actions' range bounds the driver's continuous acceleration)")
    desired_speed_mps: float = param(12.0, "m/s", "IDM desired speed v0 of lawful traffic", low=0.0, low_open=True, high=100.0)
    time_headway_s: float = param(1.5, "s", "IDM desired time headway T", low=0.0, high=10.0)
    min_gap_m: float = param(2.0, "m", "IDM jam distance s0 (bumper to bumper)", low=0.0, high=50.0)
    max_accel_mps2: float = param(2.0, "m/s^2", "IDM maximum acceleration a", low=0.0, low_open=True, high=30.0)
    comfort_decel_mps2: float = param(3.0, "m/s^2", "IDM comfortable deceleration b", low=0.0, low_open=True, high=30.0)
    exponent: float = param(4.0, "-", "IDM free-road exponent delta", low=1.0, high=10.0)
    critical_gap_s: float = param(2.0, "s", "gap acceptance: a driver goes before a vehicle of higher priority only if it clears the conflict at least this long before that vehicle arrives", low=0.0, high=20.0)


@dataclass(frozen=True)
class EnvConfig(Config):
    """Everything the intersection env needs besides the scenario."""

    world: WorldConfig = param(WorldConfig(), "-", "geometry, clock and vehicles")
    ego_payoff: str = param("standard", "-", "payoff model of the ego (a name registered with aseq_marl.model.payoffs.register_payoff; built in: standard, malicious)")
    target_payoff: str = param("malicious", "-", "payoff model of the target (registered name, as ego_payoff)")
    standard: PayoffConfig = param(PayoffConfig(), "-", "parameters of the standard payoff (eq5–eq14)")
    malicious: MaliciousPayoffConfig = param(MaliciousPayoffConfig(), "-", "parameters of the malicious payoff (§III)")

    def check(self) -> None:
        from aseq_marl.model.payoffs import payoff_models  # the registry lives beside the models
        known = payoff_models()
        for name in ("ego_payoff", "target_payoff"):
            value = getattr(self, name)
            if value not in known:
                raise ConfigError(f"{self._name(name)} must be a registered payoff model {list(known)}, got {value!r}")
