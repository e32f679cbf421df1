"""A batched world kernel: B intersection episodes stepped at once as numpy arrays.

:class:`BatchedIntersection` is the array face of :class:`envs.intersection.IntersectionEnv`
(the reference): the same world (:class:`envs.world.IntersectionWorld`), the same
payoff models, the same scenarios and the same observation layout
(:mod:`envs.observation`), for ``B`` independent episodes in lockstep. Nothing is
written twice: the actuator, the kinematics (eq1–eq4), the swept collision test and the
observation are the world core's (:mod:`envs.core`), TTC is
:func:`aseq_marl.model.payoffs.time_to_collision` (eq8) and the rewards are the payoff models'
``evaluate`` (eq5–eq14), all with the ``ARRAY`` backend of :mod:`aseq_marl.model.ops`. ``tests/envs/test_batched.py`` checks
that every transition equals the reference env's.

State is held per slot ``b`` (one episode each) and per agent (row 0 the ego,
row 1 the target, :data:`envs.world.AGENTS` order). An agent that is done (it
cleared the box, collided or timed out) is masked exactly as the env removes it
from ``agents``: it no longer moves, its actions are ignored, the other vehicle
sees it as absent from the next step on. A slot whose agents are all done is
inert until :meth:`BatchedIntersection.reset` starts a new episode in it; slots
are reset individually, for continuous collection.

Example
-------
>>> from envs.intersection import IntersectionEnv
>>> kern = BatchedIntersection(IntersectionEnv(), batch_size=4)
>>> obs = kern.reset(np.arange(4), np.zeros(4, dtype=int))
>>> out = kern.step(np.full((2, 4), 6))
>>> out.obs.shape
(2, 4, 20)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aseq_marl.model.ops import ARRAY
from aseq_marl.model.payoffs import Kin, PayoffParts, time_to_collision
from envs import core
from envs.drivers import lawful_accel
from envs.geometry import rectangle_gap
from envs.kinematics import VehicleState, advance
from envs.world import AGENTS

EGO, TARGET = 0, 1
O_SIZE = core.observation_size(1)
_ABSENT_XY = 1e6  # the reference env's pose of a vehicle that has left (envs.intersection.ABSENT)


@dataclass
class BatchStep:
    """One step of B episodes; arrays are ``(2, B)`` (agent, slot) unless noted.

    Entries of an agent that was not live this step (``live`` False) are
    meaningless (zeros), as the env returns nothing for it."""

    obs: np.ndarray
    """(2, B, 20) float32 observations (layout :mod:`envs.observation`)"""
    reward: np.ndarray | None
    """each agent's payoff U plus the collision reward (None: stepped with ``payoffs=False``)"""
    terminated: np.ndarray
    truncated: np.ndarray
    cleared: np.ndarray
    """the vehicle's rear has left the intersection box"""
    collided: np.ndarray
    """(B,) the footprints overlapped during this step"""
    live: np.ndarray
    """the agents that acted in this step (the env's ``agents`` before it)"""
    accel: np.ndarray
    """the acceleration each agent applied (m/s^2)"""
    parts: tuple[PayoffParts, PayoffParts] | None
    """each agent's payoff terms (arrays (B,)), as in the env's ``info`` (None: ``payoffs=False``)"""
    time_s: np.ndarray
    """(B,) episode time after the step (s)"""


