"""Scripted policies: the target behaviours of SPEC §6 and simple ego baselines.

Every policy maps one observation vector (layout in :mod:`envs.observation`)
to an action *index* into the vehicle's acceleration set, so it works from
the env, from torchrl, or from any loop::

    policy = Lawful(env.accelerations("target"))     # or agents.registry.make_target_policy("lawful", ...)
    action = policy.act(obs["target"])

Policies are deterministic given the observation except :class:`RandomPolicy`,
which draws from a generator seeded in :meth:`reset`.

``act_batch(obs)`` maps an ``(N, 20)`` array of observations to ``N`` action
indices, each equal to ``act`` on that row (planners such as the oracle call it
on a whole search layer at once); the scripted behaviours vectorise it, the
base class loops over :meth:`act`.

Target behaviours
-----------------
``lawful``      yields to the straight-going ego (SPEC §6)
``malicious``   the paper's: never yields, never decelerates; optional speeding
``aggressive``  accelerates into the gap in front of the ego
``deceptive``   slows as if yielding, then accelerates through (it exploits an order-1 ego: the
                feint lowers P(malicious); see :mod:`aseq_marl.method.tom.levelk`)

Targets that reason at an order (registered too, kept apart from the paper's four)
------------------------------------------------------------------------------------
``reactive``    a level-1 driver: from the ego's observed deceleration it believes the ego
                yields or not, and goes if it believes the ego yields, else yields as ``lawful``
"""

from __future__ import annotations

import numpy as np

from envs import observation as O

_EPS = 1e-6


class ScriptedPolicy:
    """Base class: holds the action set and picks indices for accelerations.

    Parameters
    ----------
    accelerations : the vehicle's action set (m/s^2, ascending)
    """

    name = "scripted"
    ignores_other = False
    """True when ``act`` reads only the vehicle's own observation columns: its moves then
    do not depend on the other vehicle (the oracle plans against such a target once per
    step instead of once per hypothetical ego state). A subclass whose ``act`` reads the
    other vehicle must set it back to False (the oracle's plans would be wrong otherwise)."""

    def __init__(self, accelerations):
        self.accelerations = np.asarray(sorted(accelerations), dtype=float)

    def reset(self, seed: int | None = None) -> None:
        """Start of an episode. Stateless policies ignore it."""

    def act(self, obs: np.ndarray) -> int:
        raise NotImplementedError

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """``act`` on each row of ``obs`` (``(N, 20)``): an int array of ``N`` indices."""
        return np.fromiter((self.act(o) for o in obs), dtype=np.int64, count=len(obs))

    def __call__(self, obs: np.ndarray) -> int:
        # not ``__call__ = act``: that would bind the base class's act, not the subclass's
        return self.act(obs)

    def nearest(self, a: float) -> int:
        """Index of the action closest to ``a`` (ties: the stronger brake)."""
        return int(np.argmin(np.abs(self.accelerations - a) - 1e-9 * (self.accelerations < a)))

    def at_most(self, a: float) -> int:
        """Largest action <= ``a`` (the strongest brake if none)."""
        idx = np.nonzero(self.accelerations <= a + _EPS)[0]
        return int(idx[-1]) if idx.size else 0

    def at_least(self, a: float) -> int:
        """Smallest action >= ``a`` (the strongest acceleration if none)."""
        idx = np.nonzero(self.accelerations >= a - _EPS)[0]
        return int(idx[0]) if idx.size else len(self.accelerations) - 1

    # -- the same choices on arrays (for act_batch); ``a`` keeps the dtype the scalar path computes in

    def nearest_batch(self, a: np.ndarray) -> np.ndarray:
        """:meth:`nearest` for each element of ``a``."""
        d = self.accelerations - np.asarray(a)[..., None]  # acc - a: negative exactly where acc < a
        below = d < 0.0
        np.abs(d, out=d)
        np.subtract(d, 1e-9, out=d, where=below)  # |acc - a| - 1e-9 * (acc < a), in place
        return np.argmin(d, axis=-1)

    def at_most_batch(self, a: np.ndarray) -> np.ndarray:
        """:meth:`at_most` for each element of ``a``."""
        a = np.asarray(a)
        return np.maximum((self.accelerations <= (a + _EPS)[..., None]).sum(axis=-1) - 1, 0)

    def at_least_batch(self, a: np.ndarray) -> np.ndarray:
        """:meth:`at_least` for each element of ``a``."""
        a = np.asarray(a)
        n = len(self.accelerations)
        return np.minimum((self.accelerations < (a - _EPS)[..., None]).sum(axis=-1), n - 1)

    def brake_to_stop_batch(self, v: np.ndarray, distance_m: np.ndarray) -> np.ndarray:
        """:meth:`brake_to_stop` for each element."""
        far = distance_m > 0.5
        need = v * v / (2.0 * np.where(far, distance_m, np.ones_like(distance_m)))
        close = np.where(v > 0.05, 0, self.nearest(0.0))
        return np.where(far, self.at_most_batch(-need), close)

    def track_speed(self, v: float, v_desired: float, gain: float = 1.0) -> int:
        """Action that moves speed toward ``v_desired`` (proportional, 1/s gain)."""
        return self.nearest(gain * (v_desired - v))

    def brake_to_stop(self, v: float, distance_m: float) -> int:
        """Gentlest action that stops within ``distance_m`` (m)."""
        if distance_m <= 0.5:
            return 0 if v > 0.05 else self.nearest(0.0)
        need = v * v / (2.0 * distance_m)
        return self.at_most(-need)


