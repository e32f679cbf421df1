"""Tests of the bimatrix-game solver and game reward (aseq_marl.method.game, eq15–eq17)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from aseq_marl.method import game
from aseq_marl.method.game import (
    Equilibrium,
    GameOutcome,
    equilibria,
    equilibrium_points,
    game_reward,
    mixed_equilibrium,
    nearest_equilibrium,
    pure_equilibria,
    regret,
    solve_game,
)

MIXED_TOL = 1e-7


def accepted_tol(A, B, tol=MIXED_TOL):
    """The tolerance mixed_equilibrium verifies against (scaled above |payoff| 1)."""
    return tol * max(1.0, np.abs(A).max(), np.abs(B).max())


def assert_valid(eq: Equilibrium, A, B, tol=MIXED_TOL):
    n, m = np.shape(A)
    assert eq.p.shape == (n,) and eq.q.shape == (m,)
    assert (eq.p >= 0).all() and (eq.q >= 0).all()
    assert math.isclose(eq.p.sum(), 1.0, abs_tol=1e-12)
    assert math.isclose(eq.q.sum(), 1.0, abs_tol=1e-12)
    assert eq.regret >= 0
    assert math.isclose(eq.regret, regret(A, B, eq.p, eq.q), rel_tol=1e-9, abs_tol=1e-15)
    if eq.method != "approximate":
        limit = 1e-9 if eq.method == "pure" else accepted_tol(A, B, tol)
        assert eq.regret <= limit


def assert_same(eqs1, eqs2):
    assert len(eqs1) == len(eqs2)
    for a, b in zip(eqs1, eqs2):
        assert a == b
        assert a.p.tobytes() == b.p.tobytes() and a.q.tobytes() == b.q.tobytes()


# ---------------------------------------------------------------------------
# Classic games
# ---------------------------------------------------------------------------

# actions: 0 = cooperate, 1 = defect
PD_A = np.array([[-1.0, -3.0], [0.0, -2.0]])
# actions: 0 = swerve, 1 = straight
CHICKEN_A = np.array([[0.0, -1.0], [1.0, -10.0]])
PENNIES_A = np.array([[1.0, -1.0], [-1.0, 1.0]])
RPS_A = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def test_prisoners_dilemma_unique_pure_defect_defect():
    A, B = PD_A, PD_A.T
    np.testing.assert_array_equal(pure_equilibria(A, B), [[1, 1]])
    (eq,) = equilibria(A, B)
    assert eq.pure and eq.method == "pure" and eq.regret == 0.0
    np.testing.assert_array_equal(eq.p, [0, 1])
    np.testing.assert_array_equal(eq.q, [0, 1])


def test_chicken_two_pure_equilibria():
    A, B = CHICKEN_A, CHICKEN_A.T
    np.testing.assert_array_equal(pure_equilibria(A, B), [[0, 1], [1, 0]])
    eqs = equilibria(A, B)
    assert len(eqs) == 2
    assert all(e.pure and e.method == "pure" for e in eqs)
    np.testing.assert_array_equal([e.p for e in eqs], [[1, 0], [0, 1]])
    np.testing.assert_array_equal([e.q for e in eqs], [[0, 1], [1, 0]])


def test_matching_pennies_mixed_half_half():
    A, B = PENNIES_A, -PENNIES_A
    assert pure_equilibria(A, B).shape == (0, 2)
    (eq,) = equilibria(A, B)
    assert not eq.pure and eq.method == "lemke_howson"
    np.testing.assert_allclose(eq.p, [0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(eq.q, [0.5, 0.5], atol=1e-6)
    assert_valid(eq, A, B)


def test_rock_paper_scissors_uniform():
    A, B = RPS_A, -RPS_A
    assert len(pure_equilibria(A, B)) == 0
    (eq,) = equilibria(A, B)
    np.testing.assert_allclose(eq.p, np.full(3, 1 / 3), atol=1e-9)
    np.testing.assert_allclose(eq.q, np.full(3, 1 / 3), atol=1e-9)
    assert_valid(eq, A, B)


def test_nonsymmetric_3x3_hand_derived_mixed():
    # Start from the zero-sum game Z = [[0, 2, -1], [-1, 0, 1], [1, -1, 0]].
    # Row indifference Z q = v 1:  2q2 - q3 = v, -q1 + q3 = v, q1 - q2 = v
    #   => q3 = q1 + v, q2 = q1 - v, q1 = 4v => q = (4, 3, 5) v, v = 1/12.
    # Column indifference p'Z = w 1: -p2 + p3 = w, 2p1 - p3 = w, -p1 + p2 = w
    #   => p = (3, 4, 5) w, w = 1/12.
    # Both systems have a unique solution, Z has no saddle point (maximin -1 <
    # minimax 1) and p, q are fully mixed, so this is Z's unique equilibrium.
    # A = Z + column constants (0, 1, 2) and B = -Z + row constants (1, 2, 3)
    # are strategically equivalent (general-sum, same equilibria):
    #   A q = (14, 14, 14) / 12 and p'B = (25, 25, 25) / 12.
    A = np.array([[0.0, 3.0, 1.0], [-1.0, 1.0, 3.0], [1.0, 0.0, 2.0]])
    B = np.array([[1.0, -1.0, 2.0], [3.0, 2.0, 1.0], [2.0, 4.0, 3.0]])
    assert len(pure_equilibria(A, B)) == 0
    (eq,) = equilibria(A, B)
    np.testing.assert_allclose(eq.p, [1 / 4, 1 / 3, 5 / 12], atol=1e-9)
    np.testing.assert_allclose(eq.q, [1 / 3, 1 / 4, 5 / 12], atol=1e-9)
    np.testing.assert_allclose(A @ eq.q, np.full(3, 14 / 12), atol=1e-9)
    np.testing.assert_allclose(eq.p @ B, np.full(3, 25 / 12), atol=1e-9)
    assert_valid(eq, A, B)


def test_each_fallback_also_solves_rps():
    A, B = RPS_A, -RPS_A
    se = mixed_equilibrium(A, B, max_pivots=0)
    assert se.method == "support_enumeration"
    np.testing.assert_allclose(se.p, np.full(3, 1 / 3), atol=1e-9)
    assert_valid(se, A, B)
    approx = mixed_equilibrium(A, B, max_pivots=0, max_supports=0)
    assert approx.method == "approximate"
    assert_valid(approx, A, B)
    assert approx.regret < 0.05


# ---------------------------------------------------------------------------
# Degenerate games
# ---------------------------------------------------------------------------


def test_all_equal_payoffs_every_cell_is_pure():
    A = np.full((4, 3), 0.25)
    eqs = equilibria(A, A)
    assert len(eqs) == 12
    assert [(int(e.p.argmax()), int(e.q.argmax())) for e in eqs] == [
        (i, j) for i in range(4) for j in range(3)
    ]
    for e in eqs:
        assert_valid(e, A, A)
    assert_valid(mixed_equilibrium(A, A), A, A)


def test_tied_column_safety_saturated():
    # target payoff identical across its actions (safety saturated), and the
    # ego indifferent against target action 2: every row best-responds to it
    A = np.array([[0.3, 0.1, 0.2], [0.1, 0.4, 0.2], [0.2, 0.2, 0.2]])
    B = np.tile(np.array([[0.5], [-0.2], [0.9]]), (1, 3))
    eqs = equilibria(A, B)
    expected = [[0, 0], [0, 2], [1, 1], [1, 2], [2, 2]]
    np.testing.assert_array_equal(pure_equilibria(A, B), expected)
    assert len(eqs) == len(expected)
    for e in eqs:
        assert_valid(e, A, B)
    assert_valid(mixed_equilibrium(A, B), A, B)


# Nisan et al. (2007), eq. (3.3): nondegenerate 3x2 game with equilibria
# e1 = pure (0, 0), e2 = ((4/5, 1/5, 0), (2/3, 1/3)), e3 = ((0, 1/3, 2/3), (1/3, 2/3)).
VS_A = np.array([[3.0, 3.0], [2.0, 5.0], [0.0, 6.0]])
VS_B = np.array([[3.0, 2.0], [2.0, 6.0], [3.0, 1.0]])


def test_lemke_howson_paths_on_textbook_3x2():
    # Lemke–Howson from labels 0, 2, 3 ends at e1, from 1 and 4 at e3.
    A1, B1 = game._normalise(VS_A), game._normalise(VS_B)
    e1 = ([1, 0, 0], [1, 0])
    e3 = ([0, 1 / 3, 2 / 3], [1 / 3, 2 / 3])
    for k0, (p, q) in [(0, e1), (1, e3), (2, e1), (3, e1), (4, e3)]:
        x, y = game._lemke_howson(A1, B1, k0, 100)
        np.testing.assert_allclose(x / x.sum(), p, atol=1e-12)
        np.testing.assert_allclose(y / y.sum(), q, atol=1e-12)


def test_support_enumeration_fallback_on_textbook_3x2():
    # Lemke–Howson disabled: the fallback finds the pure equilibrium (size 1)
    eq = mixed_equilibrium(VS_A, VS_B, max_pivots=0)
    assert eq.method == "support_enumeration" and eq.pure
    assert_valid(eq, VS_A, VS_B)


def test_classic_degenerate_3x2():
    # Degenerate variant of (3.3) (von Stengel, AGT 2007, sec. 3.4; Avis et
    # al. 2010): B[0] = (3, 3), so row 0 has two best responses and
    # ((1, 0, 0), q) is an equilibrium for every q with q[0] >= 2/3.
    A = VS_A
    B = np.array([[3.0, 3.0], [2.0, 6.0], [3.0, 1.0]])
    np.testing.assert_array_equal(pure_equilibria(A, B), [[0, 0]])
    for e in equilibria(A, B):
        assert_valid(e, A, B)
    eq = mixed_equilibrium(A, B)
    assert eq.method == "lemke_howson"
    assert_valid(eq, A, B)
    A1, B1 = game._normalise(A), game._normalise(B)
    for k0 in range(5):
        xy = game._lemke_howson(A1, B1, k0, 100)
        assert game._candidate(A, B, *xy, MIXED_TOL, "lemke_howson") is not None
    # a second degenerate example (Nisan et al. 2007): row 2 ties for column
    A = np.array([[0.0, 6.0], [2.0, 5.0], [3.0, 3.0]])
    B = np.array([[1.0, 0.0], [0.0, 2.0], [4.0, 4.0]])
    assert_valid(mixed_equilibrium(A, B), A, B)


def test_degenerate_game_without_pure_equilibrium():
    # matching pennies with a duplicated row: no pure NE, ties in every column
    A = np.array([[1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]])
    B = -A
    assert len(pure_equilibria(A, B)) == 0
    (eq,) = equilibria(A, B)
    assert eq.method == "lemke_howson"
    assert_valid(eq, A, B)
    np.testing.assert_allclose(eq.q, [0.5, 0.5], atol=1e-9)
    assert math.isclose(eq.p[0] + eq.p[1], 0.5, abs_tol=1e-9)


# ---------------------------------------------------------------------------
# Regression guard: cycling of a naive Lemke–Howson ratio test
# ---------------------------------------------------------------------------

# A 7x7 game with ties and no pure NE (found by search from
# default_rng(7) integer games in {0, 1, 2}): Lemke–Howson with the naive
# lowest-row tie-break cycles forever from dropped label 5.
CYCLING_A = np.array(
    [
        [0, 2, 0, 2, 1, 0, 0],
        [1, 2, 1, 1, 0, 1, 2],
        [2, 2, 1, 0, 0, 1, 2],
        [0, 1, 0, 0, 1, 2, 2],
        [0, 2, 0, 2, 2, 2, 1],
        [2, 1, 2, 1, 1, 2, 2],
        [1, 2, 1, 0, 0, 1, 1],
    ],
    dtype=float,
)
CYCLING_B = np.array(
    [
        [0, 0, 2, 0, 2, 2, 0],
        [2, 1, 1, 0, 1, 1, 1],
        [1, 1, 2, 0, 0, 1, 1],
        [0, 2, 0, 2, 1, 0, 1],
        [1, 0, 2, 1, 0, 1, 1],
        [1, 2, 0, 0, 2, 1, 0],
        [2, 1, 0, 2, 0, 1, 0],
    ],
    dtype=float,
)


def test_naive_lemke_howson_cycles_but_lexicographic_terminates():
    A, B = CYCLING_A, CYCLING_B
    assert len(pure_equilibria(A, B)) == 0
    A1, B1 = game._normalise(A), game._normalise(B)
    # the naive rule neither finishes nor fails a ratio test: it cycles
    assert game._lemke_howson(A1, B1, 5, 20_000, lexicographic=False) is None
    for k0 in range(14):
        xy = game._lemke_howson(A1, B1, k0, 200)
        assert xy is not None
        assert game._candidate(A, B, *xy, MIXED_TOL, "lemke_howson") is not None
    (eq,) = equilibria(A, B)
    assert eq.method == "lemke_howson"
    assert_valid(eq, A, B)


def test_tied_7x7_integer_games_complete_and_verify():
    rng = np.random.default_rng(7)
    for _ in range(200):
        A = rng.integers(0, 3, (7, 7)).astype(float)
        B = rng.integers(0, 3, (7, 7)).astype(float)
        eq = mixed_equilibrium(A, B)  # also on games that have pure NE
        assert eq.method == "lemke_howson"
        assert_valid(eq, A, B)
        for e in equilibria(A, B):
            assert_valid(e, A, B)


# ---------------------------------------------------------------------------
# Property tests
# ---------------------------------------------------------------------------

shapes = st.tuples(st.integers(1, 10), st.integers(1, 10))


@st.composite
def games(draw):
    shape = draw(shapes)
    if draw(st.booleans()):  # integers from a tiny range: many ties
        hi = draw(st.integers(0, 3))
        elements = st.integers(-hi, hi).map(float)
    else:
        elements = st.floats(-1.0, 1.0, allow_nan=False, width=64)
    A = draw(arrays(np.float64, shape, elements=elements))
    B = draw(arrays(np.float64, shape, elements=elements))
    return A, B


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(games())
def test_equilibria_properties(ab):
    A, B = ab
    eqs = equilibria(A, B)
    assert len(eqs) >= 1
    for e in eqs:
        assert_valid(e, A, B)
    pure = pure_equilibria(A, B)
    if len(pure):
        assert len(eqs) == len(pure) and all(e.method == "pure" for e in eqs)
    else:
        assert len(eqs) == 1 and not eqs[0].pure
    assert_same(eqs, equilibria(A.copy(), B.copy()))


@settings(max_examples=100, deadline=None)
@given(games())
def test_mixed_equilibrium_always_verifies(ab):
    A, B = ab
    eq = mixed_equilibrium(A, B)
    assert_valid(eq, A, B)
    assert eq == mixed_equilibrium(A.copy(), B.copy())


def test_random_float_10x10_never_approximate():
    rng = np.random.default_rng(2024)
    methods = []
    for _ in range(300):
        A = rng.uniform(-1, 1, (10, 10))
        B = rng.uniform(-1, 1, (10, 10))
        eqs = equilibria(A, B)
        for e in eqs:
            assert_valid(e, A, B)
        methods += [e.method for e in eqs]
    assert methods.count("approximate") == 0
    assert "lemke_howson" in methods


def test_large_payoff_scale():
    rng = np.random.default_rng(3)
    A = 1e6 * PENNIES_A + rng.uniform(0, 1e3, (2, 2))
    eq = mixed_equilibrium(A, -A)
    assert eq.method == "lemke_howson"
    assert_valid(eq, A, -A)


def test_pure_equilibria_matches_loop_definition():
    rng = np.random.default_rng(5)
    for _ in range(50):
        A = rng.integers(0, 3, (6, 8)).astype(float)
        B = rng.integers(0, 3, (6, 8)).astype(float)
        expected = [
            (i, j)
            for i in range(6)
            for j in range(8)
            if A[i, j] >= A[:, j].max() - 1e-9 and B[i, j] >= B[i, :].max() - 1e-9
        ]
        got = pure_equilibria(A, B)
        assert got.shape == (len(expected), 2)
        assert [tuple(r) for r in got.tolist()] == expected


def test_equilibrium_arrays_are_read_only():
    eq = equilibria(PENNIES_A, -PENNIES_A)[0]
    with pytest.raises(ValueError):
        eq.p[0] = 1.0


# ---------------------------------------------------------------------------
# Nearest equilibrium, reward, pipeline
# ---------------------------------------------------------------------------

ACC2 = np.array([-6.0, 3.0])


def test_nearest_equilibrium_hand_computed():
    e0 = Equilibrium(np.array([1.0, 0.0]), np.array([1.0, 0.0]), True, 0.0, "pure")
    e1 = Equilibrium(np.array([0.5, 0.5]), np.array([1.0, 0.0]), False, 0.0, "lemke_howson")
    np.testing.assert_allclose(equilibrium_points([e0, e1], ACC2, ACC2), [[-6, -6], [-1.5, -6]])
    # played (1, 0) -> (3, -6): distance 9 to e0, 4.5 to e1
    assert nearest_equilibrium(1, 0, [e0, e1], ACC2, ACC2) == (1, 4.5)
    # played (0, 1) -> (-6, 3): distance 9 to e0, hypot(4.5, 9) to e1
    assert nearest_equilibrium(0, 1, [e0, e1], ACC2, ACC2) == (0, 9.0)


def test_nearest_equilibrium_tie_goes_to_lowest_index():
    eqs = equilibria(CHICKEN_A, CHICKEN_A.T)  # (-6, 3) and (3, -6)
    k, d = nearest_equilibrium(0, 0, eqs, ACC2, ACC2)  # (-6, -6)
    assert (k, d) == (0, 9.0)


def test_game_reward_forms():
    assert game_reward(0.0, 1.0) == 1.0
    values = [game_reward(d, 0.7) for d in (0.0, 0.5, 1.0, 3.0, 10.0)]
    assert all(a > b for a, b in zip(values, values[1:]))
    assert 0.0 <= game_reward(1e6, 1e3) < 1e-300
    assert math.isclose(game_reward(1.0, 1.0), 2.0 / (1.0 + math.e))
    assert game_reward(0.0, 2.0, form="literal") == 0.5
    assert math.isclose(game_reward(1.0, 1.0, form="literal"), 1.0 / (1.0 + math.exp(-1.0)))
    assert game_reward(1e6, 1e3, form="literal") == 1.0
    assert game_reward(5.0, 0.0) == 1.0


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"form": "paper"}, "form"),
        ({"delta": -1.0}, "delta"),
        ({"delta": math.nan}, "delta"),
        ({"distance": -0.1}, "distance"),
    ],
)
def test_game_reward_rejects_bad_arguments(kwargs, word):
    args = {"distance": 1.0, "delta": 1.0, "form": "stated", **kwargs}
    with pytest.raises(ValueError, match=word):
        game_reward(**args)


def test_solve_game_pipeline():
    A, B = PD_A, PD_A.T
    out = solve_game(A, B, (1, 1), ACC2, ACC2)
    assert isinstance(out, GameOutcome)
    assert out.pure_exists and out.nearest == 0 and out.distance == 0.0 and out.reward == 1.0
    out = solve_game(A, B, (0, 1), ACC2, ACC2, delta=0.5, form="literal")
    assert out.distance == 9.0
    assert out.reward == game_reward(9.0, 0.5, "literal")
    mixed = solve_game(PENNIES_A, -PENNIES_A, (0, 0), ACC2, ACC2)
    assert not mixed.pure_exists
    # equilibrium point (-1.5, -1.5), played (-6, -6)
    assert math.isclose(mixed.distance, 4.5 * math.sqrt(2), rel_tol=1e-9)


def test_solve_game_points_match_equilibrium_points():
    rng = np.random.default_rng(11)
    acc = np.linspace(-6, 3, 10)
    for _ in range(30):
        A = rng.integers(0, 2, (10, 10)).astype(float)
        B = rng.uniform(-1, 1, (10, 10))
        out = solve_game(A, B, (4, 7), acc, acc)
        pts = equilibrium_points(out.equilibria, acc, acc)
        d = np.hypot(pts[:, 0] - acc[4], pts[:, 1] - acc[7])
        assert out.nearest == int(np.argmin(d)) and out.distance == d.min()


@pytest.mark.parametrize(
    "A, B, match",
    [
        (np.zeros(3), np.zeros(3), "2-D"),
        (np.zeros((2, 2)), np.zeros((2, 3)), "same shape"),
        (np.zeros((0, 2)), np.zeros((0, 2)), "at least one"),
        (np.array([[0.0, np.nan]]), np.zeros((1, 2)), "finite"),
        (np.zeros((1, 2)), np.array([[np.inf, 0.0]]), "finite"),
    ],
)
def test_payoff_validation(A, B, match):
    with pytest.raises(ValueError, match=match):
        equilibria(A, B)
    with pytest.raises(ValueError, match=match):
        mixed_equilibrium(A, B)


def test_solve_game_validation():
    A, B = PD_A, PD_A.T
    with pytest.raises(ValueError, match="played"):
        solve_game(A, B, (2, 0), ACC2, ACC2)
    with pytest.raises(ValueError, match="played"):
        solve_game(A, B, (0, -1), ACC2, ACC2)
    with pytest.raises(ValueError, match="played"):
        solve_game(A, B, (0, 0, 0), ACC2, ACC2)
    with pytest.raises(ValueError, match="played"):
        solve_game(A, B, 1, ACC2, ACC2)
    with pytest.raises(ValueError, match="ego_accels"):
        solve_game(A, B, (0, 0), np.zeros(3), ACC2)
    with pytest.raises(ValueError, match="target_accels"):
        solve_game(A, B, (0, 0), ACC2, [0.0, np.nan])
    with pytest.raises(ValueError, match="i="):
        nearest_equilibrium(5, 0, equilibria(A, B), ACC2, ACC2)