class BatchedIntersection:
    """B episodes of ``env``'s world, payoffs and scenarios, stepped as arrays.

    Parameters
    ----------
    env : the reference :class:`envs.intersection.IntersectionEnv`; its world,
        payoff models, scenarios and observation bounds are used as they are
        (the env itself is not stepped)
    batch_size : number of slots B
    """

    def __init__(self, env, batch_size: int):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.env = env
        self.world = w = env.world
        self.B = B = int(batch_size)
        self.scenarios = list(env.scenarios)
        self.payoffs = (env.payoffs["ego"], env.payoffs["target"])
        self.acc = tuple(np.asarray(env.accelerations(a), dtype=float) for a in AGENTS)
        self.dt = w.cfg.dt_s
        self._reach = tuple(w.jerk_reach[a] for a in AGENTS)
        self.cap = np.array([w.vehicles[a].max_speed_mps for a in AGENTS])[:, None]
        self.s_conflict = np.array([w.s_conflict[a] for a in AGENTS])[:, None]
        self.s_clear = np.array([w.s_clear[a] for a in AGENTS])[:, None]
        self.ttc_cap = env.config.world.ttc_cap_s
        self.collision_reward = env.config.world.collision_reward
        self.obs_low = env.observation_space("ego").low
        self.obs_high = env.observation_space("ego").high
        init = [env.initial_states(sc) for sc in self.scenarios]
        self._init = np.array([[[st[a].s, st[a].v, st[a].a] for a in AGENTS] for st in init])  # (n_sc, 2, 3)
        self._duration = np.array([sc.duration_s for sc in self.scenarios])
        self._start0: dict[int, tuple] = {}  # scenario index -> its first observations (2, 20) and frames (4, 2)
        self._times = [0.0]  # the env's clock: time_s = round(time_s + dt, 9) each step
        self._times_arr = np.array(self._times)
        self.s = np.zeros((2, B))
        self.v = np.zeros((2, B))
        self.a = np.zeros((2, B))
        self.alive = np.zeros((2, B), dtype=bool)
        self.steps = np.zeros(B, dtype=np.int64)
        self.scenario = np.zeros(B, dtype=np.int64)
        self.collided = np.zeros(B, dtype=bool)
        self._posed = (self.s.copy(), np.stack(self._frames()))  # arc lengths (2, B) and their frames (4, 2, B)

    # -- episodes -------------------------------------------------------------

    def scenario_index(self, name: str) -> int:
        for i, sc in enumerate(self.scenarios):
            if sc.name == name:
                return i
        raise ValueError(f"scenario {name!r} is not one of this kernel's scenarios")

    def reset(self, slots, scenarios) -> np.ndarray:
        """Start new episodes in ``slots`` (indices) on the scenarios of the given
        indices (into :attr:`scenarios`); returns their observations ``(2, len(slots), 20)``."""
        slots = np.asarray(slots, dtype=np.int64)
        sc = np.asarray(scenarios, dtype=np.int64)
        init = self._init[sc]  # (k, 2, 3)
        self.s[:, slots] = init[:, :, 0].T
        self.v[:, slots] = init[:, :, 1].T
        self.a[:, slots] = init[:, :, 2].T
        self.alive[:, slots] = True
        self.steps[slots] = 0
        self.scenario[slots] = sc
        self.collided[slots] = False
        obs, frames = self._start(sc)
        self._posed[0][:, slots] = self.s[:, slots]
        self._posed[1][:, :, slots] = frames
        return obs

    def _start(self, sc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The observations ``(2, k, 20)`` (a fresh array) and frames ``(4, 2, k)`` (:meth:`_frames`)
        at the start of the k scenarios of indices ``sc``: computed once per scenario (they
        depend on its initial states alone)."""
        new = list(dict.fromkeys(i for i in sc.tolist() if i not in self._start0))
        if new:
            init = self._init[new]  # (k, 2, 3)
            s = init[:, :, 0].T
            frames = self._frames(s)
            obs = self._observe(*frames, s, init[:, :, 1].T, init[:, :, 2].T, np.ones((2, len(new)), dtype=bool))
            frames = np.stack(frames)
            for k, i in enumerate(new):
                self._start0[i] = obs[:, k], frames[:, :, k]
        start = [self._start0[i] for i in sc.tolist()]
        return np.stack([o for o, _ in start], axis=1), np.stack([f for _, f in start], axis=2)

    def vehicle_state(self, agent: int, slot: int) -> VehicleState:
        """Slot ``slot``'s state of agent ``agent`` (0 ego, 1 target) as the env holds it."""
        return VehicleState(float(self.s[agent, slot]), float(self.v[agent, slot]), float(self.a[agent, slot]))

    def _time(self, k: int) -> float:
        if len(self._times) <= k:
            while len(self._times) <= k:
                self._times.append(round(self._times[-1] + self.dt, 9))
            self._times_arr = np.array(self._times)
        return self._times[k]

    # -- geometry ---------------------------------------------------------------

    def _frames(self, s=None):
        """``(x, y, cos h, sin h)``, each (2, k), of both agents at arc lengths ``s`` (2, k)."""
        s = self.s if s is None else s
        out = np.empty((4,) + s.shape)
        for i, a in enumerate(AGENTS):
            out[:, i] = self.world.paths[a].poses_cs(s[i])
        return out[0], out[1], out[2], out[3]

    def _frames_now(self, idx: np.ndarray, s: np.ndarray):
        """:meth:`_frames` of the slots ``idx`` at their current arc lengths ``s`` (2, k): the frames
        the last step or reset computed for them while those arc lengths still hold (the same
        numbers: poses are a function of the arc length alone)."""
        s_posed, frames = self._posed
        if np.array_equal(s_posed[:, idx], s):
            x, y, c, sn = frames[:, :, idx]
            return x, y, c, sn
        return self._frames(s)

    def swept_collision(self, acc: np.ndarray, both: np.ndarray) -> np.ndarray:
        """:meth:`envs.world.World.swept_collision` for every slot where ``both`` agents are
        live, from the current (pre-step) states and accelerations ``acc`` (2, B): the same
        quick rejection (:func:`envs.core.travel`) and the world core's swept test
        (:func:`envs.core.swept_pairs`)."""
        w, dt = self.world, self.dt
        hit = np.zeros(self.B, dtype=bool)
        idx = np.nonzero(both)[0]
        if not idx.size:
            return hit
        s0, v0, a = self.s[:, idx], self.v[:, idx], acc[:, idx]
        x, y, c, sn = self._frames_now(idx, s0)
        near = np.hypot(x[0] - x[1], y[0] - y[1]) - core.travel(v0[0], a[0], v0[1], a[1], dt) <= w.touch_reach
        if not near.any():
            return hit
        x, y, c, sn = x[:, near], y[:, near], c[:, near], sn[:, near]
        gap = rectangle_gap(x[0], y[0], c[0], sn[0], x[1], y[1], c[1], sn[1], *w.halves, ops=ARRAY)
        hit[idx[near]] = w.swept_pairs(s0[:, near], v0[:, near], a[:, near], gap=gap)
        return hit

    # -- stepping -------------------------------------------------------------

    def step(self, actions, payoffs: bool = True) -> BatchStep:
        """Step every slot with a live agent by the action indices ``actions`` (2, B)
        (entries of agents that are not live are ignored), as ``env.step`` does.
        ``payoffs=False`` skips the agents' payoffs (``reward`` and ``parts`` are None) for
        a caller that scores the step itself (the ASEQ learner): the motion is the same."""
        actions = np.asarray(actions)
        live = self.alive.copy()
        B = self.B
        acc = np.zeros((2, B))
        for i in range(2):
            n = len(self.acc[i])
            act = actions[i]
            bad = live[i] & ((act < 0) | (act >= n) | (act != np.round(act)))
            if bad.any():
                raise ValueError(f"invalid action(s) {act[bad].tolist()} for agent {AGENTS[i]!r}: expected integers "
                                 f"in [0, {n - 1}] (Discrete({n}))")
            acc[i] = np.where(live[i], self.acc[i][np.where(live[i], act, 0).astype(np.int64)], 0.0)
            acc[i] = np.where(live[i], core.applied(self.a[i], acc[i], self._reach[i]), 0.0)
        any_live = live.any(axis=0)
        both = live[0] & live[1]
        # with one vehicle left the env keeps its flag, which is False then (a collision ends both)
        collided = self.swept_collision(acc, both)
        self.collided = np.where(both, collided, self.collided)
        prev = self.a.copy()
        ds, v_new = advance(self.v, acc, self.dt, self.cap, ARRAY)
        self.s = np.where(live, self.s + ds, self.s)
        self.v = np.where(live, v_new, self.v)
        self.a = np.where(live, np.stack([self.world.settled(a, self.v[i], acc[i]) for i, a in enumerate(AGENTS)]), self.a)
        self.steps = self.steps + any_live
        self._time(int(self.steps.max()))
        time_s = self._times_arr[self.steps]
        x, y, c, sn = self._frames()
        self._posed = (self.s.copy(), np.stack((x, y, c, sn)))
        reward, parts = self._payoffs(x, y, c, sn, live, prev, collided) if payoffs else (None, None)
        cleared = live & (self.s >= self.s_clear)
        timeout = time_s >= self._duration[self.scenario] - 1e-9
        term = live & (collided | cleared)
        trunc = live & timeout & ~term
        # observed before removing anyone: a vehicle done in this step is still present in it
        obs = self._observe(x, y, c, sn, self.s, self.v, self.a, np.stack([live[1], live[0]]))
        self.alive = live & ~(term | trunc)
        return BatchStep(obs, reward, term, trunc, cleared, collided, live, acc, parts, time_s)

    def _payoffs(self, x, y, c, sn, live, prev, collided):
        """``(reward, parts)`` of a step: each agent's payoff terms (arrays (B,)) at the new
        poses ``x, y, c, sn`` (2, B) and the reward U plus the collision reward, 0 where not ``live``."""
        B, v = self.B, self.v
        # a vehicle that is not live reads as absent (envs.intersection._ABSENT)
        kin = [Kin(np.where(live[i], x[i], _ABSENT_XY), np.where(live[i], y[i], _ABSENT_XY),
                   np.where(live[i], v[i] * c[i], 0.0), np.where(live[i], v[i] * sn[i], 0.0),
                   np.where(live[i], v[i], 0.0), np.where(live[i], self.a[i], 0.0),
                   np.where(live[i], prev[i], 0.0),
                   np.where(live[i], self.s_clear[i] - self.s[i], 0.0)) for i in range(2)]
        ttc = time_to_collision(kin[0], kin[1], ARRAY)  # symmetric: serves both payoffs
        parts = (self.payoffs[0].evaluate(kin[0], kin[1], ARRAY, ttc),
                 self.payoffs[1].evaluate(kin[1], kin[0], ARRAY, ttc))
        parts = tuple(PayoffParts(*(np.broadcast_to(np.asarray(f, dtype=float), (B,)) for f in p)) for p in parts)
        bonus = np.where(collided, self.collision_reward, 0.0)
        return np.where(live, np.stack([parts[0].U, parts[1].U]) + bonus, 0.0), parts

    # -- observations ---------------------------------------------------------

    def _observe(self, x, y, c, sn, s, v, a, present) -> np.ndarray:
        """Observations (2, k, 20) of both agents from arrays (2, k) — the env's for each
        (:func:`envs.core.observation_entries`); ``present[i]``: whether agent i sees the other."""
        d = self.s_conflict - s
        rows = [(x[i], y[i], c[i], sn[i], v[i], a[i], d[i], self.s_clear[i] - s[i]) for i in range(2)]
        obs = np.empty((2, s.shape[1], O_SIZE))
        for i in range(2):
            cols = core.observation_entries(rows[i], rows[1 - i], present[i], self.ttc_cap)
            for e, col in enumerate(cols):
                obs[i, :, e] = col
        obs = obs.astype(np.float32)
        np.maximum(obs, self.obs_low, out=obs)
        return np.minimum(obs, self.obs_high, out=obs)


@dataclass
class TrafficStep:
    """One step of B traffic episodes; arrays are ``(A, B)`` (agent, slot) unless noted, agents
    in the env's :attr:`possible_agents` order."""

    obs: np.ndarray
    """(A, B, 8 + 12 K) float32 observations (:func:`envs.core.observe`)"""
    terminated: np.ndarray
    truncated: np.ndarray
    cleared: np.ndarray
    collided: np.ndarray
    """the agent's footprint overlapped another vehicle's during this step"""
    live: np.ndarray
    """the agents that acted in this step"""
    accel: np.ndarray
    """the acceleration each agent applied (m/s^2)"""
    time_s: np.ndarray
    """(B,) episode time after the step (s)"""
    vehicles_alive: np.ndarray
    """(B, N) the vehicles (traffic included) still in the world after the step"""


class BatchedTraffic:
    """B episodes of a :class:`envs.traffic.TrafficEnv`'s junction, scenarios and traffic, stepped
    as arrays of shape (episodes, vehicles): the batched face of the world core (:mod:`envs.core`),
    with the env's traffic drivers (:mod:`envs.drivers`). ``tests/envs/test_batched_traffic.py``
    checks that every transition equals the env's. Rewards are the env's (payoffs against the
    most critical vehicle) only in the env; the kernel gives the motion, the endings and the
    observations, which is what a learner's own reward reads.

    Parameters
    ----------
    env : the reference env (its scenarios, configs and bounds are used; it is not stepped)
    batch_size : number of slots B
    """

    def __init__(self, env, batch_size: int):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.env, self.B = env, int(batch_size)
        B = self.B
        w = env.config.world
        self.dt = w.dt_s
        layouts = env.layouts
        self.N = N = max(len(v) for v, _, _ in layouts)
        self.agents = list(env.possible_agents)
        n_sc = len(layouts)
        self._fleets = core.Fleet.empty(w, env.junction, n_sc, N)
        for i, (_, _, fl) in enumerate(layouts):
            self._fleets.assign(np.array([i]), fl, np.array([0]))
        self.fleet = core.Fleet.empty(w, env.junction, B, N)
        self._init = np.zeros((3, n_sc, N))
        self._traffic = np.zeros((n_sc, N), dtype=bool)
        self._slot = np.zeros((n_sc, len(self.agents)), dtype=np.int64)  # the agents' vehicle indices
        for i, (vehicles, _, _) in enumerate(layouts):
            for j, vh in enumerate(vehicles):
                self._init[:, i, j] = (vh.s, vh.v, vh.a)
                self._traffic[i, j] = vh.role == "traffic"
            self._slot[i] = [j for j, vh in enumerate(vehicles) if vh.role != "traffic"]
        roles = [env.role(a) for a in self.agents]
        self._acc = [np.asarray(env.accelerations(a), dtype=float) for a in self.agents]
        self._roles = roles
        self._duration = np.array([sc.duration_s for sc in env.scenarios])
        lo, hi = env.accelerations_of("traffic")[0], env.accelerations_of("traffic")[-1]
        self._traffic_range = (lo, hi)
        self.s, self.v, self.a = np.zeros((B, N)), np.zeros((B, N)), np.zeros((B, N))
        self.alive = np.zeros((B, N), dtype=bool)
        self.traffic = np.zeros((B, N), dtype=bool)
        self.slot = np.zeros((B, len(self.agents)), dtype=np.int64)
        self.scenario = np.zeros(B, dtype=np.int64)
        self.steps = np.zeros(B, dtype=np.int64)
        self._times = [0.0]
        self._frames = tuple(np.zeros((B, N)) for _ in range(4))  # (x, y, cos h, sin h) of every slot at s

    def _time(self, k: int) -> float:
        while len(self._times) <= k:
            self._times.append(round(self._times[-1] + self.dt, 9))
        return self._times[k]

    def reset(self, slots, scenarios) -> np.ndarray:
        """Start new episodes in ``slots`` on the scenarios of the given indices; returns the
        agents' observations ``(A, len(slots), D)``."""
        slots, sc = np.asarray(slots, dtype=np.int64), np.asarray(scenarios, dtype=np.int64)
        self.fleet.assign(slots, self._fleets, sc)
        self.s[slots], self.v[slots], self.a[slots] = self._init[0, sc], self._init[1, sc], self._init[2, sc]
        self.alive[slots] = self.fleet.present[slots]
        self.traffic[slots] = self._traffic[sc]
        self.slot[slots] = self._slot[sc]
        self.scenario[slots] = sc
        self.steps[slots] = 0
        frames = self.fleet.routes.poses_cs(self.fleet.route[slots], self.s[slots])
        for q, f in zip(self._frames, frames):
            q[slots] = f
        return self._observe(slots, self.alive[slots], frames)

    def _observe(self, slots, present, frames) -> np.ndarray:
        """The agents' observations of the episodes ``slots``, whose vehicles' poses are ``frames`` (4 x (k, N))."""
        env = self.env
        sub = _FleetView(self.fleet, slots)
        obs = core.observe(sub, self.s[slots], self.v[slots], self.a[slots], present, env.traffic.observed_vehicles,
                           env.config.world.ttc_cap_s, env.observation_space(self.agents[0]).low,
                           env.observation_space(self.agents[0]).high, frames=frames, who=self.slot[slots])
        return np.moveaxis(obs, 1, 0)

    def step(self, actions) -> TrafficStep:
        """Step every slot with a live agent by the agents' action indices ``actions`` (A, B)
        (entries of agents that are not live are ignored), as ``env.step`` does."""
        actions = np.asarray(actions)
        B, fleet = self.B, self.fleet
        rows = np.arange(B)
        alive = self.alive.copy()
        live = alive[rows[:, None], self.slot].T  # (A, B)
        command = np.zeros((B, self.N))
        if self.traffic.any():
            command = np.where(self.traffic, lawful_accel(fleet, self.s, self.v, alive, self.env.traffic,
                                                          self._traffic_range), 0.0)
        for k, acc in enumerate(self._acc):
            act = actions[k]
            bad = live[k] & ((act < 0) | (act >= len(acc)) | (act != np.round(act)))
            if bad.any():
                raise ValueError(f"invalid action(s) {act[bad].tolist()} for agent {self.agents[k]!r}: expected "
                                 f"integers in [0, {len(acc) - 1}] (Discrete({len(acc)}))")
            command[rows, self.slot[:, k]] = np.where(live[k], acc[np.where(live[k], act, 0).astype(np.int64)], 0.0)
        accel = np.where(alive, core.applied(self.a, command, fleet.reach), 0.0)
        hit = core.swept_collision(fleet, self.s, self.v, accel, alive, self.dt, self._frames).any(axis=2)
        self.s, self.v, self.a = core.move(fleet, self.s, self.v, self.a, accel, alive, self.dt)
        self.steps = self.steps + live.any(axis=0)
        self._time(int(self.steps.max()))
        time_s = np.array(self._times)[self.steps]
        self._frames = fleet.poses_cs(self.s)
        obs = self._observe(rows, alive, self._frames)
        cleared = fleet.cleared(self.s)
        timeout = time_s >= self._duration[self.scenario] - 1e-9
        pick = lambda x: x[rows[:, None], self.slot].T  # noqa: E731  (B, N) -> (A, B)
        term = live & (pick(hit) | pick(cleared))
        trunc = live & timeout[None] & ~term
        done = alive & (hit | cleared)
        self.alive = alive & ~done & ~timeout[:, None]
        return TrafficStep(obs, term, trunc, live & pick(cleared), live & pick(hit), live, pick(accel), time_s,
                           self.alive.copy())


class _FleetView:
    """The episodes ``slots`` of a fleet, as :func:`envs.core.observe` reads it."""

    def __init__(self, fleet, slots):
        self._f, self._slots = fleet, slots
        self.routes, self.s_clear, self.s_conflict = fleet.routes, fleet.s_clear[slots], fleet.s_conflict[slots]
        self.route = fleet.route[slots]

    def poses_cs(self, s):
        return self.routes.poses_cs(self.route, s)
