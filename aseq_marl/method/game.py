"""Bimatrix-game equilibria and the game reward (paper eq15–eq17).

At every decision step the ego vehicle (row player, ``n`` accelerations) and
the target vehicle (column player, ``m`` accelerations) play a bimatrix game
``(A, B)``: ``A[i, j]`` is the ego's payoff and ``B[i, j]`` the target's for
the joint action ``(i, j)`` (eq15). The equilibrium set ``Pi_Nash`` is every
pure Nash equilibrium or, when there is none, one mixed equilibrium. The
played joint action is compared with the nearest equilibrium in acceleration
space (eq16) and rewarded with ``R_Game = 2 * sigmoid(-delta * distance)``
(eq17, the "stated" form; the literally printed ``sigmoid(delta * distance)``
is available as ``form="literal"``).

Solvers
-------
* Pure equilibria: a vectorised best-response test on the whole matrix.
* Mixed equilibrium: Lemke–Howson (Algorithm 3.5 in Nisan, Roughgarden,
  Tardos & Vazirani, *Algorithmic Game Theory*, 2007, ch. 3 by B. von
  Stengel) with the lexicographic minimum-ratio test, which makes the
  method terminate on degenerate games (von Stengel, "Computing equilibria
  for two-person games", Handbook of Game Theory vol. 3, 2002, sec. 2.6).
  Every start label is tried in order, each with a hard pivot bound.
* Fallbacks, used only if no Lemke–Howson endpoint verifies numerically:
  support enumeration over equal-size supports (Algorithm 3.4 /
  sec. 3.3 of Nisan et al.) under a budget, then fictitious play
  (Brown 1951) from the uniform profile, returning its lowest-regret iterate
  with ``method="approximate"`` and its true regret.

Everything is deterministic: the same input always gives bit-identical
output. Payoff ties are common in the driving games, so degenerate games are
a first-class case, not an afterthought.
"""

from __future__ import annotations

import functools
import math
import operator
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from aseq_marl.model.ops import SCALAR

__all__ = [
    "Equilibrium",
    "GameOutcome",
    "pure_equilibria",
    "regret",
    "mixed_equilibrium",
    "equilibria",
    "equilibrium_points",
    "nearest_equilibrium",
    "game_reward",
    "solve_game",
    "pure_distances",
]

_PIVOT_EPS = 1e-12  # a tableau entry must exceed this to be a pivot
_RATIO_EPS = 1e-9  # relative tolerance under which two ratios tie
_FORMS = ("stated", "literal")
_MIXED_TOL = 1e-7  # default verification tolerance of mixed equilibria
_MAX_SUPPORTS = 5000  # default support-pair budget of the enumeration fallback
_FP_ITERATIONS = 2000  # default fictitious-play rounds of the last fallback


# ---------------------------------------------------------------------------
# Data types
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Equilibrium:
    """One Nash equilibrium ``(p, q)`` of a bimatrix game.

    Attributes
    ----------
    p : np.ndarray
        Row (ego) mixed strategy, shape ``(n,)``, non-negative, sums to 1.
        Read-only.
    q : np.ndarray
        Column (target) mixed strategy, shape ``(m,)``. Read-only.
    pure : bool
        Whether both strategies are one-hot.
    regret : float
        ``max`` over both players of (best-response payoff minus
        equilibrium payoff), ``>= 0``; 0 for an exact equilibrium.
    method : str
        ``"pure"``, ``"lemke_howson"``, ``"support_enumeration"`` or
        ``"approximate"``.
    """

    p: np.ndarray
    q: np.ndarray
    pure: bool
    regret: float
    method: str

    def __eq__(self, other):
        if not isinstance(other, Equilibrium):
            return NotImplemented
        return (
            self.pure == other.pure
            and self.regret == other.regret
            and self.method == other.method
            and np.array_equal(self.p, other.p)
            and np.array_equal(self.q, other.q)
        )

    def __hash__(self):
        return hash((self.p.tobytes(), self.q.tobytes(), self.pure, self.regret, self.method))


