"""Tests of the first-order theory-of-mind model (aseq_marl.method.tom, paper eq18, SPEC §4)."""

from __future__ import annotations

import copy
import itertools
import json
import math

import numpy as np
import pytest

from agents.scripted import make_ego_policy
from aseq_marl import tom_fit
from aseq_marl.episode import run_episode
from aseq_marl.method import tom
from aseq_marl.method.tom import (
    BeliefFilter,
    BeliefModel,
    NoToM,
    ToMConfig,
    ToMModel,
    evidence,
    fit,
    make_belief,
    tom_reward,
)
from aseq_marl.model.config import ConfigError
from aseq_marl.tom_fit import generate_history
from envs import intersection_v0
from envs import observation as O
from envs.scenarios import random_suite

TRAIN_EPISODES = 150
TRAIN_SEED = 11


@pytest.fixture(scope="module")
def history():
    return generate_history(TRAIN_EPISODES, TRAIN_SEED)


@pytest.fixture(scope="module")
def model(history):
    return fit(history, ToMConfig())


ego_obs = O.make


class TrackingEgo:
    """A scripted ego that updates a belief with what it sees."""

    def __init__(self, policy, belief):
        self.policy, self.belief, self.trace = policy, belief, []

    def reset(self, seed=None):
        self.belief.reset()
        self.trace = []
        self.policy.reset(seed)

    def act(self, obs):
        self.trace.append(self.belief.update(obs))
        return self.policy.act(obs)


def final_beliefs(model, behavior: str, n: int, seed: int, ego: str) -> np.ndarray:
    suite = random_suite(n, seed, behaviors={behavior: 1.0})
    env = intersection_v0.parallel_env(scenarios=suite)
    out = []
    for sc in suite:
        tracker = TrackingEgo(make_ego_policy(ego, env.accelerations("ego")), make_belief(model))
        run_episode(env, {"ego": tracker}, seed=0, scenario=sc.name)
        out.append(tracker.trace[-1])
    return np.array(out)


# -- the belief over an episode -------------------------------------------------

@pytest.mark.parametrize("ego", ["constant", "yielding"])
def test_belief_moves_toward_malicious_with_a_malicious_target(model, ego):
    prior = model.config.prior_malicious
    b = final_beliefs(model, "malicious", 10, seed=4242, ego=ego)
    assert b.mean() > prior + 0.3
    assert np.mean(b > prior) >= 0.8


@pytest.mark.parametrize("ego", ["constant", "yielding"])
def test_belief_moves_toward_lawful_with_a_lawful_target(model, ego):
    prior = model.config.prior_malicious
    b = final_beliefs(model, "lawful", 10, seed=4243, ego=ego)
    assert b.mean() < prior - 0.3
    assert np.mean(b < prior) >= 0.8


def test_aggressive_target_is_flagged(model):
    b = final_beliefs(model, "aggressive", 6, seed=4244, ego="constant")
    assert b.mean() > 0.8


def test_filter_accumulates_and_stays_within_floor_and_ceiling(model):
    cfg = model.config
    f = BeliefFilter(model)
    assert f.belief == pytest.approx(cfg.prior_malicious)
    speeding = ego_obs(other_speed=18.0, other_accel=0.0, other_to_conflict=30.0, own_to_conflict=25.0,
                       own_time_to_conflict=2.5, other_time_to_conflict=1.7)
    beliefs = [f.update(speeding) for _ in range(100)]
    assert beliefs[0] > cfg.prior_malicious
    assert all(b2 >= b1 - 1e-15 for b1, b2 in zip(beliefs, beliefs[1:]))  # same evidence: monotone
    assert beliefs[-1] == pytest.approx(cfg.belief_ceiling)
    braking = ego_obs(other_speed=6.0, other_accel=-3.0, other_to_conflict=15.0, own_to_conflict=20.0,
                      own_time_to_conflict=2.0, other_time_to_conflict=2.5)
    for _ in range(100):
        p = f.update(braking)
        assert cfg.belief_floor - 1e-12 <= p <= cfg.belief_ceiling + 1e-12
    assert p == pytest.approx(cfg.belief_floor)
    f.reset()
    assert f.belief == pytest.approx(cfg.prior_malicious) and f.steps == 0