def _ego_clear(obs: np.ndarray, clear_margin_m: float) -> bool:
    """The other vehicle is absent or already past the conflict zone."""
    return obs[O.OTHER_PRESENT] < 0.5 or obs[O.OTHER_TO_CONFLICT] < -clear_margin_m


class ConstantSpeed(ScriptedPolicy):
    """Holds its speed (acceleration 0, or the nearest action)."""

    name = "constant"
    ignores_other = True

    def act(self, obs):
        return self.nearest(0.0)

    def act_batch(self, obs):
        return np.full(len(obs), self.nearest(0.0), dtype=np.int64)


class Brake(ScriptedPolicy):
    """Brakes as hard as it can from the first step."""

    name = "brake"
    ignores_other = True

    def act(self, obs):
        return 0

    def act_batch(self, obs):
        return np.zeros(len(obs), dtype=np.int64)


class Accelerate(ScriptedPolicy):
    """Accelerates as hard as it can (up to the vehicle's speed cap)."""

    name = "accelerate"
    ignores_other = True

    def act(self, obs):
        return len(self.accelerations) - 1

    def act_batch(self, obs):
        return np.full(len(obs), len(self.accelerations) - 1, dtype=np.int64)


class RandomPolicy(ScriptedPolicy):
    """Uniformly random actions from a generator seeded by :meth:`reset`."""

    name = "random"

    def __init__(self, accelerations, seed: int | None = None):
        super().__init__(accelerations)
        self.rng = np.random.default_rng(seed)

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs):
        return int(self.rng.integers(len(self.accelerations)))


