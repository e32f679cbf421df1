"""Scenarios as data: TOML files holding a list of ``[[scenario]]`` tables.

Minimal form (every other field has a default)::

    [[scenario]]
    name = "case_a"
    world = "intersection"          # or "roundabout": where it was written for; runs in either
    duration_s = 12.0
    ego = { distance_to_conflict_m = 40.0, speed_mps = 10.0 }
    target = { distance_to_conflict_m = 52.8, speed_mps = 13.2, behavior = "malicious" }

Optional fields: ``description`` (text), ``seed`` (int, for stochastic
behaviours), ``ego.accel_mps2`` / ``target.accel_mps2`` (the acceleration of the
step before the episode, m/s^2, which the comfort term compares against) and
``target.params`` (a table of the behaviour's parameters) and ``target.checkpoint``
(a path, for a learned target: ``behavior = "learned", checkpoint = "PATH"``). A
relative checkpoint path is resolved against the scenario file's folder; the
resolved path is passed to the behaviour as its ``checkpoint`` parameter (it
lands in ``target.params``; the file is read and verified by the agents layer).

**Vehicle lists.** Instead of ``ego`` and ``target`` a scenario may list its vehicles, each on a
route of the junction (:mod:`envs.routes`, ``APPROACH:MOVEMENT``) and placed by its distance to
the junction's entry line::

    [[scenario]]
    name = "t1"
    duration_s = 15.0
    [[scenario.vehicle]]
    role = "ego"                    # driven by the agent
    route = "S:straight"
    distance_to_entry_m = 30.0
    speed_mps = 10.0
    [[scenario.vehicle]]
    role = "target"                 # behaviour default: "malicious"
    route = "N:left"
    distance_to_entry_m = 38.0
    speed_mps = 13.0
    [[scenario.vehicle]]
    role = "traffic"                # behaviour default: "idm"; not an agent
    route = "E:straight"
    distance_to_entry_m = 25.0
    speed_mps = 9.0

Each vehicle table takes ``role`` (``ego``, ``target`` or ``traffic``), ``route``,
``distance_to_entry_m``, ``speed_mps`` and optionally ``accel_mps2``, and a target or traffic
vehicle ``behavior``, ``params`` and ``checkpoint`` as a duel's target does. A scenario lists
at most :data:`MAX_VEHICLES` vehicles, at least one of them an ego or a target, and does not
also give ``ego`` or ``target``. Its vehicles are :attr:`Scenario.vehicles` (:class:`VehicleInit`);
``Scenario.ego`` and ``Scenario.target`` are None; :func:`agent_names` names its agents.
:func:`traffic_suite` generates seeded suites of such scenarios.

A target's ``behavior`` is an opaque name here: the worlds know no policies.
The agents layer owns the names (:mod:`agents.registry`, where the scripted
behaviours of :mod:`agents.scripted` are registered and users add their own)
and checks name and parameters when it builds the target's policy
(:func:`agents.registry.check_scenarios` does it for a whole suite up front).

:func:`load_scenarios` validates the whole file before returning anything: a
malformed file raises one :class:`ScenarioError` naming the file, the scenario
and the field. A file is read within :data:`MAX_SCENARIO_FILE_BYTES` (64 MiB); a FIFO or a
device is refused unread, and a key given twice is an error. A :class:`Scenario` built in
code gets the same checks when it is constructed (:func:`check_scenario`), so one passed to an
env, e.g. through ``reset(options={"scenario": sc})``, is as valid as a file's.
:func:`random_suite` generates seeded randomized suites and :func:`dump_scenarios` writes
any suite back to TOML.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from aseq_marl.model.files import MAX_SCENARIO_FILE_BYTES, DuplicateKeyError, loads_toml, read_bounded
from envs.routes import RouteError, parse_route

WORLDS = ("intersection", "roundabout")
"""Worlds a scenario may name (``world.layout``, SPEC §1). A scenario is written relative to the
conflict point (distances and times to it, speeds, behaviour), so it means the same in either
world and runs in both: its ``world`` field records the world it was written for."""

# the random suites' ranges: one source for training, evaluation and ToM fitting
TARGET_SPEED_RANGE_MPS = (10.0, 18.0)
"""target speeds of :func:`random_suite` (m/s)"""
EGO_SPEED_RANGE_MPS = (8.0, 12.0)
"""ego speeds of :func:`random_suite` (m/s)"""
EGO_TIME_TO_CONFLICT_RANGE_S = (3.0, 5.0)
"""the ego's arrival time at the conflict point at constant speed (s)"""
ARRIVAL_GAP_RANGE_S = (-1.5, 1.5)
"""target's minus ego's arrival time at the conflict point (s)"""
EVAL_SUITE_SEED = 2024
"""seed of the random malicious evaluation suite (``aseq scenarios`` and ``aseq reproduce``)"""

# the wide suites: a little beyond the training distribution (issue 11's probe), for evaluation only
WIDE_TARGET_SPEED_RANGE_MPS = (9.0, 18.0)
"""target speeds of :func:`wide_suite` (m/s): down to 9 m/s, below training's lowest"""
WIDE_EGO_TIME_TO_CONFLICT_RANGE_S = (2.3, 6.3)
"""the ego's arrival time of :func:`wide_suite` (s): 0.7 s earlier and 1.3 s later than training's"""
WIDE_ARRIVAL_GAP_RANGE_S = (-1.2, 1.2)
"""arrival gaps of :func:`wide_suite` (s)"""
WIDE_DURATION_S = 15.0
"""episode length of :func:`wide_suite` (s; training's is 12 s)"""

SUITE_SPEC_KINDS = ("random", "wide", "traffic")
"""the generated suites a spec string names (:func:`suite_from_spec`): ``random:N:SEED[:BEHAVIOUR]``,
``wide:N:SEED[:BEHAVIOUR]`` and ``traffic:N:SEED:K``"""

# the traffic suites (traffic_suite): the ego and the target drawn as random_suite draws them, at the entry line
TRAFFIC_SPEED_RANGE_MPS = (6.0, 12.0)
"""speeds of :func:`traffic_suite`'s traffic vehicles (m/s)"""
TRAFFIC_TIME_TO_ENTRY_RANGE_S = (1.5, 7.0)
"""a traffic vehicle's arrival time at its entry line at constant speed (s)"""
VEHICLE_LENGTH_M = 4.5
"""the vehicle length :func:`traffic_suite` spaces vehicles of one approach lane by (m)"""
MIN_BUMPER_GAP_M = 3.0
"""the least bumper-to-bumper gap between two vehicles of one approach lane at the start (m)"""
EGO_ROUTE = "S:straight"
"""the ego's route in :func:`traffic_suite`"""


