"""A learned target trained with PPO (torchrl), the variant of :mod:`agents.learned_target`.

The tabular learned target (:mod:`agents.learned_target`) discretises the target's own
observation; this variant reads the raw observation (layout :mod:`envs.observation`)
with a small network and is trained by torchrl's PPO parts, the ones the ego's PPO
baseline uses (:mod:`agents.baselines.ppo`: :func:`~agents.baselines.ppo.make_loss` —
:class:`~torchrl.objectives.value.GAE` and :class:`~torchrl.objectives.ClipPPOLoss` —,
:func:`~agents.baselines.ppo.optimise`, a :class:`~torchrl.collectors.Collector`, the
networks of :func:`agents.baselines.common.make_net`). Only the target learns: it plays
:class:`TargetEnv`, the target's single-agent view of
:class:`envs.intersection.IntersectionEnv` with a **fixed ego** driven inside (a scripted
ego, or an ASEQ run: what :func:`aseq_marl.adversary.train_target` accepts).

Objectives and rules (the tabular target's, :class:`agents.learned_target.LearnedTargetConfig`)
-----------------------------------------------------------------------------------------------
``"payoff"``: per step the target's §III payoff ``U`` (``info["target"]["U"]``), plus
``payoff_collision_reward`` once on a collision. ``"adversarial"``: one terminal reward per
episode, +``collision_reward`` for an avoidable collision, ``near_miss_reward (1 - d/near_miss_m)``
for an avoidable near miss, -``unavoidable_penalty`` for an unavoidable collision; the judge
(avoidability by the oracle against a replay of the realised trajectory) is passed in by
:func:`aseq_marl.adversary.train_target_ppo` (:func:`aseq_marl.adversary.adversarial_reward`).
It keeps its path (it only chooses a longitudinal acceleration) and its speed cap: the
network's logits of actions that would exceed ``max_speed_mps`` within the step are set to
:data:`MASKED` (:func:`agents.learned_target.speed_ok`), in training and in play.

Greedy play: deterministic, stateless, torch-free
-------------------------------------------------
:class:`PPOTarget` plays the argmax of the masked policy logits of the current observation
— no hidden state, no randomness, so the oracle may ask it about hypothetical states in any
order (:meth:`PPOTarget.act_batch`). The forward pass is numpy (float32): affine input
scaling, the MLP's linear layers with ``tanh`` between them; playing a checkpoint never
imports torch (tests check that it equals the torch network's logits).

Checkpoint
----------
The network's ``state_dict`` as plain float32 arrays in the project's npz checkpoint
(:func:`agents.aseq.save_checkpoint`: written atomically, SHA-256 over metadata and arrays,
never unpickled), with an empty ``(0, n_actions)`` table and ``meta["role"] = "learned-target-ppo"``.
A scenario file names it as any learned target, ``behavior = "learned"``, ``checkpoint = "PATH"``:
:func:`agents.learned_target.learned_behavior` dispatches on the checkpoint's role.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium
import numpy as np

from agents.aseq import CheckpointError, error_text, save_checkpoint
from agents.baselines.common import BaselineConfig
from agents.baselines.ppo import PPOConfig
from agents.learned_target import PPO_ROLE, LearnedTargetConfig, check_role, checkpoint_file, read_checkpoint, speed_ok
from aseq_marl import __version__
from aseq_marl.model.config import Config, ConfigError, param
from envs.intersection import IntersectionEnv

ROLE = PPO_ROLE
"""``meta["role"]`` of a PPO target's checkpoint."""
PPO_TARGET_SCHEMA = 1
"""Version of the PPO target's checkpoint layout (config and arrays)."""
MASKED = -1e9
"""The logit of an action the speed cap forbids (probability 0 after the softmax)."""

_TARGET_PPO = PPOConfig(base=BaselineConfig(frames=150_000, frames_per_batch=2000, lr=1e-3, gamma=0.99),
                        epochs=4, minibatch=250, entropy_coeff=0.001)
"""The PPO target's default run: 150,000 target steps (about 3,000 episodes, the scale of the
tabular target's 2,000), lr 1e-3 and entropy 0.001 (against the default ASEQ ego these made
40 avoidable collisions in 100 evaluation scenarios where the ego baseline's lr 3e-4 and
entropy 0.01 made 4: docs/model.md), the ego baseline's PPO hyper-parameters otherwise."""


