"""What the four torchrl baselines share: config, the ego's single-agent env, the
conventional driving reward, networks, checkpoints and the greedy policy.

The paper's comparative table (§IV, SPEC §7) quotes DQN, PG, A3C and PPO; these
modules reproduce them with torchrl's own parts. Only the ego learns: the target
is driven by its scenario's scripted behaviour (:func:`agents.registry.make_target_policy`),
on the same randomized training suite as ASEQ (:class:`agents.aseq_agent.SuiteConfig`).

* :class:`EgoEnv` — the single-agent view of :class:`envs.intersection.IntersectionEnv`
  (ego observation -> ego action, the target played inside), a ``gymnasium.Env``;
* :func:`make_env` — the torchrl env the collectors step: ``GymWrapper(EgoEnv)``
  (``backend="gym"``, the reference) or the batched torch-native env
  (``backend="batched"``, :mod:`agents.baselines.batched_env`, a face of the batched
  world kernel ``envs/batched.py``, ``num_envs`` episodes at once);
* :class:`DrivingRewardConfig` / :func:`driving_reward` — the conventional reward;
* :func:`save_run` / :func:`load_policy` — checkpoints (``state_dict`` written
  atomically, its SHA-256 in ``baseline.json`` checked before it is loaded with
  ``weights_only=True``, never unpickled) and the greedy :class:`GreedyPolicy`.

torch and torchrl are imported inside the functions that need them, so importing
this module (for example to recognise a run directory) stays cheap.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from agents.aseq_agent import SuiteConfig  # the ASEQ training suite
from agents.curves import plateau_index
from agents.registry import make_target_policy
from aseq_marl.model.config import Config, ConfigError, EnvConfig, param
from aseq_marl.model.files import atomic_write_bytes, atomic_write_text, check_regular_file, read_json
from envs import observation as O
from envs.intersection import IntersectionEnv

ALGOS = ("dqn", "pg", "a3c", "ppo")
BACKENDS = ("gym", "batched")
"""The collection envs of :func:`make_env`."""
MARKER = "baseline.json"
"""The file that marks a baseline run directory (resolved config, algorithm, schema)."""
WEIGHTS = "policy.pt"
"""The greedy network's ``state_dict`` (observation -> one score per action)."""
STATE = "state.pt"
"""Other ``state_dict``\\ s of a run (e.g. the critic), not needed to play it."""
RUN_FILES = (MARKER, WEIGHTS, STATE, "train_summary.json")
"""The files a baseline run writes at the top of its folder (besides :data:`LOG_DIR`)."""
LOG_DIR = "log"
"""The folder of torchrl's CSV logger in a run folder."""
SCHEMA = 2
"""Layout of ``baseline.json``. 2: ``sha256`` maps each weights file to its SHA-256, checked
at load (:func:`read_weights`); 1 (before): no checksum, loaded with a warning."""
SCHEMAS = (1, 2)
"""The schemas this code reads."""


class BaselineCheckpointError(ValueError):
    """A baseline run directory or checkpoint is missing, malformed, damaged or does not fit the env."""


class UnverifiedWeightsWarning(RuntimeWarning):
    """A run written before weights carried a SHA-256 (``baseline.json`` schema 1) is loaded unchecked."""


# -- config ---------------------------------------------------------------------


@dataclass(frozen=True)
class DrivingRewardConfig(Config):
    """The conventional driving reward (highway-env style named parts), per env step of dt.

    ``r = progress + comfort + collision + timeout + cleared`` with

    * ``progress = progress_per_m * ds`` (ds: metres the ego advanced along its path),
    * ``comfort = -comfort_per_mps2 * |a_t - a_{t-1}|`` (change of acceleration, a jerk proxy),
    * ``collision = collision`` on the step of a collision (terminal),
    * ``timeout = timeout`` when the scenario's duration runs out,
    * ``cleared = cleared`` when the ego's rear leaves the intersection box.

    The parts are reported in ``info`` as ``r_progress``, ``r_comfort``,
    ``r_collision``, ``r_timeout``, ``r_cleared``.
    """

    progress_per_m: float = param(0.05, "1/m", "reward per metre of progress along the ego's path", low=0.0)
    comfort_per_mps2: float = param(0.02, "1/(m/s^2)", "penalty per m/s^2 of change of acceleration in one step", low=0.0)
    collision: float = param(-10.0, "-", "reward on a collision (terminal)", high=0.0)
    timeout: float = param(-3.0, "-", "reward when the episode times out", high=0.0)
    cleared: float = param(1.0, "-", "reward when the ego clears the intersection", low=0.0)


