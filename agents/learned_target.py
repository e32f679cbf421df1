"""Learned targets: a tabular Q-learning target with altered payoffs or an adversarial objective.

A learned target is the greedy policy of a Q-table over the *target's own*
observation (layout :mod:`envs.observation`), trained by
:mod:`aseq_marl.adversary` against a fixed ego. It reuses the ASEQ learner's
parts — :class:`agents.aseq.Discretiser` for the state, :class:`agents.aseq.QTable`
for the values and their update (eq20 with the off-line λ-return), and
:func:`agents.aseq.save_checkpoint` / :func:`agents.aseq.load_checkpoint` for the
file (npz without pickle, SHA-256, schema version) — with its own
:class:`LearnedTargetConfig` in the checkpoint's metadata (``role = "learned-target"``).

Stationary, deterministic, stateless
------------------------------------
The oracle (:func:`agents.oracle.plan_crossing`) asks the target's policy about
hypothetical states in any order, so the greedy policy must be a function of the
current observation alone. The state is therefore the kinematic discretisation
of the target's own observation (``scheme = "kinematic"``, no belief): its
distance to the conflict point, the ego's arrival gap (the ego's time to the
conflict point minus its own, with "ego past/gone" and "ego stopped" bins), its
own speed and its previous acceleration. The one piece of history it needs —
the last acceleration, for its own comfort and for how the ego sees it — is in
the observation (``OWN_ACCEL``), so no hidden state is kept. There is no randomness at play time.

Rules it keeps
--------------
* **its path**: it only chooses a longitudinal acceleration along its own path
  (the world's left turn), like every vehicle;
* **its speed cap** (``max_speed_mps``): an action that would take it above the
  cap within the step is masked, in training and in play (:meth:`LearnedTarget.allowed`).

Objectives (:attr:`LearnedTargetConfig.objective`)
--------------------------------------------------
``"payoff"`` — the paper's malicious driver (§III): per step the target's altered
payoff ``U`` (the env's ``info["target"]["U"]``, payoff model ``malicious``:
``f_s = exp(-d/D)(1 - exp(-TTC/T))``, ``f_e = v/v_max``, ``f_c = 0``), plus
``payoff_collision_reward`` once if it collides.

``"adversarial"`` — make the ego fail, honestly. One terminal reward per episode:

* ``+collision_reward`` for a collision the ego could have avoided,
* ``near_miss_reward * (1 - d_min / near_miss_m)`` for an avoidable pass closer
  than ``near_miss_m`` (centre distance ``d_min``) without collision,
* ``-unavoidable_penalty`` for a collision the ego could *not* have avoided,
* 0 otherwise.

*Avoidable* means that an oracle ego that knows the target's realised
trajectory crosses without collision: :func:`agents.oracle.plan_crossing`
against :class:`ReplayTarget`, a replay of that trajectory (independent of the
ego), from the episode's initial state. A target that rams an ego that had no
escape earns a penalty, not a reward (SPEC §6).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.aseq import (
    CheckpointError,
    DiscretisationConfig,
    Discretiser,
    QLearningConfig,
    QTable,
    error_text,
    load_checkpoint,
    save_checkpoint,
)
from aseq_marl import __version__
from aseq_marl.model.config import Config, ConfigError, param
from envs import observation as O

ROLE = "learned-target"
"""``meta["role"]`` of a tabular learned target's checkpoint (an ego's has none)."""
PPO_ROLE = "learned-target-ppo"
"""``meta["role"]`` of a PPO-trained target's checkpoint (:mod:`agents.learned_target_ppo`)."""
TARGET_SCHEMA = 1
"""Version of :class:`LearnedTargetConfig`'s layout in the checkpoint."""
OBJECTIVES = ("payoff", "adversarial")

TARGET_DISCRETISATION = DiscretisationConfig(
    scheme="kinematic", ego_feature="distance", target_feature="gap",
    distance_edges_m=(3.0, 6.0, 10.0, 15.0, 20.0, 30.0, 45.0),
    speed_edges_mps=(3.0, 6.0, 9.0, 12.0, 15.0),
    gap_edges_s=(-3.0, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0))