def test_single_step_is_the_tempered_posterior(model):
    cfg = ToMConfig(evidence_weight=1.0)
    f = BeliefFilter(model.with_config(cfg), cfg)
    obs = ego_obs(other_speed=13.0, other_accel=1.0, other_to_conflict=30.0, own_to_conflict=25.0,
                  own_time_to_conflict=2.5, other_time_to_conflict=2.3)
    ev = model.evidence(obs)
    p = model.posterior(ev)
    if cfg.belief_floor < p < cfg.belief_ceiling:
        assert f.update(obs) == pytest.approx(p, abs=1e-12)


def test_absent_target_leaves_the_belief_unchanged(model):
    f = BeliefFilter(model)
    f.update(ego_obs(other_speed=18.0, other_to_conflict=30.0, own_to_conflict=25.0,
                     own_time_to_conflict=2.5, other_time_to_conflict=1.7))
    before = f.belief
    gone = ego_obs(other_speed=18.0, other_to_conflict=-40.0)
    gone[O.OTHER_PRESENT] = 0.0
    assert f.update(gone) == before and f.steps == 1


def test_switching_hmm_is_bounded_and_reverses_faster(model):
    fixed = BeliefFilter(model, model.config)
    hmm = BeliefFilter(model, model.config.replace(switch_prob=0.05))
    lawful = ego_obs(other_speed=6.0, other_accel=-3.0, other_to_conflict=15.0, own_to_conflict=20.0,
                     own_time_to_conflict=2.0, other_time_to_conflict=2.5)
    turning = ego_obs(other_speed=13.0, other_accel=3.0, other_to_conflict=12.0, own_to_conflict=14.0,
                      own_time_to_conflict=1.4, other_time_to_conflict=0.9)
    for _ in range(30):
        fixed.update(lawful), hmm.update(lawful)
    assert fixed.belief == pytest.approx(model.config.belief_floor)
    for _ in range(5):
        hmm.update(turning), fixed.update(turning)
    assert hmm.belief > fixed.belief + 0.05  # the HMM's prediction step pulls toward 0.5
    assert model.config.belief_floor <= hmm.belief < model.config.belief_ceiling


# -- evidence -----------------------------------------------------------------------

def test_evidence_bins_by_hand():
    cfg = ToMConfig()
    obs = ego_obs(other_speed=18.0, other_accel=3.0, other_to_conflict=30.0, own_to_conflict=25.0,
                  own_time_to_conflict=2.5, other_time_to_conflict=1.7)
    # 18/12 = 1.5 > 1.35 -> top speed bin; +3 -> top accel bin; 30 m in (25, 45]; not yielding; gap -0.8 s
    assert evidence(obs, cfg, 12.0) == (6, 4, 3, 0, 2)
    waiting = ego_obs(other_speed=0.0, other_accel=0.0, other_to_conflict=6.0, own_to_conflict=10.0,
                      own_time_to_conflict=1.0, other_time_to_conflict=100.0)
    assert evidence(waiting, cfg, 12.0) == (0, 2, 1, 1, 6)
    past = ego_obs(other_speed=12.0, other_accel=0.0, other_to_conflict=-3.0, own_to_conflict=10.0,
                   own_time_to_conflict=1.0, other_time_to_conflict=-1.0)
    assert evidence(past, cfg, 12.0) == (3, 2, 0, 0, cfg.cardinality["time_gap"] - 1)
    # the ego has cleared: braking is not yielding
    cleared = ego_obs(other_speed=8.0, other_accel=-2.0, other_to_conflict=10.0, own_to_conflict=-5.0,
                      own_time_to_conflict=-1.0, other_time_to_conflict=1.2)
    assert evidence(cleared, cfg, 12.0)[3] == 0


def test_evidence_states_are_within_the_cardinalities(history):
    card = ToMConfig().cardinality
    for n in tom.EVIDENCE_NODES:
        assert history[n].between(0, card[n] - 1).all()
    assert set(history[tom.LABEL]) == {0, 1}


# -- pgmpy reference vs the numpy table -------------------------------------------

def test_table_matches_variable_elimination_for_every_evidence_combination(model):
    table = model.posterior_table()
    worst = 0.0
    for ev in itertools.product(*(range(k) for k in model.shape)):
        ref = model.posterior_pgmpy(ev)
        worst = max(worst, abs(ref - table[ev]), abs(ref - model.posterior(ev)))
    assert worst < 1e-9


