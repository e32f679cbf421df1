"""Batched Q-learning (agents.batched): B = 1 is the sequential learner, bit for bit; B > 1 learns."""

from __future__ import annotations

import numpy as np
import pytest

from agents.aseq_agent import AgentConfig
from agents.batched import BatchedLearner
from aseq_marl.training import Validator
from aseq_marl.training import make_learner as Learner
from envs.intersection import IntersectionEnv


def _cfg(ablation: str, episodes: int, **ql):
    cfg = AgentConfig(ablation=ablation)
    cfg = cfg.replace(suite=cfg.suite.replace(n=40))
    return cfg.replace(qlearning=cfg.qlearning.replace(**{"episodes": episodes, "validate_every": 0, **ql}))


def _learner(cfg, seed):
    env = IntersectionEnv(scenarios=cfg.suite.scenarios(), config=cfg.env)
    learner = Learner(cfg, env, seed)
    env.reset(seed=seed)  # as aseq_marl.training.train does
    return learner


@pytest.mark.parametrize("ablation,ql", [("C", {}), ("A", {"trace_lambda": 0.0, "decision_steps": 3}),
                                         ("B", {"alpha_schedule": "visits"})])
def test_batch_of_one_reproduces_the_sequential_learner(ablation, ql):
    cfg, seed, n = _cfg(ablation, 40, **ql), 7, 40
    seq = _learner(cfg, seed)
    curve_seq = [seq.episode(seq.table.epsilon(ep)) for ep in range(n)]
    bat = _learner(cfg, seed)
    curve_bat = [out for _, out in BatchedLearner(bat, 1).train(0, n)]
    assert [c["scenario"] for c in curve_bat] == [c["scenario"] for c in curve_seq]
    assert [(c["steps"], c["collided"], c["cleared"]) for c in curve_bat] == \
           [(c["steps"], c["collided"], c["cleared"]) for c in curve_seq]
    np.testing.assert_array_equal(bat.table.visits, seq.table.visits)
    np.testing.assert_allclose(bat.table.q, seq.table.q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose([c["return"] for c in curve_bat], [c["return"] for c in curve_seq], rtol=1e-12)
    # and the generators are in the same state: the same draws follow
    assert bat.table.rng.random() == seq.table.rng.random()
    assert bat.env.np_random.random() == seq.env.np_random.random()


def test_batch_runs_every_episode_once_and_updates_the_table():
    cfg = _cfg("C", 30)
    learner = _learner(cfg, 3)
    eps = [ep for ep, _ in BatchedLearner(learner, 8).train(0, 30)]
    assert sorted(eps) == list(range(30))
    assert np.count_nonzero(learner.table.q) > 0


def test_batched_validation_equals_the_sequential_one():
    cfg = _cfg("C", 60)
    learner = _learner(cfg, 1)
    for _ in BatchedLearner(learner, 16).train(0, 60):
        pass
    val = Validator(cfg, learner)
    seq = [val.learner.episode(0.0, learn=False, scenario=name, rewards=False) for name in val.names]
    bat = BatchedLearner(val.learner, 13).play(val.names)
    assert bat == seq


def test_train_with_batches_keeps_the_curve_and_validation_schedule(monkeypatch):
    from agents.aseq import QLearningConfig
    from aseq_marl.training import train
    monkeypatch.setattr(QLearningConfig, "training_batch_size", property(lambda self: 8))  # despite the tiny budget
    cfg = _cfg("B", 24, validate_every=8, validation_scenarios=6)
    res = train(cfg, seed=2, progress=False)
    assert [c["episode"] for c in res.curve] == list(range(24))
    assert [v["episode"] for v in res.validations] == [8, 16, 24]
    assert res.selected_episode in (8, 16, 24)


def test_training_batch_is_at_most_one_percent_of_the_budget():
    from agents.aseq import QLearningConfig
    assert QLearningConfig(episodes=150, batch_size=64).training_batch_size == 1
    assert QLearningConfig(episodes=20000, batch_size=64).training_batch_size == 64
    assert QLearningConfig(episodes=3000, batch_size=64).training_batch_size == 30


@pytest.mark.parametrize("order", [2, 3])
def test_batch_of_one_reproduces_the_sequential_learner_at_higher_tom_orders(order):
    """The level-k belief (aseq_marl.method.tom.levelk) in the lockstep slots: B = 1 is Algorithm 1 exactly."""
    cfg = _cfg("C", 30)
    cfg = cfg.replace(tom=cfg.tom.replace(order=order))
    seq = _learner(cfg, 5)
    curve_seq = [seq.episode(seq.table.epsilon(ep)) for ep in range(30)]
    bat = _learner(cfg, 5)
    assert type(bat.belief).__name__ == "LevelKBelief" and bat.belief.order == order
    curve_bat = [out for _, out in BatchedLearner(bat, 1).train(0, 30)]
    assert [(c["scenario"], c["steps"], c["collided"]) for c in curve_bat] == \
           [(c["scenario"], c["steps"], c["collided"]) for c in curve_seq]
    np.testing.assert_allclose(bat.table.q, seq.table.q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose([c["return"] for c in curve_bat], [c["return"] for c in curve_seq], rtol=1e-12)


def test_batched_slots_get_their_own_level_k_belief():
    cfg = _cfg("C", 10)
    cfg = cfg.replace(tom=cfg.tom.replace(order=2))
    bat = BatchedLearner(_learner(cfg, 1), 4)
    assert len({id(b) for b in bat._beliefs}) == 4
    assert all(b.order == 2 and b.cfg == cfg.tom for b in bat._beliefs)
    assert all(sum(1 for _ in bat.train(0, 8)) for _ in range(1))


def test_validation_one_at_a_time_plays_the_live_table():
    # the B = 1 path of Validator must play the learner's table, not the fresh one its own player was
    # built with (before, every validation of a B = 1 run read the same, and selection kept the first)
    cfg = _cfg("C", 60, validation_scenarios=12)
    learner = _learner(cfg, 1)
    for _ in BatchedLearner(learner, 16).train(0, 60):
        pass
    one = Validator(cfg.replace(qlearning=cfg.qlearning.replace(batch_size=1)), learner)
    many = Validator(cfg.replace(qlearning=cfg.qlearning.replace(batch_size=8)), learner)
    assert one._batched is None and many._batched is not None
    assert one.evaluate() == many.evaluate()
    before = one.evaluate()
    learner.table.q[:] = 0.0
    learner.table.q[:, -1] = 1.0  # always the strongest acceleration: it crosses sooner (or collides)
    after = one.evaluate()
    assert after != before and after == many.evaluate()


@pytest.mark.parametrize("shield", [True, False])
def test_margins_shared_by_the_shield_and_the_state_change_nothing(shield):
    """The batch computes each ego observation's margins once for the shield and the margin
    state when both read the same ones; computed apart for each, every episode and the table
    are the same, bit for bit (and without the shield the state computes its own)."""
    cfg = _cfg("C", 48)
    cfg = cfg.replace(shield=cfg.shield.replace(enabled=shield))
    runs = []
    for shared in (True, False):
        learner = _learner(cfg, 5)
        bat = BatchedLearner(learner, 8)
        assert bat._shared == shield
        bat._shared = shared and shield
        runs.append(([out for _, out in bat.train(0, 48)], learner.table.q.copy(), learner.table.visits.copy()))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])


def test_batched_greedy_breaks_ties_like_the_table():
    """The batched learner's vectorised ε-greedy picks what QTable.greedy picks at ε = 0,
    untried actions and ties included (the lowest reachable index)."""
    learner = _learner(_cfg("C", 10), 0)
    bl = BatchedLearner(learner, 4)
    table = learner.table
    states = [0, 1, 2, 3]
    table.q[states] = 0.0
    table.q[1, :5] = -1.0
    table.q[2, 6] = -0.5
    a_prev = [0.0, -6.0, 0.5, 3.0]
    acts = bl._act(states, [0.0] * 4, a_prev)
    want = [table.greedy(s, learner.env.world.feasible("ego", np.array([a]))[0]) for s, a in zip(states, a_prev)]
    assert acts == want
