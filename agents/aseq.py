"""The ASEQ agent: tabular Q-learning (paper eq20, Algorithm 1) on the ASEQ reward.

The ablations of the paper are configurations of this one agent
(:attr:`AgentConfig.ablation`):

====  ===========================================  =================  =========
case  reward                                       safety weight      ToM order
====  ===========================================  =================  =========
A     game reward only                             fixed 0.4/0.3/0.3  0
B     + adaptive weights                           W_s(TTC) (eq13)    0
C     + first-order ToM (full ASEQ)                W_s(TTC)           1
====  ===========================================  =================  =========

With ToM order 0 the belief is constant 0, so R_ToM = sigmoid(0) = 0.5 is a
constant and the ranking of actions comes from R_Game alone; the reward
shaping of :mod:`aseq_marl.method.reward` is the same for all three.

State discretisation (:class:`DiscretisationConfig`, all edges configurable)
----------------------------------------------------------------------------
The joint state S_t = (s_target, s_ego) (eq3) is reduced in one of two ways.

``scheme = "margins"`` bins the two time margins of :mod:`agents.margins` —
how much room *going first* (full throttle, out of the conflict window
before the target enters it) and *yielding* (braking hard, entering only
after it has left; while the ego can still stop short: how long it may hold
its speed before it must brake) still have — plus the ego's speed, its
previous acceleration and the belief. A "nothing in the way" bin (target
gone, or stopped short of the conflict) and a "target stopped" bin keep a
waiting target apart from a far one. The margins are where the decision
is made, so this puts the bin edges where the outcome changes:
10 (yield/slack) x 11 (go) x 7 (speed) x 19 (previous acceleration) x 2 (belief)
= 29,260 states for case C at the defaults (:func:`state_shape`).
The margins assume the target holds its observed acceleration
(``target_motion = "accel"``, default) or its speed (``"speed"``, the choice
before issue 11's aggressive targets: docs/model.md, "Comfort").

``scheme = "kinematic"`` bins

* the ego's distance to the conflict point (``distance_edges_m``; one extra
  bin once it is past) — or its time to it (``ego_feature = "time"``), which
  aliases a stopped ego far away with one stopped at the line,
* the target's time to the conflict point (``time_edges_s``), or the arrival
  gap at current speeds (``target_feature = "gap"``, ``gap_edges_s``); extra
  bins for "past or gone" and for "stopped before the conflict point", so a
  waiting target is not aliased with a far one — SPEC §5,
* the ego's speed (``speed_edges_mps``),
* the ego's previous acceleration (``accel_edges_mps2``; the comfort term
  depends on it),
* the belief P(malicious) (``belief_edges``; only when the ToM order >= 1).
"""

from __future__ import annotations

import bisect
import hashlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.margins import MarginGeometry, Margins, margins
from aseq_marl.model.config import Config, ConfigError, param
from aseq_marl.model.files import atomic_write_bytes, check_regular_file, loads_json
from envs import observation as O

CHECKPOINT_FORMAT = "aseq-qtable"
CHECKPOINT_VERSION = 2
"""2: a SHA-256 checksum in the metadata and optional further arrays (run state)"""
ABLATIONS = ("A", "B", "C")


EDGE_FIELDS = ("time_edges_s", "gap_edges_s", "distance_edges_m", "speed_edges_mps", "accel_edges_mps2", "belief_edges",
               "go_edges_s", "yield_edges_s", "slack_edges_s")
"""The bin-edge fields of :class:`DiscretisationConfig` (each needs at least one edge)."""

MAX_STATES = 1_000_000
"""The most states a :class:`DiscretisationConfig` may give (belief bins included): with the 19
ego actions the table, its visit counts and the selected copy take about 460 MB (the default
margin state of case C has 29,260)."""


