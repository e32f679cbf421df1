"""The ASEQ Q-learning agent: discretisation, eq20, checkpoints, learning."""

import json

import numpy as np
import pytest

from agents.aseq import (
    CheckpointError,
    DiscretisationConfig,
    Discretiser,
    QLearningConfig,
    QTable,
    load_checkpoint,
    save_checkpoint,
)
from agents.aseq_agent import AgentConfig
from aseq_marl.model.config import ConfigError
from aseq_marl.runs import RunError
from aseq_marl.training import load_policy, train
from aseq_marl.training import make_learner as Learner
from envs import observation as O
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, TargetInit, load_scenarios

_obs = O.make


KINEMATIC = DiscretisationConfig(scheme="kinematic")


def test_discretiser_separates_stopped_target_from_far_one():
    d = Discretiser(KINEMATIC, tom_order=1, n_actions=10)
    far = _obs(own_time_to_conflict=3.0, other_time_to_conflict=100.0, other_speed=5.0, own_speed=10.0)
    stopped = _obs(own_time_to_conflict=3.0, other_time_to_conflict=100.0, other_speed=0.0, own_speed=10.0)
    assert d.index(far) != d.index(stopped)


def test_discretiser_uses_previous_action_and_belief():
    d = Discretiser(KINEMATIC, tom_order=1, n_actions=10)
    base = dict(own_time_to_conflict=2.0, other_time_to_conflict=2.2, other_speed=12.0, own_speed=10.0)
    assert d.index(_obs(own_accel=0.0, **base)) != d.index(_obs(own_accel=-3.0, **base))
    assert d.index(_obs(**base), 0.1) != d.index(_obs(**base), 0.9)
    d0 = Discretiser(KINEMATIC, tom_order=0, n_actions=10)
    assert d0.index(_obs(**base), 0.1) == d0.index(_obs(**base), 0.9)


@pytest.mark.parametrize("scheme", ["kinematic", "margins"])
def test_discretiser_indices_in_range(scheme):
    from agents.margins import MarginGeometry
    from envs.world import IntersectionWorld
    d = Discretiser(DiscretisationConfig(scheme=scheme), tom_order=1, n_actions=10,
                    geometry=MarginGeometry.from_world(IntersectionWorld()))
    rng = np.random.default_rng(0)
    for _ in range(2000):
        o = rng.uniform(-5, 120, O.SIZE).astype(np.float32)
        o[O.OTHER_PRESENT] = rng.integers(2)
        assert 0 <= d.index(o, rng.random()) < d.n_states


def test_q_update_is_eq20():
    cfg = QLearningConfig(alpha=0.5, gamma=0.9, alpha_schedule="constant")
    t = QTable(3, 2, cfg, np.random.default_rng(0))
    t.q[1] = [1.0, 2.0]
    t.update(0, 1, r=1.0, s_next=1, terminal=False)
    assert t.q[0, 1] == pytest.approx(0.5 * (1.0 + 0.9 * 2.0))
    t.update(0, 0, r=-4.0, s_next=1, terminal=True)
    assert t.q[0, 0] == pytest.approx(-2.0)


def test_epsilon_decays_linearly():
    t = QTable(1, 2, QLearningConfig(episodes=100, epsilon_start=1.0, epsilon_end=0.0, epsilon_decay_fraction=0.5),
               np.random.default_rng(0))
    assert t.epsilon(0) == 1.0 and t.epsilon(25) == pytest.approx(0.5) and t.epsilon(80) == 0.0


def test_discretisation_rejects_unsorted_edges():
    with pytest.raises(ConfigError, match="time_edges_s"):
        DiscretisationConfig(time_edges_s=(2.0, 1.0))


@pytest.mark.parametrize("edges,match", [
    ([], r"time_edges_s must have at least one edge, got \[\]"),
    (list(range(100_000)), r"time_edges_s must have at most 256 entries, got 100000"),
])
def test_empty_and_absurd_edge_lists_are_refused_naming_the_field(edges, match):
    """Both used to train the default table: the margin scheme does not read time_edges_s."""
    for scheme in ("margins", "kinematic"):
        with pytest.raises(ConfigError, match=match):
            DiscretisationConfig.from_dict({"scheme": scheme, "time_edges_s": edges})


