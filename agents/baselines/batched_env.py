"""The ego's batched torch-native env: ``B`` :class:`~agents.baselines.common.EgoEnv` episodes
as one torchrl :class:`~torchrl.envs.EnvBase` with ``batch_size=[B]``.

:class:`BatchedEgoEnv` is a *face* of the batched world kernel
(:class:`envs.batched.BatchedIntersection`): the kinematics (eq1–eq4), the swept collision
test, the payoffs and the observations (:mod:`envs.observation`) are the kernel's; this
module only plays the ego's side of it for torchrl. Per slot it does what
:class:`~agents.baselines.common.EgoEnv` does per episode:

* the **target** is driven inside by its scenario's scripted behaviour
  (:func:`agents.registry.make_target_policy`); behaviours whose ``reset`` is the base
  class's (stateless: the action depends only on the observation), or whose class says
  ``stateless = True``, run once per step for every slot that shares the behaviour and
  parameters (``act_batch``); the others (e.g. a random or a learned target) keep one
  policy per slot and scenario, reset at each episode as ``EgoEnv`` does;
* **scenarios** are drawn from the same suite, one generator per slot: after
  ``set_seed(s)`` slot ``b`` draws the scenarios an ``EgoEnv`` draws after
  ``reset(seed=s + b)`` (a suite of one scenario draws nothing, as the env's
  ``_pick_scenario``);
* **observation** and spec: the ego's ``Box(20)`` of the env, as ``GymWrapper(EgoEnv)``
  declares it (key ``"observation"``);
* **reward**: the conventional driving reward (:func:`~agents.baselines.common.driving_reward`,
  the same function on arrays), or with ``reward="aseq"`` the shaped ASEQ reward
  (eq19 with the first-order ToM belief, one belief per slot), evaluated for the slots
  with a live target in one pass of :meth:`aseq_marl.method.reward.ASEQReward.step_batch`;
* **done**: ``terminated`` (collision or cleared), ``truncated`` (the scenario's
  duration) of the ego, as ``EgoEnv``; the slot is then inert until it is reset.

Partial resets follow torchrl's convention: ``_reset`` starts new episodes only in the
slots whose ``"_reset"`` entry is true (all slots without one), so collectors auto-reset
each sub-env on its own. ``tests/agents/baselines/test_batched_env.py`` checks that every
transition equals ``EgoEnv``'s (the wrapped PettingZoo env stays the reference).

Example
-------
>>> env = BatchedEgoEnv(num_envs=4)
>>> env.set_seed(0)
>>> td = env.rollout(3)
>>> td["next", "reward"].shape
torch.Size([4, 3, 1])
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from agents.baselines.common import DrivingRewardConfig, _ASEQStepReward, driving_reward
from agents.batched import _clone_belief
from agents.registry import make_target_policy
from agents.scripted import ScriptedPolicy
from envs import observation as O
from envs.batched import EGO, TARGET, BatchedIntersection
from envs.intersection import IntersectionEnv


def _stateless(policy) -> bool:
    """Whether ``policy``'s action depends on the observation only, so one instance serves
    every slot: a scripted policy whose ``reset`` is the base class's no-op, or any policy
    whose class says ``stateless = True``; it must have ``act_batch``."""
    if not hasattr(policy, "act_batch"):
        return False
    return bool(getattr(type(policy), "stateless", getattr(type(policy), "reset", None) is ScriptedPolicy.reset))


class _Targets:
    """The scripted targets of B slots, acted in batch where the behaviour allows it."""

    def __init__(self, scenarios, accelerations, B: int):
        self.acc = accelerations
        self._shared: dict[Any, Any] = {}
        self.group = np.full(B, -1, dtype=np.int64)  # per slot: index of its shared policy, -1 own one
        self.own: list[Any] = [None] * B
        self._own_cache: list[dict] = [{} for _ in range(B)]  # per slot, by scenario name (as EgoEnv caches)
        self._keys: list[Any] = []
        self.sc_group = []  # per scenario: its shared group, or -1 (a policy per slot)
        for sc in scenarios:
            key = (sc.target.behavior, tuple(sorted((k, repr(v)) for k, v in dict(sc.target.params).items())))
            if key not in self._shared:
                pol = make_target_policy(sc.target.behavior, accelerations, **sc.target.params)
                self._shared[key] = pol if _stateless(pol) else None
                self._keys.append(key)
            self.sc_group.append(self._keys.index(key) if self._shared[key] is not None else -1)
        self.policies = [self._shared[k] for k in self._keys]

    def reset(self, b: int, sc, k: int) -> None:
        g = self.sc_group[k]
        self.group[b] = g
        if g < 0:
            cache = self._own_cache[b]
            if sc.name not in cache:
                cache[sc.name] = make_target_policy(sc.target.behavior, self.acc, **sc.target.params)
            pol = cache[sc.name]
            pol.reset(sc.seed)
            self.own[b] = pol
        else:
            self.policies[g].reset(sc.seed)  # a no-op, called as EgoEnv does

    def act(self, obs: np.ndarray, live: np.ndarray) -> np.ndarray:
        """Action indices (B,) for the targets of the ``live`` slots from their observations (B, 20)."""
        out = np.zeros(len(live), dtype=np.int64)
        idx = np.nonzero(live)[0]
        groups = self.group[idx]
        for g in np.unique(groups):
            rows = idx[groups == g]
            if g < 0:
                out[rows] = [int(self.own[b].act(obs[b])) for b in rows]
            else:
                out[rows] = self.policies[g].act_batch(obs[rows])
        return out


class _BatchedASEQReward:
    """The shaped ASEQ reward of :class:`~agents.baselines.common.EgoEnv` (``reward="aseq"``)
    for B slots: one ToM belief per slot, eq15–eq19 for every slot with a live target in one
    :meth:`~aseq_marl.method.reward.ASEQReward.step_batch` pass."""

    def __init__(self, env: IntersectionEnv, tom_model, B: int):
        one = _ASEQStepReward(env, tom_model)
        self.reward = one.reward
        self.beliefs = [one.belief] + [_clone_belief(one.belief) for _ in range(B - 1)]
        self.p = np.zeros(B)

    def reset(self, slots, obs_ego: np.ndarray) -> None:
        for b in slots:
            self.beliefs[b].reset()
            self.p[b] = self.beliefs[b].update(obs_ego[b])

    def step(self, pre, a, live, obs_ego, collided, cleared, timed_out) -> np.ndarray:
        """Rewards (B,) of the slots whose ego is ``live[0]``; ``pre`` the kernel's pre-step
        ``(s, v, a)`` arrays (2, B), ``a`` the joint actions (2, B)."""
        B = a.shape[1]
        R = np.zeros(B)
        both = np.nonzero(live[EGO] & live[TARGET])[0]
        if both.size:
            R[both] = self.reward.step_batch(tuple(x[EGO, both] for x in pre), tuple(x[TARGET, both] for x in pre),
                                             a[EGO, both], a[TARGET, both], self.p[both]).R
            for b in both:  # the belief reads the post-step observation, after the reward
                self.p[b] = self.beliefs[b].update(obs_ego[b])
        out = np.zeros(B)
        for b in np.nonzero(live[EGO])[0]:
            r = R[b] if live[TARGET, b] else self.reward.alone(int(a[EGO, b]))
            out[b] = self.reward.shaped(float(r), bool(collided[b]), bool(cleared[b]), bool(timed_out[b]),
                                        float(obs_ego[b][O.OWN_ACCEL] - pre[2][EGO, b]))
        return out


class BatchedEgoEnv(EnvBase):
    """B ego episodes of the intersection as one torchrl env (this module's docstring).

    Parameters
    ----------
    scenarios : the suite (as :class:`envs.intersection.IntersectionEnv` takes it)
    config : the world and payoffs (:class:`aseq_marl.model.config.EnvConfig`)
    reward : ``"driving"`` (:class:`~agents.baselines.common.DrivingRewardConfig`) or ``"aseq"``
    driving : the driving reward's weights
    tom_model : the fitted ToM network (or its file) for ``reward="aseq"``
    num_envs : number of sub-envs B
    """

    batch_locked = True

    def __init__(self, scenarios=None, config=None, reward: str = "driving", driving: DrivingRewardConfig | None = None,
                 tom_model=None, num_envs: int = 16):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if reward not in ("driving", "aseq"):
            raise ValueError(f"reward must be 'driving' or 'aseq', got {reward!r}")
        B = int(num_envs)
        super().__init__(batch_size=torch.Size([B]), device="cpu")
        self.inner = IntersectionEnv(scenarios=scenarios, config=config)  # the reference: world, payoffs, spaces
        self.kernel = BatchedIntersection(self.inner, B)
        self.num_envs = B
        self.reward_kind = reward
        self.driving = driving or DrivingRewardConfig()
        self._aseq = _BatchedASEQReward(self.inner, tom_model, B) if reward == "aseq" else None
        self._targets = _Targets(self.kernel.scenarios, self.inner.accelerations("target"), B)
        self._rngs = [gymnasium.utils.seeding.np_random(None)[0] for _ in range(B)]
        self._obs = np.zeros((2, B, self.kernel.obs_low.size), dtype=np.float32)
        self._done = np.ones(B, dtype=bool)
        space = self.inner.observation_space("ego")
        self.observation_spec = Composite(
            observation=Bounded(low=torch.as_tensor(space.low).expand(B, -1), high=torch.as_tensor(space.high).expand(B, -1),
                                shape=(B, space.shape[0]), dtype=torch.float32),
            shape=(B,))
        self.action_spec = Categorical(self.inner.action_space("ego").n, shape=(B,), dtype=torch.int64)
        self.reward_spec = Unbounded(shape=(B, 1), dtype=torch.float32)
        flag = Categorical(2, shape=(B, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(B,))

    @property
    def scenarios(self):
        return self.kernel.scenarios

    def _set_seed(self, seed: int | None) -> None:
        """Slot ``b``'s scenario generator is the env's after ``reset(seed=seed + b)``."""
        self._rngs = [gymnasium.utils.seeding.np_random(None if seed is None else int(seed) + b)[0]
                      for b in range(self.num_envs)]

    def _draw(self, b: int) -> int:
        n = len(self.kernel.scenarios)
        return 0 if n == 1 else int(self._rngs[b].integers(n))

    def reset_slots(self, slots, scenarios=None) -> np.ndarray:
        """Start episodes in ``slots`` (indices) on the given scenario indices, or on each
        slot's draw; returns the ego observations of all slots (B, 20)."""
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        ks = [self._draw(b) for b in slots] if scenarios is None else [int(k) for k in scenarios]
        if slots.size:
            obs = self.kernel.reset(slots, ks)
            self._obs[:, slots] = obs
            for b, k in zip(slots.tolist(), ks):
                self._targets.reset(b, self.kernel.scenarios[k], k)
            if self._aseq is not None:
                self._aseq.reset(slots.tolist(), self._obs[EGO])
            self._done[slots] = False
        return self._obs[EGO]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        slots = np.arange(self.num_envs) if mask is None else np.nonzero(mask.reshape(-1).numpy())[0]
        obs = self.reset_slots(slots)
        flag = torch.zeros(self.num_envs, 1, dtype=torch.bool)
        return TensorDict({"observation": torch.from_numpy(obs.copy()), "done": flag, "terminated": flag.clone(),
                           "truncated": flag.clone()}, batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        kern = self.kernel
        a_ego = tensordict.get("action").reshape(-1).numpy()
        live = kern.alive.copy()
        actions = np.zeros((2, self.num_envs), dtype=np.int64)
        actions[EGO] = np.where(live[EGO], a_ego, 0)
        actions[TARGET] = self._targets.act(self._obs[TARGET], live[TARGET])
        pre = (kern.s.copy(), kern.v.copy(), kern.a.copy())
        out = kern.step(actions)
        ego = live[EGO]
        self._obs = np.where(live[:, :, None], out.obs, self._obs)
        collided = ego & kern.collided
        cleared, timed_out, term = out.cleared[EGO], out.truncated[EGO], out.terminated[EGO]
        if self._aseq is None:
            r = driving_reward(self.driving, kern.s[EGO] - pre[0][EGO], kern.a[EGO] - pre[2][EGO], collided, timed_out,
                               cleared)["reward"]
        else:
            r = self._aseq.step(pre, actions, live, self._obs[EGO], collided, cleared, timed_out)
        r = np.where(ego, r, 0.0)
        ended = ego & (term | timed_out)
        kern.alive[:, ended] = False  # the ego's episode is over: the slot is inert until reset
        self._done |= ended
        done = torch.from_numpy(self._done.copy()).unsqueeze(-1)
        return TensorDict({"observation": torch.from_numpy(self._obs[EGO].copy()),
                           "reward": torch.from_numpy(r.astype(np.float32)).unsqueeze(-1),
                           "done": done, "terminated": torch.from_numpy(term | (~ego & self._done)).unsqueeze(-1),
                           "truncated": torch.from_numpy(timed_out & ego).unsqueeze(-1)},
                          batch_size=self.batch_size)
