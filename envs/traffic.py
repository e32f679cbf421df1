"""
# Traffic

| | |
|---|---|
| Import | `from envs import traffic_v0` |
| Actions | Discrete |
| Parallel API | Yes |
| Manual control | No |
| Agents | `["ego", "target"]` for one of each; else `["ego_0", ..., "target_0", ...]` |
| Agents count | the scenario's egos and targets |
| Action shape | () |
| Action values | Discrete(n): the role's action set, `world.ego.actions` / `world.target.actions` |
| Observation shape | (8 + 12 K,), K = `traffic.observed_vehicles` |
| Observation values | float32, see below |

The junction of :mod:`envs.routes` (the four-arm intersection or the roundabout, every
movement of every approach) with any number of vehicles. A scenario lists its vehicles
(:mod:`envs.scenarios`): each has a role — `ego` or `target` (an agent of this env) or
`traffic` (driven by the env, :mod:`envs.drivers`: IDM car following and the junction's
priority rule) — a route `APPROACH:MOVEMENT`, a start and a speed. A two-vehicle scenario
of the paper's form (`ego = {...}`, `target = {...}`) is the ego on `S:straight` and the
target on `N:left`: with `observed_vehicles = 1` this env then equals
:class:`envs.intersection.IntersectionEnv` transition by transition
(`tests/envs/test_core_reference.py`). Every equation is the world core's
(:mod:`envs.core`); this env is a batch of one.

### Action Space

`Discrete(n)` per agent, as in the two-vehicle env: index `i` is the commanded acceleration
`world.<role>.actions.accelerations[i]` (`env.accelerations(agent)`), applied through the
role's jerk-limited actuator. Invalid actions raise `envs.errors.EnvError`; an action for an
agent that has left is ignored.

### Observation Space

`Box(8 + 12 K,)`, float32: the vehicle's own state (entries 0-7 of :mod:`envs.observation`;
entry 6 is the distance to the conflict point with the first slot's vehicle), then K slots
of 12 entries, each the entries 8-19 of the two-vehicle layout for one other vehicle: its
position, velocity, speed, acceleration, its distance to the pair's conflict point, a
presence flag, the distance, TTC (eq8) and both times to the conflict point. Slots are
ordered by :func:`envs.core.relevance` (the nearest conflict first); traffic counts as
other vehicles. Missing vehicles are padding (presence 0, distance `FAR`).

### Rewards

Each agent's payoff model (`config.ego_payoff`, `config.target_payoff`) evaluated on the
post-decision state against its **most critical other vehicle**: the one of smallest TTC
after the step, or the first slot's when no vehicle closes in. On the step of a collision
`world.collision_reward` is added to each agent involved. `info[agent]` holds the payoff
parts, `speed`, `accel`, `x`, `y`, `time_s`, `collision`, `cleared` and `scenario_index`,
as in the two-vehicle env.

### Episode End

A collision (the swept test of :func:`envs.core.swept_collision` on every pair, rear-end
collisions included) terminates the vehicles involved; a vehicle whose rear has cleared the
junction is done and leaves the world (traffic too); at `scenario.duration_s` the agents
still driving are truncated. The episode ends when no agent is left.

### Arguments

``` python
traffic_v0.parallel_env(scenarios=None, config=None, traffic=None, payoffs=None)
```

`scenarios`: as for the two-vehicle env (a Scenario, a list, a TOML path, a built-in name
or a suite spec such as `traffic:20:1:4`). `config`: an `EnvConfig`; `traffic`: a
:class:`aseq_marl.model.config.TrafficConfig` (K, the traffic vehicle, the IDM and the gap
acceptance). `payoffs`: `{"ego": model, "target": model}` per role.

### State

`env.state()`: every vehicle's own entries 0-7 (scenario order, traffic included), then one
alive flag per vehicle.

### Example

>>> from envs import traffic_v0
>>> env = traffic_v0.parallel_env()
>>> obs, infos = env.reset(seed=0)
>>> env.agents
['ego', 'target']
>>> obs["ego"].shape
(44,)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from aseq_marl.model.config import EnvConfig, TrafficConfig
from aseq_marl.model.payoffs import Kin, PayoffModel, make_payoff, time_to_collision
from envs import core
from envs import observation as O
from envs.drivers import lawful_accel
from envs.errors import EnvError
from envs.geometry import rectangle_gap
from envs.intersection import action_value, check_step, checked_actions, reseed, resolve_scenarios
from envs.routes import Junction
from envs.scenarios import Scenario, ScenarioError

ROLES = ("ego", "target", "traffic")
DUEL_ROUTES = {"ego": "S:straight", "target": "N:left"}
"""the routes of a scenario in the paper's two-vehicle form"""
_ABSENT = Kin(1e6, 1e6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of an episode as the env places it."""

    role: str
    route: str
    s: float
    """arc length of its centre along its route at the start (m)"""
    v: float
    a: float
    behavior: str = ""
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """the behaviour's parameters"""


def vehicles_of(sc: Scenario, junction: Junction, cfg: EnvConfig) -> list[Vehicle]:
    """The vehicles of ``sc`` in scenario order: a duel's ego and target (distances to the
    conflict point of their routes), or a vehicle list's (distances to the entry line)."""
    listed = getattr(sc, "vehicles", ())
    if not listed:
        c = junction.conflict(DUEL_ROUTES["ego"], DUEL_ROUTES["target"],
                              (cfg.world.ego.length_m, cfg.world.target.length_m),
                              (cfg.world.ego.width_m, cfg.world.target.width_m))
        return [Vehicle("ego", DUEL_ROUTES["ego"], c.s_a - sc.ego.distance_to_conflict_m, sc.ego.speed_mps,
                        sc.ego.accel_mps2),
                Vehicle("target", DUEL_ROUTES["target"], c.s_b - sc.target.distance_to_conflict_m,
                        sc.target.speed_mps, sc.target.accel_mps2, sc.target.behavior, dict(sc.target.params))]
    out = []
    for v in listed:
        entry = junction.path(v.route).project_region_entry(junction.inside)
        out.append(Vehicle(v.role, v.route, entry - v.distance_to_entry_m, v.speed_mps, v.accel_mps2, v.behavior,
                           dict(v.params)))
    return out


def agent_names(vehicles: list[Vehicle]) -> list[str]:
    """The agents' names: ``ego`` and ``target`` for one of each, else numbered per role."""
    roles = [v.role for v in vehicles if v.role != "traffic"]
    if sorted(roles) == ["ego", "target"]:
        return [v.role for v in vehicles if v.role != "traffic"]
    count = {"ego": 0, "target": 0}
    out = []
    for v in vehicles:
        if v.role != "traffic":
            out.append(f"{v.role}_{count[v.role]}")
            count[v.role] += 1
    return out


class TrafficEnv(ParallelEnv):
    """The junction with any number of vehicles as a PettingZoo parallel env (this module's
    docstring is its documentation)."""

    metadata = {"name": "traffic_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenarios=None, config: EnvConfig | Mapping | None = None,
                 traffic: TrafficConfig | Mapping | None = None,
                 payoffs: Mapping[str, PayoffModel] | None = None, render_mode: str | None = None):
        if isinstance(config, Mapping):
            config = EnvConfig.from_dict(config)
        if isinstance(traffic, Mapping):
            traffic = TrafficConfig.from_dict(traffic)
        if render_mode is not None:
            raise ValueError(f"render_mode must be None for {self.metadata['name']}, got {render_mode!r}")
        self.render_mode = None
        self.config = config or EnvConfig()
        self.traffic = traffic or TrafficConfig()
        self.junction = Junction(self.config.world)
        self.scenarios = resolve_scenarios(scenarios)
        self.payoffs = {"ego": make_payoff(self.config.ego_payoff, self.config, "ego"),
                        "target": make_payoff(self.config.target_payoff, self.config, "target")}
        if payoffs:
            unknown = set(payoffs) - {"ego", "target"}
            if unknown:
                raise ValueError(f"payoffs given for unknown role(s) {sorted(unknown)}; roles are ego, target")
            self.payoffs.update(payoffs)
        w = self.config.world
        self._class = {"ego": w.ego, "target": w.target, "traffic": self.traffic.vehicle}
        self._acc = {r: [float(x) for x in vc.actions.accelerations] for r, vc in self._class.items()}
        self.layouts = [self._layout(sc) for sc in self.scenarios]  # checks every scenario up front
        names = self.layouts[0][1]
        if any(n != names for _, n, _ in self.layouts):
            raise ScenarioError("every scenario of one env must have the same agents (roles in the same order); "
                                f"the first has {names}")
        self.possible_agents = list(names)
        k = self.traffic.observed_vehicles
        extent = max(p.extent() for p in self.junction.routes.values())
        vmax = max(vc.max_speed_mps for vc in self._class.values())
        amax = max(abs(x) for acc in self._acc.values() for x in acc)
        self._low, self._high = core.observation_bounds(w, extent, vmax, amax, k)
        self._roles = {a: vh.role for a, vh in zip(names, [v for v in self.layouts[0][0] if v.role != "traffic"])}
        self._action_spaces = {a: spaces.Discrete(len(self._acc[self._roles[a]])) for a in names}
        self._observation_spaces = {a: spaces.Box(self._low, self._high, dtype=np.float32) for a in names}
        n_veh = len(self.layouts[0][0])
        self._state_space = spaces.Box(np.concatenate([self._low[:O.OWN_SIZE]] * n_veh + [np.zeros(n_veh, np.float32)]),
                                       np.concatenate([self._high[:O.OWN_SIZE]] * n_veh + [np.ones(n_veh, np.float32)]),
                                       dtype=np.float32)
        self.np_random, _ = gymnasium.utils.seeding.np_random(None)
        self.agents: list[str] = []
        self.scenario, self.scenario_index = self.scenarios[0], 0
        self.time_s, self.fleet = 0.0, None

    # -- scenarios ---------------------------------------------------------------------

    def _layout(self, sc: Scenario) -> tuple[list[Vehicle], list[str], core.Fleet]:
        try:
            vehicles = vehicles_of(sc, self.junction, self.config)
        except (ValueError, AttributeError) as exc:
            raise ScenarioError(f"scenario {sc.name!r}: {exc}") from None
        w = self.config.world
        for i, vh in enumerate(vehicles):
            cap = self._class[vh.role].max_speed_mps
            if vh.s < 0:
                raise ScenarioError(f"scenario {sc.name!r}: vehicle {i} ({vh.role}, {vh.route}) does not fit on its "
                                    f"approach road (raise world.approach_length_m)")
            if not (math.isfinite(vh.v) and 0 <= vh.v <= cap + 1e-9):
                raise ScenarioError(f"scenario {sc.name!r}: vehicle {i} ({vh.role}) speed {vh.v} m/s is not in "
                                    f"[0, {cap}] m/s")
            vc = self._class[vh.role]
            if vc.jerk_limit_mps3 is not None and min(abs(x - vh.a) for x in vc.actions.accelerations) > 1e-6:
                raise ScenarioError(f"scenario {sc.name!r}: vehicle {i} ({vh.role}) accel_mps2 = {vh.a} m/s^2 is not one "
                                    f"of its actions, which its jerk-limited actuator needs")
        if sc.duration_s < w.dt_s - 1e-9:
            raise ScenarioError(f"scenario {sc.name!r}: duration_s = {sc.duration_s} s is shorter than one step "
                                f"(world.dt_s = {w.dt_s} s)")
        fleet = core.Fleet.build(w, self.junction, [[v.route for v in vehicles]],
                                 [[self._class[v.role] for v in vehicles]])
        s = np.array([[v.s for v in vehicles]])
        x, y, c, sn = fleet.poses_cs(s)
        for i in range(len(vehicles)):
            for j in range(i + 1, len(vehicles)):
                g = rectangle_gap(x[0, i], y[0, i], c[0, i], sn[0, i], x[0, j], y[0, j], c[0, j], sn[0, j],
                                  fleet.half_length[0, i], fleet.half_width[0, i], fleet.half_length[0, j],
                                  fleet.half_width[0, j])
                if g <= 0.0:
                    raise ScenarioError(f"scenario {sc.name!r}: vehicles {i} ({vehicles[i].route}) and {j} "
                                        f"({vehicles[j].route}) overlap at the start")
        return vehicles, agent_names(vehicles), fleet

    # -- spaces ---------------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        try:
            return self._observation_spaces[agent]
        except (KeyError, TypeError):
            raise EnvError(f"unknown agent {agent!r}; agents are {self.possible_agents}") from None

    def action_space(self, agent: str) -> spaces.Discrete:
        try:
            return self._action_spaces[agent]
        except (KeyError, TypeError):
            raise EnvError(f"unknown agent {agent!r}; agents are {self.possible_agents}") from None

    @property
    def state_space(self) -> spaces.Box:
        return self._state_space

    def accelerations(self, agent: str) -> tuple[float, ...]:
        """The acceleration (m/s^2) of each action index of ``agent``."""
        return tuple(self._acc[self._roles[agent]])

    def accelerations_of(self, role: str) -> tuple[float, ...]:
        """The action set (m/s^2) of a role (``ego``, ``target`` or ``traffic``: the traffic
        driver's acceleration is clipped to its range)."""
        return tuple(self._acc[role])

    def role(self, agent: str) -> str:
        """``ego`` or ``target``: the role of ``agent``."""
        return self._roles[agent]

    # -- episode ------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict | None = None):
        reseed(self, seed, options)
        chosen = (options or {}).get("scenario")
        if chosen is None:
            idx = 0 if len(self.scenarios) == 1 else int(self.np_random.integers(len(self.scenarios)))
        elif isinstance(chosen, str) and chosen in [s.name for s in self.scenarios]:
            idx = [s.name for s in self.scenarios].index(chosen)
        else:
            raise EnvError(f"options['scenario'] = {chosen!r} is not one of this env's scenario names")
        self.scenario, self.scenario_index = self.scenarios[idx], idx
        self.vehicles, names, self.fleet = self.layouts[idx]
        self._agent_slot = {a: i for a, i in zip(names, [k for k, v in enumerate(self.vehicles) if v.role != "traffic"])}
        self._traffic = np.array([v.role == "traffic" for v in self.vehicles])
        self.s = np.array([[v.s for v in self.vehicles]])
        self.v = np.array([[v.v for v in self.vehicles]])
        self.a = np.array([[v.a for v in self.vehicles]])
        self.alive = np.ones((1, len(self.vehicles)), dtype=bool)
        self.time_s = 0.0
        self.collided = np.zeros(len(self.vehicles), dtype=bool)
        self.agents = list(self.possible_agents)
        frames = self.fleet.poses_cs(self.s)
        obs = self._observe(frames, self.alive)
        kin = self._kins(frames, self.a[0])
        infos = {}
        for a in self.agents:
            i = self._agent_slot[a]
            parts = self._payoff(a, kin)
            infos[a] = self._info(i, parts, kin[i], self.a[0, i], False, False)
        return {a: obs[self._agent_slot[a]] for a in self.agents}, infos

    def _kins(self, frames, prev) -> list[Kin]:
        x, y, c, sn = (f[0] for f in frames)
        s, v, a = self.s[0], self.v[0], self.a[0]
        return [Kin(float(x[i]), float(y[i]), float(v[i] * c[i]), float(v[i] * sn[i]), float(v[i]), float(a[i]),
                    float(prev[i]), float(self.fleet.s_clear[0, i] - s[i])) for i in range(len(s))]

    def _payoff(self, agent: str, kin: list[Kin]):
        """``agent``'s payoff parts against its most critical other vehicle: the one of smallest
        TTC (eq8) among those still in the world, or its first observation slot's when none
        closes in; against an absent vehicle when it is alone."""
        i = self._agent_slot[agent]
        others = [j for j in range(len(kin)) if j != i and self.alive[0, j]]
        ttc = [time_to_collision(kin[i], kin[j]) for j in others]
        if not others:
            other, t = _ABSENT, None
        elif len(others) == 1 or min(ttc) < math.inf:
            k = int(np.argmin(ttc))
            other, t = kin[others[k]], ttc[k]
        else:
            other, t = kin[int(self._order[0, i, 0])], math.inf
        return self.payoffs[self._roles[agent]].evaluate(kin[i], other, ttc=t)

    def _info(self, i: int, parts, kin: Kin, accel: float, collided: bool, cleared: bool) -> dict:
        return dict(zip(parts._fields, parts), speed=float(self.v[0, i]), accel=float(accel), x=kin.x, y=kin.y,
                    time_s=self.time_s, collision=bool(collided), cleared=bool(cleared),
                    scenario_index=self.scenario_index)

    def _observe(self, frames, present) -> np.ndarray:
        self._present = present
        x, y = frames[0], frames[1]
        self._order = np.argsort(core.relevance(self.fleet, self.s, x, y, present), axis=-1,
                                 kind="stable")[:, :, :len(self.vehicles) - 1]
        return core.observe(self.fleet, self.s, self.v, self.a, present, self.traffic.observed_vehicles,
                            self.config.world.ttc_cap_s, self._low, self._high, order=self._order, frames=frames)[0]

    def vehicle_names(self) -> list[str]:
        """A name for every vehicle of the episode (scenario order): the agents' names, and
        ``traffic_0``, ``traffic_1``, ... for the traffic."""
        agent_of = {i: a for a, i in self._agent_slot.items()}
        names, k = [], 0
        for i in range(len(self.vehicles)):
            if i in agent_of:
                names.append(agent_of[i])
            else:
                names.append(f"traffic_{k}")
                k += 1
        return names

    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, heading)`` of every vehicle now (scenario order)."""
        x, y, h = self.fleet.routes.poses(self.fleet.route, self.s)
        return x[0], y[0], h[0]

    def vehicle_of(self, agent: str) -> int:
        """The index (scenario order) of ``agent``'s vehicle in the current episode."""
        return self._agent_slot[agent]

    def duel_observation(self, agent: str, other: int) -> np.ndarray:
        """``agent``'s observation with vehicle ``other`` (an index, :meth:`vehicle_of`) in its one
        slot: the 20 entries of the two-vehicle layout (:mod:`envs.observation`), for policies
        written for a duel (a malicious target watching the ego among traffic)."""
        i = self._agent_slot[agent]
        present = self._present
        order = np.array([[[other]]])
        obs = core.observe(self.fleet, self.s, self.v, self.a, present, 1, self.config.world.ttc_cap_s,
                           self._low[:core.observation_size(1)], self._high[:core.observation_size(1)], order=order,
                           who=np.array([[i]]))
        return obs[0, 0]

    def _command(self, agent: str, action: Any) -> float:
        return action_value(self._acc[self._roles[agent]], agent, action)

    @checked_actions
    def step(self, actions: Mapping[str, Any]):
        live = list(self.agents)
        check_step(self, live, actions)
        fleet, dt = self.fleet, self.config.world.dt_s
        alive = self.alive.copy()
        command = np.zeros_like(self.s)
        if self._traffic.any():
            lo, hi = self._acc["traffic"][0], self._acc["traffic"][-1]
            command = np.where(self._traffic, lawful_accel(fleet, self.s, self.v, alive, self.traffic, (lo, hi)), 0.0)
        for a in live:
            command[0, self._agent_slot[a]] = self._command(a, actions[a])
        command = np.where(alive, command, 0.0)
        accel = np.where(alive, core.applied(self.a, command, fleet.reach), 0.0)
        hit = core.swept_collision(fleet, self.s, self.v, accel, alive, dt)[0]
        self.hits = hit
        """which vehicles collided with which in the last step ((N, N), symmetric)"""
        self.applied = accel[0].copy()
        """the acceleration each vehicle applied in the last step (m/s^2; 0 for those not moving)"""
        collided = hit.any(axis=1)
        prev = self.a[0].copy()
        self.s, self.v, self.a = core.move(fleet, self.s, self.v, self.a, accel, alive, dt)
        self.time_s = time_s = round(self.time_s + dt, 9)
        frames = fleet.poses_cs(self.s)
        obs = self._observe(frames, alive)
        kin = self._kins(frames, prev)
        for j in range(len(kin)):
            if not alive[0, j]:
                kin[j] = _ABSENT
        cleared = fleet.cleared(self.s)[0]
        timeout = time_s >= self.scenario.duration_s - 1e-9
        rewards, terms, truncs, infos = {}, {}, {}, {}
        for a in live:
            i = self._agent_slot[a]
            parts = self._payoff(a, kin)
            bonus = self.config.world.collision_reward if collided[i] else 0.0
            rewards[a] = float(parts.U + bonus)
            terms[a] = term = bool(collided[i] or cleared[i])
            truncs[a] = bool(timeout and not term)
            infos[a] = self._info(i, parts, kin[i], accel[0, i], collided[i], cleared[i])
        self.collided = self.collided | collided
        done = alive[0] & (collided | cleared)
        self.alive = alive & ~done[None]
        if timeout:
            self.alive[:] = False
        self.agents = [a for a in live if not (terms[a] or truncs[a])]
        return {a: obs[self._agent_slot[a]] for a in live}, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        """Every vehicle's own entries 0-7, then one alive flag per vehicle."""
        if self.fleet is None:
            raise RuntimeError("state() called before reset()")
        obs = self._observe(self.fleet.poses_cs(self.s), self.alive)
        return np.concatenate([obs[:, :O.OWN_SIZE].reshape(-1), self.alive[0].astype(np.float32)]).astype(np.float32)

    def render(self):
        gymnasium.logger.warn("traffic_v0 has no renderer; record an episode instead")

    def close(self):
        pass