def test_the_state_count_is_bounded_naming_the_edge_lists():
    many = [float(i) for i in range(200)]
    with pytest.raises(ConfigError, match=r"gives [\d,]+ states .* more than the 1,000,000 allowed; .*time_edges_s \(200"):
        DiscretisationConfig(scheme="kinematic", time_edges_s=many, speed_edges_mps=many)
    assert Discretiser(DiscretisationConfig(), 1, 19, _geometry()).n_states == 11 * 10 * 7 * 19 * 2  # case C


def _geometry():
    from agents.margins import MarginGeometry
    return MarginGeometry.from_world(IntersectionEnv().world)


@pytest.mark.parametrize("data,field,why", [
    ({"time_edges_s": [1.0, 2.0]}, "time_edges_s", "scheme = 'margins'"),
    ({"gap_edges_s": [0.0]}, "gap_edges_s", "scheme = 'margins'"),
    ({"ego_feature": "distance"}, "ego_feature", "scheme = 'margins'"),
    ({"scheme": "kinematic", "go_edges_s": [0.0]}, "go_edges_s", "scheme = 'kinematic'"),
    ({"scheme": "kinematic", "distance_edges_m": [5.0]}, "distance_edges_m", "ego_feature = 'time'"),
    ({"scheme": "kinematic", "gap_edges_s": [0.0]}, "gap_edges_s", "target_feature = 'time'"),
    ({"scheme": "kinematic", "ego_feature": "distance", "target_feature": "gap", "time_edges_s": [1.0]},
     "time_edges_s", "ego_feature = 'distance' and target_feature = 'gap'"),
])
def test_a_discretisation_field_the_scheme_does_not_read_is_refused(data, field, why):
    with pytest.raises(ConfigError, match=rf"DiscretisationConfig\.{field} has no effect with {why}"):
        AgentConfig.from_dict({"discretisation": data})


def test_the_fields_a_scheme_reads_are_accepted():
    d = DiscretisationConfig.from_dict({"scheme": "kinematic", "time_edges_s": [1.0, 2.0], "target_feature": "gap",
                                        "gap_edges_s": [-1.0, 1.0]})
    assert d.time_edges_s == (1.0, 2.0) and d.gap_edges_s == (-1.0, 1.0)
    assert DiscretisationConfig.from_dict({"go_edges_s": [0.0, 1.0]}).go_edges_s == (0.0, 1.0)


@pytest.mark.parametrize("data,field", [
    ({"alpha": 0.3}, "alpha"),
    ({"alpha_schedule": "constant", "alpha_min": 0.05}, "alpha_min"),
    ({"validate_every": 0, "validation_scenarios": 50}, "validation_scenarios"),
])
def test_a_qlearning_field_without_effect_is_refused(data, field):
    with pytest.raises(ConfigError, match=rf"QLearningConfig\.{field} has no effect"):
        QLearningConfig.from_dict(data)
    assert QLearningConfig.from_dict({"alpha_schedule": "constant", "alpha": 0.3}).alpha == 0.3


def test_load_checkpoint_refuses_a_fifo_unread(tmp_path):
    import os
    fifo = tmp_path / "checkpoint.npz"
    os.mkfifo(fifo)
    with pytest.raises(CheckpointError, match="is a FIFO"):
        load_checkpoint(fifo)


def test_a_checkpoint_whose_metadata_repeats_a_key_is_refused(tmp_path):
    path = tmp_path / "ck.npz"
    meta = b'{"format": "aseq-qtable", "version": 1, "shape": [1, 2], "version": 2}'
    np.savez(path, q=np.zeros((1, 2)), meta=np.frombuffer(meta, dtype=np.uint8))
    with pytest.raises(CheckpointError, match="duplicate key 'version'"):
        load_checkpoint(path)