class ScenarioError(ValueError):
    """A scenario file or scenario is malformed; the message names scenario and field."""


@dataclass(frozen=True)
class EgoInit:
    """Initial state of the ego."""

    distance_to_conflict_m: float
    """distance along the path from the vehicle's centre to the conflict point (m, >= 0)"""
    speed_mps: float
    """initial speed (m/s, >= 0)"""
    accel_mps2: float = 0.0
    """acceleration of the step before the episode (m/s^2)"""


@dataclass(frozen=True)
class TargetInit(EgoInit):
    """Initial state and behaviour of the target."""

    behavior: str = "malicious"
    """behaviour name, resolved by the agents layer (:mod:`agents.registry`)"""
    params: Mapping[str, Any] = field(default_factory=dict)
    """keyword parameters of the behaviour's policy class"""


ROLES = ("ego", "target", "traffic")
"""the roles of a listed vehicle (:class:`VehicleInit`): ``ego`` and ``target`` are agents, ``traffic`` is not"""

DEFAULT_BEHAVIORS = {"ego": "", "target": "malicious", "traffic": "idm"}
"""each role's behaviour when a vehicle table gives none (the ego is driven by the agent: no behaviour)"""


@dataclass(frozen=True)
class VehicleInit:
    """Initial state, route and behaviour of one vehicle of a vehicle-list scenario."""

    role: str
    """``"ego"`` or ``"target"`` (agents of the env) or ``"traffic"`` (driven by its behaviour, not an agent)"""
    route: str
    """the route it drives, ``APPROACH:MOVEMENT`` (:mod:`envs.routes`, e.g. ``"S:straight"``)"""
    distance_to_entry_m: float
    """distance along its route from the vehicle's centre to the junction's entry line, the arc length
    where the route first enters the junction region (:attr:`envs.routes.Junction.inside`) (m, >= 0)"""
    speed_mps: float
    """initial speed (m/s, >= 0)"""
    accel_mps2: float = 0.0
    """acceleration of the step before the episode (m/s^2)"""
    behavior: str = ""
    """behaviour name, resolved by the agents layer or the world (scenario files default it per role:
    ``"malicious"`` for a target, ``"idm"`` for traffic, ``""`` for the ego, which the agent drives)"""
    params: Mapping[str, Any] = field(default_factory=dict)
    """keyword parameters of the behaviour (a ``checkpoint`` path lands here, resolved)"""

    def to_dict(self) -> dict[str, Any]:
        """The vehicle's table as a scenario file writes it (:func:`scenario_from_dict` reads it back)."""
        d: dict[str, Any] = {"role": self.role, "route": self.route, "distance_to_entry_m": self.distance_to_entry_m,
                             "speed_mps": self.speed_mps, "accel_mps2": self.accel_mps2}
        if self.behavior or self.role != "ego":
            d["behavior"] = self.behavior
        params = dict(self.params)
        checkpoint = params.pop("checkpoint", None)
        if params:
            d["params"] = params
        if checkpoint is not None:  # written as the vehicle's own field (resolved on load)
            d["checkpoint"] = checkpoint
        return d


@dataclass(frozen=True)
class Scenario:
    """One initial condition of an episode: a duel (``ego`` and ``target``, :attr:`is_duel`) or a
    list of vehicles on routes (``vehicles``; then ``ego`` and ``target`` are None)."""

    name: str
    ego: EgoInit | None = None
    """the duel's ego (None in a vehicle-list scenario)"""
    target: TargetInit | None = None
    """the duel's target (None in a vehicle-list scenario)"""
    world: str = "intersection"
    duration_s: float = 12.0
    """time limit (s); the episode is truncated after it"""
    seed: int | None = None
    """seed for stochastic behaviours (None: the env's generator)"""
    description: str = ""
    vehicles: tuple[VehicleInit, ...] = ()
    """the vehicles of a vehicle-list scenario, in file order (empty for a duel)"""

    def __post_init__(self) -> None:
        if not isinstance(self.vehicles, tuple):
            object.__setattr__(self, "vehicles", tuple(self.vehicles))
        if self.vehicles and (self.ego is not None or self.target is not None):
            raise ScenarioError(f"scenario {self.name!r}: a scenario lists vehicles or has an ego and a target, not both")
        if not self.vehicles and (self.ego is None or self.target is None):
            raise ScenarioError(f"scenario {self.name!r}: a duel needs both an ego and a target (or list the vehicles)")
        check_scenario(self)

    @property
    def is_duel(self) -> bool:
        """True for the two-vehicle form (``ego`` and ``target``), False for a vehicle list."""
        return not self.vehicles

    def arrival_gap_s(self) -> float:
        """Target's minus ego's arrival time at constant speed (s): for a duel at the conflict point;
        for a vehicle list at their entry lines, of the first ego and the first target listed (the
        routes' conflict point lies a few metres inside the junction, at a different distance on
        each). :class:`ScenarioError` for a vehicle list without an ego or without a target."""
        if self.is_duel:
            t_e = self.ego.distance_to_conflict_m / max(self.ego.speed_mps, 1e-9)
            t_t = self.target.distance_to_conflict_m / max(self.target.speed_mps, 1e-9)
            return t_t - t_e
        first = {}
        for v in self.vehicles:
            first.setdefault(v.role, v)
        if "ego" not in first or "target" not in first:
            raise ScenarioError(f"scenario {self.name!r}: arrival_gap_s needs an ego and a target among its vehicles")
        e, t = first["ego"], first["target"]
        return t.distance_to_entry_m / max(t.speed_mps, 1e-9) - e.distance_to_entry_m / max(e.speed_mps, 1e-9)

    def to_dict(self) -> dict[str, Any]:
        """The scenario's table as a scenario file writes it (:func:`scenario_from_dict` reads it back);
        a vehicle list as ``vehicle``, a list of vehicle tables."""
        if not self.is_duel:
            d: dict[str, Any] = {"name": self.name, "world": self.world, "duration_s": self.duration_s}
            if self.seed is not None:
                d["seed"] = self.seed
            d["description"] = self.description
            d["vehicle"] = [v.to_dict() for v in self.vehicles]
            return d
        d = dataclasses.asdict(self)
        del d["vehicles"]
        d["target"]["params"] = dict(self.target.params)
        if "checkpoint" in d["target"]["params"]:  # written as the target's own field (resolved on load)
            d["target"]["checkpoint"] = d["target"]["params"].pop("checkpoint")
        if d["seed"] is None:
            del d["seed"]
        return d


