"""The ASEQ reward (paper eq15–eq19) and its learning-signal shaping (SPEC §5).

Each step, from the state *before* the joint action:

1. :func:`bimatrix` evaluates both players' payoffs for every joint action by
   a one-step look-ahead through the env's own kinematics
   (:meth:`envs.world.IntersectionWorld.lookahead`) — the ego's payoff model
   gives ``A`` (n_ego x n_target), the target's gives ``B``;
2. :func:`aseq_marl.method.game.solve_game` finds the equilibrium set, the one
   nearest to the joint action actually played (eq16) and ``R_Game`` (eq17);
3. the ToM belief gives ``R_ToM = sigmoid(-epsilon a_ego P_malicious)`` (eq18);
4. ``R = W1 R_ToM + W2 R_Game`` (eq19).

The paper's R lies in (0, 1] every step, so a return-maximising learner
would rather linger than cross, and a collision — which ends the episode —
costs only the rewards it forgoes (SPEC §5). :class:`ASEQRewardConfig`
therefore defines the learning signal as ``R - baseline - step_cost`` per
step (``baseline = 1``: every step costs ``1 - R >= 0``; and since R reaches
1 when the ego brakes hard at a target it believes malicious — R_Game = 1 at
the equilibrium, R_ToM -> 1 — a fixed ``step_cost`` keeps waiting from being
free), plus ``collision_penalty`` on a collision, ``timeout_penalty`` on a
time-out and ``exit_bonus`` when the ego clears the intersection. All
ablations use the same shaping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aseq_marl.method.game import GameOutcome, equilibrium_points, game_reward, pure_distances, solve_game
from aseq_marl.method.tom import tom_reward
from aseq_marl.model.config import Config, param
from aseq_marl.model.ops import ARRAY
from aseq_marl.model.payoffs import PayoffModel, time_to_collision


@dataclass(frozen=True)
class ASEQRewardConfig(Config):
    """Weights of eq19, the game reward's parameters and the shaping of SPEC §5.

    (eq18's epsilon is ``ToMConfig.epsilon``.)"""

    w1: float = param(0.5, "-", "W1: weight of the ToM reward R_ToM (eq19)", low=0.0)
    w2: float = param(0.5, "-", "W2: weight of the game reward R_Game (eq19)", low=0.0)
    delta: float = param(1.0, "s^2/m", "delta: sensitivity of R_Game to the distance from equilibrium (eq17)", low=0.0)
    game_form: str = param("stated", "-", "R_Game form: 'stated' 2σ(-δd) (SPEC §3) or 'literal' σ(δd) as printed", choices=("stated", "literal"))
    baseline: float = param(1.0, "-", "subtracted from R every step so that delay costs (SPEC §5); 0 gives the paper's raw R")
    step_cost: float = param(1.0, "-", "further cost per step: R can reach 1 while braking at a believed-malicious target, so without it waiting can be free (docs/model.md, \"The price of time\": 0.3 crossed 1.20x slower than the oracle, 1.0 1.14x)", low=0.0, high=1e6)
    collision_penalty: float = param(-300.0, "-", "added on a collision (terminal)", low=-1e6, high=0.0)
    exit_bonus: float = param(0.0, "-", "added when the ego clears the intersection (terminal)", low=0.0, high=1e6)
    timeout_penalty: float = param(-100.0, "-", "added when the episode times out before the ego clears", low=-1e6, high=0.0)
    jerk_cost: float = param(2.0, "1/(m/s^2)^2", "comfort in the learning signal: subtracted per step times the squared change of the ego's applied acceleration (m/s^2 per step), for every ablation alike; 0: comfort only through the game's f_c (eq12)", low=0.0, high=1e6)
    tom_while_conflict: bool = param(True, "-", "R_ToM reads the belief only while a conflict remains (neither vehicle past its conflict window); afterwards P = 0 and R_ToM = 1/2 for every action. False: the belief always counts, so braking — even at a standstill — keeps earning R_ToM ≈ 1 after a malicious target has gone by")

    def check(self) -> None:
        if self.w1 + self.w2 <= 0:
            from aseq_marl.model.config import ConfigError
            raise ConfigError("ASEQRewardConfig.w1 + w2 must be > 0")


def bimatrix(world, ego_state, target_state, ego_payoff: PayoffModel,
             target_payoff: PayoffModel) -> tuple[np.ndarray, np.ndarray]:
    """Both players' payoffs U for every joint action (one-step look-ahead).

    Returns ``(A, B)``, each ``(n_ego, n_target)``: ``A[i, j]`` is the ego's
    payoff and ``B[i, j]`` the target's when the ego plays action ``i`` and
    the target action ``j`` from the given states.
    """
    ego = world.lookahead("ego", ego_state, axis=0)
    tgt = world.lookahead("target", target_state, axis=1)
    n, m = ego.v.shape[0], tgt.v.shape[1]
    ttc = time_to_collision(ego, tgt, ARRAY)  # symmetric: shared by both models
    A = np.broadcast_to(ego_payoff.evaluate(ego, tgt, ARRAY, ttc).U, (n, m))
    B = np.broadcast_to(target_payoff.evaluate(tgt, ego, ARRAY, ttc).U, (n, m))
    A, B = np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(B, dtype=float)
    if world.jerk_reach["ego"] == np.inf and world.jerk_reach["target"] == np.inf:
        return A, B
    A, B = _mask_unreachable(world, A[None], B[None], np.array([ego_state.a]), np.array([target_state.a]))
    return A[0], B[0]


def _mask_unreachable(world, A, B, a_ego, a_tgt):
    """With a jerk-limited actuator (``world.<agent>.jerk_limit_mps3``) an action the actuator
    cannot apply from the last acceleration is not a strategy of this step's game: its row
    (column) gets a payoff 1 below the smallest reachable one, so it is strictly dominated and
    the equilibria are exactly those of the game of reachable actions. ``A``, ``B`` are
    ``(k, n, m)``, ``a_ego``/``a_tgt`` the last accelerations (k,)."""
    if world.jerk_reach["ego"] != np.inf:
        fe = world.feasible("ego", a_ego)[:, :, None]  # (k, n, 1)
        low = np.where(fe, A, np.inf).min(axis=(1, 2), keepdims=True) - 1.0
        A = np.where(fe, A, low)
    if world.jerk_reach["target"] != np.inf:
        ft = world.feasible("target", a_tgt)[:, None, :]  # (k, 1, m)
        low = np.where(ft, B, np.inf).min(axis=(1, 2), keepdims=True) - 1.0
        B = np.where(ft, B, low)
    return A, B


def bimatrix_batch(world, ego, target, ego_payoff: PayoffModel,
                   target_payoff: PayoffModel) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bimatrix` for k pairs of states in one pass.

    ``ego`` and ``target`` are ``(s, v, a)`` triples of arrays (k,) — arc length,
    speed and last acceleration of each pre-step state (as
    :class:`envs.batched.BatchedIntersection` holds them). Returns ``(A, B)``, each
    ``(k, n_ego, n_target)``, equal to :func:`bimatrix` of each pair.
    """
    e = world.lookahead_states("ego", *ego, axis=0)
    t = world.lookahead_states("target", *target, axis=1)
    shape = (e.v.shape[0], e.v.shape[1], t.v.shape[2])
    ttc = time_to_collision(e, t, ARRAY)
    A = np.broadcast_to(ego_payoff.evaluate(e, t, ARRAY, ttc).U, shape)
    B = np.broadcast_to(target_payoff.evaluate(t, e, ARRAY, ttc).U, shape)
    A, B = np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(B, dtype=float)
    return _mask_unreachable(world, A, B, np.asarray(ego[2], dtype=float), np.asarray(target[2], dtype=float))


@dataclass(frozen=True)
class BatchReward:
    """The terms of :class:`StepReward` for k steps at once (arrays (k,))."""

    R_ToM: np.ndarray
    R_Game: np.ndarray
    R: np.ndarray
    distance: np.ndarray
    """eq16 distance to the nearest equilibrium (m/s^2)"""
    pure_exists: np.ndarray


@dataclass(frozen=True)
class StepReward:
    """All terms of one step's ASEQ reward."""

    R_ToM: float
    R_Game: float
    R: float
    game: GameOutcome
    A: np.ndarray
    B: np.ndarray

    def diagnostics(self, ego_acc, target_acc, played: tuple[int, int]) -> dict:
        """The keys :mod:`aseq_marl.recording` understands."""
        pts = equilibrium_points(self.game.equilibria, ego_acc, target_acc)
        return {
            "R_ToM": self.R_ToM, "R_Game": self.R_Game, "R": self.R,
            "game_distance": self.game.distance, "payoff_ego": self.A, "payoff_target": self.B,
            "equilibria": pts, "nearest": pts[self.game.nearest],
            "played": np.array([ego_acc[played[0]], target_acc[played[1]]]),
            "pure_exists": self.game.pure_exists,
        }


class ASEQReward:
    """Computes eq15–eq19 for the ego from the pre-step states and the joint action.

    Parameters
    ----------
    world : the env's :class:`envs.world.World` (either layout)
    ego_payoff, target_payoff : the payoff models of the game (the ablation's
        ego payoff; the target's own, known through V2X — paper assumption 1)
    cfg : :class:`ASEQRewardConfig`
    epsilon : eq18's sensitivity (``ToMConfig.epsilon``, s^2/m)
    """

    def __init__(self, world, ego_payoff: PayoffModel, target_payoff: PayoffModel,
                 cfg: ASEQRewardConfig | None = None, epsilon: float = 1.0):
        self.world = world
        self.ego_payoff, self.target_payoff = ego_payoff, target_payoff
        self.cfg = cfg or ASEQRewardConfig()
        self.epsilon = epsilon
        self.ego_acc = world.accelerations["ego"]
        self.target_acc = world.accelerations["target"]
        self._after = {a: after for a, (_, after) in world.conflict_windows().items()}

    def step(self, ego_state, target_state, played: tuple[int, int], p_malicious: float) -> StepReward:
        """The reward of playing ``played = (i, j)`` from the given pre-step states."""
        A, B = bimatrix(self.world, ego_state, target_state, self.ego_payoff, self.target_payoff)
        c = self.cfg
        # the joint action the actuators applied (a command out of the jerk limit's reach applies its bound)
        played = (self.world.applied_index("ego", ego_state.a, played[0]),
                  self.world.applied_index("target", target_state.a, played[1]))
        game = solve_game(A, B, played, self.ego_acc, self.target_acc, delta=c.delta, form=c.game_form)
        if c.tom_while_conflict and not bool(self.conflict_remains(ego_state, target_state)):
            p_malicious = 0.0
        r_tom = tom_reward(float(self.ego_acc[played[0]]), p_malicious, self.epsilon)
        return StepReward(r_tom, game.reward, c.w1 * r_tom + c.w2 * game.reward, game, A, B)

    def alone(self, a_ego: int) -> float:
        """R when no opponent is left: no conflict, so R_Game is at its maximum (1) and
        R_ToM reads P = 0 (eq18, eq19)."""
        c = self.cfg
        return c.w1 * tom_reward(float(self.ego_acc[a_ego]), 0.0, self.epsilon) + c.w2

    def step_batch(self, ego, target, played_ego, played_target, p_malicious) -> BatchReward:
        """:meth:`step` for k steps at once: ``ego``/``target`` are ``(s, v, a)``
        triples of arrays (k,) of the pre-step states, ``played_*`` the action
        indices and ``p_malicious`` the beliefs (k,). The bimatrices come from
        :func:`bimatrix_batch`, the pure equilibria of all games from
        :func:`aseq_marl.method.game.pure_distances`; only a game without a pure
        equilibrium is solved alone (:func:`solve_game`'s mixed fallback)."""
        c = self.cfg
        pi = np.asarray(self.world.applied_index("ego", ego[2], np.asarray(played_ego, dtype=np.int64)), dtype=np.int64)
        pj = np.asarray(self.world.applied_index("target", target[2], np.asarray(played_target, dtype=np.int64)),
                        dtype=np.int64)
        A, B = bimatrix_batch(self.world, ego, target, self.ego_payoff, self.target_payoff)
        dist, pure = pure_distances(A, B, pi, pj, self.ego_acc, self.target_acc)
        for g in np.nonzero(~pure)[0]:
            dist[g] = solve_game(A[g], B[g], (int(pi[g]), int(pj[g])), self.ego_acc, self.target_acc,
                                 delta=c.delta, form=c.game_form).distance
        r_game = game_reward(dist, c.delta, c.game_form, ARRAY)
        p = np.asarray(p_malicious, dtype=float)
        if c.tom_while_conflict:
            p = np.where(self.conflict_remains(ego[0], target[0]), p, 0.0)
        r_tom = tom_reward(self.ego_acc[pi], p, self.epsilon, ARRAY)
        return BatchReward(r_tom, r_game, c.w1 * r_tom + c.w2 * r_game, dist, pure)

    def conflict_remains(self, ego_state, target_state) -> bool:
        """Neither vehicle is past its conflict window
        (:meth:`envs.world.IntersectionWorld.conflict_windows`)."""
        w = self.world
        s_e = getattr(ego_state, "s", ego_state)  # a VehicleState, or arc lengths (an array: the batch)
        s_t = getattr(target_state, "s", target_state)
        return ((w.s_conflict["ego"] + self._after["ego"] > s_e)
                & (w.s_conflict["target"] + self._after["target"] > s_t))

    def shaped(self, R: float, collided: bool, cleared: bool, timed_out: bool, accel_change: float = 0.0) -> float:
        """The learning signal: ``R - baseline`` plus the terminal terms (SPEC §5), less
        ``jerk_cost * accel_change**2`` (``accel_change``: the step's change of the ego's applied
        acceleration, m/s^2)."""
        c = self.cfg
        r = R - c.baseline - c.step_cost - c.jerk_cost * accel_change * accel_change
        if collided:
            r += c.collision_penalty
        elif cleared:
            r += c.exit_bonus
        elif timed_out:
            r += c.timeout_penalty
        return r
