"""Tests of the ToM of order k (aseq_marl.method.tom.levelk, SPEC §4): orders 0, 1, 2, 3 behind one
interface, what each order believes, and the reward and state using the configured order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.aseq_agent import AgentConfig, ASEQPolicy
from agents.registry import make_target_policy
from agents.scripted import make_ego_policy
from aseq_marl.episode import run_episode
from aseq_marl.method.tom import (
    BeliefFilter,
    BeliefModel,
    LevelKBelief,
    NoToM,
    ToMConfig,
    ego_yielding,
    fit,
    make_belief,
    target_yielding,
    tom_reward,
)
from aseq_marl.model.config import ConfigError
from aseq_marl.tom_fit import generate_history
from envs import intersection_v0
from envs import observation as O
from envs.scenarios import random_suite


@pytest.fixture(scope="module")
def model():
    return fit(generate_history(150, 11), ToMConfig())


class Tracker:
    """A scripted ego that feeds its observations to one belief model and keeps, per step, the
    model's beliefs and the observation."""

    def __init__(self, policy, belief):
        self.policy, self.belief = policy, belief

    def reset(self, seed=None):
        self.belief.reset()
        self.policy.reset(seed)
        self.beliefs, self.obs = [], []

    def act(self, obs):
        self.belief.update(obs)
        self.beliefs.append(tuple(self.belief.beliefs))
        self.obs.append(np.array(obs))
        return self.policy.act(obs)


def play(model, order: int, behavior: str, ego: str, n: int, seed: int) -> list[Tracker]:
    suite = random_suite(n, seed, behaviors={behavior: 1.0})
    env = intersection_v0.parallel_env(scenarios=suite)
    out = []
    for sc in suite:
        tr = Tracker(make_ego_policy(ego, env.accelerations("ego"), **({"seed": 3} if ego == "random" else {})),
                     make_belief(model, ToMConfig(order=order)))
        run_episode(env, {"ego": tr}, seed=0, scenario=sc.name)
        out.append(tr)
    return out


def prediction_log_loss(trackers: list[Tracker], order_index: int) -> tuple[float, float, int]:
    """Log-loss (nats) and accuracy of ``beliefs[order_index]`` at step t as the prediction that the
    target will not yield, scored against its yield flag observed at step t + 1 (conflict steps only)."""
    cfg = ToMConfig()
    loss, hits, n = 0.0, 0, 0
    for tr in trackers:
        for b, o in zip(tr.beliefs[:-1], tr.obs[1:]):
            y = target_yielding(o, cfg)
            if y is None:
                continue
            p = min(max(b[order_index], 1e-3), 1 - 1e-3)
            loss -= math.log(p if y == 0 else 1 - p)
            hits += int((p > 0.5) == (y == 0))
            n += 1
    return loss / n, hits / n, n


# -- one interface ------------------------------------------------------------------------

@pytest.mark.parametrize("order,cls,n_beliefs", [(0, NoToM, 0), (1, BeliefFilter, 1), (2, LevelKBelief, 2),
                                                 (3, LevelKBelief, 3)])
def test_every_order_behind_one_interface(model, order, cls, n_beliefs):
    b = make_belief(model, ToMConfig(order=order))
    assert isinstance(b, cls) and isinstance(b, BeliefModel) and b.order == order
    obs = O.make(other_speed=12.0, other_to_conflict=30.0, own_speed=10.0, own_to_conflict=25.0,
                 own_time_to_conflict=2.5, other_time_to_conflict=2.5)
    p = b.update(obs)
    assert len(b.beliefs) == n_beliefs and p == b.belief
    assert b.belief == (b.beliefs[-1] if n_beliefs else 0.0)
    c = b.clone()
    assert type(c) is type(b) and c is not b and c.order == order
    if order:
        assert c.belief == pytest.approx(0.5)  # the clone starts at the prior


def test_higher_orders_need_a_model_and_the_cap_is_named():
    with pytest.raises(ValueError, match="order 2 needs a fitted ToMModel"):
        make_belief(None, ToMConfig(order=2))
    with pytest.raises(ConfigError, match="order"):
        ToMConfig(order=10)


@pytest.mark.parametrize("field,value", [("ego_yield_llr", 0.0), ("ego_evidence_memory", 1.5),
                                         ("level_evidence_weight", 0.0), ("level_floor", 0.6),
                                         ("prior_ego_yields", 1.0), ("prior_ego_yields", 0.0)])
def test_level_k_config_errors_name_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        ToMConfig(**{field: value})


def test_an_explicit_order_with_an_ablation_without_tom_is_an_error():
    with pytest.raises(ConfigError, match=r"tom.order = 2 conflicts with ablation 'B'"):
        AgentConfig.from_dict({"ablation": "B", "tom": {"order": 2}})
    assert AgentConfig.from_dict({"ablation": "C", "tom": {"order": 3}}).tom_order == 3
    assert AgentConfig(ablation="C").tom_order == 1  # unset: the ablation's order