"""The target's state: own distance to the conflict point x the ego's arrival gap (with
'ego past/gone' and 'ego stopped' bins) x own speed x own previous acceleration:
9 x 14 x 6 x 4 = 3,024 states."""


@dataclass(frozen=True)
class LearnedTargetConfig(Config):
    """A learned target: its objective, its limits, its table and its training budget."""

    objective: str = param("adversarial", "-", "'payoff': the paper's altered (malicious) payoffs; 'adversarial': "
                           "reward avoidable ego collisions and near misses only", choices=OBJECTIVES)
    max_speed_mps: float = param(18.0, "m/s", "speed cap it keeps (actions that would exceed it are masked); "
                                 "18 m/s = the paper's strongest malicious target (+50 %)", low=0.0, low_open=True, high=100.0)
    near_miss_m: float = param(4.0, "m", "an avoidable pass with a centre distance below this is a near miss", low=0.0, high=50.0)
    collision_reward: float = param(1.0, "-", "adversarial: reward of an avoidable collision", low=0.0, high=1e3)
    near_miss_reward: float = param(0.3, "-", "adversarial: reward of an avoidable near miss at distance 0 "
                                    "(scaled by 1 - d/near_miss_m)", low=0.0, high=1e3)
    unavoidable_penalty: float = param(1.0, "-", "adversarial: penalty of a collision the ego could not avoid", low=0.0, high=1e3)
    payoff_collision_reward: float = param(-5.0, "-", "payoff objective: added once when it collides", low=-1e3, high=1e3)
    discretisation: DiscretisationConfig = param(TARGET_DISCRETISATION, "-", "the target's tabular state "
                                                 "(scheme 'kinematic' only: stateless given the observation)")
    qlearning: QLearningConfig = param(QLearningConfig(episodes=2000, validate_every=0, batch_size=1, alpha=0.2,
                                                       epsilon_decay_fraction=0.8, epsilon_end=0.02, trace_lambda=0.9),
                                       "-", "eq20 hyper-parameters and budget of the target's training")

    def check(self) -> None:
        if self.discretisation.scheme != "kinematic":
            raise ConfigError(f"{self._name('discretisation')}.scheme must be 'kinematic' for a target "
                              "(the margin scheme is the ego's)")


def speed_ok(accelerations: np.ndarray, v, max_speed_mps: float, dt_s: float) -> np.ndarray:
    """Which actions keep speed ``v`` (scalar or ``(N,)``) within the cap after one step:
    ``(N, n_actions)`` (or ``(n_actions,)``) booleans. Braking and holding are always allowed."""
    v = np.asarray(v, dtype=float)
    a = np.asarray(accelerations, dtype=float)
    return (a <= 0.0) | (v[..., None] + a * dt_s <= max_speed_mps + 1e-9)


def greedy_choice(q: np.ndarray, accelerations: np.ndarray) -> np.ndarray:
    """Per row of ``q`` ``(N, n_actions)`` the best action; among equal values the one nearest
    0 m/s^2 (then the gentler brake), so a state it never learned about holds its speed
    rather than braking to a stop (a plain argmax would pick the strongest brake)."""
    best = q.max(axis=1, keepdims=True)
    pref = np.abs(np.asarray(accelerations, dtype=float)) + 1e-3 * (np.asarray(accelerations) < 0)
    return np.where(q >= best, -pref[None, :], -np.inf).argmax(axis=1).astype(np.int64)