def agent_names(sc: Scenario) -> list[str]:
    """The env's agent names for ``sc``: ``["ego", "target"]`` for a duel and for a vehicle list of
    exactly one ego, one target and (perhaps) traffic; otherwise ``ego_0, ego_1, ...`` then
    ``target_0, target_1, ...``, numbered per role in list order. Traffic vehicles are not agents."""
    if sc.is_duel:
        return ["ego", "target"]
    roles = [v.role for v in sc.vehicles]
    n_ego, n_target = roles.count("ego"), roles.count("target")
    if n_ego == 1 and n_target == 1:
        return ["ego", "target"]
    return [f"ego_{i}" for i in range(n_ego)] + [f"target_{i}" for i in range(n_target)]


MAX_NAME_LENGTH = 128
"""Longest scenario name accepted (names become file names, e.g. ``<name>.rrd``)."""

MAX_DURATION_S = 3600.0
"""Longest scenario accepted (s): an hour of 0.1 s steps is 36,000 steps."""

MAX_DISTANCE_M = 10_000.0
"""Farthest start from the conflict point (m); the world's approach road is shorter still."""

MAX_SPEED_MPS = 100.0
"""Fastest initial speed (m/s); the vehicle's own cap is checked by the env."""

MAX_ACCEL_MPS2 = 30.0
"""Largest initial (previous-step) acceleration in magnitude (m/s^2)."""

MAX_SCENARIOS = 1_000_000
"""Most scenarios one file or suite may hold (a file is also bounded by its size,
:data:`MAX_SCENARIO_FILE_BYTES`: about 200,000 duels; generated suites reach this)."""

MAX_VEHICLES = 64
"""Most vehicles one vehicle-list scenario may list."""


BIDI_CONTROLS = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
"""Unicode bidirectional marks, embeddings, overrides and isolates: refused in names."""


def check_name(name: Any, where: str = "field 'name'") -> str:
    """A scenario name that is safe as a file name: a non-empty string of at most
    :data:`MAX_NAME_LENGTH` characters, without ``/``, ``\\``, NUL or other control
    characters or bidirectional overrides (:data:`BIDI_CONTROLS`: a file name that displays
    reversed), not ``.``/``..`` and not starting with ``.`` (no traversal, no hidden files)."""
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"{where} must be a non-empty string, got {name!r}")
    if len(name) > MAX_NAME_LENGTH:
        raise ScenarioError(f"{where} must be at most {MAX_NAME_LENGTH} characters, got {len(name)}")
    bad = next((c for c in name if c in "/\\:" or ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0 or c in BIDI_CONTROLS), None)
    if bad is not None:
        raise ScenarioError(f"{where} must not contain path separators or control characters, got {name!r}")
    if name.startswith(".") or name != name.strip():
        raise ScenarioError(f"{where} must not start with '.' or with or end in spaces, got {name!r}")
    return name


_SCENARIO_FIELDS = {"name", "world", "duration_s", "ego", "target", "vehicle", "seed", "description"}
_EGO_FIELDS = {"distance_to_conflict_m", "speed_mps", "accel_mps2"}
_TARGET_FIELDS = _EGO_FIELDS | {"behavior", "params", "checkpoint"}
_LISTED_FIELDS = {"role", "route", "distance_to_entry_m", "speed_mps", "accel_mps2", "behavior", "params", "checkpoint"}


def _number(where: str, value: Any, *, low: float | None = 0.0, high: float | None = None, unit: str = "") -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or math.isnan(value):
        raise ScenarioError(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{where} must be finite, got {value!r}")
    if low is not None and value < low:
        raise ScenarioError(f"{where} must be >= {low}{unit}, got {value}")
    if high is not None and value > high:
        raise ScenarioError(f"{where} must be <= {high:g}{unit}, got {value}")
    return float(value)


def _vehicle(name: str, raw: Any, allowed: set[str]) -> dict[str, Any]:
    """Validate the ``ego`` or ``target`` table; messages read ``field 'ego.speed_mps' ...``."""
    f = lambda key: f"field '{name}.{key}'"  # noqa: E731
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"field '{name}' must be a table, got {raw!r}")
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ScenarioError(f"{f(unknown[0])} is not a known field (known: {', '.join(sorted(allowed))})")
    for req in ("distance_to_conflict_m", "speed_mps"):
        if req not in raw:
            raise ScenarioError(f"{f(req)} is missing")
    return {
        "distance_to_conflict_m": _number(f("distance_to_conflict_m"), raw["distance_to_conflict_m"],
                                          high=MAX_DISTANCE_M, unit=" m"),
        "speed_mps": _number(f("speed_mps"), raw["speed_mps"], high=MAX_SPEED_MPS, unit=" m/s"),
        "accel_mps2": _number(f("accel_mps2"), raw.get("accel_mps2", 0.0), low=-MAX_ACCEL_MPS2,
                              high=MAX_ACCEL_MPS2, unit=" m/s^2"),
    }


def _behaviour(where: str, raw: Mapping[str, Any], default: str,
               base_dir: str | Path | None) -> tuple[str, dict[str, Any]]:
    """Validate ``behavior``, ``params`` and ``checkpoint`` of the table ``where`` (``'target'``,
    ``'vehicle[2]'``); a checkpoint is resolved against ``base_dir`` and lands in the params."""
    behavior = raw.get("behavior", default)
    if not isinstance(behavior, str) or not behavior.isidentifier():
        raise ScenarioError(f"field '{where}.behavior' must be a behaviour name (letters, digits, '_'), got {behavior!r}")
    params = raw.get("params", {})
    if not isinstance(params, Mapping):
        raise ScenarioError(f"field '{where}.params' must be a table, got {params!r}")
    for key, value in params.items():
        if not isinstance(value, (bool, int, float, str)):
            raise ScenarioError(f"field '{where}.params.{key}' must be a number, a boolean or a string, got {value!r}")
    if "checkpoint" in raw:
        ck = raw["checkpoint"]
        if not isinstance(ck, str) or not ck.strip() or "\x00" in ck:
            raise ScenarioError(f"field '{where}.checkpoint' must be a non-empty path string, got {ck!r}")
        if "checkpoint" in params:
            raise ScenarioError(f"field '{where}.checkpoint' is given twice (also as '{where}.params.checkpoint')")
        p = Path(ck).expanduser()
        params = dict(params, checkpoint=str(p if p.is_absolute() else Path(base_dir or ".") / p))
    return behavior, dict(params)


