"""Sensing and actuation faults as PettingZoo parallel-env wrappers (beyond the paper).

Each wrapper keeps the parallel API (it passes ``pettingzoo.test.parallel_api_test``)
and works around any env with the observation layout of :mod:`envs.observation`
(the intersection env, or another wrapper). Faults hit only the agents named in
``agents`` (default: the ego, the vehicle under evaluation); the others see and
act on the true world.

========================  =================================================================
wrapper                   fault
========================  =================================================================
:class:`ObservationNoise` Gaussian noise on the position (m) and speed (m/s) entries; the
                          derived entries (distance, TTC, times to the conflict point) are
                          recomputed from the noisy ones, so an observation stays consistent
:class:`ObservationLatency` the agent sees the observation of ``k`` steps ago
:class:`DroppedObservations` with probability ``p`` per step the agent gets its previous
                          observation again
:class:`ActionDelay`      the action applied is the one chosen ``k`` steps ago; the first
                          ``k`` steps apply ``default_action``
========================  =================================================================

:func:`apply_faults` stacks them from a :class:`FaultConfig` (noise, then
latency, then drops on the way in; delay on the way out), and
:func:`parse_faults` reads the ``aseq eval --faults`` syntax
``noise=0.5,latency=1,drop=0.1,delay=1``.

Randomness (noise, drops) comes from each wrapper's own generator, seeded at
``reset(seed=...)`` from the reset seed and a per-wrapper salt (the env's own
generator is untouched, so a faulty run meets the same scenarios as a clean
one); ``reset()`` without a seed continues the current stream.

A planner that reads the env's true state (the oracle, :mod:`agents.oracle`)
looks through these wrappers: observation faults do not reach it, but an
:class:`ActionDelay` does (its open-loop plan is applied late).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from aseq_marl.model.config import Config, ConfigError, param
from envs import observation as O

POSITION_ENTRIES = (O.OWN_X, O.OWN_Y, O.OWN_TO_CONFLICT, O.OWN_TO_CLEAR, O.OTHER_X, O.OTHER_Y, O.OTHER_TO_CONFLICT)
"""Entries that get position noise (m)."""
SPEED_ENTRIES = (O.OWN_SPEED, O.OTHER_SPEED)
"""Entries that get speed noise (m/s); the velocity components are rescaled to match."""


@dataclass(frozen=True)
class FaultConfig(Config):
    """Fault levels for :func:`apply_faults` (all zero: no fault, no wrapper)."""

    noise_pos_m: float = param(0.0, "m", "standard deviation of the Gaussian noise on each position entry", low=0.0,
                               high=100.0)
    noise_speed_mps: float = param(0.0, "m/s", "standard deviation of the Gaussian noise on each speed entry",
                                   low=0.0, high=50.0)
    latency_steps: int = param(0, "steps", "observations arrive this many decision steps late", low=0, high=1000)
    drop_prob: float = param(0.0, "-", "probability per step that the observation is lost (the last one is "
                                       "repeated)", low=0.0, high=1.0)
    action_delay_steps: int = param(0, "steps", "actions take effect this many decision steps late", low=0,
                                    high=1000)

    @property
    def active(self) -> bool:
        """Whether any fault is on."""
        return bool(self.noise_pos_m or self.noise_speed_mps or self.latency_steps or self.drop_prob
                    or self.action_delay_steps)

    def label(self) -> str:
        """Short text for tables: the ``--faults`` syntax, or ``none``."""
        parts = []
        if self.noise_pos_m == self.noise_speed_mps and self.noise_pos_m:
            parts.append(f"noise={self.noise_pos_m:g}")
        else:
            if self.noise_pos_m:
                parts.append(f"noise_pos={self.noise_pos_m:g}")
            if self.noise_speed_mps:
                parts.append(f"noise_speed={self.noise_speed_mps:g}")
        for key, v in (("latency", self.latency_steps), ("drop", self.drop_prob), ("delay", self.action_delay_steps)):
            if v:
                parts.append(f"{key}={v:g}")
        return ",".join(parts) or "none"


FAULT_KEYS = {
    "noise": ("noise_pos_m", "noise_speed_mps"),
    "noise_pos": ("noise_pos_m",),
    "noise_speed": ("noise_speed_mps",),
    "latency": ("latency_steps",),
    "drop": ("drop_prob",),
    "delay": ("action_delay_steps",),
}
"""Keys of the ``--faults`` syntax -> :class:`FaultConfig` fields (``noise`` sets both stds)."""


def parse_faults(text: str | None) -> FaultConfig:
    """Parse ``"noise=0.5,latency=1,drop=0.1,delay=1"`` into a :class:`FaultConfig`.

    ``noise`` is the std of both the position (m) and the speed (m/s) noise;
    ``noise_pos`` / ``noise_speed`` set one of them. An empty string or
    ``none`` means no faults. Raises :class:`ConfigError` naming the bad key.
    """
    if text is None or text.strip().lower() in ("", "none"):
        return FaultConfig()
    values: dict[str, object] = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError(f"--faults: {item!r} is not KEY=VALUE (keys: {', '.join(FAULT_KEYS)})")
        if key not in FAULT_KEYS:
            raise ConfigError(f"--faults: unknown key {key!r} (known: {', '.join(FAULT_KEYS)})")
        fields = FAULT_KEYS[key]
        integer = fields[0].endswith("_steps")
        try:
            value = int(raw) if integer else float(raw)
        except ValueError:
            kind = "an integer number of steps" if integer else "a number"
            raise ConfigError(f"--faults: {key} must be {kind}, got {raw.strip()!r}") from None
        if not integer and not math.isfinite(value):
            raise ConfigError(f"--faults: {key} must be finite, got {raw.strip()!r}")
        for f in fields:
            if f in values:
                raise ConfigError(f"--faults: {key} sets {f} twice")
            values[f] = value
    try:
        return FaultConfig.from_dict(values)
    except ConfigError as exc:
        raise ConfigError(f"--faults: {exc}") from None


class _FaultWrapper(BaseParallelWrapper):
    """Shared parts: the faulted agents, a seeded generator, attribute pass-through."""

    _salt = 0

    def __init__(self, env, agents=("ego",)):
        super().__init__(env)
        unknown = [a for a in agents if a not in env.possible_agents]
        if unknown:
            raise ValueError(f"faults for unknown agent(s) {unknown}; agents are {list(env.possible_agents)}")
        self.fault_agents = tuple(agents)
        self.rng = np.random.default_rng(np.random.SeedSequence([self._salt]))
        self.metadata = env.metadata
        self.possible_agents = env.possible_agents

    @property
    def agents(self):
        """The live agents (the inner env's)."""
        return self.env.agents

    def _seed(self, seed):
        if seed is not None:
            self.rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, self._salt]))