def test_naive_structure_also_matches_variable_elimination(history):
    m = fit(history, ToMConfig(structure="naive"))
    rng = np.random.default_rng(0)
    for _ in range(300):
        ev = tuple(int(rng.integers(k)) for k in m.shape)
        assert abs(m.posterior_pgmpy(ev) - m.posterior(ev)) < 1e-9


def test_unseen_states_keep_nonzero_probability(model):
    for c in model.cpds.values():
        assert (c.values > 0).all()
    assert np.isfinite(model.llr).all()


# -- files ----------------------------------------------------------------------------

def test_save_load_round_trips_exactly(model, tmp_path):
    path = model.save(tmp_path / "m.json")
    doc = json.loads(path.read_text())  # plain JSON
    assert doc["format"] == tom.FORMAT and doc["version"] == tom.VERSION
    assert doc["metadata"]["n_rows"] == model.metadata["n_rows"]
    assert doc["metadata"]["seed"] == TRAIN_SEED
    again = ToMModel.load(path)
    assert again.to_dict() == model.to_dict()
    assert again.config == model.config
    assert np.array_equal(again.llr, model.llr)
    for n, c in model.cpds.items():
        assert again.cpds[n].parents == c.parents
        assert np.array_equal(again.cpds[n].values, c.values)
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temp file


def _corrupt(doc, how):
    d = copy.deepcopy(doc)
    if how == "missing field":
        del d["cpds"]
    elif how == "wrong version":
        d["version"] = tom.VERSION + 1
    elif how == "wrong format":
        d["format"] = "something-else"
    elif how == "wrong shape":
        d["cpds"][1]["values"] = d["cpds"][1]["values"][:-1]
    elif how == "not summing to 1":
        d["cpds"][2]["values"][0][0] += 0.25
    elif how == "negative probability":
        v = d["cpds"][1]["values"]
        v[0][0], v[1][0] = -0.1, v[1][0] + v[0][0] + 0.1
    elif how == "bad config":
        d["config"]["epsilon"] = -1.0
    elif how == "unknown config field":
        d["config"]["epsilonn"] = 1.0
    elif how == "bins mismatch":
        d["config"]["accel_edges"] = [-1.0, 1.0]
    elif how == "wrong parents":
        d["cpds"][2]["parents"] = ["malicious"]
    elif how == "missing cpd":
        d["cpds"] = d["cpds"][:-1]
    elif how == "prior mismatch":
        d["cpds"][0]["values"] = [[0.3], [0.7]]
    return d


@pytest.mark.parametrize("how, message", [
    ("missing field", "missing field 'cpds'"),
    ("wrong version", "version"),
    ("wrong format", "format"),
    ("wrong shape", "shape"),
    ("not summing to 1", "sum to"),
    ("negative probability", "probabilities must lie in"),
    ("bad config", "epsilon"),
    ("unknown config field", "epsilonn"),
    ("bins mismatch", "nodes"),
    ("wrong parents", "parents"),
    ("missing cpd", "no table for"),
    ("prior mismatch", "prior_malicious"),
])
def test_corrupt_file_raises_a_clear_value_error(model, tmp_path, how, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_corrupt(model.to_dict(), how)))
    with pytest.raises(ValueError, match=message) as info:
        ToMModel.load(path)
    assert "bad.json" in str(info.value)


@pytest.mark.parametrize("text", ["{not json", "", "[1, 2, 3]", '{"format": "aseq-tom-model"}'])
def test_unreadable_file_raises_value_error(tmp_path, text):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="bad.json"):
        ToMModel.load(path)


def test_missing_file_raises_value_error(tmp_path):
    with pytest.raises(ValueError, match="cannot be read"):
        ToMModel.load(tmp_path / "nope.json")


def test_a_model_file_that_repeats_a_key_or_is_special_is_refused_naming_it(model, tmp_path):
    import os
    text = json.dumps(model.to_dict())
    path = tmp_path / "dup.json"
    path.write_text(text[:-1] + ', "metadata": {}}')
    with pytest.raises(ValueError, match=r"ToM model file '.*dup\.json': duplicate key 'metadata'"):
        ToMModel.load(path)
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match=r"ToM model file '.*pipe\.json' is a FIFO"):
        ToMModel.load(fifo)