def _listed_vehicle(i: int, raw: Any, base_dir: str | Path | None) -> VehicleInit:
    """Validate the ``i``-th ``[[scenario.vehicle]]`` table; messages read ``field 'vehicle[2].route' ...``."""
    where = f"vehicle[{i}]"
    f = lambda key: f"field '{where}.{key}'"  # noqa: E731
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"field '{where}' must be a table, got {raw!r}")
    unknown = sorted(map(str, set(raw) - _LISTED_FIELDS))
    if unknown:
        raise ScenarioError(f"{f(unknown[0])} is not a known field (known: {', '.join(sorted(_LISTED_FIELDS))})")
    for req in ("role", "route", "distance_to_entry_m", "speed_mps"):
        if req not in raw:
            raise ScenarioError(f"{f(req)} is missing")
    role = raw["role"]
    if not isinstance(role, str) or role not in ROLES:
        raise ScenarioError(f"{f('role')} is {role!r}, which is not a known role (known: {', '.join(ROLES)})")
    route = raw["route"]
    try:
        parse_route(route)
    except RouteError as exc:
        raise ScenarioError(f"{f('route')} is not a route: {exc}") from None
    numbers = {
        "distance_to_entry_m": _number(f("distance_to_entry_m"), raw["distance_to_entry_m"], high=MAX_DISTANCE_M,
                                       unit=" m"),
        "speed_mps": _number(f("speed_mps"), raw["speed_mps"], high=MAX_SPEED_MPS, unit=" m/s"),
        "accel_mps2": _number(f("accel_mps2"), raw.get("accel_mps2", 0.0), low=-MAX_ACCEL_MPS2, high=MAX_ACCEL_MPS2,
                              unit=" m/s^2"),
    }
    if role == "ego":
        given = next((k for k in ("behavior", "params", "checkpoint") if k in raw), None)
        if given is not None and not (given == "behavior" and raw["behavior"] == ""):
            raise ScenarioError(f"{f(given)} cannot be given for an ego (the agent drives it), got {raw[given]!r}")
        behavior, params = "", {}
    else:
        behavior, params = _behaviour(where, raw, DEFAULT_BEHAVIORS[role], base_dir)
    return VehicleInit(role=role, route=route, behavior=behavior, params=params, **numbers)


def _vehicle_list(raw: Any, base_dir: str | Path | None) -> tuple[VehicleInit, ...]:
    """Validate a scenario's ``[[scenario.vehicle]]`` tables."""
    if not isinstance(raw, list):
        raise ScenarioError(f"field 'vehicle' must be an array of tables ([[scenario.vehicle]]), got {raw!r}")
    if len(raw) > MAX_VEHICLES:
        raise ScenarioError(f"field 'vehicle' lists {len(raw)} vehicles, more than the {MAX_VEHICLES} allowed")
    vehicles = tuple(_listed_vehicle(i, v, base_dir) for i, v in enumerate(raw))
    if not any(v.role in ("ego", "target") for v in vehicles):
        raise ScenarioError("field 'vehicle' must list at least one vehicle with role 'ego' or 'target' (an agent)")
    return vehicles


def _check_numbers(where: str, v: Any, distance: str) -> None:
    """The file loader's ranges for a vehicle object's distance, speed and previous acceleration."""
    _number(f"field '{where}.{distance}'", getattr(v, distance), high=MAX_DISTANCE_M, unit=" m")
    _number(f"field '{where}.speed_mps'", v.speed_mps, high=MAX_SPEED_MPS, unit=" m/s")
    _number(f"field '{where}.accel_mps2'", v.accel_mps2, low=-MAX_ACCEL_MPS2, high=MAX_ACCEL_MPS2, unit=" m/s^2")


def _check_behaviour(where: str, behavior: Any, params: Any) -> None:
    """A behaviour object's name (empty: the role's default) and parameters, as files give them."""
    if not isinstance(behavior, str) or (behavior and not behavior.isidentifier()):
        raise ScenarioError(f"field '{where}.behavior' must be a behaviour name (letters, digits, '_'), got {behavior!r}")
    if not isinstance(params, Mapping):
        raise ScenarioError(f"field '{where}.params' must be a table, got {params!r}")
    for key, value in params.items():
        if not isinstance(key, str) or not isinstance(value, (bool, int, float, str, np.integer, np.floating)):
            raise ScenarioError(f"field '{where}.params.{key}' must be a number, a boolean or a string, got {value!r}")


def _check_duel(sc: "Scenario") -> None:
    for role, cls in (("ego", EgoInit), ("target", TargetInit)):
        v = getattr(sc, role)
        if not isinstance(v, cls):
            raise ScenarioError(f"field '{role}' must be an envs.scenarios.{cls.__name__}, got {type(v).__name__}")
        _check_numbers(role, v, "distance_to_conflict_m")
    _check_behaviour("target", sc.target.behavior, sc.target.params)


def _check_listed(sc: "Scenario") -> None:
    if len(sc.vehicles) > MAX_VEHICLES:
        raise ScenarioError(f"field 'vehicle' lists {len(sc.vehicles)} vehicles, more than the {MAX_VEHICLES} allowed")
    for i, v in enumerate(sc.vehicles):
        where = f"vehicle[{i}]"
        if not isinstance(v, VehicleInit):
            raise ScenarioError(f"field '{where}' must be an envs.scenarios.VehicleInit, got {type(v).__name__}")
        if v.role not in ROLES:
            raise ScenarioError(f"field '{where}.role' is {v.role!r}, which is not a known role (known: {', '.join(ROLES)})")
        try:
            parse_route(v.route)
        except RouteError as exc:
            raise ScenarioError(f"field '{where}.route' is not a route: {exc}") from None
        _check_numbers(where, v, "distance_to_entry_m")
        if v.role == "ego" and (v.behavior or v.params):
            raise ScenarioError(f"field '{where}.behavior' cannot be given for an ego (the agent drives it), "
                                f"got {v.behavior!r} {dict(v.params)!r}")
        _check_behaviour(where, v.behavior, v.params)
    if not any(v.role in ("ego", "target") for v in sc.vehicles):
        raise ScenarioError("field 'vehicle' must list at least one vehicle with role 'ego' or 'target' (an agent)")