class ObservationNoise(_FaultWrapper):
    """Gaussian noise on the position and speed entries of the faulted agents' observations.

    Each of :data:`POSITION_ENTRIES` gets independent noise of std ``pos_std_m``
    (m) and each of :data:`SPEED_ENTRIES` of std ``speed_std_mps`` (m/s; a speed
    is clipped at 0 and its velocity vector rescaled to it). The other vehicle's
    entries are left alone while it is absent. Distance, TTC (eq8, as the env
    computes it) and the times to the conflict point are recomputed from the
    noisy entries; the result is clipped into the observation space.
    """

    _salt = 0x0B5E

    def __init__(self, env, pos_std_m: float = 0.0, speed_std_mps: float = 0.0, agents=("ego",)):
        super().__init__(env, agents)
        for name, v in (("pos_std_m", pos_std_m), ("speed_std_mps", speed_std_mps)):
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        self.pos_std, self.speed_std = float(pos_std_m), float(speed_std_mps)

    def reset(self, seed=None, options=None):
        self._seed(seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._noisy(obs), infos

    def step(self, actions):
        obs, rew, term, trunc, infos = self.env.step(actions)
        return self._noisy(obs), rew, term, trunc, infos

    def _noisy(self, obs):
        out = dict(obs)
        for a in self.fault_agents:
            if a in out:
                out[a] = self.perturb(a, out[a])
        return out

    def perturb(self, agent: str, obs: np.ndarray) -> np.ndarray:
        """A noisy copy of one observation (draws from this wrapper's generator)."""
        o = np.asarray(obs, dtype=np.float64).copy()
        present = o[O.OTHER_PRESENT] >= 0.5
        pos = [i for i in POSITION_ENTRIES if present or i < O.OWN_SIZE]
        spd = [i for i in SPEED_ENTRIES if present or i < O.OWN_SIZE]
        e_pos = self.rng.normal(0.0, 1.0, len(POSITION_ENTRIES))[:len(pos)] * self.pos_std
        e_spd = self.rng.normal(0.0, 1.0, len(SPEED_ENTRIES))[:len(spd)] * self.speed_std
        o[pos] += e_pos
        for i, e in zip(spd, e_spd):
            vx_i, vy_i = (O.OWN_VX, O.OWN_VY) if i == O.OWN_SPEED else (O.OTHER_VX, O.OTHER_VY)
            v_old = o[i]
            v_new = max(v_old + e, 0.0)
            scale = v_new / v_old if v_old > 1e-9 else 0.0
            o[vx_i] *= scale
            o[vy_i] *= scale
            o[i] = v_new
        space = self.observation_space(agent)
        cap = float(space.high[O.TTC])
        if present:
            rx, ry = o[O.OTHER_X] - o[O.OWN_X], o[O.OTHER_Y] - o[O.OWN_Y]
            wx, wy = o[O.OTHER_VX] - o[O.OWN_VX], o[O.OTHER_VY] - o[O.OWN_VY]
            dot, vv = rx * wx + ry * wy, wx * wx + wy * wy
            o[O.DISTANCE] = math.hypot(rx, ry)
            o[O.TTC] = -dot / vv if (dot < 0 and vv > 1e-12) else cap
        for d_i, v_i, t_i, on in ((O.OWN_TO_CONFLICT, O.OWN_SPEED, O.OWN_TIME_TO_CONFLICT, True),
                                  (O.OTHER_TO_CONFLICT, O.OTHER_SPEED, O.OTHER_TIME_TO_CONFLICT, present)):
            if on:
                d, v = o[d_i], o[v_i]
                o[t_i] = -1.0 if d < 0 else (min(d / v, cap) if v > 1e-9 else cap)
        o = o.astype(np.float32)
        return np.minimum(np.maximum(o, space.low), space.high)


class ObservationLatency(_FaultWrapper):
    """The faulted agents see the observation of ``steps`` decision steps ago
    (at the start of an episode: the first observation, repeated)."""

    def __init__(self, env, steps: int = 1, agents=("ego",)):
        super().__init__(env, agents)
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
        self.steps = int(steps)
        self._buf: dict[str, deque] = {}

    def reset(self, seed=None, options=None):
        self._seed(seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        self._buf = {a: deque([obs[a]] * (self.steps + 1), maxlen=self.steps + 1)
                     for a in self.fault_agents if a in obs}
        return self._late(obs), infos

    def step(self, actions):
        obs, rew, term, trunc, infos = self.env.step(actions)
        for a in self.fault_agents:
            if a in obs and a in self._buf:
                self._buf[a].append(obs[a])
        return self._late(obs), rew, term, trunc, infos

    def _late(self, obs):
        out = dict(obs)
        for a in self.fault_agents:
            if a in out and a in self._buf:
                out[a] = self._buf[a][0]
        return out


class DroppedObservations(_FaultWrapper):
    """With probability ``p`` per step, a faulted agent's observation is lost and
    its previous observation is delivered again (the first one always arrives)."""

    _salt = 0xD809

    def __init__(self, env, p: float = 0.1, agents=("ego",)):
        super().__init__(env, agents)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must be a probability in [0, 1], got {p}")
        self.p = float(p)
        self._last: dict[str, np.ndarray] = {}

    def reset(self, seed=None, options=None):
        self._seed(seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        self._last = {a: obs[a] for a in self.fault_agents if a in obs}
        return obs, infos

    def step(self, actions):
        obs, rew, term, trunc, infos = self.env.step(actions)
        out = dict(obs)
        for a in self.fault_agents:
            if a in out:
                lost = self.rng.random() < self.p  # one draw per faulted agent and step
                if lost and a in self._last:
                    out[a] = self._last[a]
                self._last[a] = out[a]
        return out, rew, term, trunc, infos


def idle_action(accelerations) -> int:
    """The action whose acceleration is nearest 0 m/s^2 (the first of equals): what
    :class:`ActionDelay` applies before the first delayed action arrives."""
    return int(np.argmin(np.abs(np.asarray(accelerations, dtype=float))))


class ActionDelay(_FaultWrapper):
    """The env applies, for each faulted agent, the action it chose ``steps``
    decision steps earlier. Until then ``default_action`` is applied: by default
    the action whose acceleration is nearest 0 (``env.accelerations(agent)``),
    or index 0 for an env without accelerations."""

    def __init__(self, env, steps: int = 1, agents=("ego",), default_action: int | None = None):
        super().__init__(env, agents)
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
        self.steps = int(steps)
        self.default_action = default_action
        self._queue: dict[str, deque] = {}

    def _default(self, agent: str) -> int:
        if self.default_action is not None:
            return int(self.default_action)
        acc = getattr(self.env, "accelerations", None)
        return 0 if acc is None else idle_action(acc(agent))

    def reset(self, seed=None, options=None):
        self._seed(seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        self._queue = {a: deque([self._default(a)] * self.steps) for a in self.fault_agents}
        return obs, infos

    def step(self, actions):
        applied = dict(actions)
        for a in self.fault_agents:
            if a in applied and a in self._queue:
                q = self._queue[a]
                q.append(applied[a])
                applied[a] = q.popleft()
        return self.env.step(applied)


def apply_faults(env, faults: FaultConfig | None, agents=("ego",)):
    """Wrap ``env`` with the faults of ``faults`` (``None`` or no active fault: ``env`` itself)."""
    if faults is None or not faults.active:
        return env
    if faults.noise_pos_m or faults.noise_speed_mps:
        env = ObservationNoise(env, faults.noise_pos_m, faults.noise_speed_mps, agents)
    if faults.latency_steps:
        env = ObservationLatency(env, faults.latency_steps, agents)
    if faults.drop_prob:
        env = DroppedObservations(env, faults.drop_prob, agents)
    if faults.action_delay_steps:
        env = ActionDelay(env, faults.action_delay_steps, agents)
    return env


__all__ = ["FaultConfig", "FAULT_KEYS", "parse_faults", "apply_faults", "ObservationNoise", "ObservationLatency",
           "DroppedObservations", "ActionDelay", "POSITION_ENTRIES", "SPEED_ENTRIES"]