# -- what each order believes -------------------------------------------------------------

def test_order_one_inside_every_order_is_the_papers_belief_and_finds_the_true_intent(model):
    """T(1) of an order-2 and an order-3 belief is the order-1 P(malicious), step for step, and it
    ends on the scripted target's true intent."""
    for behavior, malicious in (("malicious", True), ("lawful", False)):
        runs = {k: play(model, k, behavior, "constant", 6, 4242 if malicious else 4243) for k in (1, 2, 3)}
        for t1, t2, t3 in zip(runs[1], runs[2], runs[3]):
            np.testing.assert_allclose([b[0] for b in t2.beliefs], [b[0] for b in t1.beliefs], rtol=0, atol=0)
            np.testing.assert_allclose([b[0] for b in t3.beliefs], [b[0] for b in t1.beliefs], rtol=0, atol=0)
        final = np.array([t.beliefs[-1][0] for t in runs[1]])
        assert (final > 0.5).all() if malicious else (final < 0.5).all()


@pytest.mark.parametrize("ego", ["yielding", "random"])
def test_order_two_predicts_a_belief_dependent_target_better_than_order_one(model, ego):
    """Against 'reactive' (goes when it believes the ego yields), order 2's prediction of its next
    move has a lower log-loss and a higher accuracy than order 1's, over 20 episodes."""
    runs = play(model, 2, "reactive", ego, 20, 77)
    loss1, acc1, n = prediction_log_loss(runs, 0)
    loss2, acc2, _ = prediction_log_loss(runs, 1)
    assert n > 300
    assert loss2 < 0.6 * loss1 and acc2 > acc1
    # and the level weights moved to level 1 (the reasoning target)
    w = [LevelKBelief.weights_target.fget(t.belief) for t in runs]
    assert np.mean([x[1] for x in w]) > 0.5


def test_order_two_keeps_a_malicious_target_on_level_zero(model):
    """Against a target with a fixed intent, level 0 (the order-1 belief) keeps the weight."""
    runs = play(model, 2, "malicious", "yielding", 10, 4242)
    w = [t.belief.weights_target for t in runs]
    assert np.mean([x[0] for x in w]) > 0.5
    assert np.mean([t.beliefs[-1][1] for t in runs]) > 0.5  # it still expects no yield


def test_the_simulated_target_belief_follows_the_egos_own_yielding(model):
    b = LevelKBelief(model, ToMConfig(order=2))
    base = dict(other_speed=10.0, other_to_conflict=30.0, own_to_conflict=25.0, own_time_to_conflict=2.5,
                other_time_to_conflict=3.0)
    braking = O.make(own_speed=8.0, own_accel=-2.0, **base)
    holding = O.make(own_speed=10.0, own_accel=0.0, **base)
    assert ego_yielding(braking, b.cfg) == 1 and ego_yielding(holding, b.cfg) == 0
    for _ in range(3):
        b.update(braking)
    assert b.q_ego_yields > 0.9
    for _ in range(3):
        b.update(holding)
    assert b.q_ego_yields < 0.1
    # past the conflict point the ego's motion says nothing about yielding
    assert ego_yielding(O.make(own_to_conflict=-1.0, other_to_conflict=10.0), b.cfg) is None


def test_the_recursion_of_order_three(model):
    """T(1) = P1, T(2) = mix(P1, Q), T(3) = mix(P1, Q, E(2)) with E(2) = mix(Q, T(1)) (module docstring)."""
    b = LevelKBelief(model, ToMConfig(order=3))
    obs = O.make(other_speed=14.0, other_accel=1.0, other_to_conflict=20.0, own_speed=6.0, own_accel=-2.0,
                 own_to_conflict=15.0, own_time_to_conflict=2.5, other_time_to_conflict=1.4)
    for _ in range(4):
        b.update(obs)
    p1, q = b.first.belief, b.q_ego_yields
    wt = np.exp(b.log_w_target)
    we = np.exp(b.log_w_ego)
    e2 = (we[0] * q + we[1] * p1) / we.sum()
    t2 = (wt[0] * p1 + wt[1] * q) / wt[:2].sum()
    t3 = (wt[0] * p1 + wt[1] * q + wt[2] * e2) / wt.sum()
    assert b.beliefs == pytest.approx((p1, t2, t3), abs=1e-12)
    assert abs(wt.sum() - 1.0) < 1e-9 and min(wt) >= b.cfg.level_floor / 3 - 1e-12


def test_a_missing_target_leaves_every_order_unchanged(model):
    b = LevelKBelief(model, ToMConfig(order=2))
    before = b.beliefs
    assert b.update(O.make(other_present=0.0, other_accel=-3.0)) == before[-1] and b.beliefs == before


