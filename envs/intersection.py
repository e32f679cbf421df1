"""
# Intersection

| | |
|---|---|
| Import | `from envs import intersection_v0` |
| Actions | Discrete |
| Parallel API | Yes |
| Manual control | No |
| Agents | `agents = ["ego", "target"]` |
| Agents count | 2 |
| Action shape | () |
| Action values | ego Discrete(19): -6, -5.5, ..., +3 m/s^2; target Discrete(10): -6, -5, ..., +3 m/s^2 |
| Observation shape | (20,) |
| Observation values | float32, see :mod:`envs.observation` |

A four-way unsignalized intersection with right-hand traffic and one lane of
3.5 m per direction (the world of Li, Hua & Sun, "Autonomous Vehicle
Decision-Making Framework for Considering Malicious Behavior at Unsignalized
Intersections"). The **ego** (the autonomous vehicle, the paper's vehicle 2)
drives straight north; the **target** (vehicle 1) comes from the opposite
direction and turns left across the ego's path. Both follow fixed paths and
choose only a longitudinal acceleration each decision interval (dt = 0.1 s,
paper eq1–eq4). The target may be driven by a scripted behaviour
(:mod:`agents.scripted`: lawful, malicious, aggressive, deceptive) or by any
learned policy: the env treats both agents alike.

### Action Space

`Discrete(n)` per agent: index `i` is the acceleration
`world.<agent>.actions.accelerations[i]` (default `-6..+3` m/s^2, in steps of
0.5 for the ego (19 actions) and of 1 for the target (10, the paper's); see
`env.accelerations(agent)`). Speed is clipped to `[0, cap]` within the
step: the ego's cap is the speed limit (12 m/s), the target's 25 m/s.
The index is the *commanded* acceleration. With a jerk-limited actuator
(`world.<agent>.jerk_limit_mps3 = J`) the applied one moves towards it by at most
`J dt` per step, `a_t = clip(u_t, a_{t-1} - J dt, a_{t-1} + J dt)`; `info["accel"]`
and the observation report the applied value, and `env.world.feasible(agent, a)`
says which commands apply exactly.
An action outside the space raises `envs.errors.EnvError` (a `ValueError`).
Indices are integers: Python `int`, numpy integer scalars, a one-element
integer array/tensor, or an integral float (`3.0` is index 3). `True`/`False`,
non-integral floats, `inf` and `nan` are refused, as is an `actions` argument that is not a mapping; so are
`reset(options=...)` that is not a mapping (keys other than `scenario` are
ignored), and a negative or non-integer seed. An action for an agent that
has already left is ignored (torchrl sends one for every agent); an action for
a name that is no agent raises `EnvError`. A scenario the env cannot run (off the road,
above the speed cap, shorter than one step, footprints overlapping at the
start) raises `envs.scenarios.ScenarioError` at construction or reset.

### Observation Space

`Box(20,)`, float32 — the agent's own state, the other vehicle's state and
relative quantities (distance, TTC, distances and times to the conflict
point). The table with index, meaning and unit is in :mod:`envs.observation`.

### Rewards

Each agent's reward is its own **payoff model** evaluated on the
post-decision state (one interval after the joint action): by default the
ego's is the paper's U = W_s f_s + W_e f_e + W_c f_c with the TTC-adaptive
safety weight (eq5–eq14) and the target's the malicious payoff of §III. On
the step of a collision `world.collision_reward` is added to both. The parts
`f_s, f_e, f_c, W_s, W_e, W_c, TTC, U` are reported in `info[agent]` every
step, with `speed`, `accel`, `x`, `y`, `time_s`, `collision`, `cleared` and
`scenario_index` (the scenario's position in `env.scenarios`, -1 for one
passed in `options`; its name is `env.scenario.name`). Every info value is a
number, and `reset` returns the same keys (the payoff parts of the starting
state, `collision` and `cleared` false), so the info has one fixed spec.

### Starting State

Given by a :class:`envs.scenarios.Scenario`: each vehicle's distance to the
conflict point along its path and its speed. With several scenarios, `reset`
picks one with `self.np_random` unless `options={"scenario": name}` names it.

### Episode End

* a **collision** (overlap of the two oriented 4.5 m x 1.8 m rectangles at any
  time within the step: a swept test that misses no overlap deeper than
  `world.collision_tolerance_m`, 1 mm; `world.collision_check = "substeps"`
  checks only `collision_substeps` poses) terminates both agents;
* an agent whose rear has left the intersection box is **done** (terminated)
  and removed from `agents`; the other drives on. The observation of the step
  that ends an agent's episode still shows the other vehicle where it is;
* at `scenario.duration_s` the episode is **truncated**.

### Arguments

``` python
intersection_v0.parallel_env(scenarios=None, config=None, render_mode=None, payoffs=None)
```

`scenarios`: a `Scenario`, a list of them, a TOML file path or a built-in suite
name (`"paper"`, the default, whose first scenario is the paper's Case A).

`config`: an :class:`aseq_marl.model.config.EnvConfig` (or a plain dict of its
fields); unknown fields are rejected.

`render_mode`: `None` or `"rgb_array"` (a top-down image, no display needed).

`payoffs`: `{"ego": model, "target": model}` to replace either agent's payoff
model (:class:`aseq_marl.model.payoffs.PayoffModel`) by an object; a registered
name in `config.ego_payoff` / `config.target_payoff` does the same from a file
(:func:`aseq_marl.model.payoffs.register_payoff`).

### State

`env.state()` returns the global state for centralised critics
(`env.state_space`, `Box(18,)`): each vehicle's own-state entries 0-7 of
:mod:`envs.observation` (ego first), then one alive flag per agent.
`env.vehicles` holds each vehicle's path state (`s`, `v`, `a`), for planners.

### Example

>>> from envs import intersection_v0
>>> env = intersection_v0.parallel_env()
>>> obs, infos = env.reset(seed=123)
>>> sorted(obs)
['ego', 'target']
>>> hold = {a: env.accelerations(a).index(0.0) for a in env.agents}  # 0 m/s^2
>>> hold
{'ego': 12, 'target': 6}
>>> obs, rewards, terms, truncs, infos = env.step(hold)
>>> round(float(infos["ego"]["speed"]), 2)
10.0

### With torchrl

torchrl's own wrapper takes the env as it is. Because agents leave at
different times, use the mask and end the episode only when both are done
(with the default `done_on_any=True` the episode ends as soon as the target
clears, cutting off the rest of the ego's):

``` python
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs
env = PettingZooWrapper(env=intersection_v0.parallel_env(), use_mask=True, done_on_any=False,
                        return_state=True)   # "state": env.state(), for centralised critics
check_env_specs(env)
td = env.rollout(200)  # groups "ego" and "target": observation, mask, info/*, reward, done
```

A departed agent's row has `mask` false and a zero reward. For training only
the ego (the target scripted), see `agents.baselines.common.EgoEnv`.

### Version History

* v0: first release. Collisions are found by a swept test (formerly 4
  sub-steps, which missed corner grazes up to ~13 cm deep at 25 m/s); the final
  observation of an episode shows the other vehicle as present.
* v0 (torchrl compatibility, no change to the dynamics): `info` holds numbers
  only, with the same keys at reset and at step (`scenario` replaced by the
  numeric `scenario_index`; the name is `env.scenario.name`); actions for
  agents that have left are ignored instead of refused.
"""