@dataclass(frozen=True)
class GameOutcome:
    """Result of one per-step game evaluation (eq15–eq17).

    Attributes
    ----------
    equilibria : list[Equilibrium]
        ``Pi_Nash``: all pure equilibria, or one mixed equilibrium.
    nearest : int
        Index into ``equilibria`` of the equilibrium nearest the played
        joint action (eq16).
    distance : float
        Euclidean distance in acceleration space (m/s^2) to that equilibrium.
    reward : float
        ``R_Game`` (eq17).
    pure_exists : bool
        Whether the game has a pure equilibrium.
    """

    equilibria: list[Equilibrium]
    nearest: int
    distance: float
    reward: float
    pure_exists: bool


# ---------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------


def _check_payoffs(A, B):
    """Return ``A, B`` as float arrays, or raise ValueError."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim != 2 or B.ndim != 2:
        raise ValueError(f"payoffs A and B must be 2-D, got A.ndim={A.ndim}, B.ndim={B.ndim}")
    if A.shape != B.shape:
        raise ValueError(f"payoffs A and B must have the same shape, got {A.shape} and {B.shape}")
    if A.shape[0] < 1 or A.shape[1] < 1:
        raise ValueError(f"payoffs need at least one row and one column, got shape {A.shape}")
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        raise ValueError("payoffs A and B must be finite (no NaN or inf)")
    return A, B


def _check_vector(x, length, name):
    x = np.asarray(x, dtype=float)
    if x.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} must be finite")
    return x


def _check_index(k, size, name):
    try:
        k = operator.index(k)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {k!r}") from None
    if not 0 <= k < size:
        raise ValueError(f"{name}={k} out of range [0, {size})")
    return k


def _check_tol(tol, name):
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {tol!r}")
    return float(tol)


# ---------------------------------------------------------------------------
# Regret and pure equilibria
# ---------------------------------------------------------------------------


def _regret(A, B, p, q):
    Aq = A @ q
    pB = p @ B
    return max(float(Aq.max() - p @ Aq), float(pB.max() - pB @ q), 0.0)


def regret(A, B, p, q) -> float:
    """Largest gain either player gets by deviating from ``(p, q)``.

    ``max(max_i (A q)_i - p'Aq, max_j (p'B)_j - p'Bq, 0)``; zero exactly at a
    Nash equilibrium.

    Parameters
    ----------
    A, B : array_like, shape (n, m)
        Row and column player's payoffs.
    p : array_like, shape (n,)
        Row mixed strategy.
    q : array_like, shape (m,)
        Column mixed strategy.

    Returns
    -------
    float
        The regret, ``>= 0``.
    """
    A, B = _check_payoffs(A, B)
    n, m = A.shape
    return _regret(A, B, _check_vector(p, n, "p"), _check_vector(q, m, "q"))


def _pure_profiles(A, B, tol):
    """Row and column indices of the pure equilibria, plus the best payoffs.

    Returns ``(rows, cols, col_best, row_best)`` where ``col_best[j]`` is the
    row player's best payoff against column ``j`` and ``row_best[i]`` the
    column player's best payoff against row ``i``; ``np.nonzero`` gives
    row-major order.
    """
    col_best = A.max(axis=0)
    row_best = B.max(axis=1)
    rows, cols = np.nonzero((A >= col_best - tol) & (B >= row_best[:, None] - tol))
    return rows, cols, col_best, row_best


def pure_equilibria(A, B, tol: float = 1e-9) -> np.ndarray:
    """All pure Nash equilibria, in row-major order.

    ``(i, j)`` is a pure equilibrium iff ``A[i, j] >= max_i' A[i', j] - tol``
    (row ``i`` is a best response to column ``j``) and
    ``B[i, j] >= max_j' B[i, j'] - tol``. Vectorised over the whole matrix.

    Parameters
    ----------
    A, B : array_like, shape (n, m)
        Payoffs of the row (ego) and column (target) player.
    tol : float
        Absolute slack on the best-response test, so that float ties count.

    Returns
    -------
    np.ndarray, shape (k, 2), int
        Index pairs ``(i, j)``; ``k`` may be 0.
    """
    A, B = _check_payoffs(A, B)
    rows, cols, _, _ = _pure_profiles(A, B, _check_tol(tol, "tol"))
    return np.column_stack((rows, cols))


def _one_hot_equilibria(A, B, rows, cols, col_best, row_best):
    """Equilibrium objects for the pure profiles ``(rows[t], cols[t])``."""
    n, m = A.shape
    P = np.eye(n)[rows]
    Q = np.eye(m)[cols]
    P.flags.writeable = False
    Q.flags.writeable = False
    gaps = np.maximum(col_best[cols] - A[rows, cols], row_best[rows] - B[rows, cols])
    regrets = np.maximum(gaps, 0.0).tolist()
    return [Equilibrium(P[t], Q[t], True, r, "pure") for t, r in enumerate(regrets)]


# ---------------------------------------------------------------------------
# Lemke–Howson
# ---------------------------------------------------------------------------


def _normalise(M):
    """Positive affine image of ``M`` in ``[1, 2]`` (same best responses)."""
    lo, hi = M.min(), M.max()
    if hi - lo <= 0:
        return np.ones_like(M)
    return 1.0 + (M - lo) / (hi - lo)


def _lex_min_ratio_row(T, col, lex_cols):
    """Leaving row of the lexicographic minimum-ratio test, or -1.

    Rows with a positive entry in ``col`` are compared on the vector
    ``(rhs, T[r, lex_cols]) / T[r, col]``; ``lex_cols`` hold the current
    inverse basis (the initial identity columns), whose rows are linearly
    independent, so in exact arithmetic the minimum is unique and no basis
    repeats. Remaining float ties go to the lowest row (deterministic).
    """
    column = T[:, col]
    rows = np.nonzero(column > _PIVOT_EPS)[0]
    if rows.size <= 1:
        return int(rows[0]) if rows.size else -1
    pivots = column[rows]
    for key in (-1, *lex_cols):
        ratios = T[rows, key] / pivots
        best = ratios.min()
        keep = ratios <= best + _RATIO_EPS * max(1.0, abs(best))
        rows, pivots = rows[keep], pivots[keep]
        if rows.size == 1:
            break
    return int(rows[0])


def _pivot(T, row, col):
    """Gauss–Jordan pivot of tableau ``T`` on ``(row, col)`` in place."""
    T[row] /= T[row, col]
    factors = T[:, col].copy()
    factors[row] = 0.0
    T -= factors[:, None] * T[row]
    T[:, col] = 0.0
    T[row, col] = 1.0


def _lemke_howson(A1, B1, k0, max_pivots, lexicographic=True):
    """One Lemke–Howson path from the artificial equilibrium, dropping ``k0``.

    Follows Algorithm 3.5 of Nisan et al. (2007) on the polytopes
    ``P = {x >= 0 : B'x <= 1}`` and ``Q = {y >= 0 : Ay <= 1}`` (``A1, B1 > 0``).
    Labels ``0..n-1`` are the row strategies, ``n..n+m-1`` the columns; both
    tableaux index their columns by label, plus a right-hand side:
    ``Q: [I_n | A | 1]`` (slacks ``r_i``, then ``y_j``) and
    ``P: [B' | I_m | 1]`` (``x_i``, then slacks ``s_j``).

    Returns ``(x, y)`` (unnormalised) or ``None`` if the pivot bound is hit
    or the ratio test fails numerically. ``lexicographic=False`` breaks ties
    by lowest row only (the naive rule, kept for regression tests).
    """
    n, m = A1.shape
    tab_q = np.hstack([np.eye(n), A1, np.ones((n, 1))])
    tab_p = np.hstack([B1.T, np.eye(m), np.ones((m, 1))])
    basis_q = np.arange(n)
    basis_p = np.arange(n, n + m)
    lex_q = tuple(range(n)) if lexicographic else ()
    lex_p = tuple(range(n, n + m)) if lexicographic else ()
    sides = ((tab_p, basis_p, lex_p), (tab_q, basis_q, lex_q))
    side = 0 if k0 < n else 1
    entering = k0
    for _ in range(max_pivots):
        tab, basis, lex = sides[side]
        row = _lex_min_ratio_row(tab, entering, lex)
        if row < 0:
            return None
        leaving = int(basis[row])
        basis[row] = entering
        _pivot(tab, row, entering)
        if leaving == k0:
            return _tableau_strategies(tab_p, basis_p, tab_q, basis_q, n, m)
        entering = leaving
        side = 1 - side
    return None


def _tableau_strategies(tab_p, basis_p, tab_q, basis_q, n, m):
    x = np.zeros(n)
    in_x = basis_p < n
    x[basis_p[in_x]] = tab_p[in_x, -1]
    y = np.zeros(m)
    in_y = basis_q >= n
    y[basis_q[in_y] - n] = tab_q[in_y, -1]
    return x, y


def _to_distribution(x, tol):
    """Clip tiny negatives and normalise; ``None`` if not a distribution."""
    if x.min() < -tol:
        return None
    x = np.maximum(x, 0.0)
    total = x.sum()
    if not total > 0:
        return None
    return x / total


def _candidate(A, B, x, y, tol, method):
    """Verified Equilibrium from unnormalised ``(x, y)``, or ``None``."""
    p = _to_distribution(x, tol)
    q = _to_distribution(y, tol)
    if p is None or q is None:
        return None
    r = _regret(A, B, p, q)
    if r > tol:
        return None
    return _make_equilibrium(p, q, r, method)


def _make_equilibrium(p, q, r, method):
    p.flags.writeable = False
    q.flags.writeable = False
    pure = int(np.count_nonzero(p)) == 1 and int(np.count_nonzero(q)) == 1
    return Equilibrium(p, q, pure, float(r), method)


def _solve_lemke_howson(A, B, tol, max_pivots):
    A1, B1 = _normalise(A), _normalise(B)
    n, m = A.shape
    for k0 in range(n + m):
        xy = _lemke_howson(A1, B1, k0, max_pivots)
        if xy is not None:
            eq = _candidate(A, B, *xy, tol, "lemke_howson")
            if eq is not None:
                return eq
    return None


# ---------------------------------------------------------------------------
# Fallbacks: support enumeration, fictitious play
# ---------------------------------------------------------------------------


def _indifferent_mix(M):
    """Mixture ``z`` with ``M z = v 1`` and ``sum(z) = 1`` (least squares)."""
    k = M.shape[1]
    system = np.zeros((M.shape[0] + 1, k + 1))
    system[:-1, :k] = M
    system[:-1, k] = -1.0
    system[-1, :k] = 1.0
    rhs = np.zeros(M.shape[0] + 1)
    rhs[-1] = 1.0
    return np.linalg.lstsq(system, rhs, rcond=None)[0][:k]


def _support_enumeration(A, B, tol, max_supports):
    """Equal-size support enumeration (Nisan et al. 2007, sec. 3.3).

    For each support pair ``(I, J)`` with ``|I| = |J|`` in increasing size
    and lexicographic order, solve the indifference systems, embed, and keep
    the first profile that verifies (the regret check covers both
    non-negativity slack and best responses outside the supports). Stops
    after ``max_supports`` pairs. Equal sizes suffice for non-degenerate
    games; for degenerate ones this is a best-effort safety net.
    """
    n, m = A.shape
    tried = 0
    for k in range(1, min(n, m) + 1):
        for I in combinations(range(n), k):
            for J in combinations(range(m), k):
                if tried >= max_supports:
                    return None
                tried += 1
                I_, J_ = list(I), list(J)
                x = np.zeros(n)
                y = np.zeros(m)
                y[J_] = _indifferent_mix(A[np.ix_(I_, J_)])
                x[I_] = _indifferent_mix(B[np.ix_(I_, J_)].T)
                eq = _candidate(A, B, x, y, tol, "support_enumeration")
                if eq is not None:
                    return eq
    return None


def _fictitious_play(A, B, iterations):
    """Lowest-regret iterate of simultaneous fictitious play from uniform.

    Each player best-responds (lowest index on ties) to the opponent's
    empirical mixture; the uniform profile counts as the first play.
    """
    n, m = A.shape
    count_p = np.full(n, 1.0 / n)
    count_q = np.full(m, 1.0 / m)
    best_p, best_q = count_p.copy(), count_q.copy()
    best_r = _regret(A, B, best_p, best_q)
    for t in range(1, iterations + 1):
        i = int(np.argmax(A @ (count_q / t)))
        j = int(np.argmax((count_p / t) @ B))
        count_p[i] += 1.0
        count_q[j] += 1.0
        p, q = count_p / (t + 1), count_q / (t + 1)
        r = _regret(A, B, p, q)
        if r < best_r:
            best_p, best_q, best_r = p, q, r
    return best_p, best_q, best_r


def _payoff_scale(A, B):
    return max(1.0, float(np.abs(A).max()), float(np.abs(B).max()))


def _mixed_equilibrium(A, B, tol, max_pivots, max_supports, fp_iterations):
    n, m = A.shape
    tol_eff = tol * _payoff_scale(A, B)
    if max_pivots is None:
        max_pivots = 50 * (n + m)
    eq = _solve_lemke_howson(A, B, tol_eff, max_pivots)
    if eq is None:
        eq = _support_enumeration(A, B, tol_eff, max_supports)
    if eq is None:
        p, q, r = _fictitious_play(A, B, fp_iterations)
        eq = _make_equilibrium(p, q, r, "approximate")
    return eq


def mixed_equilibrium(
    A,
    B,
    tol: float = _MIXED_TOL,
    max_pivots: int | None = None,
    max_supports: int = _MAX_SUPPORTS,
    fp_iterations: int = _FP_ITERATIONS,
) -> Equilibrium:
    """One Nash equilibrium of ``(A, B)``, verified; never hangs.

    1. Lemke–Howson (Nisan et al. 2007, Algorithm 3.5) on payoffs mapped
       affinely into ``[1, 2]`` (Lemke–Howson needs positive payoffs; the
       map keeps best responses), with the lexicographic ratio test for
       degenerate games, from each dropped label ``0..n+m-1`` in turn, at
       most ``max_pivots`` pivots each.
    2. If no endpoint verifies: equal-size support enumeration, at most
       ``max_supports`` support pairs.
    3. Otherwise: ``fp_iterations`` rounds of fictitious play, returning the
       lowest-regret iterate with ``method="approximate"``.

    A candidate is accepted when, after clipping tiny negatives and
    normalising, its regret is ``<= tol * max(1, max|A|, max|B|)``: ``tol``
    is absolute for payoffs within ``[-1, 1]`` and relative to the payoff
    magnitude beyond that (float round-off scales with it).

    Parameters
    ----------
    A, B : array_like, shape (n, m)
        Row and column player's payoffs (finite).
    tol : float
        Verification tolerance (see above).
    max_pivots : int or None
        Pivot bound per Lemke–Howson start; ``None`` means ``50 * (n + m)``.
    max_supports : int
        Budget of support pairs for the enumeration fallback.
    fp_iterations : int
        Fictitious-play rounds for the approximate fallback.

    Returns
    -------
    Equilibrium
        With ``method`` naming the solver that produced it and ``regret``
        its true (unscaled) regret on ``(A, B)``.
    """
    A, B = _check_payoffs(A, B)
    tol = _check_tol(tol, "tol")
    if max_pivots is not None and max_pivots < 0:
        raise ValueError(f"max_pivots must be >= 0, got {max_pivots}")
    return _mixed_equilibrium(A, B, tol, max_pivots, int(max_supports), int(fp_iterations))


# ---------------------------------------------------------------------------
# Pi_Nash, nearest equilibrium, reward
# ---------------------------------------------------------------------------


def _equilibria(A, B, tol, mixed_tol):
    """``(Pi_Nash, points_or_None)``; pure points come straight from indices."""
    rows, cols, col_best, row_best = _pure_profiles(A, B, tol)
    if len(rows):
        return _one_hot_equilibria(A, B, rows, cols, col_best, row_best), (rows, cols)
    return [_mixed_equilibrium(A, B, mixed_tol, None, _MAX_SUPPORTS, _FP_ITERATIONS)], None


def equilibria(A, B, tol: float = 1e-9, mixed_tol: float = _MIXED_TOL) -> list[Equilibrium]:
    """The equilibrium set ``Pi_Nash`` of the paper (eq16).

    Parameters
    ----------
    A, B : array_like, shape (n, m)
        Ego (row) and target (column) payoffs.
    tol : float
        Tie tolerance of :func:`pure_equilibria`.
    mixed_tol : float
        Verification tolerance of :func:`mixed_equilibrium`.

    Returns
    -------
    list[Equilibrium]
        All pure equilibria (row-major, ``method="pure"``) or, if there are
        none, ``[mixed_equilibrium(A, B, mixed_tol)]``. Never empty.
    """
    A, B = _check_payoffs(A, B)
    return _equilibria(A, B, _check_tol(tol, "tol"), _check_tol(mixed_tol, "mixed_tol"))[0]


def _points(eqs, ego, target):
    P = np.stack([e.p for e in eqs])
    Q = np.stack([e.q for e in eqs])
    return np.column_stack((P @ ego, Q @ target))


def equilibrium_points(eqs, ego_accels, target_accels) -> np.ndarray:
    """Equilibria as points in acceleration space (eq16).

    An equilibrium ``(p, q)`` maps to its expected accelerations
    ``(p @ ego_accels, q @ target_accels)`` (m/s^2).

    Parameters
    ----------
    eqs : sequence of Equilibrium
        Non-empty, all of the same game.
    ego_accels : array_like, shape (n,)
        Ego acceleration of each row action.
    target_accels : array_like, shape (m,)
        Target acceleration of each column action.

    Returns
    -------
    np.ndarray, shape (k, 2)
    """
    if len(eqs) == 0:
        raise ValueError("eqs must contain at least one Equilibrium")
    ego = _check_vector(ego_accels, len(eqs[0].p), "ego_accels")
    target = _check_vector(target_accels, len(eqs[0].q), "target_accels")
    if any(e.p.shape != ego.shape or e.q.shape != target.shape for e in eqs):
        raise ValueError("all equilibria in eqs must have the same shape")
    return _points(eqs, ego, target)


def _nearest(points, a_ego, a_target):
    d = np.hypot(points[:, 0] - a_ego, points[:, 1] - a_target)
    k = int(np.argmin(d))  # first minimum: ties go to the lowest index
    return k, float(d[k])


def nearest_equilibrium(i, j, eqs, ego_accels, target_accels) -> tuple[int, float]:
    """Equilibrium nearest the played joint action ``(i, j)`` (eq16).

    The played point is ``(ego_accels[i], target_accels[j])``; distance is
    Euclidean in acceleration space to :func:`equilibrium_points`.

    Returns
    -------
    (index, distance) : tuple[int, float]
        Index into ``eqs`` (lowest on ties) and the distance in m/s^2.
    """
    points = equilibrium_points(eqs, ego_accels, target_accels)
    ego = np.asarray(ego_accels, dtype=float)
    target = np.asarray(target_accels, dtype=float)
    i = _check_index(i, len(ego), "i")
    j = _check_index(j, len(target), "j")
    return _nearest(points, ego[i], target[j])


_sigmoid = SCALAR.sigmoid
"""Logistic function without overflow for any float (one definition per backend, in ops)."""


def game_reward(distance, delta, form: str = "stated", ops=SCALAR) -> float:
    """Game reward ``R_Game`` from the distance to ``Pi_Nash`` (eq15, eq17).

    Parameters
    ----------
    distance : float
        Distance to the nearest equilibrium (m/s^2), ``>= 0``.
    delta : float
        Sharpness ``delta >= 0``.
    form : {"stated", "literal"}
        ``"stated"``: ``2 * sigmoid(-delta * distance)``, in ``(0, 1]``,
        equal to 1 on an equilibrium and decreasing with distance (the
        intended reward). ``"literal"``: ``sigmoid(delta * distance)`` as
        printed in the paper, 0.5 at distance 0 and increasing.
    ops : math backend; :data:`aseq_marl.model.ops.ARRAY` takes an array of distances

    Returns
    -------
    float
    """
    if form not in _FORMS:
        raise ValueError(f"form must be one of {_FORMS}, got {form!r}")
    if ops is not SCALAR:  # an array of distances (the batched reward)
        if not (math.isfinite(delta) and delta >= 0) or not np.all(distance >= 0):
            raise ValueError(f"delta must be finite and >= 0 and distances >= 0, got delta={delta!r}")
        sigmoid = ops.sigmoid
    else:
        delta = float(delta)
        distance = float(distance)
        if not (math.isfinite(delta) and delta >= 0):
            raise ValueError(f"delta must be a finite number >= 0, got {delta!r}")
        if not (math.isfinite(distance) and distance >= 0):
            raise ValueError(f"distance must be a finite number >= 0, got {distance!r}")
        sigmoid = _sigmoid
    if form == "stated":
        return 2.0 * sigmoid(-delta * distance)
    return sigmoid(delta * distance)


@functools.lru_cache(maxsize=16)
def _point_distances(ego: tuple[float, ...], target: tuple[float, ...]) -> np.ndarray:
    """``D[i, j, i2, j2]``: the eq16 distance from the joint action ``(i, j)`` to
    ``(i2, j2)`` in acceleration space (m/s^2), the same ``hypot`` of the same
    differences that :func:`pure_distances` would take per game; computed once per
    action grid (a batch gathers its ``(n, m)`` slices instead of recomputing them)."""
    e, t = np.array(ego), np.array(target)
    d = np.hypot(e[None, None, :, None] - e[:, None, None, None], t[None, None, None, :] - t[None, :, None, None])
    d.flags.writeable = False
    return d


def pure_distances(A, B, played_i, played_j, ego_accels, target_accels, tol: float = 1e-9):
    """:func:`solve_game`'s eq16 distance for k games at once, where a pure equilibrium exists.

    Parameters
    ----------
    A, B : np.ndarray, shape (k, n, m)
        Ego and target payoffs of k games.
    played_i, played_j : integer arrays, shape (k,)
        The joint action played in each game.
    ego_accels, target_accels : accelerations of the actions (m/s^2).

    Returns
    -------
    (distance, pure) : arrays (k,)
        ``pure[g]``: game g has a pure equilibrium (the same best-response test as
        :func:`pure_equilibria`); then ``distance[g]`` is the distance from the played
        point to the nearest one, exactly as :func:`solve_game` computes it. Where
        ``pure`` is False the distance is ``inf``: solve that game alone
        (the mixed fallback).
    """
    col_best = A.max(axis=1)
    row_best = B.max(axis=2)
    eq = (A >= col_best[:, None, :] - tol) & (B >= row_best[:, :, None] - tol)
    d = _point_distances(tuple(map(float, ego_accels)), tuple(map(float, target_accels)))[played_i, played_j]
    dist = np.where(eq, d, np.inf).reshape(len(A), -1).min(axis=1)
    return dist, eq.reshape(len(A), -1).any(axis=1)


def solve_game(
    A,
    B,
    played: tuple[int, int],
    ego_accels,
    target_accels,
    delta: float = 1.0,
    form: str = "stated",
    tol: float = 1e-9,
) -> GameOutcome:
    """Per-step game pipeline: ``Pi_Nash``, nearest equilibrium, reward.

    Parameters
    ----------
    A, B : array_like, shape (n, m)
        Ego and target payoffs (eq15).
    played : tuple[int, int]
        Joint action ``(i, j)`` actually taken.
    ego_accels : array_like, shape (n,)
        Accelerations of the ego's actions (m/s^2).
    target_accels : array_like, shape (m,)
        Accelerations of the target's actions (m/s^2).
    delta : float
        Reward sharpness (eq17).
    form : {"stated", "literal"}
        Reward form, see :func:`game_reward`.
    tol : float
        Tie tolerance of the pure-equilibrium test.

    Returns
    -------
    GameOutcome
    """
    A, B = _check_payoffs(A, B)
    n, m = A.shape
    ego = _check_vector(ego_accels, n, "ego_accels")
    target = _check_vector(target_accels, m, "target_accels")
    try:
        i, j = played
    except (TypeError, ValueError):
        raise ValueError(f"played must be a pair (i, j), got {played!r}") from None
    i = _check_index(i, n, "played[0]")
    j = _check_index(j, m, "played[1]")
    eqs, pure_idx = _equilibria(A, B, _check_tol(tol, "tol"), _MIXED_TOL)
    if pure_idx is None:
        points = _points(eqs, ego, target)
    else:  # identical to p @ ego for one-hot p, without the matrix products
        points = np.column_stack((ego[pure_idx[0]], target[pure_idx[1]]))
    k, dist = _nearest(points, ego[i], target[j])
    reward = game_reward(dist, delta, form)
    return GameOutcome(eqs, k, dist, reward, pure_idx is not None)