# -- the reward, the state and the diagnostics use the configured order ------------------

def test_reward_state_and_diagnostics_use_the_configured_order(model):
    cfg = AgentConfig.from_dict({"ablation": "C", "tom": {"order": 2}, "suite": {"n": 4}})
    suite = random_suite(3, 91, behaviors={"reactive": 1.0})
    env = intersection_v0.parallel_env(scenarios=suite)
    q = np.random.default_rng(0).normal(size=(cfg_states(cfg, env), len(env.accelerations("ego"))))
    pol = ASEQPolicy(cfg, q, env, tom_model=model)
    assert isinstance(pol.player.belief, LevelKBelief)
    rw = pol.learner.reward
    checked = differ = 0
    obs, _ = env.reset(seed=0, options={"scenario": suite[0].name})
    pol.reset()
    tpol = make_target_policy("reactive", env.accelerations("target"))
    acc = env.accelerations("ego")
    while "ego" in env.agents:
        a = pol.act(obs["ego"])
        acts = {"ego": a}
        if "target" in env.agents:
            acts["target"] = tpol.act(obs["target"])
        pre_e, pre_t = env.vehicles["ego"], env.vehicles["target"]
        live = "target" in env.agents
        obs, rewards, terms, truncs, infos = env.step(acts)
        pol.after_step(acts, obs, rewards, infos)
        d = pol.diagnostics
        bel = pol.player.belief.beliefs
        assert pol.player.p == bel[-1] and d["p_malicious"] == bel[0]
        np.testing.assert_array_equal(d["beliefs"], bel)
        if live and "R_ToM" in d:
            p = bel[-1] if rw.conflict_remains(pre_e, pre_t) else 0.0
            applied = env.world.applied_index("ego", pre_e.a, a)  # a held command ramps (jerk limit)
            assert d["R_ToM"] == pytest.approx(tom_reward(float(acc[applied]), p, cfg.tom.epsilon), abs=1e-15)
            checked += 1
            differ += int(abs(bel[-1] - bel[0]) > 0.05 and p > 0)
    assert checked > 10 and differ > 0  # the order-2 belief, not P(malicious), entered eq18


def cfg_states(cfg, env) -> int:
    from agents.aseq import Discretiser
    from agents.margins import MarginGeometry
    d = Discretiser(cfg.discretisation, cfg.tom_order, len(env.accelerations("ego")), MarginGeometry.from_world(env.world))
    return d.n_states


def test_the_state_bins_the_order_k_belief(model):
    from agents.aseq import Discretiser
    from agents.margins import MarginGeometry
    env = intersection_v0.parallel_env(scenarios=random_suite(1, 1))
    geo = MarginGeometry.from_world(env.world)
    cfg = AgentConfig()
    d1 = Discretiser(cfg.discretisation, 1, 10, geo)
    d2 = Discretiser(cfg.discretisation, 2, 10, geo)
    assert d1.n_states == d2.n_states  # one belief bin at every order >= 1: the same table layout
    obs = O.make(other_speed=12.0, other_to_conflict=30.0, own_speed=10.0, own_to_conflict=25.0,
                 own_time_to_conflict=2.5, other_time_to_conflict=2.5)
    assert d2.index(obs, 0.9) != d2.index(obs, 0.1)


def test_a_recording_of_an_order_two_ego_draws_every_orders_belief(model, tmp_path):
    """The belief panel of the recording holds P(malicious) and one line per order (T(1), T(2))."""
    from aseq_marl import recording as R
    cfg = AgentConfig.from_dict({"ablation": "C", "tom": {"order": 2}, "suite": {"n": 4}})
    suite = random_suite(1, 91, behaviors={"reactive": 1.0})
    env = intersection_v0.parallel_env(scenarios=suite)
    q = np.random.default_rng(1).normal(size=(cfg_states(cfg, env), len(env.accelerations("ego"))))
    log = run_episode(env, {"ego": ASEQPolicy(cfg, q, env, tom_model=model)}, seed=0, scenario=suite[0].name)
    acted = [k for k, b in enumerate(log.extras["ego/beliefs"]) if b is not None]  # the ego's steps
    assert len(acted) > 10
    beliefs = np.array([log.extras["ego/beliefs"][k] for k in acted], dtype=float)
    assert beliefs.shape == (len(acted), 2)
    np.testing.assert_array_equal(beliefs[:, 0], [log.extras["ego/p_malicious"][k] for k in acted])
    data = R.read_recording(R.record_episode(log, env.world, tmp_path / "order2.rrd"))
    panel = data["plots/belief/ego"]  # P(malicious) is order 1 here, so it names that line; then order 2
    assert R.style_of(panel, "SeriesLines:names") == ["P(malicious) = order 1", "order 2"]
    np.testing.assert_array_equal(np.array(list(panel.columns["Scalars:scalars"]), dtype=float), beliefs)