def test_nan_in_file_is_rejected(model, tmp_path):
    text = json.dumps(model.to_dict()).replace('"values": [[', '"values": [[NaN, ', 1)
    path = tmp_path / "nan.json"
    path.write_text(text)
    with pytest.raises(ValueError):
        ToMModel.load(path)


# -- eq18 -----------------------------------------------------------------------------

def test_tom_reward_hand_computed_values():
    assert tom_reward(2.0, 0.5, 1.0) == pytest.approx(1.0 / (1.0 + math.e), abs=1e-15)  # sigmoid(-1)
    assert tom_reward(-3.0, 1.0, 0.5) == pytest.approx(1.0 / (1.0 + math.exp(-1.5)), abs=1e-15)
    assert tom_reward(3.0, 0.0, 1.0) == 0.5
    assert tom_reward(-6.0, 0.0, 2.0) == 0.5
    assert tom_reward(0.0, 0.9, 1.0) == 0.5


def test_tom_reward_monotone_in_belief():
    ps = np.linspace(0.0, 1.0, 41)
    up = [tom_reward(2.0, p, 1.0) for p in ps]
    down = [tom_reward(-2.0, p, 1.0) for p in ps]
    assert all(b < a for a, b in zip(up, up[1:]))  # accelerating: reward falls as P_malicious grows
    assert all(b > a for a, b in zip(down, down[1:]))  # braking: reward grows


def test_tom_reward_is_numerically_stable():
    assert tom_reward(1e308, 1.0, 1.0) == 0.0
    assert tom_reward(-1e308, 1.0, 1.0) == 1.0
    for a in (-1e6, -50.0, 50.0, 1e6):
        r = tom_reward(a, 1.0, 10.0)
        assert 0.0 <= r <= 1.0 and math.isfinite(r)


@pytest.mark.parametrize("args", [(1.0, 1.5, 1.0), (1.0, -0.1, 1.0), (1.0, float("nan"), 1.0),
                                  (1.0, 0.5, 0.0), (1.0, 0.5, -1.0), (float("inf"), 0.5, 1.0)])
def test_tom_reward_rejects_bad_inputs(args):
    with pytest.raises(ValueError):
        tom_reward(*args)


# -- order --------------------------------------------------------------------------

def test_order_zero_is_constant(model):
    b = make_belief(model, ToMConfig(order=0))
    assert isinstance(b, NoToM) and isinstance(b, BeliefModel) and b.order == 0
    obs = ego_obs(other_speed=18.0, other_accel=3.0, other_to_conflict=30.0)
    assert b.update(obs) == 0.0 and b.belief == 0.0
    assert {tom_reward(a, b.belief, 1.0) for a in (-6.0, 0.0, 3.0)} == {0.5}
    assert isinstance(make_belief(None, ToMConfig(order=0)), NoToM)


def test_order_one_is_the_filter(model):
    b = make_belief(model)
    assert isinstance(b, BeliefFilter) and isinstance(b, BeliefModel) and b.order == 1
    with pytest.raises(ValueError, match="needs a fitted"):
        make_belief(None, ToMConfig(order=1))


def test_filter_rejects_a_config_with_other_bins(model):
    with pytest.raises(ValueError, match="accel_edges"):
        BeliefFilter(model, ToMConfig(accel_edges=(-1.0, 1.0)))
    # runtime fields may differ
    BeliefFilter(model, ToMConfig(epsilon=3.0, evidence_weight=0.5, belief_floor=0.05))


# -- config -------------------------------------------------------------------------