@dataclass(frozen=True)
class PPOTargetConfig(Config):
    """A PPO-trained target: the objective and limits of the tabular target, and PPO's run.

    Of ``target`` (:class:`agents.learned_target.LearnedTargetConfig`) the objective, the speed
    cap and the reward weights are used; its ``discretisation`` and ``qlearning`` are the
    tabular learner's and are ignored. Of ``ppo.base`` (:class:`agents.baselines.common.BaselineConfig`)
    the budget (``frames``, ``frames_per_batch``), the networks (``hidden_units``, ``hidden_layers``),
    ``gamma``, ``lr``, ``torch_threads`` and ``env`` (the world) are used; ``reward``, ``driving``,
    ``suite``, ``num_envs`` and ``tom_model_file`` are the ego baseline's and ignored; ``backend``
    must be ``"gym"`` (the fixed ego plays one episode at a time); the seed is the training call's.
    """

    target: LearnedTargetConfig = param(LearnedTargetConfig(), "-", "objective, speed cap and reward weights "
                                        "(discretisation and qlearning unused)")
    ppo: PPOConfig = param(_TARGET_PPO, "-", "PPO's hyper-parameters and budget (ppo.base.frames: target env steps)")

    def check(self) -> None:
        if self.ppo.base.backend != "gym":
            raise ConfigError(f"{self._name('ppo')}.base.backend must be 'gym' for a learned target "
                              "(its fixed ego plays one episode at a time)")


# ----------------------------------------------------------------------------
# greedy play (numpy)
# ----------------------------------------------------------------------------

def _linear_names(arrays: dict) -> list[int]:
    return sorted(int(k.split(".")[1]) for k in arrays if k.startswith("mlp.") and k.endswith(".weight"))


