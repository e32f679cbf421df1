"""The ASEQ reward (eq15–eq19) and its shaping."""

import math

import numpy as np
import pytest

from aseq_marl.method.reward import ASEQReward, ASEQRewardConfig, bimatrix
from aseq_marl.method.tom import tom_reward
from aseq_marl.model.config import ConfigError
from envs.intersection import IntersectionEnv


def _env():
    """Case A in the paper's world: its action grid (10 actions, index 3 = -3 m/s^2) and instant
    actuator, so any action applies as played (the jerk-limited game on the default finer grid:
    tests/aseq_marl/method/test_reward_batch.py)."""
    env = IntersectionEnv(config={"world": {"ego": {"jerk_limit_mps3": None, "actions": {"step": 1.0}}}})
    env.reset(options={"scenario": "case_a"})
    return env


def test_bimatrix_row_matches_env_payoff_for_played_actions():
    env = _env()
    A, B = bimatrix(env.world, env.vehicles["ego"], env.vehicles["target"], env.payoffs["ego"], env.payoffs["target"])
    assert A.shape == (10, 10) and B.shape == (10, 10)
    _, _, _, _, infos = env.step({"ego": 2, "target": 7})
    assert A[2, 7] == pytest.approx(infos["ego"]["U"], abs=1e-9)
    assert B[2, 7] == pytest.approx(infos["target"]["U"], abs=1e-9)


def test_reward_terms_and_eq19():
    env = _env()
    cfg = ASEQRewardConfig(w1=0.3, w2=0.7)
    rw = ASEQReward(env.world, env.payoffs["ego"], env.payoffs["target"], cfg)
    sr = rw.step(env.vehicles["ego"], env.vehicles["target"], (3, 6), p_malicious=0.8)
    assert sr.R == pytest.approx(0.3 * sr.R_ToM + 0.7 * sr.R_Game)
    assert 0 < sr.R_Game <= 1
    # eq18 by hand: a_ego = -3, P = 0.8, eps = 1 -> sigmoid(2.4)
    assert sr.R_ToM == pytest.approx(1 / (1 + math.exp(-2.4)))


def test_playing_the_equilibrium_gives_full_game_reward():
    env = _env()
    rw = ASEQReward(env.world, env.payoffs["ego"], env.payoffs["target"])
    sr = rw.step(env.vehicles["ego"], env.vehicles["target"], (0, 0), 0.0)
    eq = sr.game.equilibria[sr.game.nearest]
    if eq.pure:
        i, j = int(np.argmax(eq.p)), int(np.argmax(eq.q))
        assert rw.step(env.vehicles["ego"], env.vehicles["target"], (i, j), 0.0).R_Game == pytest.approx(1.0)


def test_tom_reward_direction():
    assert tom_reward(2.0, 0.0, 1.0) == 0.5
    assert tom_reward(2.0, 0.9, 1.0) < tom_reward(2.0, 0.1, 1.0)   # accelerating at a likely malicious target costs
    assert tom_reward(-2.0, 0.9, 1.0) > tom_reward(-2.0, 0.1, 1.0)  # braking is rewarded


def test_shaping_makes_delay_and_collision_cost():
    env = _env()
    rw = ASEQReward(env.world, env.payoffs["ego"], env.payoffs["target"])
    assert rw.shaped(0.9, False, False, False) < 0  # every step costs
    assert rw.shaped(0.9, True, False, False) < rw.shaped(0.1, False, True, False)


def test_reward_config_validation():
    with pytest.raises(ConfigError, match="collision_penalty"):
        ASEQRewardConfig(collision_penalty=5.0)
    with pytest.raises(ConfigError, match="game_form"):
        ASEQRewardConfig(game_form="printed")


def test_belief_counts_only_while_a_conflict_remains():
    """Once the target is past its conflict window, braking earns no ToM reward
    (P is read as 0), so a stopped ego is not paid for waiting behind a target
    that has gone by; with tom_while_conflict=False the belief always counts."""
    from envs.kinematics import VehicleState
    env = _env()
    w = env.world
    after = w.conflict_windows()["target"][1]
    ego = VehicleState(w.s_conflict["ego"] - 20.0, 0.0, 0.0)
    coming = VehicleState(w.s_conflict["target"] - 10.0, 12.0, 0.0)
    gone = VehicleState(w.s_conflict["target"] + after + 0.5, 12.0, 0.0)
    rw = ASEQReward(w, env.payoffs["ego"], env.payoffs["target"], ASEQRewardConfig())
    brake = 0  # -6 m/s^2
    assert rw.step(ego, coming, (brake, 6), 0.99).R_ToM == pytest.approx(tom_reward(-6.0, 0.99, 1.0))
    assert rw.step(ego, gone, (brake, 6), 0.99).R_ToM == pytest.approx(0.5)
    always = ASEQReward(w, env.payoffs["ego"], env.payoffs["target"], ASEQRewardConfig(tom_while_conflict=False))
    assert always.step(ego, gone, (brake, 6), 0.99).R_ToM > 0.99
