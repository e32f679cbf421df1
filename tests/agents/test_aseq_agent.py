"""The ASEQ agent (agents.aseq_agent): one player of a table, the ablation mapping, config files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.aseq_agent import ABLATIONS, AgentConfig, ASEQPolicy, check_compatible, checkpoint_meta, upgrade_config
from aseq_marl.episode import run_episode
from aseq_marl.experiments import run_suite
from aseq_marl.model.config import ConfigError
from aseq_marl.training import make_learner, train
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, TargetInit, load_scenarios


def _recording(env, log: list):
    step = env.step

    def wrapped(actions):
        log.append(int(actions["ego"]))
        return step(actions)

    env.step = wrapped


@pytest.mark.parametrize("decision_steps", [1, 2])
def test_training_greedy_play_and_eval_play_choose_identical_actions(tmp_path, decision_steps):
    """A tiny table trained on a conflict, then played greedily by the training loop
    (Learner.episode) and by 'aseq eval' (run_suite on the run directory): same actions,
    step by step, on every scenario — one piece of code plays a table."""
    train_sc = [Scenario("conflict", EgoInit(20.0, 10.0), TargetInit(26.4, 13.2, behavior="malicious"), duration_s=8.0)]
    cfg = AgentConfig(ablation="C")
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=120, alpha=0.3, validate_every=0,
                                                      decision_steps=decision_steps))
    train(cfg, seed=0, out_dir=tmp_path / "run", progress=False, scenarios=train_sc)
    suite = load_scenarios("paper") + train_sc
    logs, _ = run_suite(str(tmp_path / "run"), suite, seed=0)
    res_q = np.load(tmp_path / "run" / "checkpoint.npz")["q"]
    env = IntersectionEnv(scenarios=suite, config=cfg.env)
    learner = make_learner(cfg, env, seed=0, q=res_q)
    moved = 0
    for sc, log in zip(suite, logs):
        actions: list[int] = []
        _recording(env, actions)
        learner.episode(epsilon=0.0, learn=False, seed=0, scenario=sc.name)
        del env.step
        played = [int(a) for a in log.actions["ego"] if a >= 0]
        assert actions == played, sc.name
        moved += len(set(actions)) > 1
    assert moved, "the table should do more than one thing somewhere"


def test_each_ablation_sets_its_fields():
    for name, ab in ABLATIONS.items():
        cfg = AgentConfig(ablation=name)
        assert cfg.tom.order == ab.tom_order
        assert cfg.env.standard.adaptive_weights is ab.adaptive_weights


def test_a_field_that_conflicts_with_the_ablation_is_rejected():
    with pytest.raises(ConfigError, match=r"tom.order = 1 conflicts with ablation 'A'"):
        AgentConfig.from_dict({"ablation": "A", "tom": {"order": 1}})
    with pytest.raises(ConfigError, match=r"tom.order = 0 conflicts with ablation 'C'"):
        AgentConfig.from_dict({"ablation": "C", "tom": {"order": 0}})
    with pytest.raises(ConfigError, match=r"adaptive_weights = True conflicts with ablation 'A'"):
        AgentConfig.from_dict({"ablation": "A", "env": {"standard": {"adaptive_weights": True}}})
    # consistent explicit values are fine
    assert AgentConfig.from_dict({"ablation": "B", "tom": {"order": 0}}).tom.order == 0


def test_switching_ablation_resets_only_what_the_old_one_set():
    c = AgentConfig(ablation="C")
    a = c.with_ablation("A")
    assert (a.ablation, a.tom.order, a.env.standard.adaptive_weights) == ("A", 0, False)
    assert a.with_ablation("C") == c


def test_a_runs_config_json_is_accepted_back(tmp_path):
    cfg = AgentConfig(ablation="A")
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=3, validate_every=0))
    train(cfg, seed=4, out_dir=tmp_path / "run", progress=False, scenarios=load_scenarios("paper")[:1])
    doc = json.loads((tmp_path / "run" / "config.json").read_text())
    assert AgentConfig.from_file_dict(doc) == cfg
    assert AgentConfig.from_file_dict(doc["agent"]) == cfg
    with pytest.raises(ConfigError, match="JSON object"):
        AgentConfig.from_file_dict(None)


def test_schema_2_checkpoints_keep_their_meaning():
    """Before schema 3, tom.order and adaptive_weights were overridden by the ablation
    whatever they said (order 1 was saved for every case): they are dropped on upgrade."""
    cfg = AgentConfig(ablation="A")
    meta = checkpoint_meta(cfg, seed=0, episodes_done=1)
    old = json.loads(json.dumps(meta))
    old["config_schema"] = 2
    old["config"]["tom"]["order"] = 1
    old["config"]["env"]["standard"]["adaptive_weights"] = True
    assert check_compatible(old) == cfg
    assert "order" not in upgrade_config(old["config"], 2)["tom"]


def test_schema_3_checkpoints_keep_the_margins_they_were_trained_with():
    """Before schema 4 the margins assumed a target holding its speed: a checkpoint without
    discretisation.target_motion loads as 'speed', not today's 'accel' (same table shape,
    other states)."""
    meta = checkpoint_meta(AgentConfig(), seed=0, episodes_done=1)
    old = json.loads(json.dumps(meta))
    old["config_schema"] = 3
    del old["config"]["discretisation"]["target_motion"]
    assert AgentConfig().discretisation.target_motion == "accel"
    assert check_compatible(old).discretisation.target_motion == "speed"
    assert check_compatible(meta).discretisation.target_motion == "accel"


@pytest.mark.slow
def test_a_longer_run_learns_the_random_suite():
    """Full ASEQ at its default budget on the default randomized suite: on 40 held-out random
    malicious scenarios the selected table crosses where the untrained one (ties -> strongest
    brake) stops and times out everywhere, with at most one collision. (3,000 episodes were not
    enough: the selected table still stopped everywhere, and collided on the held-out suite.)"""
    from envs.scenarios import random_suite
    cfg = AgentConfig(ablation="C")
    res = train(cfg, seed=0, progress=False)
    held_out = random_suite(40, seed=99, prefix="held")
    env = IntersectionEnv(scenarios=held_out, config=cfg.env)

    def outcomes(q):
        learner = make_learner(cfg, env, seed=0, q=q)
        outs = [learner.episode(0.0, learn=False, scenario=sc.name, rewards=False) for sc in held_out]
        return sum(o["collided"] for o in outs), sum(not o["cleared"] and not o["collided"] for o in outs)

    assert outcomes(None) == (0, 40)
    collisions, timeouts = outcomes(res.q)
    assert collisions <= 1 and timeouts <= 4


def _limited(cfg: AgentConfig, jerk=10.0) -> AgentConfig:
    w = cfg.env.world
    return cfg.replace(env=cfg.env.replace(world=w.replace(ego=w.ego.replace(jerk_limit_mps3=jerk))))


@pytest.mark.parametrize("batch_size", [1, 4])
def test_a_jerk_limited_learner_only_commands_what_its_actuator_applies(batch_size):
    """Exploring (ε = 1) and greedy choices are drawn among the reachable actions only, in the
    sequential learner and the batched one: every command is applied exactly as chosen."""
    from agents.batched import BatchedLearner
    cfg = _limited(AgentConfig(ablation="B"))
    # decisions every step: a decision held over a stop (where the actuator settles at 0) is clipped
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(decision_steps=1))
    env = IntersectionEnv(scenarios=load_scenarios("paper"), config=cfg.env)
    learner = make_learner(cfg, env, seed=1)
    acc = np.array(env.accelerations("ego"))
    seen = []
    step = env.step

    def checked(actions):
        a_prev = env.vehicles["ego"].a
        out = step(actions)
        seen.append((a_prev, acc[int(actions["ego"])], out[4]["ego"]["accel"]))
        return out

    env.step = checked
    if batch_size == 1:
        for k in range(4):
            learner.episode(epsilon=1.0 if k < 3 else 0.0, learn=True)
        cmds = [(c, applied) for _, c, applied in seen]
        assert all(c == applied for c, applied in cmds) and len({c for c, _ in cmds}) >= 5
        assert max(abs(a - p) for p, c, a in seen) == pytest.approx(1.0)
    else:
        del env.step
        bl = BatchedLearner(learner, batch_size)
        kern_step = bl.kernel.step
        log = []

        def kchecked(actions, **kw):
            prev = bl.kernel.a[0].copy()
            out = kern_step(actions, **kw)
            cmd = np.asarray(bl.learner.env.accelerations("ego"))[np.asarray(actions)[0]]
            live = out.live[0]
            log.append((cmd[live], out.accel[0][live], prev[live]))
            return out

        bl.kernel.step = kchecked
        list(bl.train(0, 8))
        cmd = np.concatenate([c for c, _, _ in log])
        applied = np.concatenate([a for _, a, _ in log])
        np.testing.assert_array_equal(cmd, applied)
        assert len(set(cmd.tolist())) >= 5


def test_the_jerk_cost_enters_the_learning_signal():
    from aseq_marl.method.reward import ASEQReward, ASEQRewardConfig
    from aseq_marl.model.payoffs import make_payoff
    env = IntersectionEnv()
    rw = ASEQReward(env.world, make_payoff("standard", env.config, "ego"), env.payoffs["target"],
                    ASEQRewardConfig(jerk_cost=0.3, step_cost=0.0))
    assert rw.shaped(0.8, False, False, False, accel_change=2.0) == pytest.approx(0.8 - 1.0 - 0.3 * 4.0)
    assert rw.shaped(0.8, False, False, False) == pytest.approx(-0.2)


def test_a_table_refuses_an_env_with_another_actuator(tmp_path):
    from agents.aseq import CheckpointError
    from agents.aseq_agent import policy_from_checkpoint
    cfg = _limited(AgentConfig(ablation="B"))
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=20, validate_every=0))
    train(cfg, seed=0, out_dir=tmp_path / "run", progress=False)
    with pytest.raises(CheckpointError, match="jerk_limit_mps3"):
        policy_from_checkpoint(tmp_path / "run", IntersectionEnv(config={"world": {"ego": {"jerk_limit_mps3": None}}}))
    policy_from_checkpoint(tmp_path / "run", IntersectionEnv(config=cfg.env))


def test_an_interruptible_decision_closes_when_going_first_gets_worse():
    """qlearning.interrupt: a decision held for k steps closes early when the go-margin bin falls
    (or the belief bin changes), and not while the state stays put."""
    from agents.aseq import Discretiser
    from agents.aseq_agent import TablePlayer
    from agents.margins import MarginGeometry
    from envs import observation as O
    cfg = AgentConfig()
    env = IntersectionEnv()
    d = Discretiser(cfg.discretisation, 1, 10, MarginGeometry.from_world(env.world))
    far = O.make(own_to_conflict=30.0, own_speed=10.0, own_time_to_conflict=3.0, other_present=1.0,
                 other_to_conflict=60.0, other_speed=12.0, other_time_to_conflict=5.0)
    near = far.copy()
    near[O.OTHER_TO_CONFLICT], near[O.OTHER_TIME_TO_CONFLICT] = 36.0, 3.0  # the target much closer: go margin fell
    s_far, s_near = d.index(far, 0.2), d.index(near, 0.2)
    assert s_far != s_near and d.interrupts(s_far, s_near) and not d.interrupts(s_near, s_far)
    assert d.interrupts(s_far, d.index(far, 0.9)) and not d.interrupts(s_far, s_far)

    class Belief:
        beliefs = ()

        def reset(self):
            pass

        def update(self, obs):
            return 0.2

    from agents.aseq import QTable
    table = QTable(d.n_states, 10, cfg.qlearning, np.random.default_rng(0))
    for interrupt, closes in ((False, [False, False, True]), (True, [True])):
        p = TablePlayer(table, d, Belief(), decision_steps=3, interrupt=interrupt)
        p.start(far)
        p.decide()
        got = [p.observe(near, target_seen=True, done=False) for _ in range(len(closes))]
        assert got == closes


def test_the_decision_label_names_the_half_step_acceleration_played():
    """The recordings' decision text reads the played acceleration from the 0.5 m/s^2 grid
    as it is (−1.5 is not rounded to −2)."""
    cfg = AgentConfig(ablation="A")
    env = IntersectionEnv(scenarios=load_scenarios("paper"), config=cfg.env)
    learner = make_learner(cfg, env, seed=0)
    q = np.random.default_rng(3).normal(size=learner.table.q.shape)
    log = run_episode(env, {"ego": ASEQPolicy(cfg, q, env)}, seed=0, scenario="case_a")
    acc = env.accelerations("ego")
    played = [int(a) for a in log.actions["ego"] if a >= 0]
    labels = [t for t in log.extras["ego/decision"] if t is not None]
    assert any(acc[a] % 1.0 for a in played), "the random table should play a half step somewhere"
    for a, text in zip(played, labels):
        assert float(text.split()[1]) == acc[a], text


# -- the jerk-limited planner between the table and the actuator (qlearning.command_jerk_mps3) --

def test_command_reach_is_jerk_times_dt_but_at_least_one_action_step():
    from agents.aseq_agent import command_reach
    grid = np.arange(-6.0, 3.01, 0.5)
    assert command_reach(5.0, grid, 0.1) == pytest.approx(0.5)
    assert command_reach(20.0, grid, 0.1) == pytest.approx(2.0)
    assert command_reach(5.0, np.arange(-6.0, 3.01, 1.0), 0.1) == pytest.approx(1.0)  # never below the spacing
    assert command_reach(None, grid, 0.1) == float("inf")


def test_the_planner_commands_one_step_towards_a_distant_decision():
    """With 0.5 m/s^2 per step a decision of +3 from 0 is commanded as +0.5, one of -6 as -0.5;
    a decision within reach is commanded as it is; without a ramp the decision is commanded."""
    cfg = AgentConfig(ablation="B")
    env = IntersectionEnv(config=cfg.env)
    acc = np.asarray(env.accelerations("ego"))
    player = make_learner(cfg, env, 0).player
    idx = {float(a): i for i, a in enumerate(acc)}
    assert acc[player.command(idx[3.0], 0.0)] == 0.5
    assert acc[player.command(idx[-6.0], 0.0)] == -0.5
    assert acc[player.command(idx[-6.0], -5.5)] == -6.0
    assert player.command(idx[0.5], 0.0) == idx[0.5]
    off = make_learner(cfg.replace(qlearning=cfg.qlearning.replace(command_jerk_mps3=None)), env, 0).player
    assert off.command(idx[3.0], 0.0) == idx[3.0]


FREE = Scenario("free", EgoInit(60.0, 4.0), TargetInit(150.0, 8.0, behavior="lawful"), duration_s=4.0)
"""nothing in the way for 4 s"""
TOGETHER = Scenario("together", EgoInit(40.0, 10.0), TargetInit(40.0, 10.0, behavior="malicious"), duration_s=10.0)
"""both at the conflict point together"""


def _full_throttle(command_jerk, scenario: Scenario, *, shield: bool, decision_steps: int):
    """Ablation B with a table whose greedy action is always the strongest acceleration the
    actuator reaches, on ``scenario``: ``(learner, env)``."""
    cfg = AgentConfig(ablation="B")
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(command_jerk_mps3=command_jerk, decision_steps=decision_steps),
                      shield=cfg.shield.replace(enabled=shield))
    env = IntersectionEnv(scenarios=[scenario], config=cfg.env)
    n = len(env.accelerations("ego"))
    probe = make_learner(cfg, env, 0)
    return make_learner(cfg, env, 0, q=np.broadcast_to(np.arange(n, dtype=float), probe.table.q.shape).copy()), env


def test_the_applied_acceleration_ramps_at_the_planner_s_rate_in_training_and_eval():
    """Closed form, deciding every step: from a = 0 a table that always wants the most throttle
    the actuator can reach (a + 1 m/s^2) gets a_k = min(0.5 k, 3) through the planner and
    min(k, 3) without it; the training loop's greedy episode and greedy evaluation command the
    same accelerations."""
    for jerk, rate in ((5.0, 0.5), (None, 1.0)):
        learner, env = _full_throttle(jerk, FREE, shield=False, decision_steps=1)
        log = run_episode(env, {"ego": ASEQPolicy(learner.cfg, learner.table.q, env)}, seed=0, scenario="free")
        a = log.vehicles["ego"]["accel"][1:9]
        np.testing.assert_allclose(a, np.minimum(rate * np.arange(1, 9), 3.0))
        seen: list = []
        _recording(learner.env, seen)
        learner.episode(0.0, learn=False, scenario="free", rewards=False)
        np.testing.assert_allclose(np.asarray(env.accelerations("ego"))[seen[:8]], np.minimum(rate * np.arange(1, 9), 3.0))


def test_the_shield_s_brake_bypasses_the_planner():
    """A full-throttle table heading into a target that takes the conflict point: the shield's
    brake is applied at the actuator's own rate (1 m/s^2 per step), not the planner's 0.5."""
    learner, env = _full_throttle(5.0, TOGETHER, shield=True, decision_steps=3)
    pol = ASEQPolicy(learner.cfg, learner.table.q, env)
    log = run_episode(env, {"ego": pol}, seed=0, scenario="together")
    assert not log.collided and pol.learner.shield.fired > 0
    v, a = log.vehicles["ego"]["speed"], log.vehicles["ego"]["accel"]
    cap = env.world.vehicles["ego"].max_speed_mps
    inside = (v[:-1] > 0.05) & (v[1:] > 0.05) & (v[:-1] < cap - 0.05) & (v[1:] < cap - 0.05)  # no speed saturation
    da = np.diff(a)[inside]
    assert da.min() == pytest.approx(-1.0)  # the shield brakes at the actuator's full 1 m/s^2 per step
    assert da.max() <= 0.5 + 1e-9  # the table's throttle only ever ramps at the planner's rate


# -- run config files and fields without effect (issue 29) -------------------------------------------

@pytest.mark.parametrize("seed", ["zero", -1, 1.5, True, [0]])
def test_a_wrongly_typed_seed_in_a_run_config_is_an_error_naming_it(seed):
    with pytest.raises(ConfigError, match=r"run config field 'seed' must be a non-negative integer"):
        AgentConfig.from_file_dict({"agent": {}, "seed": seed})


def test_a_run_config_with_a_good_seed_and_environment_loads():
    cfg = AgentConfig.from_file_dict({"agent": AgentConfig().to_dict(), "seed": 3, "environment": {"python": "3.11"}})
    assert cfg == AgentConfig()
    with pytest.raises(ConfigError, match="run config field 'environment' must be a table"):
        AgentConfig.from_file_dict({"agent": {}, "environment": "linux"})


@pytest.mark.parametrize("field,value", [("n", 5), ("malicious_fraction", 0.1), ("target_speed_max_mps", 15.0)])
def test_a_random_suite_field_with_a_training_file_is_refused(field, value):
    with pytest.raises(ConfigError, match=rf"SuiteConfig\.{field} has no effect with suite\.file set"):
        AgentConfig.from_dict({"suite": {"file": "paper", field: value}})


def test_the_suite_seed_counts_with_a_file_and_a_run_config_round_trips():
    cfg = AgentConfig.from_dict({"suite": {"file": "paper", "seed": 5}})  # it draws the validation sample
    assert cfg.suite.seed == 5
    assert AgentConfig.from_file_dict({"agent": cfg.to_dict(), "seed": 0}) == cfg


def test_interrupt_under_the_kinematic_scheme_is_refused_naming_it():
    with pytest.raises(ConfigError, match=r"QLearningConfig\.interrupt has no effect with discretisation\.scheme"):
        AgentConfig.from_dict({"discretisation": {"scheme": "kinematic"}, "qlearning": {"interrupt": True}})
    assert AgentConfig.from_dict({"qlearning": {"interrupt": True}}).qlearning.interrupt