MAX_HIDDEN_UNITS = 4096
"""The widest hidden layer a baseline network may have (the defaults use 64)."""

MAX_NETWORK_PARAMETERS = 20_000_000
"""The most weights the hidden layers of a baseline network may hold (``hidden_units^2 x
(hidden_layers - 1)``, about): 80 MB in float32, some 400 MB with the optimiser's moments and a
target network — a little more than the default's 4,000 weights, a lot less than a machine's
memory (``hidden_units = 100000000`` would ask for 40 PB)."""


@dataclass(frozen=True)
class BaselineConfig(Config):
    """What every baseline's run shares (env, reward, networks, budget, seed)."""

    frames: int = param(100_000, "frames", "training budget: ego env steps collected", low=1, high=10**12)
    seed: int = param(0, "-", "seeds torch, the env's scenario draws and the collectors", low=0)
    reward: str = param("driving", "-", "training reward: conventional driving reward, or the ASEQ reward (eq19, shaped)",
                        choices=("driving", "aseq"))
    driving: DrivingRewardConfig = param(DrivingRewardConfig(), "-", "the conventional reward's weights")
    env: EnvConfig = param(EnvConfig(), "-", "the world and payoffs")
    suite: SuiteConfig = param(SuiteConfig(), "-", "training scenarios (ASEQ's suite)")
    hidden_units: int = param(64, "units", "width of each hidden layer (at most MAX_HIDDEN_UNITS = 4096)", low=1,
                              high=MAX_HIDDEN_UNITS)
    hidden_layers: int = param(2, "layers", "number of hidden layers", low=1, high=64)
    gamma: float = param(0.99, "-", "discount per env step", low=0.0, high=1.0)
    lr: float = param(3e-4, "-", "Adam learning rate", low=0.0, low_open=True)
    frames_per_batch: int = param(1000, "frames", "frames per collector batch", low=1, high=1_000_000)
    torch_threads: int = param(1, "threads", "torch intra-op threads (1: fastest for small MLPs on few cores)", low=1,
                               high=1024)
    log_every_s: float = param(5.0, "s", "seconds between CSV log rows", low=0.0)
    backend: str = param("gym", "-", "collection env (make_env): 'gym' GymWrapper(EgoEnv), one episode at a time; "
                         "'batched' the batched torch-native env, num_envs episodes at once", choices=BACKENDS)
    num_envs: int = param(16, "envs", "sub-envs of the batched backend (ignored by 'gym')", low=1, high=65_536)
    tom_model_file: str | None = param(None, "-", "fitted ToM network for reward='aseq' ('aseq baselines train' "
                                       "fills in the default one)")

    def check(self) -> None:
        weights = self.hidden_units ** 2 * (self.hidden_layers - 1) + self.hidden_units * 64
        if weights > MAX_NETWORK_PARAMETERS:
            raise ConfigError(f"{self._name('hidden_units')} = {self.hidden_units} with hidden_layers = "
                              f"{self.hidden_layers} gives about {weights:,} weights, more than the "
                              f"{MAX_NETWORK_PARAMETERS:,} allowed (MAX_NETWORK_PARAMETERS)")


def resolve_config(cls: type, data: dict | None = None, **base_changes) -> Config:
    """``cls`` (an algorithm's config, whose ``base`` is a :class:`BaselineConfig`) from a
    mapping, with ``base_changes`` (e.g. ``frames``, ``seed``) applied to its base."""
    cfg = cls.from_dict(data or {})
    if base_changes:
        cfg = cfg.replace(base=cfg.base.replace(**{k: v for k, v in base_changes.items() if v is not None}))
    return cfg


# -- the driving reward ------------------------------------------------------------


def driving_reward(cfg: DrivingRewardConfig, ds_m, da_mps2, collided, timed_out, cleared) -> dict:
    """The named parts of :class:`DrivingRewardConfig` and their sum ``reward``.

    One function for one step (floats and bools in, floats out: :class:`EgoEnv`) and for
    a batch of steps (arrays in, arrays out: :mod:`agents.baselines.batched_env`); both
    evaluate the same expressions in the same order, so they agree bit for bit."""
    parts = {"r_progress": cfg.progress_per_m * ds_m,
             "r_comfort": -cfg.comfort_per_mps2 * abs(da_mps2),
             "r_collision": _when(collided, cfg.collision),
             "r_timeout": _when(timed_out, cfg.timeout),
             "r_cleared": _when(cleared, cfg.cleared)}
    parts["reward"] = sum(parts.values())
    return parts