def test_agent_config_rejects_unknown_field():
    with pytest.raises(ConfigError, match="unknown config field 'alpah'"):
        AgentConfig.from_dict({"qlearning": {"alpah": 0.1}})


# -- checkpoints ---------------------------------------------------------------

def test_checkpoint_round_trip(tmp_path):
    q = np.arange(12, dtype=np.float64).reshape(3, 4)
    save_checkpoint(tmp_path / "c.npz", q, {"seed": 3})
    q2, meta = load_checkpoint(tmp_path / "c.npz")
    assert np.array_equal(q, q2) and meta["seed"] == 3
    assert not list(tmp_path.glob("*.tmp"))


def test_corrupt_checkpoint_is_rejected(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip file at all")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(p)


def test_checkpoint_with_pickled_object_is_rejected(tmp_path):
    p = tmp_path / "obj.npz"
    np.savez(p, q=np.array([{"a": 1}], dtype=object), meta=np.frombuffer(b"{}", dtype=np.uint8))
    with pytest.raises(CheckpointError):
        load_checkpoint(p)


def test_checkpoint_of_other_format_or_version(tmp_path):
    q = np.zeros((2, 2))
    save_checkpoint(tmp_path / "c.npz", q, {})
    _, meta = load_checkpoint(tmp_path / "c.npz")
    meta["version"] = 99
    np.savez(tmp_path / "v.npz", q=q, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(tmp_path / "v.npz")
    meta["version"], meta["format"] = 1, "something-else"
    np.savez(tmp_path / "f.npz", q=q, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(tmp_path / "f.npz")


def _tiny_cfg(ablation="B", episodes=250):
    cfg = AgentConfig(ablation=ablation)
    return cfg.replace(qlearning=cfg.qlearning.replace(episodes=episodes, alpha=0.3))


def test_checkpoint_from_another_action_set_is_rejected(tmp_path):
    cfg = _tiny_cfg(episodes=2)
    train(cfg, seed=0, out_dir=tmp_path / "run", progress=False, scenarios=load_scenarios("paper")[:1])
    other = cfg.env.world.ego.replace(actions=cfg.env.world.ego.actions.replace(a_min=-4.0))
    env = IntersectionEnv(config=cfg.env.replace(world=cfg.env.world.replace(ego=other)))
    with pytest.raises(CheckpointError, match="actions"):
        load_policy(tmp_path / "run", env)


def test_mismatched_table_shape_is_rejected(tmp_path):
    cfg = _tiny_cfg()
    env = IntersectionEnv()
    with pytest.raises(CheckpointError, match="shape"):
        Learner(cfg, env, seed=0, q=np.zeros((3, 10)))


# -- learning -------------------------------------------------------------------

def _greedy_return(learner, n=3):
    return np.mean([learner.episode(epsilon=0.0, learn=False)["return"] for _ in range(n)])


def test_small_budget_learning_beats_untrained_policy():
    """400 episodes on a short approach with a lawful target: the greedy
    policy learns to cross, where the untrained (all-zero table, ties -> strongest
    brake) one stops and times out."""
    sc = [Scenario("short", EgoInit(15.0, 8.0), TargetInit(60.0, 10.0, behavior="lawful"), duration_s=6.0)]
    cfg = _tiny_cfg("B", episodes=400)
    env = IntersectionEnv(scenarios=sc, config=cfg.env)
    untrained = Learner(cfg, env, seed=0)
    before = _greedy_return(untrained)
    res = train(cfg, seed=0, progress=False, scenarios=sc)
    trained = Learner(cfg, IntersectionEnv(scenarios=sc, config=cfg.env), seed=0, q=res.q)
    after = trained.episode(epsilon=0.0, learn=False)
    assert after["return"] > before + 1.0
    assert after["cleared"] and not after["collided"]


@pytest.mark.parametrize("seed", [0, 1])
def test_small_budget_learning_avoids_a_malicious_target(seed):
    """150 episodes of full ASEQ (case C) against a malicious target that arrives
    with the ego: holding speed collides; the untrained table (ties -> strongest
    brake) stops and times out; the trained greedy policy crosses safely and
    earns more."""
    from agents.scripted import make_ego_policy
    from aseq_marl.episode import run_episode
    sc = [Scenario("conflict", EgoInit(20.0, 10.0), TargetInit(26.4, 13.2, behavior="malicious"), duration_s=8.0)]
    cfg = AgentConfig(ablation="C")
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=150, alpha=0.3, validate_every=0))
    env = IntersectionEnv(scenarios=sc, config=cfg.env)
    const = run_episode(env, {"ego": make_ego_policy("constant", env.accelerations("ego"))}, seed=0)
    assert const.collided  # a real conflict
    before = Learner(cfg, env, seed=0).episode(epsilon=0.0, learn=False)
    assert not before["cleared"] and not before["collided"]
    res = train(cfg, seed=seed, progress=False, scenarios=sc)
    after = Learner(cfg, IntersectionEnv(scenarios=sc, config=cfg.env), seed=0, q=res.q).episode(epsilon=0.0, learn=False)
    assert after["cleared"] and not after["collided"]
    assert after["return"] > before["return"] + 10.0


def test_small_budget_learning_on_the_roundabout():
    """The same learner, unchanged, on the roundabout world (config world.layout): 150 episodes
    of full ASEQ against a malicious target that reaches the ring's merge point with the ego.
    The ego's way through the ring is longer (53 m from the start to clear, 27 m at the
    intersection) and this budget is enough for some seeds only: seed 1 learns it (training is
    deterministic), seed 0 still waits at 300 episodes. On the paper's instant actuator and
    action grid, one decision per step commanded at once, the paper's raw shaping and no shield: with the default jerk-limited actuator,
    3-step decisions and the jerk cost, 800 episodes of this one scenario were not enough
    (seeds 0, 1: it still collides) — the default budget is 12,000 on the random suite."""
    from agents.scripted import make_ego_policy
    from aseq_marl.episode import run_episode
    sc = [Scenario("conflict", EgoInit(20.0, 10.0), TargetInit(26.4, 13.2, behavior="malicious"), duration_s=12.0)]
    cfg = AgentConfig(ablation="C")
    w = cfg.env.world
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=150, alpha=0.3, validate_every=0, decision_steps=1,
                                                      command_jerk_mps3=None),
                      reward=cfg.reward.replace(jerk_cost=0.0, step_cost=0.0),
                      discretisation=cfg.discretisation.replace(accel_edges_mps2=(-2.5, -0.5, 0.5)),
                      shield=cfg.shield.replace(enabled=False),
                      env=cfg.env.replace(world=w.replace(layout="roundabout", ego=w.ego.replace(
                          jerk_limit_mps3=None, actions=w.ego.actions.replace(step=1.0)))))
    env = IntersectionEnv(scenarios=sc, config=cfg.env)
    assert env.metadata["name"] == "roundabout_v0"
    assert run_episode(env, {"ego": make_ego_policy("constant", env.accelerations("ego"))}, seed=0).collided
    before = Learner(cfg, env, seed=0).episode(epsilon=0.0, learn=False)
    assert not before["cleared"] and not before["collided"]
    res = train(cfg, seed=1, progress=False, scenarios=sc)
    after = Learner(cfg, IntersectionEnv(scenarios=sc, config=cfg.env), seed=0, q=res.q).episode(epsilon=0.0, learn=False)
    assert after["cleared"] and not after["collided"]
    assert after["return"] > before["return"] + 10.0