def check_scenario(sc: "Scenario") -> "Scenario":
    """The checks :func:`scenario_from_dict` applies to a file's table, applied to a
    :class:`Scenario` object (every one runs them when it is built, so a scenario made in code
    and passed to an env, e.g. through ``reset(options={"scenario": sc})``, is as valid as a
    file's): a safe name, a known world, a duration in (0, MAX_DURATION_S], finite distances
    and speeds in their ranges, behaviour names and plain parameters. :class:`ScenarioError`
    naming the scenario and the field; returns ``sc``."""
    check_name(sc.name)
    try:
        if sc.world not in WORLDS:
            raise ScenarioError(f"field 'world' is {sc.world!r}, which is not a known world (known: {', '.join(WORLDS)})")
        duration = _number("field 'duration_s'", sc.duration_s, unit=" s")
        if not 0 < duration <= MAX_DURATION_S:
            raise ScenarioError(f"field 'duration_s' must be > 0 s and <= {MAX_DURATION_S:g} s, got {duration}")
        if sc.seed is not None and (isinstance(sc.seed, (bool, np.bool_)) or not isinstance(sc.seed, (int, np.integer))
                                    or sc.seed < 0):
            raise ScenarioError(f"field 'seed' must be a non-negative integer, got {sc.seed!r}")
        if not isinstance(sc.description, str):
            raise ScenarioError(f"field 'description' must be a string, got {sc.description!r}")
        _check_duel(sc) if sc.is_duel else _check_listed(sc)
    except ScenarioError as exc:
        raise ScenarioError(f"scenario {sc.name!r}: {exc}") from None
    return sc


def scenario_from_dict(raw: Any, index: int = 0, base_dir: str | Path | None = None) -> Scenario:
    """Validate one scenario table; raise :class:`ScenarioError` naming the field.

    ``base_dir``: the folder a relative ``target.checkpoint`` (or a listed vehicle's
    ``checkpoint``) is resolved against (the scenario file's; None: the current folder)."""
    label = f"scenario #{index + 1}"
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{label} must be a table, got {raw!r}")
    try:
        name = check_name(raw.get("name"))
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: {exc}") from None
    label = f"scenario {name!r}"
    unknown = sorted(map(str, set(raw) - _SCENARIO_FIELDS))
    if unknown:
        raise ScenarioError(f"{label}: field {unknown[0]!r} is not a known field (known: {', '.join(sorted(_SCENARIO_FIELDS))})")
    world = raw.get("world", "intersection")
    if world not in WORLDS:
        raise ScenarioError(f"{label}: field 'world' is {world!r}, which is not a known world (known: {', '.join(WORLDS)})")
    listed = "vehicle" in raw
    if listed:
        both = next((k for k in ("ego", "target") if k in raw), None)
        if both is not None:
            raise ScenarioError(f"{label}: field {both!r} cannot be given with [[scenario.vehicle]] tables "
                                f"(list the {both} as a vehicle with role = {both!r})")
    else:
        for req in ("ego", "target"):
            if req not in raw:
                hint = " (give ego and target, or list [[scenario.vehicle]] tables)" if "ego" not in raw else ""
                raise ScenarioError(f"{label}: field {req!r} is missing{hint}")
    try:
        duration = _number("field 'duration_s'", raw.get("duration_s", 12.0), unit=" s")
        if not 0 < duration <= MAX_DURATION_S:
            raise ScenarioError(f"field 'duration_s' must be > 0 s and <= {MAX_DURATION_S:g} s, got {duration}")
        if listed:
            vehicles = _vehicle_list(raw["vehicle"], base_dir)
        else:
            ego = EgoInit(**_vehicle("ego", raw["ego"], _EGO_FIELDS))
            traw = raw["target"]
            tgt = _vehicle("target", traw, _TARGET_FIELDS)
            behavior, params = _behaviour("target", traw, "malicious", base_dir)
        seed = raw.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise ScenarioError(f"field 'seed' must be a non-negative integer, got {seed!r}")
        desc = raw.get("description", "")
        if not isinstance(desc, str):
            raise ScenarioError(f"field 'description' must be a string, got {desc!r}")
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: {exc}") from None
    if listed:
        return Scenario(name=name, world=world, duration_s=duration, seed=seed, description=desc, vehicles=vehicles)
    return Scenario(name=name, ego=ego, target=TargetInit(behavior=behavior, params=params, **tgt),
                    world=world, duration_s=duration, seed=seed, description=desc)


def parse_scenarios(data: Mapping[str, Any], source: str = "<data>",
                    base_dir: str | Path | None = None) -> list[Scenario]:
    """Validate a parsed TOML document ``{"scenario": [...]}`` (``base_dir``: see
    :func:`scenario_from_dict`)."""
    try:
        if not isinstance(data, Mapping):
            raise ScenarioError(f"expected a table of [[scenario]] tables, got {type(data).__name__}")
        unknown = sorted(map(str, set(data) - {"scenario"}))
        if unknown:
            raise ScenarioError(f"top-level key {unknown[0]!r} is not known (expected [[scenario]] tables)")
        raw = data.get("scenario")
        if not isinstance(raw, list) or not raw:
            raise ScenarioError("no [[scenario]] tables found")
        if len(raw) > MAX_SCENARIOS:
            raise ScenarioError(f"{len(raw)} scenarios, more than the {MAX_SCENARIOS} allowed")
        out = [scenario_from_dict(r, i, base_dir) for i, r in enumerate(raw)]
        check_unique(out)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return out


def check_unique(scenarios: list[Scenario]) -> None:
    """Raise :class:`ScenarioError` on the first repeated name (one pass, O(n))."""
    seen: set[str] = set()
    for s in scenarios:
        if s.name in seen:
            raise ScenarioError(f"scenario name {s.name!r} appears more than once")
        seen.add(s.name)