def _when(flag, value: float):
    """``value`` where ``flag`` holds, else 0.0 (``+ 0.0`` turns the ``-0.0`` of a negative
    value times False into 0.0); a float for a bool, an array for an array of them."""
    return value * flag + 0.0


class _ASEQStepReward:
    """The ASEQ reward as the ASEQ learner computes it (:meth:`agents.aseq_agent.Learner.episode`):
    eq19 from the pre-step states and the joint action, with the first-order ToM belief
    (eq18), shaped as in SPEC §5 (:meth:`ASEQReward.shaped`)."""

    def __init__(self, env: IntersectionEnv, tom_model):
        from aseq_marl.method import tom
        from aseq_marl.method.reward import ASEQReward, ASEQRewardConfig
        from aseq_marl.method.tom import ToMConfig
        from aseq_marl.model.payoffs import make_payoff
        if tom_model is None:
            raise ValueError("reward='aseq' needs a fitted ToM network: pass tom_model, or set tom_model_file "
                             "('aseq baselines train' fills in the default one)")
        if isinstance(tom_model, (str, Path)):
            tom_model = tom.ToMModel.load(tom_model)
        tcfg = ToMConfig().replace(order=1)
        self.belief = tom.make_belief(tom_model.with_config(tcfg), tcfg)
        self.reward = ASEQReward(env.world, make_payoff("standard", env.config, "ego"), env.payoffs["target"],
                                 ASEQRewardConfig(), tcfg.epsilon)
        self.env = env
        self.p = 0.0

    def reset(self, obs_ego) -> None:
        self.belief.reset()
        self.p = self.belief.update(obs_ego)

    def step(self, pre_e, pre_t, a: int, a_target: int | None, obs_ego, collided, cleared, timed_out) -> float:
        from aseq_marl.method.tom import tom_reward
        w = self.reward.cfg
        if a_target is not None:
            R = self.reward.step(pre_e, pre_t, (a, a_target), self.p).R
            self.p = self.belief.update(obs_ego)
        else:  # no opponent left: no conflict, the game term is at its maximum
            R = w.w1 * tom_reward(float(self.env.accelerations("ego")[a]), 0.0, self.reward.epsilon) + w.w2
        change = float(obs_ego[O.OWN_ACCEL]) - pre_e.a  # the applied acceleration's change (jerk_cost)
        return float(self.reward.shaped(R, collided, cleared, timed_out, change))


# -- the single-agent env ------------------------------------------------------------