def test_training_is_reproducible():
    sc = load_scenarios("paper")[:1]
    cfg = _tiny_cfg("A", episodes=20)
    r1 = train(cfg, seed=5, progress=False, scenarios=sc)
    r2 = train(cfg, seed=5, progress=False, scenarios=sc)
    assert np.array_equal(r1.q, r2.q)


def test_resume_continues_from_checkpoint(tmp_path):
    sc = load_scenarios("paper")[:1]
    cfg = _tiny_cfg("A", episodes=10)
    train(cfg, seed=1, out_dir=tmp_path / "a", progress=False, scenarios=sc)
    cfg2 = cfg.replace(qlearning=cfg.qlearning.replace(episodes=15))
    with pytest.raises(RunError, match=r"qlearning.episodes \(run: 10, now: 15\)"):  # a longer budget is a change
        train(cfg2, seed=1, out_dir=tmp_path / "b", progress=False, scenarios=sc, resume=tmp_path / "a" / "checkpoint.npz")
    res = train(cfg2, seed=1, out_dir=tmp_path / "b", progress=False, scenarios=sc, resume=tmp_path / "a" / "checkpoint.npz",
                force=True)
    assert [c["episode"] for c in res.curve] == list(range(10, 15))
    for f in ("checkpoint.npz", "config.json", "learning_curve.csv", "learning_curve.png"):
        assert (tmp_path / "b" / f).is_file()