def load_scenarios(path: str | Path) -> list[Scenario]:
    """Load and validate a scenario file. ``path`` may be a built-in name such as ``"paper"``,
    or a generated suite's spec (:func:`suite_from_spec`, e.g. ``"wide:300:7"`` or
    ``"traffic:50:1:4"``) when no file of that name exists."""
    if isinstance(path, str) and not path.strip():
        raise ScenarioError("scenario file name is empty (a TOML path, a built-in suite or KIND:N:SEED)")
    p = Path(path)
    if isinstance(path, str) and path.split(":", 1)[0] in SUITE_SPEC_KINDS and ":" in path and not p.exists():
        return suite_from_spec(path)
    if not p.exists() and not p.suffix:
        builtin = resources.files("envs") / "scenarios" / f"{path}.toml"
        if builtin.is_file():
            return parse_scenarios(loads_toml(builtin.read_text()), f"built-in {path}")
    if p.is_dir():
        raise ScenarioError(f"scenario file {str(path)!r} is a folder, expected a TOML file")
    if not p.exists():
        raise ScenarioError(f"scenario file {str(path)!r} does not exist (built-in: {', '.join(builtin_suites())})")
    data = read_scenario_toml(p)
    return parse_scenarios(data, str(p), p.resolve().parent)


def read_scenario_toml(path: Path) -> dict[str, Any]:
    """The parsed TOML of a scenario file, read within :data:`MAX_SCENARIO_FILE_BYTES`
    (:func:`aseq_marl.model.files.read_bounded`: a FIFO or a device is refused unread);
    :class:`ScenarioError` naming the file when it is not a regular file, too large, not
    UTF-8 TOML, or gives a key twice."""
    try:
        return loads_toml(read_bounded(path, MAX_SCENARIO_FILE_BYTES, "scenario file", ScenarioError).decode("utf-8"))
    except DuplicateKeyError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: not valid TOML: nested too deeply") from None
    except OSError as exc:
        raise ScenarioError(f"scenario file {str(path)!r} cannot be read: {exc.strerror or exc}") from None


def builtin_suites() -> list[str]:
    """Names of the scenario files shipped with the package."""
    return sorted(f.name[:-5] for f in (resources.files("envs") / "scenarios").iterdir() if f.name.endswith(".toml"))