class EgoEnv(gymnasium.Env):
    """The ego's single-agent view of the intersection: ego observation in, ego action out.

    The target is played inside by its scenario's scripted behaviour. Observation and
    action spaces are the ego's of :class:`envs.intersection.IntersectionEnv` (Box(20),
    Discrete(19) at the defaults). The episode ends when the ego's does (collision, cleared, time-out);
    the reward is :func:`driving_reward` (or the shaped ASEQ reward with ``reward="aseq"``),
    its parts in ``info``.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenarios=None, config: EnvConfig | None = None, reward: str = "driving",
                 driving: DrivingRewardConfig | None = None, tom_model=None):
        self.inner = IntersectionEnv(scenarios=scenarios, config=config)
        self.observation_space = self.inner.observation_space("ego")
        self.action_space = self.inner.action_space("ego")
        if reward not in ("driving", "aseq"):
            raise ValueError(f"reward must be 'driving' or 'aseq', got {reward!r}")
        self.reward_kind = reward
        self.driving = driving or DrivingRewardConfig()
        self._aseq = _ASEQStepReward(self.inner, tom_model) if reward == "aseq" else None
        self._targets: dict[str, Any] = {}
        self._obs: dict = {}

    def _target_policy(self, sc):
        if sc.name not in self._targets:
            self._targets[sc.name] = make_target_policy(sc.target.behavior, self.inner.accelerations("target"),
                                                        **sc.target.params)
        pol = self._targets[sc.name]
        pol.reset(sc.seed)
        return pol

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs, _ = self.inner.reset(seed=seed, options=options)
        self._tpol = self._target_policy(self.inner.scenario)
        if self._aseq is not None:
            self._aseq.reset(self._obs["ego"])
        return self._obs["ego"], {}

    def step(self, action):
        env = self.inner
        a = int(action)
        acts = {"ego": a}
        a_t = None
        if "target" in env.agents:
            acts["target"] = a_t = int(self._tpol.act(self._obs["target"]))
        pre_e, pre_t = env.vehicles["ego"], env.vehicles["target"]
        obs, _, terms, truncs, infos = env.step(acts)
        self._obs = obs
        info = infos["ego"]
        collided, cleared, timed_out = bool(env.collided), bool(info["cleared"]), bool(truncs["ego"])
        post = env.vehicles["ego"]
        parts = driving_reward(self.driving, post.s - pre_e.s, post.a - pre_e.a, collided, timed_out, cleared)
        if self._aseq is not None:
            parts["reward"] = self._aseq.step(pre_e, pre_t, a, a_t, obs["ego"], collided, cleared, timed_out)
        return obs["ego"], float(parts["reward"]), bool(terms["ego"]), timed_out, parts


def make_env(cfg: BaselineConfig, scenarios=None, *, backend: str | None = None):
    """The torchrl env the collectors step, by ``backend`` (default ``cfg.backend``):

    * ``"gym"``: ``GymWrapper(EgoEnv)`` with categorical actions, one episode at a time
      (the reference path);
    * ``"batched"``: :class:`agents.baselines.batched_env.BatchedEgoEnv`, ``cfg.num_envs``
      episodes at once on the batched world kernel, with the same transitions.

    ``scenarios`` defaults to ``cfg.suite``.
    """
    backend = cfg.backend if backend is None else backend
    if backend not in BACKENDS:
        raise ValueError(f"make_env: backend {backend!r} is not one of {', '.join(BACKENDS)}")
    scen = scenarios if scenarios is not None else cfg.suite.scenarios()
    if backend == "batched":
        from agents.baselines.batched_env import BatchedEgoEnv
        return BatchedEgoEnv(scen, cfg.env, cfg.reward, cfg.driving, cfg.tom_model_file, num_envs=cfg.num_envs)
    from torchrl.envs import GymWrapper
    ego = EgoEnv(scen, cfg.env, cfg.reward, cfg.driving, cfg.tom_model_file)
    return GymWrapper(ego, categorical_action_encoding=True, device="cpu")


def seed_env(env, seed: int) -> None:
    """Seed a :func:`make_env` env for run seed ``seed``: ``env.set_seed(seed * n)`` with ``n``
    its number of sub-envs (1 for the gym backend, whose seed is then ``seed`` itself), so
    that runs of different seeds draw disjoint scenario streams (the batched env's sub-env
    ``b`` draws from seed ``seed * n + b``)."""
    env.set_seed(int(seed) * max(1, env.batch_size.numel()))


def frames_per_batch(cfg: BaselineConfig, env, frames: int | None = None) -> int:
    """Frames per collector batch: ``frames`` (default ``cfg.frames_per_batch``), at most
    the budget ``cfg.frames``, rounded up to a multiple of the env's number of sub-envs
    (as the collector would round it, without its warning)."""
    n = max(1, env.batch_size.numel())
    fpb = min(cfg.frames_per_batch if frames is None else frames, cfg.frames)
    return -(-fpb // n) * n


# -- networks --------------------------------------------------------------------


def obs_scale(space: spaces.Box) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-width of the observation box: the fixed input normalisation."""
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    return ((low + high) / 2).astype(np.float32), np.maximum((high - low) / 2, 1e-6).astype(np.float32)


def make_net(cfg: BaselineConfig, space: spaces.Box, n_out: int):
    """An MLP ``observation -> n_out`` scores whose first layer maps the observation box
    onto [-1, 1] (fixed buffers, saved in the ``state_dict``)."""
    import torch
    from torch import nn
    from torchrl.modules import MLP

    class Scaled(nn.Module):
        def __init__(self):
            super().__init__()
            c, s = obs_scale(space)
            self.register_buffer("centre", torch.as_tensor(c))
            self.register_buffer("half_width", torch.as_tensor(s))
            self.mlp = MLP(in_features=space.shape[0], out_features=n_out, num_cells=[cfg.hidden_units] * cfg.hidden_layers,
                           activation_class=nn.Tanh)

        def forward(self, obs):
            return self.mlp((obs - self.centre) / self.half_width)

    return Scaled()


def setup_torch(cfg: BaselineConfig) -> None:
    import torch
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)