def test_plateau_episode_finds_the_knee():
    from aseq_marl.training import plateau_episode
    rng = np.random.default_rng(0)
    x = np.arange(6000)
    curve = -60 + 50 * np.minimum(x / 3000, 1.0) + rng.normal(0, 3, x.size)
    ep = plateau_episode(list(curve))
    assert 2600 <= ep <= 3400
    assert plateau_episode([1.0] * 2000) is None


def test_gap_feature_bins_the_arrival_gap():
    d = Discretiser(DiscretisationConfig(scheme="kinematic", target_feature="gap"), tom_order=0, n_actions=10)
    same = dict(own_speed=10.0, own_to_conflict=20.0, own_time_to_conflict=2.0, other_speed=12.0)
    close = d.index(_obs(other_time_to_conflict=2.2, **same))
    late = d.index(_obs(other_time_to_conflict=4.5, **same))
    also_close = d.index(_obs(other_time_to_conflict=2.3, **same))
    assert close == also_close and close != late


def test_visit_count_learning_rate_averages_returns():
    cfg = QLearningConfig(alpha_schedule="visits", alpha_power=1.0, alpha_min=0.0)
    t = QTable(1, 1, cfg, np.random.default_rng(0))
    for r in (1.0, 2.0, 6.0):
        t.update(0, 0, r, 0, terminal=True)
    assert t.q[0, 0] == pytest.approx(3.0)  # n^-1 steps give the sample mean


def test_validation_selects_the_best_scored_table(tmp_path):
    sc = load_scenarios("paper")[:1]
    cfg = _tiny_cfg("A", episodes=6)
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(validate_every=3, validation_scenarios=4))
    res = train(cfg, seed=0, out_dir=tmp_path / "r", progress=False, scenarios=sc)
    assert [v["episode"] for v in res.validations] == [3, 6]
    w = cfg.qlearning.validation_collision_weight
    scores = [(w * v["collisions"] + v["timeouts"], v["mean_steps_to_cross"]) for v in res.validations]
    assert res.selected_episode == [3, 6][scores.index(min(scores))]
    assert (tmp_path / "r" / "checkpoint_last.npz").is_file()
    q_last, _ = load_checkpoint(tmp_path / "r" / "checkpoint_last.npz")
    assert np.array_equal(q_last, res.last_q)


def test_lambda_return_update_reaches_the_first_step_in_one_episode():
    """A penalty at the end of a 3-step chain: with λ = 1 the first decision gets
    the discounted Monte-Carlo return at once; one-step Q-learning (λ = 0) applied
    backwards bootstraps from the already-updated successors."""
    cfg = QLearningConfig(alpha=1.0, gamma=0.9)
    chain = [(0, 0, -1.0, 1, False, 0.9), (1, 0, -1.0, 2, False, 0.9), (2, 0, -100.0, 2, True, 0.9)]
    t1 = QTable(3, 2, cfg, np.random.default_rng(0))
    t1.update_episode(chain, lam=1.0)
    assert t1.q[2, 0] == pytest.approx(-100.0)
    assert t1.q[0, 0] == pytest.approx(-1.0 + 0.9 * (-1.0 + 0.9 * -100.0))
    # λ = 0 bootstraps from max_a Q(s', a); the untried action 1 still reads 0
    t0 = QTable(3, 2, cfg, np.random.default_rng(0))
    t0.update_episode(chain, lam=0.0)
    assert t0.q[1, 0] == pytest.approx(-1.0) and t0.q[0, 0] == pytest.approx(-1.0)
    # λ in between mixes the two
    th = QTable(3, 2, cfg, np.random.default_rng(0))
    th.update_episode(chain, lam=0.5)
    assert t1.q[0, 0] < th.q[0, 0] < t0.q[0, 0]