@dataclass(frozen=True)
class DiscretisationConfig(Config):
    """Bin edges of the tabular state (see the module docstring)."""

    time_edges_s: tuple[float, ...] = param((0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 7.0), "s", "edges of the target's time-to-conflict bins (and the ego's, with ego_feature='time')", low=0.0)
    ego_feature: str = param("time", "-", "how the ego's progress is binned: 'distance' to the conflict point (well defined when stopped) or 'time' to it", choices=("distance", "time"))
    target_feature: str = param("time", "-", "how the target is binned: its 'time' to the conflict point, or the arrival 'gap' (target's minus ego's time to it, at current speeds)", choices=("time", "gap"))
    gap_edges_s: tuple[float, ...] = param((-3.0, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0), "s", "edges of the arrival-gap bins (target_feature='gap')")
    distance_edges_m: tuple[float, ...] = param((2.0, 5.0, 8.0, 12.0, 16.0, 20.0, 25.0, 30.0, 40.0, 50.0), "m", "edges of the ego distance-to-conflict bins (ego_feature='distance')", low=0.0)
    speed_edges_mps: tuple[float, ...] = param((1.0, 3.0, 5.0, 7.0, 9.0, 11.0), "m/s", "edges of the ego speed bins", low=0.0)
    accel_edges_mps2: tuple[float, ...] = param(tuple(-5.75 + 0.5 * i for i in range(18)), "m/s^2", "edges of the previous-acceleration bins (one bin per action of the default 0.5 m/s^2 ego grid, edges half-way between actions: with a jerk-limited actuator the current acceleration decides what can be reached)")
    belief_edges: tuple[float, ...] = param((0.5,), "-", "edges of the P(malicious) bins (ToM order >= 1)", low=0.0, high=1.0)
    target_motion: str = param("accel", "-", "what the margins assume the target keeps (scheme='margins'): 'speed' "
                               "(its speed) or 'accel' (its observed acceleration, speed capped)",
                               choices=("speed", "accel"))
    stopped_speed_mps: float = param(1.0, "m/s", "a target slower than this before the conflict point is 'stopped'", low=0.0)
    scheme: str = param("margins", "-", "'kinematic': ego progress x target time-to-conflict (above); 'margins': the go and yield time margins of agents.margins", choices=("kinematic", "margins"))
    go_edges_s: tuple[float, ...] = param((-1.5, -0.75, -0.25, 0.0, 0.25, 0.5, 1.0, 2.0), "s", "edges of the go-margin bins (scheme='margins')")
    yield_edges_s: tuple[float, ...] = param((-0.5, 0.0, 0.5, 1.0), "s", "edges of the yield-margin bins once the ego cannot stop short (scheme='margins')")
    slack_edges_s: tuple[float, ...] = param((0.3, 0.7, 1.5, 3.0), "s", "edges of the braking-slack bins while it can still stop (scheme='margins')", low=0.0)

    def check(self) -> None:
        for name in EDGE_FIELDS:
            e = getattr(self, name)
            if not e:
                raise ConfigError(f"{self._name(name)} must have at least one edge, got []")
            if list(e) != sorted(e) or len(set(e)) != len(e):
                raise ConfigError(f"{self._name(name)} must be strictly increasing, got {list(e)}")
        n = math.prod(state_shape(self, 1, 1))
        if n > MAX_STATES:
            used = ", ".join(f"{f} ({len(getattr(self, f))} edges)" for f in EDGE_FIELDS if f not in self.inert_fields())
            raise ConfigError(f"DiscretisationConfig gives {n:,} states (with a belief), more than the {MAX_STATES:,} "
                              f"allowed; use fewer edges in {used}")

    def inert_fields(self) -> dict[str, str]:
        """The fields the chosen ``scheme`` (and, for ``'kinematic'``, ``ego_feature`` and
        ``target_feature``) does not read: the margin scheme bins margins, not times,
        distances or gaps; the kinematic one no margins. (``target_motion`` and
        ``stopped_speed_mps`` count in both: the shield reads them too.)"""
        if self.scheme == "margins":
            why = "with scheme = 'margins' (it bins the go and yield margins; the field is the kinematic scheme's)"
            return dict.fromkeys(("time_edges_s", "gap_edges_s", "distance_edges_m", "ego_feature", "target_feature"), why)
        why = "with scheme = 'kinematic' (the field is the margin scheme's)"
        out = dict.fromkeys(("go_edges_s", "yield_edges_s", "slack_edges_s"), why)
        if self.ego_feature == "time":
            out["distance_edges_m"] = "with ego_feature = 'time' (the ego is binned by time_edges_s)"
        if self.target_feature == "time":
            out["gap_edges_s"] = "with target_feature = 'time' (the target is binned by time_edges_s)"
        if self.ego_feature == "distance" and self.target_feature == "gap":
            out["time_edges_s"] = ("with ego_feature = 'distance' and target_feature = 'gap' (neither is binned "
                                   "by time)")
        return out