@pytest.mark.parametrize("changes, field", [
    ({"order": 10}, "order"),
    ({"order": -1}, "order"),
    ({"epsilon": 0.0}, "epsilon"),
    ({"epsilon": -1.0}, "epsilon"),
    ({"prior_malicious": 1.0}, "prior_malicious"),
    ({"prior_malicious": 0.0}, "prior_malicious"),
    ({"belief_floor": 0.3, "prior_malicious": 0.2}, "prior_malicious"),
    ({"belief_ceiling": 1.0}, "belief_ceiling"),
    ({"belief_floor": 0.0}, "belief_floor"),
    ({"evidence_weight": 0.0}, "evidence_weight"),
    ({"switch_prob": 0.7}, "switch_prob"),
    ({"structure": "dense"}, "structure"),
    ({"prior_type": "MLE"}, "prior_type"),
    ({"accel_edges": (1.0, 0.0)}, "accel_edges"),
    ({"accel_edges": ()}, "accel_edges"),
    ({"speed_ratio_edges": (0.5, float("nan"))}, "speed_ratio_edges"),
    ({"time_gap_edges": (0.0, float("inf"))}, "time_gap_edges"),
    ({"order": 1.0}, "order"),
])
def test_config_rejects_bad_values(changes, field):
    with pytest.raises(ConfigError, match=field):
        ToMConfig(**changes)


def test_config_rejects_unknown_fields_and_round_trips():
    with pytest.raises(ConfigError, match="epsilonn"):
        ToMConfig.from_dict({"epsilonn": 1.0})
    cfg = ToMConfig(epsilon=2.0, structure="naive")
    assert ToMConfig.from_dict(cfg.to_dict()) == cfg
    units = {row[0]: row[2] for row in ToMConfig.describe()}
    assert units["epsilon"] == "1/(m/s^2)" and units["accel_edges"] == "m/s^2"
    assert all(row[3] for row in ToMConfig.describe())  # every field documented


# -- determinism, the default model and the CLI entry --------------------------------

def test_history_and_fit_are_deterministic_for_a_seed():
    a = generate_history(25, 3)
    b = generate_history(25, 3)
    assert a.equals(b)
    assert fit(a).to_dict() == fit(b).to_dict()
    c = generate_history(25, 4)
    assert not (len(a) == len(c) and a.equals(c))


def test_history_rejects_unknown_behaviors():
    with pytest.raises(ValueError, match="unknown name"):
        generate_history(2, 0, behaviors={"sneaky": 1.0})
    with pytest.raises(ValueError, match="n_episodes"):
        generate_history(0, 0)


def test_history_covers_the_labelled_variants(history):
    variants = set(history["variant"])
    assert {"lawful", "malicious", "aggressive"} <= variants
    assert any(v.startswith("malicious_") for v in variants)
    labels = history.groupby("variant")[tom.LABEL].first()
    assert labels["lawful"] == 0 and labels["aggressive"] == 1 and labels["malicious"] == 1


def test_default_model_caches_to_a_json_file(tmp_path):
    m1 = tom_fit.default_model(tmp_path, episodes=20, seed=5)
    files = list(tmp_path.glob("tom_default_*.json"))
    assert len(files) == 1
    tom_fit._MEMO.clear()
    m2 = tom_fit.default_model(tmp_path, episodes=20, seed=5)  # loaded from the file
    assert m2.to_dict() == m1.to_dict()
    m3 = tom_fit.default_model(tmp_path, episodes=20, seed=5, cfg=ToMConfig(epsilon=2.0))
    assert m3.config.epsilon == 2.0 and np.array_equal(m3.llr, m1.llr)
    files[0].write_text("{broken")
    tom_fit._MEMO.clear()
    m4 = tom_fit.default_model(tmp_path, episodes=20, seed=5)  # a damaged cache is refitted
    assert m4.to_dict() == m1.to_dict()


def test_fit_main_writes_a_model_and_reports_accuracy(tmp_path):
    out = tmp_path / "sub" / "tom.json"
    summary = tom_fit.fit_main(str(out), episodes=30, seed=1, holdout_episodes=15, progress=False)
    assert summary["file"] == str(out) and out.is_file()
    assert summary["episodes"] == 30 and summary["holdout_episodes"] == 15
    assert summary["rows"] > 0 and summary["holdout_rows"] > 0
    for k in ("step_accuracy", "filter_accuracy", "final_accuracy"):
        assert 0.5 < summary[k] <= 1.0
    loaded = ToMModel.load(out)
    assert loaded.metadata["holdout_episodes"] == 15


def test_held_out_accuracy_is_high(model):
    hold = generate_history(60, 2027)
    scores = tom.evaluate(model, hold)
    assert scores["step_accuracy"] > 0.9
    assert scores["final_accuracy"] > 0.9