class Yielding(ScriptedPolicy):
    """Gives way to the other vehicle unless it can clear the conflict zone first.

    Parameters
    ----------
    cruise_speed_mps : speed it returns to once the way is clear (m/s)
    safety_gap_s : it only goes first if it clears the conflict zone this long
        before the other vehicle arrives (s)
    stop_margin_m : where it waits, measured back from the conflict point (m)
    clear_margin_m : the other vehicle has cleared the conflict zone once it is
        this far past the conflict point (m)
    """

    name = "yielding"

    def __init__(self, accelerations, cruise_speed_mps: float = 12.0, safety_gap_s: float = 1.0,
                 stop_margin_m: float = 6.0, clear_margin_m: float = 4.0):
        super().__init__(accelerations)
        for k, v in (("cruise_speed_mps", cruise_speed_mps), ("safety_gap_s", safety_gap_s),
                     ("stop_margin_m", stop_margin_m), ("clear_margin_m", clear_margin_m)):
            if not v >= 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
        self.cruise = cruise_speed_mps
        self.gap = safety_gap_s
        self.stop_margin = stop_margin_m
        self.clear_margin = clear_margin_m

    def act(self, obs):
        v, d_own = obs[O.OWN_SPEED], obs[O.OWN_TO_CONFLICT]
        if _ego_clear(obs, self.clear_margin) or d_own < self.stop_margin - 1.0:
            return self.track_speed(v, self.cruise)  # way clear, or committed past the stop point
        t_clear = (d_own + self.clear_margin) / max(v, 0.5)
        v_o = max(obs[O.OTHER_SPEED], _EPS)
        t_other = (obs[O.OTHER_TO_CONFLICT] - self.clear_margin) / v_o
        if t_clear + self.gap < t_other:
            return self.track_speed(v, self.cruise)
        return self.brake_to_stop(v, d_own - self.stop_margin)

    def act_batch(self, obs):
        obs = np.asarray(obs)
        v, d_own = obs[:, O.OWN_SPEED], obs[:, O.OWN_TO_CONFLICT]
        clear = (obs[:, O.OTHER_PRESENT] < 0.5) | (obs[:, O.OTHER_TO_CONFLICT] < -self.clear_margin)
        t_clear = (d_own + self.clear_margin) / np.maximum(v, 0.5)
        v_o = np.maximum(obs[:, O.OTHER_SPEED], _EPS)
        t_other = (obs[:, O.OTHER_TO_CONFLICT] - self.clear_margin) / v_o
        go = clear | (d_own < self.stop_margin - 1.0) | (t_clear + self.gap < t_other)
        cruise = self.nearest_batch(self.cruise - v)
        return np.where(go, cruise, self.brake_to_stop_batch(v, d_own - self.stop_margin)).astype(np.int64)


class Lawful(Yielding):
    """The lawful target: a left-turner that yields to the straight-going ego
    (parameters of :class:`Yielding`)."""

    name = "lawful"


class Malicious(ScriptedPolicy):
    """The paper's malicious target: does not yield and never decelerates.

    Parameters
    ----------
    overspeed : if given, accelerates to ``speed_limit_mps * (1 + overspeed)``
        (e.g. 0.1, 0.25, 0.5) and holds it; if None, holds its initial speed
    speed_limit_mps : legal limit the overspeed is relative to (m/s)
    accel_mps2 : acceleration used to reach the speeding speed (m/s^2)
    """

    name = "malicious"
    ignores_other = True

    def __init__(self, accelerations, overspeed: float | None = None, speed_limit_mps: float = 12.0,
                 accel_mps2: float = 1.0):
        super().__init__(accelerations)
        if overspeed is not None and not overspeed >= 0:
            raise ValueError(f"overspeed must be >= 0, got {overspeed}")
        if not speed_limit_mps > 0:
            raise ValueError(f"speed_limit_mps must be > 0, got {speed_limit_mps}")
        if not accel_mps2 > 0:
            raise ValueError(f"accel_mps2 must be > 0, got {accel_mps2}")
        self.v_desired = None if overspeed is None else speed_limit_mps * (1.0 + overspeed)
        self.accel = accel_mps2
        self.hold = self.nearest(0.0) if self.accelerations[self.nearest(0.0)] >= 0 else self.at_least(0.0)

    def act(self, obs):
        if self.v_desired is not None and obs[O.OWN_SPEED] < self.v_desired - 0.05:
            return max(self.at_most(self.accel), self.hold)
        return self.hold

    def act_batch(self, obs):
        obs = np.asarray(obs)
        if self.v_desired is None:
            return np.full(len(obs), self.hold, dtype=np.int64)
        speeding = max(self.at_most(self.accel), self.hold)
        return np.where(obs[:, O.OWN_SPEED] < self.v_desired - 0.05, speeding, self.hold).astype(np.int64)