from __future__ import annotations

import functools
import math
import operator
from typing import Any, Mapping

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from aseq_marl.model.config import EnvConfig
from aseq_marl.model.ops import SCALAR
from aseq_marl.model.payoffs import Kin, PayoffModel, make_payoff, time_to_collision
from envs import core
from envs import observation as O
from envs.errors import EnvError
from envs.kinematics import VehicleState
from envs.scenarios import Scenario, ScenarioError, check_scenario, load_scenarios
from envs.world import AGENTS, make_world

_ABSENT = Kin(1e6, 1e6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_OTHER = {"ego": "target", "target": "ego"}


def resolve_scenarios(scenarios) -> list[Scenario]:
    if scenarios is None:
        return load_scenarios("paper")
    if isinstance(scenarios, Scenario):
        return [scenarios]
    if isinstance(scenarios, str) or hasattr(scenarios, "__fspath__"):
        return load_scenarios(scenarios)
    try:
        out = list(scenarios)
    except TypeError:
        out = []
    if not out or not all(isinstance(s, Scenario) for s in out):
        raise ValueError("scenarios must be a Scenario, a non-empty list of Scenario, or a TOML path")
    return out


def action_index(action: Any) -> int | None:
    """The integer index ``action`` stands for, or None.

    Integers, numpy integer scalars and one-element integer arrays or tensors are
    indices; so are integral floats (``3.0`` is index 3, as a float-typed policy
    output often is). Booleans are not (``True`` is no action), nor are
    non-integral, infinite or NaN floats."""
    if isinstance(action, (bool, np.bool_)) or "bool" in str(getattr(action, "dtype", "")):
        return None
    try:
        return operator.index(action)
    except TypeError:
        pass
    if isinstance(action, (float, np.floating)):
        return int(action) if math.isfinite(action) and float(action).is_integer() else None
    if getattr(action, "dtype", None) is None or getattr(action, "ndim", None) is None:
        return None
    try:
        flat = np.asarray(action).reshape(-1)
    except (TypeError, ValueError, RuntimeError):
        return None
    if flat.size != 1 or flat.dtype.kind not in "iuf":
        return None
    return action_index(flat[0].item())


def checked_actions(step):
    """``step`` refuses anything but a mapping of actions with one :class:`EnvError` line."""
    @functools.wraps(step)
    def checked(self, actions):
        if type(actions) is not dict and not isinstance(actions, Mapping):  # dict first: the ABC check is slower
            raise EnvError(f"step() needs a mapping from agent name to action, got {type(actions).__name__}")
        return step(self, actions)
    return checked


def action_value(acc: list[float], agent: str, action: Any) -> float:
    """The acceleration (m/s^2) of ``agent``'s ``action`` in its action set ``acc``;
    :class:`EnvError` naming the action and the space otherwise (:func:`action_index`)."""
    if type(action) is int and 0 <= action < len(acc):  # the common case, checked cheaply
        return acc[action]
    idx = action_index(action)
    if idx is None or not 0 <= idx < len(acc):
        text = repr(action)
        text = text if len(text) <= 40 else text[:40] + "..."
        raise EnvError(f"invalid action {text} for agent {agent!r}: expected an integer in "
                       f"[0, {len(acc) - 1}] (Discrete({len(acc)}))")
    return acc[idx]


def reseed(env, seed, options) -> None:
    """``reset(seed, options)``'s checks, and the env's generator reseeded when ``seed`` is given:
    ``options`` a mapping or None (other keys than ``scenario`` are ignored, as PettingZoo's API
    test expects), ``seed`` a non-negative integer or None; :class:`EnvError` otherwise."""
    if options is not None and not isinstance(options, Mapping):
        raise EnvError(f"reset() options must be a mapping or None, got {type(options).__name__}")
    if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise EnvError(f"reset() seed must be a non-negative integer or None, got {seed!r}")
    if seed is not None:
        env.np_random, _ = gymnasium.utils.seeding.np_random(int(seed))


def check_step(env, live: list[str], actions: Mapping[str, Any]) -> None:
    """``step(actions)``'s checks: an episode under way, an action for every live agent, and
    no name that is no agent (actions for agents that have left are ignored: torchrl sends one
    for every agent of a group)."""
    if not live:
        raise RuntimeError("step() called on a finished episode; call reset() first")
    if len(actions) != len(live) or not all(a in actions for a in live):
        missing = [a for a in live if a not in actions]
        if missing:
            raise ValueError(f"step() needs an action for every live agent; missing {missing}")
        unknown = [a for a in actions if a not in env.possible_agents]
        if unknown:
            raise ValueError(f"step() got actions for unknown agent(s) {unknown}; agents are {env.possible_agents}")


class IntersectionEnv(ParallelEnv):
    """The intersection as a PettingZoo parallel env (this module's docstring is its documentation)."""

    metadata = {"name": "intersection_v0", "render_modes": ["rgb_array"], "render_fps": 10,
                "is_parallelizable": True}

    def __init__(self, scenarios=None, config: EnvConfig | Mapping | None = None,
                 render_mode: str | None = None,
                 payoffs: Mapping[str, PayoffModel] | None = None):
        if isinstance(config, Mapping):
            config = EnvConfig.from_dict(config)
        if config is not None and not isinstance(config, EnvConfig):
            raise EnvError(f"config must be an EnvConfig, a mapping of its fields or None, got {type(config).__name__}")
        self.config = config or EnvConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.world = make_world(self.config.world)
        layout = self.config.world.layout
        if layout != "intersection":  # the world names the env: roundabout_v0
            self.metadata = {**self.metadata, "name": f"{layout}_v0"}
        self.scenarios = resolve_scenarios(scenarios)
        # a scenario is relative to the conflict point, so it runs in either world (its
        # `world` field records where it was written for); fail at construction, not mid-run
        for sc in self.scenarios:
            self.initial_states(sc)
        self.payoffs: dict[str, PayoffModel] = {
            "ego": make_payoff(self.config.ego_payoff, self.config, "ego"),
            "target": make_payoff(self.config.target_payoff, self.config, "target"),
        }
        if payoffs:
            unknown = set(payoffs) - set(AGENTS)
            if unknown:
                raise ValueError(f"payoffs given for unknown agent(s) {sorted(unknown)}; agents are {AGENTS}")
            self.payoffs.update(payoffs)
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self._action_spaces = {a: spaces.Discrete(len(self.world.accelerations[a])) for a in AGENTS}
        self._acc = {a: [float(x) for x in self.world.accelerations[a]] for a in AGENTS}
        self._jerk_limited = tuple(a for a in AGENTS if self.world.jerk_reach[a] != math.inf)
        low, high = self._obs_bounds()
        self._obs_low, self._obs_high = low, high
        self._observation_spaces = {a: spaces.Box(low, high, dtype=np.float32) for a in AGENTS}
        n_own, n_ag = O.OWN_SIZE, len(AGENTS)
        self._state_space = spaces.Box(np.concatenate([low[:n_own]] * n_ag + [np.zeros(n_ag, np.float32)]),
                                       np.concatenate([high[:n_own]] * n_ag + [np.ones(n_ag, np.float32)]),
                                       dtype=np.float32)
        self._dt = self.config.world.dt_s
        self._ttc_cap = self.config.world.ttc_cap_s
        self._collision_reward = self.config.world.collision_reward
        self.np_random, _ = gymnasium.utils.seeding.np_random(None)
        self.scenario = self.scenarios[0]
        self.vehicles: dict[str, VehicleState] = {}
        self.time_s = 0.0
        self.collided = False
        self.scenario_index = 0

    # -- spaces ---------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        try:
            return self._observation_spaces[agent]
        except (KeyError, TypeError):
            raise self._unknown_agent(agent) from None

    def action_space(self, agent: str) -> spaces.Discrete:
        try:
            return self._action_spaces[agent]
        except (KeyError, TypeError):
            raise self._unknown_agent(agent) from None

    def _unknown_agent(self, agent) -> EnvError:
        return EnvError(f"unknown agent {agent!r}; agents are {list(self.possible_agents)}")

    @property
    def state_space(self) -> spaces.Box:
        """The global state: each vehicle's 8 own-state entries (layout of
        :mod:`envs.observation`, indices 0-7) in :attr:`possible_agents` order,
        then one alive flag per agent (1 while it is in :attr:`agents`)."""
        return self._state_space

    def state(self) -> np.ndarray:
        """The global state (see :attr:`state_space`), for centralised critics."""
        if not self.vehicles:
            raise RuntimeError("state() called before reset()")
        parts = [self._observe(a)[:O.OWN_SIZE] for a in AGENTS]
        alive = np.array([1.0 if a in self.agents else 0.0 for a in AGENTS], dtype=np.float32)
        return np.concatenate(parts + [alive]).astype(np.float32)

    def accelerations(self, agent: str) -> tuple[float, ...]:
        """The acceleration (m/s^2) of each action index of ``agent``."""
        return tuple(self._acc[agent])

    def _obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.config.world
        return core.observation_bounds(w, self.world.extent_m, max(w.ego.max_speed_mps, w.target.max_speed_mps),
                                       max(abs(x) for a in AGENTS for x in self._acc[a]), 1)

    # -- episode --------------------------------------------------------------

    def initial_states(self, sc: Scenario) -> dict[str, VehicleState]:
        """The scenario's initial states; :class:`ScenarioError` if this env cannot run it:
        a vehicle list (not a duel), a vehicle off its approach road or above its speed cap, an episode shorter than
        one step, or footprints that overlap at the start (e.g. both at the conflict point)."""
        if not sc.is_duel:
            raise ScenarioError(f"scenario {sc.name!r} lists vehicles on routes ([[scenario.vehicle]]); this env (and "
                                f"what trains on it: the ASEQ learner, the baselines) runs duels of an ego and a target "
                                f"only: play vehicle lists in traffic_v0 (aseq eval and aseq simulate take them)")
        try:
            states = {
                "ego": self.world.initial_state("ego", sc.ego.distance_to_conflict_m, sc.ego.speed_mps, sc.ego.accel_mps2),
                "target": self.world.initial_state("target", sc.target.distance_to_conflict_m,
                                                   sc.target.speed_mps, sc.target.accel_mps2),
            }
        except ValueError as exc:
            raise ScenarioError(f"scenario {sc.name!r}: {exc}") from None
        for a in AGENTS:  # a jerk-limited actuator starts on its action set (it stays there: WorldConfig.check)
            if self.world.jerk_reach[a] != math.inf and min(abs(x - states[a].a) for x in self.world.accelerations[a]) > 1e-6:
                raise ScenarioError(f"scenario {sc.name!r}: {a}.accel_mps2 = {states[a].a} m/s^2 is not one of the "
                                    f"{a}'s actions {[float(x) for x in self.world.accelerations[a]]}, which its jerk-limited "
                                    f"actuator needs")
        dt = self.config.world.dt_s
        if sc.duration_s < dt - 1e-9:
            raise ScenarioError(f"scenario {sc.name!r}: duration_s = {sc.duration_s} s is shorter than one step "
                                f"(world.dt_s = {dt} s)")
        if self.world.overlap(states["ego"], states["target"]):
            raise ScenarioError(f"scenario {sc.name!r}: the vehicles overlap at the start (ego "
                                f"{sc.ego.distance_to_conflict_m} m, target {sc.target.distance_to_conflict_m} m "
                                f"from the conflict point)")
        return states

    def reset(self, seed: int | None = None, options: dict | None = None):
        reseed(self, seed, options)
        self.scenario = self._pick_scenario(options or {})
        self.vehicles = self.initial_states(self.scenario)
        self.time_s = 0.0
        self.collided = False
        self.agents = list(self.possible_agents)
        self._alive = {a: True for a in AGENTS}
        self.scenario_index = self._scenario_index(self.scenario)
        obs = {a: self._observe(a) for a in self.agents}
        # the same numeric keys as a step's info (torchrl builds its info spec from
        # the reset's): the payoff parts of the starting state, nothing collided or cleared
        state, world = self.vehicles, self.world
        frames = {a: world.paths[a].pose_cs(state[a].s) for a in AGENTS}
        kin = {a: self._kin(a, frames[a], state[a].a) for a in AGENTS}
        ttc = time_to_collision(kin["ego"], kin["target"])
        infos = {a: self._info(a, self.payoffs[a].evaluate(kin[a], kin[_OTHER[a]], ttc=ttc), kin[a], state[a].a,
                               False, False) for a in self.agents}
        return obs, infos

    def _scenario_index(self, sc: Scenario) -> int:
        """Index of ``sc`` in :attr:`scenarios` (-1 for a scenario passed in ``options``
        that is not one of them); reported as ``info["scenario_index"]``."""
        for i, own in enumerate(self.scenarios):
            if own is sc:
                return i
        return -1

    def _kin(self, agent: str, frame: tuple, prev_accel: float) -> Kin:
        st = self.vehicles[agent]
        return Kin(frame[0], frame[1], st.v * frame[3], st.v * frame[4], st.v, st.a, prev_accel,
                   self.world.s_clear[agent] - st.s)

    def _info(self, agent: str, parts, kin: Kin, accel: float, collided: bool, cleared: bool) -> dict:
        """``info[agent]``: numbers only, the same keys at reset and at every step."""
        return dict(zip(parts._fields, parts), speed=self.vehicles[agent].v, accel=accel, x=kin.x, y=kin.y,
                    time_s=self.time_s, collision=collided, cleared=cleared, scenario_index=self.scenario_index)

    def _pick_scenario(self, options: Mapping[str, Any]) -> Scenario:
        chosen = options.get("scenario")
        if chosen is None:
            if len(self.scenarios) == 1:
                return self.scenarios[0]
            return self.scenarios[int(self.np_random.integers(len(self.scenarios)))]
        if isinstance(chosen, Scenario):  # checked as a file's would be, then against this env
            check_scenario(chosen)
            self.initial_states(chosen)
            return chosen
        if not isinstance(chosen, str):
            raise EnvError(f"options['scenario'] must be a scenario name or a Scenario, got {type(chosen).__name__}")
        for sc in self.scenarios:
            if sc.name == chosen:
                return sc
        names = [s.name for s in self.scenarios]
        shown = ", ".join(names[:10]) + (f", ... ({len(names)} in all)" if len(names) > 10 else "")
        raise EnvError(f"options['scenario'] = {chosen!r} is not one of this env's scenarios "
                         f"({shown})")

    def _action_value(self, agent: str, action: Any) -> float:
        return action_value(self._acc[agent], agent, action)

    @checked_actions
    def step(self, actions: Mapping[str, Any]):
        live = self.agents
        check_step(self, live, actions)
        live = list(live)
        world, state, alive = self.world, self.vehicles, self._alive
        acc = {a: self._action_value(a, actions[a]) for a in live}
        prev = {a: state[a].a for a in live}
        for a in self._jerk_limited:  # the actuator: the applied acceleration moves by at most J dt
            if a in acc:
                acc[a] = world.applied(a, prev[a], acc[a])
        if len(live) == 2:
            self.collided = world.swept_collision(state["ego"], state["target"], acc["ego"], acc["target"])
        collided = self.collided
        for a in live:
            state[a] = world.advance(a, state[a], acc[a])
        self.time_s = time_s = round(self.time_s + self._dt, 9)
        # pose and heading cosine/sine of each vehicle, computed once for kin, info and obs
        frames = {a: world.paths[a].pose_cs(state[a].s) for a in AGENTS}
        kin = {a: self._kin(a, frames[a], prev.get(a, state[a].a)) if alive[a] else _ABSENT for a in AGENTS}
        rewards, terms, truncs, infos = {}, {}, {}, {}
        timeout = time_s >= self.scenario.duration_s - 1e-9
        bonus = self._collision_reward if collided else 0.0
        # TTC is symmetric: one evaluation serves both payoffs
        ttc = time_to_collision(kin["ego"], kin["target"]) if len(live) == 2 else None
        for a in live:
            other = _OTHER[a]
            parts = self.payoffs[a].evaluate(kin[a], kin[other], ttc=ttc)
            cleared = state[a].s >= world.s_clear[a]
            rewards[a] = float(parts.U + bonus)
            terms[a] = term = bool(collided or cleared)
            truncs[a] = bool(timeout and not term)
            infos[a] = self._info(a, parts, kin[a], acc[a], collided, cleared)
        # observe before removing anyone: a vehicle that ends its episode in this
        # step is still on the map in the pose this step put it in
        obs = {a: self._obs(a, frames, alive[_OTHER[a]]) for a in live}
        for a in live:
            if terms[a] or truncs[a]:
                alive[a] = False
        self.agents = [a for a in live if alive[a]]
        return obs, rewards, terms, truncs, infos

    # -- observations ---------------------------------------------------------

    def _observe(self, agent: str) -> np.ndarray:
        """The observation of ``agent`` in the current :attr:`state` (layout in
        :mod:`envs.observation`); the other vehicle counts as present while it is alive."""
        frames = {a: self.world.paths[a].pose_cs(self.vehicles[a].s) for a in AGENTS}
        return self._obs(agent, frames, self._alive[_OTHER[agent]])

    def observe(self, agent: str, states: Mapping[str, VehicleState], other_present: bool = True) -> np.ndarray:
        """The observation ``agent`` would get with the vehicles in ``states``,
        without touching the env's own state (for planners such as the oracle)."""
        frames = {a: self.world.paths[a].pose_cs(states[a].s) for a in AGENTS}
        return self._obs(agent, frames, other_present, states)

    def _obs(self, agent: str, frames: Mapping[str, tuple], present: bool,
             states: Mapping[str, VehicleState] | None = None) -> np.ndarray:
        other = _OTHER[agent]
        w = self.world
        states = self.vehicles if states is None else states
        s_own, s_oth = states[agent], states[other]
        xo, yo, _, co, so = frames[agent]
        xt, yt, _, ct, st = frames[other]
        own = (xo, yo, co, so, s_own.v, s_own.a, w.s_conflict[agent] - s_own.s, w.s_clear[agent] - s_own.s)
        oth = (xt, yt, ct, st, s_oth.v, s_oth.a, w.s_conflict[other] - s_oth.s, 0.0)
        obs = np.array(core.observation_entries(own, oth, present, self._ttc_cap, SCALAR), dtype=np.float32)
        # clip into the observation space (np.clip's Python wrapper costs more than the two ufuncs)
        np.maximum(obs, self._obs_low, out=obs)
        return np.minimum(obs, self._obs_high, out=obs)

    # -- rendering ------------------------------------------------------------

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        from envs.render import render_frame
        return render_frame(self.world, self.vehicles, self._alive if self.vehicles else {})

    def close(self):
        pass