def test_outcome_only_episodes_skip_the_reward_but_not_the_outcome():
    sc = load_scenarios("paper")[:1]
    cfg = _tiny_cfg("C", episodes=1)
    env = IntersectionEnv(scenarios=sc, config=cfg.env)
    learner = Learner(cfg, env, seed=0)
    full = learner.episode(0.0, learn=False)
    bare = learner.episode(0.0, learn=False, rewards=False)
    assert bare["return_raw"] == 0.0 and full["return_raw"] > 0.0
    assert (bare["steps"], bare["collided"], bare["cleared"]) == (full["steps"], full["collided"], full["cleared"])
    with pytest.raises(ValueError, match="needs the rewards"):
        learner.episode(0.0, learn=True, rewards=False)


def test_checkpoint_of_an_older_config_schema_keeps_its_meaning(tmp_path):
    """A schema-1 checkpoint predates the margin state: its missing fields read as
    what that code did (kinematic bins), not as today's defaults."""
    from agents.aseq_agent import check_compatible, checkpoint_meta
    cfg = _tiny_cfg("C", episodes=1)
    meta = checkpoint_meta(cfg, seed=0, episodes_done=1)
    old = json.loads(json.dumps(meta))
    del old["config_schema"]
    del old["config"]["discretisation"]["scheme"]
    del old["config"]["qlearning"]["trace_lambda"]
    saved = check_compatible(old)
    assert saved.discretisation.scheme == "kinematic" and saved.qlearning.trace_lambda == 0.0
    assert check_compatible(meta).discretisation.scheme == cfg.discretisation.scheme
    meta["config_schema"] = 99
    with pytest.raises(CheckpointError, match="schema 99"):
        check_compatible(meta)


def test_greedy_takes_an_untried_action_and_breaks_ties_towards_the_hardest_brake():
    """Q starts at 0 and every shaped reward is negative, so an action never tried in a state is
    its greedy maximum; ties go to the lowest index, the hardest brake among the reachable ones
    (docs/model.md, "what the table does where it knows nothing": this protects against feints)."""
    t = QTable(2, 5, QLearningConfig(), np.random.default_rng(0))
    t.q[0] = [-3.0, 0.0, -1.0, 0.0, -2.0]  # actions 1 and 3 untried
    assert t.greedy(0) == 1
    reachable = np.array([False, False, True, True, True])
    assert t.greedy(0, reachable) == 3  # the only untried reachable action
    t.q[1] = 0.0  # a state never visited: the hardest reachable brake
    assert t.greedy(1, reachable) == 2
    assert t.act(1, epsilon=0.0, mask=reachable) == 2


def test_a_checkpoint_from_before_the_planner_commands_its_decisions_at_once():
    """Schema 5 predates qlearning.command_jerk_mps3: such a checkpoint plays as it was trained."""
    from agents.aseq_agent import check_compatible, checkpoint_meta
    meta = checkpoint_meta(_tiny_cfg("C", episodes=1), seed=0, episodes_done=1)
    assert check_compatible(meta).qlearning.command_jerk_mps3 == 5.0
    old = json.loads(json.dumps(meta))
    old["config_schema"] = 5
    del old["config"]["qlearning"]["command_jerk_mps3"]
    assert check_compatible(old).qlearning.command_jerk_mps3 is None