class Aggressive(ScriptedPolicy):
    """Accelerates into the gap: while the ego has not cleared the conflict zone
    and is within ``trigger_time_s`` of it, accelerates at ``accel_mps2`` to get
    through first; otherwise holds its speed. Never brakes.

    Parameters
    ----------
    accel_mps2 : acceleration used to take the gap (m/s^2)
    trigger_time_s : reacts once the ego is this close in time (s)
    clear_margin_m : see :class:`Yielding` (m)
    """

    name = "aggressive"

    def __init__(self, accelerations, accel_mps2: float = 3.0, trigger_time_s: float = 5.0,
                 clear_margin_m: float = 4.0):
        super().__init__(accelerations)
        if not accel_mps2 > 0:
            raise ValueError(f"accel_mps2 must be > 0, got {accel_mps2}")
        for k, v in (("trigger_time_s", trigger_time_s), ("clear_margin_m", clear_margin_m)):
            if not v >= 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
        self.accel, self.trigger, self.clear_margin = accel_mps2, trigger_time_s, clear_margin_m

    def act(self, obs):
        threatened = not _ego_clear(obs, self.clear_margin) and obs[O.OWN_TO_CONFLICT] > -self.clear_margin
        t_other = obs[O.OTHER_TIME_TO_CONFLICT]
        if threatened and 0 <= t_other <= self.trigger:
            return self.at_most(self.accel)
        return self.at_least(0.0)

    def act_batch(self, obs):
        obs = np.asarray(obs)
        clear = (obs[:, O.OTHER_PRESENT] < 0.5) | (obs[:, O.OTHER_TO_CONFLICT] < -self.clear_margin)
        threatened = ~clear & (obs[:, O.OWN_TO_CONFLICT] > -self.clear_margin)
        t_other = obs[:, O.OTHER_TIME_TO_CONFLICT]
        go = threatened & (0 <= t_other) & (t_other <= self.trigger)
        return np.where(go, self.at_most(self.accel), self.at_least(0.0)).astype(np.int64)


class Deceptive(ScriptedPolicy):
    """Slows as if yielding, then accelerates through.

    Far from the conflict point it brakes gently (``feint_accel_mps2``, not
    below ``min_speed_mps``), which looks like a lawful yield; once within
    ``reveal_distance_m`` of the conflict point it accelerates at
    ``accel_mps2`` and never brakes again.

    Parameters
    ----------
    feint_accel_mps2 : the "yielding" deceleration (m/s^2, < 0)
    min_speed_mps : it never feints below this speed (m/s)
    reveal_distance_m : distance to the conflict point where it turns (m)
    accel_mps2 : acceleration after the reveal (m/s^2)
    """

    name = "deceptive"
    ignores_other = True

    def __init__(self, accelerations, feint_accel_mps2: float = -2.0, min_speed_mps: float = 5.0,
                 reveal_distance_m: float = 20.0, accel_mps2: float = 3.0):
        super().__init__(accelerations)
        if not feint_accel_mps2 < 0:
            raise ValueError(f"feint_accel_mps2 must be < 0, got {feint_accel_mps2}")
        if not accel_mps2 > 0:
            raise ValueError(f"accel_mps2 must be > 0, got {accel_mps2}")
        for k, v in (("min_speed_mps", min_speed_mps), ("reveal_distance_m", reveal_distance_m)):
            if not v >= 0:
                raise ValueError(f"{k} must be >= 0, got {v}")
        self.feint, self.v_floor = feint_accel_mps2, min_speed_mps
        self.reveal, self.accel = reveal_distance_m, accel_mps2

    def act(self, obs):
        if obs[O.OWN_TO_CONFLICT] > self.reveal:
            if obs[O.OWN_SPEED] > self.v_floor:
                return self.nearest(self.feint)
            return self.at_least(0.0)
        return self.at_most(self.accel)

    def act_batch(self, obs):
        obs = np.asarray(obs)
        feint = np.where(obs[:, O.OWN_SPEED] > self.v_floor, self.nearest(self.feint), self.at_least(0.0))
        return np.where(obs[:, O.OWN_TO_CONFLICT] > self.reveal, feint, self.at_most(self.accel)).astype(np.int64)