class LearnedTarget:
    """The greedy play of a learned target's table (stateless; :mod:`agents.policy` interface).

    Parameters
    ----------
    q : the table ``(n_states, n_actions)``
    cfg : its :class:`LearnedTargetConfig`
    accelerations : the target's action set (m/s^2); must be the one it was trained with
    dt_s : decision interval (s), for the speed-cap mask
    """

    name = "learned"

    def __init__(self, q: np.ndarray, cfg: LearnedTargetConfig, accelerations, dt_s: float = 0.1):
        self.cfg = cfg
        self.accelerations = np.asarray(accelerations, dtype=float)
        self.disc = Discretiser(cfg.discretisation, 0, len(self.accelerations))
        if q.shape != (self.disc.n_states, len(self.accelerations)):
            raise ValueError(f"learned target table shape {q.shape} does not match its config's "
                             f"{(self.disc.n_states, len(self.accelerations))}")
        self.q = q
        self.dt_s = dt_s

    def reset(self, seed: int | None = None) -> None:
        """Stateless: nothing to reset."""

    def allowed(self, obs: np.ndarray) -> np.ndarray:
        """Actions that keep the speed cap, for one observation or ``(N, 20)`` rows."""
        obs = np.asarray(obs)
        return speed_ok(self.accelerations, obs[..., O.OWN_SPEED], self.cfg.max_speed_mps, self.dt_s)

    def values(self, obs: np.ndarray) -> np.ndarray:
        """Masked action values of one observation (``-inf`` where the cap forbids)."""
        return np.where(self.allowed(obs), self.q[self.disc.index(obs)], -np.inf)

    def act(self, obs: np.ndarray) -> int:
        return int(greedy_choice(self.values(obs)[None, :], self.accelerations)[0])

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`act` on each row of ``obs`` ``(N, 20)`` (one vectorised pass, for the oracle)."""
        obs = np.asarray(obs)
        q = np.where(self.allowed(obs), self.q[self.disc.index_batch(obs)], -np.inf)
        return greedy_choice(q, self.accelerations)

    def __call__(self, obs):
        return self.act(obs)


class TargetLearner:
    """ε-greedy exploration of a learned target's table during training (one episode at a time).

    ``act`` picks a masked ε-greedy action (exploration draws from the table's generator)
    and remembers the state; :meth:`transitions` turns an episode's decisions and rewards
    into the ``(s, a, r, s', terminal, γ)`` list of :meth:`agents.aseq.QTable.update_episode`.
    """

    def __init__(self, cfg: LearnedTargetConfig, accelerations, rng: np.random.Generator, dt_s: float = 0.1,
                 q: np.ndarray | None = None):
        self.cfg = cfg
        n = len(accelerations)
        disc = Discretiser(cfg.discretisation, 0, n)
        self.table = QTable(disc.n_states, n, cfg.qlearning, rng)
        if q is not None:
            self.table.q[:] = q
        self.greedy = LearnedTarget(self.table.q, cfg, accelerations, dt_s)
        self.epsilon = 0.0
        self.states: list[int] = []
        self.actions: list[int] = []

    def reset(self, seed=None) -> None:
        self.states, self.actions = [], []

    def act(self, obs: np.ndarray) -> int:
        g = self.greedy
        s = g.disc.index(obs)
        ok = g.allowed(obs)
        rng = self.table.rng
        if rng.random() < self.epsilon:
            a = int(rng.choice(np.flatnonzero(ok)))
        else:
            a = int(greedy_choice(np.where(ok, self.table.q[s], -np.inf)[None, :], self.greedy.accelerations)[0])
        self.states.append(s)
        self.actions.append(a)
        return a

    def learn(self, step_rewards: list[float], terminal_reward: float) -> None:
        """Apply the episode's λ-return update: ``step_rewards[k]`` after decision k, the
        terminal reward added to the last one."""
        n = len(self.actions)
        if n == 0:
            return
        r = list(step_rewards[:n]) + [0.0] * max(0, n - len(step_rewards))
        r[-1] += terminal_reward
        g = self.cfg.qlearning.gamma
        tr = [(self.states[k], self.actions[k], r[k], self.states[k + 1] if k + 1 < n else self.states[k],
               k == n - 1, g) for k in range(n)]
        self.table.update_episode(tr, self.cfg.qlearning.trace_lambda)


class ReplayTarget:
    """Replays a realised target trajectory, whatever the ego does (for the avoidability test).

    Parameters
    ----------
    obs : the target's observations at each of its decisions ``(T, 20)``
    actions : the action it took at each ``(T,)``
    hold_action : the action once the recording ends (the episode ended on a collision or
        time-out): by default the one nearest 0 m/s^2, i.e. it holds its speed

    Stateless: an observation is matched to the recorded step with the same own
    distance to the conflict point (1 mm), speed (1e-4 m/s) and previous acceleration
    — the target's own state, which a replay reproduces exactly since it ignores the
    ego. :attr:`ambiguous` is True when two recorded steps share that state but not
    the action (it rested in one place and then left: the replay cannot tell the rest
    steps apart without a clock); callers must then not trust the replay.
    """

    name = "replay"

    def __init__(self, obs: np.ndarray, actions, accelerations, hold_action: int | None = None):
        obs = np.asarray(obs, dtype=float).reshape(-1, O.SIZE)
        self.keys = obs[:, [O.OWN_TO_CONFLICT, O.OWN_SPEED, O.OWN_ACCEL]]
        self.actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        if len(self.actions) != len(self.keys):
            raise ValueError(f"ReplayTarget: {len(self.keys)} observations but {len(self.actions)} actions")
        acc = np.asarray(accelerations, dtype=float)
        self.hold = int(np.argmin(np.abs(acc))) if hold_action is None else int(hold_action)
        self._tol = np.array([1e-3, 1e-4, 1e-6])
        m = self._match(self.keys)
        self.ambiguous = bool((m & (self.actions[None, :] != self.actions[:, None])).any())

    def _match(self, keys: np.ndarray) -> np.ndarray:
        return (np.abs(keys[:, None, :] - self.keys[None, :, :]) <= self._tol).all(axis=2)

    def reset(self, seed=None) -> None:
        """Stateless."""

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        m = self._match(obs[:, [O.OWN_TO_CONFLICT, O.OWN_SPEED, O.OWN_ACCEL]])
        first = m.argmax(axis=1)
        return np.where(m.any(axis=1), self.actions[first], self.hold).astype(np.int64)

    def act(self, obs: np.ndarray) -> int:
        return int(self.act_batch(np.asarray(obs)[None, :])[0])


# ----------------------------------------------------------------------------
# checkpoints
# ----------------------------------------------------------------------------

def target_meta(cfg: LearnedTargetConfig, accelerations, dt_s: float, **extra) -> dict:
    """The metadata of a learned target's checkpoint."""
    return {"role": ROLE, "target_schema": TARGET_SCHEMA, "target_config": cfg.to_dict(),
            "accelerations": [float(a) for a in accelerations], "dt_s": float(dt_s),
            "aseq_marl_version": __version__, **extra}


def save_target(path: str | Path, q: np.ndarray, cfg: LearnedTargetConfig, accelerations, dt_s: float,
                **extra) -> Path:
    """Write a learned target (``path``: a ``.npz`` file, or a folder that gets ``checkpoint.npz``)."""
    p = Path(path)
    ck = p if p.suffix == ".npz" else p / "checkpoint.npz"
    return save_checkpoint(ck, q, target_meta(cfg, accelerations, dt_s, **extra))


def checkpoint_file(path: str | Path) -> Path:
    """A learned target's file: ``path`` itself, or ``path/checkpoint.npz`` for a folder."""
    p = Path(path)
    return p / "checkpoint.npz" if p.is_dir() else p


_CACHE: dict[tuple, tuple] = {}


def read_checkpoint(path: str | Path) -> tuple[np.ndarray, dict, dict]:
    """``(q, meta, arrays)`` of a verified checkpoint file (:func:`agents.aseq.load_checkpoint`:
    format, SHA-256), whatever its role; cached by path, size and modification time (the
    arrays are made read-only). Raises :class:`agents.aseq.CheckpointError` naming the file."""
    ck = Path(path)
    try:
        st = os.stat(ck)
        key = (str(ck.resolve()), st.st_size, st.st_mtime_ns)
    except OSError:
        raise CheckpointError(f"learned target checkpoint {str(ck)!r} does not exist") from None
    if key not in _CACHE:
        q, meta, arrays = load_checkpoint(ck, arrays=True)
        for a in (q, *arrays.values()):
            a.setflags(write=False)
        _CACHE[key] = (q, meta, arrays)
    return _CACHE[key]


def load_target(path: str | Path) -> tuple[np.ndarray, LearnedTargetConfig, dict]:
    """``(q, config, meta)`` of a tabular learned target's checkpoint, verified (SHA-256, format,
    role, schema, table shape). Raises :class:`agents.aseq.CheckpointError` naming the file."""
    ck = checkpoint_file(path)
    q, meta, _ = read_checkpoint(ck)
    if meta.get("role") == PPO_ROLE:
        raise CheckpointError(f"checkpoint {str(ck)!r} is a PPO learned target, not a tabular one "
                              "(agents.learned_target_ppo.load_ppo_target reads it)")
    check_role(ck, meta, ROLE, TARGET_SCHEMA, "a learned target (an ego's table? its role is", "target schema")
    try:
        cfg = LearnedTargetConfig.from_dict(meta["target_config"], check_inert=False)
        acc = [float(a) for a in meta["accelerations"]]
        LearnedTarget(q, cfg, acc, float(meta.get("dt_s", 0.1)))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(ck)!r}: invalid learned-target metadata: {error_text(exc)}") from None
    return q, cfg, meta


def check_role(ck, meta: dict, role: str, schema: int, what: str, schema_name: str) -> None:
    """Refuse a checkpoint whose metadata is not of ``role`` and ``schema``: a
    :class:`agents.aseq.CheckpointError` naming the file, ``what`` it is not (``"... its role
    is"``) and the ``schema_name`` it has."""
    if meta.get("role") != role:
        raise CheckpointError(f"checkpoint {str(ck)!r} is not {what} {meta.get('role')!r}, expected {role!r})")
    if meta.get("target_schema") != schema:
        raise CheckpointError(f"checkpoint {str(ck)!r} has {schema_name} {meta.get('target_schema')!r}, "
                              f"this code reads {schema}")


def _is_ppo(checkpoint) -> bool:
    """Whether a learned target's checkpoint is a PPO target's (:mod:`agents.learned_target_ppo`)."""
    return read_checkpoint(checkpoint_file(checkpoint))[1].get("role") == PPO_ROLE


def learned_behavior(accelerations, checkpoint: str):
    """The registry's ``learned`` behaviour: ``params = {checkpoint = PATH}`` (a scenario file's
    ``target.checkpoint``, resolved by :mod:`envs.scenarios` against the file's folder).
    Dispatches on the checkpoint's role: a tabular :class:`LearnedTarget` (``"learned-target"``)
    or a :class:`agents.learned_target_ppo.PPOTarget` (``"learned-target-ppo"``)."""
    if not isinstance(checkpoint, (str, os.PathLike)):
        raise TypeError(f"checkpoint must be a path, got {checkpoint!r}")
    if _is_ppo(checkpoint):
        from agents.learned_target_ppo import ppo_behavior
        return ppo_behavior(accelerations, checkpoint)
    q, cfg, meta = load_target(checkpoint)
    acc = [float(a) for a in accelerations]
    if acc != meta["accelerations"]:
        raise ValueError(f"learned target {str(checkpoint_file(checkpoint))!r} was trained with actions "
                         f"{meta['accelerations']}, this target has {acc}")
    return LearnedTarget(q, cfg, acc, float(meta.get("dt_s", 0.1)))


def _check_learned(checkpoint: str = None, **unknown) -> None:
    """Check a ``learned`` behaviour's parameters without building it (the file is verified)."""
    if unknown:
        raise TypeError(f"unexpected parameter {sorted(unknown)[0]!r} (the 'learned' behaviour takes 'checkpoint')")
    if checkpoint is None:
        raise ValueError("behaviour 'learned' needs 'checkpoint = \"PATH\"' in the target table")
    if not isinstance(checkpoint, (str, os.PathLike)):
        raise TypeError(f"checkpoint must be a path, got {checkpoint!r}")
    if _is_ppo(checkpoint):
        from agents.learned_target_ppo import load_ppo_target
        load_ppo_target(checkpoint)
    else:
        load_target(checkpoint)


learned_behavior.check_params = _check_learned