# -- checkpoints and the greedy policy ------------------------------------------------------


def _torch_bytes(obj) -> bytes:
    """``torch.save`` of ``obj`` into memory, for :func:`atomic_write_bytes`."""
    import io

    import torch
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def sha256_hex(data: bytes) -> str:
    """The SHA-256 of ``data``, as hex (what ``baseline.json`` records per weights file)."""
    import hashlib
    return hashlib.sha256(data).hexdigest()


def save_run(out_dir: str | Path, algo: str, cfg: Config, net, extra: dict | None = None,
             state: dict | None = None) -> Path:
    """Write ``policy.pt`` (the greedy network's ``state_dict``), ``state.pt`` (optional
    other ``state_dict``\\ s, e.g. the critic) and ``baseline.json`` (algorithm, resolved
    config, action set, schema, and ``sha256``: the SHA-256 of each weights file), each
    atomically; ``baseline.json`` last, so it only ever names weights that are in place."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {WEIGHTS: _torch_bytes(net.state_dict())}
    if state:
        files[STATE] = _torch_bytes(state)
    for name, data in files.items():
        atomic_write_bytes(out / name, data)
    meta = {"schema": SCHEMA, "algo": algo, "config": cfg.to_dict(),
            "accelerations": list(cfg.base.env.world.ego.actions.accelerations),
            "sha256": {name: sha256_hex(data) for name, data in files.items()}, **(extra or {})}
    atomic_write_text(out / MARKER, json.dumps(meta, indent=2))
    return out


def is_run_dir(path: str | Path) -> bool:
    """Whether ``path`` is a baseline run directory (it holds ``baseline.json``)."""
    return (Path(path) / MARKER).is_file()


def read_meta(run_dir: str | Path) -> dict:
    p = Path(run_dir) / MARKER
    try:  # bounded, a FIFO or device refused unread, a repeated key an error
        meta = read_json(p, what="baseline run file", error=BaselineCheckpointError)
    except FileNotFoundError:
        raise BaselineCheckpointError(f"{str(run_dir)!r} is not a baseline run directory (no {MARKER})") from None
    if not isinstance(meta, dict) or meta.get("schema") not in SCHEMAS or meta.get("algo") not in ALGOS:
        raise BaselineCheckpointError(f"{str(p)!r} has an unknown schema or algorithm "
                                      f"(schema {meta.get('schema') if isinstance(meta, dict) else None!r}; expected one of "
                                      f"{SCHEMAS}, algo in {ALGOS})")
    return meta


def read_weights(run_dir: str | Path, meta: dict, name: str = WEIGHTS) -> bytes:
    """The bytes of the weights file ``name`` of a run, checked against the SHA-256 its
    ``baseline.json`` records (``meta``: :func:`read_meta`); a mismatch (one flipped bit, a
    truncated or replaced file) is a :class:`BaselineCheckpointError` naming the file. A
    schema-1 run (written before the checksum) loads with an :class:`UnverifiedWeightsWarning`."""
    path = Path(run_dir) / name
    try:
        check_regular_file(path, "baseline weights file", BaselineCheckpointError)  # a FIFO would hang the read
        data = path.read_bytes()
    except BaselineCheckpointError:
        raise
    except FileNotFoundError:
        raise BaselineCheckpointError(f"{str(run_dir)!r} has no {name}") from None
    except IsADirectoryError:
        raise BaselineCheckpointError(f"{str(path)!r} is a folder, not a weights file") from None
    if meta.get("schema") == 1:
        import warnings
        warnings.warn(f"{str(path)!r} has no SHA-256 in its {MARKER} (written before weights were checksummed): "
                      f"loaded unverified; retrain the run ('aseq baselines train --force') to add one",
                      UnverifiedWeightsWarning, stacklevel=3)
        return data
    expected = (meta.get("sha256") or {}).get(name) if isinstance(meta.get("sha256"), dict) else None
    if not isinstance(expected, str):
        raise BaselineCheckpointError(f"{str(Path(run_dir) / MARKER)!r} records no SHA-256 of {name}: "
                                      f"the run's metadata is damaged or edited")
    if sha256_hex(data) != expected:
        raise BaselineCheckpointError(f"{str(path)!r} fails its SHA-256 check ({MARKER}): the file was damaged, "
                                      f"truncated or replaced after training")
    return data


def algo_module(algo: str):
    """The module of one algorithm (imported lazily: it imports torchrl)."""
    import importlib
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    return importlib.import_module(f"agents.baselines.{algo}")


def load_net(run_dir: str | Path):
    """The greedy network of a run directory and its resolved config."""
    import torch
    meta = read_meta(run_dir)
    mod = algo_module(meta["algo"])
    try:
        cfg = mod.Config.from_dict(meta["config"], check_inert=False)
    except (ConfigError, KeyError, TypeError) as exc:
        raise BaselineCheckpointError(f"{str(run_dir)!r}: the config in {MARKER} is invalid: {exc}") from None
    space = IntersectionEnv(config=cfg.base.env).observation_space("ego")
    net = make_net(cfg.base, space, len(cfg.base.env.world.ego.actions.accelerations))
    path = Path(run_dir) / WEIGHTS
    data = read_weights(run_dir, meta)  # checked, then loaded from these very bytes
    try:
        import io
        sd = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a corrupt or pickled file
        raise BaselineCheckpointError(f"{str(path)!r} is not a weights-only state_dict: {type(exc).__name__}: {exc}") from None
    if not isinstance(sd, dict):
        raise BaselineCheckpointError(f"{str(path)!r} holds a {type(sd).__name__}, not a state_dict")
    try:
        net.load_state_dict(sd)
    except RuntimeError as exc:
        raise BaselineCheckpointError(f"{str(path)!r} does not fit the {meta['algo']} network of its config: "
                                      f"{str(exc).splitlines()[0]}") from None
    net.eval()
    return net, cfg, meta


class GreedyPolicy:
    """Greedy play of a baseline's network: ``act(obs) -> argmax`` of its scores
    (Q-values for DQN, action logits for PG/A3C/PPO). Stateless: ``reset`` does nothing."""

    def __init__(self, net, algo: str = ""):
        self.net, self.algo = net, algo
        self.diagnostics: dict = {}

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs) -> int:
        import torch
        with torch.no_grad():
            scores = self.net(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
        return int(torch.argmax(scores).item())


def load_policy(run_dir: str | Path, env: IntersectionEnv) -> GreedyPolicy:
    """A baseline run directory -> greedy ego policy for ``env`` (``aseq eval --policy DIR``)."""
    net, cfg, meta = load_net(run_dir)
    if tuple(meta.get("accelerations", ())) != tuple(env.accelerations("ego")):
        raise BaselineCheckpointError(f"{str(run_dir)!r} was trained with actions {meta.get('accelerations')}, "
                                      f"the env has {list(env.accelerations('ego'))}")
    return GreedyPolicy(net, meta["algo"])


# -- evaluation and training plumbing --------------------------------------------------------


def greedy_return(policy, scenarios, cfg: BaselineConfig, seed: int = 0) -> dict:
    """Mean return (the training reward) and outcome rates of ``policy`` on ``scenarios``,
    each played once on :class:`EgoEnv`."""
    env = EgoEnv(scenarios, cfg.env, cfg.reward, cfg.driving, cfg.tom_model_file)
    rets, coll, clear = [], 0, 0
    for sc in env.inner.scenarios:
        obs, _ = env.reset(seed=seed, options={"scenario": sc.name})
        policy.reset(seed)
        ret, done = 0.0, False
        while not done:
            obs, r, term, trunc, info = env.step(policy.act(obs))
            ret += r
            done = term or trunc
        rets.append(ret)
        coll += bool(env.inner.collided)
        clear += bool(info["r_cleared"] != 0.0) if cfg.driving.cleared else bool(term and not env.inner.collided)
    return {"return": float(np.mean(rets)), "collision_rate": coll / len(rets), "cleared_rate": clear / len(rets)}


class RunLog:
    """Training log rows through torchrl's :class:`~torchrl.record.loggers.CSVLogger`
    (``<out>/log/<algo>/scalars/*.csv``), plus a tqdm bar over frames."""

    def __init__(self, algo: str, out_dir: str | Path | None, total_frames: int, progress: bool, every_s: float):
        self.logger = None
        if out_dir is not None:
            from torchrl.record.loggers import CSVLogger
            self.logger = CSVLogger(exp_name=algo, log_dir=str(Path(out_dir) / LOG_DIR))
        self.bar = None
        if progress:
            from tqdm import tqdm
            self.bar = tqdm(total=total_frames, desc=f"train {algo}", unit="frame", mininterval=0.5)
        self.every_s, self._last = every_s, -math.inf
        self.t0 = time.perf_counter()
        self.frames = 0
        self.episode_returns: list[float] = []
        self.episode_frames: list[int] = []
        """the frame count when each episode's return was logged (end of its batch)"""

    def add(self, returns: list[float], frames: int) -> None:
        self.episode_returns += returns
        self.episode_frames += [int(frames)] * len(returns)

    def update(self, frames: int, scalars: dict[str, float], force: bool = False) -> None:
        if self.bar is not None:
            self.bar.update(frames - self.frames)
            if scalars:
                self.bar.set_postfix({k: f"{v:.3g}" for k, v in scalars.items()}, refresh=False)
        self.frames = frames
        now = time.perf_counter()
        if self.logger is not None and (force or now - self._last >= self.every_s):
            for k, v in scalars.items():
                self.logger.log_scalar(k, float(v), step=frames)
            self._last = now

    def close(self) -> float:
        if self.bar is not None:
            self.bar.close()
        return time.perf_counter() - self.t0


def episode_returns(batch) -> list[float]:
    """Returns of the episodes that end inside a collected batch (from torchrl's
    ``RewardSum`` key ``episode_reward`` at the done steps)."""
    done = batch["next", "done"].reshape(-1)
    if not done.any():
        return []
    return batch["next", "episode_reward"].reshape(-1)[done].tolist()


def benchmark(seconds: float = 3.0, seed: int = 0, batch_sizes=(16, 64, 256), train_frames: int = 4000,
              backends=BACKENDS) -> dict:
    """Frames/s on one core.

    * collection of single steps: the raw PettingZoo env (both agents scripted -> random
      actions), ``PettingZooWrapper`` around it, :class:`EgoEnv` (target played inside) and
      ``GymWrapper(EgoEnv)`` rollouts;
    * collection through a torchrl :class:`~torchrl.collectors.Collector` driven by the
      actor network of the policy-gradient methods: the wrapped single env
      (``collector_gym_fps``) and the batched env for each B of ``batch_sizes``
      (``collector_batched_B<B>_fps`` and its ratio to the wrapped env, ``..._x_gym``),
      in the same run;
    * training frames/s of each algorithm on ``train_frames`` frames (start-up included)
      with each of ``backends`` (``train_<algo>_fps`` the gym backend,
      ``train_<algo>_batched_fps`` the batched one at its default ``num_envs``); none when
      ``train_frames`` is 0."""
    import torch
    torch.set_num_threads(1)
    cfg = BaselineConfig(seed=seed)
    scen = cfg.suite.scenarios()
    out = {}
    rng = np.random.default_rng(seed)

    def rate(step_fn):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            n += step_fn()
        return n / (time.perf_counter() - t0)

    raw = IntersectionEnv(scenarios=scen)
    raw.reset(seed=seed)

    def raw_steps():
        if not raw.agents:
            raw.reset()
        raw.step({a: int(rng.integers(10)) for a in raw.agents})
        return 1
    out["raw_pettingzoo_fps"] = rate(raw_steps)
    from torchrl.envs import PettingZooWrapper
    pz = PettingZooWrapper(env=IntersectionEnv(scenarios=scen), use_mask=True, done_on_any=False)
    pz.set_seed(seed)
    out["torchrl_pettingzoo_wrapper_fps"] = rate(lambda: pz.rollout(200, break_when_any_done=False).numel())
    ego = EgoEnv(scen, cfg.env)
    ego.reset(seed=seed)
    state = {"done": False}

    def ego_steps():
        if state["done"]:
            ego.reset()
        _, _, term, trunc, _ = ego.step(int(rng.integers(10)))
        state["done"] = term or trunc
        return 1
    out["ego_env_fps"] = rate(ego_steps)
    wrapped = make_env(cfg, scen)
    wrapped.set_seed(seed)
    out["torchrl_gym_wrapper_ego_fps"] = rate(lambda: wrapped.rollout(200, break_when_any_done=False).numel())
    out["collector_gym_fps"] = collection_rate(cfg, scen, seconds)
    for B in batch_sizes:
        fps = collection_rate(cfg.replace(backend="batched", num_envs=int(B)), scen, seconds)
        out[f"collector_batched_B{B}_fps"] = fps
        out[f"collector_batched_B{B}_x_gym"] = fps / out["collector_gym_fps"]
    for algo in ALGOS if train_frames > 0 else ():
        mod = algo_module(algo)
        for backend in backends:
            base = mod.Config().base.replace(frames=train_frames, seed=seed, backend=backend)
            c = mod.Config().replace(base=base)
            if algo == "a3c":
                c = c.replace(workers=1)  # one core
            if algo == "dqn":
                c = c.replace(init_random_frames=500)  # measure learning, not the random warm-up
            t0 = time.perf_counter()
            s = mod.train(c, out_dir=None, progress=False, scenarios=scen)
            out[f"train_{algo}{'' if backend == 'gym' else '_' + backend}_fps"] = s["frames"] / (time.perf_counter() - t0)
    return {k: round(v, 1) for k, v in out.items()}


def collection_rate(cfg: BaselineConfig, scenarios, seconds: float) -> float:
    """Frames/s of a torchrl :class:`~torchrl.collectors.Collector` stepping :func:`make_env`
    (``cfg.backend``, ``cfg.num_envs``) with the policy-gradient methods' actor (sampling),
    batches of at least 1,000 frames, after one warm-up batch."""
    from torchrl.collectors import Collector

    from agents.baselines.ppo import make_actor_critic
    env = make_env(cfg, scenarios)
    env.set_seed(cfg.seed)
    _, actor, _ = make_actor_critic(cfg, env.action_spec_unbatched)
    fpb = frames_per_batch(cfg.replace(frames_per_batch=max(1000, 4 * env.batch_size.numel()), frames=10**9), env)
    collector = Collector(env, actor, frames_per_batch=fpb, total_frames=-1, auto_register_policy_transforms=False)
    try:
        it = iter(collector)
        next(it)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            n += next(it).numel()
        return n / (time.perf_counter() - t0)
    finally:
        collector.shutdown()


def finish(algo: str, cfg: Config, net, log: RunLog, out_dir, frames: int, state: dict | None = None) -> dict:
    """Close the log; write the run (:func:`save_run`, ``train_summary.json``) when
    ``out_dir`` is given; return the summary (frames, seconds, frames/s, recent returns)."""
    seconds = log.close()
    rets = log.episode_returns
    plateau = plateau_frames(log.episode_frames, rets)
    summary = {"algo": algo, "frames": int(frames), "seconds": round(seconds, 3), "plateau_frames": plateau,
               "plateau_seconds": round(seconds * plateau / frames, 1) if plateau and frames else None,
               "frames_per_s": round(frames / seconds, 1) if seconds > 0 else None,
               "episodes": len(rets),
               "return_first_100": float(np.mean(rets[:100])) if rets else None,
               "return_last_100": float(np.mean(rets[-100:])) if rets else None}
    if log.logger is not None:
        log.update(frames, {"episode_return": summary["return_last_100"] or 0.0}, force=True)
    if out_dir is not None:
        save_run(out_dir, algo, cfg, net, extra={"summary": summary}, state=state)
        atomic_write_text(Path(out_dir) / "train_summary.json",
                          json.dumps(dict(summary, returns=rets, return_frames=log.episode_frames)))
    return summary


def plateau_frames(frames: list[int], returns: list[float], window: int = 200, fraction: float = 0.95) -> int | None:
    """Frames at which the learning curve plateaus: where the moving average of episode
    returns (``window`` episodes) first makes ``fraction`` of its total change (the rule of
    :func:`agents.curves.plateau_index`, counted in frames). None if too short or flat."""
    i = plateau_index(returns, window, fraction)
    return None if i is None else int(frames[i])


def ego_space(cfg: BaselineConfig) -> spaces.Box:
    """The ego's observation box for ``cfg.env`` (the networks' input normalisation)."""
    return IntersectionEnv(config=cfg.env).observation_space("ego")


def n_actions(cfg: BaselineConfig) -> int:
    return len(cfg.env.world.ego.actions.accelerations)


def run(algo: str, out_dir=None, *, frames: int | None = None, seed: int | None = None, config: dict | None = None,
        progress: bool = True, scenarios=None, backend: str | None = None, num_envs: int | None = None) -> dict:
    """Train one baseline (``aseq baselines train``): its module's config from ``config``
    (a mapping of its fields; unknown fields are errors), with ``frames``, ``seed``,
    ``backend`` and ``num_envs`` overriding the base's; the run is written to ``out_dir``."""
    mod = algo_module(algo)
    cfg = resolve_config(mod.Config, config, frames=frames, seed=seed, backend=backend, num_envs=num_envs)
    return mod.train(cfg, out_dir=out_dir, progress=progress, scenarios=scenarios)