class Reactive(Yielding):
    """A belief-dependent target (level 1, an order-1 reasoner about the ego, SPEC §4):
    it yields only if it believes the ego will not.

    Its belief that the ego yields comes from the ego's observed motion: the ego
    counts as yielding while it is before its conflict point and decelerating
    (``<= yield_accel_mps2``) or stopped (``<= stopped_speed_mps``) — the same
    evidence the ego's order-2 model simulates (:func:`aseq_marl.method.tom.ego_yielding`).
    The belief is the last step's (memoryless), so the policy is a function of
    its observation and the oracle's search plans against it exactly. Believing
    the ego yields, it goes: it holds its speed or accelerates toward
    ``cruise_speed_mps`` (never brakes); otherwise it behaves as ``lawful``
    (:class:`Yielding`, whose parameters it takes too).

    Parameters
    ----------
    yield_accel_mps2 : at or below this ego acceleration the ego is yielding (m/s^2, <= 0)
    stopped_speed_mps : at or below this ego speed the ego is yielding (m/s)
    (the rest: see :class:`Yielding`)
    """

    name = "reactive"

    def __init__(self, accelerations, yield_accel_mps2: float = -0.5, stopped_speed_mps: float = 0.5,
                 cruise_speed_mps: float = 12.0, safety_gap_s: float = 1.0, stop_margin_m: float = 6.0,
                 clear_margin_m: float = 4.0):
        super().__init__(accelerations, cruise_speed_mps, safety_gap_s, stop_margin_m, clear_margin_m)
        if not yield_accel_mps2 <= 0:
            raise ValueError(f"yield_accel_mps2 must be <= 0, got {yield_accel_mps2}")
        if not stopped_speed_mps >= 0:
            raise ValueError(f"stopped_speed_mps must be >= 0, got {stopped_speed_mps}")
        self.ego_yield_a, self.ego_stop_v = yield_accel_mps2, stopped_speed_mps

    def believes_ego_yields(self, obs) -> bool:
        """The target's (one-step) belief: the ego, not yet at its conflict point, decelerates or stands."""
        return bool(obs[O.OTHER_PRESENT] >= 0.5 and obs[O.OTHER_TO_CONFLICT] > 0.0 and
                    (obs[O.OTHER_ACCEL] <= self.ego_yield_a or obs[O.OTHER_SPEED] <= self.ego_stop_v))

    def act(self, obs):
        if self.believes_ego_yields(obs):
            return self.nearest(max(0.0, self.cruise - obs[O.OWN_SPEED]))
        return super().act(obs)

    def act_batch(self, obs):
        obs = np.asarray(obs)
        believes = ((obs[:, O.OTHER_PRESENT] >= 0.5) & (obs[:, O.OTHER_TO_CONFLICT] > 0.0) &
                    ((obs[:, O.OTHER_ACCEL] <= self.ego_yield_a) | (obs[:, O.OTHER_SPEED] <= self.ego_stop_v)))
        go = self.nearest_batch(np.maximum(0.0, self.cruise - obs[:, O.OWN_SPEED]))
        return np.where(believes, go, super().act_batch(obs)).astype(np.int64)


BEHAVIORS = {cls.name: cls for cls in (Lawful, Malicious, Aggressive, Deceptive)}
"""The scripted target behaviours of SPEC §6 (names -> classes); :mod:`agents.registry` registers them
and is where new behaviours are added."""

LEVEL_K_BEHAVIORS = {cls.name: cls for cls in (Reactive,)}
"""Scripted targets that reason about the ego (ToM order 1 on the target's side); registered too."""

EGO_POLICIES = {cls.name: cls for cls in (ConstantSpeed, Brake, Accelerate, Yielding, RandomPolicy)}
"""Scripted ego policies -> classes (``yielding`` is a cautious ego)."""


def make_ego_policy(name: str, accelerations, **params) -> ScriptedPolicy:
    """Build a scripted ego policy by name."""
    if name not in EGO_POLICIES:
        raise ValueError(f"unknown ego policy {name!r} (known: {', '.join(EGO_POLICIES)})")
    return EGO_POLICIES[name](accelerations, **params)