def random_suite(n: int, seed: int, *, target_speed_mps: tuple[float, float] = TARGET_SPEED_RANGE_MPS,
                 ego_speed_mps: tuple[float, float] = EGO_SPEED_RANGE_MPS,
                 ego_time_to_conflict_s: tuple[float, float] = EGO_TIME_TO_CONFLICT_RANGE_S,
                 arrival_gap_s: tuple[float, float] = ARRIVAL_GAP_RANGE_S,
                 behaviors: Mapping[str, float] | None = None,
                 duration_s: float = 12.0, prefix: str = "rand") -> list[Scenario]:
    """A seeded randomized suite.

    The ego arrives at the conflict point after ``ego_time_to_conflict_s``
    (at constant speed), the target ``arrival_gap_s`` later (negative: earlier).
    ``behaviors`` maps behaviour names to sampling weights (default: all
    malicious; the names are checked by the agents layer). Same arguments, same suite.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= MAX_SCENARIOS:
        raise ScenarioError(f"random_suite: n must be an integer in [0, {MAX_SCENARIOS}], got {n!r}")
    check_name(prefix, "random_suite: prefix")
    if not 0 < duration_s <= MAX_DURATION_S:
        raise ScenarioError(f"random_suite: duration_s must be > 0 s and <= {MAX_DURATION_S:g} s, got {duration_s}")
    for what, (lo, hi) in (("target_speed_mps", target_speed_mps), ("ego_speed_mps", ego_speed_mps),
                           ("ego_time_to_conflict_s", ego_time_to_conflict_s), ("arrival_gap_s", arrival_gap_s)):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ScenarioError(f"random_suite: {what} must be finite, got ({lo}, {hi})")
        if lo > hi:
            raise ScenarioError(f"random_suite: {what} minimum ({lo}) must not exceed its maximum ({hi})")
    for what, (lo, _) in (("target_speed_mps", target_speed_mps), ("ego_speed_mps", ego_speed_mps),
                          ("ego_time_to_conflict_s", ego_time_to_conflict_s)):
        if lo < 0:
            raise ScenarioError(f"random_suite: {what} minimum must be >= 0, got {lo}")
    for what, (_, hi) in (("target_speed_mps", target_speed_mps), ("ego_speed_mps", ego_speed_mps)):
        if hi > MAX_SPEED_MPS:
            raise ScenarioError(f"random_suite: {what} maximum must be <= {MAX_SPEED_MPS:g} m/s, got {hi}")
    far = max(ego_speed_mps[1] * ego_time_to_conflict_s[1],
              target_speed_mps[1] * max(ego_time_to_conflict_s[1] + arrival_gap_s[1], 0.5))
    if far > MAX_DISTANCE_M:  # what load_scenarios refuses, so a written suite always loads back
        raise ScenarioError(f"random_suite: the speed and time ranges (ego_time_to_conflict_s, arrival_gap_s) start "
                            f"a vehicle up to {far:g} m from the conflict point, more than {MAX_DISTANCE_M:g} m")
    behaviors = dict(behaviors or {"malicious": 1.0})
    for b, w in behaviors.items():
        if not isinstance(b, str) or not b.isidentifier():
            raise ScenarioError(f"random_suite: behaviour name must be an identifier, got {b!r}")
        if not (w >= 0 and math.isfinite(w)):
            raise ScenarioError(f"random_suite: weight of {b!r} must be >= 0, got {w}")
    names = list(behaviors)
    weights = np.array([behaviors[b] for b in names], dtype=float)
    if weights.sum() <= 0:
        raise ScenarioError("random_suite: behaviour weights sum to 0")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        v_e = float(rng.uniform(*ego_speed_mps))
        t_e = float(rng.uniform(*ego_time_to_conflict_s))
        v_t = float(rng.uniform(*target_speed_mps))
        gap = float(rng.uniform(*arrival_gap_s))
        beh = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        t_t = max(t_e + gap, 0.5)
        out.append(Scenario(
            name=f"{prefix}_{i:04d}",
            ego=EgoInit(round(v_e * t_e, 3), round(v_e, 3)),
            target=TargetInit(round(v_t * t_t, 3), round(v_t, 3), behavior=beh),
            duration_s=duration_s, seed=int(rng.integers(2**31 - 1)),
            description=f"random: arrival gap {gap:+.2f} s"))
    return out


def wide_suite(n: int, seed: int, *, behaviors: Mapping[str, float] | None = None,
               prefix: str = "wide") -> list[Scenario]:
    """A seeded suite drawn a little wider than training's (:data:`WIDE_TARGET_SPEED_RANGE_MPS`,
    :data:`WIDE_EGO_TIME_TO_CONFLICT_RANGE_S`, :data:`WIDE_ARRIVAL_GAP_RANGE_S`, ego speeds
    :data:`EGO_SPEED_RANGE_MPS`, :data:`WIDE_DURATION_S` episodes): a test of generalization
    on scenarios that training and model selection never saw."""
    return random_suite(n, seed, target_speed_mps=WIDE_TARGET_SPEED_RANGE_MPS,
                        ego_time_to_conflict_s=WIDE_EGO_TIME_TO_CONFLICT_RANGE_S,
                        arrival_gap_s=WIDE_ARRIVAL_GAP_RANGE_S, behaviors=behaviors,
                        duration_s=WIDE_DURATION_S, prefix=prefix)


_PLACEMENT_TRIES = 20
"""draws of a vehicle's start in :func:`traffic_suite` before it is placed behind its lane's rearmost vehicle"""


@functools.lru_cache(maxsize=None)
def _conflicting(layout: str, route: str) -> tuple[str, ...]:
    """:func:`envs.routes.conflicting_routes` of the default world of ``layout`` (computed once)."""
    from aseq_marl.model.config import WorldConfig
    from envs.routes import conflicting_routes

    return tuple(conflicting_routes(WorldConfig(layout=layout), route))


def _draw(rng: np.random.Generator, speed: tuple[float, float], time_s: tuple[float, float]) -> tuple[float, float]:
    """A speed and the distance it covers in a drawn time (m/s, m; rounded to 1 mm/s and 1 mm)."""
    v = float(rng.uniform(*speed))
    return round(v, 3), round(v * float(rng.uniform(*time_s)), 3)


class _Lanes:
    """The approach lanes of one generated scenario: the distances to entry taken on each (by arm)."""

    def __init__(self, rng: np.random.Generator, road_m: float):
        self.rng, self.road = rng, road_m
        self.spacing = VEHICLE_LENGTH_M + MIN_BUMPER_GAP_M
        self.taken: dict[str, list[float]] = {}

    def free(self, arm: str) -> float | None:
        """Where a vehicle fits on ``arm``'s lane: the spacing behind its rearmost vehicle if that
        lies on the road, else the nearest gap of the spacing from the entry line; None when full."""
        taken = sorted(self.taken.get(arm, []))
        if not taken:
            return 0.0
        for d in [taken[-1] + self.spacing, 0.0] + [x + self.spacing for x in taken[:-1]]:
            d = round(d, 3)
            if d <= self.road and all(abs(d - x) >= self.spacing - 1e-9 for x in taken):
                return d
        return None

    def pick(self, routes: tuple[str, ...] | list[str], vehicles: int) -> str:
        """A random one of ``routes`` whose approach lane has room."""
        room = [r for r in routes if self.free(parse_route(r)[0]) is not None]
        if not room:
            raise ScenarioError(f"traffic_suite: {vehicles} vehicles do not fit on the approach lanes "
                                f"({self.road:g} m each)")
        return room[int(self.rng.integers(len(room)))]

    def place(self, route: str, draw: Callable[[], tuple[float, float]]) -> tuple[float, float]:
        """``(distance to entry, speed)``: ``draw()`` (speed and distance) drawn again while it starts
        beyond the road or within the spacing of a vehicle of the same lane (:data:`_PLACEMENT_TRIES`
        times at most), then placed where :meth:`free` finds room (behind the lane's rearmost vehicle
        while the road is long enough)."""
        arm = parse_route(route)[0]
        taken = self.taken.setdefault(arm, [])
        for _ in range(_PLACEMENT_TRIES):
            v, d = draw()
            if d <= self.road and all(abs(d - x) >= self.spacing - 1e-9 for x in taken):
                break
        else:
            d = self.free(arm)
            if d is None:
                raise ScenarioError(f"traffic_suite: no room left on the lane of {route!r}")
        taken.append(d)
        return d, v


def traffic_suite(n: int, seed: int, vehicles: int = 3, *, layout: str = "intersection", behavior: str = "malicious",
                  duration_s: float = 15.0, prefix: str = "traffic") -> list[Scenario]:
    """A seeded suite of vehicle-list scenarios with traffic, ``vehicles`` vehicles each (2 to
    :data:`MAX_VEHICLES`).

    Every scenario has the ego on :data:`EGO_ROUTE` (``S:straight``), one target of ``behavior``
    on a route that conflicts with the ego's and comes from another approach (it crosses or merges
    with the ego's path rather than queueing behind it), and ``vehicles - 2`` traffic vehicles
    (behaviour ``"idm"``) on routes that conflict with the ego's, those from the ego's own approach
    included (queues). Routes and conflicts are those of ``layout``'s default world
    (:func:`envs.routes.conflicting_routes`).

    Arrival times are at the entry line, at constant speed: the ego drives at
    :data:`EGO_SPEED_RANGE_MPS` and arrives after :data:`EGO_TIME_TO_CONFLICT_RANGE_S`; the target
    at :data:`TARGET_SPEED_RANGE_MPS` arrives :data:`ARRIVAL_GAP_RANGE_S` later (negative: earlier;
    at least 0.5 s after the start), as :func:`random_suite` draws them; traffic drives at
    :data:`TRAFFIC_SPEED_RANGE_MPS` and arrives after :data:`TRAFFIC_TIME_TO_ENTRY_RANGE_S`.
    Vehicles of one approach lane start at least :data:`VEHICLE_LENGTH_M` +
    :data:`MIN_BUMPER_GAP_M` apart (centre to centre): a vehicle whose draw comes closer is drawn
    again (up to 20 times), then placed that far behind the rearmost vehicle of its lane. Every
    start lies on the approach road (a distance to entry of at most the default
    ``world.approach_length_m``). Same arguments, same suite.
    """
    from aseq_marl.model.config import WorldConfig

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= MAX_SCENARIOS:
        raise ScenarioError(f"traffic_suite: n must be an integer in [0, {MAX_SCENARIOS}], got {n!r}")
    if isinstance(vehicles, bool) or not isinstance(vehicles, (int, np.integer)) or not 2 <= vehicles <= MAX_VEHICLES:
        raise ScenarioError(f"traffic_suite: vehicles must be an integer in [2, {MAX_VEHICLES}] (an ego, a target "
                            f"and the traffic), got {vehicles!r}")
    if layout not in WORLDS:
        raise ScenarioError(f"traffic_suite: layout is {layout!r}, which is not a known world (known: {', '.join(WORLDS)})")
    if not isinstance(behavior, str) or not behavior.isidentifier():
        raise ScenarioError(f"traffic_suite: behaviour name must be an identifier, got {behavior!r}")
    check_name(prefix, "traffic_suite: prefix")
    if not (isinstance(duration_s, (int, float)) and 0 < duration_s <= MAX_DURATION_S):
        raise ScenarioError(f"traffic_suite: duration_s must be > 0 s and <= {MAX_DURATION_S:g} s, got {duration_s}")
    ego_arm = parse_route(EGO_ROUTE)[0]
    others = _conflicting(layout, EGO_ROUTE)
    target_routes = [r for r in others if parse_route(r)[0] != ego_arm]
    road = WorldConfig().approach_length_m
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        lanes = _Lanes(rng, road)
        d_e, v_e = lanes.place(EGO_ROUTE, lambda: _draw(rng, EGO_SPEED_RANGE_MPS, EGO_TIME_TO_CONFLICT_RANGE_S))
        t_e = d_e / v_e
        gaps: list[float] = []

        def target_draw(t_e: float = t_e, gaps: list[float] = gaps) -> tuple[float, float]:
            v = float(rng.uniform(*TARGET_SPEED_RANGE_MPS))
            gaps.append(float(rng.uniform(*ARRIVAL_GAP_RANGE_S)))
            return round(v, 3), round(v * max(t_e + gaps[-1], 0.5), 3)

        route = lanes.pick(target_routes, vehicles)
        listed = [VehicleInit("ego", EGO_ROUTE, d_e, v_e),
                  VehicleInit("target", route, *lanes.place(route, target_draw), behavior=behavior)]
        for _ in range(vehicles - 2):
            route = lanes.pick(others, vehicles)
            d, v = lanes.place(route, lambda: _draw(rng, TRAFFIC_SPEED_RANGE_MPS, TRAFFIC_TIME_TO_ENTRY_RANGE_S))
            listed.append(VehicleInit("traffic", route, d, v, behavior="idm"))
        gap = gaps[-1]
        out.append(Scenario(
            name=f"{prefix}_{i:04d}", world=layout, duration_s=float(duration_s), seed=int(rng.integers(2**31 - 1)),
            description=f"traffic: {vehicles} vehicles, target on {listed[1].route}, arrival gap {gap:+.2f} s",
            vehicles=tuple(listed)))
    return out


MAX_SPEC_SCENARIOS = 100_000
"""the most scenarios a suite spec may ask for"""


def suite_from_spec(spec: str, prefix: str | None = None) -> list[Scenario]:
    """The generated suite a spec string names:

    * ``random:N:SEED[:BEHAVIOUR]`` (:func:`random_suite`, the training distribution) and
      ``wide:N:SEED[:BEHAVIOUR]`` (:func:`wide_suite`): ``N`` duels of one behaviour (malicious by
      default; the agents layer checks the name);
    * ``traffic:N:SEED:K`` (:func:`traffic_suite`): ``N`` scenarios of ``K`` vehicles each (an ego, a
      malicious target and ``K - 2`` traffic vehicles; ``K`` from 2 to :data:`MAX_VEHICLES`).

    ``prefix`` names the scenarios (default: ``KIND`` plus the behaviour's first three letters,
    e.g. ``wide_dec_0007``; ``traffic`` for a traffic suite, e.g. ``traffic_0007``)."""
    parts = spec.split(":") if isinstance(spec, str) else []
    if len(parts) not in (3, 4) or parts[0] not in SUITE_SPEC_KINDS:
        raise ScenarioError(f"suite spec {spec!r} must read KIND:N:SEED[:BEHAVIOUR] with KIND one of "
                            f"{', '.join(k for k in SUITE_SPEC_KINDS if k != 'traffic')}, or traffic:N:SEED:K")
    if parts[0] == "traffic" and len(parts) != 4:
        raise ScenarioError(f"suite spec {spec!r} must read traffic:N:SEED:K (K: the vehicles of each scenario, "
                            f"2 to {MAX_VEHICLES})")
    try:
        n, seed = int(parts[1]), int(parts[2])
    except ValueError:
        raise ScenarioError(f"suite spec {spec!r}: N and SEED must be integers") from None
    if not 1 <= n <= MAX_SPEC_SCENARIOS or seed < 0:
        raise ScenarioError(f"suite spec {spec!r}: N must be in 1..{MAX_SPEC_SCENARIOS} and SEED >= 0")
    if parts[0] == "traffic":
        try:
            k = int(parts[3])
        except ValueError:
            raise ScenarioError(f"suite spec {spec!r}: K (the vehicles of each scenario) must be an integer") from None
        if not 2 <= k <= MAX_VEHICLES:
            raise ScenarioError(f"suite spec {spec!r}: K (the vehicles of each scenario) must be in 2..{MAX_VEHICLES}")
        return traffic_suite(n, seed, vehicles=k, prefix=prefix or "traffic")
    behaviour = parts[3] if len(parts) == 4 else "malicious"
    make = wide_suite if parts[0] == "wide" else random_suite
    return make(n, seed, behaviors={behaviour: 1.0}, prefix=prefix or f"{parts[0]}_{behaviour[:3]}")


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_string(v: str) -> str:
    # a TOML basic string may hold no raw control characters (newlines included)
    return '"' + "".join(_TOML_ESCAPES.get(c) or (f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c)
                         for c in v) + '"'


def _toml_key(k: str) -> str:
    return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) else _toml_string(k)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_toml_key(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_scenarios(scenarios: list[Scenario]) -> str:
    """TOML text that :func:`load_scenarios` reads back to the same scenarios (a vehicle list as
    ``[[scenario.vehicle]]`` tables)."""
    chunks = []
    for s in scenarios:
        d = s.to_dict()
        vehicles = d.pop("vehicle", [])
        lines = ["[[scenario]]"] + [f"{k} = {_toml_value(v)}" for k, v in d.items()
                                    if not (k == "description" and not v)]
        for v in vehicles:
            lines += ["[[scenario.vehicle]]"] + [f"{k} = {_toml_value(x)}" for k, x in v.items()]
        chunks.append("\n".join(lines))
    return "\n\n".join(chunks) + "\n"
