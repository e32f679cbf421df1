"""The learned target's policy, table state, speed cap, replay and checkpoint (agents/learned_target.py)."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from agents.aseq import CheckpointError, DiscretisationConfig, Discretiser, save_checkpoint
from agents.learned_target import (
    LearnedTarget,
    LearnedTargetConfig,
    ReplayTarget,
    TargetLearner,
    learned_behavior,
    load_target,
    save_target,
)
from aseq_marl.model.config import ConfigError
from envs import observation as O

ACC = tuple(float(a) for a in range(-6, 4))


@pytest.mark.parametrize("disc", [
    DiscretisationConfig(scheme="kinematic", ego_feature="distance", target_feature="gap"),
    DiscretisationConfig(scheme="kinematic", ego_feature="time", target_feature="time"),
])
def test_index_batch_equals_index_row_by_row(disc, random_obs):
    rng = np.random.default_rng(0)
    obs = random_obs(rng, 500)
    belief = rng.uniform(0, 1, 500)
    for order in (0, 1):
        d = Discretiser(disc, order, len(ACC))
        want = [d.index(o, float(b)) for o, b in zip(obs, belief)]
        assert d.index_batch(obs, belief).tolist() == want


def _target(seed=0, cfg=None):
    cfg = cfg or LearnedTargetConfig()
    d = Discretiser(cfg.discretisation, 0, len(ACC))
    q = np.random.default_rng(seed).normal(size=(d.n_states, len(ACC)))
    return LearnedTarget(q, cfg, ACC, 0.1)


def test_greedy_policy_is_deterministic_stateless_and_batched(random_obs):
    pol = _target()
    obs = random_obs(np.random.default_rng(1), 300)
    one = [pol.act(o) for o in obs]
    assert pol.act_batch(obs).tolist() == one
    # any order, any number of times: the same answers (no hidden state)
    perm = np.random.default_rng(2).permutation(len(obs))
    assert pol.act_batch(obs[perm]).tolist() == [one[k] for k in perm]
    pol.reset(5)
    assert [pol.act(o) for o in obs] == one


def test_speed_cap_is_kept(random_obs):
    cfg = LearnedTargetConfig(max_speed_mps=15.0)
    d = Discretiser(cfg.discretisation, 0, len(ACC))
    q = np.zeros((d.n_states, len(ACC)))
    q[:, -1] = 10.0  # it wants full throttle everywhere
    pol = LearnedTarget(q, cfg, ACC, 0.1)
    obs = random_obs(np.random.default_rng(3), 400)
    acts = np.asarray(ACC)[pol.act_batch(obs)]
    v = obs[:, O.OWN_SPEED].astype(float)
    assert np.all((acts <= 0) | (v + 0.1 * acts <= 15.0 + 1e-9))
    assert (acts == 3.0).any()  # where the cap allows it, it takes what it wants
    learner = TargetLearner(cfg, ACC, np.random.default_rng(0), 0.1, q=q)
    learner.epsilon = 1.0  # exploring draws only allowed actions too
    a = np.asarray(ACC)[[learner.act(o) for o in obs]]
    assert np.all((a <= 0) | (v + 0.1 * a <= 15.0 + 1e-9))


def test_the_margin_scheme_is_refused_for_a_target():
    with pytest.raises(ConfigError, match="discretisation"):
        LearnedTargetConfig(discretisation=DiscretisationConfig(scheme="margins"))


def test_learner_update_moves_values_towards_the_terminal_reward(random_obs):
    cfg = LearnedTargetConfig()
    learner = TargetLearner(cfg, ACC, np.random.default_rng(0), 0.1)
    obs = random_obs(np.random.default_rng(4), 5)
    learner.epsilon = 0.0
    for o in obs:
        learner.act(o)
    s, a = learner.states[-1], learner.actions[-1]
    learner.learn([0.0] * 5, 1.0)
    assert learner.table.q[s, a] > 0


def test_replay_reproduces_and_detects_ambiguity():
    obs = np.zeros((4, O.SIZE))
    obs[:, O.OWN_TO_CONFLICT] = [30.0, 29.0, 28.0, 27.0]
    obs[:, O.OWN_SPEED] = 10.0
    r = ReplayTarget(obs, [1, 2, 3, 4], ACC)
    assert not r.ambiguous
    assert r.act_batch(obs[::-1]).tolist() == [4, 3, 2, 1]
    off = obs[:1].copy()
    off[0, O.OWN_TO_CONFLICT] = 5.0  # past the recording: holds its speed
    assert r.act(off[0]) == ACC.index(0.0)
    rest = np.zeros((3, O.SIZE))
    rest[:, O.OWN_TO_CONFLICT] = 10.0  # stopped in one place, then leaving
    assert ReplayTarget(rest, [6, 6, 9], ACC).ambiguous
    assert not ReplayTarget(rest, [6, 6, 6], ACC).ambiguous


def test_checkpoint_roundtrip_and_rejections(tmp_path, random_obs):
    pol = _target(3)
    path = save_target(tmp_path / "t", pol.q, pol.cfg, ACC, 0.1, generation=1)
    assert path == tmp_path / "t" / "checkpoint.npz"
    q, cfg, meta = load_target(tmp_path / "t")
    assert np.array_equal(q, pol.q) and cfg == pol.cfg and meta["generation"] == 1
    again = learned_behavior(ACC, str(tmp_path / "t"))
    obs = random_obs(np.random.default_rng(5), 50)
    assert again.act_batch(obs).tolist() == pol.act_batch(obs).tolist()
    with pytest.raises(ValueError, match="trained with actions"):
        learned_behavior((-3.0, 0.0, 3.0), str(path))
    with pytest.raises(CheckpointError, match="does not exist"):
        load_target(tmp_path / "missing.npz")
    # an edited file fails its checksum (rewrite the metadata with another speed cap)
    with zipfile.ZipFile(path) as z:
        arrays = {n: z.read(n) for n in z.namelist()}
    meta_arr = np.load(path)["meta"]
    m = json.loads(bytes(meta_arr).decode())
    m["target_config"]["max_speed_mps"] = 25.0
    bad = tmp_path / "edited.npz"
    np.savez(bad, q=np.load(path)["q"], meta=np.frombuffer(json.dumps(m).encode(), dtype=np.uint8))
    assert arrays  # the original was a zip of arrays
    with pytest.raises(CheckpointError, match="checksum") as e:
        load_target(bad)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_target(junk)
    # an ego's table (no role) is not a target
    ego = save_checkpoint(tmp_path / "ego.npz", np.zeros((4, 10)), {"config": {}})
    with pytest.raises(CheckpointError, match="not a learned target"):
        load_target(ego)


def test_config_round_trips_through_a_checkpoint(tmp_path):
    cfg = replace(LearnedTargetConfig(), objective="payoff", max_speed_mps=14.0)
    pol = _target(0, cfg)
    save_target(tmp_path / "x.npz", pol.q, cfg, ACC, 0.1)
    assert load_target(tmp_path / "x.npz")[1] == cfg