class PPOTarget:
    """Greedy play of a PPO target's network (stateless; :mod:`agents.policy` interface).

    Parameters
    ----------
    arrays : the network's ``state_dict`` as numpy arrays (``centre``, ``half_width``,
        ``mlp.<i>.weight``, ``mlp.<i>.bias``; :func:`agents.baselines.common.make_net`'s layout)
    cfg : its :class:`PPOTargetConfig`
    accelerations : the target's action set (m/s^2), the one it was trained with
    dt_s : decision interval (s), for the speed-cap mask
    """

    name = "learned"
    stateless = True
    """the action depends on the observation only: one instance may serve many episodes at once"""

    def __init__(self, arrays: dict, cfg: PPOTargetConfig, accelerations, dt_s: float = 0.1):
        self.cfg = cfg
        self.accelerations = np.asarray(accelerations, dtype=float)
        self.dt_s = float(dt_s)
        idx = _linear_names(arrays)
        try:
            self.centre = np.asarray(arrays["centre"], dtype=np.float32)
            self.half_width = np.asarray(arrays["half_width"], dtype=np.float32)
            self.layers = [(np.asarray(arrays[f"mlp.{i}.weight"], dtype=np.float32),
                            np.asarray(arrays[f"mlp.{i}.bias"], dtype=np.float32)) for i in idx]
        except KeyError as exc:
            raise ValueError(f"PPO target network lacks the array {exc.args[0]!r}") from None
        if not self.layers:
            raise ValueError("PPO target network has no linear layer")
        width = self.centre.shape[0]
        if self.centre.shape != self.half_width.shape or self.centre.ndim != 1:
            raise ValueError(f"PPO target network: input scaling shapes {self.centre.shape}, {self.half_width.shape}")
        for k, (w, b) in enumerate(self.layers):
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise ValueError(f"PPO target network: layer {idx[k]} has shape {w.shape}/{b.shape}, "
                                 f"expected (*, {width})/(*,)")
            width = w.shape[0]
        if width != len(self.accelerations):
            raise ValueError(f"PPO target network gives {width} scores, the target has {len(self.accelerations)} actions")
        if not all(np.isfinite(a).all() for a in (self.centre, self.half_width, *[x for lb in self.layers for x in lb])):
            raise ValueError("PPO target network holds non-finite weights")

    def reset(self, seed: int | None = None) -> None:
        """Stateless: nothing to reset."""

    def allowed(self, obs: np.ndarray) -> np.ndarray:
        """Actions that keep the speed cap, for one observation or ``(N, 20)`` rows."""
        from envs import observation as O
        obs = np.asarray(obs)
        return speed_ok(self.accelerations, obs[..., O.OWN_SPEED], self.cfg.target.max_speed_mps, self.dt_s)

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """Masked policy logits ``(N, n_actions)`` (or ``(n_actions,)``) of the observation(s)."""
        obs = np.asarray(obs, dtype=np.float32)
        x = (obs - self.centre) / self.half_width
        for k, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if k < len(self.layers) - 1:
                x = np.tanh(x)
        return np.where(self.allowed(obs), x, np.float32(MASKED))

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`act` on each row of ``obs`` ``(N, 20)`` (one vectorised pass, for the oracle)."""
        return self.logits(np.asarray(obs).reshape(-1, self.centre.shape[0])).argmax(axis=1).astype(np.int64)

    def act(self, obs: np.ndarray) -> int:
        return int(self.act_batch(np.asarray(obs)[None, :])[0])

    def __call__(self, obs):
        return self.act(obs)


# ----------------------------------------------------------------------------
# checkpoints
# ----------------------------------------------------------------------------

def save_ppo_target(path: str | Path, arrays: dict, cfg: PPOTargetConfig, accelerations, dt_s: float,
                    **extra) -> Path:
    """Write a PPO target (``path``: a ``.npz`` file, or a folder that gets ``checkpoint.npz``).
    ``arrays``: the network's ``state_dict`` (torch tensors or numpy arrays), checked by
    building :class:`PPOTarget` from it first."""
    arr = {k: np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v, dtype=np.float32)
           for k, v in arrays.items()}
    PPOTarget(arr, cfg, accelerations, dt_s)
    p = Path(path)
    ck = p if p.suffix == ".npz" else p / "checkpoint.npz"
    meta = {"role": ROLE, "target_schema": PPO_TARGET_SCHEMA, "target_config": cfg.to_dict(),
            "accelerations": [float(a) for a in accelerations], "dt_s": float(dt_s),
            "aseq_marl_version": __version__, **extra}
    return save_checkpoint(ck, np.zeros((0, len(accelerations))), meta, arrays=arr)


def load_ppo_target(path: str | Path) -> PPOTarget:
    """The greedy :class:`PPOTarget` of a checkpoint, verified (SHA-256, format, role, schema,
    config, network shapes); raises :class:`agents.aseq.CheckpointError` naming the file."""
    ck = checkpoint_file(path)
    q, meta, arrays = read_checkpoint(ck)
    check_role(ck, meta, ROLE, PPO_TARGET_SCHEMA, "a PPO learned target (its role is", "PPO target schema")
    try:
        cfg = PPOTargetConfig.from_dict(meta["target_config"], check_inert=False)
        acc = [float(a) for a in meta["accelerations"]]
        return PPOTarget(arrays, cfg, acc, float(meta.get("dt_s", 0.1)))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(ck)!r}: invalid PPO target: {error_text(exc)}") from None


def ppo_behavior(accelerations, checkpoint) -> PPOTarget:
    """The ``learned`` behaviour of a PPO checkpoint (:func:`agents.learned_target.learned_behavior`)."""
    pol = load_ppo_target(checkpoint)
    acc = [float(a) for a in accelerations]
    if acc != [float(a) for a in pol.accelerations]:
        raise ValueError(f"learned target {str(checkpoint_file(checkpoint))!r} was trained with actions "
                         f"{pol.accelerations.tolist()}, this target has {acc}")
    return pol


# ----------------------------------------------------------------------------
# the target's single-agent env
# ----------------------------------------------------------------------------

@dataclass
class Episode:
    """What :class:`TargetEnv` remembers of one finished episode."""

    scenario: str
    collided: bool
    min_distance_m: float
    ret: float
    avoidable: bool | None
    steps: int
    obs: list = field(default_factory=list, repr=False)


Judge = Callable[[Any, np.ndarray, list, bool, float], "tuple[float, bool | None]"]
"""``judge(scenario, target_obs (T, 20), target_actions, collided, min_distance_m) -> (terminal
reward, avoidable or None)``: the adversarial objective's terminal reward (built by
:func:`aseq_marl.adversary.train_target_ppo`)."""


class TargetEnv(gymnasium.Env):
    """The target's single-agent view of the intersection, the fixed ego driven inside.

    Observation and action spaces are the target's of :class:`envs.intersection.IntersectionEnv`.
    The ego follows :func:`aseq_marl.episode.run_episode`'s protocol: ``reset(seed)`` at the
    start, ``act(obs)`` while it is on the map, ``after_step(actions, obs, rewards, infos)`` after
    each step. The target's episode ends when it leaves (collision, cleared, time-out), and with
    the adversarial objective also when the ego leaves (nothing can change the outcome then).

    Reward (``cfg.objective``): ``"payoff"``: the step's ``info["target"]["U"]``, plus
    ``cfg.payoff_collision_reward`` on a collision; ``"adversarial"``: 0 per step and
    ``judge(...)``'s terminal reward on the last step. Finished episodes are appended to
    :attr:`episodes`.

    Parameters
    ----------
    scenarios : the suite (as :class:`envs.intersection.IntersectionEnv` takes it); its target
        behaviour is ignored (the learner drives the target)
    ego : ``ego(env) -> policy``, the fixed ego built on the inner env
    cfg : objective, speed cap and reward weights
    judge : the adversarial terminal reward (required for ``objective = "adversarial"``)
    config : the world and payoffs
    """

    metadata = {"render_modes": []}

    def __init__(self, scenarios, ego: Callable[[IntersectionEnv], Any], cfg: LearnedTargetConfig,
                 judge: Judge | None = None, config=None):
        if cfg.objective == "adversarial" and judge is None:
            raise ValueError("TargetEnv: the adversarial objective needs a judge (aseq_marl.adversary.train_target_ppo)")
        self.inner = IntersectionEnv(scenarios=scenarios, config=config)
        self.observation_space = self.inner.observation_space("target")
        self.action_space = self.inner.action_space("target")
        self.cfg, self.judge = cfg, judge
        self.ego = ego(self.inner)
        self.episodes: list[Episode] = []
        self._obs: dict = {}

    def _distance(self) -> float:
        w, v = self.inner.world, self.inner.vehicles
        (xe, ye, _), (xt, yt, _) = w.pose("ego", v["ego"].s), w.pose("target", v["target"].s)
        return math.hypot(xe - xt, ye - yt)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs, _ = self.inner.reset(seed=seed, options=options)
        if hasattr(self.ego, "reset"):
            self.ego.reset(seed)
        self._rows, self._acts, self._ret = [np.array(self._obs["target"], dtype=float)], [], 0.0
        self._dmin = self._distance()
        return self._obs["target"], {}

    def step(self, action):
        env, a = self.inner, int(action)
        acts = {"target": a}
        if "ego" in env.agents:
            acts["ego"] = int(self.ego.act(self._obs["ego"]))
        live = list(env.agents)
        obs, rewards, terms, truncs, infos = env.step(acts)
        self._obs = obs
        self._acts.append(a)
        if "ego" in live and hasattr(self.ego, "after_step"):
            self.ego.after_step(acts, obs, rewards, infos)
        if "ego" in live and "target" in live:
            self._dmin = min(self._dmin, self._distance())
        collided = bool(env.collided)
        payoff = self.cfg.objective == "payoff"
        r = float(infos["target"]["U"]) if payoff else 0.0
        gone = "target" not in env.agents or (not payoff and "ego" not in env.agents)
        avoid = None
        if gone:
            if payoff:
                r += self.cfg.payoff_collision_reward if collided else 0.0
            else:
                terminal, avoid = self.judge(env.scenario, np.array(self._rows), list(self._acts), collided, self._dmin)
                r += terminal
        else:
            self._rows.append(np.array(obs["target"], dtype=float))
        self._ret += r
        if gone:
            self.episodes.append(Episode(env.scenario.name, collided, self._dmin, self._ret, avoid, len(self._acts)))
        truncated = bool(gone and truncs.get("target", False) and not terms.get("target", False) and not collided)
        nxt = obs["target"] if "target" in obs else np.asarray(self._rows[-1], dtype=np.float32)
        return np.asarray(nxt, dtype=np.float32), r, bool(gone and not truncated), truncated, {}


def play(policy, env: TargetEnv, scenarios) -> list[Episode]:
    """Play ``policy`` (``act(obs) -> int``) as the target once on each of ``scenarios``
    (names or objects of ``env``'s suite) in ``env``; the finished episodes."""
    out = []
    for sc in scenarios:
        obs, _ = env.reset(options={"scenario": sc})
        policy.reset(None)
        done = False
        while not done:
            obs, _, term, trunc, _ = env.step(policy.act(obs))
            done = term or trunc
        out.append(env.episodes[-1])
    return out


# ----------------------------------------------------------------------------
# training
# ----------------------------------------------------------------------------

def make_actor_critic(cfg: PPOTargetConfig, env: TargetEnv, action_spec):
    """(logits net without the mask, masked ProbabilisticActor, ValueOperator) for the target."""
    import torch
    from tensordict.nn import TensorDictModule
    from torch import nn
    from torchrl.modules import ProbabilisticActor, ValueOperator

    from agents.baselines.common import make_net
    from envs import observation as O
    b = cfg.ppo.base
    space = env.observation_space
    net = make_net(b, space, env.action_space.n)
    acc = torch.as_tensor(env.inner.accelerations("target"), dtype=torch.float32)
    cap, dt = cfg.target.max_speed_mps, env.inner.config.world.dt_s

    class Masked(nn.Module):
        """The net's logits, :data:`MASKED` where the speed cap forbids (as :func:`speed_ok`)."""

        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, obs):
            ok = (acc <= 0.0) | (obs[..., O.OWN_SPEED, None] + acc * dt <= cap + 1e-9)
            return self.net(obs).masked_fill(~ok, MASKED)

    actor = ProbabilisticActor(TensorDictModule(Masked(), in_keys=["observation"], out_keys=["logits"]),
                               in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                               spec=action_spec, return_log_prob=True)
    critic = ValueOperator(make_net(b, space, 1), in_keys=["observation"])
    return net, actor, critic