@dataclass(frozen=True)
class QLearningConfig(Config):
    """Q-learning hyper-parameters (eq20) and the exploration schedule."""

    alpha: float = param(0.1, "-", "learning rate α (eq20)", low=0.0, low_open=True, high=1.0)
    gamma: float = param(0.99, "-", "discount factor γ (eq20)", low=0.0, high=1.0)
    epsilon_start: float = param(1.0, "-", "initial exploration rate of ε-greedy", low=0.0, high=1.0)
    epsilon_end: float = param(0.02, "-", "final exploration rate", low=0.0, high=1.0)
    epsilon_decay_fraction: float = param(0.7, "-", "fraction of the episodes over which ε decays linearly", low=0.0, low_open=True, high=1.0)
    episodes: int = param(12000, "episodes", "training budget", low=1, high=100_000_000)
    init_q: float = param(0.0, "-", "initial Q value (Algorithm 1: zeros)", low=-1e6, high=1e6)
    alpha_schedule: str = param("visits", "-", "'constant' uses alpha; 'visits' uses max(alpha_min, n(s,a)^-alpha_power), a Robbins–Monro step that averages noisy returns", choices=("constant", "visits"))
    alpha_min: float = param(0.01, "-", "floor of the visit-count learning rate", low=0.0, high=1.0)
    alpha_power: float = param(0.7, "-", "exponent ω of the visit-count learning rate n^-ω", low=0.5, high=1.0)
    validate_every: int = param(500, "episodes", "evaluate the greedy table on a validation suite this often and keep the best (0: keep the last)", low=0)
    validation_collision_weight: float = param(5.0, "time-outs", "in model selection a collision counts as this many time-outs", low=0.0)
    validation_scenarios: int = param(200, "scenarios", "size of the validation suite: drawn from the random suite's distribution, or with suite.file a sample of the file's scenarios (all of them when it holds fewer); seeded apart from training and evaluation (aseq_marl.training.validation_suite)", low=1, high=10_000)
    trace_lambda: float = param(0.95, "-", "λ of an off-line λ-return update at the end of each episode (0: the paper's online one-step update, eq20)", low=0.0, high=1.0)
    batch_size: int = param(64, "episodes", "episodes run in lockstep on the shared table (agents.batched; 1 = Algorithm 1 one episode at a time, exactly); each episode's update lands when it ends. Training uses at most 1 % of the budget (training_batch_size)", low=1, high=4096)
    interrupt: bool = param(False, "-", "a held decision closes early when going first got worse (the go-margin bin fell, or a vehicle came into the way) or the belief bin changed (scheme='margins'): an interruptible SMDP option, so a decision held for decision_steps still reacts within a step")
    command_jerk_mps3: float | None = param(5.0, "m/s^3", "a jerk-limited planner between the table and the actuator: the commanded acceleration moves towards the table's decision by at most command_jerk_mps3 * dt per step (the decision is still what is held, learned and credited); the shield's brake bypasses it; it moves at least one action step per step whatever command_jerk_mps3 * dt is; null: the decision is commanded at once, the behaviour before this field (docs/model.md, 'A jerk-limited planner')", low=0.0, low_open=True, high=1000.0)
    decision_steps: int = param(3, "steps", "env steps each decision is held for (1 = decide every dt, the paper); k > 1 makes an SMDP transition (default 3: 0.3 s, docs/model.md 'Comfort')", low=1, high=50)

    def inert_fields(self) -> dict[str, str]:
        """The step-size fields the chosen ``alpha_schedule`` does not read, and the
        validation fields when there is no validation (``validate_every = 0``)."""
        out = {}
        if self.alpha_schedule == "visits":
            out["alpha"] = "with alpha_schedule = 'visits' (the step is max(alpha_min, n^-alpha_power))"
        else:
            out.update(dict.fromkeys(("alpha_min", "alpha_power"), "with alpha_schedule = 'constant' (the step is alpha)"))
        if self.validate_every == 0:
            out.update(dict.fromkeys(("validation_scenarios", "validation_collision_weight"),
                                     "with validate_every = 0 (no validation: the last table is kept)"))
        return out

    @property
    def training_batch_size(self) -> int:
        """The lockstep batch training uses: ``batch_size``, but never more than 1 % of the
        budget in flight (``episodes // 100``, at least 1), so a short run is not dominated by
        the lag of its first batch (150 episodes run one at a time; 12,000 with B = 64)."""
        return max(1, min(self.batch_size, self.episodes // 100))


def state_shape(d: DiscretisationConfig, tom_order: int, n_actions: int) -> tuple[int, ...]:
    """Shape of the Q-table: (ego progress, target, ego speed, prev accel, belief, action)
    — with ``scheme='margins'`` (yield/slack, go margin, ...)."""
    if d.scheme == "margins":
        ny = len(d.yield_edges_s) + 1 + len(d.slack_edges_s) + 1
        return (ny, len(d.go_edges_s) + 3, len(d.speed_edges_mps) + 1, len(d.accel_edges_mps2) + 1,
                len(d.belief_edges) + 1 if tom_order >= 1 else 1, n_actions)
    nt = (len(d.gap_edges_s) if d.target_feature == "gap" else len(d.time_edges_s)) + 1
    ne = (len(d.distance_edges_m) if d.ego_feature == "distance" else len(d.time_edges_s)) + 1
    return (ne + 1, nt + 2, len(d.speed_edges_mps) + 1, len(d.accel_edges_mps2) + 1,
            len(d.belief_edges) + 1 if tom_order >= 1 else 1, n_actions)


class Discretiser:
    """Maps an ego observation (and belief) to a flat state index."""

    def __init__(self, cfg: DiscretisationConfig, tom_order: int, n_actions: int, geometry: MarginGeometry | None = None):
        if cfg.scheme == "margins" and geometry is None:
            raise ValueError("DiscretisationConfig.scheme = 'margins' needs the world's MarginGeometry")
        self.geometry = geometry
        self.cfg = cfg
        self.use_belief = tom_order >= 1
        self.shape = state_shape(cfg, tom_order, n_actions)[:-1]
        self._mult = np.cumprod((1,) + self.shape[::-1])[:-1][::-1].tolist()
        self.n_states = int(np.prod(self.shape))
        self._nt = self.shape[1] - 2
        self._by_gap = cfg.target_feature == "gap"
        self._by_distance = cfg.ego_feature == "distance"
        self._ne = self.shape[0] - 1

    def _time_bin(self, t: float) -> int:
        return bisect.bisect_right(self.cfg.time_edges_s, t)

    def margins(self, obs) -> Margins:
        """The margins ``scheme='margins'`` bins on this ego observation (any sequence of its
        20 entries)."""
        c = self.cfg
        return margins(obs, self.geometry, c.stopped_speed_mps, c.target_motion == "accel")

    def _margin_bins(self, obs, m: Margins | None = None) -> tuple[int, int]:
        c = self.cfg
        m = self.margins(obs) if m is None else m
        n_go = len(c.go_edges_s) + 1
        if m.go_s == math.inf:  # nothing in the way (for now): the yield side does not matter
            stopped = obs[O.OTHER_PRESENT] >= 0.5 and obs[O.OTHER_SPEED] < c.stopped_speed_mps
            return 0, n_go + (1 if stopped else 0)
        go = bisect.bisect_right(c.go_edges_s, m.go_s)
        if m.can_stop:
            return len(c.yield_edges_s) + 1 + bisect.bisect_right(c.slack_edges_s, m.slack_s), go
        return bisect.bisect_right(c.yield_edges_s, m.yield_s), go

    def _kinematic_bins(self, obs) -> tuple[int, int]:
        c = self.cfg
        if self._by_distance:
            d_e = float(obs[O.OWN_TO_CONFLICT])
            ego_t = self._ne if d_e < 0 else bisect.bisect_right(c.distance_edges_m, d_e)
        else:
            t_e = float(obs[O.OWN_TIME_TO_CONFLICT])
            ego_t = self._ne if t_e < 0 else self._time_bin(t_e)
        if obs[O.OTHER_PRESENT] < 0.5 or obs[O.OTHER_TIME_TO_CONFLICT] < 0:
            tgt_t = self._nt
        elif obs[O.OTHER_SPEED] < c.stopped_speed_mps:
            tgt_t = self._nt + 1
        else:
            t_t = float(obs[O.OTHER_TIME_TO_CONFLICT])
            if self._by_gap:
                t_e = float(obs[O.OWN_TIME_TO_CONFLICT])
                tgt_t = bisect.bisect_right(c.gap_edges_s, t_t - (t_e if t_e >= 0 else 0.0))
            else:
                tgt_t = self._time_bin(t_t)
        return ego_t, tgt_t

    def interrupts(self, s_decision: int, s_now: int) -> bool:
        """Whether a decision taken in state ``s_decision`` should close early in ``s_now``
        (:attr:`QLearningConfig.interrupt`): the go-margin bin fell, something came into the
        way (a regular go bin after "nothing in the way" or "target stopped"), or the belief
        bin changed. Only for ``scheme='margins'``."""
        if self.cfg.scheme != "margins" or s_decision == s_now:
            return False
        m, n_go = self._mult, len(self.cfg.go_edges_s) + 1
        g0, g1 = (s_decision // m[1]) % self.shape[1], (s_now // m[1]) % self.shape[1]
        if (g0 < n_go and g1 < g0) or (g0 >= n_go > g1):
            return True
        return self.use_belief and (s_decision // m[4]) % self.shape[4] != (s_now // m[4]) % self.shape[4]

    def index_batch(self, obs: np.ndarray, belief=0.0) -> np.ndarray:
        """:meth:`index` of each row of ``obs`` (``(N, 20)``), vectorised for ``scheme='kinematic'``
        (bisect_right is ``searchsorted(side='right')``); the margin scheme loops over :meth:`index`."""
        obs = np.asarray(obs)
        belief = np.broadcast_to(np.asarray(belief, dtype=float), (len(obs),))
        c = self.cfg
        if c.scheme == "margins":
            return np.fromiter((self.index(o, float(b)) for o, b in zip(obs, belief)), dtype=np.int64, count=len(obs))
        right = lambda edges, x: np.searchsorted(np.asarray(edges, dtype=float), x, side="right")  # noqa: E731
        f = lambda k: obs[:, k].astype(float)  # noqa: E731
        if self._by_distance:
            d_e = f(O.OWN_TO_CONFLICT)
            ego_t = np.where(d_e < 0, self._ne, right(c.distance_edges_m, d_e))
        else:
            t_e = f(O.OWN_TIME_TO_CONFLICT)
            ego_t = np.where(t_e < 0, self._ne, right(c.time_edges_s, t_e))
        t_t = f(O.OTHER_TIME_TO_CONFLICT)
        if self._by_gap:
            t_e = f(O.OWN_TIME_TO_CONFLICT)
            moving = right(c.gap_edges_s, t_t - np.where(t_e >= 0, t_e, 0.0))
        else:
            moving = right(c.time_edges_s, t_t)
        tgt_t = np.where((f(O.OTHER_PRESENT) < 0.5) | (t_t < 0), self._nt,
                         np.where(f(O.OTHER_SPEED) < c.stopped_speed_mps, self._nt + 1, moving))
        v = right(c.speed_edges_mps, f(O.OWN_SPEED))
        a = right(c.accel_edges_mps2, f(O.OWN_ACCEL))
        b = right(c.belief_edges, belief) if self.use_belief else 0
        m = self._mult
        return (ego_t * m[0] + tgt_t * m[1] + v * m[2] + a * m[3] + b * m[4]).astype(np.int64)

    def index(self, obs: np.ndarray, belief: float = 0.0, m: Margins | None = None) -> int:
        """Flat state index of one ego observation (layout :mod:`envs.observation`); ``m``:
        its :meth:`margins` when the caller has them already (``scheme='margins'``)."""
        c = self.cfg
        ego_t, tgt_t = self._margin_bins(obs, m) if c.scheme == "margins" else self._kinematic_bins(obs)
        v = bisect.bisect_right(c.speed_edges_mps, float(obs[O.OWN_SPEED]))
        a = bisect.bisect_right(c.accel_edges_mps2, float(obs[O.OWN_ACCEL]))
        b = bisect.bisect_right(c.belief_edges, belief) if self.use_belief else 0
        m = self._mult
        return ego_t * m[0] + tgt_t * m[1] + v * m[2] + a * m[3] + b * m[4]


def error_text(exc: BaseException) -> str:
    """The first line of an exception's message (its type's name when it has none), for the
    one-line errors that name a checkpoint file."""
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


class QTable:
    """A tabular action-value function with ε-greedy selection (Algorithm 1).

    Parameters
    ----------
    n_states, n_actions : table size
    cfg : :class:`QLearningConfig`
    rng : the generator for exploration (randomness only through it)
    """

    def __init__(self, n_states: int, n_actions: int, cfg: QLearningConfig, rng: np.random.Generator):
        self.q = np.full((n_states, n_actions), cfg.init_q, dtype=np.float64)
        self.visits = np.zeros((n_states, n_actions), dtype=np.int64)
        self.cfg = cfg
        self.rng = rng
        self.n_actions = n_actions

    def epsilon(self, episode: int) -> float:
        """Linear decay from ``epsilon_start`` to ``epsilon_end``."""
        c = self.cfg
        horizon = max(1.0, c.epsilon_decay_fraction * c.episodes)
        frac = min(1.0, episode / horizon)
        return c.epsilon_start + frac * (c.epsilon_end - c.epsilon_start)

    def greedy(self, s: int, mask: np.ndarray | None = None) -> int:
        """The first action of highest value (among ``mask``'s True actions when given).

        With ``init_q = 0`` and shaped rewards that are all negative, an action never tried in
        ``s`` is its maximum, and ties go to the lowest index: the hardest brake among the
        reachable actions. That is kept on purpose — choosing among tried actions instead raised
        deceptive-target collisions from 1 to 11 of 300 (docs/model.md, "Six seeds, a softer
        actuator, and what the table does where it knows nothing")."""
        if mask is None:
            return int(np.argmax(self.q[s]))
        return int(np.argmax(np.where(mask, self.q[s], -np.inf)))

    def act(self, s: int, epsilon: float, mask: np.ndarray | None = None) -> int:
        """ε-greedy; ``mask`` (bool (n,)): the actions allowed in this state (a jerk-limited
        actuator's reachable ones), explored uniformly and maximised over; None: all."""
        if self.rng.random() < epsilon:
            if mask is None:
                return int(self.rng.integers(self.n_actions))
            allowed = np.flatnonzero(mask)
            return int(allowed[self.rng.integers(len(allowed))])
        return self.greedy(s, mask)

    def update(self, s: int, a: int, r: float, s_next: int, terminal: bool, discount: float | None = None) -> float:
        """eq20: ``Q(s,a) += α (r + γ max_a' Q(s',a') - Q(s,a))``; returns the TD error.

        ``discount`` replaces γ for a decision held k steps (γ^k, with ``r`` the
        discounted sum of the k rewards)."""
        g = self.cfg.gamma if discount is None else discount
        target = r if terminal else r + g * float(self.q[s_next].max())
        return self.move_towards(s, a, target)

    def move_towards(self, s: int, a: int, target: float) -> float:
        """``Q(s,a) += α (target - Q(s,a))`` with the configured step size; returns the error."""
        td = target - self.q[s, a]
        c = self.cfg
        if c.alpha_schedule == "visits":
            self.visits[s, a] += 1
            alpha = max(c.alpha_min, self.visits[s, a] ** -c.alpha_power)
        else:
            alpha = c.alpha
        self.q[s, a] += alpha * td
        return td

    def update_episode(self, transitions: list[tuple[int, int, float, int, bool, float]], lam: float) -> None:
        """Off-line λ-return update of one finished episode, newest transition first.

        Each transition is ``(s, a, r, s_next, terminal, discount)``. The target
        of ``Q(s_t, a_t)`` is the λ-return with greedy bootstrapping
        ``G_t = r_t + γ_t ((1 - λ) max_a Q(s_{t+1}, a) + λ G_{t+1})``
        (``G_t = r_t`` at a terminal step): λ = 0 is one-step Q-learning
        (eq20) applied backwards, λ = 1 the Monte-Carlo return. A collision's
        penalty thus reaches the decisions seconds before it in one episode
        instead of one step per visit. Like Peng's Q(λ), it does not cut the
        return at exploratory actions (biased toward the behaviour policy's
        value while ε > 0)."""
        g = 0.0
        for s, a, r, s_next, terminal, discount in reversed(transitions):
            if terminal:
                g = r
            else:
                g = r + discount * ((1.0 - lam) * float(self.q[s_next].max()) + lam * g)
            self.move_towards(s, a, g)


# ----------------------------------------------------------------------------
# checkpoints: plain data (npz without pickle), atomic writes
# ----------------------------------------------------------------------------

class CheckpointError(ValueError):
    """A checkpoint is corrupt, of another format/version, or does not match."""


def _checksum(meta: dict, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the metadata (canonical JSON, without the checksum) and every array's
    name, dtype, shape and bytes: a truncated, bit-flipped or edited file fails it."""
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in meta.items() if k != "sha256"}, sort_keys=True).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"|{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_checkpoint(path: str | Path, q: np.ndarray, meta: dict, *, arrays: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``q``, further plain ``arrays`` and JSON ``meta`` to ``path`` (.npz) atomically.

    The file is written under a temporary name in the same folder and moved into place
    with ``os.replace``; ``meta["sha256"]`` holds :func:`_checksum` of the rest."""
    path = Path(path)
    if not np.isfinite(q).all():
        raise CheckpointError(f"refusing to write {str(path)!r}: the table holds non-finite values")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in (arrays or {}).items()}
    if {"q", "meta"} & set(arrays):
        raise ValueError("save_checkpoint: 'q' and 'meta' are reserved array names")
    if any(a.dtype.hasobject for a in arrays.values()):
        raise ValueError("save_checkpoint: object arrays cannot be stored without pickle")
    meta = dict(meta, format=CHECKPOINT_FORMAT, version=CHECKPOINT_VERSION, shape=list(q.shape),
                arrays=sorted(arrays))
    meta["sha256"] = _checksum(meta, dict(arrays, q=q))
    buf = io.BytesIO()
    np.savez(buf, q=q, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_checkpoint(path: str | Path, *, arrays: bool = False):
    """Read a checkpoint written by :func:`save_checkpoint` (never unpickles).

    Returns ``(q, meta)``, or ``(q, meta, arrays)`` with ``arrays=True``. Version 1
    files (before the checksum) are read without one."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    check_regular_file(path, "checkpoint", CheckpointError)  # a FIFO or device: refused unread
    try:
        with np.load(path, allow_pickle=False) as z:
            if "q" not in z or "meta" not in z:
                raise CheckpointError(f"checkpoint {str(path)!r} lacks the 'q' or 'meta' array")
            q = np.array(z["q"])
            meta = loads_json(bytes(z["meta"]).decode())  # a key given twice is an error
            if not isinstance(meta, dict):
                raise CheckpointError(f"checkpoint {str(path)!r}: its metadata is not a JSON object")
            extra = {k: np.array(z[k]) for k in z.files if k not in ("q", "meta")}
    except CheckpointError:
        raise
    except Exception as exc:  # zip, npy or JSON corruption
        text = error_text(exc)
        if "pickle" in text:
            text = "not an .npz of plain arrays (pickled objects are never loaded)"
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or not a Q-table file: {text}") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} has format {meta.get('format')!r}, expected {CHECKPOINT_FORMAT!r}")
    if meta.get("version") not in (1, CHECKPOINT_VERSION):
        raise CheckpointError(f"checkpoint {str(path)!r} has version {meta.get('version')!r}, this code reads 1 to {CHECKPOINT_VERSION}")
    if meta.get("version") >= 2:
        if sorted(extra) != meta.get("arrays") or meta.get("sha256") != _checksum(meta, dict(extra, q=q)):
            raise CheckpointError(f"checkpoint {str(path)!r} fails its checksum: the file was truncated, damaged or edited")
    if list(q.shape) != meta.get("shape") or q.ndim != 2 or q.dtype != np.float64:
        raise CheckpointError(f"checkpoint {str(path)!r}: table shape/dtype {q.shape}/{q.dtype} does not match its metadata {meta.get('shape')}")
    if not np.isfinite(q).all():
        raise CheckpointError(f"checkpoint {str(path)!r}: table contains non-finite values")
    return (q, meta, extra) if arrays else (q, meta)