@dataclass
class PPOTargetResult:
    arrays: dict
    curve: list[dict]
    seconds: float
    frames: int


def train(cfg: PPOTargetConfig, ego: Callable[[IntersectionEnv], Any], scenarios, seed: int = 0, *,
          judge: Judge | None = None, env_config=None, progress: str | None = None) -> PPOTargetResult:
    """Train a PPO target against the fixed ego ``ego(env) -> policy`` on ``scenarios`` for
    ``cfg.ppo.base.frames`` target steps (torchrl: GymWrapper(:class:`TargetEnv`), a Collector,
    GAE and ClipPPOLoss of :mod:`agents.baselines.ppo`). ``seed`` seeds torch and the scenario
    draws; one torch thread (``cfg.ppo.base.torch_threads``). Returns the greedy network's
    arrays and one curve row per finished training episode."""
    from torchrl.collectors import Collector
    from torchrl.envs import GymWrapper

    from agents.baselines.common import frames_per_batch, setup_torch
    from agents.baselines.ppo import make_buffer, make_loss, optimise
    b = cfg.ppo.base.replace(seed=int(seed))
    setup_torch(b)
    tenv = TargetEnv(scenarios, ego, cfg.target, judge, env_config)
    env = GymWrapper(tenv, categorical_action_encoding=True, device="cpu")
    env.set_seed(int(seed))
    net, actor, critic = make_actor_critic(cfg, tenv, env.action_spec_unbatched)
    advantage, loss, optim = make_loss(cfg.ppo, actor, critic)
    fpb = frames_per_batch(b, env)
    collector = Collector(env, actor, frames_per_batch=fpb, total_frames=b.frames, auto_register_policy_transforms=False)
    buffer = make_buffer(cfg.ppo, fpb)
    bar = None
    if progress is not None:
        from tqdm import tqdm
        bar = tqdm(total=b.frames, desc=progress, unit="frame", mininterval=0.5, leave=False)
    t0 = time.perf_counter()
    frames = 0
    for batch in collector:
        frames += batch.numel()
        optimise(cfg.ppo, batch, advantage, loss, optim, buffer, fpb)
        collector.update_policy_weights_()
        if bar is not None:
            bar.update(batch.numel())
            recent = tenv.episodes[-200:]
            if recent:
                bar.set_postfix(ret=f"{np.mean([e.ret for e in recent]):.3g}",
                                coll=f"{np.mean([e.collided for e in recent]):.2f}",
                                avoid=f"{np.mean([bool(e.avoidable) and e.collided for e in recent]):.2f}")
    collector.shutdown()
    if bar is not None:
        bar.close()
    curve = [{"episode": k, "scenario": e.scenario, "collided": e.collided, "avoidable": e.avoidable,
              "min_distance_m": e.min_distance_m, "return": e.ret} for k, e in enumerate(tenv.episodes)]
    arrays = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in net.state_dict().items()}
    return PPOTargetResult(arrays, curve, time.perf_counter() - t0, frames)


def untrained(cfg: PPOTargetConfig, accelerations, dt_s: float = 0.1, seed: int = 0, env_config=None) -> PPOTarget:
    """The greedy play of a freshly initialised network (torch seeded with ``seed``): the
    baseline a trained target is compared with."""
    import torch

    from agents.baselines.common import make_net
    torch.manual_seed(int(seed))
    space = IntersectionEnv(config=env_config).observation_space("target")
    net = make_net(cfg.ppo.base, space, len(accelerations))
    return PPOTarget({k: v.numpy() for k, v in net.state_dict().items()}, cfg, accelerations, dt_s)


__all__ = ["ROLE", "PPOTargetConfig", "PPOTarget", "TargetEnv", "save_ppo_target", "load_ppo_target",
           "ppo_behavior", "train", "play", "untrained"]
